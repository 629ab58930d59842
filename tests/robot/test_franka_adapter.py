"""The real-robot adapter drives a fake of franky (tests/robot/fake_franky.py) through whole
retractions, and every way its force limit could fail without a word is a stop or a refusal."""

from __future__ import annotations

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.robot.base import RobotError
from dkmp.robot.control.executor import Executor
from dkmp.robot.control.trigger import AutoTrigger, ManualTrigger
from dkmp.robot.franka import BACKUP_MARGIN, SPEED_MARGIN, FrankaRobot, callable_source
from dkmp.scenario import safety_config

from . import fake_franky

#: A box around the fake arm's tool tip (0.45, 0, 0), and the largest travel from the start.
BOX = {"workspace_min": (0.3, -0.2, -0.1), "workspace_max": (0.6, 0.2, 0.2), "max_travel": 0.1}
#: The pull: up and sideways (unit length: 0.6² + 0.8² = 1 exactly in the reals; its float
#: norm differs from 1 by an ulp).
PULL = np.array([0.0, 0.6, 0.8])


class HeldTrigger(ManualTrigger):
    """A hold-to-run confirm (the pedal's contract), confirmed as soon as it is armed."""

    dead_man = True

    def arm(self) -> None:
        super().arm()
        self.confirm()


@pytest.fixture(autouse=True)
def _clean_fake():
    fake_franky.FakeArm.pending_error = False
    yield
    fake_franky.FakeArm.clock = None
    fake_franky.FakeArm.pending_error = False


def _robot(**kw):
    clock = fake_franky.SimClock()
    fake_franky.FakeArm.clock = clock
    robot = FrankaRobot(
        "172.16.0.2",
        tool_offset=(0.0, 0.0, 0.3),
        franky_module=fake_franky.module,
        clock=clock,
        **kw,
    )
    return robot, fake_franky.FakeArm.instances[-1], clock


def _grasp(robot, arm, tare=True):
    """Tare with the tool free, then grasp where the tool is; the pull's trajectory (60 mm)."""
    if tare:
        robot.tare(5)
    tip, _ = robot.tool_pose()
    arm.anchor = tip.copy()
    return tip + np.linspace(0, 0.06, 50)[:, None] * PULL


def _execute(robot, trajectory, trigger=None, **safety):
    config = safety_config("ex-vivo", **{**BOX, **safety})
    return Executor(robot, config, trigger or HeldTrigger(), confirm_timeout=0.01).execute(
        trajectory
    )


def _true_force(arm) -> float:
    return float(np.linalg.norm(arm._applied_force()))


def test_adapter_runs_a_whole_retraction_with_the_same_executor():
    robot, arm, clock = _robot()
    tip, rotation = robot.tool_pose()
    # Exactly: the quaternion (1, 0, 0, 0) gives a rotation of 0s and ±1s, and 0.3 − 0.3 = 0.
    np.testing.assert_array_equal(tip, [0.45, 0.0, 0.0])
    np.testing.assert_array_equal(rotation @ [0, 0, 1], [0, 0, -1])
    trajectory = _grasp(robot, arm)
    trigger = ManualTrigger()
    trigger.dead_man = True  # never confirmed: nothing moves
    assert _execute(robot, trajectory, trigger).stop_reason == "not_confirmed"
    assert arm.moves == [] and arm.collision_force is None
    out = _execute(robot, trajectory)
    assert out.stop_reason == "force_limit", out.summary()
    assert 2.5 <= out.final_force_N <= 2.5 * 1.05
    # 2.5 N on a 60 N/m spring: about 42 mm, the tip on the trajectory's line.
    assert out.distance_m == pytest.approx(2.5 / 60.0, abs=0.002)
    assert arm.stopped == 1 and len(arm.moves) > 100
    assert robot.hold_report.startswith("at rest after"), robot.hold_report
    # The arm's own limits, set after the confirm: the backup stop on every motion, collision
    # thresholds at the limit plus the margin plus the tare's component, and the velocity
    # limit that, scaled by relative_dynamics 0.1, is 1.5 × max_speed.
    np.testing.assert_allclose(
        arm.collision_force[:3], 2.5 + BACKUP_MARGIN + np.abs(arm.estimate_bias), rtol=1e-15
    )
    assert arm.translation_velocity_limit.value * arm.relative_dynamics_factor == pytest.approx(
        SPEED_MARGIN * 0.025, rel=1e-12
    )
    assert all(len(m.reactions) == 1 for m in arm.moves[:-1]) and arm.reactions_fired == 0
    # Streamed at the control period on the robot's clock (franky fills in the 1 kHz): times
    # summed period by period, so their differences are a period to roundings of the clock's
    # few seconds (~1e-15 s; rel=1e-6 of a period is far above).
    assert np.diff(out.times).max() == pytest.approx(robot.control_period, rel=1e-6)
    assert clock.t == pytest.approx(out.times[-1], abs=0.05)
    # Every target kept the starting orientation.
    np.testing.assert_array_equal(arm.moves[-2].target.quaternion, [1, 0, 0, 0])


