"""Robot benchmark: the simulated Panda with the tissue, and the executor's control rate.

Run single-threaded (threads are pinned here, before numpy loads)::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_robot.py

Goals (the robot issue): the simulated Panda holding the tissue at least as fast as real time on
one core, and the executor's loop at 500 Hz or more.  Two rates are reported for the executor:
what it holds on the simulated Panda (there the physics sets the pace), and its own capacity,
with a robot that costs nothing (what it could hold on a real arm, whose physics is free).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine_line, median_seconds  # noqa: E402

from dkmp.robot.base import Robot, RobotHealth, WrenchReading  # noqa: E402
from dkmp.robot.control.executor import Executor  # noqa: E402
from dkmp.robot.control.trigger import AutoTrigger  # noqa: E402
from dkmp.scenario import safety_config  # noqa: E402
from dkmp.sim import _mujoco  # noqa: E402
from dkmp.sim.panda_scene import panda_scene  # noqa: E402
from dkmp.sim.scene import SceneSpec  # noqa: E402

mujoco = _mujoco.load()
RTF_GOAL = 1.0
RATE_GOAL = 500.0
REPEATS = 3


class _FreeRobot(Robot):
    """A robot that costs nothing: the tip is where it was commanded, on a linear spring."""

    simulated = True

    def __init__(self) -> None:
        self.t, self.p = 0.0, np.zeros(3)

    @property
    def control_period(self) -> float:
        return 0.002

    def time(self) -> float:
        return self.t

    def tool_pose(self):
        return self.p.copy(), np.eye(3)

    def wrench(self) -> WrenchReading:
        return WrenchReading(-40.0 * self.p, np.zeros(3), self.t)

    def command(self, position) -> None:
        self._next = np.asarray(position, float)

    def step(self) -> None:
        self.p, self.t = self._next, self.t + 0.002

    def hold(self) -> None:
        pass

    def health(self) -> RobotHealth:
        return RobotHealth()


def _pull(scene, robot, scenario: str):
    start = scene.grasper_position()
    s = np.linspace(0.0, 0.09, 120)[:, None]
    path = start + s * np.array([0.25, 0.55, 0.8]) / np.linalg.norm([0.25, 0.55, 0.8])
    executor = Executor(robot, safety_config(scenario), AutoTrigger())
    t0 = time.perf_counter()
    out = executor.execute(robot.to_base(path))
    return out, time.perf_counter() - t0


def main() -> None:
    print(machine_line(f"mujoco {mujoco.__version__}", f"numpy {np.__version__}"))
    rows = []
    for scenario, specimen in (("phantom", "phantom-1"), ("ex-vivo", "liver-a")):
        rtf, rates = [], []
        for k in range(REPEATS):
            scene, robot = panda_scene(SceneSpec(scenario, specimen, 0.4, grasp_u=0.1 * k))
            out, wall = _pull(scene, robot, scenario)
            rtf.append(out.duration_s / wall)
            rates.append((len(out.times) - 1) / wall)
            scene.close()
        rows.append(
            (
                f"Panda + tissue ({scenario}), executor retraction: sim s per wall s",
                statistics.median(rtf),
                RTF_GOAL,
                f"stop: {out.stop_reason}, "
                f"{out.duration_s:.1f} s simulated at a {robot.control_period * 1e3:.0f} ms step",
            )
        )
        rows.append(
            (
                f"executor loop on the simulated Panda ({scenario}): control steps per wall s",
                statistics.median(rates),
                RATE_GOAL,
                "physics-bound",
            )
        )
    free = _FreeRobot()
    trajectory = np.linspace(0.0, 1.0, 100)[:, None] * np.array([0.0, 0.05, 0.08])

    def run_free():
        free.t, free.p = 0.0, np.zeros(3)
        return Executor(free, safety_config("ex-vivo"), AutoTrigger()).execute(trajectory)

    steps = len(run_free().times) - 1
    per_run = median_seconds(run_free, repeats=5)
    rows.append(
        (
            "executor loop capacity (a robot that costs nothing): steps per s",
            steps / per_run,
            RATE_GOAL,
            f"{per_run / steps * 1e6:.0f} us per control step",
        )
    )
    print(f"\n| {'what':74s} | {'median':>10s} | {'goal':>6s} | {'ratio':>6s} | notes")
    print(f"|{'-' * 76}|{'-' * 12}|{'-' * 8}|{'-' * 8}|------")
    for what, value, goal, note in rows:
        print(f"| {what:74s} | {value:10.1f} | {goal:6g} | {value / goal:6.2f} | {note}")
    print("\nratio = median / goal (1 or more meets it)")


if __name__ == "__main__":
    main()
