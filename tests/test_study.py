"""A reduced `dkmp study` end to end, and its pieces."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest

from dkmp.data.synthetic import toy_dataset
from dkmp.experiments.study import StudyConfig, balanced_subset, reduced, run_study, t_interval


def test_balanced_subset_and_interval():
    demos = toy_dataset("phantom", 60, seed=0).subset("train")
    sub = balanced_subset(demos, 10, np.random.default_rng(0))
    counts = Counter(d.next_class for d in sub)
    assert len(sub) == 10 and max(counts.values()) - min(counts.values()) <= 1
    assert balanced_subset(demos, 10, np.random.default_rng(0)) == sub  # seeded
    assert balanced_subset(demos, 1000, np.random.default_rng(0)) == list(demos)
    mean, half = t_interval([1.0, 2.0, 3.0])
    # t(0.975, 2) = 4.303 as tabulated (to 4 digits: rel=1e-3 is the table's, not rounding).
    assert mean == 2.0 and half == pytest.approx(4.303 * 1.0 / np.sqrt(3), rel=1e-3)


def test_reduced_study_has_every_part(tmp_path):
    datasets = {s: toy_dataset(s, 60, seed=1) for s in ("phantom", "ex-vivo")}
    summary = run_study(
        reduced(StudyConfig()),
        tmp_path / "study",
        datasets,
        log=lambda m: None,
        data_note="Toy data.",
    )
    out = tmp_path / "study"
    assert {p.name for p in out.iterdir()} >= {
        "report.md",
        "study.json",
        "learning-curves.png",
        "few-shot.png",
    }
    report = (out / "report.md").read_text()
    for part in ("Learning curves", "Few-shot transfer", "Calibration of the endpoint region"):
        assert part in report
    methods = {e["method"] for e in summary["learning_curves"]}
    assert methods == {"DKMP", "DeepMP", "nearest-neighbour", "ridge", "ProMP mean"}
    for e in summary["learning_curves"]:
        assert np.isfinite(e["endpoint_mm"]) and 0 <= e["success_rate"] <= 1
    variants = {(e["variant"], e["k"]) for e in summary["few_shot"]}
    assert variants == {("phantom only", 0), ("phantom, fine-tuned", 6), ("ex vivo only", 6)}
    assert {(e["trained_on"], e["evaluated_on"]) for e in summary["coverage"]} == {
        ("phantom", "phantom"),
        ("phantom", "ex-vivo"),
        ("ex-vivo", "ex-vivo"),
    }
    assert json.loads((out / "study.json").read_text())["format"] == "dkmp-study"


def test_study_command_on_given_datasets(tmp_path, capsys):
    from dkmp.cli.main import main
    from dkmp.data import write_dataset

    paths = {}
    for scenario in ("phantom", "ex-vivo"):
        paths[scenario] = tmp_path / f"{scenario}.h5"
        write_dataset(paths[scenario], toy_dataset(scenario, 60, seed=2))
    out = tmp_path / "study"
    argv = ["study", "--phantom", str(paths["phantom"]), "--ex-vivo", str(paths["ex-vivo"])]
    argv += ["--reduced", "--methods", "DKMP", "ridge", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    assert "study written to" in capsys.readouterr().out
    summary = json.loads((out / "study.json").read_text())
    assert {e["method"] for e in summary["learning_curves"]} == {"DKMP", "ridge"}
    assert str(paths["phantom"]) in summary["data"]
    assert main(argv) == 1  # kept without --force
    assert "--force" in capsys.readouterr().err


def test_summarize_orders_training_sizes_by_value():
    from dkmp.experiments.study import summarize

    rows = [
        {"method": m, "n_train": n, "endpoint_mm": float(n), "success_rate": 1.0}
        for m in ("dkmp", "deepmp")
        for n in (100, 5, 20, 5)
    ]
    out = summarize(rows, ("method", "n_train"))
    assert [(e["method"], e["n_train"]) for e in out] == [
        ("deepmp", 5),
        ("deepmp", 20),
        ("deepmp", 100),
        ("dkmp", 5),
        ("dkmp", 20),
        ("dkmp", 100),
    ]
    assert out[0]["n_seeds"] == 2 and out[0]["endpoint_mm"] == 5.0
