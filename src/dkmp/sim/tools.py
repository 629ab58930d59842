"""The tool that holds the gallbladder: the default slide-joint grasper, and what any tool needs.

A tool is anything with a *tip body* that the grasp constraints can tie to the wall
(:func:`dkmp.sim.build.add_grasp_constraints`), a way to command the tip and a wrist force
sensor. :class:`SlideGrasper` is the default: a body with three slide joints and position
servos (gravity compensated, as a robot's controller would be). A robot arm (for instance a
Franka Panda built as an ``MjSpec``) takes its place by implementing :class:`Tool`: attach the arm
to the scene's spec in :meth:`Tool.add_to` and name its tool-tip body in :attr:`Tool.tip_body`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.sim import _mujoco
from dkmp.sim.objects import (
    GRASPER_COLLISION_RADIUS,
    GRASPER_SHAFT_DIR,
    GRASPER_TIP_BODY,
    GRASPER_TIP_RADIUS,
    SHAFT_LENGTH,
    SHAFT_RADIUS,
    WRIST_SENSOR,
    WRIST_SITE,
)

#: Collision bits: the tool tip collides with the liver, not with the wall it holds.
TOOL_CONTYPE = 2
TOOL_CONAFFINITY = 2


class Tool(Protocol):
    """What the scene needs from a tool (the default one or a robot's)."""

    #: Name of the body whose origin is the grasp point (the grasp constraints use it).
    tip_body: str

    def add_to(self, spec: object, position: np.ndarray, looks: dict[str, str]) -> None:
        """Add the tool's bodies, joints, actuators and wrist sensor to ``spec``."""

    def bind(self, model: object) -> None:
        """Look up ids in the compiled model."""

    def position(self, data: object) -> np.ndarray:
        """Tip position in the world frame, shape (3,)."""

    def command(self, data: object, target: np.ndarray) -> None:
        """Set the tip's target position (world frame, shape (3,))."""

    def target(self, data: object) -> np.ndarray:
        """The commanded tip position, shape (3,)."""

    def move_to(self, model: object, data: object, position: np.ndarray) -> None:
        """Put the (free) tip at ``position`` at rest, between two grasps."""

    def wrist_force(self, data: object) -> np.ndarray:
        """Force (N, world frame, shape (3,)) that tissue and contacts exert on the tip."""

    # Optional: ``advance(model, data, n)`` runs ``n`` physics steps itself (a tool with a
    # controller to update between steps, e.g. a robot arm), and ``sync(model, data)`` makes
    # that controller hold the current state after a snapshot was restored.
    # ``segmentation_id(geom_name)`` gives the camera's object id of one of the tool's own
    # geoms (``None``: not the tool's, the scene's name lookup decides), for a tool whose geom
    # names that lookup does not know.


class SlideGrasper:
    """The default tool: a grasper tip on three world-aligned slide joints with servos.

    The joints' positions are the tip's world coordinates (the carrier body sits at the
    origin), so a command is the target itself. The servos are critically damped; the bodies
    are gravity compensated, so the only load on the tip is what it holds and touches.

    Parameters
    ----------
    kp : float
        Servo stiffness in N/m; the tracking error is force / kp (1 mm at 4 N).
    mass : float
        Moving mass in kg.
    """

    tip_body = GRASPER_TIP_BODY

    def __init__(self, kp: float = 4000.0, mass: float = 0.2) -> None:
        if not (kp > 0 and mass > 0):
            raise InputError(f"grasper: kp and mass must be > 0, got kp={kp}, mass={mass}")
        self.kp = float(kp)
        self.mass = float(mass)
        self._qadr: np.ndarray | None = None
        self._dofadr: np.ndarray | None = None
        self._sensor_adr = -1
        self._tip_id = -1

    def add_to(self, spec: object, position: np.ndarray, looks: dict[str, str]) -> None:
        mujoco = _mujoco.load()
        carrier = spec.worldbody.add_body(name="grasper")
        carrier.mass = self.mass
        carrier.inertia = [1e-5, 1e-5, 1e-5]
        carrier.explicitinertial = True
        carrier.gravcomp = 1.0
        for k, axis in enumerate(([1, 0, 0], [0, 1, 0], [0, 0, 1])):
            carrier.add_joint(
                name=f"grasper_{'xyz'[k]}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis
            )
        tip = carrier.add_body(name=self.tip_body)
        tip.mass = 1e-4
        tip.inertia = [1e-9, 1e-9, 1e-9]
        tip.explicitinertial = True
        tip.gravcomp = 1.0
        tip.add_site(name=WRIST_SITE, size=[0.001, 0, 0])
        # Collision: a small sphere at the grasp point stops the tip at the liver surface.
        tip.add_geom(
            name="grasper_collision",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[GRASPER_COLLISION_RADIUS, 0, 0],
            contype=TOOL_CONTYPE,
            conaffinity=TOOL_CONAFFINITY,
            group=3,
            mass=0,
        )
        # Visual: the jaws' tip and the shaft towards the arm (no collision).
        tip.add_geom(
            name="grasper_tip",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[GRASPER_TIP_RADIUS, 0, 0],
            contype=0,
            conaffinity=0,
            material=looks["grasper_tip"],
            mass=0,
        )
        shaft = np.asarray(GRASPER_SHAFT_DIR, float)
        shaft /= _exact.norm(shaft)
        tip.add_geom(
            name="grasper",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=list(shaft * GRASPER_TIP_RADIUS * 1.2) + list(shaft * SHAFT_LENGTH),
            size=[SHAFT_RADIUS, 0, 0],
            contype=0,
            conaffinity=0,
            material=looks["grasper"],
            mass=0,
        )
        kv = 2.0 * np.sqrt(self.kp * self.mass)
        for axis in "xyz":
            act = spec.add_actuator(
                name=f"grasper_{axis}", target=f"grasper_{axis}", trntype=mujoco.mjtTrn.mjTRN_JOINT
            )
            act.set_to_position(kp=self.kp, kv=kv)
        spec.add_sensor(
            name=WRIST_SENSOR,
            type=mujoco.mjtSensor.mjSENS_FORCE,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=WRIST_SITE,
        )
        # The carrier starts where the tip should be.
        carrier.pos = [0.0, 0.0, 0.0]
        self._start = np.asarray(position, float)

    def bind(self, model: object) -> None:
        mujoco = _mujoco.load()
        joints = [model.joint(f"grasper_{a}") for a in "xyz"]
        self._qadr = np.array([int(j.qposadr[0]) for j in joints])
        self._dofadr = np.array([int(j.dofadr[0]) for j in joints])
        self._act = np.array([model.actuator(f"grasper_{a}").id for a in "xyz"])
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, WRIST_SENSOR)
        self._sensor_adr = int(model.sensor_adr[sid])
        self._tip_id = model.body(self.tip_body).id

    def start_position(self) -> np.ndarray:
        """Where the tip was asked to start (:meth:`add_to`), shape (3,)."""
        return self._start.copy()

    def position(self, data: object) -> np.ndarray:
        return data.xpos[self._tip_id].copy()

    def command(self, data: object, target: np.ndarray) -> None:
        data.ctrl[self._act] = target

    def target(self, data: object) -> np.ndarray:
        return data.ctrl[self._act].copy()

    def move_to(self, model: object, data: object, position: np.ndarray) -> None:
        data.qpos[self._qadr] = position
        data.qvel[self._dofadr] = 0.0
        data.ctrl[self._act] = position

    def wrist_force(self, data: object) -> np.ndarray:
        # The sensor reports the force of the carrier on the tip in the (world-aligned) site
        # frame; the tip is massless and gravity compensated, so the force of the tissue and of
        # any contact on the tip is its opposite.
        adr = self._sensor_adr
        return -data.sensordata[adr : adr + 3].copy()
