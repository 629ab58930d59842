"""The force-limited executor and its safety: every stop reason, every fault."""

from __future__ import annotations

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.robot.base import RobotHealth
from dkmp.robot.control.executor import Executor, Path, retraction_vector
from dkmp.robot.control.trigger import AutoTrigger, ManualTrigger
from dkmp.scenario import safety_config

from .fake_robot import FakeTissueRobot, straight_trajectory


def _run(robot, trajectory=None, scenario="ex-vivo", trigger=None, **safety):
    trajectory = straight_trajectory(robot.start) if trajectory is None else trajectory
    trigger = trigger or AutoTrigger()
    executor = Executor(robot, safety_config(scenario, **safety), trigger, confirm_timeout=0.2)
    return executor.execute(trajectory)


@pytest.mark.parametrize("scenario, a, b", [("phantom", 3000.0, 20.0), ("ex-vivo", 900.0, 5.0)])
def test_stops_at_the_force_limit_within_one_control_step(scenario, a, b):
    robot = FakeTissueRobot(a=a, b=b)
    out = _run(robot, scenario=scenario)
    limit = out.force_limit_N
    assert out.stop_reason == "force_limit" and out.ok, out.summary()
    assert limit <= out.final_force_N <= 1.05 * limit
    magnitudes = np.linalg.norm(out.forces, axis=1)
    # Every earlier sample was below the limit: the stop came at the first reading above it.
    assert (magnitudes[:-1] < limit).all() and magnitudes[-1] >= limit
    assert robot.holds == 1 and len(robot.commands) == len(out.times) - 1
    assert out.distance_m > 0.02 and out.frame == "base"
    # Within the speed and acceleration limits of the time law.
    safety = safety_config(scenario)
    # Recomputed from positions under 1 m: differences within ~2e-16 m, so speeds within
    # ~1e-13 m/s and accelerations within ~1e-10 m/s² of the law's; the slack is far above.
    speed = np.linalg.norm(np.diff(out.commanded, axis=0), axis=1) / robot.period
    assert speed.max() <= safety.max_speed + 1e-9
    assert np.abs(np.diff(speed)).max() / robot.period <= safety.max_acceleration + 1e-6


def test_continues_along_the_retraction_vector_when_the_end_comes_first():
    robot = FakeTissueRobot(a=400.0, b=5.0)  # soft: 2.5 N needs about 75 mm
    trajectory = straight_trajectory(robot.start, length=0.05)
    out = _run(robot, trajectory)
    assert out.stop_reason == "force_limit" and out.reached_end
    beyond = out.positions[-1] - trajectory[-1]
    along = float(beyond @ retraction_vector(trajectory))
    # On the line: the end plus a multiple of the unit vector, a few roundings of 0.5 m
    # (~1e-16 m) off it; 1e-6 is far above, a turn off the line shows in millimetres.
    assert along > 0.005 and np.linalg.norm(beyond - along * retraction_vector(trajectory)) < 1e-6
    # Softer still: the continuation ends after max_extra_distance below the limit.
    softer = FakeTissueRobot(a=50.0, b=1.0)
    out = _run(softer, straight_trajectory(softer.start, length=0.05))
    assert out.stop_reason == "extension_end" and out.final_force_N < out.force_limit_N
    extra = np.linalg.norm(
        out.positions[-1]
        - (softer.start + 0.05 * retraction_vector(straight_trajectory(softer.start)))
    )
    assert extra == pytest.approx(0.03, abs=1e-3)


@pytest.mark.parametrize(
    "fault, setup",
    [
        ("stale_force", lambda r: setattr(r, "stale_after_step", 50)),
        ("nan_force", lambda r: setattr(r, "nan_at_step", 50)),
        ("force_spike", lambda r: setattr(r, "spike_at_step", 50)),
        ("deviation", lambda r: setattr(r, "offset_at_step", 50)),
        ("robot_lost", lambda r: setattr(r, "lost_at_step", 50)),
        ("joint_limit", lambda r: setattr(r, "joint_limit_at_step", 50)),
    ],
)
def test_each_fault_ends_in_a_safe_hold_with_its_reason(fault, setup):
    robot = FakeTissueRobot(a=300.0, b=5.0)
    setup(robot)
    out = _run(robot)
    assert out.stop_reason == "fault" and out.fault == fault, out.summary()
    assert robot.holds == 1
    # Stopped at the first control step the fault shows in: at once, or (stale) once the
    # reading is older than stale_after (25 steps of 2 ms).
    delay = 26 if fault == "stale_force" else 1
    assert len(robot.commands) <= 50 + delay
    assert out.message and not out.ok


