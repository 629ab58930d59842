"""The stateful scene: gravity, contact, the wrist force, cutting, sequences, the robot hook."""

from __future__ import annotations

import os
import tempfile

import numpy as np
import pytest

import dkmp.sim  # noqa: F401

mujoco = pytest.importorskip("mujoco")

from dkmp.errors import InputError  # noqa: E402
from dkmp.sim.expert import ExpertConfig, plan_retraction, retract  # noqa: E402
from dkmp.sim.operators import PROFILES  # noqa: E402
from dkmp.sim.scene import SceneSpec, build_scene  # noqa: E402
from dkmp.sim.tools import SlideGrasper  # noqa: E402

GRAVITY = 9.81


def _pull(scene, direction, distance, speed=0.02):
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    start = scene.grasper_position()
    steps = int(distance / speed / scene.config.timestep)
    for k in range(1, steps + 1):
        scene.command_grasper(start + direction * distance * k / steps)
        scene.step()


def test_force_at_rest_equals_the_flaps_weight():
    """A separated gallbladder held clear of the liver: the wrist carries its weight."""
    scene = build_scene(SceneSpec("ex-vivo", "liver-a", 0.5, 0.0, 0.6, 0.0))
    scene.release_attachment()
    _pull(scene, (0, 0, 1), 0.10)
    scene.settle(1.5)
    assert scene.contact_count(organ_only=True) == 0  # hanging free
    weight = scene.material.mass * GRAVITY
    force = scene.tissue_force()
    assert np.linalg.norm(force) == pytest.approx(weight, rel=0.10)
    assert force[2] < -0.9 * np.linalg.norm(force)  # it pulls the grasper down


def test_grasper_pushed_into_the_liver_stays_on_its_surface():
    scene = build_scene(SceneSpec("phantom", "phantom-1", 0.3, 0.0, 0.5, 0.0))
    start = scene.grasper_position()
    worst = 0.0
    for k in range(1, 201):
        scene.command_grasper(start - np.array([0.0, 0.0, 0.015]) * min(1.0, k / 100))
        scene.step(2)
        worst = max(worst, scene.penetration())
    assert worst < 0.001
    # The servo pushes with ~60 N (kp * 15 mm); the liver holds it within a millimetre.
    assert np.linalg.norm(scene.tissue_force()) > 20.0
    tip = scene.grasper_position()
    assert tip[2] > scene.anatomy.liver_height(tip[0], tip[1]) - 0.001


def test_cutting_under_load_releases_tension():
    scene = build_scene(SceneSpec("ex-vivo", "liver-b", 0.4, 0.0, 0.8, 0.0))
    _pull(scene, (0.2, 0.3, 1.0), 0.04)
    scene.settle(0.2)
    loaded = np.linalg.norm(scene.tissue_force())
    rows_before = scene.attachment.boundary.copy()
    released = scene.cut(half_width=0.008)
    scene.settle(0.2)
    after = np.linalg.norm(scene.tissue_force())
    assert released.size >= 1
    assert (scene.attachment.boundary >= rows_before).all()
    assert scene.attachment.boundary.sum() > rows_before.sum()
    assert after < 0.95 * loaded, (loaded, after)
    assert scene.penetration() < 0.001


def test_retract_cut_retract_without_reset_recomputes_landmarks():
    scene = build_scene(SceneSpec("phantom", "phantom-1", 0.3, -0.2, 0.7, -0.6))
    rng = np.random.default_rng(0)
    profile = PROFILES["steady"]
    first_marks = scene.landmarks
    first_line = scene.attachment.boundary.copy()
    t_before = scene.time
    line_before = scene.dissection_line()
    rec1 = retract(scene, plan_retraction("phantom", "left", scene.next_s, profile, rng))
    released = scene.cut(half_width=0.006)
    cut_cols = released % scene.layout.n_cols
    scene.release()
    scene.settle(0.3, relax=True)
    assert scene.time > t_before + rec1.time[-1]  # one clock: no reset in between
    scene.grasp(scene.grasp_vertex_for(0.3, 0.7))
    scene.set_next_point(0.8)
    second_marks = scene.landmarks
    line_after = scene.dissection_line()
    rec2 = retract(scene, plan_retraction("phantom", "right", scene.next_s, profile, rng))
    # The line advanced where it was cut (on the left) and now curves.
    assert not np.array_equal(scene.attachment.boundary, first_line)
    assert len(set(scene.attachment.boundary.tolist())) > 1
    assert scene.attachment.boundary[:3].max() > first_line[:3].max()
    # The line is computed from the state: cranial where it was cut, the rest where it was.
    assert (line_after[cut_cols, 1] > line_before[cut_cols, 1] + 0.002).all()
    others = np.setdiff1d(np.arange(scene.layout.n_cols), cut_cols)
    assert np.abs(line_after[others, 1] - line_before[others, 1]).max() < 0.002
    # The landmarks follow: next point and grasp moved.
    assert np.linalg.norm(second_marks[3] - first_marks[3]) > 0.01
    assert np.linalg.norm(second_marks[4] - first_marks[4]) > 0.005
    assert np.allclose(second_marks[0], first_marks[0])  # the liver bed's lowest point stays
    assert rec1.rule_met and rec2.rule_met
    assert max(rec1.max_penetration, rec2.max_penetration) < 0.001


