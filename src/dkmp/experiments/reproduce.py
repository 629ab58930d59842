"""`dkmp reproduce`: the paper's evaluation (Table I, direction success, Fig. 4) in one run.

The phantom and ex vivo datasets are built **once** (by default with the simulator; the data
seed is ``ReproduceConfig.seed``).  Then, for each of ``seeds`` repetitions, both datasets are
split anew as the paper splits them, DKMP, DeepMP, the reference baselines and the oracle are
trained on each scenario, and phantom → phantom, phantom → ex vivo and ex vivo → ex vivo are
evaluated on that repetition's test splits.  Repetition ``k`` (named by the seed ``seed + k``)
draws its split seed and its training seed from ``numpy.random.SeedSequence([seed + k,
salt(scenario)])``, so the two scenarios never share a stream.

The report gives, for every number, the mean over the repetitions and its 95 % confidence
interval (Student's t over the repetitions), the paper's own numbers beside ours, where they
agree, the region coverage of DKMP's calibrated endpoint region and one attribution example.
Every method that sees landmarks sees the clicked ones (``Demonstration.landmarks``), as in the
paper; the row "DKMP (exact landmarks)" feeds the same DKMP models the simulator's exact
landmarks, so the cost of the click noise shows.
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
    EVALUATED,
    ORACLE,
    Method,
    deepmp_crop,
    default_deepmp_config,
    make_method,
)
from dkmp.experiments.plots import TableRow, csv_table, plot_attribution, plot_top_view
from dkmp.model.metrics import METRIC_COLUMNS, Metrics, evaluate_trajectories, t_interval
from dkmp.model.policy import DKMPConfig

METHODS = EVALUATED  # what reproduce compares by default (every method and the oracle)

#: (evaluated on, trained on), in the order of Table I.
SETTINGS: tuple[tuple[str, str], ...] = (
    ("phantom", "phantom"),
    ("ex-vivo", "phantom"),
    ("ex-vivo", "ex-vivo"),
)
SCENARIOS = ("phantom", "ex-vivo")

#: Table I of the paper: (p, σ_p, τ, σ_τ) in mm, by (evaluated on, trained on, method).
PAPER_TABLE: dict[tuple[str, str, str], tuple[float, float, float, float]] = {
    ("phantom", "phantom", "DKMP"): (17.7, 11.8, 12.0, 6.3),
    ("phantom", "phantom", "DeepMP"): (19.3, 13.9, 12.2, 7.3),
    ("ex-vivo", "phantom", "DKMP"): (44.7, 33.6, 27.0, 18.7),
    ("ex-vivo", "phantom", "DeepMP"): (58.4, 23.6, 35.9, 12.6),
    ("ex-vivo", "ex-vivo", "DKMP"): (12.2, 10.8, 8.4, 5.6),
    ("ex-vivo", "ex-vivo", "DeepMP"): (10.5, 9.0, 8.3, 4.0),
}
#: Direction success rates of DKMP reported in Sec. IV.A.
PAPER_SUCCESS: dict[tuple[str, str], float] = {
    ("phantom", "phantom"): 1.00,
    ("ex-vivo", "phantom"): 0.78,
    ("ex-vivo", "ex-vivo"): 0.94,
}
#: DKMP's prediction time on CPU reported in Sec. IV.B (ms).
PAPER_INFERENCE_MS = {"phantom": 3.4, "ex-vivo": 5.3}
PAPER_SIZES = {"phantom": 252, "ex-vivo": 270}
#: Test-set sizes of the paper (Sec. IV.A), used for the standard errors of its Table I.
PAPER_TEST_SIZES = {"phantom": 27, "ex-vivo": 36}
#: A difference within this fraction of two standard errors is flagged as borderline.
BORDERLINE = 0.1
#: Ratio of cross-domain to in-domain endpoint error above which we call the paper's
#: degradation under domain shift reproduced (the paper's own ratio is 3.7).
DEGRADATION_SEEN = 1.5

#: The row of the DKMP models evaluated on the exact (not clicked) landmarks.
EXACT_ROW = "DKMP (exact landmarks)"
#: Repetitions of split and training by default, and how many of them train DeepMP (far the
#: slowest method; the whole default run has to fit in 10 minutes on two cores).
DEFAULT_SEEDS = 5
DEFAULT_DEEPMP_SEEDS = 2
#: Level of the confidence intervals over repetitions.
CONFIDENCE = 0.95
#: Largest matched-index endpoint correlation between the two scenarios' datasets that we call
#: "independent" (issue #9: no cross-scenario twins).
MAX_CROSS_CORRELATION = 0.1

#: Reasons our numbers can differ from the paper's whatever they turn out to be; the computed
#: comparisons above this paragraph in the report say which way they went.
WHY_WE_DIFFER = """Why the numbers can differ: (1) our demonstrations come from a scripted expert
in a simulated scene, whose variation (speed, path, endpoint) is drawn from stated ranges rather
than from people, so in-domain errors mostly measure how well each method recovers the expert's
rule (the oracle row says how much of the error is the expert's own variation); (2) phantom and
ex vivo differ here only in the material presets, specimen geometry and force limit we chose, so
the size of the domain shift is a property of those presets, not of real tissue; (3) the
direction rating is a fixed rule on the displacement, not a surgeon looking at plots; (4) DeepMP
sees a rendered image without occlusion, and runs at a reduced image size on the CPU (see the
note above the table); (5) the paper reports one split and one training run, we report the mean
of several and its confidence interval."""

DatasetSource = Callable[[str, int, int], DemonstrationSet]
"""``source(scenario, n_demos, seed)`` → a dataset (its stored split is not used)."""


@dataclass(frozen=True)
class ReproduceConfig:
    """What one reproduction runs.

    Parameters
    ----------
    n_demos : dict
        Demonstrations per scenario (paper: 252 phantom, 270 ex vivo).
    seeds : int
        Repetitions of split, training and evaluation on the same data (named by the seeds
        ``seed, seed+1, ...``; see the module docstring for the seeds drawn from them).
    deepmp_seeds : int
        DeepMP is trained in the first ``min(deepmp_seeds, seeds)`` repetitions only (time).
    seed : int
        Data seed, and the first repetition's seed.
    methods : tuple of str
        Some of :data:`METHODS` (:data:`dkmp.experiments.methods.EVALUATED`).
    n_steps : int
        Trajectory points compared in Eq. 4.
    dkmp : DKMPConfig
    deepmp : object or None
        A ``dkmp.experiments.baselines.DeepMPConfig``; None takes :func:`default_deepmp_config`.
        Without
        a crop of its own, DeepMP crops to the square that holds the gallbladder, the dissection
        line and both tool tips in the *training* images
        (:func:`dkmp.experiments.methods.deepmp_crop`).
    confidence : float
        Level of the confidence intervals over the repetitions.
    workers : int
        Processes that run the repetitions' jobs (one job: the methods trained on one scenario
        in one repetition); the results are the same for any number.  With more than one, the
        torch threads are shared out among them.
    progress : bool
    """

    n_demos: dict[str, int] = field(default_factory=lambda: dict(PAPER_SIZES))
    seeds: int = DEFAULT_SEEDS
    deepmp_seeds: int = DEFAULT_DEEPMP_SEEDS
    seed: int = 0
    methods: tuple[str, ...] = METHODS
    n_steps: int = 100
    dkmp: DKMPConfig = field(default_factory=DKMPConfig)
    deepmp: Any = None
    confidence: float = CONFIDENCE
    workers: int = 1
    progress: bool = True

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise InputError(f"methods: unknown {unknown}; expected some of {', '.join(METHODS)}")
        for name in ("seeds", "deepmp_seeds", "workers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed: expected an integer >= 0, got {self.seed!r}")
        if set(self.n_demos) != set(SCENARIOS):
            raise InputError(f"n_demos: expected sizes for {', '.join(SCENARIOS)}")
        if not (isinstance(self.confidence, float) and 0.5 <= self.confidence < 1):
            raise InputError(f"confidence: expected a level in [0.5, 1), got {self.confidence!r}")

    @property
    def repetition_seeds(self) -> list[int]:
        """The seeds naming the repetitions, ``seed, seed+1, ...``."""
        return [self.seed + k for k in range(self.seeds)]

    @property
    def n_deepmp(self) -> int:
        """Repetitions that train DeepMP (0 when it is not among the methods)."""
        return min(self.deepmp_seeds, self.seeds) if "DeepMP" in self.methods else 0


def scenario_salt(scenario: str) -> int:
    """A fixed number from the scenario's name, part of every seed a repetition draws."""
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


