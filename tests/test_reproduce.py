"""A reduced reproduction end to end, and the parts of an honest evaluation: data built once,
salted seeds, confidence intervals, the oracle, DKMP on exact landmarks, DeepMP's crop from the
training images only."""

import json
import math
import re

import numpy as np
import pytest

from dkmp.data import DemonstrationSet
from dkmp.data.synthetic import toy_dataset
from dkmp.experiments.baselines import DeepMPConfig
from dkmp.experiments.baselines.deepmp import crop_from_training
from dkmp.experiments.reproduce import (
    EXACT_ROW,
    METHODS,
    SETTINGS,
    ReproduceConfig,
    endpoint_correlation,
    render_report,
    repetition_seeds,
    repetition_splits,
    run_reproduction,
)
from dkmp.model.endpoint import TrainingConfig
from dkmp.model.metrics import t_interval
from dkmp.model.policy import DKMPConfig

GREEN = (90, 140, 60)  # the toy image's gallbladder
GALLBLADDER_ID = 3


def noisy_toy(calls):
    """Salted toy data whose ``landmarks`` are clicked (2 mm noise) and ``landmarks_exact``
    the drawn ones, with a segmentation of the gallbladder (what DeepMP's crop is chosen from).
    Every call is recorded in ``calls``."""

    def source(scenario, n, seed):
        calls.append((scenario, n, seed))
        ds = toy_dataset(scenario, n, seed, salted=True)
        rng = np.random.default_rng([seed, len(scenario)])
        for d in ds.demos:
            d.landmarks_exact = d.landmarks.copy()
            d.landmarks = d.landmarks + rng.normal(0.0, 0.002, (5, 3))
            d.segmentation = np.where((d.image == GREEN).all(axis=2), GALLBLADDER_ID, 0).astype(
                np.int32
            )
        ds.metadata["roi_object_ids"] = [GALLBLADDER_ID]
        return ds

    return source


FAST = dict(
    n_demos={"phantom": 18, "ex-vivo": 24},
    dkmp=DKMPConfig(training=TrainingConfig(max_epochs=15, progress=False)),
    deepmp=DeepMPConfig(image_size=32, autoencoder_epochs=2, head_epochs=3, progress=False),
    progress=False,
)


