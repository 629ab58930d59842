"""Hand-eye calibration files: the transform from the scene frame to the robot base."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.frames import RigidTransform, quaternion_matrix


def _yaw(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_round_trip_apply_and_inverse(tmp_path):
    t = RigidTransform(_yaw(0.3), [0.5, -0.2, 0.1], "base", "scene", "test")
    t.save(tmp_path / "cal.json")
    again = RigidTransform.load(tmp_path / "cal.json")
    pts = np.random.default_rng(0).normal(size=(5, 3))
    # The file holds every float exactly (JSON writes the shortest repr that reads back the
    # same): the same products and sums as here, so the same numbers.
    np.testing.assert_array_equal(
        again.apply(pts, frame="scene"), pts @ _yaw(0.3).T + [0.5, -0.2, 0.1]
    )
    # There and back: 3-term float64 products of |p| ≤ 3 and |t| ≤ 0.5 (and R orthonormal to
    # a few roundings): within some 1e-14 of the points; 1e-12 leaves room.
    np.testing.assert_allclose(again.inverse().apply(again.apply(pts)), pts, atol=1e-12)
    assert again.inverse().parent == "scene"
    with pytest.raises(InputError, match="points are in 'base'"):
        again.apply(pts, frame="base")
    quat = {**t.to_dict(), "quaternion": [0, 0, np.sin(0.15), np.cos(0.15)]}
    del quat["rotation"]
    from_quat = RigidTransform.from_dict(quat)
    # sin and cos of 0.15 and of 0.3 (libm: within an ulp or two), normalized, and the
    # products of the formula: a few roundings of numbers ≤ 1 (~1e-15); 1e-12 leaves room.
    np.testing.assert_allclose(from_quat.rotation, _yaw(0.3), atol=1e-12)
    # The identity: sums and products of 0 and 1, exact.
    np.testing.assert_array_equal(quaternion_matrix(np.array([[0, 0, 0, 1.0]])), [np.eye(3)])


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(rotation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "not a rotation"),
        (lambda d: d.update(rotation=[[-1, 0, 0], [0, 1, 0], [0, 0, 1]]), "not a rotation"),
        (lambda d: d.update(translation=[0, 0]), "translation"),
        (lambda d: d.update(units="mm"), "units"),
        (lambda d: d.update(rotaton=[[1, 0, 0]]), "unknown keys"),
        (lambda d: d.update(quaternion=[0, 0, 0, 1]), "exactly one"),
        (lambda d: d.update(format_version=9), "version"),
        (lambda d: d.update(child=""), "child"),
    ],
)
def test_bad_calibration_files_name_the_field(tmp_path, edit, message):
    d = RigidTransform(np.eye(3), [0, 0, 0], "base", "scene").to_dict()
    edit(d)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(d))
    with pytest.raises(InputError, match=message):
        RigidTransform.load(path)


def test_unreadable_calibration_files(tmp_path):
    with pytest.raises(InputError, match="no such calibration file"):
        RigidTransform.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("[" * 50_000)  # nested too deep for the parser
    with pytest.raises(InputError, match="not a readable JSON"):
        RigidTransform.load(tmp_path / "bad.json")
