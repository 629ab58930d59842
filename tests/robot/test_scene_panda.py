"""The simulated Panda holding the gallbladder, driven by the force-limited executor."""

from __future__ import annotations

import numpy as np
import pytest

import dkmp.sim  # noqa: F401  (headless MuJoCo first)
from dkmp.robot import kinematics as pk  # noqa: E402
from dkmp.robot.control.executor import Executor, retraction_vector  # noqa: E402
from dkmp.robot.control.trigger import AutoTrigger  # noqa: E402
from dkmp.scenario import safety_config  # noqa: E402
from dkmp.sim.panda_scene import panda_scene  # noqa: E402
from dkmp.sim.scene import SceneSpec  # noqa: E402


def _curved(start: np.ndarray, lateral: float, length: float = 0.09, n: int = 100) -> np.ndarray:
    """A retraction like the experts': stretch up (and to the side), then turn cranially."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    stretch = np.array([lateral, 0.25, 1.0])
    follow = np.array([lateral * 0.7, 1.0, 0.35])
    w = np.clip((s - 0.2) / 0.5, 0, 1)
    w = w * w * (3 - 2 * w)
    d = (1 - w) * stretch / np.linalg.norm(stretch) + w * follow / np.linalg.norm(follow)
    steps = np.diff(np.vstack([np.zeros((1, 1)), s]), axis=0) * length
    return start + np.cumsum(d * steps, axis=0)


class _Watched:
    """Records the arm's joint clearance at every control step of a run."""

    def __init__(self, robot):
        self.robot, self.clearance = robot, []
        original = robot.step

        def step():
            original()
            self.clearance.append(pk.PANDA_LIMITS.clearance(robot.panda.joint_positions()).min())

        robot.step = step


@pytest.mark.parametrize(
    "scenario, specimen, lateral", [("phantom", "phantom-1", 0.4), ("ex-vivo", "liver-a", -0.4)]
)
def test_panda_stops_at_the_limit_on_both_materials(scenario, specimen, lateral):
    scene, robot = panda_scene(SceneSpec(scenario, specimen, 0.4, grasp_u=0.0, next_u=0.5))
    watched = _Watched(robot)
    trajectory_sent = []
    command = robot.command
    robot.command = lambda p: (trajectory_sent.append(np.array(p, float)), command(p))[1]
    start = robot.tool_pose()[0]
    trajectory = robot.to_base(_curved(scene.grasper_position(), lateral))
    np.testing.assert_allclose(trajectory[0], start, atol=1e-4)
    out = Executor(robot, safety_config(scenario), AutoTrigger()).execute(trajectory)
    limit = out.force_limit_N
    assert out.stop_reason == "force_limit", out.summary()
    assert limit <= out.final_force_N <= 1.05 * limit
    forces = np.linalg.norm(out.forces, axis=1)
    assert (forces[:-1] < limit).all()  # stopped at the first control step at the limit
    # Tracking under the tissue's load, within 2 mm of the commanded path all along.
    deviation = np.linalg.norm(out.positions[1:] - out.commanded[:-1], axis=1)
    assert deviation.max() < 0.002
    assert min(watched.clearance) > 0.3  # far inside the joint limits
    assert scene.penetration() < 0.001
    # One hold, as the real arm's stop motion: the controller stays on the last commanded
    # target (holding at the measured tip would drop the tracking preload).
    last = robot.to_world(trajectory_sent[-1])
    # Through the base transform and back: roundings of a few 1e-16 m (the measured tip is
    # 0.1-2 mm away).
    np.testing.assert_allclose(robot.panda.goal()[0], last, rtol=0, atol=1e-12)
    # The safe hold keeps the tension: the force stays at the limit after the stop.
    scene.step(250)
    held = np.linalg.norm(scene.tissue_force())
    assert 0.9 * limit <= held <= 1.1 * limit


def test_panda_continues_along_the_retraction_vector():
    scene, robot = panda_scene(SceneSpec("ex-vivo", "liver-b", 0.5, grasp_u=0.0, next_u=0.5))
    short = robot.to_base(_curved(scene.grasper_position(), 0.0, length=0.03, n=40))
    out = Executor(robot, safety_config("ex-vivo"), AutoTrigger()).execute(short)
    assert out.reached_end and out.stop_reason in ("force_limit", "extension_end")
    beyond = out.positions[-1] - short[-1]
    along = float(beyond @ retraction_vector(short))
    assert along > 0.005  # pulled on beyond the predicted end, along the last segment


def test_only_the_shaft_of_the_panda_is_in_the_camera_image():
    """The arm stands beside the scene: the camera sees its grasper, never its links."""
    from dkmp.sim import _mujoco

    mujoco = _mujoco.load()
    scene, robot = panda_scene(SceneSpec("ex-vivo", "liver-a", 0.3))
    model, cam = scene.model, scene.camera
    links = [g for g in range(model.ngeom) if (model.geom(g).name or "").startswith("panda_link")]
    tool = [g for g in range(model.ngeom) if (model.geom(g).name or "").startswith("panda_")]
    assert links and set(links) < set(tool)
    renderer = mujoco.Renderer(model, cam.height, cam.width)
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(scene.data, camera="zed2")
        seg = renderer.render()
    finally:
        renderer.close()
    geom_ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
    assert not np.isin(geom_ids, links).any()
    assert np.isin(geom_ids, tool).any()  # the grasper itself is in view
