"""A simulated Franka Emika Panda with a laparoscopic grasper, for any :class:`mujoco.MjSpec` scene.

Two pieces:

* :func:`add_panda` (in :mod:`dkmp.sim.panda_model`, re-exported here with the rest of the
  model: :class:`PandaHandle`, :class:`GrasperTool`, :func:`rotation_z`, the model constants)
  adds the arm, a wrist force-torque sensor and the grasper tool to a scene's ``MjSpec`` at a
  base pose and returns a :class:`PandaHandle` (names, base pose, tool); the model is
  described there.
* :class:`SimPanda` wraps the compiled model and data: a Cartesian position controller of the
  grasper tip (damped least-squares differential IK at a fixed control rate producing joint
  position targets), the wrist wrench, joint state and a health check. Plain numpy in and out.

Controller
----------
Every control period (default 2 ms, 500 Hz; an integer multiple of the physics step) the
controller takes one damped least-squares step of the tip pose from the *commanded* joint
configuration towards the goal (position, and orientation when ``hold_orientation``), with the
Cartesian step limited to ``max_speed`` / ``max_angular_speed``, the redundancy used to stay
near a rest posture, the step shortened so that no joint crosses ``limit_margin`` inside its
limits (the tip stops on the commanded line where the first joint meets the margin, and
:meth:`SimPanda.health` reports it), and joint velocity and acceleration limits applied. The
result goes to the servos as their position target, plus feed-forward terms (the servo's
damping lag at the commanded velocity, the inertia times the commanded acceleration) and a
bounded integral of the joint error that removes the static deflection under load.

The tool orientation is *held* by default: a surgeon retracts by translating the grasper; turning
it about the tip would twist the grasped tissue, swing the shaft across the camera's view and
walk the wrist towards its limits. ``hold_orientation=False`` leaves the orientation free (a 3-D
task; the four redundant degrees of freedom go to the rest posture).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dkmp.errors import InputError
from dkmp.robot import kinematics as pk
from dkmp.sim import _mujoco
from dkmp.sim.panda_model import (
    ADAPTER_RGBA,
    ARM_RGBA,
    ARMATURE,
    JOINT_DAMPING,
    JOINT_RGBA,
    LINK_COM,
    LINK_INERTIA,
    LINK_MASS,
    LINK_RADIUS,
    MAX_EXPLICIT_TIMESTEP,
    SERVO_KP,
    SERVO_KV,
    TIP_RGBA,
    TOOL_RGBA,
    GrasperTool,
    PandaHandle,
    _vector,
    add_panda,
    rotation_z,
    tool_rotation,
)

__all__ = [
    "ADAPTER_RGBA",
    "ARMATURE",
    "ARM_RGBA",
    "JOINT_DAMPING",
    "JOINT_RGBA",
    "LINK_COM",
    "LINK_INERTIA",
    "LINK_MASS",
    "LINK_RADIUS",
    "MAX_EXPLICIT_TIMESTEP",
    "SERVO_KP",
    "SERVO_KV",
    "TIP_RGBA",
    "TOOL_RGBA",
    "ControllerConfig",
    "GrasperTool",
    "PandaHandle",
    "PandaHealth",
    "SimPanda",
    "add_panda",
    "rotation_z",
    "tool_rotation",
]

# --- the controller --------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of the Cartesian tip controller of :class:`SimPanda`.

    Attributes
    ----------
    control_period : float
        Seconds between IK updates; an integer multiple of the model's time step. 2 ms (500 Hz).
    hold_orientation : bool
        Hold the tool orientation (6-D task) or leave it free (3-D task).
    max_speed : float
        Tip speed (m/s) at which the controller approaches a distant goal. Streamed targets
        (a new one every period) closer than ``max_speed * control_period`` are reached at once.
    max_acceleration : float
        Tip acceleration and deceleration (m/s^2) of the approach to a distant goal.
    max_angular_speed : float
        Same for the orientation (rad/s).
    limit_margin : float
        Commanded joint angles stay at least this far (rad) inside the datasheet limits.
    near_limit_band : float
        :meth:`SimPanda.health` reports a joint as near its limit when its measured angle is
        within ``limit_margin + near_limit_band`` (rad) of a datasheet limit.
    velocity_scale : float
        Fraction of the datasheet joint velocity limits the controller uses, in (0, 1].
    damping : float
        Largest damping (m) of the damped least squares, reached at a singularity.
    singular_value : float
        Smallest singular value of the Jacobian below which damping sets in (m).
    posture_gain : float
        Rate (1/s) at which the redundancy pulls the joints towards the rest posture.
    integral_gain : float
        Rate (1/s) of the servos' integral action on the joint error, which removes the arm's
        static deflection under a load (docs/simulation.md, "The Panda's servos", gives the tip's
        compliance without it), like the real arm's stiff joint position control. 0 turns it off.
    integral_limit : float
        Largest integral correction (rad) per joint (anti-windup).
    sensor_time_constant : float
        Time constant (s) of the wrist sensor's first-order low-pass filter (real F/T sensors
        filter in firmware; Franka's external-wrench estimate is filtered too).  5 ms: a 32 Hz
        cut-off, well above a retraction's force changes; 0 gives the raw reading.
    """

    control_period: float = 0.002
    hold_orientation: bool = True
    max_speed: float = 0.10
    max_acceleration: float = 1.0
    max_angular_speed: float = 0.5
    limit_margin: float = 0.05
    near_limit_band: float = 0.02
    velocity_scale: float = 1.0
    damping: float = 0.05
    singular_value: float = 0.04
    posture_gain: float = 1.0
    integral_gain: float = 10.0
    integral_limit: float = 0.03
    sensor_time_constant: float = 0.005

    def __post_init__(self) -> None:
        positive = (
            "control_period",
            "max_speed",
            "max_acceleration",
            "max_angular_speed",
            "limit_margin",
            "damping",
            "singular_value",
        )
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a positive number, got {value!r}")
        if not (np.isfinite(self.sensor_time_constant) and 0.0 <= self.sensor_time_constant < 1.0):
            raise InputError(
                "sensor_time_constant: expected a value in [0, 1) s, got "
                f"{self.sensor_time_constant!r}"
            )
        if not 0.0 <= self.near_limit_band < 0.5:
            raise InputError(
                f"near_limit_band: expected a value in [0, 0.5) rad, got {self.near_limit_band}"
            )
        if not self.limit_margin < 0.5:
            raise InputError(f"limit_margin: expected less than 0.5 rad, got {self.limit_margin}")
        if not 0.0 < self.velocity_scale <= 1.0:
            raise InputError(
                f"velocity_scale: expected a value in (0, 1], got {self.velocity_scale}"
            )
        for name in ("posture_gain", "integral_gain", "integral_limit"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"{name}: expected a number >= 0, got {value!r}")


