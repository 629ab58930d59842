"""A whole retraction on the Franka adapter (the fake of franky, in real time) with the wrist
force from a Net F/T box over UDP (the RDT server of tests/hardware): the executor stops at the
limit on the sensor's reading, and a stream that stops mid-pull is a stale_force hold.

The box sends one record per control period, from the test's own thread right after each
``step()`` (a real box streams at 1-7 kHz, faster than the 100 Hz loop): deterministic however
busy the machine is, and the fake arm is only ever touched from one thread."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hardware.rdt_server import RdtServer

from dkmp.hardware.force import MountedSensor
from dkmp.hardware.netft import NetFTSensor
from dkmp.robot.control.executor import Executor
from dkmp.robot.franka import FrankaRobot
from dkmp.scenario import safety_config

from . import fake_franky
from .test_franka_adapter import BOX, PULL, HeldTrigger

#: The sensor in the end-effector frame: turned 90° about the EE's z (a mount of the paper's
#: kind), so that a missing rotation would show.
MOUNT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: Counts per N of this box (a Net F/T's calibration page gives its own).
CPF = 1_000_000.0


class _WallClock:
    def now(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


@pytest.fixture
def setup():
    fake_franky.FakeArm.clock = _WallClock()
    state: dict = {"robot": None}

    def counts():
        # What the box measures: the tissue's pull on the tool (the negative of what the arm
        # applies) in the sensor frame, in counts.
        robot = state["robot"]
        if robot is None:
            return (0,) * 6
        arm = fake_franky.FakeArm.instances[-1]
        pull = -arm._applied_force()
        r = robot.tool_pose()[1] @ MOUNT
        return tuple(int(round(c * CPF)) for c in r.T @ pull) + (0, 0, 0)

    server = RdtServer(counts, period=None)
    sensor = NetFTSensor("127.0.0.1", server.port, counts_per_force=CPF)
    sensor.connect()
    box: list = []
    mounted = MountedSensor(sensor, MOUNT, lambda: box[0].tool_pose()[1])
    robot = FrankaRobot(
        "172.16.0.2",
        tool_offset=(0.0, 0.0, 0.3),
        franky_module=fake_franky.module,
        clock=fake_franky.FakeArm.clock,
        wrench_source=mounted,
    )
    box.append(robot)
    state["robot"] = robot
    step = robot.step

    def step_and_measure():
        step()
        server.send_record()  # the box's newest record, in the sensor's buffer on return

    robot.step = step_and_measure
    yield robot, fake_franky.FakeArm.instances[-1], server
    sensor.close()
    server.close()
    fake_franky.FakeArm.clock = None


def _pull(robot, arm):
    robot.tare(5)
    tip, _ = robot.tool_pose()
    arm.anchor = tip.copy()
    trajectory = tip + np.linspace(0, 0.09, 60)[:, None] * PULL
    config = safety_config("ex-vivo", **BOX)
    return Executor(robot, config, HeldTrigger(), confirm_timeout=0.5).execute(trajectory)


def test_the_limit_holds_on_the_boxs_reading(setup):
    robot, arm, _ = setup
    out = _pull(robot, arm)
    assert out.stop_reason == "force_limit", out.summary()
    # The true force at the stop: the limit, plus at most what one control period (10 ms at
    # 25 mm/s on the 60 N/m spring: 0.015 N) adds; the record is of the period's end.
    true = float(np.linalg.norm(arm._applied_force()))
    assert 2.5 <= true <= 2.5 + 0.05, true


def test_a_stream_that_stops_mid_pull_is_a_stale_force_hold(setup):
    robot, arm, server = setup
    steps = {"n": 0}
    step = robot.step

    def step_then_go_silent():
        steps["n"] += 1
        if steps["n"] == 60:  # some 0.6 s into the pull: the box stops sending
            server.paused = True
        step()

    robot.step = step_then_go_silent
    out = _pull(robot, arm)
    assert out.stop_reason == "fault" and out.fault == "stale_force", out.summary()
    assert arm.stopped >= 1 and float(np.linalg.norm(arm._applied_force())) < 2.5