def test_workspace_fault_and_refusals():
    robot = FakeTissueRobot(a=300.0, b=5.0)
    # The trajectory itself leaves the box: refused before anything moves.
    out = _run(robot, workspace_max=(None, None, 0.23))
    assert out.stop_reason == "refused" and "workspace" in out.message
    assert robot.commands == [] and robot.holds == 0
    # Only the continuation beyond the end leaves the box: a workspace fault mid-motion.
    robot = FakeTissueRobot(a=50.0, b=1.0)
    trajectory = straight_trajectory(robot.start, length=0.03)
    top = float(trajectory[-1, 2]) + 0.005
    out = _run(robot, trajectory, workspace_max=(None, None, top))
    assert out.stop_reason == "fault" and out.fault == "workspace" and robot.holds == 1
    assert max(c[2] for c in robot.commands) <= top
    for bad, words in [
        (np.full((10, 3), np.nan), "NaN"),
        (straight_trajectory(robot.start + [0.02, 0, 0]), "starts 20.0 mm from the tool"),
        (np.zeros((1, 3)), "T >= 2"),
    ]:
        fresh = FakeTissueRobot()
        out = _run(fresh, bad)
        assert out.stop_reason == "refused" and words in out.message and fresh.commands == []


def test_nothing_moves_without_the_confirm():
    robot = FakeTissueRobot()
    out = _run(robot, trigger=ManualTrigger())  # never confirmed; 0.2 s timeout
    assert out.stop_reason == "not_confirmed" and not out.moved
    assert robot.commands == [] and robot.steps == 0
    stopped = ManualTrigger()
    stopped.arm()
    stopped.stop()  # a stop before the confirm: and the arm() of execute resets it
    robot2 = FakeTissueRobot()
    trig = ManualTrigger()

    def stop_instead(_):  # pragma: no cover - the executor must not step at all
        raise AssertionError("moved without a confirm")

    robot2.on_step = stop_instead
    assert _run(robot2, trigger=trig).stop_reason == "not_confirmed"


def test_releasing_or_a_second_press_stops_the_motion():
    for how in ("stop", "press"):
        robot = FakeTissueRobot(a=300.0, b=5.0)
        trigger = ManualTrigger()
        robot.on_step = lambda k, t=trigger, h=how: getattr(t, h)() if k == 40 else None
        executor = Executor(robot, safety_config("ex-vivo"), trigger, confirm_timeout=1.0)
        import threading

        threading.Timer(0.05, trigger.confirm).start()
        out = executor.execute(straight_trajectory(robot.start))
        assert out.stop_reason == "operator_stop", how
        assert len(robot.commands) == 40 and robot.holds == 1


def test_auto_confirm_is_refused_on_a_real_robot():
    robot = FakeTissueRobot()
    robot.simulated = False
    with pytest.raises(InputError, match="only a simulated robot"):
        Executor(robot, safety_config("phantom"), AutoTrigger())


def test_an_unhealthy_robot_is_refused():
    robot = FakeTissueRobot()
    robot.health = lambda: RobotHealth(connected=True, faults=("singular configuration",))
    out = _run(robot)
    assert out.stop_reason == "refused" and "singular" in out.message and robot.commands == []


def test_outcome_record_and_plot(tmp_path):
    robot = FakeTissueRobot(a=900.0, b=5.0)
    out = _run(robot)
    d = out.to_dict()
    for key in ("stop_reason", "final_force_N", "force_limit_N", "distance_m", "duration_s"):
        assert key in d
    assert len(d["positions"]) == len(d["forces"]) == len(d["times"])
    out.plot(tmp_path / "outcome.png", title="test")
    assert (tmp_path / "outcome.png").stat().st_size > 1000
    demo = out.to_demonstration(
        np.array(
            [
                [0.38, -0.02, 0.19],
                [0.37, 0.02, 0.2],
                [0.43, 0.02, 0.2],
                [0.4, 0.02, 0.2],
                robot.start,
            ]
        ),
        "middle",
        "ex-vivo",
        "liver-a",
    )
    demo.validate()
    assert demo.extra["outcome"]["stop_reason"] == "force_limit"
    np.testing.assert_array_equal(demo.positions, out.positions)  # a copy


def test_path_arc_length_interpolation():
    # Small integers and halves: exact in binary, or within an ulp (the defaults are far above).
    path = Path.of(np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 2, 0]], float))
    assert path.length == pytest.approx(3.0)
    np.testing.assert_allclose(path.at(2.0), [1, 1, 0])
    np.testing.assert_allclose(path.at(10.0), [1, 2, 0])
    np.testing.assert_allclose(retraction_vector(path.points), [0, 1, 0])


