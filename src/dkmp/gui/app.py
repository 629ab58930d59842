"""The surgeon's screen: a local web page (viser) to pick the five landmarks in the point cloud,
see what DKMP sees and predicts, confirm, watch the robot retract, cut, and go on.

One :class:`SurgeonApp` serves one surgery (:mod:`dkmp.gui.sources`) to any number of browser
tabs.  Every tab sees the same 3-D scene; one tab controls (the first to connect; another can
take control while the robot is still), the others watch.  What happens, in order:

1. **Landmarks.**  The page asks for the five landmarks one after the other, each named in
   plain words with a hint where to click.  A click picks the cloud point under the cursor
   (:func:`dkmp.gui.picking.pick`); a click on empty space says so.  Each landmark gets a
   marker and a label; any one can be picked again (its button), the last change undone, or
   all reset.  The time from the first to the latest landmark click is shown beside the
   paper's 44 s (phantom) and 64 s (ex vivo).  With the pre-fill on (``propose=True``,
   ``dkmp gui --propose``) a landmark proposer (:mod:`dkmp.perception.proposal`) runs on every
   new scene first: the landmarks it is confident of are set and marked "proposed (confidence
   0.xx)",
   the others are left for the surgeon and the sequence starts at the first of them; in a live
   surgery the start confirmed at an earlier retraction is carried over (the liver bed does
   not move).  The surgeon confirms the proposal (the prediction follows as for picked
   landmarks) or corrects any landmark with its button (Reset goes back to the proposal); the
   corrections are counted, shown and logged.
2. **Prediction.**  With all five set and valid (:func:`dkmp.landmarks.validate_landmarks`;
   the message is shown otherwise), the page draws the seven feature vectors as labelled
   arrows (thicker where the attribution of :meth:`DKMPPolicy.explain` is larger), the
   predicted trajectory with its ProMP band (±2 σ) and endpoint region, the robot's path from
   its grasper, the predicted direction, the prediction time and the in-distribution score.
   Outside the training envelope a warning says why, and the robot is not armed unless the
   surgeon ticks the override.
3. **Confirm.**  In distribution, the executor is armed with the plan (its checks before any
   motion run now; a refusal is shown) and waits for the **Confirm** button
   (:class:`dkmp.gui.trigger.GuiTrigger`).  The retraction runs in the app's worker thread —
   the page stays responsive, **Stop** stops it — and is animated (grasper, travelled path,
   gallbladder surface, force against the limit).  The outcome record follows.
4. **Cut.**  The surgeon cuts at the next point (a button); the arm eases off, grasps again
   and the next step of the same surgery starts on the tissue as it is.
5. **Log.**  Landmarks, predictions, outcomes, cuts and times are saved after every change
   (:class:`dkmp.gui.log.SurgeryLog`, atomic JSON).

Bad input does not crash the page or the server: every callback catches what it raises and
shows it; a model that fails to load is shown at the start (landmarks can still be picked);
when the controlling tab disconnects the trigger stops, so a moving robot holds where it is.

Threads: viser runs callbacks in its own pool; everything that touches the simulation runs in
one worker thread, in order (MuJoCo's renderer belongs to one thread); the app's state is
guarded by one lock.
"""

from __future__ import annotations

import concurrent.futures
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.errors import DkmpError, InputError
from dkmp.gui.base import (
    DEFAULT_MAX_POINTS,
    LOOPBACK_HOSTS,
    Phase,
    message_of,
)
from dkmp.gui.drawing import SceneDrawer
from dkmp.gui.editing import Editing
from dkmp.gui.execution import Execution
from dkmp.gui.log import SurgeryLog
from dkmp.gui.panel import PanelText, warning_html
from dkmp.gui.state import LANDMARK_TITLES, LandmarkSet
from dkmp.gui.stopline import StopLine
from dkmp.gui.tabs import Tabs
from dkmp.gui.text import (
    picking_time_text,
    validation_words,
)
from dkmp.gui.trigger import GuiTrigger
from dkmp.landmarks import LANDMARK_NAMES