#: What the report says of the data, by the name of their source.
SOURCE_DESCRIPTIONS = {
    "sim": "Simulated data (MuJoCo scene, scripted expert, `dkmp.sim`) stands in for the "
    "paper's phantom and ex vivo livers; see the README for what that simplifies.",
    "toy": "**Analytic toy data** (`dkmp.data.synthetic`: no physics, a linear-spring force, a "
    "flat "
    "drawing for the image), not the simulator: these numbers say that the code works, not how "
    "the methods do on tissue.",
}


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


# ---------------------------------------------------------------------------------------------
# Report


def _pm(mean: float, half: float | None, scale: float = 1.0, digits: int = 1) -> str:
    """``mean ± half`` (the half-width of the confidence interval), or ``mean`` alone."""
    if half is None:
        return f"{mean * scale:.{digits}f}"
    return f"{mean * scale:.{digits}f} ± {half * scale:.{digits}f}"


def _rate(e: dict[str, Any]) -> str:
    """A success rate in %, ± its interval; an interval that leaves 0..100 % (few repetitions)
    is shown as its range clipped to 0..100 instead."""
    rate, half = e["success_rate"], e["success_rate_ci95"]
    if half is not None and (rate - half < 0.0 or rate + half > 1.0):
        lo, hi = max(0.0, rate - half), min(1.0, rate + half)
        return f"{rate * 100:.0f} % ({lo * 100:.0f}–{hi * 100:.0f})"
    return _pm(rate, half, 100, 0) + " %"


