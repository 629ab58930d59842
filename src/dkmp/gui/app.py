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
import dataclasses
import enum
import functools
import math
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.errors import DkmpError, InputError
from dkmp.gui.drawing import SceneDrawer
from dkmp.gui.log import SurgeryLog
from dkmp.gui.picking import PICK_RADIUS_PX, ViewCamera, nearest_point, pick
from dkmp.gui.state import LANDMARK_HINTS, LANDMARK_TITLES, LandmarkSet, Proposed
from dkmp.gui.stopline import PageMessage, StopLine
from dkmp.gui.text import (
    direction_text,
    markdown_table,
    outcome_rows,
    picking_time_text,
    prediction_time_text,
    validation_words,
    verdict_reasons,
    verdict_text,
)
from dkmp.gui.trigger import GuiTrigger
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.robot.control.trigger import STOP_CAUSES, TriggerState

#: Largest cloud drawn (and picked from); larger clouds are subsampled with a fixed seed.
DEFAULT_MAX_POINTS = 200_000
#: The live view refreshes the robot's motion this often (Hz, wall clock).
MOTION_RATE_HZ = 10.0
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
#: The cloud's radius fills this fraction of half the view's height at the start.
VIEW_FILL = 0.7
#: The view may zoom in to this fraction of its starting distance, and out to this multiple.
ZOOM_LIMITS = (0.25, 4.0)
#: Simulated time the held arm and tissue settle before a retry is observed (s).
RETRY_SETTLE_S = 0.5
#: A tab that comes back within this long after the controlling one went (s), naming it as
#: the page it replaced, is that tab reloaded: it keeps control.
RELOAD_WINDOW_S = 60.0
#: ... seen through a canvas of about this aspect, shifted left by this fraction of its width.
VIEW_ASPECT = 1.6
VIEW_SHIFT = 0.3


class Phase(enum.Enum):
    LOADING = "loading the scene"
    PICKING = "picking landmarks"
    PLANNED = "prediction shown"
    MOVING = "the robot is retracting"
    EXECUTED = "retraction done"
    CUTTING = "cutting and preparing the next step"
    DONE = "the surgery is over"
    FAILED = "the scene failed to load"


def _message_of(exc: BaseException) -> str:
    if isinstance(exc, DkmpError):
        return exc.cli_message()
    return f"{type(exc).__name__}: {exc}"


def _guarded(method: Callable) -> Callable:
    """Run a callback so that nothing it raises escapes into viser (or the worker): the
    error is shown on the page and written to stderr."""

    @functools.wraps(method)
    def run(self: SurgeonApp, *args: Any, **kwargs: Any) -> Any:
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # noqa: BLE001 (bad input must never crash the server)
            self._report_error(method.__name__, exc)
            return None

    return run


