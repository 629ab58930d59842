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
    # Softer still: the continuation ends after max_extra_distance below the limit (b = 8 N/m:
    # 0.13 N of rise after the rise check's 15 mm, 0.96 N at the end of 80 mm).
    softer = FakeTissueRobot(a=50.0, b=8.0)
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
        ("bad_stamp", lambda r: setattr(r, "future_at_step", 50)),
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
    # Stopped at the first control step the fault shows in: a stamp that stops advancing
    # (a frozen sensor) at the next reading, not once it is older than stale_after.
    assert len(robot.commands) <= 50 + 1
    assert out.message and not out.ok


def test_workspace_fault_and_refusals():
    robot = FakeTissueRobot(a=300.0, b=5.0)
    # The trajectory itself leaves the box: refused before anything moves.
    out = _run(robot, workspace_max=(None, None, 0.23))
    assert out.stop_reason == "refused" and "workspace" in out.message
    assert robot.commands == [] and robot.holds == 0
    # Only the continuation beyond the end leaves the box: a workspace fault mid-motion.
    robot = FakeTissueRobot(a=300.0, b=8.0)  # a pull the force follows (rise check)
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


def test_a_stop_signal_mid_motion_holds_the_arm_before_the_command_ends():
    import os
    import signal

    from dkmp import _interrupt

    robot = FakeTissueRobot(a=300.0, b=8.0)
    robot.on_step = lambda k: os.kill(os.getpid(), signal.SIGTERM) if k == 30 else None
    previous = signal.signal(signal.SIGTERM, _interrupt.raise_terminated)
    try:
        with pytest.raises(_interrupt.Terminated) as caught:
            _run(robot)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert caught.value.signum == signal.SIGTERM
    assert robot.holds == 1 and len(robot.commands) in (30, 31)  # held at the next line


def _noisy(force: np.ndarray, step: int) -> np.ndarray:
    """A sensor's last-bit noise: a reading that never repeats, and never rises."""
    return force + 1e-4 * np.array([np.sin(step), np.cos(step), 0.0])


def test_a_force_that_does_not_rise_along_the_pull_holds_after_the_stated_travel():
    """No grasp (a live sensor reading noise about zero) or a sensor stuck at the start's
    value (zero) with fresh stamps: the force never rises."""
    for robot in (FakeTissueRobot(a=0.0, b=0.0), FakeTissueRobot(a=300.0, b=8.0)):
        if robot.a:  # a grasp, but the sensor sticks at the start's value (zero)
            frozen = robot.tissue_force(robot.start)
            robot.tissue_force = lambda position, f=frozen: f
            # (the frozen-value check would hold it first, after 2 mm: tested below)
            safety = {"frozen_after": None}
        else:
            robot.tissue_force = lambda position, r=robot: _noisy(np.zeros(3), r.steps)
            safety = {}
        out = _run(robot, straight_trajectory(robot.start, length=0.06, n=100), **safety)
        assert out.stop_reason == "fault" and out.fault == "force_not_rising", out.summary()
        assert robot.holds == 1
        # Held at the first control period past 15 mm of commanded path (steps of at most
        # max_speed × period = 0.05 mm).
        travelled = np.linalg.norm(robot.commands[-1] - robot.start)
        assert 0.015 <= travelled <= 0.015 + 0.025 * 0.002 + 1e-9
    # A soft grasp whose force does rise passes the check (as every simulated demonstration).
    out = _run(FakeTissueRobot(a=300.0, b=8.0))
    assert out.stop_reason in ("force_limit", "extension_end"), out.summary()


@pytest.mark.parametrize("freeze_at", [0.0, 0.02])
def test_a_reading_frozen_to_the_last_bit_holds_within_frozen_after(freeze_at):
    """Stamps advance, the value is frozen: from the start (a zero) or mid-pull (1 N or so,
    past the rise check at 15 mm).  Held within frozen_after (2 mm) of commanded path, plus one
    control period's step, of the freeze."""
    robot = FakeTissueRobot(a=300.0, b=8.0)
    true_force, state = robot.tissue_force, {"frozen": None, "at": None}

    def sensor(position):
        if state["frozen"] is None and np.linalg.norm(position - robot.start) >= freeze_at:
            state["frozen"], state["at"] = true_force(position), len(robot.commands)
        return true_force(position) if state["frozen"] is None else state["frozen"]

    robot.tissue_force = sensor
    out = _run(robot, straight_trajectory(robot.start, length=0.06, n=100))
    assert out.stop_reason == "fault" and out.fault == "frozen_force", out.summary()
    assert robot.holds == 1 and "identical to the last bit" in out.message
    frozen_from = robot.commands[state["at"] - 1] if state["at"] else robot.start
    after = np.linalg.norm(robot.commands[-1] - frozen_from)
    # Steps of at most max_speed × period = 0.05 mm; the freeze is seen one step late.
    assert 0.002 <= after <= 0.002 + 2 * 0.025 * 0.002 + 1e-9, after


