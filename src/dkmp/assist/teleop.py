"""Teleoperated recording of demonstrations on the simulated Panda (``dkmp teleop``).

The paper's demonstrations were recorded by teleoperation with a gamepad (Sec. III.B-C).  Here
an operator drives the simulated Panda that holds the gallbladder in the surgical scene
(:class:`dkmp.assist.assisted.AssistedSurgery`: one continuous dissection), and every
retraction is recorded as a demonstration of the dataset format, with the image and the point
cloud taken at its start and the landmarks clicked on that cloud (the click-noise model of the
simulated datasets), and appended to the output file one atomic commit at a time
(:class:`dkmp.data.append.DatasetAppender`).

The operator speaks in *actions* (:data:`ACTIONS`), from the keyboard (:data:`KEYS`, a
terminal in cbreak mode), from a gamepad (:class:`dkmp.assist.gamepad.GamepadInput`) or
from a script (:func:`parse_script`: one action per line, for tests and for replaying a
session).  While a retraction runs, the motion actions change the grasper's commanded velocity
in the scene frame (x to the patient's left/right, y cranial, z ventral) in steps of
``speed_step``; a gamepad's sticks instead set it continuously (the :data:`VELOCITY` command:
a fraction of the speed limit, proportional to the deflection).  The velocity follows within
the scenario's acceleration and speed limits, and the force-limited executor
(:meth:`dkmp.robot.control.executor.Executor.run`, the one safety code of demonstrations and
assistance) streams it: at the force limit the retraction stops and is saved; a fault discards
it.

A session: choose the next dissection point (``point-left``/``-middle``/``-right`` draw one in
that third of the line, ``point-prev``/``point-next`` move it by 5 % of the line), ``start`` a
retraction, steer, ``end`` it (saved) or ``discard`` it, ``cut`` at the next point (as often as
wanted), ``regrasp`` (ease off, let go, grasp the free gallbladder again), and so on until
``quit``.  The demonstrations are recorded at 25 Hz like the simulated datasets'.
"""

from __future__ import annotations

import os
import select
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.errors import InputError

#: What the operator can do, with what it does.
ACTIONS: dict[str, str] = {
    "point-left": "next dissection point: a random point in the left third of the line",
    "point-middle": "... in the middle third",
    "point-right": "... in the right third",
    "point-prev": "move the next dissection point 5 % of the line to the left",
    "point-next": "move it 5 % to the right",
    "start": "take the image and point cloud, click the landmarks, start a retraction",
    "left": "velocity step to the patient's left (-x)",
    "right": "velocity step to the right (+x)",
    "cranial": "velocity step cranially (+y, away from the neck)",
    "caudal": "velocity step caudally (-y)",
    "up": "velocity step ventrally (+z, lifting)",
    "down": "velocity step dorsally (-z)",
    "stop": "velocity to zero (hold; the retraction goes on)",
    "end": "end the retraction and save it as a demonstration",
    "discard": "end the retraction without saving it",
    "cut": "the surgeon cuts at the next dissection point",
    "regrasp": "ease off, let go, grasp the free gallbladder again",
    "wait": "(scripts) let SECONDS pass: 'wait 1.5'",
    "quit": "end the session",
}
#: Keyboard keys of the actions (single characters; Enter ends a retraction).
KEYS: dict[str, str] = {
    "1": "point-left",
    "2": "point-middle",
    "3": "point-right",
    "[": "point-prev",
    "]": "point-next",
    "r": "start",
    "a": "left",
    "d": "right",
    "w": "cranial",
    "s": "caudal",
    "e": "up",
    "q": "down",
    " ": "stop",
    "\r": "end",
    "\n": "end",
    "x": "discard",
    "c": "cut",
    "g": "regrasp",
    "\x1b": "quit",
    "Q": "quit",
}
#: Direction (scene frame) of each motion action.
MOTION: dict[str, tuple[float, float, float]] = {
    "left": (-1.0, 0.0, 0.0),
    "right": (1.0, 0.0, 0.0),
    "cranial": (0.0, 1.0, 0.0),
    "caudal": (0.0, -1.0, 0.0),
    "up": (0.0, 0.0, 1.0),
    "down": (0.0, 0.0, -1.0),
}
#: Recording rate of the demonstrations (Hz), as the simulated datasets'.
SAMPLE_RATE = 25.0
#: Seconds the paced simulation may fall behind the wall clock before the lag is dropped
#: rather than caught up (``TeleopSession._pace``).
MAX_LAG = 0.1
#: The continuous velocity command of a gamepad (not a script action): ``Command(VELOCITY,
#: velocity=(x, y, z))`` sets the commanded velocity to that fraction of the guide's speed
#: limit, in the scene frame (a vector longer than 1 is shortened to 1).
VELOCITY = "velocity"
#: Actions the session acts on outside the guide: a source hands out none after one of them in
#: the same poll, so that the commands after it reach the retraction it starts (or not).
SESSION_ACTIONS = frozenset({"start", "end", "discard", "regrasp", "cut", "quit"})


