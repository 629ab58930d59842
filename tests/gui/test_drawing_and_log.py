"""The drawn geometry (band, arrows), the page's words, and the surgery log."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.gui.drawing import (
    band_mesh,
    feature_arrows,
    place_labels,
    polyline_segments,
    segments_polyline,
    sphere_mesh,
)
from dkmp.gui.log import SurgeryLog, jsonable, outcome_from_dict, read_log
from dkmp.gui.text import (
    direction_text,
    next_point_class,
    picking_time_text,
    predicted_direction,
)
from dkmp.landmarks import FEATURE_NAMES, compute_features


def _helix(n: int = 50) -> np.ndarray:
    t = np.linspace(0, 1, n)
    return np.stack([0.02 * np.cos(4 * t), 0.02 * np.sin(4 * t), 0.05 * t], axis=1)


def test_the_band_is_the_two_sigma_tube_across_the_path():
    mean = _helix()
    sigma = np.linspace(0.001, 0.004, len(mean))
    cov = sigma[:, None, None] ** 2 * np.eye(3)
    vertices, faces = band_mesh(mean, cov, sigmas=2.0, segments=12, min_radius=0.0)
    assert vertices.shape == (len(mean) * 12, 3) and faces.shape == (2 * (len(mean) - 1) * 12, 3)
    assert faces.min() == 0 and faces.max() == len(vertices) - 1
    rings = vertices.reshape(len(mean), 12, 3)
    radius = np.linalg.norm(rings - mean[:, None, :], axis=2)
    # Isotropic: a circle of 2 sigma, to roundings of the centre (|mean| ≤ 0.06 m: ~1e-17 m),
    # far inside np.allclose's 1e-8 m + 1e-5 of the radius.
    assert np.allclose(radius, 2.0 * sigma[:, None])
    # Each ring lies across the path (perpendicular to the tangent).
    tangent = np.gradient(mean, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    across = np.einsum("tsk,tk->ts", rings - mean[:, None, :], tangent)
    # Radii ≤ 8 mm along normals orthogonal to the same tangent to a few roundings: ~1e-17 m.
    assert np.abs(across).max() < 1e-9


def test_an_anisotropic_band_follows_the_covariance_and_never_vanishes():
    mean = np.stack([np.zeros(20), np.zeros(20), np.linspace(0, 0.05, 20)], axis=1)  # along z
    cov = np.tile(np.diag([0.003**2, 0.001**2, 0.0]), (20, 1, 1))
    cov[0] = 0.0  # a conditioned start: no spread
    vertices, _ = band_mesh(mean, cov, sigmas=1.0, segments=16, min_radius=0.0005)
    rings = vertices.reshape(20, 16, 3) - mean[:, None, :]
    # Millimetres from a few float64 operations (~1e-18 m); rel=1e-6 leaves room.
    assert np.abs(rings[5, :, 0]).max() == pytest.approx(0.0035, rel=1e-6)  # 1 sigma + minimum
    assert np.abs(rings[5, :, 1]).max() == pytest.approx(0.0015, rel=1e-6)
    assert np.linalg.norm(rings[0], axis=1).min() == pytest.approx(0.0005)


@pytest.mark.parametrize(
    "mean, cov, match",
    [
        (np.zeros((1, 3)), np.zeros((1, 3, 3)), "mean"),
        (np.zeros((5, 3)), np.zeros((4, 3, 3)), "cov"),
        (np.full((5, 3), np.nan), np.zeros((5, 3, 3)), "NaN"),
    ],
)
def test_a_bad_band_is_refused(mean, cov, match):
    with pytest.raises(InputError, match=match):
        band_mesh(mean, cov)


def test_the_arrows_are_the_feature_vectors_between_their_landmarks(landmarks):
    arrows = feature_arrows(landmarks)
    features = compute_features(landmarks)
    assert [a.name for a in arrows] == list(FEATURE_NAMES)
    for k, arrow in enumerate(arrows):
        # The arrow joins the two landmarks the feature is the difference of: exactly it.
        np.testing.assert_array_equal(arrow.end - arrow.start, features[k])
        assert arrow.label == f"f{k + 1}" and arrow.share is None and arrow.contribution is None


def test_the_arrows_are_weighted_by_the_attribution(trained_policy, landmarks):
    explanation = trained_policy.explain(landmarks)
    arrows = feature_arrows(landmarks, explanation)
    shares = np.array([a.share for a in arrows])
    # Seven quotients by their sum: within ~8 roundings of 1 (rel=1e-6 leaves room).
    assert shares.sum() == pytest.approx(1.0) and (shares >= 0).all()
    size = np.linalg.norm(explanation.per_feature, axis=1)
    assert np.argmax(shares) == np.argmax(size)
    # The label says what the feature moved the endpoint by, in millimetres.
    for k, arrow in enumerate(arrows):
        assert arrow.contribution == size[k]
        assert arrow.label == f"f{k + 1} · {1e3 * size[k]:.0f} mm"


def test_labels_are_spread_so_that_none_covers_another(landmarks):
    """Five landmark labels, then seven arrow labels: in the view's plane each sits its
    offset from what it names, and no two closer than what the greedy choice leaves."""
    right, up = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    taken = []
    offset = 0.01
    spots = place_labels(landmarks, (right, up), offset, taken)
    np.testing.assert_allclose(np.linalg.norm(spots - landmarks, axis=1), offset)
    np.testing.assert_array_equal(spots[:, 2], landmarks[:, 2])  # in the view's plane
    crowded = np.repeat(landmarks[:1], 4, axis=0)  # four labels for one point
    more = place_labels(crowded, (right, up), offset, taken)
    plane = np.array(taken)
    gaps = np.linalg.norm(plane[:, None] - plane[None], axis=2) + np.eye(len(plane))
    assert gaps.min() > 0.5 * offset  # the four fan out instead of piling up
    assert len(taken) == 9 and more.shape == (4, 3)


def test_the_marker_outline_is_a_closed_sphere_facing_out():
    vertices, faces = sphere_mesh(0.002)
    np.testing.assert_allclose(np.linalg.norm(vertices, axis=1), 0.002)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # closed: every edge shared by two triangles
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    assert (np.einsum("ij,ij->i", normals, a + b + c) > 0).all()  # counter-clockwise outside


def test_segments_and_polylines_round_trip():
    mean = _helix(7)
    np.testing.assert_array_equal(segments_polyline(polyline_segments(mean)), mean)  # copies


def test_the_direction_in_words(landmarks):
    grasp = landmarks[4]
    right = predicted_direction(grasp, grasp + [0.03, 0.05, 0.04])
    assert right["pull"] == "right" and right["serves"] == "left"
    assert right["lateral_mm"] == pytest.approx(30.0)
    assert predicted_direction(grasp, grasp + [-0.02, 0.05, 0.04])["serves"] == "right"
    assert predicted_direction(grasp, grasp + [0.002, 0.05, 0.04])["pull"] == "middle"
    cls, s = next_point_class(landmarks)
    assert cls in ("left", "middle", "right") and 0 <= s <= 1
    assert "Predicted direction" in direction_text(landmarks, grasp + [0.03, 0.05, 0.04])


def test_the_picking_time_beside_the_papers():
    assert "44 s" in picking_time_text(None, "phantom") and "not started" in picking_time_text(
        None, None
    )
    text = picking_time_text(22.0, "phantom")
    assert "22.0 s" in text and "0.50×" in text and "64 s ex vivo" in text


# -- the log ----------------------------------------------------------------------------------


def test_the_log_is_saved_after_every_change_and_read_back(tmp_path):
    path = tmp_path / "logs" / "surgery.json"
    log = SurgeryLog(path, {"kind": "live", "scenario": "phantom"}, {"label": "m"})
    marks = {
        n: [0.0, 0.01 * k, 0.0] for k, n in enumerate(("start", "left", "right", "next", "grasp"))
    }
    k = log.add_retraction(
        {"step": 0, "landmarks": marks, "picking_seconds": 31.5, "prediction": {"predict_ms": 0.2}}
    )
    assert read_log(path)["retractions"][0]["picking_seconds"] == 31.5
    log.update(k, outcome={"stop_reason": "force_limit", "final_force_N": float("nan")})
    log.event("tab", "tab 0 connected")
    data = json.loads(path.read_text())  # strict JSON: NaN became null
    assert data["retractions"][0]["outcome"]["final_force_N"] is None
    assert data["events"][0]["kind"] == "tab"
    again = SurgeryLog.load(path)
    assert again.retractions == log.retractions and again.path == path
    assert "landmarks in 31.5 s" in again.summary() and "force_limit" in again.summary()
    # No temporary file is left beside it.
    assert sorted(p.name for p in path.parent.iterdir()) == ["surgery.json"]


@pytest.mark.parametrize(
    "content, match",
    [
        ("{", "not a JSON"),
        ('{"format": "other"}', "not a dkmp-surgery-log"),
        ('{"format": "dkmp-surgery-log", "format_version": 9}', "version 9"),
        (
            '{"format": "dkmp-surgery-log", "format_version": 1, "retractions": [{}], '
            '"events": [], "source": {}}',
            "retraction 0",
        ),
    ],
)
def test_a_bad_log_is_one_error_naming_the_file(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(InputError, match=match):
        read_log(path)
    with pytest.raises(InputError, match="cannot read"):
        read_log(tmp_path / "missing.json")


def test_a_logged_outcome_becomes_an_outcome_again():
    from execution.fake_robot import FakeTissueRobot, straight_trajectory

    from dkmp.robot.control.executor import Executor
    from dkmp.robot.control.trigger import AutoTrigger
    from dkmp.scenario import safety_config

    robot = FakeTissueRobot(a=2000.0, b=10.0)
    out = Executor(robot, safety_config("ex-vivo"), AutoTrigger()).execute(
        straight_trajectory(robot.start)
    )
    record = json.loads(json.dumps(jsonable(out.to_dict())))
    back = outcome_from_dict(record)
    assert back.stop_reason == out.stop_reason and back.summary() == out.summary()
    # JSON writes every finite float exactly (the shortest repr that reads back the same).
    np.testing.assert_array_equal(back.forces, out.forces)
    np.testing.assert_array_equal(back.times, out.times)
    with pytest.raises(InputError, match="stop_reason"):
        outcome_from_dict({k: v for k, v in record.items() if k != "stop_reason"})
