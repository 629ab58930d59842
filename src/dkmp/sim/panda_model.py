"""The MuJoCo model of a Franka Emika Panda with a laparoscopic grasper, for any
:class:`mujoco.MjSpec` scene.

:func:`add_panda` adds the arm, a wrist force-torque sensor and the grasper tool to a scene's
``MjSpec`` at a base pose and returns a :class:`PandaHandle` (names, base pose, tool). It
assumes nothing about the scene (an empty spec works) and only adds elements whose names start
with the prefix.  The arm's controller, :class:`dkmp.sim.panda.SimPanda`, runs on the compiled
model; :mod:`dkmp.sim.panda` re-exports everything public here, so ``dkmp.sim.panda.add_panda``
and the rest keep working.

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
"""

from __future__ import annotations

from dataclasses import dataclass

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
#: Servo stiffness (N m/rad) and damping (N m s/rad): stiff (what the tip of the long tool
#: still yields under load, the controller's integral action removes), damping ratios 0.4-1 over
#: the arm's joint inertias, and damping low enough for explicit Euler at MAX_EXPLICIT_TIMESTEP
#: (the largest eigenvalue of M^-1 K_v times the step stays below 2, the method's edge).  The
#: figures: docs/simulation.md, "The Panda's servos".
SERVO_KP = (6000.0, 6000.0, 4000.0, 4000.0, 1500.0, 1500.0, 800.0)
SERVO_KV = (100.0, 100.0, 60.0, 60.0, 15.0, 15.0, 8.0)
#: Largest time step (s) at which the servos are stable under the explicit Euler integrator
#: (the servo damping is explicit there; checked at the arm's lightest configurations). The
#: implicit integrators (implicitfast, implicit, discrete) are stable at 4 ms too.
MAX_EXPLICIT_TIMESTEP = 0.002
#: Link capsule radii (m) of links 0..7: 0.07 m for the base, 0.06 m for the big joints, down to
#: 0.045 m for the wrist.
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