@dataclass(frozen=True)
class Command:
    """One action, with its argument (seconds for ``wait``; the velocity fraction for
    :data:`VELOCITY`)."""

    action: str
    seconds: float = 0.0
    velocity: tuple[float, float, float] | None = None


def parse_script(lines: Iterable[str], where: str = "script") -> list[Command]:
    """Commands from lines ``ACTION [SECONDS]`` (``#`` starts a comment; blank lines skipped).

    Raises
    ------
    InputError
        An unknown action or a bad number, naming the line.
    """
    out = []
    for number, raw in enumerate(lines, 1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.split()
        action = parts[0]
        if action not in ACTIONS:
            raise InputError(
                f"{where} line {number}: unknown action {action!r}; expected one of "
                f"{', '.join(ACTIONS)}"
            )
        seconds = 0.0
        if action == "wait":
            try:
                seconds = float(parts[1]) if len(parts) == 2 else float("nan")
            except ValueError:
                seconds = float("nan")
            if not (np.isfinite(seconds) and 0 < seconds <= 600):
                raise InputError(f"{where} line {number}: expected 'wait SECONDS' (0..600)")
        elif len(parts) > 1:
            raise InputError(f"{where} line {number}: {action} takes no argument")
        out.append(Command(action, seconds))
    return out


class ScriptInput:
    """Commands from a list, as fast as the simulation runs.  ``wait`` holds the next commands
    back until that much simulation time has passed."""

    interactive = False
    name = "script"

    def __init__(self, commands: Iterable[Command]) -> None:
        self.commands = deque(commands)
        self._until: float | None = None

    def poll(self, now: float) -> list[Command]:
        """Commands due at simulation time ``now`` (s)."""
        out = []
        while self.commands:
            if self._until is not None:
                if now < self._until:
                    break
                self._until = None
            command = self.commands.popleft()
            if command.action == "wait":
                self._until = now + command.seconds
                continue
            out.append(command)
            if command.action in SESSION_ACTIONS:
                break  # let the session act on it before reading on
        return out

    @property
    def exhausted(self) -> bool:
        return not self.commands and self._until is None


def key_actions(typed: str) -> list[str]:
    """The actions of the keys in ``typed`` (what one read of the terminal returned).

    A terminal sends an arrow or function key as an escape sequence (``ESC [ A``, ``ESC O P``,
    ...): such a sequence is skipped as a whole, so that only a lone Esc quits.
    """
    actions, i = [], 0
    while i < len(typed):
        key = typed[i]
        if key == "\x1b" and i + 1 < len(typed) and typed[i + 1] in "[O":
            i += 2
            # Parameters and intermediates, up to and including the final byte (@..~).
            while i < len(typed) and not ("@" <= typed[i] <= "~" and typed[i] != "["):
                i += 1
            i += 1
            continue
        if key in KEYS:
            actions.append(KEYS[key])
        i += 1
    return actions


class KeyboardInput:
    """Key presses from a terminal (cbreak mode, restored on :meth:`close`), mapped by
    :data:`KEYS`.

    Raises
    ------
    InputError
        Standard input is not a terminal.
    """

    interactive = True
    exhausted = False
    name = "keyboard"

    def __init__(self, stream=None) -> None:
        import termios
        import tty

        self.stream = stream or sys.stdin
        if not self.stream.isatty():
            raise InputError("keyboard input: standard input is not a terminal; give --script FILE")
        self.fd = self.stream.fileno()
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)

    def poll(self, now: float) -> list[Command]:
        data = ""
        while select.select([self.fd], [], [], 0)[0]:
            chunk = os.read(self.fd, 64)
            if not chunk:
                break
            data += chunk.decode(errors="replace")
        return [Command(action) for action in key_actions(data)]

    def close(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)


