"""Running a reproduction: the datasets built once, the repetitions, the methods, the summary.

The phantom and ex vivo datasets are built **once** (by default with the simulator; the data
seed is ``ReproduceConfig.seed``).  Then, for each of ``seeds`` repetitions, both datasets are
split anew as the paper splits them, DKMP, DeepMP, the reference baselines and the oracle are
trained on each scenario, and phantom → phantom, phantom → ex vivo and ex vivo → ex vivo are
evaluated on that repetition's test splits.  Repetition ``k`` (named by the seed ``seed + k``)
draws its split seed and its training seed from ``numpy.random.SeedSequence([seed + k,
salt(scenario)])``, so the two scenarios never share a stream.

:func:`run_reproduction` writes the summary (``metrics.json``, ``table.csv``), the datasets, the
Fig.-4 plots and the report of :mod:`dkmp.experiments.reproduce.report`.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dkmp._io import atomic_directory
from dkmp.data import Demonstration, DemonstrationSet, write_dataset
from dkmp.errors import InputError
from dkmp.experiments.methods import (
    ORACLE,
    Method,
    deepmp_crop,
    default_deepmp_config,
    make_method,
)
from dkmp.experiments.plots import TableRow, csv_table, plot_attribution, plot_top_view
from dkmp.experiments.reproduce.config import (
    EXACT_ROW,
    PAPER_SUCCESS,
    PAPER_TABLE,
    SCENARIOS,
    SETTINGS,
    DatasetSource,
    ReproduceConfig,
)
from dkmp.experiments.reproduce.report import render_report
from dkmp.model.metrics import METRIC_COLUMNS, Metrics, evaluate_trajectories, t_interval


def scenario_salt(scenario: str) -> int:
    """A fixed number from the scenario's name, part of every seed a repetition draws.

    The text hashed is a fixed string, not ``__name__``: the seeds, and so the splits and the
    results, stay the same wherever the code lives."""
    return zlib.crc32(f"dkmp.experiments.reproduce/{scenario}".encode())


def repetition_seeds(seed: int, scenario: str) -> tuple[int, int]:
    """The split seed and the training seed of repetition ``seed`` on ``scenario``.

    Both from ``numpy.random.SeedSequence([seed, scenario_salt(scenario)])``: different for
    the two scenarios, different from one repetition to the next, and in 0..2³²−1.

    Returns
    -------
    split_seed, training_seed : int
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InputError(f"seed: expected an integer >= 0, got {seed!r}")
    split_seed, training_seed = np.random.SeedSequence(
        [int(seed), scenario_salt(scenario)]
    ).generate_state(2)
    return int(split_seed), int(training_seed)


def endpoint_correlation(
    a: Sequence[Demonstration], b: Sequence[Demonstration]
) -> dict[str, float | int]:
    """Correlation of the endpoints of two datasets at matched indices (``a[i]`` with ``b[i]``).

    Twins across the scenarios (the same random draws behind demonstration ``i`` of both, as
    when two datasets come from one unsalted seed) show as a high correlation; independent
    datasets give about ``N(0, 1/√n)``.

    Parameters
    ----------
    a, b : sequence of Demonstration
        The first ``n = min(len(a), len(b))`` (at least 3) of each are compared.

    Returns
    -------
    dict
        ``r``: Pearson correlation of the centred endpoint vectors pooled over the three axes
        (``Σ_i ⟨a_i − ā, b_i − b̄⟩ / √(Σ|a_i − ā|² Σ|b_i − b̄|²)``), ``r_x, r_y, r_z``: per
        axis, ``n``, and ``chance``: ``1.96/√n``, the 95 % band of an independent pair.
    """
    n = min(len(a), len(b))
    if n < 3:
        raise InputError(
            f"a, b: expected at least 3 demonstrations each, got {len(a)} and {len(b)}"
        )
    ea = np.stack([np.asarray(d.positions, float)[-1] for d in a[:n]])
    eb = np.stack([np.asarray(d.positions, float)[-1] for d in b[:n]])
    ca, cb = ea - ea.mean(axis=0), eb - eb.mean(axis=0)

    def corr(x: np.ndarray, y: np.ndarray) -> float:
        den = math.sqrt(float((x * x).sum()) * float((y * y).sum()))
        return float((x * y).sum() / den) if den > 0 else 0.0

    out: dict[str, float | int] = {"r": corr(ca, cb)}
    for k, axis in enumerate("xyz"):
        out[f"r_{axis}"] = corr(ca[:, k], cb[:, k])
    out["n"] = n
    out["chance"] = 1.96 / math.sqrt(n)
    return out


