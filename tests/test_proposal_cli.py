"""``dkmp predict --propose``: the landmarks proposed from a simulated scene (``--scene FILE.h5
--demo I`` or ``--cloud FILE.npz``), refused with exit 3 when one is below the confidence
threshold, and the misuse of its options."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dkmp.cli.args import EXIT_FAILURE, EXIT_OK, EXIT_OOD, EXIT_USAGE
from dkmp.cli.main import main
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.perception.proposal import GeometricProposer, Viewpoint, point_labels, save_cloud_npz


@pytest.fixture(scope="module")
def scene_files(tmp_path_factory):
    """The first three retractions of a simulated phantom surgery as a dataset, and as .npz
    files with labels per point: the first (every landmark confident), the second (the start
    under a folded flap: confidence 0.1), and the first without labels."""
    pytest.importorskip("mujoco")
    import dkmp.sim  # noqa: F401  (headless MuJoCo first)
    from dkmp.data import write_dataset
    from dkmp.experiments.proposal_eval import camera_from_metadata
    from dkmp.sim.generate import generate_dataset

    data = generate_dataset("phantom", 3, seed=7, n_workers=1, progress=False)
    camera = camera_from_metadata(data.metadata)
    root = tmp_path_factory.mktemp("proposal-cli")
    files = {"h5": root / "scenes.h5", "data": data, "camera": camera}
    write_dataset(files["h5"], data)
    for i, demo in enumerate(data.demos[:2]):
        labels = point_labels(demo.point_cloud, demo.segmentation, camera)
        files[i] = root / f"scene{i}.npz"
        save_cloud_npz(files[i], demo.point_cloud, labels, camera.position)
        files[f"labels{i}"] = labels
    files["unlabelled"] = root / "unlabelled.npz"
    save_cloud_npz(files["unlabelled"], data.demos[0].point_cloud)
    return files


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main(["predict", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def _positions(proposal: dict) -> np.ndarray:
    return np.array([proposal["landmarks"][n]["position"] for n in LANDMARK_NAMES])


def _landmarks(result: dict) -> np.ndarray:
    return np.array([result["landmarks"][n] for n in LANDMARK_NAMES])


def test_scene_and_demo(capsys, scene_files, sim_policy_dir):
    code, out, err = _run(
        capsys,
        "--model", sim_policy_dir, "--propose", "--scene", scene_files["h5"], "--demo", 0,
        "--n-steps", 50,
    )  # fmt: skip
    assert code == EXIT_OK, err
    result = json.loads(out)
    assert result["in_distribution"]["in_distribution"] is True
    assert len(result["trajectory"]) == 50 and len(result["endpoint"]) == 3
    proposal = result["proposal"]
    assert proposal["labels_from"] == "segmentation image" and proposal["low_confidence"] == []
    # DKMP ran on the proposed landmarks (the same numbers, written out twice) ...
    np.testing.assert_array_equal(_landmarks(result), _positions(proposal))
    # ... which are those of the Python API, within 3 mm of the exact ones here.
    demo, camera = scene_files["data"].demos[0], scene_files["camera"]
    expected = GeometricProposer().propose(demo.point_cloud, demo.segmentation, camera)
    # The same proposer on the same cloud (read back exactly), in another call: the products
    # may round differently (~1e-16 of 1 m); 1e-9 leaves room, a wrong point is off by mm.
    np.testing.assert_allclose(_positions(proposal), expected.positions, atol=1e-9)
    assert np.linalg.norm(_landmarks(result) - demo.landmarks_exact, axis=1).max() < 0.003
    # The table on stderr: one line per landmark, none to click.
    assert "proposed landmarks (geometric, labels from segmentation image" in err
    for name in LANDMARK_NAMES:
        assert f"  {name} " in err
    assert "CLICK" not in err and "refused" not in err


def test_cloud_npz(capsys, scene_files, sim_policy_dir, tmp_path):
    out_file = tmp_path / "prediction.json"
    code, out, err = _run(
        capsys, "--model", sim_policy_dir, "--propose", "--cloud", scene_files[0],
        "--out", out_file,
    )  # fmt: skip
    assert code == EXIT_OK, err
    assert out.startswith("trajectory (") and str(out_file) in out
    result = json.loads(out_file.read_text())
    assert result["proposal"]["labels_from"] == "point labels"
    # The .npz (float32 cloud, labels per point, camera position) gives the same landmarks as
    # the Python API with a Viewpoint.
    demo = scene_files["data"].demos[0]
    view = Viewpoint(scene_files["camera"].position)
    expected = GeometricProposer().propose(demo.point_cloud, scene_files["labels0"], view)
    np.testing.assert_allclose(_landmarks(result), expected.positions, atol=1e-9)  # as above
    # An existing --out is kept without --force.
    code, out, err = _run(
        capsys, "--model", sim_policy_dir, "--propose", "--cloud", scene_files[0],
        "--out", out_file,
    )  # fmt: skip
    assert code == EXIT_FAILURE and "already exists" in err


def test_low_confidence_is_refused(capsys, scene_files, sim_policy_dir, tmp_path):
    code, out, err = _run(capsys, "--model", sim_policy_dir, "--propose", "--cloud", scene_files[1])
    assert code == EXIT_OOD
    result = json.loads(out)
    assert result["refused"] is True
    assert "start" in result["proposal"]["low_confidence"]
    assert result["reason"].startswith("confidence below 0.50 for start")
    assert "trajectory" not in result
    start = result["proposal"]["landmarks"]["start"]
    assert start["confidence"] == 0.1 and start["source"] == "folded-flap"
    assert "dkmp predict: refused (exit 3): confidence below 0.50 for start" in err
    assert "pass them with --landmarks" in err
    start_line = next(line for line in err.splitlines() if line.startswith("  start "))
    assert "CLICK" in start_line
    # The same into --out.
    out_file = tmp_path / "refused.json"
    code, out, _ = _run(
        capsys, "--model", sim_policy_dir, "--propose", "--cloud", scene_files[1],
        "--out", out_file,
    )  # fmt: skip
    assert code == EXIT_OOD and out == ""
    assert json.loads(out_file.read_text()) == result


def test_accept_low_confidence(capsys, scene_files, sim_policy_dir):
    code, out, err = _run(
        capsys, "--model", sim_policy_dir, "--propose", "--scene", scene_files["h5"],
        "--demo", 1, "--accept-low-confidence", "--allow-ood",
    )  # fmt: skip
    assert code == EXIT_OK, err
    result = json.loads(out)
    assert "start" in result["proposal"]["low_confidence"]
    np.testing.assert_array_equal(_landmarks(result), _positions(result["proposal"]))
    assert "warning: predicting with start" in err and "(--accept-low-confidence)" in err


def test_confidence_threshold(capsys, scene_files, sim_policy_dir):
    # Below every confidence of the scene (the lowest is the start's 0.1): nothing to click.
    code, out, err = _run(
        capsys, "--model", sim_policy_dir, "--propose", "--cloud", scene_files[1],
        "--confidence-threshold", 0.05, "--allow-ood",
    )  # fmt: skip
    assert code == EXIT_OK, err
    proposal = json.loads(out)["proposal"]
    assert proposal["threshold"] == 0.05 and proposal["low_confidence"] == []
    # Above every confidence: all five to click.
    code, out, _ = _run(
        capsys, "--model", sim_policy_dir, "--propose", "--cloud", scene_files[0],
        "--confidence-threshold", 1,
    )  # fmt: skip
    assert code == EXIT_OOD
    assert json.loads(out)["proposal"]["low_confidence"] == list(LANDMARK_NAMES)


def test_no_labels_is_refused_even_when_accepting(capsys, scene_files, sim_policy_dir):
    code, out, err = _run(
        capsys, "--model", sim_policy_dir, "--propose", "--cloud", scene_files["unlabelled"],
        "--accept-low-confidence",
    )  # fmt: skip
    assert code == EXIT_OOD
    result = json.loads(out)
    assert result["refused"] is True and result["proposal"]["labels_from"] == "none"
    assert result["reason"] == "no position proposed for " + ", ".join(LANDMARK_NAMES)
    assert "no segmentation of the scene" in err


def test_bad_scene_inputs_are_named(capsys, scene_files, sim_policy_dir, tmp_path):
    model = sim_policy_dir
    code, _, err = _run(
        capsys, "--model", model, "--propose", "--scene", scene_files["h5"], "--demo", 3
    )
    assert code == EXIT_FAILURE
    assert f"--demo 3: {scene_files['h5']} holds 3 demonstrations (indices 0..2)" in err
    not_npz = tmp_path / "scene.npz"
    not_npz.write_text("not an archive")
    code, _, err = _run(capsys, "--model", model, "--propose", "--cloud", not_npz)
    assert code == EXIT_FAILURE
    assert f"--cloud {not_npz}: not a readable .npz file" in err
    npz = scene_files[0]  # not a dataset
    code, _, err = _run(capsys, "--model", model, "--propose", "--scene", npz, "--demo", 0)
    assert code == EXIT_FAILURE and f"--scene {npz}: not a readable HDF5 file" in err
    code, _, err = _run(capsys, "--model", model, "--propose", "--cloud", tmp_path / "none.npz")
    assert code == EXIT_FAILURE and "--cloud" in err and "none.npz" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--propose", "--scene", "s.h5"], "argument --scene: needs --demo I"),
        (["--propose", "--cloud", "s.npz", "--demo", "0"], "argument --demo: only with --scene"),
        (["--landmarks", "l.json", "--scene", "s.h5"], "argument --scene: only with --propose"),
        (["--scene", "s.h5", "--demo", "0"], "one of the arguments --landmarks --propose"),
        (["--landmarks", "l.json", "--cloud", "s.npz"], "argument --cloud: only with --propose"),
        (
            ["--landmarks", "l.json", "--accept-low-confidence"],
            "argument --accept-low-confidence: only with --propose",
        ),
        (
            ["--landmarks", "l.json", "--confidence-threshold", "0.3"],
            "argument --confidence-threshold: only with --propose",
        ),
        (["--propose"], "argument --propose: give the scene as --scene FILE.h5 --demo I, or"),
        (
            ["--propose", "--scene", "s.h5", "--demo", "0", "--cloud", "s.npz"],
            "argument --propose: give the scene as",
        ),
        (["--propose", "--landmarks", "l.json"], "not allowed with argument"),
        (
            ["--propose", "--cloud", "s.npz", "--confidence-threshold", "1.5"],
            "argument --confidence-threshold: expected a number from 0.0 to 1.0, got 1.5",
        ),
        (
            ["--propose", "--cloud", "s.npz", "--confidence-threshold", "nan"],
            "argument --confidence-threshold: expected a number from 0.0 to 1.0, got nan",
        ),
        (
            ["--propose", "--cloud", "s.npz", "--confidence-threshold", "high"],
            "argument --confidence-threshold: expected a number, got 'high'",
        ),
        (["--propose", "--scene", "s.h5", "--demo", "-1"], "argument --demo: expected a number"),
    ],
)
def test_option_misuse(capsys, tmp_path, argv, message):
    """Checked before anything is read (the model here does not exist)."""
    with pytest.raises(SystemExit) as info:
        main(["predict", "--model", str(tmp_path / "no-model"), *argv])
    assert info.value.code == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("dkmp predict: error: ") and message in err, err
    assert "(see dkmp predict --help)" in err
