"""Table I and Fig. 4 of the paper as files: markdown and CSV tables of the metrics
(:mod:`dkmp.model.metrics`), the top-view plot of predicted and demonstrated retractions, the
attribution bars and the training curve.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dkmp._io import atomic_path, write_text
from dkmp.data import Demonstration
from dkmp.errors import InputError
from dkmp.model.metrics import METRIC_COLUMNS, MM, Metrics

#: Colours of Fig. 4: left red, middle yellow, right blue.
CLASS_COLOURS = {"left": "#d62728", "middle": "#e6b800", "right": "#1f77b4"}


@dataclass(frozen=True)
class TableRow:
    evaluated_on: str
    trained_on: str
    method: str
    metrics: Metrics


_HEADER = (
    "Evaluated on",
    "Trained on",
    "Method",
    "Endpoint / trajectory acc. p ± σp / τ ± στ (mm)",
    "Direction success",
)


def markdown_table(rows: Sequence[TableRow]) -> str:
    """Table I as markdown."""
    lines = ["| " + " | ".join(_HEADER) + " |", "|" + "---|" * len(_HEADER)]
    for r in rows:
        lines.append(
            f"| {r.evaluated_on} | {r.trained_on} | {r.method} | {r.metrics.cell()} | "
            f"{100 * r.metrics.success_rate:.0f} % ({r.metrics.n}) |"
        )
    return "\n".join(lines) + "\n"


def csv_table(rows: Sequence[TableRow]) -> str:
    """Table I as CSV with one column per number."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["evaluated_on", "trained_on", "method", "n", *METRIC_COLUMNS])
    for r in rows:
        m = r.metrics
        w.writerow(
            [r.evaluated_on, r.trained_on, r.method, m.n]
            + [f"{getattr(m, col):.4f}" for col in METRIC_COLUMNS]
        )
    return buf.getvalue()


def write_tables(rows: Sequence[TableRow], stem: str | os.PathLike, force: bool = False) -> None:
    """Write ``<stem>.md`` and ``<stem>.csv``."""
    write_text(f"{stem}.md", markdown_table(rows), force=force)
    write_text(f"{stem}.csv", csv_table(rows), force=force)


# ---------------------------------------------------------------------------------------------
# Figure


def plot_top_view(
    demos: Sequence[Demonstration],
    pred: np.ndarray,
    path: str | os.PathLike,
    title: str = "",
    force: bool = False,
) -> None:
    """Fig.-4-style view from above: dissection lines, demonstrated (dashed) and predicted
    (solid) trajectories coloured by the class of the next dissection point.

    Parameters
    ----------
    demos : sequence of Demonstration, length N
    pred : ndarray, shape (N, T, 3)
    path : path-like
        PNG file to write (atomically).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    pred = np.asarray(pred, float)
    if pred.ndim != 3 or pred.shape[0] != len(demos):
        raise InputError(f"pred: expected shape ({len(demos)}, T, 3), got {pred.shape}")
    fig, ax = plt.subplots(figsize=(5.5, 5.0), dpi=150)
    for d, p in zip(demos, pred):
        colour = CLASS_COLOURS[d.next_class]
        lm = d.landmarks * MM
        ax.plot(lm[1:3, 0], lm[1:3, 1], color="0.55", lw=3, alpha=0.25, solid_capstyle="round")
        ax.plot(
            d.positions[:, 0] * MM, d.positions[:, 1] * MM, "--", color=colour, lw=0.8, alpha=0.6
        )
        ax.plot(p[:, 0] * MM, p[:, 1] * MM, "-", color=colour, lw=1.4)
        ax.plot(lm[3, 0], lm[3, 1], "x", color=colour, ms=4)
        ax.plot(lm[4, 0], lm[4, 1], "o", color="k", ms=2)
    handles = [
        Line2D([], [], color=c, lw=2, label=f"next point {k}") for k, c in CLASS_COLOURS.items()
    ]
    handles += [
        Line2D([], [], color="k", ls="--", lw=1, label="demonstrated"),
        Line2D([], [], color="k", lw=1.5, label="predicted"),
        Line2D([], [], color="0.55", lw=3, alpha=0.4, label="dissection line"),
    ]
    ax.legend(handles=handles, fontsize=7, loc="best")
    ax.set_xlabel("x, lateral (mm)")
    ax.set_ylabel("y, cranial (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title or "Retractions, view from above", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def plot_attribution(
    per_feature: np.ndarray | dict,
    path: str | os.PathLike,
    title: str = "",
    force: bool = False,
) -> None:
    """Bar chart of one prediction's attribution: each feature vector's contribution to the
    endpoint's change from the average training scene, per axis (see :mod:`dkmp.model.attribution`).

    Parameters
    ----------
    per_feature : ndarray, shape (7, 3), or dict
        Contribution (m) of f1..f7 to the endpoint's lateral, cranial and ventral change, as
        :attr:`dkmp.model.attribution.Attribution.per_feature`, or the ``per_feature`` mapping of
        its ``to_dict()`` (feature name → 3 numbers).
    path : path-like
        PNG file to write (atomically).
    title : str
        Shown above the chart (the attribution's sentence, say); wrapped.
    """
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dkmp.landmarks import FEATURE_NAMES

    if isinstance(per_feature, dict):
        values = np.array([per_feature[name] for name in FEATURE_NAMES], dtype=float)
    else:
        values = np.asarray(per_feature, dtype=float)
    if values.shape != (len(FEATURE_NAMES), 3) or not np.isfinite(values).all():
        raise InputError(
            f"per_feature: expected {len(FEATURE_NAMES)} x 3 finite contributions, got shape "
            f"{values.shape}"
        )
    fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=150)
    rows = np.arange(len(FEATURE_NAMES))
    height = 0.26
    for a, (axis, colour) in enumerate(
        (("lateral (+ right)", "tab:blue"), ("cranial", "tab:green"), ("ventral", "tab:orange"))
    ):
        ax.barh(rows + (a - 1) * height, values[:, a] * MM, height, color=colour, label=axis)
    labels = [f"f{k + 1} {name.replace('_', ' ')}" for k, name in enumerate(FEATURE_NAMES)]
    ax.set_yticks(rows, labels, fontsize=7)
    ax.invert_yaxis()
    ax.axvline(0.0, color="0.3", lw=0.8)
    ax.set_xlabel("contribution to the endpoint's change from the average scene (mm)")
    ax.legend(fontsize=7, loc="best")
    ax.grid(axis="x", alpha=0.3)
    if title:
        ax.set_title("\n".join(textwrap.wrap(title, 90)), fontsize=7)
    fig.tight_layout()
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def plot_training_curve(history: dict, path: str | os.PathLike, force: bool = False) -> None:
    """Training and validation loss per epoch (log scale), with the selected epoch marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=150)
    ax.semilogy(history["train_loss"], label="train")
    ax.semilogy(history["val_loss"], label="validation")
    if history.get("best_epoch", -1) >= 0:
        ax.axvline(history["best_epoch"], color="k", ls=":", lw=1, label="selected epoch")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (standardized)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path, force=force) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
