"""Tests of the simulated scene and dataset generator (small, a minute on two cores)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

import dkmp.sim  # noqa: E402, F401  (sets the headless MUJOCO_GL default before MuJoCo loads)

pytest.importorskip("mujoco")

from dkmp.data import CLASSES, read_dataset, write_dataset  # noqa: E402
from dkmp.errors import OutputExistsError  # noqa: E402
from dkmp.evaluation import DirectionRule  # noqa: E402
from dkmp.landmarks import validate_landmarks  # noqa: E402
from dkmp.sim.calibration import force_displacement  # noqa: E402
from dkmp.sim.camera import CameraConfig  # noqa: E402
from dkmp.sim.command import register  # noqa: E402
from dkmp.sim.generate import generate_dataset  # noqa: E402
from dkmp.sim.materials import (  # noqa: E402
    REFERENCE_BAND,
    REFERENCE_CURVES,
    REFERENCE_DISPLACEMENTS,
)
from dkmp.sim.recovery import recover_landmarks  # noqa: E402
from dkmp.sim.scene import OBJECT_IDS  # noqa: E402

#: Objects that must lie inside the image's region of interest.
ROI_OBJECTS = [
    OBJECT_IDS[k] for k in ("gallbladder", "dissection_line", "grasper_tip", "instrument_tip")
]


@pytest.fixture(scope="module")
def ex_vivo():
    return generate_dataset("ex-vivo", 12, seed=7, n_workers=1, progress=False)


@pytest.fixture(scope="module")
def phantom():
    return generate_dataset("phantom", 9, seed=3, n_workers=1, progress=False)


def test_round_trip_format(ex_vivo, tmp_path):
    path = tmp_path / "sim.h5"
    write_dataset(path, ex_vivo)
    back = read_dataset(path)
    assert len(back) == len(ex_vivo)
    for a, b in zip(ex_vivo.demos, back.demos):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.forces, b.forces)
        np.testing.assert_array_equal(a.point_cloud, b.point_cloud)
        np.testing.assert_array_equal(a.image, b.image)
        assert a.image.shape == (360, 640, 3)
        assert a.point_cloud.shape[0] <= CameraConfig().max_points
        assert a.segmentation is not None and b.segmentation is not None
        assert b.extra["progress"] == a.extra["progress"]
        validate_landmarks(b.landmarks)
    assert back.metadata["generator"] == "dkmp.sim"
    with pytest.raises(OutputExistsError):
        write_dataset(path, ex_vivo)


def test_classes_and_specimens_balanced(ex_vivo):
    classes = [d.next_class for d in ex_vivo.demos]
    assert [classes.count(c) for c in CLASSES] == [4, 4, 4]
    for cls in CLASSES:
        specs = [d.specimen for d in ex_vivo.demos if d.next_class == cls]
        assert specs.count("liver-a") == specs.count("liver-b") == 2
    assert ex_vivo.splits is not None
    for name, idx in ex_vivo.splits.items():
        counts = [sum(ex_vivo.demos[i].next_class == c for i in idx) for c in CLASSES]
        assert max(counts) - min(counts) == 0, (name, counts)


def test_progress_spans_range(ex_vivo):
    progress = np.array([d.extra["progress"] for d in ex_vivo.demos])
    assert progress.min() < 0.3 and progress.max() > 0.7


@pytest.mark.parametrize("which", ["ex_vivo", "phantom"])
def test_expert_directions_follow_rule(which, request):
    ds = request.getfixturevalue(which)
    grasp = np.stack([d.landmarks[4] for d in ds.demos])
    end = np.stack([d.positions[-1] for d in ds.demos])
    ok = DirectionRule().rate(grasp, end, [d.next_class for d in ds.demos])
    assert ok.all(), [(i, (end - grasp)[i]) for i in np.flatnonzero(~ok)]
    for d in ds.demos:
        peak = np.linalg.norm(d.forces, axis=1).max()
        assert 0.3 * d.extra["force_limit"] < peak <= d.extra["force_limit"] * 1.05
        assert (np.diff(d.time) > 0).all()


def test_phantom_spread_wider_than_ex_vivo(ex_vivo, phantom):
    def length(ds):
        return np.mean([np.linalg.norm(d.positions[-1] - d.positions[0]) for d in ds.demos])

    assert length(phantom) > 1.2 * length(ex_vivo)


def test_landmarks_recovered_from_point_cloud(ex_vivo, phantom):
    cam = np.array(CameraConfig().position)
    errors = []
    for d in list(ex_vivo.demos) + list(phantom.demos):
        est = recover_landmarks(d.point_cloud, cam)
        errors.append(np.linalg.norm(est - d.landmarks, axis=1))
    errors = np.array(errors)
    # Typically 1-2 mm; the ends of the line, on the gallbladder's steep rim, up to ~7 mm.
    assert (np.median(errors, axis=0) < 0.003).all(), np.median(errors, axis=0)
    assert errors.max() < 0.008, errors.max(axis=0)


def test_same_seed_same_bytes_any_worker_count(ex_vivo):
    one = generate_dataset("ex-vivo", 6, seed=7, n_workers=1, progress=False)
    two = generate_dataset("ex-vivo", 6, seed=7, n_workers=2, progress=False)
    for a, b in zip(one.demos, two.demos):
        for name in ("time", "positions", "forces", "landmarks", "image", "point_cloud"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    other = generate_dataset("ex-vivo", 6, seed=8, n_workers=1, progress=False)
    assert other.demos[0].positions.tobytes() != one.demos[0].positions.tobytes()


def test_force_rises_with_stretch_and_stiffer_gives_more():
    disp = np.array(REFERENCE_DISPLACEMENTS)
    curves = {
        "phantom-1": force_displacement("phantom", "phantom-1", disp),
        "liver-a": force_displacement("ex-vivo", "liver-a", disp),
        "liver-b": force_displacement("ex-vivo", "liver-b", disp),
    }
    for name, f in curves.items():
        assert (np.diff(f) > 0).all(), (name, f)
        ref = np.array(REFERENCE_CURVES[name])
        np.testing.assert_allclose(f, ref, rtol=REFERENCE_BAND, err_msg=name)
    assert (curves["liver-a"] > curves["phantom-1"]).all()
    assert (curves["liver-b"] > curves["liver-a"]).all()


def test_command_refuses_existing_output(tmp_path):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    out = tmp_path / "x.h5"
    out.write_bytes(b"")
    args = parser.parse_args(
        ["simulate", "--scenario", "phantom", "--demos", "3", "--out", str(out)]
    )
    with pytest.raises(OutputExistsError):
        args.func(args)
    assert out.read_bytes() == b""


def test_image_roi_holds_gallbladder_and_tools(ex_vivo, phantom):
    top, left, h, w = CameraConfig().image_roi
    assert phantom.metadata["image_roi"] == [top, left, h, w]
    for d in list(ex_vivo.demos) + list(phantom.demos):
        rows, cols = np.nonzero(np.isin(d.segmentation, ROI_OBJECTS))
        assert rows.size > 0
        assert top <= rows.min() and rows.max() < top + h, (rows.min(), rows.max())
        assert left <= cols.min() and cols.max() < left + w, (cols.min(), cols.max())