def test_a_real_arm_needs_a_bounded_configuration_and_a_held_confirm():
    robot, arm, _ = _robot()
    trajectory = _grasp(robot, arm)
    with pytest.raises(InputError, match="only a simulated robot"):
        Executor(robot, safety_config("phantom", **BOX), AutoTrigger())
    with pytest.raises(InputError, match="runs only while a confirm is held"):
        Executor(robot, safety_config("phantom", **BOX), ManualTrigger())
    for overrides, words in [
        ({"workspace_min": (0.3, None, -0.1)}, r"workspace_min\[y\] is not set"),
        ({"max_travel": None}, "needs max_travel"),
        ({"max_speed": 0.08}, "max_speed = 0.08 exceeds the real-arm cap 0.05"),
        ({"max_extra_distance": 0.1}, "max_extra_distance = 0.1 exceeds"),
        ({"max_travel": 0.3}, "max_travel = 0.3 exceeds"),
        ({"rise_after": None}, "force-rise check"),
    ]:
        with pytest.raises(InputError, match=words):
            _execute(robot, trajectory, **overrides)
    assert arm.moves == []


def test_an_untared_or_badly_biased_sensor_is_refused():
    robot, arm, _ = _robot()
    out = _execute(robot, _grasp(robot, arm, tare=False))
    assert out.stop_reason == "refused" and "was not tared" in out.message
    robot, arm, _ = _robot()
    arm.estimate_bias = np.array([0.0, 0.0, 15.0])  # a sensor mounted wrong, or overloaded
    out = _execute(robot, _grasp(robot, arm))
    assert out.stop_reason == "refused" and "bias is 15.00 N" in out.message, out.message
    assert out.bias_N == pytest.approx((0.0, 0.0, -15.0)) and arm.moves == []


def test_the_tool_weight_is_tared_and_the_limit_holds_on_the_true_force():
    for source in ("estimate", "sensor"):
        robot_kw, arm_box = {}, []

        def offset_sensor(box=arm_box):
            # A wrist sensor with its own 1.2 N offset; stamps on the monotonic clock.
            arm = box[0]
            return -arm._applied_force() + [0.0, 0.0, 1.2], np.zeros(3), arm.clock_now()

        if source == "sensor":
            robot_kw["wrench_source"] = callable_source(offset_sensor)
        robot, arm, _ = _robot(**robot_kw)
        arm_box.append(arm)
        arm.estimate_bias = np.array([0.0, 0.0, 2.0])  # the tool's weight, not in the load
        out = _execute(robot, _grasp(robot, arm))
        assert out.stop_reason == "force_limit", (source, out.summary())
        # Stopped by the executor at the true 2.5 N (not at 2.5 N of weight plus pull), and
        # the arm's backup, relative to its tare, did not fire.
        assert 2.5 <= _true_force(arm) <= 2.5 * 1.05, source
        assert arm.reactions_fired == 0
        assert arm.collision_force[2] == pytest.approx(2.5 + BACKUP_MARGIN + 2.0, abs=1e-12)


