"""A simulated Franka Emika Panda with a laparoscopic grasper, for any :class:`mujoco.MjSpec` scene.

Two pieces:

* :func:`add_panda` adds the arm, a wrist force-torque sensor and the grasper tool to a scene's
  ``MjSpec`` at a base pose and returns a :class:`PandaHandle` (names, base pose, tool). It
  assumes nothing about the scene (an empty spec works) and only adds elements whose names
  start with the prefix.
* :class:`SimPanda` wraps the compiled model and data: a Cartesian position controller of the
  grasper tip (damped least-squares differential IK at a fixed control rate producing joint
  position targets), the wrist wrench, joint state and a health check. Plain numpy in and out.

Model
-----
* Kinematics: Franka's modified DH parameters (:mod:`dkmp.robot.kinematics`); each link
  body's frame is the DH frame, so the numpy kinematics and the MuJoCo model agree exactly
  (checked by the tests to well below 1 mm).
* Joints: hinges with the datasheet position limits (``range``), an armature (reflected rotor
  inertia) and viscous damping. Both are plausible guesses, not published values.
* Links: mass and centre of mass from the published inertial data of ``franka_description``
  (Gaze et al. 2019 identification); the inertia tensor is its diagonal only (products of inertia
  dropped). Geometry is simple capsules along the links, visual only (no collisions: the
  scenes here disable contacts, and arm-tissue contact is not modelled).
* Gravity compensation: every arm and tool body has ``gravcomp=1``, routed through the joint
  actuators (``actgravcomp``) so it counts against the torque limits (``actfrcrange``).
* Actuators: one position servo per joint (stiffness ``kp`` N m/rad, damping ``kv`` N m s/rad)
  with ``forcerange`` the datasheet torque limits.
* Tool: a mechatronic adapter (cylinder) and a 5 mm laparoscopic shaft coaxial with the flange's
  z axis, ending in a tip body (:attr:`PandaHandle.tip_body`) that a scene may tie tissue to with
  equality constraints. The tool body is a separate rigid body on the flange; its site
  (:attr:`PandaHandle.sensor_site`) carries MuJoCo ``force`` and ``torque`` sensors, which
  measure what the flange transmits to the tool, like a wrist F/T sensor between flange and tool.

The child spec is built with its own compiler settings (radians, explicit inertials) and
attached with :meth:`mujoco.MjSpec.attach`, so the scene's compiler settings (e.g. angles in
degrees, the MJCF default) do not change the arm.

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

# --- model constants -------------------------------------------------------------------------

#: Published link masses (kg) and centres of mass (m, in each link's DH frame) of links 1..7
#: (``franka_description``, from Gaze et al. 2019) and the diagonals of their inertia tensors
#: (kg m^2, products of inertia dropped).
LINK_MASS = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)
LINK_COM = (
    (3.875e-03, 2.081e-03, -4.762e-02),
    (-3.141e-03, -2.872e-02, 3.495e-03),
    (2.7518e-02, 3.9252e-02, -6.6502e-02),
    (-5.317e-02, 1.04419e-01, 2.7454e-02),
    (-1.1953e-02, 4.1065e-02, -3.8437e-02),
    (6.0149e-02, -1.4117e-02, -1.0517e-02),
    (1.0517e-02, -4.252e-03, 6.1597e-02),
)
LINK_INERTIA = (
    (7.0337e-01, 7.0661e-01, 9.1170e-03),
    (7.9620e-03, 2.8110e-02, 2.5995e-02),
    (3.7242e-02, 3.6155e-02, 1.0830e-02),
    (2.5853e-02, 1.9552e-02, 2.8323e-02),
    (3.5549e-02, 2.9474e-02, 8.6270e-03),
    (1.9640e-03, 4.3540e-03, 5.4330e-03),
    (1.2516e-02, 1.0027e-02, 4.8150e-03),
)
#: Reflected rotor inertia (kg m^2) and viscous joint damping (N m s/rad): plausible values for
#: harmonic-drive joints of this size (Franka publishes neither).
ARMATURE = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05)
JOINT_DAMPING = (1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5)
#: Servo stiffness (N m/rad) and damping (N m s/rad): stiff (0.4 mm/N at the tip of the long
#: tool before the controller's integral action removes it), damping ratios 0.4-1 over the
#: arm's joint inertias, and damping low enough for explicit Euler at MAX_EXPLICIT_TIMESTEP
#: (largest eigenvalue of M^-1 K_v times 2 ms: 1.36 over random configurations; 2 is the edge).
SERVO_KP = (6000.0, 6000.0, 4000.0, 4000.0, 1500.0, 1500.0, 800.0)
SERVO_KV = (100.0, 100.0, 60.0, 60.0, 15.0, 15.0, 8.0)
#: Largest time step (s) at which the servos are stable under the explicit Euler integrator
#: (the servo damping is explicit there; checked at the arm's lightest configurations). The
#: implicit integrators (implicitfast, implicit, discrete) are stable at 4 ms too.
MAX_EXPLICIT_TIMESTEP = 0.002
#: Link capsule radii (m) of links 0..7: 0.06 m for the big joints, 0.045 m for the wrist.
LINK_RADIUS = (0.07, 0.06, 0.06, 0.06, 0.055, 0.05, 0.045, 0.045)
#: Colours: Panda white links, dark joint housings.
ARM_RGBA = (0.92, 0.92, 0.90, 1.0)
JOINT_RGBA = (0.15, 0.15, 0.16, 1.0)
TOOL_RGBA = (0.18, 0.18, 0.19, 1.0)
TIP_RGBA = (0.10, 0.72, 0.85, 1.0)
ADAPTER_RGBA = (0.55, 0.57, 0.60, 1.0)


@dataclass(frozen=True)
class GrasperTool:
    """The laparoscopic grasper on its mechatronic adapter, coaxial with the flange's z axis.

    Attributes
    ----------
    adapter_length, adapter_radius : float
        The adapter (the motorised interface holding the instrument) on the flange (m).
    adapter_mass : float
        Its mass (kg), centred on its axis.
    shaft_length : float
        Working length of the instrument from the adapter to the tip (m); 5 mm laparoscopic
        instruments come at 0.30-0.36 m.
    shaft_radius : float
        Shaft radius (m); 2.5 mm for a 5 mm instrument.
    shaft_mass : float
        Shaft and jaws (kg).
    tip_radius : float
        Radius of the tip marker sphere (m).
    """

    adapter_length: float = 0.10
    adapter_radius: float = 0.035
    adapter_mass: float = 0.55
    shaft_length: float = 0.33
    shaft_radius: float = 0.0025
    shaft_mass: float = 0.08
    tip_radius: float = 0.0035

    def __post_init__(self) -> None:
        for name in (
            "adapter_length",
            "adapter_radius",
            "adapter_mass",
            "shaft_length",
            "shaft_radius",
            "shaft_mass",
            "tip_radius",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a positive number, got {value!r}")

    @property
    def length(self) -> float:
        """Flange to tip (m)."""
        return self.adapter_length + self.shaft_length

    def tcp(self) -> np.ndarray:
        """Flange-to-tip transform, shape (4, 4) (a translation along the flange's z axis)."""
        return pk.translation((0.0, 0.0, self.length))


# --- geometry helpers ------------------------------------------------------------------------


def rotation_z(angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) about the world z axis by ``angle`` (rad): a base's yaw."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def tool_rotation(axis: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """A tool orientation (3, 3) whose z axis (flange to tip) points along ``axis`` (3,).

    The x axis is the component of ``up`` perpendicular to the axis (any perpendicular if they
    are parallel); with a coaxial tool the roll only matters for the wrist's posture.
    """
    z = _vector(axis, "axis")
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise InputError("axis: expected a non-zero direction")
    z = z / norm
    x = _vector(up, "up") - np.dot(_vector(up, "up"), z) * z
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, (1.0, 0.0, 0.0))
        if np.linalg.norm(x) < 1e-6:
            x = np.cross(z, (0.0, 1.0, 0.0))
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _vector(v: np.ndarray, name: str, n: int = 3) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,) or not np.isfinite(a).all():
        raise InputError(f"{name}: expected {n} finite numbers, got {np.shape(v)}")
    return a.copy()


def _quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    mujoco = _mujoco.load()
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=float).ravel())
    return q


def _frame_to_next(i: int) -> np.ndarray:
    """Origin of DH frame ``i + 1`` (or the flange for i = 7) in frame ``i`` (1-based), (3,)."""
    if i == pk.N_JOINTS:
        return np.array([0.0, 0.0, pk.FLANGE_D])
    a, d, alpha = pk.DH_A[i], pk.DH_D[i], pk.DH_ALPHA[i]
    return np.array([a, -np.sin(alpha) * d, np.cos(alpha) * d])


# --- the spec --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PandaHandle:
    """Names and fixed geometry of a Panda added by :func:`add_panda` (valid before compiling).

    Attributes
    ----------
    prefix : str
        Prefix of every element name.
    base_position : ndarray, shape (3,)
        Base (``link0``) origin in the world frame (m).
    base_rotation : ndarray, shape (3, 3)
        Base orientation in the world frame.
    tool : GrasperTool
    joints, actuators : tuple of 7 str
        Joint and actuator names, joint 1 first.
    links : tuple of 7 str
        Body names of links 1..7.
    tool_body : str
        The tool (adapter and shaft) body on the flange.
    tip_body : str
        The grasper tip body: tie tissue to it with equality constraints.
    tip_site, sensor_site : str
        Sites at the tip and at the flange-tool interface (the F/T sensor frame, z along the
        tool).
    force_sensor, torque_sensor : str
        The wrist sensors on ``sensor_site``.
    arm_geoms, tool_geoms : tuple of str
        Geom names of the arm and of the tool, e.g. for a segmentation table.
    """

    prefix: str
    base_position: np.ndarray
    base_rotation: np.ndarray
    tool: GrasperTool
    joints: tuple[str, ...]
    actuators: tuple[str, ...]
    links: tuple[str, ...]
    tool_body: str
    tip_body: str
    tip_site: str
    sensor_site: str
    force_sensor: str
    torque_sensor: str
    arm_geoms: tuple[str, ...]
    tool_geoms: tuple[str, ...]

    @property
    def base_transform(self) -> np.ndarray:
        """World-from-base transform, shape (4, 4)."""
        return pk.homogeneous(self.base_rotation, self.base_position)

    def tip_pose(self, q: np.ndarray) -> np.ndarray:
        """Tip pose (4, 4) in the world frame at joint angles ``q`` (7,) (numpy kinematics)."""
        return self.base_transform @ pk.forward_kinematics(q, self.tool.tcp())

    def initial_configuration(
        self,
        tip_position: np.ndarray,
        tool_axis: np.ndarray | None = None,
        q_rest: np.ndarray | None = None,
        margin: float = 0.15,
    ) -> np.ndarray:
        """A comfortable joint configuration (7,) with the tip at ``tip_position`` (world, (3,)).

        Parameters
        ----------
        tip_position : array_like, shape (3,)
            Where the tip should be (world frame, m), e.g. the grasping point.
        tool_axis : array_like, shape (3,), optional
            Direction of the shaft from the adapter to the tip (world frame); the roll about it
            is left to the solver. Free if omitted.
        q_rest : array_like, shape (7,), optional
            Preferred posture (default: Franka's ready pose).
        margin : float
            Keep every joint at least this far (rad) from its limits.

        Raises
        ------
        InputError
            No configuration within the limits reaches the pose to 1 um and 10 urad.
        """
        p = _vector(tip_position, "tip_position")
        world_to_base = np.linalg.inv(self.base_transform)
        rot = np.eye(3) if tool_axis is None else tool_rotation(_vector(tool_axis, "tool_axis"))
        target = world_to_base @ pk.homogeneous(rot, p)
        result = pk.inverse_kinematics(
            target,
            self.tool.tcp(),
            orientation="none" if tool_axis is None else "axis",
            q_rest=q_rest,
            margin=margin,
            # Tight: a scene ties tissue at this tip, and the first streamed target is a jump
            # by the residual.
            position_tol=1e-7,
            orientation_tol=1e-6,
        )
        if not result.converged:
            axis = "" if tool_axis is None else f" with the tool along {tool_axis}"
            raise InputError(
                f"tip_position: no joint configuration {margin} rad inside the limits puts the "
                f"tip at {p}{axis} from the base at {self.base_position} "
                f"(best: {result.position_error * 1e3:.1f} mm, "
                f"{result.orientation_error * 1e3:.1f} mrad off)"
            )
        return result.q


def add_panda(
    spec: object,
    base_position: np.ndarray = (0.0, 0.0, 0.0),
    base_rotation: np.ndarray | None = None,
    *,
    prefix: str = "panda_",
    tool: GrasperTool = GrasperTool(),
) -> PandaHandle:
    """Add a Panda with a grasper and a wrist F/T sensor to ``spec`` at a base pose.

    Parameters
    ----------
    spec : mujoco.MjSpec
        The scene (may be empty). Only elements named ``prefix + ...`` are added, plus one
        unnamed frame in the world body that places the base.
    base_position : array_like, shape (3,)
        Base origin in the scene's world frame (m).
    base_rotation : array_like, shape (3, 3), optional
        Base orientation in the world frame (identity if omitted); see :func:`rotation_z`.
    prefix : str
        Name prefix, so that the arm coexists with other bodies (and other arms).
    tool : GrasperTool

    Returns
    -------
    PandaHandle
    """
    mujoco = _mujoco.load()
    if not isinstance(spec, mujoco.MjSpec):
        raise InputError(f"spec: expected a mujoco.MjSpec, got {type(spec).__name__}")
    if not isinstance(prefix, str) or not prefix:
        raise InputError(f"prefix: expected a non-empty string, got {prefix!r}")
    if not isinstance(tool, GrasperTool):
        raise InputError(f"tool: expected a GrasperTool, got {type(tool).__name__}")
    pos = _vector(base_position, "base_position")
    rot = np.eye(3) if base_rotation is None else pk.check_rotation(base_rotation, "base_rotation")

    child, names = _panda_spec(tool)
    frame = spec.worldbody.add_frame(pos=pos, quat=_quat(rot))
    spec.attach(child, prefix=prefix, frame=frame)

    def p(n: str) -> str:
        return prefix + n

    rot = rot.copy()
    for a in (pos, rot):
        a.setflags(write=False)  # the handle is a record of what was built
    return PandaHandle(
        prefix=prefix,
        base_position=pos,
        base_rotation=rot,
        tool=tool,
        joints=tuple(p(f"joint{i}") for i in range(1, 8)),
        actuators=tuple(p(f"actuator{i}") for i in range(1, 8)),
        links=tuple(p(f"link{i}") for i in range(1, 8)),
        tool_body=p("tool"),
        tip_body=p("tip"),
        tip_site=p("tip"),
        sensor_site=p("ft_sensor"),
        force_sensor=p("wrist_force"),
        torque_sensor=p("wrist_torque"),
        arm_geoms=tuple(p(n) for n in names["arm"]),
        tool_geoms=tuple(p(n) for n in names["tool"]),
    )


def _panda_spec(tool: GrasperTool) -> tuple[object, dict[str, list[str]]]:
    """The arm as a stand-alone spec (radians, explicit inertials) and its geom names."""
    mujoco = _mujoco.load()
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    capsule, cylinder = mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER
    names: dict[str, list[str]] = {"arm": [], "tool": []}

    def geom(body, kind: str, name: str, **kw) -> None:
        # Visual only: no contacts with the scene or between links, no mass (inertials are
        # explicit).
        body.add_geom(name=name, contype=0, conaffinity=0, mass=0.0, density=0.0, **kw)
        names[kind].append(name)

    link0 = spec.worldbody.add_body(name="link0")
    geom(
        link0,
        "arm",
        "link0",
        type=capsule,
        fromto=[0, 0, 0.06, 0, 0, 0.20],
        size=[LINK_RADIUS[0], 0, 0],
        rgba=ARM_RGBA,
    )
    lo, hi = pk.PANDA_LIMITS.lower(), pk.PANDA_LIMITS.upper()
    tau = pk.PANDA_LIMITS.tau_max
    parent = link0
    for i in range(pk.N_JOINTS):
        a, d, alpha = pk.DH_A[i], pk.DH_D[i], pk.DH_ALPHA[i]
        body = parent.add_body(
            name=f"link{i + 1}",
            pos=[a, -np.sin(alpha) * d, np.cos(alpha) * d],
            quat=[np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0],
            mass=LINK_MASS[i],
            ipos=LINK_COM[i],
            inertia=LINK_INERTIA[i],
            explicitinertial=True,
            gravcomp=1.0,
        )
        body.add_joint(
            name=f"joint{i + 1}",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[lo[i], hi[i]],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=ARMATURE[i],
            damping=JOINT_DAMPING[i],
            actgravcomp=True,
            actfrclimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            actfrcrange=[-tau[i], tau[i]],
        )
        r = LINK_RADIUS[i + 1]
        # Joint housing around the axis, and a capsule along the link to the next joint.
        geom(
            body,
            "arm",
            f"link{i + 1}_joint",
            type=cylinder,
            size=[r * 1.02, r, 0],
            rgba=JOINT_RGBA,
        )
        tail = _frame_to_next(i + 1)
        if i == 0:
            # Link 1 is the column between the base and the shoulder (frames 1 and 2 coincide).
            tail = np.array([0.0, 0.0, -(pk.DH_D[0] - 0.2)])
        if np.linalg.norm(tail) > 1e-3:
            geom(
                body,
                "arm",
                f"link{i + 1}",
                type=capsule,
                fromto=np.concatenate([np.zeros(3), tail]),
                size=[r, 0, 0],
                rgba=ARM_RGBA,
            )
        parent = body

    # The tool on the flange: its own body, so that the force it exchanges with the flange is
    # what the wrist sensor measures.
    la, ls = tool.adapter_length, tool.shaft_length
    shaft_com = la + 0.5 * ls
    mass = tool.adapter_mass + tool.shaft_mass
    com = (tool.adapter_mass * 0.5 * la + tool.shaft_mass * shaft_com) / mass
    # Inertia about the combined centre of mass: adapter as a solid cylinder, shaft as a rod.
    i_axial = 0.5 * tool.adapter_mass * tool.adapter_radius**2
    i_adapter = tool.adapter_mass * (
        (3 * tool.adapter_radius**2 + la**2) / 12 + (0.5 * la - com) ** 2
    )
    i_shaft = tool.shaft_mass * (ls**2 / 12 + (shaft_com - com) ** 2)
    i_cross = i_adapter + i_shaft
    tool_body = parent.add_body(
        name="tool",
        pos=[0, 0, pk.FLANGE_D],
        mass=mass,
        ipos=[0, 0, com],
        inertia=[i_cross, i_cross, i_axial + 0.5 * tool.shaft_mass * tool.shaft_radius**2],
        explicitinertial=True,
        gravcomp=1.0,
    )
    tool_body.add_site(name="ft_sensor", size=[0.005, 0, 0])
    geom(
        tool_body,
        "tool",
        "grasper_adapter",
        type=cylinder,
        fromto=[0, 0, 0, 0, 0, la],
        size=[tool.adapter_radius, 0, 0],
        rgba=ADAPTER_RGBA,
    )
    geom(
        tool_body,
        "tool",
        "grasper_shaft",
        type=capsule,
        fromto=[0, 0, la, 0, 0, la + ls - 1.5 * tool.tip_radius],
        size=[tool.shaft_radius, 0, 0],
        rgba=TOOL_RGBA,
    )
    # The tip: a light body (centre of mass at its origin, so a force applied to the body acts
    # at the tip point) at the end of the shaft.
    tip = tool_body.add_body(
        name="tip",
        pos=[0, 0, la + ls],
        # ipos must be given: MjSpec leaves it unset otherwise and the compiler then puts the
        # centre of mass at the body's position in its parent (0.43 m off).
        ipos=[0, 0, 0],
        mass=1e-3,
        inertia=[1e-8, 1e-8, 1e-8],
        explicitinertial=True,
        gravcomp=1.0,
    )
    tip.add_site(name="tip", size=[0.002, 0, 0])
    geom(
        tip,
        "tool",
        "grasper_tip",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[tool.tip_radius, 0, 0],
        rgba=TIP_RGBA,
    )

    for i in range(pk.N_JOINTS):
        act = spec.add_actuator(
            name=f"actuator{i + 1}",
            target=f"joint{i + 1}",
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=[lo[i], hi[i]],
            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            forcerange=[-tau[i], tau[i]],
        )
        act.set_to_position(kp=SERVO_KP[i], kv=SERVO_KV[i])
    for kind, name in (
        (mujoco.mjtSensor.mjSENS_FORCE, "wrist_force"),
        (mujoco.mjtSensor.mjSENS_TORQUE, "wrist_torque"),
    ):
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_sensor")
    return spec, names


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
        static deflection under a load (about 0.4 mm/N at the tip without it), like the real
        arm's stiff joint position control. 0 turns it off.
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