class _LineGuide:
    """A guide that walks along +z by ``step`` per period and ends after ``n`` targets."""

    end_reason = "goal_reached"

    def __init__(self, step: float, n: int = 1000) -> None:
        self.step, self.n = step, n
        self.progress, self.reached_end = 0.0, False

    def begin(self, tool, dt):
        self.point, self.k = np.array(tool, float), 0

    def next_target(self, position, force):
        if self.k >= self.n:
            return None
        self.k += 1
        self.progress += self.step
        self.point = self.point + np.array([0.0, 0.0, self.step])
        return self.point

    def end_message(self, force):
        return f"done at {force:.2f} N"


def test_a_guide_runs_under_the_same_limit_and_ends_at_its_goal():
    robot = FakeTissueRobot(a=3000.0, b=20.0)
    safety = safety_config("phantom")
    dt = robot.period
    out = Executor(robot, safety, AutoTrigger()).run(_LineGuide(0.02 * dt))
    assert out.stop_reason == "force_limit" and robot.holds == 1
    assert safety.force_limit <= out.final_force_N <= 1.05 * safety.force_limit
    # The record's trajectory is what was commanded (the guide had no path up front).
    np.testing.assert_array_equal(out.trajectory, out.commanded)
    short = FakeTissueRobot(a=3000.0, b=20.0)
    out = Executor(short, safety, AutoTrigger()).run(_LineGuide(0.02 * dt, n=10))
    assert out.stop_reason == "goal_reached" and out.ok and "done at" in out.message
    assert len(short.commands) == 10


def test_a_guide_faster_than_the_speed_limit_is_stopped():
    robot = FakeTissueRobot(a=3000.0, b=20.0)
    safety = safety_config("phantom", max_speed=0.05)
    out = Executor(robot, safety, AutoTrigger()).run(_LineGuide(0.051 * robot.period))
    assert out.stop_reason == "fault" and out.fault == "speed_limit", out.summary()
    assert robot.commands == [] and robot.holds == 1
    assert "0.051 m/s" in out.message


class _FailingGuide(_LineGuide):
    """A line guide whose input fails after ``after`` targets (a teleoperator's device, say)."""

    def __init__(self, step: float, after: int, error: BaseException) -> None:
        super().__init__(step)
        self.after, self.error = after, error

    def next_target(self, position, force):
        if self.k >= self.after:
            raise self.error
        return super().next_target(position, force)


def test_a_failing_guide_ends_in_a_safe_hold_with_its_reason():
    robot = FakeTissueRobot(a=3000.0, b=20.0)
    guide = _FailingGuide(0.01 * robot.period, 5, OSError(5, "the gamepad went away"))
    out = Executor(robot, safety_config("phantom"), AutoTrigger()).run(guide)
    assert out.stop_reason == "fault" and out.fault == "guide_error", out.summary()
    assert "the gamepad went away" in out.message
    assert len(robot.commands) == 5 and robot.holds == 1


def test_a_guide_that_fails_to_start_moves_nothing():
    class NoStart(_LineGuide):
        def begin(self, tool, dt):
            raise RuntimeError("no device")

    robot = FakeTissueRobot()
    out = Executor(robot, safety_config("phantom"), AutoTrigger()).run(NoStart(1e-5))
    assert out.stop_reason == "fault" and out.fault == "guide_error" and not out.moved
    assert robot.commands == [] and robot.holds == 0


def test_an_interrupt_during_the_motion_holds_the_arm_and_goes_on():
    robot = FakeTissueRobot(a=3000.0, b=20.0)
    guide = _FailingGuide(0.01 * robot.period, 3, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        Executor(robot, safety_config("phantom"), AutoTrigger()).run(guide)
    assert len(robot.commands) == 3 and robot.holds == 1


def test_a_nan_reading_leaves_the_peak_force_of_the_finite_ones_to_rate():
    robot = FakeTissueRobot(a=300.0, b=5.0)
    robot.nan_at_step = 50
    out = _run(robot)
    assert out.fault == "nan_force" and not np.isfinite(np.linalg.norm(out.forces[-1]))
    finite = np.linalg.norm(out.forces[:-1], axis=1)
    # The same magnitudes, an ulp apart at most if taken another way (rel=1e-6 is far above).
    assert out.peak_force_N == pytest.approx(finite.max()) and np.isfinite(out.peak_force_N)