def with_exact_landmarks(demos: Sequence[Demonstration]) -> list[Demonstration] | None:
    """Copies of ``demos`` whose ``landmarks`` are the exact ones (None if any lacks them)."""
    if not demos or any(d.landmarks_exact is None for d in demos):
        return None
    return [replace(d, landmarks=d.landmarks_exact) for d in demos]


def simulated_source(n_workers: int = 2, progress: bool = True) -> DatasetSource:
    """Datasets from the MuJoCo simulator (:func:`dkmp.sim.generate_dataset`)."""

    def source(scenario: str, n_demos: int, seed: int) -> DemonstrationSet:
        from dkmp.sim import generate_dataset

        return generate_dataset(scenario, n_demos, seed, n_workers=n_workers, progress=progress)

    return source


def _make_method(
    name: str,
    config: ReproduceConfig,
    seed: int,
    metadata: dict[str, Any],
    train: Sequence[Demonstration],
) -> tuple[Method, dict[str, Any] | None]:
    """A fresh method and, for DeepMP, the crop it got and how it was chosen."""
    crop, info = None, None
    if name == "DeepMP":
        crop, how = deepmp_crop(train, metadata)
        info = {"crop": None if crop is None else list(crop), "chosen_from": how}
    method = make_method(
        name, seed, dkmp=config.dkmp, deepmp=config.deepmp, crop=crop, progress=config.progress
    )
    return method, info


def _latency_ms(method: Method, demos: Sequence[Demonstration], n_steps: int) -> float:
    """Median wall time of one prediction (one scene at a time), milliseconds."""
    cases = list(demos[: min(len(demos), 20)])
    method.predict_trajectories(cases[:1], n_steps)  # warm up
    times = []
    for d in cases:
        t0 = time.perf_counter()
        method.predict_trajectories([d], n_steps)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


@dataclass
class _Run:
    """Results of one repetition (or of one of its jobs: the methods trained on one scenario).

    Small and plain (no demonstrations), so a worker process can send it back.
    """

    seed: int
    metrics: dict[tuple[str, str, str], Metrics] = field(default_factory=dict)
    latency_ms: dict[tuple[str, str], float] = field(default_factory=dict)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    #: DKMP's predictions on the test split, (N, n_steps, 3), by (evaluated on, trained on).
    predictions: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    seeds: dict[str, dict[str, int]] = field(default_factory=dict)
    coverage: dict[tuple[str, str], dict[str, float]] = field(default_factory=dict)
    deepmp_crop: dict[str, dict[str, Any]] = field(default_factory=dict)
    oracle: dict[str, dict[str, Any]] = field(default_factory=dict)
    attribution: dict[str, Any] | None = None

    def merge(self, other: _Run) -> None:
        """Add the results of another job of the same repetition."""
        for name in (
            "metrics",
            "latency_ms",
            "stage_seconds",
            "predictions",
            "seeds",
            "coverage",
            "deepmp_crop",
            "oracle",
        ):
            getattr(self, name).update(getattr(other, name))
        self.attribution = self.attribution or other.attribution


def _build_datasets(
    config: ReproduceConfig, source: DatasetSource, data_dir: Path, log
) -> tuple[dict[str, DemonstrationSet], dict[str, float]]:
    """Each scenario's dataset, built once and written to ``data_dir/<scenario>.h5``."""
    datasets: dict[str, DemonstrationSet] = {}
    seconds: dict[str, float] = {}
    for scenario in SCENARIOS:
        t0 = time.perf_counter()
        ds = source(scenario, config.n_demos[scenario], config.seed)
        if not isinstance(ds, DemonstrationSet) or len(ds) != config.n_demos[scenario]:
            size = len(ds) if isinstance(ds, DemonstrationSet) else "?"
            raise InputError(
                f"source: expected a DemonstrationSet of {config.n_demos[scenario]} {scenario} "
                f"demonstrations, got {type(ds).__name__} of {size}"
            )
        datasets[scenario] = ds
        seconds[f"data {scenario}"] = time.perf_counter() - t0
        log(f"{scenario}: {len(ds)} demonstrations ({seconds[f'data {scenario}']:.1f} s)")
        t0 = time.perf_counter()
        write_dataset(data_dir / f"{scenario}.h5", ds, force=True)
        seconds[f"write {scenario} data"] = time.perf_counter() - t0
    return datasets, seconds


