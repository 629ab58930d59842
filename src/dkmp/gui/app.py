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
   ``dkmp gui --propose``) a landmark proposer (:mod:`dkmp.proposal`) runs on every new scene
   first: the landmarks it is confident of are set and marked "proposed (confidence 0.xx)",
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
from dkmp.gui.text import (
    direction_text,
    markdown_table,
    outcome_rows,
    picking_time_text,
    prediction_time_text,
    verdict_text,
)
from dkmp.gui.trigger import GuiTrigger
from dkmp.landmarks import LANDMARK_NAMES

#: Largest cloud drawn (and picked from); larger clouds are subsampled with a fixed seed.
DEFAULT_MAX_POINTS = 200_000
#: The live view refreshes the robot's motion this often (Hz, wall clock).
MOTION_RATE_HZ = 10.0
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
#: The cloud's radius fills this fraction of half the view's height at the start.
VIEW_FILL = 0.7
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
        Returns the :class:`dkmp.policy.DKMPPolicy`; called once, in a thread of its own (it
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
    proposer : dkmp.proposal.LandmarkProposer, optional
        What proposes them (default :class:`dkmp.proposal.GeometricProposer`, confidence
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
        self._entry: int | None = None  # log index of the current retraction
        self._motion: dict[str, Any] = {}
        self._errors: list[str] = []
        self.propose = bool(propose) or proposer is not None
        if self.propose and proposer is None:
            from dkmp.proposal import GeometricProposer

            proposer = GeometricProposer()
        self.proposer: Any = proposer
        self.proposal: Any = None  # the current scene's proposal (dkmp.proposal.Proposal)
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
        self.server.gui.configure_theme(
            control_width="large", show_share_button=False, show_logo=False
        )
        self.drawer = SceneDrawer(self.server.scene)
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
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        shown = f"[{shown}]" if ":" in shown else shown
        return f"http://{shown}:{self.port}"

    # -- the panel -----------------------------------------------------------------------------

    def _build_panel(self) -> None:
        gui = self.server.gui
        self.h_title = gui.add_markdown(self._title_text(), order=1)
        with gui.add_folder("Landmarks", order=10):
            self.h_steps = gui.add_markdown("", order=11)
            self.h_repick = gui.add_button_group(
                "Pick again", [LANDMARK_TITLES[n].split(" ")[0] for n in LANDMARK_NAMES], order=12
            )
            self.h_undo = gui.add_button("Undo", order=13, color="gray", disabled=True)
            self.h_reset = gui.add_button("Reset landmarks", order=14, color="gray")
            self.h_proposal = gui.add_markdown("", order=14.5, visible=self.propose)
            self.h_message = gui.add_markdown("", order=15)
            self.h_time = gui.add_markdown(picking_time_text(None, self.scenario), order=16)
        with gui.add_folder("Prediction", order=20):
            self.h_warning = gui.add_html("", order=20.5, visible=False)
            self.h_prediction = gui.add_markdown("Set the five landmarks first.", order=21)
            self.h_override = gui.add_checkbox(
                "Override the warning",
                hint="The scene is outside the training envelope: arm the robot anyway",
                initial_value=False,
                visible=False,
                order=22,
            )
        with gui.add_folder("Robot", order=30):
            self.h_robot = gui.add_markdown("", order=31)
            self.h_confirm = gui.add_button("Confirm", color="green", disabled=True, order=32)
            self.h_stop = gui.add_button("Stop", color="red", disabled=True, order=33)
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
                aspect=2.0,
                visible=False,
                order=34,
            )
            self.h_outcome = gui.add_markdown("", order=35)
            self.h_cut = gui.add_button(
                "Cut at the next dissection point", color="orange", disabled=True, order=36
            )
        with gui.add_folder("Surgery", order=40):
            self.h_surgery = gui.add_markdown("", order=41)
        with gui.add_folder("Camera image", order=50, expand_by_default=False):
            self.h_image = gui.add_image(np.zeros((36, 64, 3), np.uint8), order=51)
        self.h_repick.on_click(self._on_repick)
        self.h_undo.on_click(self._on_undo)
        self.h_reset.on_click(self._on_reset)
        self.h_override.on_update(self._on_override)
        self.h_confirm.on_click(self._on_confirm)
        self.h_stop.on_click(self._on_stop)
        self.h_cut.on_click(self._on_cut)
        self._refresh()

    def _title_text(self) -> str:
        if self.model_error:
            model = f"⚠ **The model could not be loaded:** {self.model_error}"
        elif self.policy is None:
            model = f"Model: {self.model_label} (loading...)"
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
            if self.refusal:
                return f"⚠ The robot refuses this plan: {self.refusal}"
            if self.trigger is not None and self.trigger.armed:
                return "The robot is armed with this plan. **Press Confirm** to retract."
            if self.plan is not None and not self.plan.verdict.in_distribution:
                return "Confirm is blocked: the scene is outside the training envelope."
            return "Preparing the robot..."
        if phase is Phase.EXECUTED:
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
            armed = self.trigger is not None and self.trigger.armed
            self.h_confirm.disabled = not (self.phase is Phase.PLANNED and armed)
            self.h_stop.disabled = self.phase is not Phase.MOVING and not armed
            moved = self.outcome is not None and self.outcome.moved
            self.h_cut.disabled = not (self.phase is Phase.EXECUTED and moved)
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
        return f"This tab is watching; tab {self.controller} controls."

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
        take.on_click(lambda event: self._on_take_control(event))
        self.log.event("tab", f"tab {client.client_id} connected")
        self._update_roles()
        self._rearm()

    @_guarded
    def _on_disconnect(self, client: Any) -> None:
        cid = client.client_id
        with self._lock:
            self._role_handles.pop(cid, None)
            if self.trigger is not None and self.trigger.client_gone(cid):
                self.log.event("safety", f"tab {cid} (controlling) disconnected: trigger stopped")
            if self.controller == cid:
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
                self.trigger.stop("control passed to another tab")
            self.controller = event.client_id
        self.log.event("tab", f"tab {event.client_id} took control")
        self._update_roles()
        self._rearm()

    def _controls(self, event: Any) -> bool:
        """Whether the event's tab controls; tells it otherwise."""
        if event.client_id == self.controller:
            return True
        self._notify(
            event.client,
            "Watching",
            f"This tab is watching; tab {self.controller} controls (or press Take control).",
        )
        return False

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

    def _show_view(self, view: Any, new_step: bool) -> None:
        proposal = self._propose(view) if new_step and self.propose else None
        cloud = view.cloud
        if len(cloud) > self.max_points:
            keep = np.random.default_rng(0).choice(len(cloud), self.max_points, replace=False)
            cloud = cloud[np.sort(keep)]
        with self._lock:
            self.view, self.cloud = view, cloud
            self.drawer.cloud(cloud)
            if view.image is not None:
                self.h_image.image = view.image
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
                name = self.landmarks.active
                if proposal is None:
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
        """Take a shown plan back: clear its drawing, disarm the robot (nothing moved)."""
        if self.trigger is not None:
            # Armed or not yet (its job still queued): a stopped GuiTrigger never confirms.
            self.trigger.stop(why)
            self.trigger = None
        self.plan = self.attribution = self.refusal = None
        self.validation_error = None
        self.override = False
        self.h_override.visible = False
        self.h_override.value = False
        self.h_warning.visible = False
        self.drawer.remove("prediction")
        self.drawer.remove("feature")
        self.h_prediction.content = "Set the five landmarks first."

    def _landmarks_editable(self) -> bool:
        """Whether a pick, drag, undo or reset may change the landmarks now (call under the
        lock); says why not.  Only while picking or with a plan shown: once confirmed, moving
        or done, the plan the robot runs must not change under it."""
        if self.phase in (Phase.PICKING, Phase.PLANNED):
            return True
        self._say(f"Not now: {self.phase.value}.")
        return False

    @_guarded
    def _on_repick(self, event: Any) -> None:
        if not self._controls(event):
            return
        words = {LANDMARK_TITLES[n].split(" ")[0]: n for n in LANDMARK_NAMES}
        name = words.get(event.target.value)
        if name is None:
            raise InputError(f"pick again: unknown landmark {event.target.value!r}")
        with self._lock:
            if not self._landmarks_editable():
                return
            self.landmarks.select(name)
            self._draw_landmarks()
            point = self.landmarks.get(name)
            if point is not None:
                self.drawer.handle_for(
                    name, point, lambda client, where: self._on_handle_released(client, where, name)
                )
            self.message = f"Click the **{LANDMARK_TITLES[name].lower()}** again" + (
                ", or drag its handle." if point is not None else "."
            )
        self._refresh()

    @_guarded
    def _on_handle_released(self, client_id: int, position: np.ndarray, name: str) -> None:
        """The handle of landmark ``name`` was dragged to ``position`` (that landmark moves,
        whichever one the sequence has active)."""
        if client_id != self.controller:
            self._say(f"Tab {client_id} is watching: its drag is ignored.")
            return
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
                self.h_prediction.content = f"⚠ **These landmarks are not valid:** {exc}"
                self.message = "Pick the landmark the message names again (or undo)."
            self.log.event("validation", str(exc))
            self._refresh()
            return
        plan = self.source.plan(self.policy, points)
        attribution = None
        try:
            attribution = self.policy.explain(points)
        except Exception as exc:  # noqa: BLE001 (the arrows are drawn without emphasis)
            self.log.event("attribution", _message_of(exc))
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
            self.h_prediction.content = self._prediction_text()
            inside = plan.verdict.in_distribution
            self.h_override.visible = not inside and self.source.can_execute
            self.h_warning.content = _warning_html(plan.verdict)
            self.h_warning.visible = not inside
            self.message = "Check the prediction." + (
                " Press Confirm to retract." if inside and self.source.can_execute else ""
            )
        self._refresh()
        if self.source.kind == "recorded":
            self._log_plan(None)
        elif inside or self.override:
            self._arm(plan, generation)

    def _prediction_text(self) -> str:
        plan = self.plan
        parts = [
            direction_text(plan.landmarks, np.asarray(plan.prediction.endpoint)),
            verdict_text(plan.verdict),
            prediction_time_text(plan.predict_seconds, self.scenario),
            f"Endpoint region (calibrated): {1e3 * float(plan.prediction.endpoint_radius):.1f} mm "
            "radius; band: ±2 σ of the ProMP.",
        ]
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
        if not self._controls(event):
            return
        with self._lock:
            self.override = bool(self.h_override.value)
            plan, generation = self.plan, self._generation
            if not self.override and self.trigger is not None:
                self.trigger.stop("override withdrawn")
                self.trigger = None
        self.log.event("override", f"override {'set' if self.override else 'cleared'}")
        self._refresh()
        if self.override and plan is not None and self.phase is Phase.PLANNED:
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
        outcome = self.source.execute(plan, trigger, allow_ood, self._make_watch())
        with self._lock:
            current = generation == self._generation and trigger is self.trigger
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
                    self.log.event("not_confirmed", f"{outcome.message} ({trigger.stop_cause})")
                self._refresh()
                if current and outcome.stop_reason != "refused":
                    self._rearm()
                return
            self.outcome = outcome
            self.trigger = None
            self.phase = Phase.EXECUTED
            if self.propose:  # confirmed and executed: the liver bed's lowest point is known
                self._known_start = np.asarray(plan.landmarks[0], float).copy()
        self._log_plan(outcome)
        self._show_outcome(outcome)
        try:  # the scene under tension, as the camera sees it now
            self._show_view(self.source.observe(), new_step=False)
        except Exception as exc:  # noqa: BLE001
            self._report_error("observing after the retraction", exc)

    def _rearm(self) -> None:
        """Arm the robot again with the plan shown (after a tab change withdrew it)."""
        with self._lock:
            plan = self.plan
            if (
                plan is None
                or self.phase is not Phase.PLANNED
                or self.trigger is not None
                or self.refusal is not None
                or not (plan.verdict.in_distribution or self.override)
            ):
                return
            generation = self._generation
        self._arm(plan, generation)

    def _make_watch(self) -> Callable:
        """The executor's watch: after every control period, in the worker thread."""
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
            if self.realtime:
                ahead = (robot_now - state["robot0"]) - (now - state["wall0"])
                if ahead > 0:
                    time.sleep(min(ahead, 0.1))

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
                "step": self.source.step,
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
                "clicks": self.landmarks.clicks,
                "proposal": self.landmarks.proposal_summary(),
                "corrections": self.landmarks.corrections if self.landmarks.proposal else None,
                "prediction": plan.to_dict(),
                "attribution": None if self.attribution is None else self.attribution.to_dict(),
                "allowed_ood": bool(self.override),
                "controlling_tab": self.controller,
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
            if self.phase is not Phase.PLANNED or trigger is None or not trigger.armed:
                self._say("Nothing to confirm: the robot is not armed.")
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
        trigger.stop(f"the Stop button of tab {event.client_id}")
        self.log.event("stop", f"tab {event.client_id} pressed Stop")
        self._say("Stopped: the robot holds where it is.")

    # -- cut and the next step -----------------------------------------------------------------

    @_guarded
    def _on_cut(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if self.phase is not Phase.EXECUTED or self.outcome is None:
                self._say("Nothing to cut: retract first.")
                return
            self.phase = Phase.CUTTING
        self._refresh()
        self._submit(self._job_cut)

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

    def close(self) -> None:
        """Stop any motion, the worker and the server; save the log."""
        if self._closed:
            return
        with self._lock:
            self._closed = True
            self._generation += 1  # queued plans and executions are dropped
            if self.trigger is not None:
                self.trigger.stop("the server is closing")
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


def _warning_html(verdict: Any) -> str:
    """The out-of-distribution warning as a red banner (HTML; the reason escaped)."""
    import html

    why = verdict.message().removeprefix("outside the training envelope: ")
    return (
        '<div style="background:#c92a2a;color:white;padding:8px 10px;border-radius:4px;'
        'font-size:0.9em"><b>⚠ Outside what the model was trained on.</b><br>'
        f"{html.escape(why)}<br><i>The robot is not armed unless you override.</i></div>"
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
