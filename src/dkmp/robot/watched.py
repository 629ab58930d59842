"""A robot whose every control period is reported to a watcher (a live view of the motion).

:class:`WatchedRobot` passes every call through to the robot it wraps and, after each
:meth:`~dkmp.robot.base.Robot.step`, calls ``watch()`` in the same thread: between two control
periods, when the robot and (in simulation) the scene may be read without a race.  The
executor sees no difference; a watcher that raises is ignored (a view must never stop a
retraction), and one that sleeps paces a simulation to the wall clock.
"""

from __future__ import annotations

import warnings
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
        :attr:`watch_errors` (the first one also warned about, once, as a RuntimeWarning:
        a failing view is said, not hidden) and otherwise ignored.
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

    @property
    def bias(self):  # the wrapped robot's tare
        return self.robot.bias

    def tare(self, samples: int = 25) -> np.ndarray:
        return self.robot.tare(samples)

    def prepare(self, safety) -> None:
        self.robot.prepare(safety)

    def commanded_position(self) -> np.ndarray | None:
        return self.robot.commanded_position()

    def step(self) -> None:
        self.robot.step()
        try:
            self.watch()
        except Exception as exc:  # noqa: BLE001 (a failing view must not stop the retraction)
            self.watch_errors += 1
            if self.watch_errors == 1:
                warnings.warn(
                    f"the live view failed ({type(exc).__name__}: {exc}); the retraction goes "
                    "on without it",
                    RuntimeWarning,
                    stacklevel=2,
                )

    def hold(self) -> None:
        self.robot.hold()

    def health(self) -> RobotHealth:
        return self.robot.health()
