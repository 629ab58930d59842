"""A real Franka arm behind the one robot interface, through franky-control (optional extra
``pip install 'dkmp[franka]'``; franky needs a real-time kernel and the arm's FCI enabled).

:class:`FrankaRobot` streams tool-tip targets as asynchronous Cartesian motions (franky re-plans
each one on the fly with Ruckig, within the arm's velocity, acceleration and jerk limits scaled by
``relative_dynamics``), reads the tool pose from the arm's state, and the wrench either from an
external sensor (the paper's setup has a 6-DoF Koris sensor at the wrist: pass ``wrench_source``)
or from the arm's own estimate of the external wrench (``O_F_ext_hat_K``, coarser).  The
executor runs on it unchanged.  The tests drive it through a fake of the franky module.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.frames import quaternion_matrix
from dkmp.robot import kinematics as pk
from dkmp.robot.base import Robot, RobotError, RobotHealth, WrenchReading

#: A wrench source: returns (force (3,), torque (3,), stamp in seconds of ``time.monotonic``),
#: force in the robot base frame, the tissue's pull on the tool.
WrenchSource = Callable[[], tuple[np.ndarray, np.ndarray, float]]


class _Clock:
    """Wall time and sleeping; replaceable in tests."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class FrankaRobot(Robot):
    """A Franka Panda (or FR3) through franky, as a :class:`Robot`.

    Parameters
    ----------
    host : str
        The arm's FCI address.
    tool_offset : array_like, shape (3,)
        Grasper tip in the end-effector (flange/TCP) frame, metres (the laparoscopic tool's
        length along its axis, typically).
    control_period : float
        Seconds between streamed targets (franky interpolates at 1 kHz in between).
    relative_dynamics : float
        Fraction of the arm's velocity/acceleration/jerk limits franky may use.
    wrench_source : callable, optional
        An external force-torque sensor (see :data:`WrenchSource`); default: the arm's estimate.
    joint_margin : float
        A joint closer than this (rad) to its limit makes :meth:`health` report it.
    franky_module : module, optional
        The franky module to use (tests pass a fake); default ``import franky``.
    clock : object, optional
        Provides ``now()`` and ``sleep(seconds)`` (tests pass a simulated clock).
    """

    simulated = False

    def __init__(
        self,
        host: str,
        tool_offset: np.ndarray = (0.0, 0.0, 0.0),
        *,
        control_period: float = 0.01,
        relative_dynamics: float = 0.1,
        wrench_source: WrenchSource | None = None,
        joint_margin: float = 0.1,
        franky_module: Any = None,
        clock: Any = None,
    ) -> None:
        if franky_module is None:
            try:
                import franky as franky_module
            except ImportError as exc:
                raise InputError(
                    f"the Franka adapter needs franky-control ({exc}); install it with "
                    "pip install 'dkmp[franka]' on the robot PC (real-time kernel required)"
                ) from None
        offset = np.asarray(tool_offset, float)
        if offset.shape != (3,) or not np.isfinite(offset).all():
            raise InputError(f"tool_offset: expected three finite numbers (m), got {tool_offset!r}")
        if not (0.001 <= control_period <= 0.1):
            raise InputError(f"control_period: expected 0.001..0.1 s, got {control_period!r}")
        if not (0.0 < relative_dynamics <= 1.0):
            raise InputError(f"relative_dynamics: expected (0, 1], got {relative_dynamics!r}")
        self.franky = franky_module
        self._offset = offset
        self._period = float(control_period)
        self._wrench_source = wrench_source
        self._margin = float(joint_margin)
        self._clock = clock or _Clock()
        try:
            self._arm = franky_module.Robot(host)
            self._arm.recover_from_errors()
            self._arm.relative_dynamics_factor = relative_dynamics
        except Exception as exc:  # noqa: BLE001 (whatever libfranka raises)
            raise RobotError(f"cannot connect to the Franka arm at {host} ({exc})") from None
        self._t0 = self._clock.now()
        self._next_tick = self._t0
        self._hold_rotation: np.ndarray | None = None
        self._quat: np.ndarray | None = None

    # -- the interface ------------------------------------------------------------------------

    @property
    def control_period(self) -> float:
        return self._period

    def time(self) -> float:
        return self._clock.now() - self._t0

    def _flange(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            pose = self._arm.current_cartesian_state.pose.end_effector_pose
            position = np.asarray(pose.translation, float)
            quat = np.asarray(pose.quaternion, float)
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"cannot read the arm's pose ({exc})") from None
        return position, quaternion_matrix(quat / np.linalg.norm(quat)), quat

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        position, rotation, _ = self._flange()
        return position + rotation @ self._offset, rotation

    def wrench(self) -> WrenchReading:
        if self._wrench_source is not None:
            force, torque, stamp = self._wrench_source()
            return WrenchReading(
                np.asarray(force, float), np.asarray(torque, float), float(stamp) - self._t0
            )
        try:
            state = self._arm.state
            w = np.asarray(state.O_F_ext_hat_K, float)
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"cannot read the arm's state ({exc})") from None
        # The estimate is of the state just read: it is as fresh as the read.
        return WrenchReading(w[:3].copy(), w[3:6].copy(), self.time())

    def command(self, position: np.ndarray) -> None:
        target = np.asarray(position, float)
        if target.shape != (3,) or not np.isfinite(target).all():
            raise InputError(f"position: expected three finite numbers, got {position!r}")
        if self._hold_rotation is None:  # hold the orientation the retraction started with
            _, self._hold_rotation, self._quat = self._flange()
        flange = target - self._hold_rotation @ self._offset
        f = self.franky
        motion = f.CartesianMotion(f.Affine(flange.tolist(), self._quat.tolist()))
        try:
            self._arm.move(motion, asynchronous=True)
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"the arm refused the motion ({exc})") from None

    def step(self) -> None:
        self._next_tick += self._period
        self._clock.sleep(self._next_tick - self._clock.now())
        if self._clock.now() - self._next_tick > self._period:  # fell behind: do not catch up
            self._next_tick = self._clock.now()

    def hold(self) -> None:
        try:
            self._arm.move(self.franky.CartesianStopMotion(), asynchronous=True)
        except Exception:  # noqa: BLE001, S110 (a hold is attempted, never raises)
            pass
        self._hold_rotation = None

    def health(self) -> RobotHealth:
        try:
            has_errors = bool(self._arm.has_errors)
            q = np.asarray(self._arm.current_joint_state.position, float)
        except Exception:  # noqa: BLE001
            return RobotHealth(connected=False)
        near = bool((pk.PANDA_LIMITS.clearance(q) < self._margin).any())
        faults = ("the arm reports an error (reflex or communication)",) if has_errors else ()
        return RobotHealth(connected=True, near_joint_limit=near, faults=faults)