@dataclass(frozen=True, eq=False)
class PandaHealth:
    """What a safety layer checks before the next control period (see :meth:`SimPanda.health`).

    Attributes
    ----------
    near_limit : bool
        Some joint is within ``limit_margin + near_limit_band`` of a datasheet limit.
    joints_near_limit : tuple of int
        Those joints (0-based).
    clamped : bool
        The last control update was shortened (or stopped) so that no joint crosses the margin:
        the goal is not being followed.
    clearance : ndarray, shape (7,)
        Measured distance (rad) of each joint to its nearer datasheet limit.
    torque_ratio : float
        Largest joint torque (servo plus gravity compensation) over its limit.
    tracking_error : float
        Distance (m) of the measured tip from the commanded kinematic tip (the measurement is
        one physics step old, 0.05 mm at 25 mm/s and a 2 ms step).
    goal_distance : float
        Distance (m) of the commanded kinematic tip from the goal.
    singular : bool
        The Jacobian's smallest singular value is below ``singular_value`` (damping active).
    """

    near_limit: bool
    joints_near_limit: tuple[int, ...]
    clamped: bool
    clearance: np.ndarray
    torque_ratio: float
    tracking_error: float
    goal_distance: float
    singular: bool

    @property
    def ok(self) -> bool:
        """No joint near its limit, no torque at its limit, not singular."""
        return not (self.near_limit or self.singular or self.torque_ratio >= 1.0)