class SurgeonApp:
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

    def _title_text(self) -> str:
        if self.model_error:
            model = f"⚠ **The model could not be loaded:** {self.model_error}"
        elif self.policy is None:
            model = f"Model: {self.model_label} ({self.model_progress or 'loading'}...)"
        else:
            model = f"Model: {self.model_label}"
        return f"### The surgeon's screen\n{self.source.title}  \n{model}"

    def _steps_text(self) -> str:
        lines = []
        marks = self.landmarks
        proposed, corrected = set(marks.proposed), set(marks.corrected)
        for k, name in enumerate(LANDMARK_NAMES):
            done = marks.get(name) is not None
            mark = "✓" if done else "○"
            title = f"{k + 1}. {LANDMARK_TITLES[name]}"
            note = _proposal_note(
                marks.proposal.get(name), name in proposed, name in corrected, done
            )
            if name in marks.carried:
                note += " — *carried over from the last attempt*"
            if name in marks.times and done:
                note += f" ({marks.times[name]:.1f} s)"
            if name == marks.active:
                lines.append(f"→ **{title}** — *click {LANDMARK_HINTS[name]}*{note}")
            else:
                lines.append(f"{mark} {title}{note}")
        return "  \n".join(lines)

    def _proposal_text(self) -> str:
        """The pre-fill in words: what was proposed, what is left, the corrections."""
        if not self.propose:
            return ""
        if self.proposal_error:
            return f"⚠ **No proposal:** {self.proposal_error} — pick the five landmarks."
        marks = self.landmarks
        if not marks.proposal:
            return "Proposing the landmarks..." if self.phase is Phase.LOADING else ""
        filled, left = marks.prefilled, marks.left_open
        words = {n: LANDMARK_TITLES[n].lower() for n in LANDMARK_NAMES}
        parts = [
            f"**Pre-filled from the proposal:** {len(filled)} of {len(LANDMARK_NAMES)} "
            f"landmarks (confidence ≥ {marks.threshold:.2f})."
        ]
        if left:
            parts.append(
                "Left for you (uncertain): "
                + ", ".join(f"{words[n]} ({marks.proposal[n].confidence:.2f})" for n in left)
                + "."
            )
        else:
            parts.append("Check them; correct any with its *Pick again* button.")
        corrected = marks.corrected
        parts.append(
            f"Corrections: **{marks.corrections}**"
            + (f" ({', '.join(words[n] for n in corrected)})" if corrected else "")
            + "."
        )
        return "  \n".join(parts)

    def _robot_text(self) -> str:
        phase = self.phase
        if not self.source.can_execute:
            return "Recorded scene: there is no robot here; the prediction is logged only."
        if phase is Phase.MOVING:
            m = self._motion
            force = m.get("force")
            shown = "" if force is None else f" — {force:.2f} N"
            return f"**The robot is retracting**{shown}. Press Stop to stop it."
        if phase is Phase.PLANNED:
            if self.armed:
                return (
                    "**The robot is armed with this plan.** Press Confirm to retract; Stop, "
                    "Space or Esc stops it."
                )
            block = self._arm_block()
            if block is not None:
                return f"**Not armed:** {block}."
            return "Arming the robot..."
        if phase is Phase.EXECUTED:
            out = self.outcome
            if out is not None and not out.ok:
                cause = f" ({out.stop_cause.replace('_', ' ')})" if out.stop_cause else ""
                return (
                    f"Retraction stopped: {out.stop_reason.replace('_', ' ')}{cause}; the robot "
                    "holds the tissue. **Retry from here** plans again from where the tissue "
                    "is; **Cut** goes on to the next step."
                )
            return "Retraction done: the robot holds the tissue. Cut at the next dissection point."
        if phase is Phase.CUTTING:
            return "Cutting, easing off and grasping again..."
        if phase is Phase.DONE:
            return "The surgery is over."
        return ""

    def _surgery_text(self) -> str:
        rows = []
        for k, r in enumerate(self.log.retractions):
            out = r.get("outcome") or {}
            force = out.get("final_force_N")
            picking = r.get("picking_seconds")
            pred = r.get("prediction") or {}
            proposal = r.get("proposal") or {}
            extra = ""
            if self.propose:
                extra = (
                    f" {len(proposal.get('prefilled', []))} / {r.get('corrections', 0)} |"
                    if proposal
                    else " — |"
                )
            rows.append(
                f"| {k + 1} | {r.get('next_class') or '?'} | "
                f"{'?' if picking is None else f'{picking:.1f}'} |{extra} "
                f"{pred.get('predict_ms', float('nan')):.2f} | {out.get('stop_reason', '—')} | "
                f"{'—' if force is None else f'{force:.2f}'} | "
                f"{'yes' if r.get('cut') else '—'} |"
            )
        if self.propose:
            head = (
                "| # | next | landmarks (s) | proposed / corrected | predict (ms) | stop | "
                "force (N) | cut |\n|---|---|---|---|---|---|---|---|\n"
            )
        else:
            head = "| # | next | landmarks (s) | predict (ms) | stop | force (N) | cut |\n"
            head += "|---|---|---|---|---|---|---|\n"
        where = f"Log: `{self.log.path}`" if self.log.path else "Log: not saved"
        return (head + "\n".join(rows) if rows else "No retraction yet.") + f"\n\n{where}"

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
                self.h_warning.content = _warning_html(self.plan.verdict, self._override_line())
            self.h_robot.content = self._robot_text()
            self.h_surgery.content = self._surgery_text()

    def _say(self, text: str) -> None:
        with self._lock:
            self.message = text
        self._refresh()

    def _report_error(self, where: str, exc: BaseException) -> None:
        text = _message_of(exc)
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

    def _role_text(self, client_id: int) -> str:
        if self.controller == client_id:
            return "**This tab controls the surgery.**"
        if self.controller is None:
            return "This tab is watching; no tab controls (press Take control)."
        return "This tab is watching; another tab controls the surgery."

    @_guarded
    def _on_connect(self, client: Any) -> None:
        with self._lock:
            if self.controller is None:
                self.controller = client.client_id
            handle = client.gui.add_markdown(self._role_text(client.client_id), order=2)
            take = client.gui.add_button("Take control", color="gray", order=3)
            take.visible = self.controller != client.client_id
            self._role_handles[client.client_id] = (handle, take)
            self._aim_camera(client)
            # This tab's line for the stop keys and its identity across a reload.
            token = self.stopline.register(client.client_id)
            client.gui.add_html(
                self.stopline.script_html(token, self.stopline.url(self._page_host())), order=3.5
            )
        take.on_click(lambda event: self._on_take_control(event))
        client.camera.on_update(lambda camera: self._limit_zoom(client))
        self.log.event("tab", f"tab {client.client_id} connected")
        self._update_roles()
        self._rearm()

    @_guarded
    def _on_disconnect(self, client: Any) -> None:
        cid = client.client_id
        with self._lock:
            self._role_handles.pop(cid, None)
            if self.trigger is not None and self.trigger.client_gone(cid):
                self._stopped_by_tab = (self.trigger, None, None)
                self.log.event("safety", f"tab {cid} (controlling) disconnected: trigger stopped")
            if self.controller == cid:
                self._gone_controller = (cid, time.monotonic())
                others = sorted(self._role_handles)
                self.controller = others[0] if others else None
        self.log.event("tab", f"tab {cid} disconnected; control: {self.controller}")
        self._update_roles()

    def _update_roles(self) -> None:
        with self._lock:
            for cid, (handle, take) in list(self._role_handles.items()):
                handle.content = self._role_text(cid)
                take.visible = self.controller != cid

    @_guarded
    def _on_take_control(self, event: Any) -> None:
        with self._lock:
            if self.phase is Phase.MOVING:
                self._notify(event.client, "Not now", "The robot is moving; stop it first.")
                return
            if self.trigger is not None:
                self.trigger.stop("control_passed", f"to tab {event.client_id}")
            self.controller = event.client_id
        self.log.event("tab", f"tab {event.client_id} took control")
        self._update_roles()
        self._rearm()

    def _controls(self, event: Any) -> bool:
        """Whether the event's tab controls; tells it otherwise."""
        if event.client_id == self.controller:
            return True
        self.log.event("watching", f"tab {event.client_id} is watching: its input is ignored")
        self._notify(
            event.client,
            "Watching",
            "This tab is watching; another tab controls the surgery (or press Take control).",
        )
        return False

    # -- the tabs' own line: stop keys, reloads ----------------------------------------------

    def _on_page_message(self, msg: PageMessage) -> None:
        """A message from a tab's script (:mod:`dkmp.gui.stopline`), in the line's thread."""
        if msg.kind == "stop":
            trigger = self.trigger  # read once, no lock: a stop must not wait for anything
            received = time.monotonic()
            if trigger is not None:
                trigger.stop("stop_key", f"{msg.fields.get('key') or 'a key'} on a tab")
                self._stop_received = received
            delay = msg.delay_s
            self.log.event(
                "stop",
                f"stop key {msg.fields.get('key')!r} from a tab"
                + (
                    ""
                    if delay is None
                    else f"; it reached the server {delay * 1e3:.0f} ms after the press"
                )
                + ("" if trigger is not None else "; nothing to stop"),
            )
            self._say("Stopped: the robot holds where it is." if trigger else "Nothing to stop.")
            return
        if msg.kind == "hello":
            self._on_hello(msg)
        elif msg.kind == "bye":
            self.log.event("tab", f"tab {msg.client_id}: its page is closing or reloading")

    def _on_hello(self, msg: PageMessage) -> None:
        """A page loaded; the page it replaced in the same tab, if any: a reload of the
        controlling tab keeps control, and the stop its reload caused is recorded so."""
        previous = msg.fields.get("previous")
        reloaded = False
        with self._lock:
            gone = self._gone_controller
            if (
                previous is not None
                and gone is not None
                and gone[0] == previous
                and time.monotonic() - gone[1] <= RELOAD_WINDOW_S
                and msg.client_id in self._role_handles
            ):
                self._gone_controller = None
                self.controller = msg.client_id
                reloaded = True
                trigger, outcome, entry = self._stopped_by_tab
                if trigger is not None:
                    trigger.reloaded()
                if outcome is not None and outcome.stop_cause == "tab_closed":
                    self.outcome = dataclasses.replace(
                        outcome,
                        stop_cause="tab_reloaded",
                        message=outcome.message.replace(
                            STOP_CAUSES["tab_closed"], STOP_CAUSES["tab_reloaded"]
                        ),
                    )
                    if entry is not None:
                        self.log.update(entry, outcome=self.outcome.to_dict())
                    self.h_outcome.content = "**Outcome record**\n\n" + markdown_table(
                        outcome_rows(self.outcome)
                    )
        if reloaded:
            self.log.event(
                "tab",
                f"the controlling tab was reloaded (now tab {msg.client_id}): it keeps control",
            )
            self._update_roles()
            self._refresh()
            self._rearm()

    def _notify(self, client: Any, title: str, body: str) -> None:
        if client is None:
            return
        try:
            client.add_notification(title, body, auto_close_seconds=4.0, color="yellow")
        except Exception:  # noqa: BLE001 (the tab may be gone)
            pass

    @property
    def view_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Where a tab's view starts: position and target (3,), scene frame.  From the scene
        camera's direction, near enough that the cloud fills most of the view."""
        view, cloud = self.view, self.cloud
        if view is None or cloud is None:
            return None
        target = np.asarray(view.camera_target, float)
        back = np.asarray(view.camera_position, float) - target
        back /= np.linalg.norm(back)
        xyz = cloud[:, :3]
        radius = float(np.percentile(np.linalg.norm(xyz - xyz.mean(axis=0), axis=1), 98))
        distance = radius / math.tan(0.5 * float(view.fov)) / VIEW_FILL
        # Aim to the right of the scene, so it shows in the view's left part (the panel
        # covers the right of the canvas).
        right = np.cross(-back, [0.0, 0.0, 1.0])
        if np.linalg.norm(right) > 1e-9:
            right /= np.linalg.norm(right)
            half_width = math.tan(0.5 * float(view.fov)) * VIEW_ASPECT * distance
            target = target + VIEW_SHIFT * half_width * right
        return target + distance * back, target

    def _aim_camera(self, client: Any) -> None:
        pose = self.view_pose
        if pose is None:
            return
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.fov = float(self.view.fov)
        client.camera.position = tuple(float(v) for v in pose[0])
        client.camera.look_at = tuple(float(v) for v in pose[1])

    def _set_initial_camera(self) -> None:
        """viser's own *Reset View* goes where :meth:`_aim_camera` does (not to its default,
        from which the scene is a speck)."""
        pose = self.view_pose
        if pose is None:
            return
        self.drawer.set_view(*pose)
        camera = self.server.initial_camera
        camera.up = (0.0, 0.0, 1.0)
        camera.fov = float(self.view.fov)
        camera.position = tuple(float(v) for v in pose[0])
        camera.look_at = tuple(float(v) for v in pose[1])

    @_guarded
    def _on_view(self, event: Any) -> None:
        """*View from the camera*: this tab's view back to the scene camera's."""
        if event.client is not None:
            self._aim_camera(event.client)

    def _limit_zoom(self, client: Any) -> None:
        """Keep a tab's view between :data:`ZOOM_LIMITS` of the starting distance: one turn
        of the wheel must not fly into the cloud, nor out to where it is a speck.  Only once
        the tab has taken the scene's view (before, it reports the browser's default camera,
        which the app's aim is about to replace)."""
        pose = self.view_pose
        if pose is None:
            return
        try:
            position = np.asarray(client.camera.position, float)
            target = np.asarray(client.camera.look_at, float)
        except Exception:  # noqa: BLE001 (the tab is gone)
            return
        start = float(np.linalg.norm(pose[0] - pose[1]))
        if client.client_id not in self._in_view:
            if np.linalg.norm(position - pose[0]) > 1e-3 * start:
                return
            self._in_view.add(client.client_id)
        offset = position - target
        distance = float(np.linalg.norm(offset))
        low, high = ZOOM_LIMITS[0] * start, ZOOM_LIMITS[1] * start
        if distance <= 0 or low <= distance <= high:
            return
        clamped = min(max(distance, low), high)
        client.camera.position = tuple(float(v) for v in target + offset * (clamped / distance))

    # -- model ---------------------------------------------------------------------------------

    def _load_model(self, load: Callable[[], Any]) -> None:
        try:
            policy = load()
        except BaseException as exc:  # noqa: BLE001 (shown on the page; the server stays up)
            with self._lock:
                self.model_error = _message_of(exc)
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
                self.proposal, self.proposal_error = None, _message_of(exc)
            self.log.event("proposal", f"step {view.step + 1}: failed: {self.proposal_error}")
            return None
        seconds = time.perf_counter() - t0
        with self._lock:
            self.proposal, self.proposal_error = proposal, None
            self.proposal_seconds = seconds
        low = proposal.low_confidence()
        confident = [n for n in LANDMARK_NAMES if n not in low]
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

    @_guarded
    def _on_scene_click(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if self.cloud is None:
                self._say("The point cloud is still loading; click again in a moment.")
                return
            if self.phase not in (Phase.PICKING, Phase.PLANNED, Phase.EXECUTED):
                self._say(f"Not now: {self.phase.value}.")
                return
            if self.phase is Phase.EXECUTED:
                self._say("The retraction is done: cut at the next dissection point first.")
                return
            if self.landmarks.active is None:
                self._say("All five landmarks are set: press a 'Pick again' button first.")
                return
            camera = ViewCamera.of_client(event.client.camera)
            hit = pick(self.cloud, event.ray_origin, event.ray_direction, camera.focal_px)
            if hit is None:
                self._say(
                    f"Nothing under the cursor (no cloud point within {PICK_RADIUS_PX:.0f} px): "
                    "click on the point cloud."
                )
                return
            name = self.landmarks.place(hit.point)
            self._landmarks_changed(f"Set {LANDMARK_TITLES[name].lower()}.")

    def _landmarks_changed(self, what: str) -> None:
        """After any change of the landmarks: redraw, withdraw a plan, log a correction of a
        proposed landmark, and plan again when all five are set."""
        with self._lock:
            self._generation += 1
            self._changed_at = time.monotonic()
            self._withdraw("the landmarks changed")
            self.drawer.remove("gizmo")
            self._draw_landmarks()
            nxt = self.landmarks.active
            follow = f" Next: click the **{LANDMARK_TITLES[nxt].lower()}**." if nxt else ""
            corrections = self.landmarks.corrections
            corrected = None
            if corrections > self._corrections_logged:
                corrected = self.landmarks.last_changed
                p = self.landmarks.proposal.get(corrected) if corrected else None
                if p is not None:
                    what = (
                        f"Corrected the {LANDMARK_TITLES[corrected].lower()} (proposed with "
                        f"confidence {p.confidence:.2f})."
                    )
            elif corrections < self._corrections_logged:
                corrected = "undo"
            self._corrections_logged = corrections
            self.message = what + follow
            self.phase = Phase.PICKING
        if corrected is not None:
            self.log.event(
                "correction",
                (
                    "a correction undone"
                    if corrected == "undo"
                    else f"{corrected} corrected (proposed; re-picked or moved)"
                )
                + f"; corrections at step {self.source.step + 1}: {corrections}",
            )
        self._refresh()
        self._replan()

    def _withdraw(self, why: str) -> None:
        """Take a shown plan back: clear its drawing, disarm the robot (nothing moved); call
        under the lock.  An override or an acceptance belonged to that plan: gone too."""
        if self.trigger is not None:
            # Armed or not yet (its job still queued): a stopped GuiTrigger never confirms.
            self.trigger.stop("withdrawn", why)
            self.trigger = None
        self.plan = self.attribution = self.refusal = None
        self.validation_error = None
        self.override = False
        self._override_generation = self._accepted_generation = -1
        self.h_override.visible = False
        self.h_override.value = False
        self.h_warning.visible = False
        self.h_accept.visible = False
        self.h_confirm.disabled = True
        self.drawer.remove("prediction")
        self.drawer.remove("feature")
        self.h_prediction.content = "Set the five landmarks first."

    def _change_begins(self, why: str) -> None:
        """Something the plan depends on starts to change (a *Pick again*, a drag): the plan
        is withdrawn and every trigger disarmed now, before the change lands; call under the
        lock."""
        self._generation += 1
        self._changed_at = time.monotonic()
        self._withdraw(why)
        if self.phase is Phase.PLANNED:
            self.phase = Phase.PICKING

    def _landmarks_editable(self) -> bool:
        """Whether a pick, drag, undo or reset may change the landmarks now (call under the
        lock); says why not.  Only while picking or with a plan shown: once confirmed, moving
        or done, the plan the robot runs must not change under it."""
        if self.phase in (Phase.PICKING, Phase.PLANNED):
            return True
        self._say(f"Not now: {self.phase.value}.")
        return False

    def _named_landmark(self, event: Any, what: str) -> str:
        words = {LANDMARK_TITLES[n].split(" ")[0]: n for n in LANDMARK_NAMES}
        name = words.get(event.target.value)
        if name is None:
            raise InputError(f"{what}: unknown landmark {event.target.value!r}")
        return name

    @_guarded
    def _on_repick(self, event: Any) -> None:
        """*Pick again*: the plan is withdrawn now, before the new click."""
        if not self._controls(event):
            return
        name = self._named_landmark(event, "pick again")
        with self._lock:
            if not self._landmarks_editable():
                return
            self._change_begins(f"pick again: {name}")
            self.drawer.remove("gizmo")
            self.landmarks.select(name)
            self._draw_landmarks()
            self.message = f"Click the **{LANDMARK_TITLES[name].lower()}** again."
        self._refresh()

    @_guarded
    def _on_drag(self, event: Any) -> None:
        """*Drag*: a handle on the landmark; the plan goes when the handle is grabbed."""
        if not self._controls(event):
            return
        name = self._named_landmark(event, "drag")
        with self._lock:
            if not self._landmarks_editable():
                return
            point = self.landmarks.get(name)
            if point is None:
                self.message = f"The {LANDMARK_TITLES[name].lower()} is not set yet: click it."
            else:
                self.drawer.handle_for(
                    name,
                    point,
                    lambda client, where: self._on_handle_released(client, where, name),
                    on_grab=lambda client: self._on_handle_grabbed(client, name),
                )
                self.message = (
                    f"Drag the handle of the **{LANDMARK_TITLES[name].lower()}** to move it."
                )
        self._refresh()

    @_guarded
    def _on_handle_grabbed(self, client_id: int, name: str) -> None:
        """The handle of landmark ``name`` was grabbed: the plan goes before the drag lands."""
        if client_id != self.controller:
            return
        self.log.event("drag", f"the handle of {name} was grabbed")
        with self._lock:
            if self._landmarks_editable():
                self._change_begins(f"drag: {name}")
        self._refresh()

    @_guarded
    def _on_handle_released(self, client_id: int, position: np.ndarray, name: str) -> None:
        """The handle of landmark ``name`` was dragged to ``position`` (that landmark moves,
        whichever one the sequence has active)."""
        if client_id != self.controller:
            self._say("A watching tab's drag is ignored.")
            return
        where = np.round(position, 4).tolist()
        self.log.event("drag", f"the handle of {name} was let go at {where}")
        self.move_landmark(name, position)

    @_guarded
    def _on_undo(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if not self._landmarks_editable():
                return
            name = self.landmarks.undo()
            if name is None:
                self._say("Nothing to undo.")
                return
            self._landmarks_changed(f"Undid the change of the {LANDMARK_TITLES[name].lower()}.")

    @_guarded
    def _on_reset(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if not self._landmarks_editable():
                return
            # The clicks and the picking time so far still count (the log's effort).
            if self.proposal is not None and self.landmarks.proposal:
                self.landmarks.prefill(self.proposal, keep_effort=True)  # back to the proposal
                self._corrections_logged = 0
                self._landmarks_changed("Landmarks reset to the proposal.")
            else:
                self.landmarks.clear()
                self._landmarks_changed("Landmarks reset.")

    @_guarded
    def move_landmark(self, name: str, point: Any) -> None:
        """Move landmark ``name`` to the cloud point nearest to ``point`` (3,) (a dragged
        marker; also what a script uses)."""
        with self._lock:
            if self.cloud is None:
                raise InputError("move: the point cloud is not loaded yet")
            if not self._landmarks_editable():
                return
            _, snapped, _ = nearest_point(self.cloud, point)
            self.landmarks.move(name, snapped)
            self._landmarks_changed(f"Moved the {LANDMARK_TITLES[name].lower()}.")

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
            self.log.event("attribution", _message_of(exc))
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
            self.h_warning.content = _warning_html(plan.verdict, self._override_line())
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

    def _arm_block(self) -> str | None:
        """Why the plan shown may not arm the robot now, in words (None: it may).  The one
        place that decides it: the arming, Confirm, the banner and the robot's text read it.
        Call under the lock."""
        plan = self.plan
        if plan is None or self.phase is not Phase.PLANNED:
            return "there is no plan shown"
        if not self.source.can_execute:
            return "a recorded scene has no robot"
        if self.refusal:
            return f"the robot refused this plan ({self.refusal})"
        if self.controller is None:
            return "no tab controls the surgery"
        if not plan.verdict.in_distribution and self._override_generation != self._generation:
            return (
                "the scene is outside the training envelope; the robot is armed only after "
                "you tick the override and confirm it in its dialog"
            )
        if self.landmarks.needs_acceptance and self._accepted_generation != self._generation:
            return "the pre-filled landmarks are not accepted yet (press Accept the landmarks)"
        return None

    @property
    def armed(self) -> bool:
        """The robot waits for Confirm with the plan shown: the trigger is armed and nothing
        the plan depends on has changed since.  What every part of the page shows."""
        with self._lock:
            trigger = self.trigger
            return trigger is not None and trigger.armed and self._arm_block() is None

    def _override_line(self) -> str:
        """The banner's last line, from the same state as everything else."""
        if self._override_generation == self._generation and self.plan is not None:
            if self.armed:
                return "Override confirmed: the robot is armed despite this warning."
            return "Override confirmed: arming the robot despite this warning."
        return "The robot is not armed: tick the override, then confirm it in its dialog."

    @property
    def plan_settled(self) -> bool:
        """Whether the plan of the current landmarks is done with: drawn, and armed if it
        is to be (a validation error settles it too)."""
        with self._lock:
            return self._settled_generation == self._generation

    def _prediction_text(self) -> str:
        plan = self.plan
        parts = [
            direction_text(plan.landmarks, np.asarray(plan.prediction.endpoint)),
            verdict_text(plan.verdict),
            prediction_time_text(plan.predict_seconds, self.scenario),
            f"Endpoint region (calibrated): {1e3 * float(plan.prediction.endpoint_radius):.1f} mm "
            "radius; band: ±2 σ of the ProMP.",
        ]
        if self.plan_shown_seconds is not None:
            parts.append(
                f"On the page {self.plan_shown_seconds:.2f} s after your last change (the "
                f"prediction {plan.predict_seconds * 1e3:.2f} ms of it, the explanation "
                f"{getattr(self, 'attribution_seconds', 0.0) * 1e3:.0f} ms, the drawing the rest)."
            )
        if self.view is not None and self.view.exact is not None:
            err = np.linalg.norm(plan.landmarks - self.view.exact, axis=1) * 1e3
            parts.append(
                "Clicks from the true landmarks (simulation): "
                + ", ".join(f"{n} {e:.1f} mm" for n, e in zip(LANDMARK_NAMES, err))
            )
        if self.attribution is not None:
            parts.append("Why: " + self.attribution.sentence())
        return "  \n".join(parts)

    @_guarded
    def _on_override(self, event: Any) -> None:
        """The override box: ticking it disarms what may be armed and asks, in a dialog that
        names why the scene is outside the envelope, for a second confirmation; only that
        arms the robot, for this plan.  Unticking it disarms."""
        if event.client_id is None:  # the server set the box itself (a withdrawn plan)
            return
        if not self._controls(event):
            return
        with self._lock:
            ticked = bool(self.h_override.value)
            plan, generation = self.plan, self._generation
            if self.trigger is not None:
                self.trigger.stop("withdrawn", "the override was changed")
                self.trigger = None
            self._override_generation = -1
            self.override = False
        self.log.event("override", "override ticked" if ticked else "override cleared")
        self._refresh()
        if ticked and plan is not None and self.phase is Phase.PLANNED:
            self._ask_override(event.client, plan, generation)

    def _ask_override(self, client: Any, plan: Any, generation: int) -> None:
        """The second confirmation of an override, on the tab that ticked it."""
        if client is None:
            return
        reasons = verdict_reasons(plan.verdict)
        modal = client.gui.add_modal("Arm the robot outside the training envelope?")
        with modal:
            client.gui.add_markdown(
                "The model was not trained on scenes like this one:\n\n"
                + "\n".join(f"- {r}" for r in reasons)
                + "\n\nIts prediction may be wrong. Arm the robot with **this** plan anyway? "
                "Any change of the landmarks withdraws it."
            )
            arm = client.gui.add_button("Arm despite the warning", color="red")
            cancel = client.gui.add_button("Cancel", color="gray")

        @arm.on_click
        def _(event: Any) -> None:
            modal.close()
            self._confirm_override(event, generation, reasons)

        @cancel.on_click
        def _(event: Any) -> None:
            modal.close()
            with self._lock:
                self.h_override.value = False
            self.log.event("override", "override cancelled in its dialog")
            self._refresh()

    @_guarded
    def _confirm_override(self, event: Any, generation: int, reasons: list[str]) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if (
                generation != self._generation
                or self.phase is not Phase.PLANNED
                or not self.h_override.value
            ):
                self.message = "The plan changed since the override was ticked: tick it again."
                stale = True
            else:
                self._override_generation = generation
                self.override = True
                plan, stale = self.plan, False
        if stale:
            self._refresh()
            return
        self.log.event("override", "override confirmed despite: " + "; ".join(reasons))
        self._refresh()
        self._arm(plan, generation)

    @_guarded
    def _on_accept(self, event: Any) -> None:
        """*Accept the landmarks*: the surgeon has looked at the pre-filled (or carried over)
        landmarks; the plan on them may now arm the robot."""
        if not self._controls(event):
            return
        with self._lock:
            if self.phase is not Phase.PLANNED or self.plan is None:
                self.message = "Nothing to accept yet."
                plan = None
            else:
                self.landmarks.accept()
                self._accepted_generation = self._generation
                plan, generation = self.plan, self._generation
                block = self._arm_block()
                self.message = "Landmarks accepted." + (
                    " Press Confirm to retract." if block is None else ""
                )
        self._refresh()
        if plan is not None:
            self.log.event("accept", "the pre-filled landmarks were accepted")
            if block is None:
                self._arm(plan, generation)

    # -- execution -----------------------------------------------------------------------------

    def _arm(self, plan: Any, generation: int) -> None:
        with self._lock:
            if self.controller is None or not self.source.can_execute:
                return
            trigger = GuiTrigger(self.controller, on_change=lambda state: self._refresh())
            self.trigger = trigger
        self._submit(self._job_execute, plan, trigger, generation)

    def _job_execute(self, plan: Any, trigger: GuiTrigger, generation: int) -> None:
        with self._lock:
            if generation != self._generation or trigger is not self.trigger:
                return
            allow_ood = self.override
        outcome = self.source.execute(plan, trigger, allow_ood, self._make_watch(trigger))
        held = time.monotonic()
        with self._lock:
            current = generation == self._generation and trigger is self.trigger
            if outcome.stop_cause == "tab_closed" and trigger.stop_cause == "tab_reloaded":
                # The tab came back (a reload) before the executor's record was made.
                outcome = dataclasses.replace(
                    outcome,
                    stop_cause="tab_reloaded",
                    message=outcome.message.replace(
                        STOP_CAUSES["tab_closed"], STOP_CAUSES["tab_reloaded"]
                    ),
                )
            if not outcome.moved:
                if self.trigger is trigger:
                    self.trigger = None
                if current and self.phase is Phase.MOVING:  # confirmed, but nothing moved
                    self.phase = Phase.PLANNED
                if outcome.stop_reason == "refused":
                    if current:
                        self.refusal = outcome.message
                    self.log.event("refused", outcome.message)
                else:  # withdrawn: landmarks changed, tab gone, override off, control passed
                    self.log.event("not_confirmed", f"{outcome.message} ({outcome.stop_cause})")
                self._refresh()
                if current and outcome.stop_reason != "refused":
                    self._rearm()
                return
            self.outcome = outcome
            self.trigger = None
            self.phase = Phase.EXECUTED
            self._cut_asked = False
            if self.propose:  # confirmed and executed: the liver bed's lowest point is known
                self._known_start = np.asarray(plan.landmarks[0], float).copy()
            received, self._stop_received = self._stop_received, None
        if received is not None and outcome.stop_reason == "operator_stop":
            latency = {
                "cause": outcome.stop_cause,
                "server_to_hold_ms": round((held - received) * 1e3, 1),
            }
            self.stop_latencies.append(latency)
            self.log.event(
                "stop",
                f"the robot held {latency['server_to_hold_ms']:.0f} ms after the stop reached "
                "the server",
            )
        self._log_plan(outcome)
        if outcome.stop_cause == "tab_closed":
            with self._lock:
                self._stopped_by_tab = (trigger, outcome, self._entry)
        self._show_outcome(outcome)
        try:  # the scene under tension, as the camera sees it now
            self._show_view(self.source.observe(), new_step=False)
        except Exception as exc:  # noqa: BLE001
            self._report_error("observing after the retraction", exc)

    def _rearm(self) -> None:
        """Arm the robot again with the plan shown (after a tab change withdrew it)."""
        with self._lock:
            plan = self.plan
            if self.trigger is not None or self._arm_block() is not None:
                return
            generation = self._generation
        self._arm(plan, generation)

    def _make_watch(self, trigger: GuiTrigger) -> Callable:
        """The executor's watch: after every control period, in the worker thread.  It paces
        the simulated robot to the wall clock in short sleeps and never once the trigger has
        stopped: the executor sees a stop at its next control period."""
        state = {"wall0": None, "robot0": None, "last": 0.0, "path": [], "t": [], "f": []}
        failed = []

        def watch() -> None:
            # The robot ignores a failing view (dkmp.robot.watched): say so once, on the page
            # and in the log, instead of counting silently.
            try:
                update()
            except Exception as exc:
                if not failed:
                    failed.append(exc)
                    self._report_error("the live view (the retraction goes on)", exc)
                raise

        def update() -> None:
            now = time.perf_counter()
            robot_now = self.source.robot_time()
            if state["wall0"] is None:
                state["wall0"], state["robot0"] = now, robot_now
                with self._lock:
                    self.phase = Phase.MOVING
                self._refresh()
            grasper, force, membrane = self.source.motion()
            state["t"].append(robot_now - state["robot0"])
            state["f"].append(force)
            if now - state["last"] >= 1.0 / MOTION_RATE_HZ:
                state["last"] = now
                state["path"].append(grasper)
                with self._lock:
                    self._motion = {"force": force, "grasper": grasper}
                self.drawer.motion(grasper, np.array(state["path"]), membrane)
                self._plot_force(np.array(state["t"]), np.array(state["f"]))
                self.h_robot.content = self._robot_text()
            if self.realtime and trigger.state() is not TriggerState.STOPPED:
                ahead = (robot_now - state["robot0"]) - (now - state["wall0"])
                if ahead > 0:
                    time.sleep(min(ahead, 0.02))

        return watch

    def _plot_force(self, t: np.ndarray, f: np.ndarray) -> None:
        if len(t) < 2:
            return
        step = max(1, len(t) // 600)  # a few hundred points are enough for the page
        t, f = t[::step], f[::step]
        limit = self.source.force_limit
        self.h_force.data = (t, f, np.full_like(t, float(limit)))
        self.h_force.visible = True

    def _show_outcome(self, outcome: Any) -> None:
        forces = np.linalg.norm(outcome.forces, axis=1)
        if len(outcome.times) >= 2:
            t = outcome.times - outcome.times[0]
            step = max(1, len(t) // 600)
            self.h_force.data = (
                t[::step],
                forces[::step],
                np.full_like(t[::step], outcome.force_limit_N),
            )
            self.h_force.visible = True
            executed = self.source.to_scene(outcome.positions)
            grasper, _, membrane = self.source.motion()
            self.drawer.motion(grasper, executed, membrane)
        self.h_outcome.content = "**Outcome record**\n\n" + markdown_table(outcome_rows(outcome))
        self.message = f"Retraction done: {outcome.stop_reason}."
        self._refresh()

    def _log_plan(self, outcome: Any) -> None:
        with self._lock:
            plan, view = self.plan, self.view
            if plan is None:
                return
            exact = None if view is None else view.exact
            entry = {
                "step": self.source.step + 1,  # counted from 1, as the page says
                "attempt": self._attempt,
                "next_class": None if view is None else view.next_class,
                "landmarks": dict(zip(LANDMARK_NAMES, plan.landmarks.tolist())),
                "exact_landmarks": None
                if exact is None
                else dict(zip(LANDMARK_NAMES, exact.tolist())),
                "click_error_mm": None
                if exact is None
                else dict(
                    zip(LANDMARK_NAMES, (np.linalg.norm(plan.landmarks - exact, axis=1) * 1e3))
                ),
                "picking_seconds": self.landmarks.picking_seconds,
                "seconds_per_landmark": dict(self.landmarks.times),
                "plan_shown_seconds": self.plan_shown_seconds,
                "carried_over": self.landmarks.carried,
                "clicks": self.landmarks.clicks,
                "proposal": self.landmarks.proposal_summary(),
                "corrections": self.landmarks.corrections if self.landmarks.proposal else None,
                "prediction": plan.to_dict(),
                "attribution": None if self.attribution is None else self.attribution.to_dict(),
                "allowed_ood": bool(self.override),
                "outcome": None if outcome is None else outcome.to_dict(),
                "cut": None,
            }
        self._entry = self.log.add_retraction(entry)
        self._refresh()

    @_guarded
    def _on_confirm(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            trigger = self.trigger
            if not self.armed:
                block = self._arm_block()
                self.message = "Nothing to confirm: the robot is not armed" + (
                    f" ({block})." if block else "."
                )
                armed = False
            else:
                armed = True
        if not armed:
            self._refresh()
            return
        with self._lock:
            if trigger is not self.trigger or not self.armed:  # changed in between
                return
            trigger.confirm(event.client_id)
            # From the confirm on, the landmarks and the plan are fixed (no re-pick, drag,
            # undo or reset can withdraw what the robot is about to run).
            self.phase = Phase.MOVING
            self.drawer.remove("gizmo")
            self.message = "Confirmed: the robot retracts."
        self.log.event("confirm", f"tab {event.client_id} confirmed")
        self._refresh()

    @_guarded
    def _on_stop(self, event: Any) -> None:
        with self._lock:
            trigger = self.trigger
        if trigger is None:
            self._say("Nothing to stop.")
            return
        trigger.stop("stop_button")
        with self._lock:
            self._stop_received = time.monotonic()
        self.log.event("stop", f"tab {event.client_id} pressed Stop")
        self._say("Stopped: the robot holds where it is.")

    # -- after a stopped retraction: retry ---------------------------------------------------

    @_guarded
    def _on_retry(self, event: Any) -> None:
        """*Retry from here*: a stopped retraction is planned again from where the tissue is
        now (a new view; the landmarks on the liver and the line carried over to be looked
        at, the grasp picked again where the grasper holds now)."""
        if not self._controls(event):
            return
        with self._lock:
            out = self.outcome
            if self.phase is not Phase.EXECUTED or out is None or out.ok or not out.moved:
                self._say("Nothing to retry: Retry is for a stopped retraction.")
                return
            keep = {n: self.landmarks.get(n) for n in ("start", "left", "right", "next")}
            self.phase = Phase.CUTTING
            self.message = "Observing the scene again..."
            self._attempt += 1
        self.log.event("retry", f"retry {self._attempt} of step {self.source.step + 1}")
        self._refresh()
        self._submit(self._job_retry, keep)

    def _job_retry(self, keep: dict[str, np.ndarray]) -> None:
        # The arm held where the stop left it; the tissue and its controller come to rest in
        # the time a retry takes before the scene is observed again (the simulated robot's
        # hold commands its measured tip, so a retry straight away would start with the
        # arm settling: a force step the executor rightly refuses).
        self.source.settle(RETRY_SETTLE_S)
        self._show_view(self.source.observe(), new_step=True, carry=keep)

    # -- cut and the next step -----------------------------------------------------------------

    @_guarded
    def _on_cut(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if self.phase is not Phase.EXECUTED or self.outcome is None:
                self._say("Nothing to cut: retract first.")
                return
            out = self.outcome
            if not out.ok and not self._cut_asked:
                self._cut_asked = True
                ask = True
            else:
                ask = False
                self.phase = Phase.CUTTING
        if ask:
            self._ask_cut(event.client, out)
            return
        self._refresh()
        self._submit(self._job_cut)

    def _ask_cut(self, client: Any, outcome: Any) -> None:
        """Cut after a stopped retraction: asked once (the tension may not be what the cut
        needs)."""
        if client is None:
            return
        why = outcome.stop_reason.replace("_", " ") + (
            f" ({STOP_CAUSES.get(outcome.stop_cause, outcome.stop_cause)})"
            if outcome.stop_cause
            else f" ({outcome.fault})"
            if outcome.fault
            else ""
        )
        modal = client.gui.add_modal("Cut after a stopped retraction?")
        with modal:
            client.gui.add_markdown(
                f"The retraction ended early: {why}, at {outcome.final_force_N:.2f} N of "
                f"{outcome.force_limit_N} N. The gallbladder may not be under the tension the "
                "cut needs. Cut anyway, or close this and press **Retry from here**."
            )
            cut = client.gui.add_button("Cut anyway", color="orange")
            cancel = client.gui.add_button("Cancel", color="gray")

        @cut.on_click
        def _(event: Any) -> None:
            modal.close()
            self._on_cut(event)

        @cancel.on_click
        def _(event: Any) -> None:
            modal.close()
            with self._lock:
                self._cut_asked = False

    def _job_cut(self) -> None:
        cut = self.source.cut()
        with self._lock:
            self.last_cut = cut
            entry = self._entry
        if entry is not None:
            self.log.update(entry, cut=cut)
        self._say(
            f"Cut: the force went from {cut['force_before_cut_N']:.2f} N to "
            f"{cut['force_after_cut_N']:.2f} N; dissection progress {cut['progress']:.0%}."
        )
        more = self.source.next_step()
        with self._lock:
            self._attempt = 1
        if not more:
            with self._lock:
                self.phase = Phase.DONE
                self.message = "The surgery is over: " + (
                    "the gallbladder is separated."
                    if cut["progress"] >= 1.0
                    else "every planned step is done."
                )
            self.log.event("done", self.message)
            self._refresh()
            return
        self._show_view(self.source.observe(), new_step=True)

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

    def interrupt(self, timeout: float = 30.0) -> bool:
        """The server is interrupted (Ctrl-C, a stop signal): stop the robot, log it, and wait
        until the retraction's record is made (the arm holds); True when it was in time."""
        with self._lock:
            trigger = self.trigger
            moving = self.phase is Phase.MOVING
        if trigger is not None:
            trigger.stop("interrupted")
        self.log.event(
            "interrupted",
            "the server was interrupted" + ("; the robot holds where it is" if moving else ""),
        )
        if self._closed:
            return True
        done = self._worker.submit(lambda: None)  # after the job that runs the motion
        try:
            done.result(timeout=timeout)
        except concurrent.futures.TimeoutError:
            return False
        return True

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


def _proposal_note(p: Proposed | None, proposed: bool, corrected: bool, done: bool) -> str:
    """What the landmark list says of a landmark's proposal ("" without one)."""
    if p is None or (done and not p.filled):
        return ""
    if proposed:
        where = " — carried over from an earlier step" if p.source == "known" else ""
        return f" — *proposed (confidence {p.confidence:.2f})*{where}"
    if corrected:
        return f" — corrected (proposed with confidence {p.confidence:.2f})"
    if p.filled:
        return ""
    if p.point is None:
        return " — *no proposal: click it*"
    return f" — *proposal uncertain (confidence {p.confidence:.2f}): click it*"


def _warning_html(verdict: Any, armed_line: str) -> str:
    """The out-of-distribution warning as a red banner (HTML; the reasons in words,
    escaped), ending with what the robot does (``armed_line``, from the app's one state)."""
    import html

    reasons = "".join(f"<li>{html.escape(r)}</li>" for r in verdict_reasons(verdict))
    return (
        '<div style="background:#c92a2a;color:white;padding:8px 10px;border-radius:4px;'
        'font-size:0.9em"><b>⚠ Outside what the model was trained on.</b>'
        f'<ul style="margin:4px 0 4px 18px;padding:0">{reasons}</ul>'
        f"<i>{html.escape(armed_line)}</i></div>"
    )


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
