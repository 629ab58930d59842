"""A robot whose every control period is reported to a watcher (a live view of the motion).

:class:`WatchedRobot` passes every call through to the robot it wraps and, after each
:meth:`~dkmp.robot.base.Robot.step`, calls ``watch()`` in the same thread: between two control
periods, when the robot and (in simulation) the scene may be read without a race.  The
executor sees no difference; a watcher that raises is ignored (a view must never stop a
retraction), and one that sleeps paces a simulation to the wall clock.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dkmp.robot.base import Robot, RobotHealth, WrenchReading


class WatchedRobot(Robot):
    """``robot`` with ``watch()`` called after every control period.

    Parameters
    ----------
    robot : Robot
    watch : callable
        Called without arguments after each :meth:`step`; its exceptions are counted in
        :attr:`watch_errors` and otherwise ignored.
    """

    def __init__(self, robot: Robot, watch: Callable[[], None]) -> None:
        self.robot = robot
        self.watch = watch
        self.watch_errors = 0
        self.simulated = robot.simulated

    @property
    def control_period(self) -> float:
        return self.robot.control_period

    def time(self) -> float:
        return self.robot.time()

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.tool_pose()

    def wrench(self) -> WrenchReading:
        return self.robot.wrench()

    def command(self, position: np.ndarray) -> None:
        self.robot.command(position)

    def step(self) -> None:
        self.robot.step()
        try:
            self.watch()
        except Exception:  # noqa: BLE001 (a failing view must not stop the retraction)
            self.watch_errors += 1

    def hold(self) -> None:
        self.robot.hold()

    def health(self) -> RobotHealth:
        return self.robot.health()
