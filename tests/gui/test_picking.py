"""Picking a cloud point with a click's ray, and the browser camera's projection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.gui.picking import ViewCamera, nearest_point, pick, quaternion_matrix


def _look_at(position, target) -> ViewCamera:
    """A camera at ``position`` looking at ``target`` (OpenCV axes, z up in the scene)."""
    position, target = np.asarray(position, float), np.asarray(target, float)
    z = target - position
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return ViewCamera(position, np.stack([x, y, z], axis=1), math.radians(50), 1280, 800)


@pytest.fixture()
def surface() -> np.ndarray:
    """A 10 cm square of points 0.5 mm apart at z = 0, and a second layer 2 cm below."""
    g = np.arange(-0.05, 0.05, 0.0005)
    xx, yy = np.meshgrid(g, g)
    top = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    below = top + [0.0, 0.0, -0.02]
    return np.concatenate([below, top])


def test_a_click_at_a_points_pixel_picks_it(surface):
    cam = _look_at([0.0, -0.2, 0.25], [0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    top = surface[surface[:, 2] == 0]
    for k in rng.choice(len(top), 50, replace=False):
        pixel, depth = cam.project(top[k])
        assert depth > 0
        origin, direction = cam.ray(pixel)
        hit = pick(surface, origin, direction, cam.focal_px)
        assert hit is not None
        # The point itself or a neighbour on the same (visible) surface, within 0.5 mm (the
        # grid's spacing; 1e-9 m of slack for the roundings of the spacing's own sum).
        assert np.linalg.norm(hit.point - top[k]) <= 0.0005 + 1e-9
        assert hit.point[2] == 0.0  # never the hidden layer behind


def test_the_visible_surface_wins_over_a_point_nearer_the_ray_behind_it(surface):
    cam = _look_at([0.0, -0.001, 0.3], [0.0, 0.0, 0.0])
    target = np.array([0.00025, 0.00025, -0.02])  # a hidden point exactly under the cursor
    cloud = np.vstack([surface, target])
    origin, direction = cam.ray(cam.project(target)[0])
    hit = pick(cloud, origin, direction, cam.focal_px)
    assert hit is not None and hit.point[2] == 0.0


def test_a_click_on_empty_space_picks_nothing(surface):
    cam = _look_at([0.0, -0.2, 0.25], [0.0, 0.0, 0.0])
    origin, direction = cam.ray((5.0, 5.0))  # the corner of the view: sky
    assert pick(surface, origin, direction, cam.focal_px) is None
    assert pick(np.zeros((0, 3)), origin, direction, cam.focal_px) is None
    # Points behind the camera are never under the cursor.
    assert pick(surface, origin, -np.asarray(direction), cam.focal_px) is None


def test_the_cursor_radius_is_measured_on_screen():
    cam = _look_at([0.0, -0.001, 0.5], [0.0, 0.0, 0.0])
    # One point 1 mm beside the ray at 0.5 m: about 1 mm / 0.5 m * focal pixels away.
    point = np.array([[0.001, 0.0, 0.0]])
    origin, direction = cam.ray(cam.project(np.zeros(3))[0])
    expected = 0.001 / 0.5 * cam.focal_px
    hit = pick(point, origin, direction, cam.focal_px, radius_px=expected + 0.1)
    assert hit is not None and hit.distance_px == pytest.approx(expected, rel=1e-3)
    assert pick(point, origin, direction, cam.focal_px, radius_px=expected - 0.1) is None


def test_projection_and_ray_agree_and_follow_the_opencv_axes():
    cam = _look_at([0.1, -0.3, 0.2], [0.0, 0.0, 0.0])
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.05, 0.05, (20, 3))
    pixels, depth = cam.project(points)
    # float64 there and back (a few roundings of 0.5 m and 1000 px, ~1e-13 relative): far
    # inside np.allclose's 1e-5; a wrong axis is off by centimetres.
    for p, px, d in zip(points, pixels, depth):
        origin, direction = cam.ray(px)
        assert np.allclose(origin + d / (direction @ cam.rotation[:, 2]) * direction, p)
    # The target projects to the centre; a point above it (scene z) to a smaller row (up).
    centre, _ = cam.project(np.zeros(3))
    assert np.allclose(centre, [640, 400])
    above, _ = cam.project(np.array([0.0, 0.0, 0.01]))
    assert above[1] < centre[1]


def test_a_quaternion_and_its_matrix():
    angle = 0.7
    q = [math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]  # about z
    r = quaternion_matrix(q)
    assert np.allclose(
        r,
        [[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]],
    )
    with pytest.raises(InputError, match="wxyz"):
        quaternion_matrix([0, 0, 0, 0])


@pytest.mark.parametrize(
    "points, origin, direction, focal, match",
    [
        (np.zeros((3, 2)), [0, 0, 0], [0, 0, 1], 500, "points"),
        (np.zeros((3, 3)), [0, 0], [0, 0, 1], 500, "origin"),
        (np.zeros((3, 3)), [0, 0, 0], [0, 0, 0], 500, "direction"),
        (np.zeros((3, 3)), [0, 0, 0], [0, 0, np.nan], 500, "direction"),
        (np.zeros((3, 3)), [0, 0, 0], [0, 0, 1], -1, "focal_px"),
        ("cloud", [0, 0, 0], [0, 0, 1], 500, "points"),
    ],
)
def test_malformed_input_is_one_error_naming_it(points, origin, direction, focal, match):
    with pytest.raises(InputError, match=match):
        pick(points, origin, direction, focal)


def test_a_bad_camera_is_refused():
    with pytest.raises(InputError, match="fov"):
        ViewCamera.from_pose([0, 0, 1], [1, 0, 0, 0], 0.0, 100, 100)
    with pytest.raises(InputError, match="width, height"):
        ViewCamera.from_pose([0, 0, 1], [1, 0, 0, 0], 1.0, 0, 100)


def test_a_dragged_marker_lands_on_the_nearest_cloud_point(surface):
    k, point, distance = nearest_point(surface, [0.01012, -0.0203, 0.004])
    np.testing.assert_array_equal(point, surface[k])  # the cloud's point itself
    assert point[2] == 0.0
    assert distance == pytest.approx(np.linalg.norm(point - [0.01012, -0.0203, 0.004]))
    with pytest.raises(InputError, match="empty"):
        nearest_point(np.zeros((0, 3)), [0, 0, 0])
