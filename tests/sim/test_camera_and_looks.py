"""The stereo camera (noise, holes, flying pixels, range), the clicks, the two scenarios' looks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import dkmp.sim  # noqa: F401

pytest.importorskip("mujoco")

from dkmp.sim.camera import CameraConfig, point_cloud  # noqa: E402
from dkmp.sim.checks import distance_ratio, linear_probe_accuracy, probe_features  # noqa: E402
from dkmp.sim.looks import sample_lighting  # noqa: E402
from dkmp.sim.objects import OBJECT_IDS  # noqa: E402
from dkmp.sim.recovery import recover_landmarks  # noqa: E402
from dkmp.sim.scene import SceneSpec, build_scene  # noqa: E402
from dkmp.sim.stereo import StereoNoise, noisy_depth  # noqa: E402


@pytest.fixture(scope="module")
def scene_and_frame():
    scene = build_scene(SceneSpec("ex-vivo", "liver-a", 0.4, 0.0, 0.6, 0.0))
    frame = scene.render()
    yield scene, frame
    scene.close()


def test_stereo_depth_noise_grows_as_expected(scene_and_frame):
    scene, frame = scene_and_frame
    cam = scene.camera
    rng = np.random.default_rng(0)
    exact, labels = point_cloud(frame, _noiseless(cam), rng)
    noisy, labels_noisy = point_cloud(
        frame, replace(cam, max_points=10**7), np.random.default_rng(0)
    )
    # Depth error on the liver (a smooth surface away from edges): sigma_z ~ z^2 sigma_d / (f B).
    z = np.linalg.norm(exact[:, :3] - np.asarray(cam.position), axis=1)
    expected = np.median(z) ** 2 * cam.noise.disparity_std_px / (cam.focal_px * cam.baseline)
    liver = noisy[labels_noisy == OBJECT_IDS["liver"], :3]
    # Distance of each noisy liver point from the exact liver surface (along z).
    dz = liver[:, 2] - scene.anatomy.liver_height(liver[:, 0], liver[:, 1])
    spread = np.median(np.abs(dz - np.median(dz))) * 1.4826
    assert 0.3 * expected < spread < 3.0 * expected, (spread, expected)
    assert len(noisy) < len(exact)  # holes


def _noiseless(cam: CameraConfig) -> CameraConfig:
    quiet = StereoNoise(
        disparity_std_px=0.0,
        textureless_gain=0.0,
        specular_hole_probability=0.0,
        flying_probability=0.0,
        dropout_probability=0.0,
        grazing_start_deg=89.9,
        grazing_full_deg=90.0,
    )
    return replace(cam, noise=quiet, max_points=10**7)


def _plane_depth(tilt_deg: float, size: int = 64, focal: float = 528.0) -> tuple:
    """Depth of a plane 0.35 m away, tilted about the image's x axis, and the pixel rays."""
    cols = (np.arange(size) + 0.5 - size / 2) / focal
    xc, yc = np.meshgrid(cols, -cols)
    rays = np.stack([xc, yc, -np.ones_like(xc)], axis=-1)
    normal = np.array([0.0, np.sin(np.radians(tilt_deg)), np.cos(np.radians(tilt_deg))])
    depth = np.abs(0.35 / (rays @ normal))
    return depth, rays


def test_holes_at_grazing_angles():
    grey = np.full((64, 64, 3), 128, dtype=np.uint8)
    grey[::2, ::3] = 90  # some texture
    holes = {}
    for tilt in (20.0, 60.0, 80.0, 86.0):
        depth, rays = _plane_depth(tilt)
        out = noisy_depth(depth, grey, rays, 528.0, 0.12, StereoNoise(), np.random.default_rng(0))
        holes[tilt] = np.isnan(out).mean()
    assert holes[20.0] < 0.05 and holes[60.0] < 0.05
    assert holes[80.0] > 0.3 and holes[86.0] > 0.95


def test_flying_pixels_at_depth_edges_and_specular_holes():
    depth, rays = _plane_depth(0.0)
    depth[:, 32:] += 0.05  # a step 5 cm back
    rgb = np.full((64, 64, 3), 120, dtype=np.uint8)
    rgb[10:14, 10:14] = 255  # a highlight
    out = noisy_depth(depth, rgb, rays, 528.0, 0.12, StereoNoise(), np.random.default_rng(1))
    edge = out[:, 30:34]
    between = (edge > depth[:, :1].max() + 0.01) & (edge < depth[:, -1:].min() - 0.01)
    assert between.sum() >= 10  # points floating between the two surfaces
    assert np.isnan(out[10:14, 10:14]).mean() > 0.5
    assert np.isnan(out[40:50, 10:20]).mean() < 0.05


def test_camera_ignores_what_is_nearer_than_its_minimum_depth(scene_and_frame):
    scene, frame = scene_and_frame
    far = replace(scene.camera, min_depth=0.36)
    cloud, _ = point_cloud(frame, far, np.random.default_rng(2))
    assert (np.linalg.norm(cloud[:, :3] - np.asarray(far.position), axis=1) >= 0.36).all()


def test_clicks_land_on_the_cloud_near_the_landmarks(scene_and_frame):
    scene, frame = scene_and_frame
    cloud, _ = point_cloud(frame, scene.camera, np.random.default_rng(3))
    exact = scene.landmarks
    aimed = recover_landmarks(cloud, exact, scene.camera)
    noisy = recover_landmarks(cloud, exact, scene.camera, np.random.default_rng(4), scale=2.0)
    err_aimed = np.linalg.norm(aimed - exact, axis=1)
    err_noisy = np.linalg.norm(noisy - exact, axis=1)
    assert err_aimed.max() < 0.008  # a tip's centre is clicked on its surface, 3 mm in front
    assert err_noisy.mean() > err_aimed.mean()
    # Every click is a point of the cloud: one of its points (float32, widened exactly), so
    # at distance 0, or a float32 rounding of it (~1e-8 m); 1e-6 leaves room.
    for p in noisy:
        assert np.min(np.linalg.norm(cloud[:, :3] - p, axis=1)) < 1e-6


def _images(scenario, specimens, n_each, seed):
    rng = np.random.default_rng(seed)
    out = []
    for specimen in specimens:
        for _ in range(n_each):
            offset = tuple(rng.uniform(-0.006, 0.006, 2))
            spec = SceneSpec(
                scenario,
                specimen,
                float(rng.uniform(0, 0.8)),
                float(rng.uniform(-0.5, 0.5)),
                float(rng.uniform(0.45, 0.9)),
                float(rng.uniform(-1, 1)),
                offset,
            )
            scene = build_scene(spec)
            scene.set_lighting(sample_lighting(scenario, rng))
            out.append(scene.render().rgb)
            scene.close()
    return out


def test_scenarios_look_different():
    phantom = _images("phantom", ["phantom-1"], 10, 0)
    ex_vivo = _images("ex-vivo", ["liver-a", "liver-b"], 5, 1)
    feats = probe_features(phantom + ex_vivo)
    labels = np.array([True] * len(phantom) + [False] * len(ex_vivo))
    assert linear_probe_accuracy(feats, labels) >= 0.95
    assert distance_ratio(feats, labels) >= 3.0
    # Also where the gallbladder is (what DeepMP's crop sees).
    top, left, h, w = CameraConfig().image_roi
    crops = [img[top : top + h, left : left + w] for img in phantom + ex_vivo]
    assert distance_ratio(probe_features(crops), labels) >= 3.0