@pytest.fixture(scope="module")
def reproduction(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "run"
    calls = []
    config = ReproduceConfig(seeds=3, deepmp_seeds=2, seed=4, **FAST)
    summary = run_reproduction(
        config, out, source=noisy_toy(calls), log=lambda s: None, source_name="toy"
    )
    return out, summary, calls, config


def test_every_cell_and_plot(reproduction):
    out, summary, _, _ = reproduction
    assert {p.name for p in out.iterdir()} >= {"report.md", "metrics.json", "table.csv", "data"}
    assert {p.name for p in (out / "data").iterdir()} == {"phantom.h5", "ex-vivo.h5"}
    for evaluated_on, trained_on in SETTINGS:
        png = out / f"fig4-{evaluated_on}-from-{trained_on}.png"
        assert png.read_bytes()[:4] == b"\x89PNG"
    assert summary["attribution"] is not None
    assert (out / "attribution.png").read_bytes()[:4] == b"\x89PNG"
    assert "![attribution](attribution.png)" in (out / "report.md").read_text()
    # Every method and the exact-landmark row in every setting.
    assert len(summary["results"]) == len(SETTINGS) * (len(METHODS) + 1)
    for e in summary["results"]:
        assert e["n_seeds"] == (2 if e["method"] == "DeepMP" else 3)
        assert e["seeds"] == ([4, 5] if e["method"] == "DeepMP" else [4, 5, 6])
        assert len(e["per_seed"]) == e["n_seeds"]
        for key in (
            "endpoint_mm",
            "endpoint_std_mm",
            "trajectory_mm",
            "trajectory_std_mm",
            "success_rate",
            "latency_ms",
            "endpoint_mm_ci95",
            "trajectory_mm_ci95",
            "success_rate_ci95",
        ):
            assert math.isfinite(e[key]), (e["method"], key)
        assert e["endpoint_mm"] > 0 and e["latency_ms"] > 0
    assert json.loads((out / "metrics.json").read_text()) == json.loads(json.dumps(summary))
    report = (out / "report.md").read_text()
    assert report == render_report(summary)
    assert not re.search(r"\bnan\b|\binf\b|\bnone\b ±", report.lower())
    for evaluated_on, trained_on in SETTINGS:
        for row in ("DKMP", EXACT_ROW, "oracle"):
            assert f"| {evaluated_on} | {trained_on} | {row} |" in report
    assert "17.7 ± 11.8 / 12.0 ± 6.3" in report  # the paper's numbers beside ours
    assert "95 % confidence interval" in report and "Student's t" in report
    assert "2 of the 3 repetitions" in report  # DeepMP's fewer seeds, said
    assert "Where we agree" in report and "## The oracle" in report
    assert "calibrated endpoint region" in report and "> The retraction goes" in report
    assert "Analytic toy data" in report and "MuJoCo" not in report.split("## Table I")[0]
    csv_rows = (out / "table.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + len(summary["results"])
    first = summary["results"][0]
    assert csv_rows[1].split(",")[4] == f"{first['endpoint_mm']:.4f}"  # the mean over seeds


def test_data_built_once_and_seeds_salted(reproduction):
    _, summary, calls, config = reproduction
    # One call per scenario, at the data seed, whatever the number of repetitions.
    assert calls == [("phantom", 18, 4), ("ex-vivo", 24, 4)]
    reps = summary["repetitions"]
    assert [r["seed"] for r in reps] == [4, 5, 6]
    drawn = [v for r in reps for s in r["split_and_training_seeds"].values() for v in s.values()]
    assert len(set(drawn)) == len(drawn)  # every split and training seed differs
    for r in reps:
        for scenario, seeds in r["split_and_training_seeds"].items():
            assert (seeds["split"], seeds["training"]) == repetition_seeds(r["seed"], scenario)
    # The test splits really change from one repetition to the next.
    datasets = {s: noisy_toy([])(s, n, 4) for s, n in config.n_demos.items()}
    tests = [
        tuple(repetition_splits(datasets, r["seed"])[0]["ex-vivo"].splits["test"]) for r in reps
    ]
    assert len(set(tests)) == 3


def test_interval_is_the_t_interval_of_the_seeds(reproduction):
    _, summary, _, _ = reproduction
    for e in summary["results"]:
        values = [m["endpoint_mm"] for m in e["per_seed"]]
        mean, half = t_interval(values)
        # The same function of the same numbers: the same results.
        assert e["endpoint_mm"] == mean
        assert e["endpoint_mm_ci95"] == half


def test_t_interval_by_hand():
    mean, half = t_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    # s = sqrt(2.5), t(0.975, 4) = 2.7764451 (8 digits: the default rel=1e-6 is the table's)
    assert mean == 3.0 and half == pytest.approx(2.7764451 * math.sqrt(2.5) / math.sqrt(5))
    # s = sqrt(2), t(0.95, 1) = 6.3137515: half-width 6.3137515 * sqrt(2) / sqrt(2)
    assert t_interval([1.0, 3.0], level=0.9)[1] == pytest.approx(6.3137515)
    assert math.isnan(t_interval([7.0])[1])
    for bad, match in (([], "values"), ([1.0, float("nan")], "values"), ([1.0, 2.0], "level")):
        with pytest.raises(ValueError, match=match):
            t_interval(bad, level=1.5 if match == "level" else 0.95)


def test_exact_landmarks_row_feeds_dkmp_the_exact_landmarks(reproduction):
    _, summary, _, _ = reproduction
    for evaluated_on, trained_on in SETTINGS:
        found = {
            e["method"]: e
            for e in summary["results"]
            if (e["evaluated_on"], e["trained_on"]) == (evaluated_on, trained_on)
        }
        # Same test cases, a different input: the numbers differ.
        assert found[EXACT_ROW]["n_test"] == found["DKMP"]["n_test"]
        assert found[EXACT_ROW]["per_seed"] != found["DKMP"]["per_seed"]
    clicks = summary["clicked_landmarks"]
    assert 2.0 < clicks["phantom"] < 4.5  # 2 mm per axis: about 3.2 mm on average


def test_deepmp_crop_recorded_is_from_each_training_split(reproduction):
    _, summary, _, config = reproduction
    datasets = {s: noisy_toy([])(s, n, 4) for s, n in config.n_demos.items()}
    for rep in summary["repetitions"][:2]:
        splits, _ = repetition_splits(datasets, rep["seed"])
        for scenario, crop in rep["deepmp_crop"].items():
            expected = crop_from_training(splits[scenario].subset("train"), [GALLBLADDER_ID])
            assert crop == {"crop": list(expected), "chosen_from": "training segmentations"}
    assert summary["repetitions"][2]["deepmp_crop"] == {}  # DeepMP ran in two repetitions


def test_deepmp_crop_ignores_the_test_images():
    from dkmp.experiments.methods import deepmp_crop

    ds = noisy_toy([])("phantom", 18, 0)
    train, test = ds.subset("train"), ds.subset("test")
    crop, how = deepmp_crop(train, ds.metadata)
    assert how == "training segmentations"
    for d in test:  # the test scenes' gallbladders in the top-left corner, far from the rest
        d.segmentation = np.zeros_like(d.segmentation)
        d.segmentation[:6, :6] = GALLBLADDER_ID
    assert deepmp_crop(train, ds.metadata) == (crop, how)
    everything = crop_from_training(ds.demos, [GALLBLADDER_ID])
    assert everything != crop and everything[0] == 0 and everything[1] == 0
    # Simulated data name their objects by generator; without segmentations: the fixed ROI.
    meta = {"generator": "dkmp.sim", "image_roi": [1, 2, 30, 30]}
    for d in train:
        d.segmentation = None
    assert deepmp_crop(train, meta) == ((1, 2, 30, 30), "dataset image_roi")
    assert deepmp_crop(train, {}) == (None, "whole image")
    with pytest.raises(ValueError, match="roi_object_ids"):
        deepmp_crop(train, {"roi_object_ids": ["gallbladder"]})


def test_matched_index_correlation_of_salted_datasets():
    a = toy_dataset("phantom", 900, 0, salted=True).demos
    b = toy_dataset("ex-vivo", 900, 0, salted=True).demos
    corr = endpoint_correlation(a, b)
    assert abs(corr["r"]) < 0.1 and corr["n"] == 900
    assert corr["chance"] == pytest.approx(1.96 / 30)
    # Unsalted, the two scenarios of one seed are twins at matched indices.
    a0 = toy_dataset("phantom", 90, 0).demos
    b0 = toy_dataset("ex-vivo", 90, 0).demos
    assert endpoint_correlation(a0, b0)["r"] > 0.9
    assert endpoint_correlation(a, a)["r"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="at least 3"):
        endpoint_correlation(a[:2], b)


def test_simulator_plans_are_salted_with_the_scenario():
    pytest.importorskip("mujoco")
    from dkmp.sim.generate import plan_dataset

    def draws(scenario):
        steps = [s for p in plan_dataset(scenario, 2520, 0) for s in p.steps]
        lateral = [{"left": 1.0, "middle": 0.0, "right": -1.0}[s.next_class] for s in steps]
        return np.array(
            [[x.grasp_u, x.s_in_class, x.grasp_fraction, c] for x, c in zip(steps, lateral)]
        )

    a, b = draws("phantom"), draws("ex-vivo")
    r = [np.corrcoef(a[:, k], b[:, k])[0, 1] for k in range(a.shape[1])]
    assert max(map(abs, r)) < 0.1, r


def test_workers_give_the_same_numbers(tmp_path):
    def one(workers):
        config = ReproduceConfig(
            seeds=2, workers=workers, methods=("DKMP", "ridge", "oracle"), **FAST
        )
        summary = run_reproduction(
            config, tmp_path / f"w{workers}", source=noisy_toy([]), log=lambda s: None
        )
        return [{k: e[k] for k in ("method", "per_seed")} for e in summary["results"]]

    assert one(1) == one(2)


def test_verdict_uses_two_standard_errors():
    from dkmp.experiments.reproduce.report import _verdict

    assert _verdict(10.0, 5.0, 11.0, 5.0, 36) == "comparable"  # 2 SE = 2.36 mm
    assert _verdict(10.0, 5.0, 14.0, 5.0, 36) == "DKMP better"
    assert _verdict(14.0, 5.0, 10.0, 5.0, 36) == "DeepMP better"
    assert _verdict(44.7, 33.6, 58.4, 23.6, 36).endswith("(borderline)")


def test_config_refuses_bad_values():
    for bad, match in (
        ({"seeds": 0}, "seeds"),
        ({"deepmp_seeds": 0}, "deepmp_seeds"),
        ({"workers": 0}, "workers"),
        ({"methods": ("DKMP", "nope")}, "methods"),
        ({"confidence": 1.0}, "confidence"),
    ):
        with pytest.raises(ValueError, match=match):
            ReproduceConfig(**bad)


def test_cli_defaults_are_the_config_defaults():
    from dkmp.cli.main import build_parser

    args = build_parser().parse_args(["reproduce"])
    config = ReproduceConfig()
    assert (args.seeds, args.deepmp_seeds) == (config.seeds, config.deepmp_seeds) == (5, 2)


def test_refuses_existing_output(reproduction):
    out, *_ = reproduction
    with pytest.raises(Exception, match="force=True"):
        run_reproduction(ReproduceConfig(), out, source=toy_dataset)


def test_source_of_the_wrong_size_is_named(tmp_path):
    def short(scenario, n, seed):
        return toy_dataset(scenario, 18 if scenario == "phantom" else 12, seed)

    config = ReproduceConfig(seeds=1, methods=("ridge",), **FAST)
    with pytest.raises(ValueError, match="source: expected a DemonstrationSet of 24 ex-vivo"):
        run_reproduction(config, tmp_path / "r", source=short, log=lambda s: None)
    assert isinstance(toy_dataset("phantom", 9, 0), DemonstrationSet)
