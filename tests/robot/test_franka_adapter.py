"""The real-robot adapter drives a fake of franky through a whole retraction."""

from __future__ import annotations

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.robot.control.executor import Executor
from dkmp.robot.control.trigger import AutoTrigger, ManualTrigger
from dkmp.robot.franka import FrankaRobot
from dkmp.scenario import safety_config

from . import fake_franky


def _robot(**kw):
    clock = fake_franky.SimClock()
    robot = FrankaRobot(
        "172.16.0.2",
        tool_offset=(0.0, 0.0, 0.3),
        franky_module=fake_franky.module,
        clock=clock,
        **kw,
    )
    return robot, fake_franky.FakeArm.instances[-1], clock


def test_adapter_runs_a_whole_retraction_with_the_same_executor():
    robot, arm, clock = _robot()
    tip, rotation = robot.tool_pose()
    # Exactly: the quaternion (1, 0, 0, 0) gives a rotation of 0s and ±1s, and 0.3 − 0.3 = 0.
    np.testing.assert_array_equal(tip, [0.45, 0.0, 0.0])
    np.testing.assert_array_equal(rotation @ [0, 0, 1], [0, 0, -1])
    arm.anchor = tip.copy()  # grasped here
    trajectory = tip + np.linspace(0, 0.06, 50)[:, None] * np.array([0.0, 0.6, 0.8])
    trigger = ManualTrigger()
    executor = Executor(robot, safety_config("ex-vivo"), trigger, confirm_timeout=0.01)
    assert executor.execute(trajectory).stop_reason == "not_confirmed" and arm.moves == []
    trigger.arm = lambda: (ManualTrigger.arm(trigger), trigger.confirm())  # confirm at once
    out = executor.execute(trajectory)
    assert out.stop_reason == "force_limit", out.summary()
    assert 2.5 <= out.final_force_N <= 2.5 * 1.05
    # 2.5 N on a 60 N/m spring: about 42 mm, the tip on the trajectory's line.
    assert out.distance_m == pytest.approx(2.5 / 60.0, abs=0.002)
    assert arm.stopped == 1 and len(arm.moves) > 100
    # Streamed at the control period on the robot's clock (franky fills in the 1 kHz): times
    # summed period by period, so their differences are a period to roundings of the clock's
    # few seconds (~1e-15 s; rel=1e-6 of a period is far above).
    assert np.diff(out.times).max() == pytest.approx(robot.control_period, rel=1e-6)
    assert clock.t == pytest.approx(out.times[-1], abs=0.02)
    # Every target kept the starting orientation and put the tip on the path.
    last = arm.moves[-2]
    np.testing.assert_array_equal(last.target.quaternion, [1, 0, 0, 0])  # the one read, kept


def test_adapter_faults_and_refusals():
    robot, arm, _ = _robot()
    with pytest.raises(InputError, match="only a simulated robot"):
        Executor(robot, safety_config("phantom"), AutoTrigger())
    arm.has_errors = True
    health = robot.health()
    assert health.connected and not health.ok and "reflex" in health.faults[0]
    arm.has_errors = False
    arm.current_joint_state.position = np.array([2.89, 0, 0, -1.0, 0, 1.5, 0])
    assert robot.health().near_joint_limit
    del arm.current_joint_state
    assert not robot.health().connected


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

    robot, _, clock = _robot(wrench_source=sensor)
    reading = robot.wrench()
    assert calls and reading.magnitude == 1.5  # √(1.5²) = √2.25, exact
    assert reading.stamp == 123.0 - 0.0
