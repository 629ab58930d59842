"""A robot for executor tests: a tool that follows its commands one control step late, pulling
on a tissue whose force grows with the tool's displacement (F = a x² + b x, the form of the
paper's reference [24]), with faults that a test can switch on."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dkmp.robot.base import Robot, RobotError, RobotHealth, WrenchReading


class FakeTissueRobot(Robot):
    simulated = True

    def __init__(
        self,
        a: float = 2000.0,
        b: float = 10.0,
        start: tuple[float, float, float] = (0.4, 0.0, 0.2),
        period: float = 0.002,
    ) -> None:
        self.a, self.b = a, b
        self.start = np.array(start, float)
        self.period = period
        self.t = 0.0
        self.position = self.start.copy()
        self.target = self.start.copy()
        self.commands: list[np.ndarray] = []
        self.holds = 0
        self.steps = 0
        # Faults a test can set: a function of the step count returning True while active.
        self.stale_after_step: int | None = None
        self.nan_at_step: int | None = None
        self.spike_at_step: int | None = None
        self.offset_at_step: int | None = None
        self.lost_at_step: int | None = None
        self.joint_limit_at_step: int | None = None
        self.future_at_step: int | None = None  # stamps on another clock from then on
        self.sensor_bias = np.zeros(3)  # what the sensor adds to the true force
        self.on_step: Callable[[int], None] | None = None
        self._stamp = 0.0

    # the tissue
    def tissue_force(self, position: np.ndarray) -> np.ndarray:
        d = position - self.start
        x = float(np.linalg.norm(d))
        if x == 0:
            return np.zeros(3)
        return -(self.a * x * x + self.b * x) * d / x  # pulls back towards the attachment

    # the interface
    @property
    def control_period(self) -> float:
        return self.period

    def time(self) -> float:
        return self.t

    def _check_lost(self) -> None:
        if self.lost_at_step is not None and self.steps >= self.lost_at_step:
            raise RobotError("connection reset by peer")

    def tool_pose(self):
        self._check_lost()
        p = self.position.copy()
        if self.offset_at_step is not None and self.steps >= self.offset_at_step:
            p = p + np.array([0.02, 0.0, 0.0])
        return p, np.eye(3)

    def wrench(self) -> WrenchReading:
        self._check_lost()
        force = self.tissue_force(self.position) + self.sensor_bias
        force = self._untared(force)
        if self.nan_at_step is not None and self.steps >= self.nan_at_step:
            force = np.array([np.nan, 0.0, 0.0])
        if self.spike_at_step is not None and self.steps == self.spike_at_step:
            force = force + np.array([0.0, 0.0, 5.0])
        if self.stale_after_step is None or self.steps < self.stale_after_step:
            self._stamp = self.t
        if self.future_at_step is not None and self.steps >= self.future_at_step:
            return WrenchReading(force, np.zeros(3), self._stamp + 1.7e9)  # time.time()
        return WrenchReading(force, np.zeros(3), self._stamp)

    def command(self, position) -> None:
        self._check_lost()
        self.target = np.array(position, float)
        self.commands.append(self.target.copy())

    def step(self) -> None:
        self._check_lost()
        self.position = self.target.copy()  # one control step of lag
        self.t += self.period
        self.steps += 1
        if self.on_step is not None:
            self.on_step(self.steps)

    def hold(self) -> None:
        self.holds += 1
        self.target = self.position.copy()

    def health(self) -> RobotHealth:
        self._check_lost()
        near = self.joint_limit_at_step is not None and self.steps >= self.joint_limit_at_step
        return RobotHealth(connected=True, near_joint_limit=near)


def straight_trajectory(start, direction=(0.3, 0.4, 1.0), length=0.06, n=100) -> np.ndarray:
    u = np.asarray(direction, float)
    u /= np.linalg.norm(u)
    return np.asarray(start, float) + np.linspace(0, length, n)[:, None] * u
