"""One interface for a wrist force-torque sensor apart from the arm, and its mounting.

A :class:`ForceSensor` measures in its own frame.  :class:`MountedSensor` turns it into the
``WrenchSource`` that :class:`dkmp.robot.franka.FrankaRobot` reads (force and torque in the
robot base frame, the tissue's pull on the tool): the sensor frame rotated by its mount on the
arm's end effector, and by the end effector's orientation at the moment of the read.

Backends: :mod:`dkmp.hardware.netft` (an ATI Net F/T box over UDP).  Without an external sensor
the arm's own estimate is used (``FrankaRobot`` with no ``wrench_source``), and in simulation the
scene's wrist force (:mod:`dkmp.sim.panda_robot`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dkmp.errors import DkmpError, InputError


class SensorError(DkmpError):
    """A force sensor that cannot be reached, stopped streaming or reports a fault; the message
    is one line naming the sensor."""


@dataclass(frozen=True, eq=False)
class SensorReading:
    """One measurement in the sensor's own frame.

    Attributes
    ----------
    force : ndarray, shape (3,)
        N, the load on the sensor's tool side.
    torque : ndarray, shape (3,)
        N m, about the sensor's origin.
    stamp : float
        Seconds of the sensor's ``clock`` at which the backend received the measurement (for
        the Net F/T: when :meth:`read` drained it); the same stamp again when nothing new
        arrived (the executor takes a stamp that does not advance for a stalled sensor).
    sequence : int
        The sensor's own sample counter.
    """

    force: np.ndarray
    torque: np.ndarray
    stamp: float
    sequence: int


class ForceSensor(Protocol):
    """A wrist force-torque sensor: ``connect()``, ``read()`` the latest measurement,
    ``close()``; ``clock`` names the clock of its stamps (``"monotonic"`` or ``"wall"``) and
    ``name`` the part in error messages."""

    clock: str
    name: str

    def connect(self) -> None: ...

    def read(self) -> SensorReading: ...

    def close(self) -> None: ...


def _rotation(name: str, value) -> np.ndarray:
    r = np.asarray(value, dtype=float)
    if r.shape != (3, 3) or not np.isfinite(r).all():
        raise InputError(f"{name}: expected a finite 3 x 3 rotation matrix, got shape {r.shape}")
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise InputError(f"{name}: not a rotation (orthonormal, determinant +1)")
    return r


class MountedSensor:
    """A :class:`ForceSensor` on the end effector, read in the robot base frame.

    Parameters
    ----------
    sensor : ForceSensor
    mount : array_like, shape (3, 3)
        Rotation of the sensor frame in the end-effector frame (``p_ee = mount @ p_sensor``).
    orientation : callable
        Returns the end effector's rotation (3, 3) in the base frame now (for a Franka arm,
        the rotation of ``FrankaRobot.tool_pose()``).
    sign : {1, -1}
        -1 when the sensor reports the force the tool exerts rather than the load on it; the
        result is always the tissue's pull on the tool.

    Notes
    -----
    A reading identical to the last bit to the previous one gives the previous base-frame
    value again (with the new stamp): the end effector's orientation, read from the joint
    encoders, changes in its last bits at every sample, and rotating a stuck sensor's
    unchanged value by it would make the sensor look alive to the executor's frozen-value
    check (a retraction holds the orientation, so nothing real is lost).
    """

    def __init__(
        self,
        sensor: ForceSensor,
        mount,
        orientation: Callable[[], np.ndarray],
        sign: int = 1,
    ) -> None:
        if sign not in (1, -1):
            raise InputError(f"sign: expected 1 or -1, got {sign!r}")
        self.sensor, self.mount, self.orientation = sensor, _rotation("mount", mount), orientation
        self.sign = float(sign)
        self.clock = sensor.clock
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def read(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Force (3,) and torque (3,) in the base frame, and the sensor's stamp."""
        reading = self.sensor.read()
        last = self._last
        if (
            last is not None
            and np.array_equal(reading.force, last[0])
            and np.array_equal(reading.torque, last[1])
        ):
            return last[2].copy(), last[3].copy(), reading.stamp
        r = _rotation(f"{self.sensor.name}: the end effector's orientation", self.orientation())
        r = r @ self.mount
        force = self.sign * (r @ reading.force)
        torque = self.sign * (r @ reading.torque)
        self._last = (reading.force.copy(), reading.torque.copy(), force, torque)
        return force.copy(), torque.copy(), reading.stamp
