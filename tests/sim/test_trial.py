"""Simulated surgeries with the robotic assistance: the tension measurement at the next
dissection point on a real scene, a short surgery through ``dkmp trial`` whose report has
every part, and one with the landmarks proposed (the surgeon clicks only the uncertain ones)."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest

import dkmp.sim  # noqa: F401

pytest.importorskip("mujoco")

from dkmp.assist.rating import PARTS, tension_along_line, tension_at  # noqa: E402
from dkmp.cli.main import main  # noqa: E402
from dkmp.model.policy import DKMPPolicy  # noqa: E402
from dkmp.sim.scene import SceneSpec, build_scene  # noqa: E402


@pytest.fixture(scope="module")
def small_model(phantom, fast_config, tmp_path_factory):
    """DKMP trained on the sim tests' 12 phantom demonstrations (seconds)."""
    policy = DKMPPolicy(fast_config).fit(phantom.subset("train"), phantom.subset("val"))
    path = tmp_path_factory.mktemp("trial") / "model"
    policy.save(path)
    return path


def test_tension_reaches_the_side_the_retraction_pulls_towards():
    scene = build_scene(SceneSpec("phantom", "phantom-1", progress=0.3, grasp_u=0.0))
    try:
        arc, rest = tension_along_line(scene)
        assert arc[0] == 0.0 and arc[-1] == pytest.approx(1.0)
        assert rest.max() < 0.05  # at rest the connective tissue carries little
        forces = np.linalg.norm(scene.attachment_forces(), axis=1)
        assert np.all(forces[~scene.attachment.attached()] == 0.0)
        start = scene.snapshot()
        grasp = scene.grasper_position()
        ends = {}
        for sign in (1.0, -1.0):
            scene.restore(start)
            scene.move_grasper(grasp + np.array([sign * 0.02, 0.02, 0.02]), 1.2)
            ends[sign] = (tension_at(scene, 0.05), tension_at(scene, 0.95))
        # A pull to the right (+x) tensions the left end of the line, and vice versa.
        assert ends[1.0][0] > 2.0 * ends[1.0][1]
        assert ends[-1.0][1] > 2.0 * ends[-1.0][0]
        assert min(ends[1.0][0], ends[-1.0][1]) > 0.1
    finally:
        scene.close()


def _short_trial_args(model, out, *extra: str) -> list[str]:
    """``dkmp trial`` for one short phantom surgery (two retractions) into ``out``."""
    return [
        "trial",
        "--model",
        str(model),
        "--scenario",
        "phantom",
        "--surgeries",
        "1",
        "--max-retractions",
        "2",
        "--workers",
        "1",
        "--allow-ood",  # twelve demonstrations make a narrow envelope
        *extra,
        "--quiet",
        "--out",
        str(out),
    ]


def test_short_surgery_report_has_every_part(small_model, tmp_path):
    out = tmp_path / "trial"
    args = _short_trial_args(small_model, out)
    assert main(args) == 0
    report = (out / "report.md").read_text()
    for heading in (
        "## Results beside the paper's",
        "## Prediction time",
        "## How the retractions ended",
        "## The rating",
        "## Surgeries",
        "## Figures",
        "## Every retraction",
    ):
        assert heading in report
    assert "35 (6 / 17 / 12), 32, 91 %" in report  # the paper's phantom surgeries beside ours
    for name in ("fig5-phantom.png", "timeline-phantom.png"):
        assert (out / "figures" / name).stat().st_size > 10_000
    trial = json.loads((out / "trial.json").read_text())
    summary = trial["summary"]["phantom"]
    assert summary["surgeries"] == 1
    retractions = trial["surgeries"]["phantom"][0]["retractions"]
    assert summary["retractions"] == len(retractions) == 2
    lo, hi = summary["wilson_95"]
    assert 0.0 <= lo <= (summary["successful"] / 2) <= hi <= 1.0
    for r in retractions:
        assert set(r["rating"]["parts"]) == set(PARTS)
        assert r["cuts"] and r["cuts"][0]["cut_vertices"]
        assert r["predict_ms"] > 0
        assert len(r["executed_scene"]) > 2
        outcome = json.loads(gzip.decompress((out / r["outcome_file"]).read_bytes()))
        assert outcome["format"] == "dkmp-outcome"
        assert outcome["stop_reason"] == r["stop_reason"]
        assert len(outcome["forces"]) > len(r["executed_scene"])
    assert sum(summary["stop_reasons"].values()) == 2
    # The dissection advanced in one continuous simulation.
    progress = [r["progress_after"] for r in retractions]
    assert 0 < progress[0] < progress[1]
    # An existing report is not replaced without --force, and is with it: the same surgery.
    assert main(args) == 1
    assert main([*args, "--force"]) == 0
    again = json.loads((out / "trial.json").read_text())["summary"]["phantom"]
    timed = ("predict_ms", "wall_seconds")
    assert {k: v for k, v in again.items() if k not in timed} == {
        k: v for k, v in summary.items() if k not in timed
    }


