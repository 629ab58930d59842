"""The report of a trial of simulated surgeries (:mod:`dkmp.assist.trial`).

:func:`write_report` writes into a directory (the command makes it atomically):

* ``report.md`` — the results beside the paper's (retractions per class, success rate with a
  95 % Wilson interval, prediction times, the executor's stop reasons, why retractions failed),
  the rating rule, the figures and a table of every retraction with its rating's parts; with
  proposed landmarks (``dkmp trial --landmarks proposed``) also the clicks per retraction, how
  often each landmark was proposed and the proposal's errors;
* ``trial.json`` — the configuration, the summaries and every surgery's record (every
  retraction with the measured values behind each part of its rating, the cuts, the executed
  path at 25 Hz);
* ``outcomes/<scenario>-s<surgery>-r<retraction>.json.gz`` — the executor's full outcome record
  of every retraction (base frame, every control period; gzip-compressed JSON, as
  :meth:`dkmp.robot.control.outcome.Outcome.to_dict` gives it);
* ``figures/fig5-<scenario>.png`` — Fig.-5-style: every retraction seen from above with the
  dissection line and the next point, and the displacements from the grasp;
* ``figures/timeline-<scenario>.png`` — one row per surgery: force over simulation time with
  the force limit, the cuts and each retraction's verdict.
"""

from __future__ import annotations

import gzip
import json
import math
import os
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.assist.rating import PARTS
from dkmp.assist.trial import PAPER_SURGERIES, TrialConfig, wilson_interval
from dkmp.data import CLASSES
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.robot.control.outcome import STOP_REASONS

MM = 1000.0
#: Letters of the rating's parts in the timelines.
PART_LETTERS = {
    "cranial": "C",
    "ventral": "V",
    "lateral": "L",
    "tension": "T",
    "force_limit": "F",
    "penetration": "P",
    "completed": "X",
}
CLASS_COLOURS = {"left": "#d62728", "middle": "#e6b800", "right": "#1f77b4"}


