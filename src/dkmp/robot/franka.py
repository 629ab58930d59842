"""A real Franka arm behind the one robot interface, through franky-control (optional extra
``pip install 'dkmp[franka]'``; franky needs a real-time kernel and the arm's FCI enabled).

:class:`FrankaRobot` streams tool-tip targets as asynchronous Cartesian motions (franky re-plans
each one on the fly with Ruckig, within the arm's velocity, acceleration and jerk limits scaled by
``relative_dynamics``), reads the tool pose from the arm's state, and the wrench either from an
external sensor (the paper's setup has a 6-DoF Koris sensor at the wrist: pass ``wrench_source``)
or from the arm's own estimate of the external wrench (``O_F_ext_hat_K``, coarser).  The
executor runs on it unchanged.

What it does so that the force limit cannot fail without a word:

* **Stamps on the robot's clock.**  An external sensor says which clock it stamps with
  (:class:`WrenchSource`: ``monotonic`` or ``wall``); its stamps are taken to the robot's
  clock here, and the executor faults on a stamp in the future or one that does not advance.
  The arm's own estimate carries the arm's state time (``state.time``), not the time it was
  read.
* **The sign of the arm's estimate.**  libfranka reports the force the robot applies on the
  environment as positive; the interface wants the tissue's pull on the tool: negated here.
* **A second channel.**  With an external sensor, each reading is compared with the arm's
  estimate; a disagreement beyond ``max_disagreement`` is a health fault.  And
  :meth:`prepare` sets franky's collision thresholds and a franky reaction on every streamed
  motion just above the scenario's force limit, on the arm's own 1 kHz loop: the arm stops even
  if the executor's loop stalls.  The translation velocity limit is the executor's
  ``max_speed``.
* **A singular configuration** is a health fault (the arm's estimate is zeros there).
* **A reflex pending at connect** is reported, and cleared only when the operator
  acknowledges it (``acknowledge_errors=True``).
* **A hold that waits** until the arm reports rest (or the wait ends, said in
  :attr:`hold_report`).

Tested against a fake of exactly the franky calls used (``tests/robot/fake_franky.py``: finite
dynamics on a simulated clock, franky's sign convention, reflexes raised at the next motion, a
state time, zeros near a singularity); never run on an arm here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.frames import quaternion_matrix
from dkmp.robot import kinematics as pk
from dkmp.robot.base import Robot, RobotError, RobotHealth, WrenchReading

#: The clocks an external sensor may stamp with.
SENSOR_CLOCKS = ("monotonic", "wall")
#: The arm's Jacobian (position rows, with the tool) has a singular value below this (m):
#: a singular configuration, where its force estimate reads zeros.
SINGULAR_VALUE = 0.02
#: franky's backup stop acts at the force limit plus this (N): just above the executor's own.
BACKUP_MARGIN = 1.0
#: The arm's own translation speed limit is the executor's ``max_speed`` times this: a
#: bound on the arm's side that still lets it track the streamed targets without lagging
#: (the executor bounds each step at ``max_speed``).
SPEED_MARGIN = 1.5
#: A hold waits up to this long (s) for the arm to report rest, joint speeds below
#: :data:`REST_SPEED` (rad/s).
HOLD_WAIT = 1.0
REST_SPEED = 1e-3


class WrenchSource(Protocol):
    """An external wrist force-torque sensor.

    ``read()`` returns force (3,) and torque (3,) in the robot base frame (the tissue's pull
    on the tool) and the stamp of the measurement in seconds of its ``clock``:
    ``"monotonic"`` (``time.monotonic``) or ``"wall"`` (``time.time``).
    """

    clock: str

    def read(self) -> tuple[np.ndarray, np.ndarray, float]: ...


class _Clock:
    """Wall time and sleeping; replaceable in tests (``now`` is monotonic, ``wall`` the
    epoch time)."""

    def now(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()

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
        Grasper tip in the frame franky reports as the end effector's (the flange, or the
        end effector configured in Franka's Desk, which franky's pose already includes),
        metres.
    control_period : float
        Seconds between streamed targets (franky interpolates at 1 kHz in between).
    relative_dynamics : float
        Fraction of the arm's velocity/acceleration/jerk limits franky may use.
    wrench_source : WrenchSource, optional
        An external force-torque sensor; default: the arm's estimate.
    max_disagreement : float
        Largest difference (N) between the external sensor and the arm's estimate.
    joint_margin : float
        A joint closer than this (rad) to its limit makes :meth:`health` report it.
    acknowledge_errors : bool
        Clear an error (reflex) the arm already has at connect; without it, connecting to an
        arm with a pending error fails and says so.
    franky_module : module, optional
        The franky module to use (tests pass a fake); default ``import franky``.
    clock : object, optional
        Provides ``now()``, ``wall()`` and ``sleep(seconds)`` (tests pass a simulated clock).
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
        max_disagreement: float = 5.0,
        joint_margin: float = 0.1,
        acknowledge_errors: bool = False,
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
        if wrench_source is not None and getattr(wrench_source, "clock", None) not in SENSOR_CLOCKS:
            raise InputError(
                "wrench_source: expected a sensor with read() and a clock of "
                f"{', '.join(SENSOR_CLOCKS)}, got clock {getattr(wrench_source, 'clock', None)!r}"
            )
        self.franky = franky_module
        self._offset = offset
        self._tcp = pk.homogeneous(np.eye(3), offset)
        self._period = float(control_period)
        self._relative_dynamics = float(relative_dynamics)
        self._source = wrench_source
        self._max_disagreement = float(max_disagreement)
        self._margin = float(joint_margin)
        self._clock = clock or _Clock()
        self._disagreement = 0.0
        self._estimate_zero = False
        #: What the last :meth:`hold` found: at rest, or not within :data:`HOLD_WAIT`.
        self.hold_report = ""
        try:
            self._arm = franky_module.Robot(host)
            pending = bool(self._arm.has_errors)
        except Exception as exc:  # noqa: BLE001 (whatever libfranka raises)
            raise RobotError(f"Franka arm at {host}: cannot connect ({exc})") from None
        if pending and not acknowledge_errors:
            raise RobotError(
                f"Franka arm at {host}: an error (a reflex) is pending from before; check the "
                "arm, then acknowledge it (acknowledge_errors=True) to clear it"
            )
        try:
            if pending:
                self._arm.recover_from_errors()
            self._arm.relative_dynamics_factor = relative_dynamics
            state_time = self._arm.state.time.to_sec()
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"Franka arm at {host}: cannot set it up ({exc})") from None
        self._t0 = self._clock.now()
        self._state_t0 = 0.0
        self._anchor(float(state_time))
        self._next_tick = self._t0
        self._hold_rotation: np.ndarray | None = None
        self._quat: np.ndarray | None = None
        self._reactions: list = []
        self._arm_tare: np.ndarray | None = None
        self._backup: str | None = None
        self._backup_limit = 0.0

    # -- the interface ------------------------------------------------------------------------

    @property
    def control_period(self) -> float:
        return self._period

    def time(self) -> float:
        return self._clock.now() - self._t0

    def _anchor(self, state_time: float | None = None) -> None:
        """Put the arm's state time on this clock now: the estimate's stamps are the arm's own
        clock, the executor's the PC's, and the two drift apart (50 ppm is 6 ms after two
        minutes).  Done at connect, at a tare and at the start of every retraction,
        whose few seconds no drift can bring near the executor's tolerances."""
        if state_time is None:
            try:
                state_time = float(self._arm.state.time.to_sec())
            except Exception as exc:  # noqa: BLE001
                raise RobotError(f"Franka arm: cannot read its state ({exc})") from None
        self._state_t0 = state_time - self.time()

    def _flange(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            pose = self._arm.current_cartesian_state.pose.end_effector_pose
            position = np.asarray(pose.translation, float)
            quat = np.asarray(pose.quaternion, float)
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"Franka arm: cannot read its pose ({exc})") from None
        return position, quaternion_matrix(quat / np.linalg.norm(quat)), quat

    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        position, rotation, _ = self._flange()
        return position + rotation @ self._offset, rotation

    def _estimate(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The arm's estimate of the external wrench as the tissue's pull on the tool, and
        its stamp on the robot's clock (the state's own time)."""
        try:
            state = self._arm.state
            w = np.asarray(state.O_F_ext_hat_K, float)
            stamp = float(state.time.to_sec()) - self._state_t0
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"Franka arm: cannot read its state ({exc})") from None
        if w.shape != (6,) or not np.isfinite(w).all():
            raise RobotError(f"Franka arm: its force estimate is not six finite numbers ({w!r})")
        self._estimate_zero = not w.any()
        # libfranka: "forces applied by the robot to the environment are positive".
        return -w[:3], -w[3:6], stamp

    def tare(self, samples: int = 25) -> np.ndarray:
        """Tare the force reading (the wrist sensor, or the arm's estimate without one) with
        the tool free and at rest, and remember the arm's own estimate there too: the backup
        stop of :meth:`prepare` and the cross-check compare against it, so that the tool's
        weight (or a load model error) in the estimate neither fires nor hides them."""
        self._anchor()
        bias = super().tare(samples)
        if self._source is None:
            self._arm_tare = bias.copy()
        else:
            pulls = []
            for _ in range(samples):
                pulls.append(self._estimate()[0])
                self.step()
            self._arm_tare = np.mean(pulls, axis=0)
        return bias

    def wrench(self) -> WrenchReading:
        if self._source is None:
            force, torque, stamp = self._estimate()
            return WrenchReading(self._untared(force), torque, stamp)
        try:
            force, torque, stamp = self._source.read()
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"wrist force sensor: cannot read it ({exc})") from None
        stamp = float(stamp)
        if self._source.clock == "wall":  # to the monotonic clock, at the moment of the read
            stamp -= self._clock.wall() - self._clock.now()
        force = self._untared(np.asarray(force, float))
        estimate, _, _ = self._estimate()
        # Both tared (the estimate carries the tool's weight and any load model error): a
        # plausibility channel, not a second measurement.
        self._disagreement = _exact.norm(force - (estimate - self._tare_of_arm()))
        return WrenchReading(force, np.asarray(torque, float), stamp - self._t0)

    def _tare_of_arm(self) -> np.ndarray:
        """The arm's estimate with the tool free (the tissue's-pull sign), zeros untared."""
        return np.zeros(3) if self._arm_tare is None else self._arm_tare

    def prepare(self, safety) -> None:
        """The arm's own limits for a retraction under ``safety``, on its 1 kHz loop, so that
        it stops even when the executor's loop stalls:

        * a reaction (a stop) on every streamed motion when the arm's estimate, less its
          tare, exceeds the force limit plus :data:`BACKUP_MARGIN` in magnitude;
        * collision thresholds per axis at that plus the tare's component (a reflex: the
          last layer, which also fires on an untared tool weight only beyond the limit);
        * the translation velocity limit at :data:`SPEED_MARGIN` times ``max_speed`` (franky
          scales its limits by ``relative_dynamics``: set so that the product is that).
        """
        self._anchor()
        f = self.franky
        limit = float(safety.force_limit) + BACKUP_MARGIN
        # franky's Measure is libfranka's O_F_ext_hat_K: the force the robot applies, the
        # negative of the tissue's pull.
        applied_tare = -self._tare_of_arm()
        thresholds = [limit + abs(float(v)) for v in applied_tare]
        try:
            self._arm.set_collision_behavior([20.0] * 7, thresholds + [10.0] * 3)
            speed = SPEED_MARGIN * float(safety.max_speed) / self._relative_dynamics
            self._arm.translation_velocity_limit.set(speed)
        except Exception as exc:  # noqa: BLE001
            raise RobotError(f"Franka arm: cannot set its limits ({exc})") from None
        dx, dy, dz = (
            measure - float(v)
            for measure, v in zip(
                (f.Measure.FORCE_X, f.Measure.FORCE_Y, f.Measure.FORCE_Z), applied_tare, strict=True
            )
        )
        over = (dx**2 + dy**2 + dz**2) ** 0.5 > limit
        reaction = f.Reaction(over, f.CartesianStopMotion())
        # franky calls this in its own thread once the stop has happened: health reports it.
        reaction.register_callback(self._backup_fired)
        self._backup = None
        self._backup_limit = limit
        self._reactions = [reaction]

    def _backup_fired(self, _state, _rel_time, _abs_time) -> None:
        self._backup = self._backup or (
            f"the arm's own force stop fired (its estimate beyond {self._backup_limit:.1f} N)"
        )

    def command(self, position: np.ndarray) -> None:
        target = np.asarray(position, float)
        if target.shape != (3,) or not np.isfinite(target).all():
            raise InputError(f"position: expected three finite numbers, got {position!r}")
        if self._hold_rotation is None:  # hold the orientation the retraction started with
            _, self._hold_rotation, self._quat = self._flange()
        flange = target - self._hold_rotation @ self._offset
        f = self.franky
        motion = f.CartesianMotion(f.Affine(flange.tolist(), self._quat.tolist()))
        for reaction in self._reactions:
            motion.add_reaction(reaction)
        try:
            self._arm.move(motion, asynchronous=True)
        except Exception as exc:  # noqa: BLE001 (a reflex of the last motion shows here)
            raise RobotError(f"Franka arm: refused the motion ({exc})") from None

    def step(self) -> None:
        """Wait for the next control period: a whole period from now when the loop fell
        behind or was idle since the last step (never a step that does not wait: the arm's
        state, and its time, must move on between two readings)."""
        self._next_tick += self._period
        now = self._clock.now()
        if self._next_tick <= now:
            self._next_tick = now + self._period
        self._clock.sleep(self._next_tick - now)

    def hold(self) -> None:
        """Stop where the arm is commanded now (franky decelerates its motion to rest) and
        wait, up to :data:`HOLD_WAIT`, until the arm reports rest; never raises."""
        self._hold_rotation = None
        try:
            self._arm.move(self.franky.CartesianStopMotion(), asynchronous=True)
        except Exception as exc:  # noqa: BLE001, S110 (a hold is attempted, never raises)
            self.hold_report = f"the stop motion was refused ({exc})"
            return
        start = self._clock.now()
        while self._clock.now() - start < HOLD_WAIT:
            try:
                if bool(self._arm.has_errors):
                    self.hold_report = "the arm reports an error while stopping"
                    return
                speed = float(np.abs(self._arm.current_joint_state.velocity).max())
            except Exception as exc:  # noqa: BLE001
                self.hold_report = f"the arm's state cannot be read while stopping ({exc})"
                return
            if speed < REST_SPEED:
                self.hold_report = f"at rest after {self._clock.now() - start:.3f} s"
                return
            self._clock.sleep(self._period)
        self.hold_report = f"not at rest {HOLD_WAIT} s after the stop"

    def health(self) -> RobotHealth:
        try:
            has_errors = bool(self._arm.has_errors)
            q = np.asarray(self._arm.current_joint_state.position, float)
        except Exception:  # noqa: BLE001
            return RobotHealth(connected=False)
        near = bool((pk.PANDA_LIMITS.clearance(q) < self._margin).any())
        faults = []
        if has_errors:
            faults.append("the arm reports an error (reflex or communication)")
        if self._backup:
            faults.append(self._backup)
        sigma = np.linalg.svd(pk.jacobian(q, self._tcp)[:3], compute_uv=False).min()
        if sigma < SINGULAR_VALUE or self._estimate_zero:
            faults.append("singular configuration (the arm's force estimate is not valid there)")
        if self._source is not None and self._disagreement > self._max_disagreement:
            faults.append(
                f"the wrist sensor and the arm's own estimate disagree by "
                f"{self._disagreement:.1f} N (at most {self._max_disagreement} N)"
            )
        return RobotHealth(connected=True, near_joint_limit=near, faults=tuple(faults))


def callable_source(read: Callable[[], tuple], clock: str = "monotonic") -> WrenchSource:
    """A :class:`WrenchSource` from a function returning (force, torque, stamp) and the clock
    its stamps are on."""
    if clock not in SENSOR_CLOCKS:
        raise InputError(f"clock: expected one of {', '.join(SENSOR_CLOCKS)}, got {clock!r}")

    class _Source:
        def __init__(self) -> None:
            self.clock = clock

        def read(self) -> tuple[np.ndarray, np.ndarray, float]:
            return read()

    return _Source()