def test_stamps_that_are_frozen_or_from_another_clock_stop_the_arm():
    # The arm's estimate carries the state's time: frozen state (a stalled connection).
    robot, arm, clock = _robot()
    trajectory = _grasp(robot, arm)
    frozen = {}
    real_state = type(arm).state

    def state(self):
        s = real_state.fget(self)
        if clock.t > 0.3:
            frozen.setdefault("time", s.time)
            s.time = frozen["time"]
        return s

    type(arm).state = property(state)
    try:
        out = _execute(robot, trajectory)
    finally:
        type(arm).state = real_state
    assert out.stop_reason == "fault" and out.fault == "stale_force", out.summary()
    assert arm.stopped == 1
    # A sensor stamping with the wall clock but declared monotonic: stamps 1.7e9 s ahead.
    robot, arm, clock = _robot(
        wrench_source=callable_source(lambda: (np.zeros(3), np.zeros(3), clock.wall()))
    )
    out = _execute(robot, _grasp(robot, arm))
    assert out.stop_reason == "fault" and out.fault == "bad_stamp"
    assert "another clock" in out.message
    assert [m for m in arm.moves if not isinstance(m, fake_franky.CartesianStopMotion)] == []
    # Declared as the wall clock, the same stamps are taken to the robot's clock.
    robot, arm, clock = _robot(
        wrench_source=callable_source(
            lambda: (-arm._applied_force(), np.zeros(3), clock.wall()), clock="wall"
        )
    )
    reading = robot.wrench()
    assert reading.stamp == pytest.approx(robot.time(), abs=1e-6)  # 1.7e9 s: rounding ~2e-7
    assert _execute(robot, _grasp(robot, arm)).stop_reason == "force_limit"


def test_a_singular_configuration_refuses_and_a_disagreement_is_a_fault():
    robot, arm, _ = _robot()
    trajectory = _grasp(robot, arm)
    arm.singular = True  # the arm's estimate reads zeros there
    robot.wrench()
    assert "singular" in " ".join(robot.health().faults)
    out = _execute(robot, trajectory)
    assert out.stop_reason == "refused" and "singular" in out.message
    # A wrist sensor that reads 0.5 N while the arm's estimate grows by 6 N.
    robot, arm, _ = _robot(
        wrench_source=callable_source(lambda: (np.array([0, 0, 0.5]), np.zeros(3), 0.0))
    )
    robot.tare(3)
    arm.estimate_bias = arm.estimate_bias + [0.0, 0.0, 6.0]
    robot.wrench()
    (fault,) = robot.health().faults
    assert "disagree by 6.0 N" in fault


def _stuck_sensor(arm_box: list, jitter: float, stuck: dict):
    """A sensor driver that keeps stamping its last value once the pull reaches 1 N, with
    ``jitter`` N of last-bit noise on it (0: identical to the bit)."""

    def read():
        arm = arm_box[0]
        force = -arm._applied_force()
        if np.linalg.norm(force) >= 1.0:
            force = stuck.setdefault("value", force)
            stuck.setdefault("at", arm.clock_now())
            force = force + jitter * np.array([np.sin(arm.clock_now() * 1e3), 0.0, 0.0])
        return force, np.zeros(3), arm.clock_now()

    return read


def test_a_sensor_stuck_on_one_value_is_stopped_by_the_arms_own_reaction():
    # The sensor's driver keeps sending its last value, with noise on it (so the frozen-value
    # check cannot tell), once the pull reaches 1 N: the executor sees 1 N for ever; the arm's
    # reaction on its own loop stops at limit + 1 N.
    arm_box: list = []
    read = _stuck_sensor(arm_box, 1e-6, {})

    robot, arm, _ = _robot(wrench_source=callable_source(read))
    arm_box.append(arm)
    trajectory = robot.tool_pose()[0] + np.linspace(0, 0.09, 80)[:, None] * PULL
    robot.tare(3)
    arm.anchor = robot.tool_pose()[0].copy()
    out = _execute(robot, trajectory)
    assert arm.reactions_fired == 1
    assert out.stop_reason == "fault" and out.fault == "robot_fault", out.summary()
    assert "the arm's own force stop fired" in out.message
    # The arm stopped within one 1 kHz tick of 3.5 N: 60 N/m × 1.5 × 25 mm/s × 1 ms.
    assert 2.5 + BACKUP_MARGIN <= _true_force(arm) <= 2.5 + BACKUP_MARGIN + 60 * 0.0375 * 0.001


def test_a_sensor_stuck_to_the_last_bit_is_held_by_the_executor_within_2_mm():
    arm_box: list = []
    stuck: dict = {}
    robot, arm, _ = _robot(wrench_source=callable_source(_stuck_sensor(arm_box, 0.0, stuck)))
    arm_box.append(arm)
    trajectory = robot.tool_pose()[0] + np.linspace(0, 0.09, 80)[:, None] * PULL
    robot.tare(3)
    arm.anchor = robot.tool_pose()[0].copy()
    out = _execute(robot, trajectory)
    assert out.stop_reason == "fault" and out.fault == "frozen_force", out.summary()
    assert arm.reactions_fired == 0
    # From the freeze (1 N) to the hold: 2 mm of commanded path and the arm's own lag.
    frozen_at = int(np.argmax(np.linalg.norm(out.forces, axis=1) >= 1.0))
    after = np.linalg.norm(out.positions[-1] - out.positions[frozen_at])
    assert after <= 0.002 + 0.5e-3, after
    assert _true_force(arm) < 2.5