def finite(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by ``None`` (strict JSON)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def retractions_of(surgeries: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for s in surgeries for r in s["retractions"]]


def landmark_summary(rs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Clicks and proposals of a list of retractions (see :func:`summarize`)."""
    n = len(rs)
    clicks = np.array([r.get("clicks", 5 * r.get("click_rounds", 1)) for r in rs], float)
    first = np.array([r.get("clicks_first_round", 5) for r in rs], float)
    proposed = [set(r.get("landmarks_proposed") or []) for r in rs]
    with_proposal = [r for r in rs if r.get("proposal")]
    errors: dict[str, dict[str, float | None]] = {}
    for name in LANDMARK_NAMES:
        used = [
            r["landmarks_error_mm"][name]
            for r, p in zip(rs, proposed, strict=True)
            if name in p and r.get("landmarks_error_mm")
        ]
        errors[name] = {
            "n": len(used),
            "median_mm": float(np.median(used)) if used else None,
            "max_mm": float(np.max(used)) if used else None,
        }
    return {
        "clicks_mean": float(clicks.mean()) if n else None,
        "clicks_total": int(clicks.sum()),
        "clicks_first_round_mean": float(first.mean()) if n else None,
        "clicks_first_round_histogram": [int((first == c).sum()) for c in range(6)],
        "retractions_without_click": int((clicks == 0).sum()),
        "proposed_fraction": {
            name: (sum(name in p for p in proposed) / len(with_proposal)) if with_proposal else None
            for name in LANDMARK_NAMES
        },
        "proposed_error_mm": errors,
    }


def summarize(scenario: str, surgeries: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The numbers of one scenario's surgeries beside the paper's.

    Returns
    -------
    dict
        Counts per class, successes, rate and its Wilson interval, the paper's, prediction
        times (ms), stop reasons and fault kinds, failures per rating part, click rounds,
        refusals, surgeries separated, simulated and wall time; the clicks per retraction
        (``clicks_first_round_mean`` and its ``clicks_first_round_histogram`` of 0..5: the
        clicks of the first round, i.e. those the proposal left; ``clicks_mean`` and
        ``clicks_total`` with the re-click rounds after refusals;
        ``retractions_without_click``) and, with proposed landmarks, how often each was
        executed as proposed (``proposed_fraction``) and how far those were from the exact
        landmarks (``proposed_error_mm``).
    """
    rs = retractions_of(surgeries)
    n = len(rs)
    ok = sum(bool(r["rating"]["success"]) for r in rs)
    lo, hi = wilson_interval(ok, n)
    paper = PAPER_SURGERIES[scenario]
    p_lo, p_hi = wilson_interval(paper["successful"], paper["retractions"])
    times = np.array([r["predict_ms"] for r in rs]) if rs else np.zeros(0)
    by_class = {c: [r for r in rs if r["next_class"] == c] for c in CLASSES}
    return {
        "scenario": scenario,
        "surgeries": len(surgeries),
        "retractions": n,
        "classes": {c: len(v) for c, v in by_class.items()},
        "successful_by_class": {
            c: sum(bool(r["rating"]["success"]) for r in v) for c, v in by_class.items()
        },
        "successful": ok,
        "success_rate": ok / n if n else None,
        "wilson_95": [lo, hi],
        "paper": {
            **paper,
            "success_rate": paper["successful"] / paper["retractions"],
            "wilson_95": [p_lo, p_hi],
        },
        "predict_ms": {
            "mean": float(times.mean()) if n else None,
            "median": float(np.median(times)) if n else None,
            "p95": float(np.percentile(times, 95)) if n else None,
            "max": float(times.max()) if n else None,
        },
        "stop_reasons": dict(Counter(r["stop_reason"] for r in rs)),
        "faults": dict(Counter(r["fault"] for r in rs if r["fault"])),
        "failed_parts": {p: sum(p in r["rating"]["failed"] for r in rs) for p in PARTS},
        "click_rounds_mean": float(np.mean([r["click_rounds"] for r in rs])) if n else None,
        **landmark_summary(rs),
        "refused_out_of_distribution": sum(
            r["stop_reason"] == "refused" and not r["in_distribution"] for r in rs
        ),
        "refused": sum(r["stop_reason"] == "refused" for r in rs),
        "separated": sum(bool(s["separated"]) for s in surgeries),
        "errors": [s["error"] for s in surgeries if s["error"]],
        "retractions_per_surgery": [len(s["retractions"]) for s in surgeries],
        "simulated_seconds": float(sum(s["simulated_seconds"] for s in surgeries)),
        "wall_seconds": float(sum(s["wall_seconds"] for s in surgeries)),
    }


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def _ci(ci: Sequence[float]) -> str:
    return f"{100 * ci[0]:.0f}–{100 * ci[1]:.0f} %"


def render_markdown(
    summaries: Mapping[str, Mapping[str, Any]],
    results: Mapping[str, Sequence[Mapping[str, Any]]],
    config: TrialConfig,
    models: Mapping[str, str],
    wall_seconds: float,
    command: str,
    workers: int,
) -> str:
    """``report.md`` (see the module docstring)."""
    lines = [
        "# Simulated surgeries with the robotic assistance",
        "",
        f"`{command}` — seed {config.seed}, {config.surgeries} surgeries per scenario, "
        f"{workers} worker process(es), {wall_seconds / 60:.1f} min wall time.",
        "",
        "Models: " + "; ".join(f"{s}: `{m}`" for s, m in models.items()) + ".",
        "",
        "## Results beside the paper's (Sec. IV.B)",
        "",
        "| scenario | surgeries | retractions (left / middle / right) | successful | "
        "success rate (95 % Wilson CI) | paper: retractions (l / m / r), successful, rate (CI) |",
        "|---|---|---|---|---|---|",
    ]
    for scenario, s in summaries.items():
        c, p = s["classes"], s["paper"]
        pc = p["classes"]
        lines.append(
            f"| {scenario} | {s['surgeries']} | {s['retractions']} ({c['left']} / "
            f"{c['middle']} / {c['right']}) | {s['successful']} | {_pct(s['success_rate'])} "
            f"({_ci(s['wilson_95'])}) | {p['retractions']} ({pc['left']} / {pc['middle']} / "
            f"{pc['right']}), {p['successful']}, {_pct(p['success_rate'])} "
            f"({_ci(p['wilson_95'])}) |"
        )
    lines += [
        "",
        "Successful retractions per class of the next dissection point:",
        "",
        "| scenario | left | middle | right |",
        "|---|---|---|---|",
    ]
    for scenario, s in summaries.items():
        cells = [f"{s['successful_by_class'][k]} / {s['classes'][k]}" for k in CLASSES]
        lines.append(f"| {scenario} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Prediction time (features, network, ProMP, envelope check; one CPU thread)",
        "",
        "| scenario | mean | median | 95th percentile | max | paper (mean) |",
        "|---|---|---|---|---|---|",
    ]
    for scenario, s in summaries.items():
        t = s["predict_ms"]
        if t["mean"] is None:
            continue
        lines.append(
            f"| {scenario} | {t['mean']:.1f} ms | {t['median']:.1f} ms | {t['p95']:.1f} ms | "
            f"{t['max']:.1f} ms | {s['paper']['predict_ms']} ms |"
        )
    rounds = ", ".join(
        f"{k} {s['click_rounds_mean']:.2f}"
        for k, s in summaries.items()
        if s["click_rounds_mean"] is not None
    )
    lines += [
        "",
        "Landmark selection takes no time here (a simulated surgeon clicks); the paper's "
        "surgeon took 44 s (phantom) and 64 s (ex vivo) on average.  A scene the model's "
        f"envelope check refuses is clicked again (at most {config.surgeon.click_rounds} "
        f"rounds); mean rounds: {rounds}.",
    ]
    if config.landmarks == "proposed":
        lines += [
            "",
            "## Proposed landmarks",
            "",
            "The landmarks came from the landmark proposal (`dkmp.perception.proposal`, geometric, "
            "on the "
            "camera's cloud and segmentation): those proposed with a confidence of at least "
            f"{config.confidence_threshold:.2f} were taken as proposed, the simulated surgeon "
            "clicked the others; from a surgery's second retraction on, the start confirmed at "
            "an executed retraction is carried over.  A refused round is clicked anew in full "
            "(5 clicks).",
            "",
            "| scenario | clicks per retraction, first round (mean; all five: 5) | retractions "
            "with 0 / 1 / 2 / 3 / 4 / 5 first-round clicks | with the re-click rounds (mean) | "
            "without a click | executed as proposed: " + " / ".join(LANDMARK_NAMES) + " |",
            "|---|---|---|---|---|---|",
        ]
        for scenario, s in summaries.items():
            if s["clicks_mean"] is None:
                continue
            frac = " / ".join(_pct(s["proposed_fraction"][n]) for n in LANDMARK_NAMES)
            hist = " / ".join(str(c) for c in s["clicks_first_round_histogram"])
            lines.append(
                f"| {scenario} | {s['clicks_first_round_mean']:.2f} | {hist} | "
                f"{s['clicks_mean']:.2f} | {s['retractions_without_click']} of "
                f"{s['retractions']} | {frac} |"
            )
        lines += [
            "",
            "Error of the proposed landmarks the surgeon accepted, from the exact ones "
            "(median / max, mm): "
            + "; ".join(
                f"{scenario}: "
                + ", ".join(
                    f"{n} {e['median_mm']:.1f} / {e['max_mm']:.1f}"
                    for n, e in s["proposed_error_mm"].items()
                    if e["n"]
                )
                for scenario, s in summaries.items()
            )
            + ".",
        ]
    lines += [
        "",
        "## How the retractions ended (executor stop reasons)",
        "",
        "| stop reason | " + " | ".join(summaries) + " | meaning |",
        "|---|" + "---|" * len(summaries) + "---|",
    ]
    reasons = sorted({r for s in summaries.values() for r in s["stop_reasons"]})
    for reason in reasons:
        counts = " | ".join(str(s["stop_reasons"].get(reason, 0)) for s in summaries.values())
        lines.append(f"| {reason} | {counts} | {STOP_REASONS.get(reason, '')} |")
    faults = sorted({f for s in summaries.values() for f in s["faults"]})
    if faults:
        lines += ["", "Faults (each a safe hold; counted as failed retractions):", ""]
        for f in faults:
            counts = ", ".join(f"{k} {s['faults'].get(f, 0)}" for k, s in summaries.items())
            lines.append(f"- `{f}`: {counts}")
    lines += [
        "",
        "## The rating (in place of the clinical expert's)",
        "",
        "A retraction succeeds when every part holds (`dkmp.assist.rating`):",
        "",
    ]
    rule = config.rating
    d = rule.direction
    lines += [
        f"- **cranial**: executed displacement d_y >= {d.min_cranial * MM:.0f} mm;",
        f"- **ventral**: d_z >= {d.min_ventral * MM:.0f} mm;",
        f"- **lateral**: left next point: d_x >= {d.lateral * MM:.0f} mm (pulled right); right: "
        f"d_x <= -{d.lateral * MM:.0f} mm; middle: |d_x| < {d.lateral * MM:.0f} mm;",
        "- **tension** at the next dissection point: the attachment's force there when the "
        f"retraction stops >= {rule.min_tension_fraction:g} x the simulated demonstrators' "
        "median (" + ", ".join(f"{k} {rule.min_tension(k):.3f} N" for k in summaries) + ");",
        f"- **force_limit**: peak wrist force <= limit + {100 * rule.force_tolerance_fraction:g}"
        " %;",
        f"- **penetration** of the wall into the liver <= {rule.max_penetration * MM:g} mm;",
        "- **completed**: stopped at the force limit or at the end of the continuation (not a "
        "fault, a refusal or a surgeon's stop).",
        "",
        "Retractions failing each part (a retraction may fail several):",
        "",
        "| part | " + " | ".join(summaries) + " |",
        "|---|" + "---|" * len(summaries),
    ]
    for part in PARTS:
        counts = " | ".join(str(s["failed_parts"][part]) for s in summaries.values())
        lines.append(f"| {part} | {counts} |")
    lines += [
        "",
        "## Surgeries",
        "",
        "| scenario | surgery | specimen | retractions | successful | dissection reached | "
        "separated | simulated time | wall time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, surgeries in results.items():
        for s in surgeries:
            ok = sum(bool(r["rating"]["success"]) for r in s["retractions"])
            err = f" (stopped: {s['error']})" if s["error"] else ""
            lines.append(
                f"| {scenario} | {s['surgery']} | {s['specimen']} | {len(s['retractions'])} | "
                f"{ok} | {100 * s['final_progress']:.0f} % | "
                f"{'yes' if s['separated'] else 'no'}{err} | {s['simulated_seconds']:.0f} s | "
                f"{s['wall_seconds']:.0f} s |"
            )
    lines += ["", "## Figures", ""]
    for scenario in results:
        lines += [
            f"![Fig.-5-style view, {scenario}](figures/fig5-{scenario}.png)",
            "",
            f"![Force over time, {scenario}](figures/timeline-{scenario}.png)",
            "",
        ]
    lines += [
        "## Every retraction",
        "",
        "d: executed displacement (mm, scene frame: x lateral, y cranial, z ventral); T: "
        "tension at the next point (N); pen.: deepest penetration (mm).  The full records are "
        "in `trial.json` and `outcomes/`.",
        "",
        "| scenario | surgery | # | class | s | clicks | stop | F end (N) | F peak (N) | d (mm) "
        "| T (N) | pen. (mm) | failed parts | success |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, surgeries in results.items():
        for s in surgeries:
            for r in s["retractions"]:
                disp = ", ".join(f"{v * MM:.0f}" for v in r["displacement_m"])
                stop = r["stop_reason"] + (f" ({r['fault']})" if r["fault"] else "")
                f_end = r["final_force_N"]
                f_end = "–" if f_end is None or not math.isfinite(f_end) else f"{f_end:.2f}"
                clicks = r.get("clicks", 5 * r["click_rounds"])
                lines.append(
                    f"| {scenario} | {s['surgery']} | {r['retraction']} | {r['next_class']} | "
                    f"{r['next_s']:.2f} | {clicks} | {stop} | {f_end} | {r['peak_force_N']:.2f} | "
                    f"{disp} | "
                    f"{r['tension_N']:.3f} | {r['max_penetration_m'] * MM:.2f} | "
                    f"{', '.join(r['rating']['failed']) or '–'} | "
                    f"{'yes' if r['rating']['success'] else 'no'} |"
                )
    return "\n".join(lines) + "\n"


def write_report(
    directory: str | os.PathLike,
    results: Mapping[str, Sequence[Mapping[str, Any]]],
    config: TrialConfig,
    models: Mapping[str, str],
    wall_seconds: float,
    command: str = "dkmp trial",
    workers: int = 1,
) -> dict[str, Any]:
    """Write the report of a trial into ``directory`` (existing, empty; see the module
    docstring).

    Parameters
    ----------
    directory : path-like
    results : dict of str to list of dict
        Scenario → surgeries, as :func:`dkmp.assist.trial.run_trial` returns them.
    config : TrialConfig
    models : dict of str to str
        Scenario → the model used (for the record).
    wall_seconds : float
        Wall time of the whole trial.
    command, workers
        For the record.

    Returns
    -------
    dict
        The summaries per scenario (as in ``trial.json``).
    """
    out = Path(directory)
    (out / "figures").mkdir(exist_ok=True)
    (out / "outcomes").mkdir(exist_ok=True)
    summaries = {scenario: summarize(scenario, s) for scenario, s in results.items()}
    surgeries_json = {}
    for scenario, surgeries in results.items():
        kept = []
        for s in surgeries:
            files = []
            for r, outcome in zip(s["retractions"], s["outcomes"]):
                name = f"outcomes/{scenario}-s{s['surgery']:02d}-r{r['retraction']:02d}.json.gz"
                text = json.dumps(finite(outcome), separators=(",", ":"), allow_nan=False)
                # mtime 0: the same trial gives the same bytes.
                (out / name).write_bytes(gzip.compress(text.encode() + b"\n", mtime=0))
                files.append(name)
            kept.append(
                {
                    **{k: v for k, v in s.items() if k not in ("outcomes", "retractions")},
                    "retractions": [
                        {**r, "outcome_file": name} for r, name in zip(s["retractions"], files)
                    ],
                }
            )
        surgeries_json[scenario] = kept
        plot_fig5(surgeries, out / "figures" / f"fig5-{scenario}.png", scenario)
        plot_timelines(surgeries, out / "figures" / f"timeline-{scenario}.png", scenario)
    record = {
        "format": "dkmp-trial",
        "format_version": 1,
        "command": command,
        "workers": workers,
        "wall_seconds": wall_seconds,
        "models": dict(models),
        "config": config.to_dict(),
        "units": {"position": "m", "force": "N", "time": "s", "frame": "scene"},
        "summary": summaries,
        "surgeries": surgeries_json,
    }
    text = json.dumps(finite(record), indent=1, allow_nan=False)
    (out / "trial.json").write_text(text + "\n")
    (out / "report.md").write_text(
        render_markdown(summaries, results, config, models, wall_seconds, command, workers)
    )
    return summaries


# ---------------------------------------------------------------------------------------------
# Figures


def plot_fig5(
    surgeries: Sequence[Mapping[str, Any]], path: str | os.PathLike, scenario: str
) -> None:
    """Fig.-5-style view from above of every retraction of one scenario: the dissection line
    (grey), the next point (x) and the executed path (solid: successful, dotted: failed; thin
    dashed: the prediction), coloured by the class of the next point; right, the same paths
    from their grasp with the lateral band of the direction rule."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, (ax, ax_d) = plt.subplots(1, 2, figsize=(10.5, 5.0), dpi=150)
    for r in retractions_of(surgeries):
        colour = CLASS_COLOURS[r["next_class"]]
        line = np.asarray(r["dissection_line"]) * MM
        ax.plot(line[:, 0], line[:, 1], color="0.6", lw=2.5, alpha=0.18, solid_capstyle="round")
        marks = np.asarray(r["landmarks_exact"]) * MM
        ax.plot(marks[3, 0], marks[3, 1], "x", color=colour, ms=4)
        pred = np.asarray(r["trajectory_scene"]) * MM
        ax.plot(pred[:, 0], pred[:, 1], "--", color=colour, lw=0.6, alpha=0.5)
        path_xy = np.asarray(r["executed_scene"]).reshape(-1, 3) * MM
        style = "-" if r["rating"]["success"] else ":"
        if len(path_xy):
            ax.plot(path_xy[:, 0], path_xy[:, 1], style, color=colour, lw=1.4)
            ax.plot(path_xy[0, 0], path_xy[0, 1], "o", color="k", ms=1.8)
            rel = path_xy - path_xy[0]
            ax_d.plot(rel[:, 0], rel[:, 1], style, color=colour, lw=1.2)
    lateral = 10.0
    ax_d.axvspan(-lateral, lateral, color="0.85", alpha=0.5, lw=0)
    ax_d.axhline(5.0, color="0.5", lw=0.6, ls="--")
    handles = [
        Line2D([], [], color=c, lw=2, label=f"next point {k}") for k, c in CLASS_COLOURS.items()
    ]
    handles += [
        Line2D([], [], color="k", lw=1.4, label="executed, successful"),
        Line2D([], [], color="k", lw=1.4, ls=":", label="executed, failed"),
        Line2D([], [], color="k", lw=0.6, ls="--", label="predicted"),
        Line2D([], [], color="0.6", lw=2.5, alpha=0.4, label="dissection line"),
    ]
    ax.legend(handles=handles, fontsize=6.5, loc="best")
    n = len(retractions_of(surgeries))
    ax.set_title(
        f"{scenario}: {n} retractions in {len(surgeries)} surgeries, view from above", fontsize=9
    )
    ax.set_xlabel("x, lateral (mm)")
    ax.set_ylabel("y, cranial (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax_d.set_title(
        "from the grasp (grey band: middle |dx| < 10 mm; dashed: cranial 5 mm)", fontsize=8
    )
    ax_d.set_xlabel("dx, lateral (mm)")
    ax_d.set_ylabel("dy, cranial (mm)")
    ax_d.set_aspect("equal", adjustable="datalim")
    ax_d.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def plot_timelines(
    surgeries: Sequence[Mapping[str, Any]], path: str | os.PathLike, scenario: str
) -> None:
    """One row per surgery: the measured force over simulation time during each retraction
    (coloured by class), the force limit, the cuts (grey ticks) and each retraction's verdict
    (✓ successful, ✗ failed, with the letters of the failed parts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = max(1, len(surgeries))
    fig, axes = plt.subplots(rows, 1, figsize=(10, 1.9 * rows + 0.4), dpi=130, squeeze=False)
    for ax, s in zip(axes[:, 0], surgeries):
        limit = None
        top = 0.0
        for r in s["retractions"]:
            limit = r["force_limit_N"]
            t = np.asarray(r["times"])
            f = np.asarray(r["force_magnitude_N"])
            colour = CLASS_COLOURS[r["next_class"]]
            if len(t):
                ax.plot(t, f, color=colour, lw=1.1)
                top = max(top, float(f.max()))
                x = float(t[-1])
            else:
                x = r["cuts"][0]["time_s"] if r.get("cuts") else 0.0
            verdict = (
                "✓"
                if r["rating"]["success"]
                else "✗" + "".join(PART_LETTERS[p] for p in r["rating"]["failed"])
            )
            ax.annotate(
                verdict,
                (x, limit * 1.04 if limit else 0.0),
                fontsize=8,
                ha="center",
                color="#2ca02c" if r["rating"]["success"] else "#d62728",
            )
            for c in r.get("cuts", []):
                ax.axvline(c["time_s"], color="0.45", lw=0.6, alpha=0.7)
        if limit is not None:
            ax.axhline(limit, color="#d62728", ls="--", lw=0.8)
            ax.set_ylim(0, max(limit, top) * 1.22)
        end = "separated" if s["separated"] else f"{100 * s['final_progress']:.0f} % dissected"
        ax.set_title(
            f"{scenario} surgery {s['surgery']} ({s['specimen']}): "
            f"{len(s['retractions'])} retractions, {end}",
            fontsize=8,
        )
        ax.set_ylabel("|F| (N)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(
        "simulation time (s); grey lines: cuts; red dashed: force limit; ✗ and the failed "
        "parts: C cranial, V ventral, L lateral, T tension, F force limit, P penetration, "
        "X not completed",
        fontsize=7,
    )
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