def test_a_live_reading_that_repeats_for_less_than_frozen_after_passes():
    """A quantizing sensor repeats a value for a few samples: no fault under 2 mm of pull."""
    robot = FakeTissueRobot(a=300.0, b=8.0)
    true_force = robot.tissue_force
    # Each value held for 0.5 mm of commanded path (10 steps), then the next.
    robot.tissue_force = lambda p: true_force(robot.start + np.floor(
        (p - robot.start) / 5e-4) * 5e-4)  # fmt: skip
    out = _run(robot)
    assert out.stop_reason in ("force_limit", "extension_end"), out.summary()


def test_travel_beyond_max_travel_is_a_fault():
    robot = FakeTissueRobot(a=10.0, b=1.0)  # soft: the continuation goes on past the end
    out = _run(robot, straight_trajectory(robot.start, length=0.03), max_travel=0.04,
               rise_after=None)  # fmt: skip
    assert out.stop_reason == "fault" and out.fault == "travel", out.summary()
    assert robot.holds == 1
    reached = np.linalg.norm(out.positions[-1] - robot.start)
    assert 0.04 < reached <= 0.04 + 2 * 0.025 * 0.002  # a step beyond, measured one step late


class _HeldTrigger(ManualTrigger):
    """Hold-to-run (the pedal's contract), pressed as soon as it is armed."""

    dead_man = True

    def arm(self) -> None:
        super().arm()
        self.confirm()


def test_a_real_robot_needs_a_tare_and_the_limit_holds_on_the_true_force():
    box = {"workspace_min": (0.2, -0.2, 0.0), "workspace_max": (0.6, 0.2, 0.4), "max_travel": 0.1}

    def real(bias):
        robot = FakeTissueRobot(a=900.0, b=5.0)
        robot.simulated, robot.sensor_bias = False, np.asarray(bias, float)
        return robot, Executor(robot, safety_config("ex-vivo", **box), _HeldTrigger(), 0.2)

    robot, executor = real([0.0, 0.0, -2.0])  # 2 N against the pull (the tool's weight)
    out = executor.execute(straight_trajectory(robot.start))
    assert out.stop_reason == "refused" and "not tared" in out.message and robot.commands == []
    robot.tare(5)  # with the tool free: the reading at the start is the bias
    np.testing.assert_array_equal(robot.bias, [0.0, 0.0, -2.0])
    out = executor.execute(straight_trajectory(robot.start))
    assert out.stop_reason == "force_limit" and out.bias_N == (0.0, 0.0, -2.0)
    true = np.linalg.norm(robot.tissue_force(robot.position))
    assert 2.5 <= true <= 2.5 * 1.05  # untared, it would have stopped at the true 4.5 N
    robot, executor = real([0.0, 12.0, 0.0])
    robot.tare(5)
    out = executor.execute(straight_trajectory(robot.start))
    assert out.stop_reason == "refused" and "bias is 12.00 N" in out.message


def test_the_tool_is_read_again_after_the_confirm():
    """The confirm may come long after the plan: an arm bumped meanwhile is not brought back
    at the arm's own speed (a speed_limit fault before anything moves), and one moved beyond
    max_start_offset is refused."""
    for moved, expect in ((0.0, "force_limit"), (0.003, "fault"), (0.008, "refused")):
        robot = FakeTissueRobot(a=900.0, b=5.0)
        trigger = ManualTrigger()

        def arm_then_move(trigger=trigger, robot=robot, moved=moved):
            ManualTrigger.arm(trigger)
            robot.position = robot.position + [moved, 0.0, 0.0]  # bumped while waiting
            robot.target = robot.position.copy()
            trigger.confirm()

        trigger.arm = arm_then_move
        out = _run(robot, trigger=trigger)
        assert out.stop_reason == expect, out.summary()
        if expect == "refused":
            assert f"moved {moved * 1e3:.1f} mm while the confirm" in out.message
        elif expect == "fault":
            assert out.fault == "speed_limit" and "3.00 mm away" in out.message
        if moved:
            assert robot.commands == []


def test_targets_start_from_where_the_controller_holds_the_tool():
    """After a hold under load the measured tip sits off the controller's goal (0.08 mm after
    a stop mid-pull on the simulated Panda): a plan from the goal is a step of nothing, not a
    jump of 0.08 mm in one period (1.6 × max_speed × period)."""
    robot = FakeTissueRobot(a=900.0, b=5.0)
    goal = robot.start.copy()
    robot.position = robot.start - [0.0, 0.0, 0.00008]  # the tip, pulled back by the tissue
    robot.target = robot.position.copy()
    plan = straight_trajectory(goal)
    out = _run(robot, plan)
    assert out.stop_reason == "fault" and out.fault == "speed_limit"  # from the measured tip
    robot = FakeTissueRobot(a=900.0, b=5.0)
    robot.position = robot.start - [0.0, 0.0, 0.00008]
    robot.target = robot.position.copy()
    robot.commanded_position = lambda: goal.copy()
    out = _run(robot, plan)
    assert out.stop_reason == "force_limit", out.summary()
    np.testing.assert_array_equal(out.commanded[0], goal)
