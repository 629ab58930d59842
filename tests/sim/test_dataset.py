"""Simulated datasets: format, balance, the expert's directions, contact, seeds and twins."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

import dkmp.sim  # noqa: F401

pytest.importorskip("mujoco")

from dkmp.cli.simulate import register  # noqa: E402
from dkmp.data import CLASSES, read_dataset, write_dataset  # noqa: E402
from dkmp.errors import OutputExistsError  # noqa: E402
from dkmp.landmarks import validate_landmarks  # noqa: E402
from dkmp.scenario import force_limit  # noqa: E402
from dkmp.sim.camera import CameraConfig  # noqa: E402
from dkmp.sim.checks import rule_rates  # noqa: E402
from dkmp.sim.dissection import class_of_position  # noqa: E402
from dkmp.sim.generate import generate_dataset, plan_dataset  # noqa: E402
from dkmp.sim.objects import OBJECT_IDS  # noqa: E402

#: Objects that must lie inside the image's region of interest.
ROI_OBJECTS = [
    OBJECT_IDS[k] for k in ("gallbladder", "dissection_line", "grasper_tip", "instrument_tip")
]
#: Hidden scene parameters every demonstration must carry (for oracle regressions).
HIDDEN = (
    "progress",
    "line_rows",
    "next_s",
    "next_u",
    "grasp_u",
    "grasp_v",
    "grasp_rows_from_line",
    "material",
    "operator",
    "lighting",
    "specimen_offset",
    "retraction",
    "episode",
    "step",
)


def test_round_trip_format(ex_vivo, tmp_path):
    path = tmp_path / "sim.h5"
    write_dataset(path, ex_vivo)
    back = read_dataset(path)
    assert len(back) == len(ex_vivo)
    for a, b in zip(ex_vivo.demos, back.demos):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.point_cloud, b.point_cloud)
        np.testing.assert_array_equal(a.landmarks_exact, b.landmarks_exact)
        assert a.image.shape == (360, 640, 3)
        assert 1000 < a.point_cloud.shape[0] <= CameraConfig().max_points
        validate_landmarks(b.landmarks)
        for key in HIDDEN:
            assert key in b.extra, key
    assert back.metadata["generator"] == "dkmp.sim"
    with pytest.raises(OutputExistsError):
        write_dataset(path, ex_vivo)


def test_classes_and_specimens_balanced(ex_vivo):
    classes = [d.next_class for d in ex_vivo.demos]
    assert [classes.count(c) for c in CLASSES] == [4, 4, 4]
    for cls in CLASSES:
        specs = [d.specimen for d in ex_vivo.demos if d.next_class == cls]
        assert specs.count("liver-a") == specs.count("liver-b") == 2
    for name, idx in ex_vivo.splits.items():
        counts = [sum(ex_vivo.demos[i].next_class == c for i in idx) for c in CLASSES]
        assert max(counts) - min(counts) == 0, (name, counts)


def test_class_is_the_third_of_the_line(ex_vivo, phantom):
    for d in list(ex_vivo.demos) + list(phantom.demos):
        assert class_of_position(d.extra["next_s"]) == d.next_class


def test_next_points_anywhere_along_the_line():
    s = np.array([st.next_s for p in plan_dataset("ex-vivo", 270, 0) for st in p.steps])
    counts, _ = np.histogram(s, bins=30, range=(0.0, 1.0))
    assert (counts > 0).all(), counts  # no gap, borders between classes included
    near_border = np.abs(s - 1 / 3) < 0.03
    assert near_border.sum() >= 3


def test_progress_advances_within_a_surgery(ex_vivo):
    for episode in {d.extra["episode"] for d in ex_vivo.demos}:
        prog = [d.extra["progress"] for d in ex_vivo.demos if d.extra["episode"] == episode]
        assert all(b >= a for a, b in zip(prog, prog[1:]))
        assert prog[-1] > prog[0]


@pytest.mark.parametrize("which", ["ex_vivo", "phantom"])
def test_demonstrations_follow_rule_force_limit_and_contact(which, request):
    ds = request.getfixturevalue(which)
    clicked, exact = rule_rates(ds.demos)
    # The expert redoes a retraction that misses the rule; a rare one is kept anyway.
    assert exact >= 11 / 12
    assert clicked >= 10 / 12  # a clicked grasp point is a few mm off (see docs/simulation.md)
    for d in ds.demos:
        limit = force_limit(d.scenario)
        peak = np.linalg.norm(d.forces, axis=1).max()
        assert 0.75 * limit < peak <= 1.05 * limit
        assert d.extra["max_penetration"] < 0.001
        assert (np.diff(d.time) > 0).all()
        assert d.extra["force_after_cut"] != d.extra["force_before_cut"]


def test_camera_beyond_the_zed2_minimum_depth(ex_vivo, phantom):
    cam = np.asarray(CameraConfig().position)
    for d in list(ex_vivo.demos) + list(phantom.demos):
        assert (np.linalg.norm(d.landmarks_exact - cam, axis=1) >= 0.3).all()
        assert (np.linalg.norm(d.point_cloud[:, :3] - cam, axis=1) >= 0.3).all()


def test_landmarks_are_clicked_not_exact(ex_vivo):
    err = np.stack([np.linalg.norm(d.landmarks - d.landmarks_exact, axis=1) for d in ex_vivo.demos])
    assert (err > 0).all()
    assert np.median(err) < 0.012
    # p_start is clicked anew every time: it varies within a specimen.
    starts = np.stack([d.landmarks[0] for d in ex_vivo.demos if d.specimen == "liver-a"])
    assert starts.std(axis=0).max() > 0.001


def test_same_seed_same_bytes_any_worker_count(phantom):
    two = generate_dataset("phantom", 12, seed=7, n_workers=2, progress=False)
    for a, b in zip(phantom.demos, two.demos):
        for name in ("time", "positions", "forces", "landmarks", "image", "point_cloud"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


def test_no_twins_across_scenarios():
    """The random streams include the scenario: matched indices share nothing."""
    a = plan_dataset("phantom", 2700, 5)
    b = plan_dataset("ex-vivo", 2700, 5)

    def draws(plans):
        steps = [st for p in plans for st in p.steps]
        sign = {"left": 1.0, "middle": 0.0, "right": -1.0}
        return np.array(
            [
                [sign[st.next_class], st.next_s, st.grasp_u, st.grasp_fraction, st.cut_half_width]
                for st in steps
            ]
        )

    da, db = draws(a), draws(b)
    for k in range(da.shape[1]):
        assert abs(np.corrcoef(da[:, k], db[:, k])[0, 1]) < 0.1, k
    starts_a = [p.start_progress for p in a]
    starts_b = [p.start_progress for p in b[: len(a)]]
    assert abs(np.corrcoef(starts_a, starts_b)[0, 1]) < 0.1


def test_image_roi_holds_gallbladder_and_tools(ex_vivo, phantom):
    top, left, h, w = CameraConfig().image_roi
    assert phantom.metadata["image_roi"] == [top, left, h, w]
    for d in list(ex_vivo.demos) + list(phantom.demos):
        rows, cols = np.nonzero(np.isin(d.segmentation, ROI_OBJECTS))
        assert rows.size > 0
        assert top <= rows.min() and rows.max() < top + h, (rows.min(), rows.max())
        assert left <= cols.min() and cols.max() < left + w, (cols.min(), cols.max())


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


def test_simulate_previews_appear_only_with_their_dataset(phantom, tmp_path, monkeypatch):
    """--preview is written together with the dataset: a failed dataset write leaves neither."""
    import dkmp.data
    import dkmp.sim.generate as generate
    from dkmp.cli.main import main

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device", str(args[0]))

    monkeypatch.setattr(generate, "generate_dataset", lambda *a, **k: phantom)
    out, preview = tmp_path / "p.h5", tmp_path / "preview"
    argv = ["simulate", "--scenario", "phantom", "--demos", "12", "--out", str(out)]
    with monkeypatch.context() as m:
        m.setattr(dkmp.data, "write_dataset", full_disk)
        assert main([*argv, "--preview", str(preview)]) == 1
    assert not preview.exists() and not out.exists()
    assert main([*argv, "--preview", str(preview)]) == 0
    assert out.is_file() and len(list(preview.glob("*.png"))) == 9