def test_reset_returns_to_the_built_state():
    scene = build_scene(SceneSpec("ex-vivo", "liver-a", 0.5))
    marks = scene.landmarks
    _pull(scene, (0, 0.3, 1), 0.02)
    scene.cut()
    scene.reset()
    # The state restored, the same kinematics of it: the same numbers.
    np.testing.assert_array_equal(scene.landmarks, marks)


def test_stored_model_replays_the_state():
    scene = build_scene(SceneSpec("phantom", "phantom-1", 0.6, 0.1, 0.6, 0.2))
    _pull(scene, (0, 0.2, 1), 0.01)
    scene.cut()
    blob = scene.scene_model_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "m.mjb")
        with open(path, "wb") as f:
            f.write(blob.tobytes())
        model = mujoco.MjModel.from_binary_path(path)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    np.testing.assert_array_equal(data.qpos, scene.data.qpos)  # the keyframe holds them exactly
    np.testing.assert_array_equal(data.eq_active, scene.data.eq_active)


class _RobotTip(SlideGrasper):
    """Stands for a robot arm: its tool tip has another name."""

    tip_body = "robot_tool_tip"


def test_another_tool_takes_the_graspers_place():
    scene = build_scene(SceneSpec("ex-vivo", "liver-b", 0.5, 0.0, 0.7, 0.0), tool=_RobotTip())
    assert scene.model.body("robot_tool_tip").id >= 0
    assert scene.grasp_vertex >= 0
    _pull(scene, (0, 0.3, 1), 0.03)
    assert np.linalg.norm(scene.tissue_force()) > 0.3


def test_grasp_refuses_attached_tissue():
    scene = build_scene(SceneSpec("phantom", "phantom-1", 0.5))
    scene.release()
    attached = int(np.flatnonzero(scene.attachment.attached())[0])
    with pytest.raises(InputError, match="free wall vertex"):
        scene.grasp(attached)


def test_expert_stops_at_the_force_limit():
    scene = build_scene(SceneSpec("phantom", "phantom-1", 0.5, 0.0, 0.7, 0.0))
    plan = plan_retraction("phantom", "middle", 0.5, PROFILES["brisk"], np.random.default_rng(3))
    rec = retract(scene, plan, ExpertConfig())
    peak = np.linalg.norm(rec.forces, axis=1).max()
    assert 0.8 * plan.force_limit <= peak <= 1.05 * plan.force_limit


def test_the_expert_pulls_through_the_executor_and_its_faults_stop_it(monkeypatch):
    """Demonstrations and assisted retractions share one safety code: the expert's retraction
    is the executor's run, so a bad force reading stops it in a safe hold."""
    from dkmp.robot.control import executor as executor_module
    from dkmp.sim.scene_robot import SceneRobot

    runs = []
    original = executor_module.Executor.run

    def watched(self, guide):
        out = original(self, guide)
        runs.append(out)
        return out

    monkeypatch.setattr(executor_module.Executor, "run", watched)
    scene = build_scene(SceneSpec("ex-vivo", "liver-a", 0.5, 0.0, 0.7, 0.0))
    before = scene.snapshot()
    plan = plan_retraction("ex-vivo", "left", 0.2, PROFILES["brisk"], np.random.default_rng(5))
    rec = retract(scene, plan, ExpertConfig())
    assert len(runs) == 1 and runs[0].stop_reason in ("force_limit", "goal_reached")
    # The recording is the executor's, sampled at the expert's rate, plus the settling.
    per_sample = 4  # 25 Hz of 5 ms steps, checked every 2 steps
    np.testing.assert_array_equal(  # copied samples
        rec.positions[: len(runs[0].positions[::per_sample])], runs[0].positions[::per_sample]
    )
    assert len(rec.time) == len(runs[0].positions[::per_sample]) - 1 + 6 + (
        1 if (len(runs[0].times) - 1) % per_sample else 0
    )
    # A force reading that turns NaN mid-retraction: a fault, held where the tool was.
    scene.restore(before)
    calls = {"n": 0}
    clean = SceneRobot.wrench

    def glitch(self):
        calls["n"] += 1
        reading = clean(self)
        if calls["n"] == 20:
            return type(reading)(np.full(3, np.nan), reading.torque, reading.stamp)
        return reading

    monkeypatch.setattr(SceneRobot, "wrench", glitch)
    faulted = retract(scene, plan, ExpertConfig())
    assert faulted.fault == "nan_force" and runs[-1].stop_reason == "fault"
    held = runs[-1].positions[-1]
    # The safe hold: the tool stayed where the fault stopped it while the tissue settled.
    assert np.linalg.norm(faulted.positions[-1] - held) < 0.002