def _find(summary: dict[str, Any], evaluated_on: str, trained_on: str, method: str):
    for e in summary["results"]:
        if (e["evaluated_on"], e["trained_on"], e["method"]) == (evaluated_on, trained_on, method):
            return e
    return None


def _verdict(mean_a: float, std_a: float, mean_b: float, std_b: float, n: int) -> str:
    """'comparable' unless the mean errors of DKMP (a) and DeepMP (b) differ by more than
    two standard errors of their difference (n test cases each)."""
    se = np.sqrt((std_a**2 + std_b**2) / max(n, 1))
    ratio = abs(mean_a - mean_b) / max(2 * se, 1e-12)
    if ratio <= 1:
        verdict = "comparable"
    else:
        verdict = "DKMP better" if mean_a < mean_b else "DeepMP better"
    return verdict + (" (borderline)" if abs(ratio - 1) < BORDERLINE else "")


def _agreement(ours: str, paper: str) -> str:
    if "borderline" in ours or "borderline" in paper:
        return "too close to call"
    return "agrees" if ours == paper else "disagrees"


def _comparisons(summary: dict[str, Any]) -> list[str]:
    """Plain statements of where our numbers agree with the paper's, computed, not written."""
    out = []
    for evaluated_on, trained_on in SETTINGS:
        d = _find(summary, evaluated_on, trained_on, "DKMP")
        m = _find(summary, evaluated_on, trained_on, "DeepMP")
        label = f"{trained_on} → {evaluated_on}"
        if d is not None:
            p = PAPER_TABLE[(evaluated_on, trained_on, "DKMP")]
            ratio = d["endpoint_mm"] / p[0]
            out.append(
                f"{label}, DKMP endpoint error {_pm(d['endpoint_mm'], d['endpoint_mm_ci95'])} mm "
                f"vs the paper's {p[0]} mm ({ratio:.2f}×: "
                f"{'within' if 0.5 <= ratio <= 2 else 'outside'} a factor of two); direction "
                f"success {_rate(d)} vs {100 * PAPER_SUCCESS[(evaluated_on, trained_on)]:.0f} %."
            )
        if d is not None and m is not None:
            pd, sd, *_ = PAPER_TABLE[(evaluated_on, trained_on, "DKMP")]
            pm, sm, *_ = PAPER_TABLE[(evaluated_on, trained_on, "DeepMP")]
            n_paper = PAPER_TEST_SIZES[evaluated_on]
            # On the repetitions DeepMP ran in: the same splits for both.
            same = [r for k, r in zip(d["seeds"], d["per_seed"]) if k in set(m["seeds"])]
            d_mm = float(np.mean([r["endpoint_mm"] for r in same]))
            d_std = float(np.mean([r["endpoint_std_mm"] for r in same]))
            ours = _verdict(d_mm, d_std, m["endpoint_mm"], m["endpoint_std_mm"], d["n_test"])
            paper = _verdict(pd, sd, pm, sm, n_paper)
            out.append(
                f"{label}, DKMP against DeepMP (on the {len(same)} repetitions DeepMP ran in): "
                f"{ours} here ({d_mm:.1f} vs {m['endpoint_mm']:.1f} mm), {paper} in the paper "
                f"({pd} vs {pm} mm) — {_agreement(ours, paper)}."
            )
        o = _find(summary, evaluated_on, trained_on, ORACLE)
        x = _find(summary, evaluated_on, trained_on, EXACT_ROW)
        if d is not None and (o is not None or x is not None):
            text = f"{label}, what DKMP's error is made of:"
            if o is not None:
                above = d["endpoint_mm"] - o["endpoint_mm"]
                text += (
                    f" the oracle on the hidden scene parameters errs "
                    f"{_pm(o['endpoint_mm'], o['endpoint_mm_ci95'])} mm, so "
                    + (
                        f"{above:.1f} mm of DKMP's {d['endpoint_mm']:.1f} mm are above the floor;"
                        if above >= 0
                        # Across domains the oracle, fitted on the other scenario's parameters,
                        # is no floor: it may transfer worse than DKMP.
                        else f"it is no floor here: DKMP errs {-above:.1f} mm less;"
                    )
                )
            if x is not None:
                text += (
                    f" on the exact landmarks the same DKMP models err "
                    f"{_pm(x['endpoint_mm'], x['endpoint_mm_ci95'])} mm, so the click noise "
                    f"costs {d['endpoint_mm'] - x['endpoint_mm']:.1f} mm."
                )
            out.append(text.rstrip(";") + ("" if text.endswith(".") else "."))
    d_in = _find(summary, "ex-vivo", "ex-vivo", "DKMP")
    d_x = _find(summary, "ex-vivo", "phantom", "DKMP")
    if d_in is not None and d_x is not None:
        ours = d_x["endpoint_mm"] / max(d_in["endpoint_mm"], 1e-9)
        paper = (
            PAPER_TABLE[("ex-vivo", "phantom", "DKMP")][0]
            / PAPER_TABLE[("ex-vivo", "ex-vivo", "DKMP")][0]
        )
        verdict = (
            "the paper's degradation is reproduced"
            if ours > DEGRADATION_SEEN
            else "we see much less degradation than the paper"
        )
        out.append(
            f"Domain shift: on ex vivo data the phantom-trained DKMP errs {ours:.1f}× as much as "
            f"the ex-vivo-trained one (paper: {paper:.1f}×); {verdict}."
        )
    for name in ("nearest-neighbour", "ridge", "ProMP mean"):
        d, r = (
            _find(summary, "ex-vivo", "ex-vivo", "DKMP"),
            _find(summary, "ex-vivo", "ex-vivo", name),
        )
        if d is not None and r is not None:
            out.append(
                f"ex vivo → ex vivo, {name}: {_pm(r['endpoint_mm'], r['endpoint_mm_ci95'])} mm "
                f"endpoint error against DKMP's {_pm(d['endpoint_mm'], d['endpoint_mm_ci95'])} mm."
            )
    return out