def repetition_splits(
    datasets: dict[str, DemonstrationSet], seed: int
) -> tuple[dict[str, DemonstrationSet], dict[str, dict[str, int]]]:
    """Both datasets with the paper's split of repetition ``seed``, and its seeds.

    Returns
    -------
    splits : dict
        Scenario → the dataset (same demonstrations) with that repetition's split.
    seeds : dict
        Scenario → ``{"split": ..., "training": ...}`` (:func:`repetition_seeds`).
    """
    splits, seeds = {}, {}
    for scenario in SCENARIOS:
        split_seed, training_seed = repetition_seeds(seed, scenario)
        seeds[scenario] = {"split": split_seed, "training": training_seed}
        splits[scenario] = datasets[scenario].with_paper_split(split_seed)
    return splits, seeds


def _jobs(config: ReproduceConfig) -> list[tuple[int, str]]:
    """(repetition, scenario trained on) pairs; those that train DeepMP (slowest) first."""
    jobs = [(k, s) for k in range(config.seeds) for s in SCENARIOS]
    return sorted(jobs, key=lambda job: job[0] >= config.n_deepmp)


def _run_job(
    config: ReproduceConfig, k: int, trained_on: str, datasets: dict[str, DemonstrationSet]
) -> _Run:
    """Repetition ``k``: train every method on ``trained_on`` and evaluate the settings
    trained on it, on that repetition's test splits."""
    run = _Run(seed=config.seed + k)
    splits, run.seeds = repetition_splits(datasets, run.seed)
    ds = splits[trained_on]
    train, val = ds.subset("train"), ds.subset("val")
    for name in config.methods:
        if name == "DeepMP" and k >= config.n_deepmp:
            continue
        t0 = time.perf_counter()
        method, crop = _make_method(
            name, config, run.seeds[trained_on]["training"], ds.metadata, train
        )
        method.fit(train, val)
        run.stage_seconds[f"train {name} on {trained_on}"] = time.perf_counter() - t0
        if crop is not None:
            run.deepmp_crop[trained_on] = crop
        if name == ORACLE:
            run.oracle[trained_on] = method.describe()
        t0 = time.perf_counter()
        for evaluated_on, setting_train in SETTINGS:
            if setting_train != trained_on:
                continue
            test = splits[evaluated_on].subset("test")
            pred = method.predict_trajectories(test, config.n_steps)
            run.metrics[(evaluated_on, trained_on, name)] = evaluate_trajectories(pred, test)
            if name == "DKMP":
                _dkmp_extras(run, method, test, pred, evaluated_on, trained_on, config)
        run.latency_ms[(trained_on, name)] = _latency_ms(
            method, splits[trained_on].subset("test"), config.n_steps
        )
        run.stage_seconds[f"evaluate {name} trained on {trained_on}"] = time.perf_counter() - t0
    return run


def _dkmp_extras(
    run: _Run,
    policy,
    test: list[Demonstration],
    pred: np.ndarray,
    evaluated_on: str,
    trained_on: str,
    config: ReproduceConfig,
) -> None:
    """DKMP's exact-landmark row, region coverage, Fig.-4 predictions and attribution example."""
    from dkmp.experiments.study import region_coverage

    key = (evaluated_on, trained_on)
    run.predictions[key] = pred
    exact = with_exact_landmarks(test)
    if exact is not None:
        pred_exact = policy.predict_trajectories(exact, config.n_steps)
        # Scored against the same demonstrations: only the model's input differs.
        run.metrics[(evaluated_on, trained_on, EXACT_ROW)] = evaluate_trajectories(pred_exact, test)
    inside = policy.predict(np.stack([d.landmarks for d in test])).in_distribution
    run.coverage[key] = {
        "coverage": region_coverage(policy, test),
        "stated": float(policy.calibration.coverage),
        "in_distribution": float(np.mean(inside)),
    }
    if evaluated_on == trained_on == SCENARIOS[-1]:
        case = test[0]
        explanation = policy.explain(case.landmarks)
        run.attribution = {
            "trained_on": trained_on,
            "evaluated_on": evaluated_on,
            "test_case": 0,
            "next_class": case.next_class,
            "predicted_endpoint_mm": (pred[0, -1] * 1000).round(1).tolist(),
            "demonstrated_endpoint_mm": (np.asarray(case.positions)[-1] * 1000).round(1).tolist(),
            "completeness_error_mm": 1000 * explanation.completeness_error,
            **explanation.to_dict(),
        }


# Worker processes: each reads the datasets written by the parent once, then runs jobs.
_WORKER: dict[str, Any] = {}