class SurgeonApp(PanelText, Tabs, Editing, Execution):
    """The surgeon's screen for one surgery (see the module docstring).

    Parameters
    ----------
    source : LiveSource or RecordedSource
        What is operated on.
    load_model : callable
        Returns the :class:`dkmp.model.policy.DKMPPolicy`; called once, in a thread of its own (it
        may simulate and train the default model the first time).  What it raises is shown.
    model_label : str
        How the page names the model (its directory, or "default model").
    host : str
        Address to serve on (loopback unless the caller allowed another).
    port : int
        TCP port (0: any free one; a busy port moves to the next free one).
    log_path : path-like or None
        Where the surgery log is saved (None: not saved).
    realtime : bool
        Pace the simulated robot to the wall clock, so the motion is seen at its true speed.
    max_points : int
        Largest cloud drawn.
    verbose : bool
        Let viser print its banner and connection messages.
    propose : bool
        Pre-fill every new scene's landmarks from a landmark proposal (module docstring);
        off by default (the surgeon picks all five).
    proposer : dkmp.perception.proposal.LandmarkProposer, optional
        What proposes them (default :class:`dkmp.perception.proposal.GeometricProposer`, confidence
        threshold 0.5); given, it implies ``propose``.
    """

    def __init__(
        self,
        source: Any,
        load_model: Callable[[], Any],
        model_label: str,
        host: str = "127.0.0.1",
        port: int = 8080,
        log_path: str | Path | None = None,
        realtime: bool = True,
        max_points: int = DEFAULT_MAX_POINTS,
        verbose: bool = False,
        propose: bool = False,
        proposer: Any = None,
    ) -> None:
        import viser

        self.source = source
        self.model_label = model_label
        self.realtime = bool(realtime)
        self.max_points = int(max_points)
        self.scenario: str | None = getattr(source, "scenario", None)
        self._lock = threading.RLock()
        self._worker = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="dkmp-gui")
        self._closed = False

        self.phase = Phase.LOADING
        self.policy: Any = None
        self.model_error: str | None = None
        self.model_ready = threading.Event()
        self.view: Any = None
        self.cloud: np.ndarray | None = None  # what is drawn and picked from, (P, 6)
        self.landmarks = LandmarkSet()
        self.plan: Any = None
        self.attribution: Any = None
        self.validation_error: str | None = None
        self.override = False
        self.trigger: GuiTrigger | None = None
        self.refusal: str | None = None
        self.outcome: Any = None
        self.last_cut: dict | None = None
        self.controller: int | None = None
        self.message = "Loading the scene..."
        self._generation = 0  # bumps on every landmark change: stale plans are dropped
        #: The generation whose plan job has run to its end (shown, armed or refused): what a
        #: test waits for instead of a fixed time (:attr:`plan_settled`).
        self._settled_generation = -1
        self._entry: int | None = None  # log index of the current retraction
        #: The generation whose override was confirmed (twice: the box and the dialog), and
        #: whose pre-filled landmarks were accepted: each belongs to one plan.
        self._override_generation = -1
        self._accepted_generation = -1
        #: When the landmarks last changed, and how long the plan took to be on the page.
        self._changed_at: float | None = None
        self.plan_shown_seconds: float | None = None
        #: The tab that controlled and went away (its client id, when), for a reload.
        self._gone_controller: tuple[int, float] | None = None
        self._stop_received: float | None = None
        #: The trigger a closing controlling tab stopped, then its outcome and log entry:
        #: a reload of that tab corrects the cause to ``tab_reloaded``.
        self._stopped_by_tab: tuple[Any, Any, int | None] = (None, None, None)
        self.stop_latencies: list[dict[str, Any]] = []
        self._cut_asked = False
        self._in_view: set[int] = set()  # tabs that have taken the scene's view (zoom limits)
        self._attempt = 1  # retraction attempts at this step (Retry adds one)
        self.model_progress = ""
        self._motion: dict[str, Any] = {}
        self._errors: list[str] = []
        self.propose = bool(propose) or proposer is not None
        if self.propose and proposer is None:
            from dkmp.perception.proposal import GeometricProposer

            proposer = GeometricProposer()
        self.proposer: Any = proposer
        # The current scene's proposal (dkmp.perception.proposal.Proposal).
        self.proposal: Any = None
        self.proposal_error: str | None = None
        self.proposal_seconds: float | None = None
        self._known_start: np.ndarray | None = None  # confirmed at an executed retraction
        self._corrections_logged = 0

        described = source.describe()
        if self.propose:
            described = {
                **described,
                "propose": {
                    "proposer": getattr(self.proposer, "name", type(self.proposer).__name__),
                    "threshold": getattr(self.proposer, "threshold", None),
                },
            }
        self.log = SurgeryLog(log_path, described, {"label": model_label, "state": "loading"})

        self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
        self.server.scene.set_up_direction("+z")
        # No shadows: nothing drawn needs them, and each shadow-casting kind of object costs a
        # depth shader that takes seconds to compile under software WebGL.
        self.server.scene.configure_default_lights(cast_shadow=False)
        self.server.scene.configure_environment_map(None)
        self.server.gui.configure_theme(
            control_width="large", show_share_button=False, show_logo=False
        )
        self.drawer = SceneDrawer(self.server.scene)
        self.stopline = StopLine(self._on_page_message, host=self._page_host())
        self.stopline.page_origins = self._page_origins()
        self._build_panel()
        self._role_handles: dict[int, Any] = {}
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.server.scene.on_click()(self._on_scene_click)

        threading.Thread(
            target=self._load_model, args=(load_model,), daemon=True, name="dkmp-gui-model"
        ).start()
        self._submit(self._job_open)

    # -- address -------------------------------------------------------------------------------

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        shown = self._page_host()
        shown = f"[{shown}]" if ":" in shown else shown
        return f"http://{shown}:{self.port}"

    def _page_host(self) -> str:
        host = self.server.get_host()
        return "127.0.0.1" if host in ("0.0.0.0", "", "::") else host

    def _page_origins(self) -> set[str]:
        """The origins a browser names when it loaded this page (loopback's two names, or
        the host it was served on)."""
        host = self._page_host()
        names = {host} | ({"127.0.0.1", "localhost"} if is_loopback(host) else set())
        return {f"http://{f'[{n}]' if ':' in n else n}:{self.port}" for n in names}

    # -- the panel -----------------------------------------------------------------------------

    def _build_panel(self) -> None:
        gui = self.server.gui
        self.h_title = gui.add_markdown(self._title_text(), order=1)
        self.h_view = gui.add_button("View from the camera", color="gray", order=4)
        with gui.add_folder("Landmarks", order=10):
            self.h_steps = gui.add_markdown("", order=11)
            self.h_repick = gui.add_button_group(
                "Pick again", [LANDMARK_TITLES[n].split(" ")[0] for n in LANDMARK_NAMES], order=12
            )
            # Dragging is its own action: a handle shown by Pick again would sit where the
            # surgeon clicks next (a correction is usually near the old place) and swallow the
            # click as a drag that moves nothing.
            self.h_drag = gui.add_button_group(
                "Drag", [LANDMARK_TITLES[n].split(" ")[0] for n in LANDMARK_NAMES], order=12.5
            )
            self.h_undo = gui.add_button("Undo", order=13, color="gray", disabled=True)
            self.h_reset = gui.add_button("Reset landmarks", order=14, color="gray")
            self.h_accept = gui.add_button(
                "Accept the landmarks", color="green", visible=False, order=14.2
            )
            self.h_proposal = gui.add_markdown("", order=14.5, visible=self.propose)
            self.h_message = gui.add_markdown("", order=15)
            self.h_time = gui.add_markdown(picking_time_text(None, self.scenario), order=16)
        with gui.add_folder("Prediction", order=20):
            self.h_warning = gui.add_html("", order=20.5, visible=False)
            self.h_prediction = gui.add_markdown("Set the five landmarks first.", order=21)
            self.h_override = gui.add_checkbox(
                "Override the warning",
                hint="The scene is outside the training envelope: a dialog names why and asks "
                "you to confirm before the robot is armed",
                initial_value=False,
                visible=False,
                order=22,
            )
        with gui.add_folder("Robot", order=30):
            self.h_robot = gui.add_markdown("", order=31)
            self.h_confirm = gui.add_button("Confirm", color="green", disabled=True, order=32)
            # The keys work on the whole page, the button too: each stops at once.
            self.h_stop = gui.add_button(
                "Stop (Space or Esc)", color="red", disabled=True, order=33
            )
            self.h_force = gui.add_uplot(
                data=(np.zeros(2), np.zeros(2), np.zeros(2)),
                series=(
                    {"label": "time (s)"},
                    {"label": "|F| (N)", "stroke": "#1f77b4", "width": 2},
                    {"label": "limit (N)", "stroke": "#d62728", "dash": [6, 4], "width": 1.5},
                ),
                title="Wrist force against the limit",
                scales={"x": {"time": False}, "y": {"auto": True}},
                axes=({"label": "time (s)"}, {"label": "force (N)"}),
                legend={"show": True, "live": False},  # the series' names, not "--" values
                aspect=2.0,
                visible=False,
                order=34,
            )
            self.h_outcome = gui.add_markdown("", order=35)
            self.h_retry = gui.add_button(
                "Retry from here", color="blue", visible=False, order=35.5
            )
            self.h_cut = gui.add_button(
                "Cut at the next dissection point", color="orange", disabled=True, order=36
            )
        with gui.add_folder("Surgery", order=40):
            self.h_surgery = gui.add_markdown("", order=41)
        with gui.add_folder("Camera image", order=50, expand_by_default=False):
            self.h_image = gui.add_image(np.zeros((36, 64, 3), np.uint8), order=51)
        self.h_view.on_click(self._on_view)
        self.h_repick.on_click(self._on_repick)
        self.h_drag.on_click(self._on_drag)
        self.h_undo.on_click(self._on_undo)
        self.h_reset.on_click(self._on_reset)
        self.h_accept.on_click(self._on_accept)
        self.h_override.on_update(self._on_override)
        self.h_confirm.on_click(self._on_confirm)
        self.h_stop.on_click(self._on_stop)
        self.h_retry.on_click(self._on_retry)
        self.h_cut.on_click(self._on_cut)
        self._refresh()

    def _refresh(self) -> None:
        """Bring the panel up to date with the state (cheap; called after every change)."""
        with self._lock:
            self.h_title.content = self._title_text()
            self.h_steps.content = self._steps_text()
            if self.propose:
                self.h_proposal.content = self._proposal_text()
            self.h_message.content = self.message
            self.h_time.content = picking_time_text(
                self.landmarks.picking_seconds, self.scenario, bool(self.landmarks.proposal)
            )
            self.h_undo.disabled = not self.landmarks.can_undo
            armed = self.armed
            self.h_confirm.disabled = not armed
            self.h_stop.disabled = self.phase is not Phase.MOVING and not armed
            moved = self.outcome is not None and self.outcome.moved
            self.h_cut.disabled = not (self.phase is Phase.EXECUTED and moved)
            self.h_retry.visible = self.phase is Phase.EXECUTED and moved and not self.outcome.ok
            self.h_accept.visible = (
                self.phase is Phase.PLANNED
                and self.landmarks.needs_acceptance
                and self._accepted_generation != self._generation
                and self.source.can_execute
            )
            if self.plan is not None and not self.plan.verdict.in_distribution:
                self.h_warning.content = warning_html(self.plan.verdict, self._override_line())
            self.h_robot.content = self._robot_text()
            self.h_surgery.content = self._surgery_text()

    def _say(self, text: str) -> None:
        with self._lock:
            self.message = text
        self._refresh()

    def _report_error(self, where: str, exc: BaseException) -> None:
        text = message_of(exc)
        self._errors.append(f"{where}: {text}")
        print(f"dkmp gui: error in {where}: {text}", file=sys.stderr)
        if not isinstance(exc, DkmpError):
            traceback.print_exception(exc, file=sys.stderr)
        try:
            self.log.event("error", f"{where}: {text}")
            self._say(f"⚠ {text}")
        except Exception:  # noqa: BLE001 (reporting must not fail in turn)
            pass

    # -- tabs ----------------------------------------------------------------------------------

    # -- the tabs' own line: stop keys, reloads ----------------------------------------------

    # -- model ---------------------------------------------------------------------------------

    def _load_model(self, load: Callable[[], Any]) -> None:
        try:
            policy = load()
        except BaseException as exc:  # noqa: BLE001 (shown on the page; the server stays up)
            with self._lock:
                self.model_error = message_of(exc)
            print(f"dkmp gui: the model could not be loaded: {self.model_error}", file=sys.stderr)
            self.log.set_model({"label": self.model_label, "error": self.model_error})
        else:
            with self._lock:
                self.policy = policy
                if self.phase is Phase.PICKING:  # the scene came first: picking starts now
                    self.landmarks.start_timer()
            summary = getattr(policy, "training_summary", {}) or {}
            self.log.set_model({"label": self.model_label, "training_summary": summary})
        finally:
            # The page first, then the event: whoever waits on the model sees it shown.
            self._refresh()
            self.model_ready.set()
        self._replan()

    # -- worker --------------------------------------------------------------------------------

    def _submit(self, job: Callable, *args: Any) -> concurrent.futures.Future | None:
        if self._closed:
            return None
        return self._worker.submit(self._run_job, job, *args)

    def _run_job(self, job: Callable, *args: Any) -> Any:
        try:
            return job(*args)
        except Exception as exc:  # noqa: BLE001
            self._report_error(job.__name__, exc)
            return None

    def _job_open(self) -> None:
        try:
            self.source.open()
            view = self.source.observe()
        except Exception as exc:  # noqa: BLE001
            with self._lock:
                self.phase = Phase.FAILED
            self._report_error("loading the scene", exc)
            return
        self.scenario = self.scenario or getattr(self.source, "scenario", None)
        self._show_view(view, new_step=True)

    def _propose(self, view: Any) -> Any:
        """The proposal for a new scene (None when it fails: shown, and picking goes on)."""
        from dkmp.gui.sources import propose_view

        known = None
        if self._known_start is not None:
            known = {"start": self._known_start}
        t0 = time.perf_counter()
        try:
            proposal = propose_view(view, self.proposer, known)
        except Exception as exc:  # noqa: BLE001 (the surgeon picks instead)
            with self._lock:
                self.proposal, self.proposal_error = None, message_of(exc)
            self.log.event("proposal", f"step {view.step + 1}: failed: {self.proposal_error}")
            return None
        seconds = time.perf_counter() - t0
        with self._lock:
            self.proposal, self.proposal_error = proposal, None
            self.proposal_seconds = seconds
        from dkmp.perception.proposal import decide

        decision = decide(proposal)  # the same rule as dkmp predict --propose and the trial
        low, confident = decision.left, decision.proposed
        self.log.event(
            "proposal",
            f"step {view.step + 1}: proposed {', '.join(confident) or 'none'}; left open "
            f"{', '.join(low) or 'none'} (threshold {proposal.threshold:.2f}, "
            f"{seconds * 1e3:.0f} ms)",
        )
        return proposal

    def _draw_landmarks(self) -> None:
        """The markers as the landmark set has them (proposed ones labelled so)."""
        proposed = set(self.landmarks.proposed)
        self.drawer.landmarks(
            {n: self.landmarks.get(n) for n in LANDMARK_NAMES},
            self.landmarks.active,
            {n: " (proposed)" for n in proposed},
        )

    def _show_view(
        self, view: Any, new_step: bool, carry: dict[str, np.ndarray] | None = None
    ) -> None:
        """Show a new view: a new scene to pick on (``new_step``; ``carry``: landmarks kept
        from the attempt before, a retry), or the same retraction's scene after the motion
        (the plan's drawings go: they were of the scene before)."""
        proposal = self._propose(view) if new_step and self.propose and not carry else None
        cloud = view.cloud
        if len(cloud) > self.max_points:
            keep = np.random.default_rng(0).choice(len(cloud), self.max_points, replace=False)
            cloud = cloud[np.sort(keep)]
        with self._lock:
            self.view, self.cloud = view, cloud
            self.drawer.cloud(cloud)
            self._set_initial_camera()
            if view.image is not None:
                self.h_image.image = view.image
            if not new_step:
                # The scene after the motion: the landmarks and arrows were of the scene
                # before it; the executed path and the grasper stay.
                self.drawer.remove("prediction")
                self.drawer.remove("feature")
                self.drawer.remove("gizmo")
                self.drawer.landmarks({}, None)
            if new_step:
                self.landmarks.reset()
                self.plan = self.outcome = self.attribution = self.refusal = None
                self.validation_error = None
                self._entry = None
                self.drawer.remove("prediction")
                self.drawer.remove("feature")
                self.drawer.remove("motion")
                self.drawer.remove("gizmo")
                self.drawer.landmarks({}, None)
                self.h_force.visible = False
                self.h_outcome.content = ""
                self.h_prediction.content = "Set the five landmarks first."
                # An override belongs to one plan: never to the next step's.
                self.override = False
                self.h_override.visible = False
                self.h_override.value = False
                self.h_warning.visible = False
                self.phase = Phase.PICKING
                self._corrections_logged = 0
                if proposal is not None:
                    self._generation += 1
                    self.landmarks.prefill(proposal)
                    self._draw_landmarks()
                if carry:
                    self._generation += 1
                    self.landmarks.carry_over(carry)
                    self._draw_landmarks()
                if self.policy is not None:
                    self.landmarks.start_timer()
                name = self.landmarks.active
                if carry:
                    self.message = (
                        f"Step {view.step + 1}, attempt {self._attempt}: the landmarks are "
                        f"carried over; click the **{LANDMARK_TITLES[name].lower()}** where the "
                        "grasper holds now."
                    )
                elif proposal is None:
                    self.message = (
                        f"Step {view.step + 1}: click the **{LANDMARK_TITLES[name].lower()}**."
                    )
                else:
                    n = len(self.landmarks.prefilled)
                    self.message = f"Step {view.step + 1}: {n} of 5 landmarks proposed. " + (
                        f"Click the **{LANDMARK_TITLES[name].lower()}**."
                        if name is not None
                        else "Check them and the prediction; correct any with its button."
                    )
                for client in self.server.get_clients().values():
                    self._aim_camera(client)
                # The panel with the new phase, in the same locked step (wait_ready and the
                # other tabs never see the phase ahead of its page).
                self._refresh()
        if getattr(self.source, "kind", "") == "recorded":
            self.drawer.demonstrated(self.source.demonstrated)
        self._refresh()
        if proposal is not None:
            self._changed_at = time.monotonic()
            self._replan()  # all five proposed: the prediction follows without a click

    # -- picking -------------------------------------------------------------------------------

    # -- prediction ----------------------------------------------------------------------------

    def _replan(self) -> None:
        with self._lock:
            if not self.landmarks.complete or self.phase is not Phase.PICKING:
                return
            if self.policy is None:
                self.h_prediction.content = (
                    f"⚠ No prediction: the model could not be loaded ({self.model_error})."
                    if self.model_error
                    else "Waiting for the model to load..."
                )
                return
            points, generation = self.landmarks.as_array(), self._generation
        self._submit(self._job_plan, points, generation)

    def _job_plan(self, points: np.ndarray, generation: int) -> None:
        from dkmp.landmarks import validate_landmarks

        with self._lock:
            if generation != self._generation:
                return
        try:
            validate_landmarks(points)
        except InputError as exc:
            with self._lock:
                self.validation_error = str(exc)
                self.h_prediction.content = (
                    f"⚠ **These landmarks are not valid:** {validation_words(str(exc))}."
                )
                self.message = "Pick the landmark the message names again (or undo)."
            self.log.event("validation", str(exc))
            self._refresh()
            with self._lock:
                self._settled_generation = max(self._settled_generation, generation)
            return
        plan = self.source.plan(self.policy, points)
        attribution = None
        t0 = time.perf_counter()
        try:
            attribution = self.policy.explain(points)
        except Exception as exc:  # noqa: BLE001 (the arrows are drawn without emphasis)
            self.log.event("attribution", message_of(exc))
        self.attribution_seconds = time.perf_counter() - t0
        with self._lock:
            if generation != self._generation:
                return
            self.drawer.features(points, attribution)
            self.drawer.prediction(
                plan.mean,
                plan.cov,
                np.asarray(plan.prediction.endpoint),
                float(np.asarray(plan.prediction.endpoint_radius)),
                plan.robot_path,
            )
            # Shown once drawn: whoever sees the plan sees it on the page too.
            self.plan, self.attribution = plan, attribution
            self.phase = Phase.PLANNED
            if self._changed_at is not None:
                self.plan_shown_seconds = time.monotonic() - self._changed_at
            self.h_prediction.content = self._prediction_text()
            inside = plan.verdict.in_distribution
            self.h_override.visible = not inside and self.source.can_execute
            self.h_warning.content = warning_html(plan.verdict, self._override_line())
            self.h_warning.visible = not inside
            block = self._arm_block()
            if not self.source.can_execute:
                self.message = "Check the prediction."
            elif self.landmarks.needs_acceptance:
                self.message = (
                    "Check the pre-filled landmarks and the prediction, then press **Accept "
                    "the landmarks** (or correct any with its button)."
                )
            else:
                self.message = "Check the prediction." + (
                    " Press Confirm to retract." if block is None else ""
                )
        self._refresh()
        if self.source.kind == "recorded":
            self._log_plan(None)
        elif block is None:
            self._arm(plan, generation)
        with self._lock:
            self._settled_generation = max(self._settled_generation, generation)

    # -- arming: one plan, looked at -------------------------------------------------------

    @property
    def plan_settled(self) -> bool:
        """Whether the plan of the current landmarks is done with: drawn, and armed if it
        is to be (a validation error settles it too)."""
        with self._lock:
            return self._settled_generation == self._generation

    # -- execution -----------------------------------------------------------------------------

    # -- after a stopped retraction: retry ---------------------------------------------------

    # -- cut and the next step -----------------------------------------------------------------

    # -- the end -------------------------------------------------------------------------------

    def wait_ready(self, timeout: float = 120.0) -> bool:
        """Block until the scene and the model are loaded (or failed); True when both loaded."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:  # a state change and its panel refresh are one locked step
                if self.model_ready.is_set() and self.phase is not Phase.LOADING:
                    return self.policy is not None and self.phase is not Phase.FAILED
            time.sleep(0.05)
        return False

    def show_progress(self, text: str) -> None:
        """What the model's loading is doing (a default model is simulated and trained the
        first time: minutes), for the page's title."""
        with self._lock:
            self.model_progress = str(text)[:200]
        self._refresh()

    def close(self) -> None:
        """Stop any motion, the worker and the server; save the log."""
        if self._closed:
            return
        with self._lock:
            self._closed = True
            self._generation += 1  # queued plans and executions are dropped
            if self.trigger is not None:
                self.trigger.stop("interrupted", "the server is closing")
                self.trigger = None
        # The scene is closed by the thread that rendered it (MuJoCo's GL context is its own).
        closing = self._worker.submit(self._run_job, self.source.close)
        try:
            closing.result(timeout=60)
        except concurrent.futures.TimeoutError:
            print("dkmp gui: the worker did not finish within 60 s", file=sys.stderr)
        finally:
            self._worker.shutdown(wait=False, cancel_futures=True)
            self.log.save()
            self.stopline.close()
            self.server.stop()

    def __enter__(self) -> SurgeonApp:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_host(host: str, allow_remote: bool) -> str:
    """``host`` unless it is not loopback and ``allow_remote`` is false.

    Raises
    ------
    InputError
        A non-loopback host without ``allow_remote``.
    """
    if host in LOOPBACK_HOSTS or allow_remote:
        return host
    raise InputError(
        f"--host {host}: not a loopback address; anyone who reaches it could drive the robot. "
        "Pass --allow-remote to serve there anyway"
    )


def is_loopback(host: str) -> bool:
    return host in LOOPBACK_HOSTS
