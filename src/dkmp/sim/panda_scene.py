"""The simulated Franka Panda in the surgical scene: the arm's grasper holds the gallbladder.

:class:`PandaTool` is a :class:`dkmp.sim.tools.Tool`: :func:`dkmp.sim.scene.build_scene` adds
the arm to the scene's ``MjSpec`` through it, ties the grasp constraints to the arm's grasper tip,
and steps the physics through :meth:`PandaTool.advance`, which runs the arm's Cartesian controller
once per control period.  :func:`panda_scene` builds such a scene and returns it with the
:class:`dkmp.sim.panda_robot.SimulatedPanda` that drives it through the one robot interface.

Placement: the base stands on the table in the scene's free region on the +x side
(:data:`dkmp.sim.build.ROBOT_BASE_REGION`), turned to face the specimen; the grasper comes in
along the default tool's shaft direction (:data:`dkmp.sim.objects.GRASPER_SHAFT_DIR`), so the
camera sees what it saw in the demonstrations.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dkmp.errors import InputError
from dkmp.sim import _mujoco
from dkmp.sim import panda as sp
from dkmp.sim.objects import GRASPER_SHAFT_DIR

#: Base of the arm in the scene (m, world frame) and its yaw (rad): on the table at the +x side,
#: facing the specimen (-x), inside dkmp.sim.build.ROBOT_BASE_REGION.  Chosen by a search over
#: the region: every grasp within ±40 mm lateral, −60..+60 mm cranial and 0..70 mm ventral of
#: the bed is reached with the tool along the default grasper's shaft and every joint at least
#: 0.88 rad from its limits.
BASE_POSITION = (0.85, 0.25, -0.045)
BASE_YAW = np.pi
#: Direction of the grasper's shaft from the adapter to the tip: the default grasper's (the
#: demonstrations' tool), reversed.
TOOL_AXIS = tuple(
    -np.asarray(GRASPER_SHAFT_DIR, float) / np.linalg.norm(np.asarray(GRASPER_SHAFT_DIR, float))
)
#: Physics step (s) of scenes with the arm: the arm's controller runs once per step, and 2 ms
#: gives the 500 Hz control rate of the executor (the scene's default is coarser).
PANDA_TIMESTEP = 0.002


class PandaTool:
    """The Panda's grasper as the scene's tool (see the module docstring).

    Parameters
    ----------
    base_position : array_like, shape (3,)
    base_yaw : float
    controller : ControllerConfig, optional
        The arm's Cartesian controller; its period is set to the scene's time step.
    """

    prefix = "panda_"

    def __init__(
        self,
        base_position=BASE_POSITION,
        base_yaw: float = BASE_YAW,
        controller: sp.ControllerConfig | None = None,
    ) -> None:
        self.base_position = np.asarray(base_position, float)
        self.base_rotation = sp.rotation_z(base_yaw)
        self.controller = controller or sp.ControllerConfig()
        self.handle: sp.PandaHandle | None = None
        self.panda: sp.SimPanda | None = None
        self._model = None
        self.tool_axis = np.asarray(TOOL_AXIS)  # from the adapter towards the tip

    @property
    def tip_body(self) -> str:
        return self.prefix + "tip"

    def segmentation_id(self, geom_name: str) -> int | None:
        """The camera's object id of the arm's geoms (``sim.tools.Tool``): its grasper gets
        the demonstrations' grasper ids (its geoms are named ``prefix + "grasper_tip"`` ...,
        which the scene's name lookup does not know), so the segmentation shows it as it
        showed the demonstrations' tool (the landmark proposer finds the grasping point by
        it); the arm's links are background.  Not one of the arm's: ``None``."""
        from dkmp.sim.objects import OBJECT_IDS

        if not geom_name.startswith(self.prefix):
            return None
        base = geom_name[len(self.prefix) :]
        if base == "grasper_tip":
            return OBJECT_IDS["grasper_tip"]
        return OBJECT_IDS["grasper"] if base.startswith("grasper_") else 0

    # -- the sim.tools.Tool protocol ---------------------------------------------------------

    def add_to(self, spec: object, position: np.ndarray, looks: dict[str, str]) -> None:
        self.handle = sp.add_panda(spec, self.base_position, self.base_rotation, prefix=self.prefix)
        if self.handle.tip_body != self.tip_body:
            raise InputError(f"Panda: expected the tip body {self.tip_body!r}")
        self._start = np.asarray(position, float)
        self._looks = looks

    def bind(self, model: object) -> None:
        self._model = model
        self.panda = None  # made on first use with the data (see _arm)

    def _arm(self, data: object) -> sp.SimPanda:
        if self.panda is None or self.panda.data is not data:
            dt = float(self._model.opt.timestep)
            config = replace(self.controller, control_period=dt)
            self.panda = sp.SimPanda(self._model, data, self.handle, config)
        return self.panda

    def start_position(self) -> np.ndarray:
        return self._start.copy()

    def position(self, data: object) -> np.ndarray:
        return self._arm(data).tip_pose()[0]

    def command(self, data: object, target: np.ndarray) -> None:
        self._arm(data).command(np.asarray(target, float))

    def target(self, data: object) -> np.ndarray:
        return self._arm(data).goal()[0]

    def move_to(self, model: object, data: object, position: np.ndarray) -> None:
        """Place the arm, at rest, with the tip at ``position`` and the tool along its axis."""
        arm = self._arm(data)
        q = self.handle.initial_configuration(position, self.tool_axis)
        arm.set_configuration(q)

    def wrist_force(self, data: object) -> np.ndarray:
        return self._arm(data).wrench("world")[0]

    def advance(self, model: object, data: object, n: int) -> None:
        """``n`` physics steps, the arm's controller updated before each (one per period)."""
        self._arm(data).step(int(n))

    def sync(self, model: object, data: object) -> None:
        """After the state was set from outside (a snapshot restored): hold where the arm is."""
        self._arm(data).set_configuration(
            np.clip(self._arm(data).joint_positions(), *_inner_limits(self.controller))
        )


def _inner_limits(config: sp.ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    from dkmp.robot import kinematics as pk

    return pk.PANDA_LIMITS.lower(config.limit_margin), pk.PANDA_LIMITS.upper(config.limit_margin)


def panda_scene(spec, config=None, camera=None, tool: PandaTool | None = None):
    """A surgical scene whose gallbladder the simulated Panda holds, and that robot.

    Parameters
    ----------
    spec : dkmp.sim.scene.SceneSpec
    config : dkmp.sim.build.SceneConfig, optional
        Its time step is set to :data:`PANDA_TIMESTEP` (the arm's control period).
    camera : dkmp.sim.camera.CameraConfig, optional
    tool : PandaTool, optional

    Returns
    -------
    scene : dkmp.sim.scene.Scene
    robot : dkmp.sim.panda_robot.SimulatedPanda
    """
    from dkmp.sim.build import DEFAULT_SCENE_CONFIG
    from dkmp.sim.camera import DEFAULT_CAMERA
    from dkmp.sim.panda_robot import SimulatedPanda
    from dkmp.sim.scene import build_scene

    _mujoco.load()
    config = replace(config or DEFAULT_SCENE_CONFIG, timestep=PANDA_TIMESTEP)
    tool = tool or PandaTool()
    scene = build_scene(spec, config, camera or DEFAULT_CAMERA, tool=tool)
    return scene, SimulatedPanda(tool._arm(scene.data), scene)