class TeleopGuide:
    """The operator's velocity as a :class:`dkmp.robot.control.executor.Guide`: one target per
    control period, the velocity stepping towards the commanded one within the acceleration
    limit and below the speed limit.  Ends on ``end``/``discard``/``quit`` (``self.ending``).

    Parameters
    ----------
    session : TeleopSession
        Polled for the operator's commands every control period.
    rotation : ndarray, shape (3, 3)
        Base ← scene rotation (the operator steers in the scene frame).
    max_speed, max_acceleration : float
        m/s and m/s²; the speed stays 5 % below ``max_speed``.
    speed_step : float
        Velocity change (m/s) of one motion action (a :data:`VELOCITY` command sets the velocity
        instead, as a fraction of the speed limit).
    """

    end_reason = "goal_reached"

    def __init__(
        self,
        session: TeleopSession,
        rotation: np.ndarray,
        max_speed: float,
        max_acceleration: float,
        speed_step: float,
    ) -> None:
        self.session, self.rotation = session, np.asarray(rotation, float)
        self.max_speed, self.max_acceleration = 0.95 * max_speed, max_acceleration
        self.speed_step = speed_step
        self.progress, self.reached_end = 0.0, False
        self.wanted = np.zeros(3)  # scene frame
        self.velocity = np.zeros(3)
        self.ending: str | None = None

    def begin(self, tool: np.ndarray, dt: float) -> None:
        # From where the controller holds the tool, not the measured tip (micrometres off under
        # load): a first target at the measured tip would jolt the arm (see
        # dkmp.assist.assisted).
        self.point, self.dt = self.session.surgery.held_position(), dt

    def next_target(self, position: np.ndarray, force: np.ndarray) -> np.ndarray | None:
        for command in self.session.poll_during_retraction(force):
            if command.action in MOTION:
                self.wanted = self.wanted + self.speed_step * np.asarray(MOTION[command.action])
                speed = float(np.linalg.norm(self.wanted))
                if speed > self.max_speed:
                    self.wanted *= self.max_speed / speed
            elif command.action == VELOCITY:
                fraction = np.asarray(command.velocity, float)
                norm = float(np.linalg.norm(fraction))
                if not np.isfinite(norm):
                    fraction, norm = np.zeros(3), 0.0
                self.wanted = self.max_speed * (fraction / max(norm, 1.0))
            elif command.action == "stop":
                self.wanted = np.zeros(3)
            elif command.action in ("end", "discard", "quit"):
                self.ending = command.action
        if self.ending is not None:
            return None
        change = self.wanted - self.velocity
        step = self.max_acceleration * self.dt
        norm = float(np.linalg.norm(change))
        self.velocity = self.velocity + (change if norm <= step else change * step / norm)
        move = self.rotation @ self.velocity * self.dt
        self.point = self.point + move
        self.progress += float(np.linalg.norm(move))
        return self.point.copy()

    def end_message(self, force: float) -> str:
        return f"the operator ended the retraction ({self.ending}) at {force:.2f} N"


