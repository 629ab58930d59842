"""`dkmp study`: how much data DKMP needs — learning curves and few-shot transfer.

The paper claims DKMP learns "from a small number of demonstrations" but shows no learning
curve.  This study measures, on the phantom and ex vivo datasets:

* **learning curves**: endpoint error (Eq. 3) and direction success on the fixed test split
  against the number of training demonstrations (a class-balanced subset of the training split,
  a fresh draw per seed) for DKMP and the compared methods, over seeds, with 95 % confidence
  intervals (Student's t over the seeds);
* **few-shot transfer**: DKMP trained on the phantom and adapted with ``k`` ex vivo
  demonstrations (the endpoint network fine-tuned from the phantom weights on them, the ProMP
  re-fitted on the phantom and the ``k`` ex vivo demonstrations together), against DKMP trained
  on the ``k`` ex vivo demonstrations alone — the question a lab asks first: how many
  demonstrations on the new tissue do we need?
* **calibration**: how often the calibrated 90 % endpoint region of the full-size DKMP holds
  the true endpoint on the test split, in-domain and under the phantom → ex vivo shift.

Validation always uses the full validation split of the scenario trained on (early stopping and
calibration need it; shrinking it with the training set would confound the curve with worse
epoch selection) — stated in the report.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.data import CLASSES, Demonstration, DemonstrationSet
from dkmp.errors import InputError
from dkmp.experiments.methods import METHODS, deepmp_crop, make_method
from dkmp.model.metrics import evaluate_trajectories, t_interval
from dkmp.model.policy import DKMPConfig, DKMPPolicy

SCENARIOS = ("phantom", "ex-vivo")


@dataclass(frozen=True)
class StudyConfig:
    """What the study runs (defaults fit in about 15 minutes on two cores with data given).

    Parameters
    ----------
    sizes : tuple of int
        Training-set sizes of the learning curves (capped at the training split's size).
    seeds : int
        Repetitions (subset draw and training seed) for DKMP and the references.
    methods : tuple of str
        Methods of the learning curves (:data:`dkmp.experiments.methods.METHODS`).
    deepmp_sizes, deepmp_seeds : tuple of int, int
        DeepMP is far slower to train: fewer sizes and seeds (say so in the report).
    shots : tuple of int
        ``k`` of the few-shot transfer (0: the phantom model as it is).
    seed : int
        First seed.
    dkmp : DKMPConfig
    deepmp : object or None
    coverage : float
        The calibrated region whose coverage is measured.
    """

    sizes: tuple[int, ...] = (10, 20, 50, 100, 198)
    seeds: int = 3
    methods: tuple[str, ...] = METHODS
    deepmp_sizes: tuple[int, ...] = (20, 198)
    deepmp_seeds: int = 1
    shots: tuple[int, ...] = (0, 5, 10, 20, 50)
    seed: int = 0
    dkmp: DKMPConfig = field(default_factory=DKMPConfig)
    deepmp: Any = None
    progress: bool = False

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise InputError(f"methods: unknown {unknown}; expected some of {', '.join(METHODS)}")
        for name in ("sizes", "deepmp_sizes"):
            if not all(isinstance(n, int) and n >= 6 for n in getattr(self, name)):
                raise InputError(f"{name}: expected training sizes of at least 6")
        if not all(isinstance(k, int) and k >= 0 for k in self.shots):
            raise InputError("shots: expected numbers of demonstrations >= 0")
        for name in ("seeds", "deepmp_seeds"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise InputError(f"{name}: expected a positive integer")


def balanced_subset(
    demos: Sequence[Demonstration], n: int, rng: np.random.Generator
) -> list[Demonstration]:
    """``n`` demonstrations drawn without replacement, as evenly over the classes as they allow
    (the paper's datasets are uniform over the classes of the next dissection point)."""
    if n >= len(demos):
        return list(demos)
    by_class = {
        c: rng.permutation([i for i, d in enumerate(demos) if d.next_class == c]) for c in CLASSES
    }
    picked: list[int] = []
    depth = 0
    while len(picked) < n:
        for c in rng.permutation(CLASSES):
            if len(picked) < n and depth < len(by_class[c]):
                picked.append(int(by_class[c][depth]))
        depth += 1
    return [demos[i] for i in sorted(picked)]


def _score(method, test: Sequence[Demonstration]) -> dict[str, float]:
    pred = method.predict_trajectories(list(test), 100)
    m = evaluate_trajectories(pred, list(test))
    return {"endpoint_mm": m.endpoint_mm, "success_rate": m.success_rate}


def region_coverage(policy: DKMPPolicy, test: Sequence[Demonstration]) -> float:
    """Share of ``test`` whose demonstrated endpoint lies in DKMP's calibrated endpoint region
    (the ball of ``Prediction.endpoint_radius`` around the predicted endpoint), 0..1."""
    pts = np.stack([d.landmarks for d in test])
    pred = policy.predict(pts)
    true = np.stack([d.positions[-1] for d in test])
    return float((np.linalg.norm(pred.endpoint - true, axis=1) <= pred.endpoint_radius).mean())


def learning_curves(
    datasets: dict[str, DemonstrationSet], config: StudyConfig, log: Callable[[str], None]
) -> tuple[list[dict], list[dict]]:
    """Records of the learning curves and of the region coverage (see the module docstring)."""
    rows, coverage = [], []
    for scenario in SCENARIOS:
        ds = datasets[scenario]
        train, val, test = ds.subset("train"), ds.subset("val"), ds.subset("test")
        sizes = sorted({min(n, len(train)) for n in config.sizes})
        for method in config.methods:
            deep = method == "DeepMP"
            seeds = config.deepmp_seeds if deep else config.seeds
            for n in sorted({min(s, len(train)) for s in config.deepmp_sizes}) if deep else sizes:
                for k in range(seeds):
                    seed = config.seed + k
                    subset = balanced_subset(train, n, np.random.default_rng([seed, n]))
                    t0 = time.perf_counter()
                    model = make_method(
                        method,
                        seed,
                        dkmp=config.dkmp,
                        deepmp=config.deepmp,
                        crop=_training_crop(ds),
                        progress=config.progress,
                    ).fit(subset, val)
                    result = _score(model, test)
                    rows.append(
                        {
                            "scenario": scenario,
                            "method": method,
                            "n_train": n,
                            "seed": seed,
                            **result,
                            "seconds": time.perf_counter() - t0,
                        }
                    )
                    log(
                        f"{scenario} {method} n={n} seed={seed}: "
                        f"{result['endpoint_mm']:.1f} mm, {100 * result['success_rate']:.0f} %"
                    )
                    if method == "DKMP" and n == len(train):
                        for tested in SCENARIOS:
                            if scenario == "ex-vivo" and tested == "phantom":
                                continue
                            coverage.append(
                                {
                                    "trained_on": scenario,
                                    "evaluated_on": tested,
                                    "seed": seed,
                                    "coverage": region_coverage(
                                        model, datasets[tested].subset("test")
                                    ),
                                    "stated": model.calibration.coverage,
                                    "in_distribution": float(
                                        model.predict(
                                            np.stack(
                                                [
                                                    d.landmarks
                                                    for d in datasets[tested].subset("test")
                                                ]
                                            )
                                        ).in_distribution.mean()
                                    ),
                                }
                            )
    return rows, coverage


def few_shot(
    datasets: dict[str, DemonstrationSet], config: StudyConfig, log: Callable[[str], None]
) -> list[dict]:
    """Records of the few-shot transfer phantom → ex vivo (see the module docstring)."""
    phantom, ex = datasets["phantom"], datasets["ex-vivo"]
    p_train, p_val = phantom.subset("train"), phantom.subset("val")
    ex_train, ex_val, ex_test = ex.subset("train"), ex.subset("val"), ex.subset("test")
    rows = []
    for k in range(config.seeds):
        seed = config.seed + k
        base = make_method("DKMP", seed, dkmp=config.dkmp).fit(p_train, p_val)
        for shots in sorted(set(config.shots)):
            if shots == 0:
                rows.append(
                    {"k": 0, "seed": seed, "variant": "phantom only", **_score(base, ex_test)}
                )
                continue
            few = balanced_subset(ex_train, shots, np.random.default_rng([seed, shots, 7]))
            adapted = base.adapt(few, ex_val, promp_demos=[*p_train, *few])
            rows.append(
                {
                    "k": shots,
                    "seed": seed,
                    "variant": "phantom, fine-tuned",
                    **_score(adapted, ex_test),
                }
            )
            alone = make_method("DKMP", seed, dkmp=config.dkmp).fit(few, ex_val)
            rows.append(
                {"k": shots, "seed": seed, "variant": "ex vivo only", **_score(alone, ex_test)}
            )
            log(
                f"few-shot k={shots} seed={seed}: fine-tuned {rows[-2]['endpoint_mm']:.1f} mm, "
                f"alone {rows[-1]['endpoint_mm']:.1f} mm"
            )
    return rows


def _training_crop(ds: DemonstrationSet) -> tuple[int, int, int, int] | None:
    """DeepMP's crop from the training images only "
    "(:func:`dkmp.experiments.methods.deepmp_crop`)."""
    return deepmp_crop(ds.subset("train"), ds.metadata)[0]


def _sort_key(key: tuple) -> tuple:
    """Numbers by value (10 after 5, not before), other values by text."""
    return tuple((0, v, "") if isinstance(v, int | float) else (1, 0, str(v)) for v in key)


def summarize(rows: list[dict], keys: tuple[str, ...], metrics=("endpoint_mm", "success_rate")):
    """Mean and 95 % CI per group of ``keys``."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for key, members in sorted(groups.items(), key=lambda kv: _sort_key(kv[0])):
        entry = dict(zip(keys, key))
        entry["n_seeds"] = len(members)
        for m in metrics:
            entry[m], entry[m + "_ci95"] = t_interval([r[m] for r in members])
        out.append(entry)
    return out


def run_study(
    config: StudyConfig,
    out: str | os.PathLike,
    datasets: dict[str, DemonstrationSet],
    force: bool = False,
    log: Callable[[str], None] = print,
    data_note: str = "",
) -> dict[str, Any]:
    """Run the study on ``datasets`` (each with its split) and write ``report.md``,
    ``study.json`` and the figures into ``out`` (atomically)."""
    from dkmp._io import atomic_directory

    start = time.perf_counter()
    curves, coverage = learning_curves(datasets, config, log)
    shots = few_shot(datasets, config, log)
    summary = {
        "format": "dkmp-study",
        "format_version": 1,
        "config": {k: v for k, v in asdict(config).items() if k not in ("dkmp", "deepmp")},
        "data": data_note,
        "learning_curves": summarize(curves, ("scenario", "method", "n_train")),
        "few_shot": summarize(shots, ("variant", "k")),
        "coverage": summarize(
            coverage, ("trained_on", "evaluated_on"), ("coverage", "in_distribution")
        ),
        "runs": {"learning_curves": curves, "few_shot": shots, "coverage": coverage},
        "total_seconds": time.perf_counter() - start,
    }
    with atomic_directory(out, force=force) as tmp:
        _plot_curves(summary, tmp / "learning-curves.png")
        _plot_few_shot(summary, tmp / "few-shot.png")
        (tmp / "study.json").write_text(json.dumps(summary, indent=2) + "\n")
        (tmp / "report.md").write_text(render_study(summary))
    return summary


def _fmt(mean: float, half: float, scale: float = 1.0, unit: str = "") -> str:
    if math.isnan(half):
        return f"{mean * scale:.1f}{unit}"
    return f"{mean * scale:.1f} ± {half * scale:.1f}{unit}"


def render_study(summary: dict[str, Any]) -> str:
    cfg = summary["config"]
    lines = [
        "# How much data DKMP needs",
        "",
        f"{summary['data']} Seeds: {cfg['seeds']} (DeepMP {cfg['deepmp_seeds']}, sizes "
        f"{', '.join(map(str, cfg['deepmp_sizes']))}: it is far slower to train); "
        f"± is the 95 % confidence interval over the seeds (Student's t); "
        f"{summary['total_seconds']:.0f} s in all. Every model is validated on the full "
        "validation split and tested on the full test split of its scenario.",
        "",
        "## Learning curves: endpoint error (mm) and direction success (%) on the test split",
        "",
        "| scenario | method | training demos | endpoint error (mm) | success (%) | seeds |",
        "|---|---|---|---|---|---|",
    ]
    for e in summary["learning_curves"]:
        lines.append(
            f"| {e['scenario']} | {e['method']} | {e['n_train']} | "
            f"{_fmt(e['endpoint_mm'], e['endpoint_mm_ci95'])} | "
            f"{_fmt(e['success_rate'], e['success_rate_ci95'], 100)} | {e['n_seeds']} |"
        )
    lines += [
        "",
        "![learning curves](learning-curves.png)",
        "",
        "## Few-shot transfer, phantom → ex vivo (tested on the ex vivo test split)",
        "",
        "*phantom, fine-tuned*: the phantom model's network fine-tuned on the k ex vivo "
        "demonstrations, its ProMP re-fitted on the phantom and the k together; *ex vivo only*: "
        "DKMP trained on the k alone.",
        "",
        "| k | variant | endpoint error (mm) | success (%) | seeds |",
        "|---|---|---|---|---|",
    ]
    for e in sorted(summary["few_shot"], key=lambda e: (e["k"], e["variant"])):
        lines.append(
            f"| {e['k']} | {e['variant']} | {_fmt(e['endpoint_mm'], e['endpoint_mm_ci95'])} | "
            f"{_fmt(e['success_rate'], e['success_rate_ci95'], 100)} | {e['n_seeds']} |"
        )
    lines += [
        "",
        "![few-shot transfer](few-shot.png)",
        "",
        "## Calibration of the endpoint region (full-size DKMP)",
        "",
        "| trained on | evaluated on | stated | measured coverage | scenes inside the envelope |",
        "|---|---|---|---|---|",
    ]
    for e in summary["coverage"]:
        lines.append(
            f"| {e['trained_on']} | {e['evaluated_on']} | 90 % | "
            f"{_fmt(e['coverage'], e['coverage_ci95'], 100, ' %')} | "
            f"{_fmt(e['in_distribution'], e['in_distribution_ci95'], 100, ' %')} |"
        )
    return "\n".join(lines) + "\n"


def _plot_curves(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5), dpi=150, sharex=True)
    for col, scenario in enumerate(SCENARIOS):
        entries = [e for e in summary["learning_curves"] if e["scenario"] == scenario]
        for method in dict.fromkeys(e["method"] for e in entries):
            mine = sorted((e for e in entries if e["method"] == method), key=lambda e: e["n_train"])
            n = [e["n_train"] for e in mine]
            for row, (key, scale) in enumerate((("endpoint_mm", 1.0), ("success_rate", 100.0))):
                ax = axes[row, col]
                mean = np.array([e[key] for e in mine]) * scale
                half = np.nan_to_num(np.array([e[key + "_ci95"] for e in mine])) * scale
                ax.plot(n, mean, "o-", ms=3, label=method)
                ax.fill_between(n, mean - half, mean + half, alpha=0.15)
        axes[0, col].set_title(scenario, fontsize=9)
        axes[1, col].set_xlabel("training demonstrations")
        for ax in axes[:, col]:
            ax.set_xscale("log")
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("endpoint error (mm)")
    axes[1, 0].set_ylabel("direction success (%)")
    axes[0, 1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def _plot_few_shot(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=150)
    entries = summary["few_shot"]
    base = [e for e in entries if e["k"] == 0]
    if base:
        ax.axhline(base[0]["endpoint_mm"], color="0.4", ls="--", lw=1, label="phantom only (k=0)")
    for variant in ("phantom, fine-tuned", "ex vivo only"):
        mine = sorted((e for e in entries if e["variant"] == variant), key=lambda e: e["k"])
        if not mine:
            continue
        k = [e["k"] for e in mine]
        mean = np.array([e["endpoint_mm"] for e in mine])
        half = np.nan_to_num(np.array([e["endpoint_mm_ci95"] for e in mine]))
        ax.plot(k, mean, "o-", ms=3, label=variant)
        ax.fill_between(k, mean - half, mean + half, alpha=0.15)
    ax.set_xlabel("ex vivo demonstrations k")
    ax.set_ylabel("endpoint error on ex vivo test (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def reduced(config: StudyConfig) -> StudyConfig:
    """A fast version for tests and smoke runs."""
    from dkmp.experiments.baselines import DeepMPConfig
    from dkmp.model.endpoint import TrainingConfig

    return replace(
        config,
        sizes=(6, 10_000),  # the second is capped at the training split: the full size
        seeds=2,
        deepmp_sizes=(12,),
        shots=(0, 6),
        dkmp=DKMPConfig(training=TrainingConfig(max_epochs=20, progress=False)),
        deepmp=DeepMPConfig(image_size=32, autoencoder_epochs=2, head_epochs=3, progress=False),
    )