def _fake_proposal(confidences: dict[str, float], positions: np.ndarray):
    from dkmp.landmarks import LANDMARK_NAMES
    from dkmp.perception.proposal import LandmarkProposal, Proposal

    return Proposal(
        tuple(
            LandmarkProposal(n, positions[k], confidences.get(n, 0.9), "test", "tip")
            for k, n in enumerate(LANDMARK_NAMES)
        )
    )


def test_the_confident_proposals_replace_the_clicks_and_an_invalid_set_is_clicked(phantom):
    from dkmp.assist.trial import combine_landmarks

    demo = phantom.demos[0]
    exact, clicked = demo.landmarks_exact, demo.landmarks
    used, proposed = combine_landmarks(_fake_proposal({"next": 0.3}, exact), clicked)
    assert proposed == ["start", "left", "right", "grasp"]
    # Rows copied from the one or the other: exactly.
    np.testing.assert_array_equal(used[3], clicked[3])
    np.testing.assert_array_equal(used[[0, 1, 2, 4]], exact[[0, 1, 2, 4]])
    # Both ends of the line proposed on one point: the GUI would refuse it; the surgeon clicks.
    bad = exact.copy()
    bad[2] = bad[1]
    used, proposed = combine_landmarks(_fake_proposal({}, bad), clicked)
    assert proposed == []
    np.testing.assert_array_equal(used, clicked)


def test_short_surgery_with_proposed_landmarks_counts_the_clicks(small_model, tmp_path):
    out = tmp_path / "trial"
    args = _short_trial_args(small_model, out, "--landmarks", "proposed")
    assert main(args) == 0
    trial = json.loads((out / "trial.json").read_text())
    assert trial["config"]["landmarks"] == "proposed"
    assert trial["config"]["confidence_threshold"] == 0.5
    retractions = trial["surgeries"]["phantom"][0]["retractions"]
    assert len(retractions) == 2
    for r in retractions:
        proposal = r["proposal"]
        low = proposal["low_confidence"]
        assert r["click_rounds"] == 1  # --allow-ood: the first round is executed
        assert r["clicks"] == r["clicks_first_round"] == len(low)
        assert r["clicks"] == 5 - len(r["landmarks_proposed"])
        assert set(r["landmarks_proposed"]) == set(proposal["landmarks"]) - set(low)
        for name in r["landmarks_proposed"]:
            assert r["landmarks_error_mm"][name] < 5.0, (name, r["landmarks_error_mm"])
        assert r["rating"]["parts"] and r["stop_reason"]
    # The first retraction's confirmed start is carried over to the second.
    first, second = retractions
    assert second["proposal"]["landmarks"]["start"]["source"] == "known"
    assert second["landmarks_used"][0] == first["landmarks_used"][0]
    summary = trial["summary"]["phantom"]
    clicks = [r["clicks"] for r in retractions]
    assert summary["clicks_mean"] == np.mean(clicks) and summary["clicks_total"] == sum(clicks)
    assert summary["clicks_first_round_mean"] == np.mean(clicks)
    assert summary["clicks_first_round_histogram"][clicks[0]] >= 1
    assert summary["proposed_fraction"]["start"] >= 0.5
    report = (out / "report.md").read_text()
    assert "## Proposed landmarks" in report and "clicks per retraction" in report
    # The threshold belongs to the proposed landmarks only.
    assert (
        main(
            [
                *args[:-2],
                "--landmarks",
                "clicked",
                "--confidence-threshold",
                "0.7",
                "--out",
                str(tmp_path / "other"),
            ]
        )
        == 1
    )


def test_a_broken_penetration_measurement_is_an_error_not_a_pass(small_model, monkeypatch):
    from dkmp.assist.trial import SurgeonConfig, TrialConfig, run_surgery
    from dkmp.sim.scene import Scene

    real = Scene.penetration
    calls = {"n": 0}

    def flaky(self):
        calls["n"] += 1
        if calls["n"] > 5:  # the measurement breaks during the first retraction
            raise ValueError("contact buffer overflow")
        return real(self)

    monkeypatch.setattr(Scene, "penetration", flaky)
    config = TrialConfig(surgeon=SurgeonConfig(max_retractions=1), allow_ood=True)
    result = run_surgery(DKMPPolicy.load(small_model), "phantom", 0, config)
    assert result["retractions"] == []
    assert "penetration measurement failed" in result["error"]
    assert "contact buffer overflow" in result["error"]