def test_a_reflex_pending_at_connect_needs_an_acknowledgement():
    fake_franky.FakeArm.pending_error = True
    with pytest.raises(RobotError, match="pending from before"):
        _robot()
    robot, arm, _ = _robot(acknowledge_errors=True)
    assert not arm.has_errors and robot.health().ok


def test_a_reflex_or_a_failing_sensor_mid_motion_ends_in_a_hold():
    robot, arm, clock = _robot()
    trajectory = _grasp(robot, arm)

    def reflex():
        arm.has_errors, arm.reflex = True, "communication_constraints_violation"
        arm.target = arm.flange.copy()

    clock.at(clock.t + 0.3, reflex)
    out = _execute(robot, trajectory)
    assert out.stop_reason == "fault" and out.fault == "robot_fault", out.summary()
    assert "reflex" in out.message
    # libfranka has stopped the arm itself; it refuses the stop motion until recovered.
    assert robot.hold_report.startswith("the stop motion was refused")
    # A wrist sensor that fails: one line naming it, and a hold.
    calls = []

    def read():
        calls.append(1)
        if len(calls) > 20:
            raise OSError("USB device disconnected")
        return np.zeros(3), np.zeros(3), clock.now()

    robot, arm, clock = _robot(wrench_source=callable_source(read))
    robot.tare(3)
    arm.anchor = robot.tool_pose()[0].copy()
    trajectory = robot.tool_pose()[0] + np.linspace(0, 0.06, 50)[:, None] * PULL
    out = _execute(robot, trajectory)
    assert out.stop_reason == "fault" and out.fault == "robot_lost"
    assert "wrist force sensor: cannot read it (USB device disconnected)" in out.message
    assert arm.stopped == 1


def test_ctrl_c_while_streaming_holds_the_arm_first():
    robot, arm, clock = _robot()
    trajectory = _grasp(robot, arm)

    def interrupt():
        raise KeyboardInterrupt

    clock.at(clock.t + 0.2, interrupt)
    with pytest.raises(KeyboardInterrupt):
        _execute(robot, trajectory)
    assert arm.stopped == 1 and isinstance(arm.moves[-1], fake_franky.CartesianStopMotion)


def test_a_hold_that_does_not_come_to_rest_says_so():
    robot, arm, _ = _robot()
    arm.creep = 0.01
    robot.hold()
    assert robot.hold_report == "not at rest 1.0 s after the stop"
    arm.creep = 0.0
    robot.hold()
    assert robot.hold_report.startswith("at rest after")


def test_missing_franky_says_what_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "franky", None)  # `import franky` now fails
    with pytest.raises(InputError, match=r"dkmp\[franka\]"):
        FrankaRobot("10.0.0.1")


def test_external_wrench_source_is_used_and_stamped():
    calls = []

    def sensor():
        calls.append(1)
        return np.array([0.0, 0.0, 1.5]), np.zeros(3), 123.0

    robot, _, clock = _robot(wrench_source=callable_source(sensor))
    reading = robot.wrench()
    assert calls and reading.magnitude == 1.5  # √(1.5²) = √2.25, exact
    assert reading.stamp == 123.0 - 0.0  # monotonic stamps, less the connect time 0
    with pytest.raises(InputError, match="clock"):
        _robot(wrench_source=lambda: None)
    with pytest.raises(InputError, match="clock: expected one of monotonic, wall"):
        callable_source(sensor, clock="gps")


def test_an_idle_arm_and_a_drifting_arm_clock_do_not_fault():
    """Between the tare and the confirm the loop is idle (seconds to minutes): its first step
    still waits a period, so the arm's state, and its time, move on.  The arm's clock drifts
    against the PC's (here 50 ppm over two minutes, 6 ms): re-anchored at every start."""
    robot, arm, clock = _robot()
    arm.clock_drift = 50e-6
    clock.sleep(120.0)
    trajectory = _grasp(robot, arm)
    clock.sleep(1.0)  # the surgeon looks at the plan
    before = clock.t
    robot.step()
    assert clock.t - before == pytest.approx(robot.control_period, rel=1e-9)
    out = _execute(robot, trajectory)
    assert out.stop_reason == "force_limit", out.summary()