def _paper_cell(e: dict[str, Any]) -> str:
    p = e["paper"]
    if p is None:
        return ""
    return (
        f"{p['endpoint_mm']} ± {p['endpoint_std_mm']} / {p['trajectory_mm']} ± "
        f"{p['trajectory_std_mm']}"
    )


def table_i(summary: dict[str, Any]) -> list[str]:
    """Table I as markdown lines: ours (mean ± 95 % CI over repetitions) beside the paper's."""
    lines = [
        "| Evaluated on | Trained on | Method | p (mm) | τ (mm) | σp / στ (mm) | seeds | "
        "Paper p ± σp / τ ± στ |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in summary["results"]:
        lines.append(
            f"| {e['evaluated_on']} | {e['trained_on']} | {e['method']} | "
            f"{_pm(e['endpoint_mm'], e['endpoint_mm_ci95'])} | "
            f"{_pm(e['trajectory_mm'], e['trajectory_mm_ci95'])} | "
            f"{e['endpoint_std_mm']:.1f} / {e['trajectory_std_mm']:.1f} | {e['n_seeds']} | "
            f"{_paper_cell(e)} |"
        )
    return lines


def success_table(summary: dict[str, Any]) -> list[str]:
    """Direction success rates as markdown lines (mean ± 95 % CI over repetitions)."""
    rows = list(dict.fromkeys(e["method"] for e in summary["results"]))
    lines = [
        "| Evaluated on | Trained on | " + " | ".join(rows) + " | Demos | Paper (DKMP) |",
        "|---|---|" + "---|" * (len(rows) + 2),
    ]
    for evaluated_on, trained_on in SETTINGS:
        entries = [_find(summary, evaluated_on, trained_on, m) for m in rows]
        cells = ["" if e is None else _rate(e) for e in entries]
        demo = next(e for e in entries if e is not None)
        lines.append(
            f"| {evaluated_on} | {trained_on} | "
            + " | ".join(cells)
            + f" | {100 * demo['demo_success_rate']:.0f} % | "
            f"{100 * PAPER_SUCCESS[(evaluated_on, trained_on)]:.0f} % |"
        )
    return lines


def latency_table(summary: dict[str, Any]) -> list[str]:
    """Median time of one prediction per method (mean over repetitions) as markdown lines."""
    methods = summary["methods"]
    lines = [
        "| Trained on | " + " | ".join(methods) + " | Paper (DKMP) |",
        "|---|" + "---|" * (len(methods) + 1),
    ]
    for trained_on in SCENARIOS:
        cells = []
        for m in methods:
            e = _find(summary, trained_on, trained_on, m)
            cells.append("" if e is None else f"{e['latency_ms']:.3f}")
        lines.append(
            f"| {trained_on} | " + " | ".join(cells) + f" | {PAPER_INFERENCE_MS[trained_on]} |"
        )
    return lines


def _data_lines(summary: dict[str, Any]) -> list[str]:
    corr = summary.get("cross_scenario_correlation")
    lines = []
    if corr is not None:
        r = abs(corr["r"])
        if r < MAX_CROSS_CORRELATION:
            verdict = f"below {MAX_CROSS_CORRELATION}: no cross-scenario twins"
        elif r < corr["chance"]:
            verdict = (
                f"above {MAX_CROSS_CORRELATION} but within chance for {corr['n']} pairs: no sign "
                "of cross-scenario twins"
            )
        else:
            verdict = "outside the chance band: the two datasets may share random draws"
        lines.append(
            f"Independence of the two datasets: the correlation of the endpoints of phantom "
            f"demonstration i and ex vivo demonstration i (i < {corr['n']}) is r = "
            f"{corr['r']:.3f} (per axis x {corr['r_x']:.3f}, y {corr['r_y']:.3f}, z "
            f"{corr['r_z']:.3f}; an independent pair lies within ±{corr['chance']:.3f} in 95 % "
            f"of draws) — {verdict}."
        )
    clicks = summary.get("clicked_landmarks") or {}
    known = {s: v for s, v in clicks.items() if v is not None}
    if known:
        lines.append(
            "Every landmark-based method sees the clicked landmarks, as in the paper; they lie "
            + ", ".join(f"{v:.1f} mm ({s})" for s, v in known.items())
            + " from the exact ones on average. The row *DKMP (exact landmarks)* gives the same "
            "DKMP models the exact landmarks (scored against the same demonstrations)."
        )
    else:
        lines.append(
            "The data carry no exact landmarks, so there is no *DKMP (exact landmarks)* row."
        )
    return lines


def _oracle_lines(summary: dict[str, Any]) -> list[str]:
    described = [
        (rep["seed"], s, o) for rep in summary["repetitions"] for s, o in rep["oracle"].items()
    ]
    if not described:
        return []
    params = described[0][2]["parameters"]
    kinds = sorted({o["kernel"] for _, _, o in described})
    n_features = sorted({o["n_features"] for _, _, o in described})
    return [
        "",
        "## The oracle",
        "",
        "The *oracle* row is the floor no landmark-based method can be expected to beat: kernel "
        "ridge regression of the endpoint displacement on the simulator's **hidden** scene "
        f"parameters ({', '.join(f'`{p}`' for p in params)}, flattened to "
        f"{'/'.join(map(str, n_features))} numbers with the class of the next dissection point "
        "and the true grasp point), kernel (linear, Gaussian or both), width and penalty chosen "
        f"on the validation split (chosen here: {', '.join(kinds)}); the trajectory is the "
        "ProMP conditioned on the grasp point and that endpoint, as DKMP conditions its own. "
        "It does not see the retraction's own drawn plan (the demonstrator's speed, path and "
        "target tension for that retraction), which is what remains of its error "
        "(`dkmp.experiments.baselines.oracle`).",
    ]


def _coverage_lines(summary: dict[str, Any]) -> list[str]:
    if not summary.get("coverage"):
        return []
    lines = [
        "",
        "## DKMP's calibrated endpoint region",
        "",
        "How often the demonstrated endpoint lies inside the endpoint region DKMP states with "
        "each prediction (split-conformal, calibrated on the validation split), and the share "
        "of test scenes inside the training envelope; mean ± 95 % CI over the repetitions.",
        "",
        "| Trained on | Evaluated on | stated | measured coverage | scenes inside the envelope |",
        "|---|---|---|---|---|",
    ]
    for e in summary["coverage"]:
        lines.append(
            f"| {e['trained_on']} | {e['evaluated_on']} | {100 * e['stated']:.0f} % | "
            f"{_pm(e['coverage'], e['coverage_ci95'], 100, 0)} % | "
            f"{_pm(e['in_distribution'], e['in_distribution_ci95'], 100, 0)} % |"
        )
    a = summary.get("attribution")
    if a is not None:
        lines += [
            "",
            f"Attribution example (`DKMPPolicy.explain`, seed {summary['seeds'][0]}, trained on "
            f"{a['trained_on']}, first test scene, next dissection point {a['next_class']}; "
            f"predicted endpoint {a['predicted_endpoint_mm']} mm, demonstrated "
            f"{a['demonstrated_endpoint_mm']} mm):",
            "",
            f"> {a['sentence']}",
            "",
            "![attribution](attribution.png)",
        ]
    return lines


def render_report(summary: dict[str, Any]) -> str:
    """The markdown report of a reproduction summary."""
    seeds = summary["seeds"]
    deep = summary["deepmp_config"]
    n_deep = len(summary["deepmp_seeds"])
    lines = [
        "# DKMP reproduction report",
        "",
        f"Data seed {summary['data_seed']}: "
        + ", ".join(f"{k} {v}" for k, v in summary["n_demos"].items())
        + f" demonstrations, built once; {len(seeds)} repetitions of split, training and "
        f"evaluation on them (seeds {', '.join(map(str, seeds))}: each draws the split seed and "
        "the training seed of each scenario from the seed and the scenario's name); "
        f"trajectories compared at {summary['n_steps']} phases; {summary['machine']}; "
        f"total {summary['total_seconds']:.0f} s.",
        "",
        SOURCE_DESCRIPTIONS.get(summary.get("data_source"), "Data from a custom source."),
        "",
        f"Every number is the mean over the repetitions; ± is the half-width of its "
        f"{100 * summary['confidence']:g} % confidence interval ({summary['interval']}; none "
        "with a single repetition). σp and στ are the spreads over the test cases (Eq. 3, 4), "
        "averaged over the repetitions. The Fig.-4 plots show the first repetition.",
        "",
    ]
    if "DeepMP" in summary["methods"]:
        crops = sorted(
            {
                f"{c['crop'][2]} × {c['crop'][3]} px" if c["crop"] else "whole image"
                for rep in summary["repetitions"]
                for c in rep["deepmp_crop"].values()
            }
        )
        how = sorted(
            {
                c["chosen_from"]
                for rep in summary["repetitions"]
                for c in rep["deepmp_crop"].values()
            }
        )
        lines += [
            f"CPU time forces a smaller DeepMP: it is trained in {n_deep} of the {len(seeds)} "
            f"repetitions only (seeds {', '.join(map(str, summary['deepmp_seeds']))}; the whole "
            "run must fit in 10 minutes on two cores), sees "
            f"{deep['image_size']} × {deep['image_size']} pixels instead of the paper's 256 × "
            f"256 image, and trains its autoencoder for at most {deep['autoencoder_epochs']} "
            f"epochs. Its image is cropped to the square that holds the gallbladder, the "
            f"dissection line and both tool tips in the training images ({', '.join(how)}: "
            f"{', '.join(crops)}); the test images play no part in it.",
            "",
        ]
    lines += _data_lines(summary)
    lines += [
        "",
        "## Table I: endpoint and trajectory accuracy (mm)",
        "",
        "p and τ: mean endpoint (Eq. 3) and trajectory (Eq. 4) error, ± the 95 % confidence "
        "interval over the repetitions; σp / στ: their spread over the test cases.",
        "",
        *table_i(summary),
        "",
        "## Direction success rate",
        "",
        "A retraction succeeds when it goes cranially, ventrally and laterally as the class "
        "of the next dissection point asks (`dkmp.model.metrics.DirectionRule`). "
        "'Demos' is the rate of the test demonstrations themselves.",
        "",
        *success_table(summary),
        "",
        "## Inference time per prediction (ms, one scene, median)",
        "",
        *latency_table(summary),
    ]
    lines += _oracle_lines(summary)
    lines += _coverage_lines(summary)
    lines += ["", "## Fig. 4: DKMP's predictions, view from above", ""]
    for evaluated_on, trained_on in SETTINGS:
        lines.append(f"![{trained_on} → {evaluated_on}](fig4-{evaluated_on}-from-{trained_on}.png)")
    lines += ["", "## Where we agree with the paper, and where not", ""]
    lines += [f"- {s}" for s in _comparisons(summary)]
    lines += ["", WHY_WE_DIFFER]
    lines += [
        "",
        "## Time per stage (s, total over the repetitions)",
        "",
        "| stage | seconds |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v:.1f} |" for k, v in summary.get("data_seconds", {}).items()]
    lines += [f"| {k} | {v:.1f} |" for k, v in summary["stage_seconds"].items()]
    return "\n".join(lines) + "\n"
