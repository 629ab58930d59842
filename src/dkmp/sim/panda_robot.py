"""The simulated Franka Panda behind the one robot interface (:class:`dkmp.robot.base.Robot`).

:class:`SimulatedPanda` wraps a :class:`dkmp.sim.panda.SimPanda` (the MuJoCo arm with its
Cartesian controller and wrist sensor) and speaks the robot's base frame: the scene works in
its world frame, the arm's base stands somewhere in it (:attr:`base_from_world`).
"""

from __future__ import annotations

import numpy as np

from dkmp.robot.base import Robot, RobotHealth, WrenchReading
from dkmp.sim.panda import SimPanda


class SimulatedPanda(Robot):
    """A :class:`SimPanda` as a :class:`Robot` (base frame in and out).

    Parameters
    ----------
    panda : SimPanda
        The arm in its compiled scene.
    scene : dkmp.sim.scene.Scene, optional
        The surgical scene the arm is the tool of (see :mod:`dkmp.sim.panda_scene`); a
        control period then steps the scene (which runs the arm's controller).  Without it the
        arm's own model is stepped.
    """

    simulated = True

    def __init__(self, panda: SimPanda, scene=None) -> None:
        self.panda = panda
        self.scene = scene
        world_from_base = panda.handle.base_transform
        self._rot = world_from_base[:3, :3].copy()  # base → world
        self._origin = world_from_base[:3, 3].copy()

    @property
    def base_from_world(self) -> np.ndarray:
        """The 4 × 4 transform taking world (scene) coordinates to the robot base frame."""
        out = np.eye(4)
        out[:3, :3] = self._rot.T
        out[:3, 3] = -self._rot.T @ self._origin
        return out

    def to_base(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) in the base frame."""
        return (np.asarray(points, float) - self._origin) @ self._rot

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Base-frame points (..., 3) in the world frame."""
        return np.asarray(points, float) @ self._rot.T + self._origin

    @property
    def control_period(self) -> float:
        return self.panda.control_period

    def time(self) -> float:
        return self.panda.time

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        position, rotation = self.panda.tip_pose()
        return self.to_base(position), self._rot.T @ rotation

    def wrench(self) -> WrenchReading:
        force, torque = self.panda.wrench("world")
        return WrenchReading(self._untared(force @ self._rot), torque @ self._rot, self.panda.time)

    def command(self, position: np.ndarray) -> None:
        self.panda.command(self.to_world(position))

    def step(self) -> None:
        if self.scene is not None:
            self.scene.step(int(round(self.panda.control_period / self.scene.config.timestep)))
        else:
            self.panda.step()

    def commanded_position(self) -> np.ndarray:
        """The controller's goal (base frame): where it holds the tool."""
        return self.to_base(self.panda.goal()[0])

    def hold(self) -> None:
        """Stop streaming and keep the last commanded pose, as a real arm's stop motion does
        (its controller stays on the commanded target; commanding the measured tip instead
        would drop the controller's preload under the tissue's pull, a step of the tool)."""
        return None

    def health(self) -> RobotHealth:
        h = self.panda.health()
        faults = []
        if h.singular:
            faults.append("singular configuration")
        if h.torque_ratio >= 1.0:
            faults.append("joint torque at its limit")
        return RobotHealth(connected=True, near_joint_limit=h.near_limit, faults=tuple(faults))
