"""The force-limited executor: streams a retraction to a robot, stops at the force limit, and
stops in a safe hold with a reason on any fault.

The paper (Sec. III.E): "we added a safety-force limit of 4 N for the phantom surgeries and
2.5 N for the ex vivo surgeries to the controller of the robotic arm ... the system continues
along the trajectory until the force limit is reached, which makes it sometimes necessary to
pull beyond the predicted endpoint, following a retraction vector ... constructed based on the
vector between the last two trajectory points."

What one call of :meth:`Executor.execute` does, in order:

1. **Checks before anything moves** (``refused``): the trajectory is finite, inside the
   workspace, starts within ``max_start_offset`` of the tool, the robot is healthy, and its
   force sensor's bias (from a tare with the tool free) is within ``max_bias``.  A real arm
   is driven only under a configuration that bounds it (:meth:`SafetyConfig.check_real_robot`)
   and a hold-to-run confirm (``trigger.dead_man``).
2. **Waits for the surgeon's confirm** (the trigger).  Nothing is commanded before it
   (``not_confirmed`` if it does not come).  The tool is read again after the confirm: the
   path starts where the tool is then (one that moved more than ``max_start_offset`` while
   waiting is refused).
3. **Streams** the path — the trajectory, extended by ``max_extra_distance`` along the
   retraction vector — one target per control period, under a time law within the speed and
   acceleration limits: the speed ramps up and down at most at ``max_acceleration``, brakes to
   stop at the path's end, and slows in proportion to the force still left below the limit once
   the force passes ``approach_fraction`` of it (only a stop itself is abrupt).
4. **Stops** at the first of: the force reaching the limit (``force_limit``, the normal end),
   the end of the extension below the limit (``extension_end``), the trigger taken back
   (``operator_stop``), or a fault (``fault``, with its kind): a stale (old, or not newer
   than the last), future-stamped, non-finite, spiking or implausible force reading, one
   frozen to the last bit over ``frozen_after`` of path, a force that does not rise along the
   pull after ``rise_after`` of path, a deviation of the measured
   from the commanded tool position, a target or position outside the workspace, travel
   beyond ``max_travel`` from the start, a joint-limit approach or other robot fault, or a
   lost robot (any error of the robot interface).  Every stop is a safe hold: the robot keeps
   its position and the tissue its tension.

The streaming itself is a :class:`Guide`: :class:`PathGuide` follows a trajectory as above;
:meth:`Executor.run` streams any other guide (the simulated expert of :mod:`dkmp.sim.expert`
is one) through the same loop, so demonstrations and assisted retractions are pulled under
one safety code.  Every target a guide streams must stay within the speed limit of the last
one (else a ``speed_limit`` fault) and inside the workspace.

It returns an :class:`dkmp.robot.control.outcome.Outcome` with the reason and everything measured.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.robot.base import Robot, WrenchReading
from dkmp.robot.control.outcome import FAULT_KINDS, Outcome
from dkmp.robot.control.trigger import Trigger, TriggerState
from dkmp.scenario import SafetyConfig


@dataclass(frozen=True, eq=False)
class Path:
    """A polyline parameterised by arc length.

    Attributes
    ----------
    points : ndarray, shape (K, 3)
    arc : ndarray, shape (K,)
        Cumulative length (m) at each point, from 0.
    """

    points: np.ndarray
    arc: np.ndarray

    @classmethod
    def of(cls, points: np.ndarray) -> Path:
        points = np.asarray(points, float)
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        keep = np.r_[True, steps > 1e-9]  # repeated points carry no direction
        points = points[keep]
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
        return cls(points, arc)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def at(self, s: float) -> np.ndarray:
        """The point at arc length ``s`` (clipped to the path), shape (3,)."""
        s = min(max(s, 0.0), self.length)
        k = int(np.searchsorted(self.arc, s, side="right")) - 1
        k = min(max(k, 0), len(self.arc) - 2)
        seg = self.arc[k + 1] - self.arc[k]
        w = 0.0 if seg <= 0 else (s - self.arc[k]) / seg
        return self.points[k] * (1.0 - w) + self.points[k + 1] * w


def retraction_vector(trajectory: np.ndarray) -> np.ndarray:
    """Unit vector from the second-to-last to the last distinct trajectory point (paper
    Sec. III.E), shape (3,)."""
    points = Path.of(trajectory).points
    if len(points) < 2:
        raise InputError("trajectory: needs at least two distinct points for a retraction vector")
    v = points[-1] - points[-2]
    return _exact.unit(v)


class Executor:
    """Executes retraction trajectories on one robot under one safety configuration.

    Parameters
    ----------
    robot : Robot
    safety : SafetyConfig
    trigger : Trigger
        The surgeon's confirm.  An ``auto`` trigger is refused unless the robot is simulated.
    confirm_timeout : float or None
        Seconds (wall clock) to wait for the confirm; ``None`` waits as long as it takes.
    """

    def __init__(
        self,
        robot: Robot,
        safety: SafetyConfig,
        trigger: Trigger,
        confirm_timeout: float | None = None,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"robot: expected a dkmp.robot.base.Robot, got {type(robot).__name__}")
        if not isinstance(safety, SafetyConfig):
            raise InputError(f"safety: expected a SafetyConfig, got {type(safety).__name__}")
        if not isinstance(trigger, Trigger):
            raise InputError(f"trigger: expected a Trigger, got {type(trigger).__name__}")
        if trigger.requires_simulation and not robot.simulated:
            raise InputError(
                f"trigger: {type(trigger).__name__} confirms by itself and may drive only a "
                "simulated robot; use a pedal, key, http or GUI confirm"
            )
        if not robot.simulated:
            safety.check_real_robot()
            if not trigger.dead_man:
                raise InputError(
                    f"trigger: {type(trigger).__name__} is pressed once to start; a real arm "
                    "runs only while a confirm is held (the foot pedal, or an HTTP or GUI hold "
                    "with its heartbeat)"
                )
        self.robot, self.safety, self.trigger = robot, safety, trigger
        self.confirm_timeout = confirm_timeout

    # -- checks -------------------------------------------------------------------------------

    def _refusal(self, trajectory: np.ndarray, tool: np.ndarray) -> str | None:
        """Why ``trajectory`` (base frame) may not be executed from ``tool``, or None."""
        s = self.safety
        if trajectory.ndim != 2 or trajectory.shape[1] != 3 or trajectory.shape[0] < 2:
            return f"trajectory: expected shape (T, 3) with T >= 2, got {trajectory.shape}"
        if not np.isfinite(trajectory).all():
            return "trajectory: contains NaN or inf"
        if Path.of(trajectory).length <= 0:
            return "trajectory: does not move"
        outside = [i for i, p in enumerate(trajectory) if not s.in_workspace(p)]
        if outside:
            return (
                f"trajectory: point {outside[0]} {np.round(trajectory[outside[0]], 4).tolist()} "
                f"lies outside the workspace {s.workspace_min}..{s.workspace_max}"
            )
        offset = _exact.norm(trajectory[0] - tool)
        if offset > s.max_start_offset:
            return (
                f"trajectory: starts {offset * 1e3:.1f} mm from the tool (at most "
                f"{s.max_start_offset * 1e3:.1f} mm): predicted for another grasp?"
            )
        return None

    def _reading_fault(
        self, reading: WrenchReading, previous: WrenchReading | None, now: float
    ) -> tuple[str, str] | None:
        """(kind, message) of a fault of the force reading, or None."""
        s = self.safety
        if not (np.isfinite(reading.force).all() and math.isfinite(reading.stamp)):
            return "nan_force", f"the force reading is not finite ({reading.force.tolist()})"
        if reading.stamp - now > s.stamp_tolerance:
            return (
                "bad_stamp",
                f"the force reading is stamped {reading.stamp - now:.3f} s after the robot's "
                f"clock (at most {s.stamp_tolerance} s): does the sensor stamp with another "
                "clock?",
            )
        if now - reading.stamp > s.stale_after:
            return (
                "stale_force",
                f"the force reading is {now - reading.stamp:.3f} s old (at most {s.stale_after} s)",
            )
        if previous is not None and reading.stamp <= previous.stamp:
            return (
                "stale_force",
                f"the force reading's stamp did not advance over a control period "
                f"({reading.stamp:.4f} s, as the last): a frozen sensor",
            )
        magnitude = reading.magnitude
        if magnitude > s.max_force:
            return "implausible_force", f"the force reads {magnitude:.1f} N (sensor at most "
            f"{s.max_force} N)"
        if previous is not None:
            jump = _exact.norm(reading.force - previous.force)
            if jump > s.max_force_step:
                return (
                    "force_spike",
                    f"the force jumped by {jump:.2f} N in one control step (at most "
                    f"{s.max_force_step} N)",
                )
        return None

    # -- execution ----------------------------------------------------------------------------

    def _bias_refusal(self) -> str | None:
        """Why the force sensor's tare forbids a start, or None: a real arm must have been
        tared with the tool free, and no tare may have found more than ``max_bias``."""
        bias = self.robot.bias
        if bias is None:
            if self.robot.simulated:
                return None  # a simulated sensor has no bias to measure
            return (
                "the force sensor was not tared: tare it with the tool free (no grasp) before "
                "the grasp"
            )
        size = _exact.norm(np.asarray(bias, float))
        if size > self.safety.max_bias:
            return (
                f"the force sensor's bias is {size:.2f} N with the tool free (at most "
                f"{self.safety.max_bias} N): check the sensor and its mounting, then tare again"
            )
        return None

    def execute(self, trajectory: np.ndarray) -> Outcome:
        """Execute one retraction (see the module docstring).

        Parameters
        ----------
        trajectory : ndarray, shape (T, 3)
            Tool-tip positions (m) in the robot's base frame, starting at the tool.

        Returns
        -------
        Outcome
        """
        trajectory = np.array(trajectory, dtype=float)
        return self._run(PathGuide(trajectory, self.safety), trajectory)

    def refuse(self, trajectory: np.ndarray, message: str) -> Outcome:
        """The record of a retraction refused before anything moved (e.g. a prediction for a
        scene outside the model's training envelope): stop reason ``refused``."""
        trajectory = np.array(trajectory, dtype=float)
        return _Recorder(
            self.robot, self.safety, trajectory, PathGuide(trajectory, self.safety)
        ).finish("refused", message)

    def run(self, guide: Guide) -> Outcome:
        """Stream the targets of ``guide`` (a demonstrator's plan) under the same confirm,
        limit and fault checks as :meth:`execute`.

        The guide is asked for the next target once per control period, after the checks; it
        ends the run by returning ``None`` (stop reason ``guide.end_reason``).  Each target
        must lie within ``max_speed`` of the previous one and inside the workspace, or the run
        ends in a ``speed_limit`` or ``workspace`` fault.

        Returns
        -------
        Outcome
            Its ``trajectory`` holds the commanded targets (the guide had no path up front).
        """
        return self._run(guide, None)

    def _run(self, guide: Guide, trajectory: np.ndarray | None) -> Outcome:
        s, robot = self.safety, self.robot
        record = _Recorder(robot, s, trajectory, guide)
        try:
            tool, _ = robot.tool_pose()
            health = robot.health()
        except Exception as exc:  # noqa: BLE001 (the robot interface failing is a lost robot)
            return record.finish("fault", f"the robot does not answer ({exc})", "robot_lost")
        tool = np.asarray(tool, float)
        refusal = None if trajectory is None else self._refusal(trajectory, tool)
        if refusal is None and not health.ok:
            refusal = f"the robot is not ready: {_health_text(health)}"
        if refusal is None:
            refusal = self._bias_refusal()
        if refusal is not None:
            return record.finish("refused", refusal)

        self.trigger.arm()
        if not self.trigger.wait(self.confirm_timeout):
            state = self.trigger.state()
            if state is TriggerState.STOPPED:
                why = f"stopped before the confirm: {self.trigger.stop_detail or 'no cause given'}"
                return record.finish("not_confirmed", why, cause=self.trigger.stop_cause)
            return record.finish("not_confirmed", f"no confirm within {self.confirm_timeout} s")
        # The confirm may have come long after the first reading: start from the tool now.
        try:
            now_tool = np.asarray(robot.tool_pose()[0], float)
            held = robot.commanded_position()
            robot.prepare(s)
        except Exception as exc:  # noqa: BLE001 (nothing has moved yet)
            return record.finish("fault", f"the robot does not answer ({exc})", "robot_lost")
        moved = _exact.norm(now_tool - tool)
        if moved > s.max_start_offset:
            return record.finish(
                "refused",
                f"the tool moved {moved * 1e3:.1f} mm while the confirm was awaited (at most "
                f"{s.max_start_offset * 1e3:.1f} mm): plan again from where it is",
            )
        # From the tool as it is now: a first target further than one period's step from it
        # (the arm bumped while the confirm was awaited) is a speed_limit fault before anything
        # moves, not a catch-up at the arm's own speed.
        tool = now_tool

        dt = robot.control_period
        # A target may move the tool by at most this per control period (rounding allowed).
        max_step = s.max_speed * dt * (1.0 + 1e-6) + 1e-12
        previous: WrenchReading | None = None
        # Targets are steps from where the controller holds the tool (its goal after a hold),
        # or from the measured tip when the robot does not say.
        commanded = tool if held is None else np.asarray(held, float)
        # The force along the pull at the start, for the rise check (execute() only: a
        # demonstrator's or a teleoperator's guide may not pull).
        rise = _RiseCheck(s, tool) if trajectory is not None and s.rise_after else None
        frozen = _FrozenCheck(s.frozen_after) if trajectory is not None and s.frozen_after else None
        try:
            guide.begin(tool, dt)
        except Exception as exc:  # noqa: BLE001 (nothing has moved yet)
            return record.finish("fault", f"the guide failed to start ({exc!r})", "guide_error")
        record.start()
        try:
            while True:
                try:
                    reading = robot.wrench()
                    position, _ = robot.tool_pose()
                    health = robot.health()
                    now = robot.time()
                except Exception as exc:  # noqa: BLE001
                    return record.finish(
                        "fault", f"the robot stopped answering ({exc})", "robot_lost"
                    )
                position = np.asarray(position, float)
                record.sample(now, position, commanded, reading.force, guide.progress)
                fault = self._reading_fault(reading, previous, now)
                if fault is None and not health.connected:
                    fault = ("robot_lost", "the robot reports it is disconnected")
                if fault is None and health.near_joint_limit:
                    fault = ("joint_limit", "a joint is approaching its limit")
                if fault is None and health.faults:
                    fault = ("robot_fault", _health_text(health))
                if fault is None:
                    deviation = _exact.norm(position - commanded)
                    if deviation > s.max_deviation:
                        fault = (
                            "deviation",
                            f"the tool is {deviation * 1e3:.1f} mm from where it was commanded "
                            f"(at most {s.max_deviation * 1e3:.1f} mm)",
                        )
                if fault is None and not s.in_workspace(position):
                    fault = (
                        "workspace",
                        f"the tool at {np.round(position, 4).tolist()} left the workspace",
                    )
                if fault is None and s.max_travel is not None:
                    travel = _exact.norm(position - tool)
                    if travel > s.max_travel:
                        fault = (
                            "travel",
                            f"the tool is {travel * 1e3:.1f} mm from where the retraction "
                            f"started (at most {s.max_travel * 1e3:.0f} mm)",
                        )
                if fault is None and frozen is not None:
                    fault = frozen.fault(reading.force, guide.progress)
                if fault is None and rise is not None:
                    fault = rise.fault(commanded, reading.force, guide.progress)
                if fault is not None:
                    return record.finish("fault", fault[1], fault[0])
                force = reading.magnitude
                if force >= s.force_limit:
                    return record.finish(
                        "force_limit", f"the force reached {force:.2f} N (limit {s.force_limit} N)"
                    )
                if self.trigger.state() is TriggerState.STOPPED:
                    detail = self.trigger.stop_detail or "the confirm was taken back"
                    return record.finish(
                        "operator_stop", f"stopped: {detail}", cause=self.trigger.stop_cause
                    )
                try:
                    target = guide.next_target(position, reading.force)
                except Exception as exc:  # noqa: BLE001 (a failing input ends in a safe hold)
                    return record.finish("fault", f"the guide failed ({exc!r})", "guide_error")
                if target is None:
                    return record.finish(guide.end_reason, guide.end_message(force))
                target = np.asarray(target, float)
                if not np.isfinite(target).all():
                    return record.finish("fault", "the next target is not finite", "speed_limit")
                jump = _exact.norm(target - commanded)
                if jump > max_step:
                    return record.finish(
                        "fault",
                        f"the next target is {jump * 1e3:.2f} mm away in one control period "
                        f"({jump / dt:.3f} m/s, at most {s.max_speed} m/s)",
                        "speed_limit",
                    )
                if not s.in_workspace(target):
                    return record.finish(
                        "fault", "the next target lies outside the workspace", "workspace"
                    )
                commanded = target
                try:
                    robot.command(commanded)
                    robot.step()
                except Exception as exc:  # noqa: BLE001
                    return record.finish(
                        "fault", f"the robot refused a command ({exc})", "robot_lost"
                    )
                previous = reading
        except BaseException:
            # Ctrl-C, or a bug in this loop: the arm holds before the error goes on.
            try:
                robot.hold()
            except Exception:  # noqa: BLE001, S110 (hold must be attempted, never raise)
                pass
            raise


class _FrozenCheck:
    """The force vector must change, in some bit, within ``frozen_after`` of commanded path
    (see :class:`dkmp.scenario.SafetyConfig`): a reading identical to the last bit over that
    much pull comes from a sensor that has stopped measuring, whatever its stamps say."""

    def __init__(self, frozen_after: float) -> None:
        self.frozen_after = frozen_after
        self.value: np.ndarray | None = None
        self.since = 0.0

    def fault(self, force: np.ndarray, progress: float) -> tuple[str, str] | None:
        force = np.asarray(force, float)
        if self.value is None or not np.array_equal(force, self.value):
            self.value, self.since = force.copy(), progress
            return None
        frozen_for = progress - self.since
        if frozen_for < self.frozen_after:
            return None
        return (
            "frozen_force",
            f"the force reading stayed {np.round(force, 3).tolist()} N, identical to the last "
            f"bit, over {frozen_for * 1e3:.1f} mm of pull (a changing reading expected within "
            f"{self.frozen_after * 1e3:.1f} mm): a frozen sensor",
        )


class _RiseCheck:
    """The force along the pull must rise once the tool has been commanded ``rise_after``
    along its path: ``−F·u`` (``u`` the direction from the start to the commanded point; the
    tissue pulls the tool back) grows by ``min_rise`` from its value at the start.  Checked
    once, when the path first passes ``rise_after``; a frozen sensor, a lost grasp and a
    force in the wrong frame fail it."""

    def __init__(self, safety: SafetyConfig, start: np.ndarray) -> None:
        self.safety, self.start = safety, np.asarray(start, float)
        self.first: np.ndarray | None = None
        self.done = False

    def fault(
        self, commanded: np.ndarray, force: np.ndarray, progress: float
    ) -> tuple[str, str] | None:
        if self.done:
            return None
        if self.first is None:
            self.first = np.asarray(force, float).copy()
        s = self.safety
        if progress < s.rise_after:
            return None
        self.done = True
        step = np.asarray(commanded, float) - self.start
        length = _exact.norm(step)
        if length <= 0:
            return None
        u = step / length
        rise = float(_exact.dot_last(self.first - np.asarray(force, float), u))
        if rise >= s.min_rise:
            return None
        return (
            "force_not_rising",
            f"after {progress * 1e3:.0f} mm of pull the force against it rose by {rise:.2f} N "
            f"(at least {s.min_rise} N expected): a frozen sensor, a lost grasp or a force in "
            "the wrong frame",
        )


class Guide(Protocol):
    """What the executor streams: one target per control period (see :meth:`Executor.run`).

    Attributes
    ----------
    progress : float
        How far along its plan the guide is (m of commanded path), recorded per step.
    reached_end : bool
        Whether the guide has passed the end of what was asked for (a trajectory's end).
    end_reason : str
        The stop reason (one of :data:`dkmp.robot.control.outcome.STOP_REASONS`) when
        :meth:`next_target` returns ``None``.
    """

    progress: float
    reached_end: bool
    end_reason: str

    def begin(self, tool: np.ndarray, dt: float) -> None:
        """Called once, after the confirm: the tool position (3,) and the control period (s)."""

    def next_target(self, position: np.ndarray, force: np.ndarray) -> np.ndarray | None:
        """The next commanded tool position (3,) given the measured position (3,) and force
        (3,), or ``None`` when done."""

    def end_message(self, force: float) -> str:
        """Why the guide ended, in words (``force`` is the force magnitude at the end, N)."""


class PathGuide:
    """Follows a trajectory and its continuation along the retraction vector under the time
    law of :class:`dkmp.scenario.SafetyConfig` (module docstring, step 3)."""

    end_reason = "extension_end"

    def __init__(self, trajectory: np.ndarray, safety: SafetyConfig) -> None:
        self.trajectory = np.array(trajectory, dtype=float)
        self.safety = safety
        self.progress, self.speed, self.dt = 0.0, 0.0, 0.0
        self.reached_end = False

    def begin(self, tool: np.ndarray, dt: float) -> None:
        # Built here, not in __init__: the executor checks the trajectory first.
        s, trajectory = self.safety, self.trajectory
        direction = retraction_vector(trajectory)
        extended = np.vstack([trajectory, trajectory[-1] + s.max_extra_distance * direction])
        self.path = Path.of(extended)
        self.end_of_trajectory = Path.of(trajectory).length
        self.progress, self.speed, self.dt = 0.0, 0.0, dt

    def next_target(self, position: np.ndarray, force: np.ndarray) -> np.ndarray | None:
        s, path, dt = self.safety, self.path, self.dt
        if self.progress >= path.length:
            return None
        # The time law: accelerate within the limit, brake to stop at the path's end, and
        # slow down in proportion to the force left below the limit near it.
        magnitude = _exact.norm(force)
        target = min(
            s.max_speed, math.sqrt(2.0 * s.max_acceleration * (path.length - self.progress))
        )
        near = s.approach_fraction * s.force_limit
        if magnitude > near:
            left = (s.force_limit - magnitude) / (s.force_limit - near)
            target *= max(s.min_speed_fraction, left)
        # Speed changes by at most max_acceleration (only the stop itself is abrupt).
        step = s.max_acceleration * dt
        speed = self.speed
        self.speed = min(target, speed + step) if target > speed else max(target, speed - step)
        self.progress = min(path.length, self.progress + self.speed * dt)
        self.reached_end = self.reached_end or self.progress >= self.end_of_trajectory
        return path.at(self.progress)

    def end_message(self, force: float) -> str:
        s = self.safety
        return (
            f"the trajectory's end and {s.max_extra_distance * 1e3:.0f} mm beyond it "
            f"were reached at {force:.2f} N, below the {s.force_limit} N limit"
        )


def _health_text(health) -> str:
    parts = list(health.faults)
    if health.near_joint_limit:
        parts.insert(0, "a joint is near its limit")
    if not health.connected:
        parts.insert(0, "disconnected")
    return ", ".join(parts) or "not ok"


class _Recorder:
    """Collects what the executor measured and makes the :class:`Outcome` (after a safe hold)."""

    def __init__(
        self, robot: Robot, safety: SafetyConfig, trajectory: np.ndarray | None, guide: Guide
    ) -> None:
        self.robot, self.safety, self.trajectory, self.guide = robot, safety, trajectory, guide
        self.times: list[float] = []
        self.positions: list[np.ndarray] = []
        self.commanded: list[np.ndarray] = []
        self.forces: list[np.ndarray] = []
        self.progress: list[float] = []
        self.moved = False
        self.wall_start = time.perf_counter()

    def start(self) -> None:
        self.moved = True
        self.wall_start = time.perf_counter()

    def sample(self, t: float, position, commanded, force, progress: float) -> None:
        self.times.append(float(t))
        self.positions.append(np.array(position, float))
        self.commanded.append(np.array(commanded, float))
        self.forces.append(np.array(force, float))
        self.progress.append(float(progress))

    def finish(
        self, reason: str, message: str, fault: str | None = None, cause: str | None = None
    ) -> Outcome:
        if fault is not None and fault not in FAULT_KINDS:
            raise AssertionError(f"unknown fault kind {fault!r}")  # a bug in this module
        if self.moved:
            try:
                self.robot.hold()
            except Exception:  # noqa: BLE001, S110 (hold must be attempted, never raise)
                pass
        positions = np.array(self.positions).reshape(-1, 3)
        distance = float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())
        forces = np.array(self.forces).reshape(-1, 3)
        times = np.array(self.times)
        commanded = np.array(self.commanded).reshape(-1, 3)
        return Outcome(
            stop_reason=reason,
            fault=fault,
            message=message,
            force_limit_N=self.safety.force_limit,
            final_force_N=_exact.norm(forces[-1]) if len(forces) else float("nan"),
            distance_m=distance,
            duration_s=float(times[-1] - times[0]) if len(times) > 1 else 0.0,
            reached_end=bool(self.guide.reached_end),
            moved=self.moved and len(times) > 1,
            wall_seconds=time.perf_counter() - self.wall_start,
            trajectory=commanded if self.trajectory is None else self.trajectory,
            times=times,
            positions=positions,
            commanded=commanded,
            forces=forces,
            progress=np.array(self.progress),
            stop_cause=cause,
            bias_N=None if self.robot.bias is None else tuple(float(v) for v in self.robot.bias),
        )