class TeleopSession:
    """A teleoperation session on one simulated surgery (see the module docstring).

    Parameters
    ----------
    scenario : str
    out : path-like
        Dataset file the demonstrations are appended to (created if missing).
    source : ScriptInput, KeyboardInput or GamepadInput
        Polled for commands (``poll(now)``, ``interactive``, ``exhausted``, ``name``).
    seed : int
        Draws the surgery (specimen placement, grasps, lighting, the clicks).
    view : callable, optional
        ``view(session, event)`` is called with a short event text whenever something happens
        and about every ``view_period`` seconds of simulation time while a retraction runs
        (a status line, a PNG snapshot, a viewer window).
    speed_step : float
        Velocity change (m/s) per motion action.
    drop_split : bool
        Append to a file that stores a split (removing it; see :mod:`dkmp.data.append`).
    realtime : bool
        Pace the simulation to the wall clock (default: when the source is interactive).
    """

    def __init__(
        self,
        scenario: str,
        out: str | os.PathLike,
        source: Any,
        seed: int = 0,
        view: Callable[[TeleopSession, str], None] | None = None,
        view_period: float = 0.5,
        speed_step: float = 0.005,
        drop_split: bool = False,
        realtime: bool | None = None,
    ) -> None:
        from dkmp._validate import check_real
        from dkmp.assist.assisted import AssistedSurgery
        from dkmp.data.append import DatasetAppender

        self.speed_step = check_real("speed_step", speed_step, 0.0, 0.05, low_inclusive=False)
        self.source = source
        self.view = view or (lambda session, event: None)
        self.view_period = view_period
        self.realtime = source.interactive if realtime is None else bool(realtime)
        self.writer = DatasetAppender(
            out,
            metadata={"source": "dkmp teleop", "scenario": scenario, "simulated": True},
            drop_split=drop_split,
        )
        self.surgery = AssistedSurgery(scenario, seed=seed, steps=300, start_progress=0.0)
        self.scenario = scenario
        self.saved: list[int] = []
        self.discarded = 0
        self.last_force = np.zeros(3)
        self.recording = False
        self.quit = False
        self._rng = np.random.default_rng([seed, 23])
        self._wall0: float | None = None
        self._sim0 = 0.0
        self._last_view = -np.inf
        self.view(self, "ready")

    # -- the loop -----------------------------------------------------------------------------

    @property
    def scene(self):
        return self.surgery.scene

    def run(self) -> list[int]:
        """Act on the operator's commands until ``quit`` (or the end of a script); returns the
        indices of the saved demonstrations in the file."""
        try:
            while not self.quit:
                commands = self.source.poll(self.scene.time)
                for command in commands:
                    self._act(command)
                    if self.quit:
                        break
                if not commands:
                    if self.source.exhausted:
                        break
                    self._idle()
        finally:
            self.surgery.close()
        self.view(self, "session ended")
        return self.saved

    def _idle(self) -> None:
        """Nothing to do: hold (the physics goes on) for one control period, or wait a little
        for the next key."""
        self.surgery.robot.step()
        self._pace()

    def _pace(self) -> None:
        """Keep the simulation at wall-clock speed: sleep while it is ahead.  When it falls
        behind by more than :data:`MAX_LAG` (a slow step, a busy machine), the lag is dropped
        instead of caught up: catching up would run the scene, and the arm under the
        operator's held key, faster than real time until it had."""
        if not self.realtime:
            return
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0, self._sim0 = now, self.scene.time
        ahead = (self.scene.time - self._sim0) - (now - self._wall0)
        if ahead > 0:
            time.sleep(min(ahead, 0.05))
        elif ahead < -MAX_LAG:
            self._wall0, self._sim0 = now, self.scene.time

    def _act(self, command: Command) -> None:
        a = command.action
        if a.startswith("point-"):
            self._move_point(a)
        elif a == "start":
            self._retract()
        elif a == "cut":
            info = self.surgery.cut()
            self.view(
                self,
                f"cut: {len(info['cut_vertices'])} attachment vertices released, "
                f"{100 * info['progress']:.0f} % dissected",
            )
        elif a == "regrasp":
            if not self.surgery.next_step():
                self.view(self, "the gallbladder is separated (or the plan ended): quit")
                self.quit = True
            else:
                self.view(self, f"grasped again (step {self.surgery.step + 1})")
        elif a == "quit":
            self.quit = True
        # Motion and end actions outside a retraction do nothing.

    def _move_point(self, action: str) -> None:
        from dkmp.sim.dissection import CLASS_RANGES

        s = self.scene.next_s
        if action == "point-prev":
            s = max(0.0, s - 0.05)
        elif action == "point-next":
            s = min(1.0, s + 0.05)
        else:
            lo, hi = CLASS_RANGES[action.split("-", 1)[1]]
            s = float(self._rng.uniform(lo, hi))
        self.surgery.set_next_point(s)
        self.view(self, f"next dissection point at {s:.2f} ({self.scene.next_class()})")

    def poll_during_retraction(self, force: np.ndarray) -> list[Command]:
        """The operator's commands for the running retraction (called by the guide every
        control period); keeps the view and the pace."""
        self.last_force = np.asarray(force, float)
        now = self.scene.time
        if now - self._last_view >= self.view_period:
            self._last_view = now
            self.view(self, "retracting")
        self._pace()
        return self.source.poll(now)

    def _retract(self) -> None:
        from dkmp.robot.control.trigger import AutoTrigger

        surgery = self.surgery
        obs = surgery.observe()
        clicked, clicked_ok = surgery.click(obs)
        state = surgery.state()
        rotation = surgery.base_from_scene.rotation
        guide = TeleopGuide(
            self,
            rotation,
            surgery.safety.max_speed,
            surgery.safety.max_acceleration,
            self.speed_step,
        )
        self.recording = True
        self.last_force = self.scene.tissue_force()
        self.view(self, f"retraction started (next point {obs.next_class})")
        outcome = surgery.run_guide(guide, AutoTrigger())
        self.recording = False
        if guide.ending == "quit":
            self.quit = True
        keep = outcome.stop_reason in ("force_limit", "goal_reached") and guide.ending != "discard"
        if not keep or guide.ending == "quit":
            self.discarded += 1
            self.view(self, f"retraction discarded: {outcome.summary()}")
            return
        demo = self._demonstration(outcome, obs, clicked, clicked_ok, state)
        if demo is None:
            self.discarded += 1
            self.view(self, "retraction discarded: it did not move")
            return
        index = self.writer.append(demo)
        self.saved.append(index)
        self.view(self, f"saved demonstration {index}: {outcome.summary()}")

    def _demonstration(self, outcome, obs, clicked, clicked_ok, state):
        """The retraction as a dataset record (scene frame, 25 Hz), or None if it is too
        short."""
        from dkmp.data import Demonstration

        surgery = self.surgery
        times = outcome.times - outcome.times[0]
        every = max(1, int(round(1.0 / (SAMPLE_RATE * surgery.robot.control_period))))
        keep = np.unique(np.r_[np.arange(0, len(times), every), len(times) - 1])
        if len(keep) < 3:
            return None
        rot = surgery.base_from_scene.rotation
        positions = surgery.to_scene(outcome.positions[keep])
        forces = outcome.forces[keep] @ rot  # base → scene (rows: f_scene = R^T f_base)
        summary = {k: v for k, v in outcome.to_dict().items() if not isinstance(v, list)}
        extra = {
            **state,
            "teleoperated": True,
            "input": getattr(
                self.source, "name", "keyboard" if self.source.interactive else "script"
            ),
            "stop_reason": outcome.stop_reason,
            "force_limit": surgery.safety.force_limit,
            "landmarks_clicked": bool(clicked_ok),
            "outcome": summary,
            "simulated": True,
        }
        return Demonstration(
            time=times[keep].astype(np.float64),
            positions=positions.astype(np.float64),
            forces=forces.astype(np.float64),
            landmarks=np.asarray(clicked, np.float64),
            next_class=obs.next_class,
            scenario=self.scenario,
            specimen=self.surgery.plan.specimen,
            image=obs.frame.rgb,
            point_cloud=obs.cloud,
            segmentation=obs.frame.segmentation,
            extra=extra,
            landmarks_exact=np.asarray(obs.exact, np.float64),
        )

    # -- for the views ------------------------------------------------------------------------

    def status(self) -> str:
        """One line: step, next point, force, displacement, saved demonstrations."""
        scene = self.scene
        f = (
            float(np.linalg.norm(self.last_force))
            if self.recording
            else float(np.linalg.norm(scene.tissue_force()))
        )
        return (
            f"t={scene.time:6.2f} s  step {self.surgery.step + 1}  next point "
            f"{scene.next_class():6s} s={scene.next_s:.2f}  |F|={f:4.2f} N of "
            f"{self.surgery.safety.force_limit} N  {'REC' if self.recording else 'hold'}  "
            f"dissected {100 * scene.progress():3.0f} %  saved {len(self.saved)}"
        )