def _worker_init(config: ReproduceConfig, paths: dict[str, str], threads: int) -> None:
    import torch

    from dkmp.data import read_dataset

    torch.set_num_threads(threads)
    images = "DeepMP" in config.methods
    _WORKER["config"] = replace(config, progress=False)
    _WORKER["datasets"] = {
        s: read_dataset(p, images=images, point_clouds=False, isolate=False)
        for s, p in paths.items()
    }


def _worker_job(job: tuple[int, str]) -> tuple[int, str, _Run]:
    k, trained_on = job
    return k, trained_on, _run_job(_WORKER["config"], k, trained_on, _WORKER["datasets"])


def _run_all(
    config: ReproduceConfig, datasets: dict[str, DemonstrationSet], data_dir: Path, log
) -> list[_Run]:
    """Every repetition, in ``config.workers`` processes (the results do not depend on it)."""
    runs = [_Run(seed=config.seed + k) for k in range(config.seeds)]
    jobs = _jobs(config)
    done = 0

    def finished(k: int, trained_on: str, part: _Run) -> None:
        nonlocal done
        runs[k].merge(part)
        done += 1
        times = ", ".join(
            f"{stage[len('train ') : stage.rindex(' on ')]} {sec:.1f} s"
            for stage, sec in part.stage_seconds.items()
            if stage.startswith("train")
        )
        log(f"[{done}/{len(jobs)}] seed {part.seed}, trained on {trained_on}: {times}")

    if config.workers == 1:
        for k, trained_on in jobs:
            finished(k, trained_on, _run_job(config, k, trained_on, datasets))
        return runs
    import multiprocessing

    import torch

    from dkmp._pool import close_pool

    paths = {s: str(data_dir / f"{s}.h5") for s in SCENARIOS}
    ctx = multiprocessing.get_context("spawn")
    threads = max(1, torch.get_num_threads() // config.workers)
    with ctx.Pool(config.workers, _worker_init, (config, paths, threads)) as pool:
        for k, trained_on, part in pool.imap_unordered(_worker_job, jobs, chunksize=1):
            finished(k, trained_on, part)
        close_pool(pool)
    return runs


def run_reproduction(
    config: ReproduceConfig,
    out: str | os.PathLike,
    source: DatasetSource | None = None,
    force: bool = False,
    log: Callable[[str], None] = print,
    source_name: str | None = None,
) -> dict[str, Any]:
    """Run the reproduction and write ``report.md``, ``metrics.json``, ``table.csv``, the
    datasets (``data/<scenario>.h5``) and one ``fig4-<evaluated>-from-<trained>.png`` per
    setting into ``out`` (atomically).

    ``source`` defaults to the simulator and is called once per scenario; ``source_name``
    (``"sim"``, ``"toy"`` or any text) says in the report where the data came from.

    Returns
    -------
    dict
        The content of ``metrics.json``.
    """
    if source is None:
        source, source_name = simulated_source(progress=config.progress), "sim"
    source_name = source_name or "custom"
    start = time.perf_counter()
    with atomic_directory(out, force=force) as tmp:
        data_dir = tmp / "data"
        data_dir.mkdir()
        datasets, data_seconds = _build_datasets(config, source, data_dir, log)
        t0 = time.perf_counter()
        runs = _run_all(config, datasets, data_dir, log)
        summary = _summarize(config, runs, time.perf_counter() - start)
        summary["data_source"] = source_name
        summary["data_seconds"] = data_seconds
        summary["repetition_seconds"] = time.perf_counter() - t0
        summary["workers"] = config.workers
        summary["cross_scenario_correlation"] = endpoint_correlation(
            datasets["phantom"].demos, datasets["ex-vivo"].demos
        )
        summary["clicked_landmarks"] = {s: _click_error_mm(datasets[s].demos) for s in SCENARIOS}
        first = runs[0]
        splits, _ = repetition_splits(datasets, first.seed)
        for (evaluated_on, trained_on), pred in first.predictions.items():
            test = splits[evaluated_on].subset("test")
            plot_top_view(
                test,
                pred,
                tmp / f"fig4-{evaluated_on}-from-{trained_on}.png",
                f"DKMP trained on {trained_on}, tested on {evaluated_on} "
                f"(seed {first.seed}, n={len(test)})",
            )
        if summary.get("attribution") is not None:
            plot_attribution(
                summary["attribution"]["per_feature"],
                tmp / "attribution.png",
                summary["attribution"]["sentence"],
            )
        rows = [
            TableRow(
                e["evaluated_on"],
                e["trained_on"],
                e["method"],
                Metrics(e["n_test"], *(e[c] for c in METRIC_COLUMNS)),
            )
            for e in summary["results"]
        ]  # means over the repetitions, like report.md
        summary["total_seconds"] = time.perf_counter() - start
        (tmp / "table.csv").write_text(csv_table(rows))
        (tmp / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n")
        (tmp / "report.md").write_text(render_report(summary))
    return summary


def _click_error_mm(demos: Sequence[Demonstration]) -> float | None:
    """Mean distance (mm) of the clicked landmarks from the exact ones (None if unknown)."""
    pairs = [(d.landmarks, d.landmarks_exact) for d in demos if d.landmarks_exact is not None]
    if not pairs:
        return None
    return float(np.mean([np.linalg.norm(a - b, axis=1).mean() for a, b in pairs]) * 1000)


def _ci(values: list[float], level: float) -> tuple[float, float | None]:
    """Mean and t-interval half-width (None for a single value, JSON has no NaN)."""
    mean, half = t_interval(values, level)
    return mean, None if math.isnan(half) else half


def _rows(config: ReproduceConfig) -> list[str]:
    """Table rows in order: the methods, with DKMP's exact-landmark row after DKMP."""
    out = []
    for name in config.methods:
        out.append(name)
        if name == "DKMP":
            out.append(EXACT_ROW)
    return out


#: The numbers whose confidence interval over repetitions the report gives.
CI_FIELDS = ("endpoint_mm", "trajectory_mm", "success_rate")


def _summarize(config: ReproduceConfig, runs: list[_Run], seconds: float) -> dict[str, Any]:
    level = config.confidence
    results = []
    for evaluated_on, trained_on in SETTINGS:
        for name in _rows(config):
            key = (evaluated_on, trained_on, name)
            present = [r for r in runs if key in r.metrics]
            if not present:
                continue
            per_seed = [r.metrics[key] for r in present]
            entry: dict[str, Any] = {
                "evaluated_on": evaluated_on,
                "trained_on": trained_on,
                "method": name,
                "n_test": per_seed[0].n,
                "n_seeds": len(present),
                "seeds": [r.seed for r in present],
                "per_seed": [m.to_dict() for m in per_seed],
            }
            for f in METRIC_COLUMNS:
                values = [getattr(m, f) for m in per_seed]
                entry[f], half = _ci(values, level)
                entry[f + "_seed_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
                if f in CI_FIELDS:
                    entry[f + "_ci95"] = half
            method = "DKMP" if name == EXACT_ROW else name
            latencies = [r.latency_ms[(trained_on, method)] for r in present]
            entry["latency_ms"] = float(np.mean(latencies))
            paper = PAPER_TABLE.get((evaluated_on, trained_on, name))
            entry["paper"] = None if paper is None else dict(zip(METRIC_COLUMNS[:4], paper))
            if name == "DKMP":
                entry["paper_success_rate"] = PAPER_SUCCESS[(evaluated_on, trained_on)]
            results.append(entry)
    coverage = []
    for evaluated_on, trained_on in SETTINGS:
        recs = [
            r.coverage[(evaluated_on, trained_on)]
            for r in runs
            if (evaluated_on, trained_on) in r.coverage
        ]
        if not recs:
            continue
        entry = {"evaluated_on": evaluated_on, "trained_on": trained_on, "n_seeds": len(recs)}
        for f in ("coverage", "in_distribution"):
            entry[f], entry[f + "_ci95"] = _ci([c[f] for c in recs], level)
        entry["stated"] = recs[0]["stated"]
        entry["per_seed"] = recs
        coverage.append(entry)
    stages: dict[str, float] = {}
    for r in runs:
        for k, v in r.stage_seconds.items():
            stages[k] = stages.get(k, 0.0) + v
    return {
        "format": "dkmp-reproduction",
        "format_version": 2,
        "data_seed": config.seed,
        "seeds": config.repetition_seeds,
        "deepmp_seeds": [r.seed for r in runs[: config.n_deepmp]],
        "repetitions": [
            {
                "seed": r.seed,
                "split_and_training_seeds": r.seeds,
                "deepmp_crop": r.deepmp_crop,
                "oracle": r.oracle,
            }
            for r in runs
        ],
        "confidence": level,
        "interval": f"Student's t over the repetitions, {100 * level:g} % two-sided",
        "n_demos": config.n_demos,
        "n_steps": config.n_steps,
        "methods": list(config.methods),
        "results": results,
        "coverage": coverage,
        "attribution": runs[0].attribution,
        "stage_seconds": stages,
        "total_seconds": seconds,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}",
        "dkmp_config": asdict(config.dkmp),
        "deepmp_config": asdict(config.deepmp or default_deepmp_config()),
    }