@dataclass(eq=False)
class SimPanda:
    """The simulated Panda of a compiled scene, with its Cartesian tip controller.

    Parameters
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
        The compiled scene containing the arm added by :func:`add_panda`.
    handle : PandaHandle
    config : ControllerConfig

    Notes
    -----
    The controller starts from the arm's current joint angles (``data.qpos``) and holds that
    pose; call :meth:`set_configuration` to place the arm. Measured poses and wrenches come from
    the simulation's last forward pass (inside :meth:`step`), i.e. the state at the start of the
    last physics step.
    """

    model: object
    data: object
    handle: PandaHandle
    config: ControllerConfig = ControllerConfig()
    _ids: dict = field(init=False, repr=False)
    _state: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mujoco = _mujoco.load()
        m, h = self.model, self.handle
        if not isinstance(h, PandaHandle):
            raise InputError(f"handle: expected a PandaHandle, got {type(h).__name__}")
        if not isinstance(self.config, ControllerConfig):
            raise InputError(
                f"config: expected a ControllerConfig, got {type(self.config).__name__}"
            )

        def ident(kind, name: str) -> int:
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise InputError(f"handle: model has no {kind.name[6:].lower()} named {name!r}")
            return i

        obj = mujoco.mjtObj
        joints = [ident(obj.mjOBJ_JOINT, n) for n in h.joints]
        force = ident(obj.mjOBJ_SENSOR, h.force_sensor)
        torque = ident(obj.mjOBJ_SENSOR, h.torque_sensor)
        self._ids = {
            "qpos": np.array([m.jnt_qposadr[j] for j in joints]),
            "dof": np.array([m.jnt_dofadr[j] for j in joints]),
            "act": np.array([ident(obj.mjOBJ_ACTUATOR, n) for n in h.actuators]),
            "tool": ident(obj.mjOBJ_BODY, h.tool_body),
            "tip_body": ident(obj.mjOBJ_BODY, h.tip_body),
            "tip": ident(obj.mjOBJ_SITE, h.tip_site),
            "sensor": ident(obj.mjOBJ_SITE, h.sensor_site),
            "force": int(m.sensor_adr[force]),
            "torque": int(m.sensor_adr[torque]),
        }
        ratio = self.config.control_period / m.opt.timestep
        n_sub = int(round(ratio))
        if n_sub < 1 or abs(ratio - n_sub) > 1e-6:
            raise InputError(
                f"control_period: expected an integer multiple of the model's time step "
                f"{m.opt.timestep} s, got {self.config.control_period} s"
            )
        integrator = mujoco.mjtIntegrator(m.opt.integrator)
        explicit = (mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_RK4)
        if integrator in explicit and m.opt.timestep > MAX_EXPLICIT_TIMESTEP + 1e-12:
            raise InputError(
                f"model: the servos are unstable with the explicit {integrator.name[6:]} "
                f"integrator at a {m.opt.timestep} s step; use at most "
                f"{MAX_EXPLICIT_TIMESTEP} s, or the implicitfast/implicit/discrete integrator"
            )
        act = self._ids["act"]
        kp = m.actuator_gainprm[act, 0]
        kv = -m.actuator_biasprm[act, 2]
        # Velocity feed-forward: at a steady joint velocity v the servo lags by
        # (kv + damping) v / kp; adding that to the target cancels the lag.
        self._ff = (kv + m.dof_damping[self._ids["dof"]]) / kp
        self._kp = kp
        self._scratch = np.zeros(m.nv)
        self._scratch_out = np.zeros(m.nv)
        self._n_sub = n_sub
        self._tcp = h.tool.tcp()
        self._base = h.base_transform
        self._base_inv = np.linalg.inv(self._base)
        self._lo = pk.PANDA_LIMITS.lower(self.config.limit_margin)
        self._hi = pk.PANDA_LIMITS.upper(self.config.limit_margin)
        self._vmax = self.config.velocity_scale * np.asarray(pk.PANDA_LIMITS.dq_max)
        self._amax = np.asarray(pk.PANDA_LIMITS.ddq_max)
        self._tau = np.asarray(pk.PANDA_LIMITS.tau_max)
        self._reset_controller(np.clip(self.data.qpos[self._ids["qpos"]], self._lo, self._hi))

    # --- state ----------------------------------------------------------------------------

    @property
    def control_period(self) -> float:
        """Seconds per control update (:meth:`step` with ``n=1``)."""
        return self._n_sub * float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        """Simulation time (s)."""
        return float(self.data.time)

    def joint_positions(self) -> np.ndarray:
        """Measured joint angles (rad), shape (7,)."""
        return self.data.qpos[self._ids["qpos"]].copy()

    def joint_velocities(self) -> np.ndarray:
        """Measured joint velocities (rad/s), shape (7,)."""
        return self.data.qvel[self._ids["dof"]].copy()

    def commanded_joint_positions(self) -> np.ndarray:
        """The controller's joint position command (rad), shape (7,), inside the margin."""
        return self._state["q"].copy()

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured tip position (3,) and rotation (3, 3) in the world frame (z along the tool)."""
        s = self._ids["tip"]
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()

    def goal(self) -> tuple[np.ndarray, np.ndarray]:
        """Current goal position (3,) and rotation (3, 3) of the tip in the world frame."""
        g = self._base @ self._state["goal"]
        return g[:3, 3].copy(), g[:3, :3].copy()

    def wrench(self, frame: str = "world") -> tuple[np.ndarray, np.ndarray]:
        """External force (N) and torque (N m) acting on the tool, shapes (3,) and (3,).

        The wrist sensor's reading with the tool's own weight taken out (a free tool at rest
        reads zero): what the environment (the grasped tissue) applies to the tool, reduced to
        the sensor origin at the flange. Same sign as :meth:`dkmp.sim.scene.Scene.tissue_force`:
        it points from the tip towards whatever pulls on it. Like a real sensor's gravity
        compensation this is static: the tool's inertia shows while it accelerates (0.63 N per
        m/s^2; below 0.01 N along a smooth retraction, but a jump of a streamed target is a
        jerk).  Like a real sensor's firmware, the reading is low-pass filtered
        (``ControllerConfig.sensor_time_constant``, updated every control period): the servos'
        period-to-period jitter of a few micrometres would otherwise show as newtons of inertia.

        Parameters
        ----------
        frame : {"world", "sensor"}
            Express both vectors in the world frame or in the sensor frame (z along the tool).
        """
        if frame not in ("world", "sensor"):
            raise InputError(f"frame: expected 'world' or 'sensor', got {frame!r}")
        if self._filtered is None:
            self._filtered = self._raw_wrench()
        force, torque = self._filtered
        if frame == "sensor":
            rot = self.data.site_xmat[self._ids["sensor"]].reshape(3, 3)
            return rot.T @ force, rot.T @ torque
        return force.copy(), torque.copy()

    def _raw_wrench(self) -> tuple[np.ndarray, np.ndarray]:
        """The unfiltered reading (world frame), see :meth:`wrench`."""
        m, d, ids = self.model, self.data, self._ids
        rot = d.site_xmat[ids["sensor"]].reshape(3, 3)
        # The sensors give what the flange applies to the tool (in the sensor frame); at rest
        # the tool balances that, its weight and the external wrench.
        f_flange = rot @ d.sensordata[ids["force"] : ids["force"] + 3]
        t_flange = rot @ d.sensordata[ids["torque"] : ids["torque"] + 3]
        weight = m.body_subtreemass[ids["tool"]] * m.opt.gravity
        lever = d.subtree_com[ids["tool"]] - d.site_xpos[ids["sensor"]]
        return -f_flange - weight, -t_flange - np.cross(lever, weight)

    def _filter_wrench(self) -> None:
        """One control period of the sensor's first-order low-pass filter."""
        raw = self._raw_wrench()
        tau = self.config.sensor_time_constant
        if self._filtered is None or tau <= 0:
            self._filtered = raw
            return
        a = 1.0 - float(np.exp(-self.control_period / tau))
        self._filtered = tuple(f + a * (r - f) for f, r in zip(self._filtered, raw))

    def health(self) -> PandaHealth:
        """Joint-limit, torque, tracking and singularity status (see :class:`PandaHealth`)."""
        q = self.joint_positions()
        clearance = pk.PANDA_LIMITS.clearance(q)
        near = clearance < self.config.limit_margin + self.config.near_limit_band
        tau = self.data.qfrc_actuator[self._ids["dof"]]
        kin_tip = pk.forward_kinematics(self._state["q"], self._tcp)[:3, 3]  # base frame
        measured_tip = self._base_inv[:3, :3] @ self.tip_pose()[0] + self._base_inv[:3, 3]
        return PandaHealth(
            near_limit=bool(near.any()),
            joints_near_limit=tuple(int(i) for i in np.flatnonzero(near)),
            clamped=self._state["clamped"],
            clearance=clearance,
            torque_ratio=float(np.max(np.abs(tau) / self._tau)),
            tracking_error=float(np.linalg.norm(measured_tip - kin_tip)),
            goal_distance=float(np.linalg.norm(self._state["goal"][:3, 3] - kin_tip)),
            singular=self._state["sigma_min"] < self.config.singular_value,
        )

    # --- commands -------------------------------------------------------------------------

    def set_configuration(self, q: np.ndarray) -> None:
        """Place the arm at joint angles ``q`` (7,) at rest and hold the resulting tip pose.

        Also makes ``q`` the rest posture the redundancy is pulled towards. Runs
        ``mj_forward`` so that positions and sensors are current.

        Raises
        ------
        InputError
            ``q`` is not 7 finite angles inside the limits shrunk by ``limit_margin``.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (pk.N_JOINTS,) or not np.isfinite(q).all():
            raise InputError(f"q: expected 7 finite joint angles, got shape {q.shape}")
        if (q < self._lo - 1e-12).any() or (q > self._hi + 1e-12).any():
            raise InputError(
                f"q: expected joint angles at least limit_margin={self.config.limit_margin} rad "
                f"inside the limits, got {q}"
            )
        mujoco = _mujoco.load()
        self.data.qpos[self._ids["qpos"]] = q
        self.data.qvel[self._ids["dof"]] = 0.0
        self._reset_controller(q.copy())
        mujoco.mj_forward(self.model, self.data)

    def command(self, position: np.ndarray, rotation: np.ndarray | None = None) -> None:
        """Set the tip goal: a position (3,) and optionally a rotation (3, 3), world frame.

        Without ``rotation`` the previously commanded (initially the current) orientation is
        kept. With ``hold_orientation=False`` the rotation is ignored.
        """
        p = self._base_inv @ pk.homogeneous(np.eye(3), _vector(position, "position"))
        goal = self._state["goal"].copy()
        goal[:3, 3] = p[:3, 3]
        if rotation is not None:
            r = pk.check_rotation(rotation, "rotation")
            goal[:3, :3] = self._base_inv[:3, :3] @ r
        self._state["goal"] = goal

    def step(self, n: int = 1) -> None:
        """Run ``n`` control periods: a controller update, then the physics steps of a period."""
        if not isinstance(n, int | np.integer) or n < 0:
            raise InputError(f"n: expected a non-negative integer, got {n!r}")
        mujoco = _mujoco.load()
        ctrl_ids = self._ids["act"]
        for _ in range(int(n)):
            self.data.ctrl[ctrl_ids] = self._update()
            mujoco.mj_step(self.model, self.data, nstep=self._n_sub)
            self._filter_wrench()

    # --- internals ------------------------------------------------------------------------

    def _reset_controller(self, q: np.ndarray) -> None:
        self._state = {
            "q": q,
            "v": np.zeros(pk.N_JOINTS),
            "speed": 0.0,
            "integral": np.zeros(pk.N_JOINTS),
            "rest": q.copy(),
            "goal": pk.forward_kinematics(q, self._tcp),
            "clamped": False,
            "sigma_min": np.inf,
        }
        self.data.ctrl[self._ids["act"]] = q
        self._filtered: tuple[np.ndarray, np.ndarray] | None = None  # restarts from the raw

    def _update(self) -> np.ndarray:
        """One control period: the new joint command and the servo targets, shape (7,)."""
        cfg, st = self.config, self._state
        dt = self.control_period
        q = st["q"]
        pose, jac = pk.pose_and_jacobian(q, self._tcp)
        err = pk.pose_error(pose, st["goal"])
        distance = float(np.linalg.norm(err[:3]))
        if distance > cfg.max_speed * dt:
            # A distant goal: approach it on a trapezoidal speed profile (accelerate, cruise at
            # max_speed, brake), so that a jump of the goal does not jolt the arm. Streamed
            # targets (closer than one period at max_speed) are taken as they come.
            speed = min(
                cfg.max_speed,
                st["speed"] + cfg.max_acceleration * dt,
                np.sqrt(2.0 * cfg.max_acceleration * distance),
            )
            err[:3] *= speed * dt / distance
        st["speed"] = float(np.linalg.norm(err[:3])) / dt
        err[3:] = _clip_norm(err[3:], cfg.max_angular_speed * dt)
        rows = slice(0, 6) if cfg.hold_orientation else slice(0, 3)
        jac = jac[rows]
        err = err[rows]
        posture = cfg.posture_gain * dt * (st["rest"] - q)

        dq, st["sigma_min"] = self._solve(jac, err, posture)
        # Joint-limit margin: shorten the whole step so that no joint crosses it. The tip stays
        # on the commanded line and stops where the first joint meets its margin, rather than
        # sliding along the limit to somewhere nobody commanded; health() reports it.
        room = np.where(dq > 0, self._hi - q, self._lo - q)
        moving = np.abs(dq) > 1e-15
        fraction = np.min(np.clip(room[moving] / dq[moving], 0.0, 1.0), initial=1.0)
        clamped = fraction < 1.0
        dq *= fraction

        # Joint velocity limits (uniform scaling keeps the direction), then acceleration
        # limits (per joint; the next period corrects the small direction error).
        v = dq / dt
        scale = np.max(np.abs(v) / self._vmax)
        if scale > 1.0:
            v /= scale
        v = st["v"] + np.clip(v - st["v"], -self._amax * dt, self._amax * dt)
        q_new = np.clip(q + v * dt, self._lo, self._hi)
        v_new = (q_new - q) / dt
        accel = (v_new - st["v"]) / dt
        st["v"], st["q"], st["clamped"] = v_new, q_new, clamped
        # Integral action on the measured joint error (anti-windup by a bound); the servo
        # target never leaves the margin whatever the correction.
        measured = self.data.qpos[self._ids["qpos"]]
        st["integral"] = np.clip(
            st["integral"] + cfg.integral_gain * dt * (q - measured),
            -cfg.integral_limit,
            cfg.integral_limit,
        )
        # Feed-forward through the position target: the servo's damping lag at the commanded
        # velocity, and the torque M(q) a that the commanded acceleration needs (else the tip
        # lags ~0.7 mm per m/s^2).
        inertial = self._inertia_times(accel) / self._kp
        target = q_new + self._ff * v_new + inertial + st["integral"]
        return np.clip(target, self._lo, self._hi)

    def _inertia_times(self, accel: np.ndarray) -> np.ndarray:
        """Joint-space inertia of the arm times ``accel`` (7,), from the simulation's M."""
        mujoco = _mujoco.load()
        full = self._scratch
        full[:] = 0.0
        full[self._ids["dof"]] = accel
        mujoco.mj_mulM(self.model, self.data, self._scratch_out, full)
        return self._scratch_out[self._ids["dof"]]

    def _solve(
        self, jac: np.ndarray, err: np.ndarray, posture: np.ndarray
    ) -> tuple[np.ndarray, float]:
        """Damped least-squares step for ``jac @ dq = err`` plus ``posture`` in the null space.

        The damping grows smoothly from zero as the smallest singular value falls below
        ``singular_value`` (Nakamura-Hanafusa style), so that far from singularities the step
        is exact. Returns the step and the smallest singular value.
        """
        cfg = self.config
        u, s, vt = np.linalg.svd(jac, full_matrices=False)
        sigma_min = float(s[-1])
        lam2 = 0.0
        if sigma_min < cfg.singular_value:
            lam2 = (1.0 - (sigma_min / cfg.singular_value) ** 2) * cfg.damping**2
        dq = vt.T @ ((s / (s**2 + lam2)) * (u.T @ err))
        rank = int(np.sum(s > 1e-9))
        basis = vt[:rank]
        dq += posture - basis.T @ (basis @ posture)
        return dq, sigma_min


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v