def text_view(stream=None) -> Callable[[TeleopSession, str], None]:
    """A view that prints the status line and the event."""
    stream = stream or sys.stderr

    def view(session: TeleopSession, event: str) -> None:
        print(f"{session.status()}  | {event}", file=stream, flush=True)

    return view


def png_view(directory: str | os.PathLike, stream=None) -> Callable[[TeleopSession, str], None]:
    """A view that renders the camera into ``directory/view.png`` (replaced atomically) and
    prints the status line."""
    from PIL import Image

    from dkmp._io import atomic_path

    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    text = text_view(stream)

    def view(session: TeleopSession, event: str) -> None:
        if event != "session ended":
            frame = session.scene.render()
            with atomic_path(folder / "view.png", force=True) as tmp:
                Image.fromarray(frame.rgb).save(tmp, format="PNG")
        text(session, event)

    return view


def window_view(stream=None) -> Callable[[TeleopSession, str], None]:
    """A MuJoCo viewer window on the scene (needs a display), with the status line printed.

    Raises
    ------
    InputError
        There is no display (``DISPLAY``/``WAYLAND_DISPLAY`` unset) or the viewer cannot open.
    """
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("--view window: no display (DISPLAY is not set); use --view png DIR")
    text = text_view(stream)
    state: dict[str, Any] = {}

    def view(session: TeleopSession, event: str) -> None:
        if "viewer" not in state:
            try:
                import mujoco.viewer

                state["viewer"] = mujoco.viewer.launch_passive(
                    session.scene.model, session.scene.data
                )
            except Exception as exc:  # noqa: BLE001 (GLFW missing, display refused ...)
                raise InputError(
                    f"--view window: the MuJoCo viewer does not open ({exc})"
                ) from None
        viewer = state["viewer"]
        if event == "session ended":
            viewer.close()
        elif viewer.is_running():
            viewer.sync()
        text(session, event)

    return view


def commands_from_file(path: str | os.PathLike) -> list[Command]:
    """:func:`parse_script` of a file (errors name ``--script`` and the file)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--script {p}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise InputError(f"--script {p}: not UTF-8 text") from None
    return parse_script(text.splitlines(), where=f"--script {p}")


def _iter_keys(mapping: dict[str, str]) -> Iterator[str]:
    names = {" ": "space", "\r": "Enter", "\n": None, "\x1b": "Esc"}
    for key, action in mapping.items():
        shown = names.get(key, key)
        if shown is not None:
            yield f"{shown}: {action}"


def key_help() -> str:
    """The keyboard's keys, one line."""
    return "; ".join(_iter_keys(KEYS))
