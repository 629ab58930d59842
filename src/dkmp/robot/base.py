"""One robot interface: what the executor needs from a robot, and nothing about which robot.

A :class:`Robot` streams Cartesian targets of its tool tip at a fixed control rate, reports the
tool pose and the wrist wrench with the time they were measured, holds safely on request, and
says how it is.  Everything is in the robot's base frame, in metres, newtons and seconds.
Implementations: :class:`dkmp.sim.panda_robot.SimulatedPanda` (the MuJoCo Panda of the
simulated scene) and :class:`dkmp.robot.franka.FrankaRobot` (a real Franka arm through
franky-control).  No code outside the implementations knows which one it talks to.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from dkmp import _exact
from dkmp.errors import DkmpError

#: Name of the frame every robot quantity is expressed in.
BASE_FRAME = "base"


class RobotError(DkmpError):
    """The robot cannot be reached or refused a command (the executor treats it as lost)."""


@dataclass(frozen=True, eq=False)
class WrenchReading:
    """One reading of the wrist force-torque sensor.

    Attributes
    ----------
    force : ndarray, shape (3,)
        Force (N) the environment applies to the tool (the tissue's pull), base frame.
    torque : ndarray, shape (3,)
        Torque (N m) about the sensor origin, base frame.
    stamp : float
        Robot clock time (s) of the measurement; a reading that stops advancing is stale.
    """

    force: np.ndarray
    torque: np.ndarray
    stamp: float

    @property
    def magnitude(self) -> float:
        """|force| (N)."""
        return _exact.norm(self.force)


@dataclass(frozen=True)
class RobotHealth:
    """How the robot is, before the next control period.

    Attributes
    ----------
    connected : bool
        The robot answers (a real arm: the control connection is up and not in reflex).
    near_joint_limit : bool
        Some joint is close to its limit: further motion in this direction is refused.
    faults : tuple of str
        Other robot-level problems in plain words (e.g. "singular configuration",
        "joint torque at its limit"); empty when all is well.
    """

    connected: bool = True
    near_joint_limit: bool = False
    faults: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return self.connected and not self.near_joint_limit and not self.faults


class Robot(abc.ABC):
    """A robot whose tool tip follows streamed Cartesian targets (see the module docstring).

    Attributes
    ----------
    simulated : bool
        True for a simulated robot (the only kind the ``auto`` confirm trigger may drive).
    """

    simulated: bool = False
    #: The force sensor's bias (N, (3,)) a :meth:`tare` measured, subtracted from every
    #: :meth:`wrench` reading; None before a tare.
    bias: np.ndarray | None = None

    @property
    @abc.abstractmethod
    def control_period(self) -> float:
        """Seconds between two streamed targets (the executor's loop period)."""

    @abc.abstractmethod
    def time(self) -> float:
        """The robot clock (s): simulation time, or a monotonic clock of the real robot."""

    @abc.abstractmethod
    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured tool-tip position (3,) and rotation (3, 3), base frame."""

    @abc.abstractmethod
    def wrench(self) -> WrenchReading:
        """The latest wrist force-torque reading."""

    @abc.abstractmethod
    def command(self, position: np.ndarray) -> None:
        """Stream the next tool-tip target position (3,), base frame; the tool's orientation is
        held (a retraction translates the grasper)."""

    @abc.abstractmethod
    def step(self) -> None:
        """Let one control period pass (a simulation advances its physics; a real robot waits
        for its next cycle)."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Safe hold: stop all motion where the tool is now, keeping the grasp and its tension.
        Must not raise (best effort on a robot that is lost)."""

    @abc.abstractmethod
    def health(self) -> RobotHealth:
        """The robot's state (see :class:`RobotHealth`)."""

    def commanded_position(self) -> np.ndarray | None:
        """Where the robot's controller holds the tool now (base frame, (3,)), or None when
        it does not say.  The executor's first target is a step from there: after a hold the
        controller stays on its last target, which under the tissue's load the measured tip
        does not quite reach.  Default: None (the measured tip is used)."""
        return None

    def prepare(self, safety) -> None:
        """Before the first command of a retraction under ``safety``
        (:class:`dkmp.scenario.SafetyConfig`): a robot that can enforce limits on its own
        loop sets them here (a real arm's collision thresholds and velocity limit).  Default:
        nothing."""
        return None

    def tare(self, samples: int = 25) -> np.ndarray:
        """Measure the force sensor's bias with the tool free and at rest (no grasp), over
        ``samples`` control periods, and subtract it from every later reading; returns it
        (N, (3,)).  Call before the grasp."""
        if not isinstance(samples, int) or not 1 <= samples <= 10_000:
            raise ValueError(f"samples: expected 1..10000 readings, got {samples!r}")
        self.bias = None
        forces = []
        for _ in range(samples):
            forces.append(np.asarray(self.wrench().force, float))
            self.step()
        self.bias = np.mean(forces, axis=0)
        return self.bias.copy()

    def _untared(self, force: np.ndarray) -> np.ndarray:
        """``force`` less the tare's bias (for the implementations' :meth:`wrench`)."""
        force = np.asarray(force, float)
        return force if self.bias is None else force - self.bias
