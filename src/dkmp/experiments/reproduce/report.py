"""The markdown report of a reproduction: Table I, direction success, inference time, the
oracle, DKMP's endpoint region, Fig. 4, and where our numbers agree with the paper's.

Everything here reads the summary that :func:`dkmp.experiments.reproduce.run_reproduction`
writes to ``metrics.json`` (and the paper's numbers of :mod:`.config`); the comparisons are
computed from it, not written by hand.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dkmp.experiments.methods import ORACLE
from dkmp.experiments.reproduce.config import (
    EXACT_ROW,
    PAPER_IMAGE_SIZE,
    PAPER_INFERENCE_MS,
    PAPER_SUCCESS,
    PAPER_TABLE,
    PAPER_TEST_SIZES,
    SCENARIOS,
    SETTINGS,
)

#: A difference within this fraction of two standard errors is flagged as borderline.
BORDERLINE = 0.1
#: Ratio of cross-domain to in-domain endpoint error above which we call the paper's
#: degradation under domain shift reproduced (the paper's own ratio is 3.7).
DEGRADATION_SEEN = 1.5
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

#: What the report says of the data, by the name of their source.
SOURCE_DESCRIPTIONS = {
    "sim": "Simulated data (MuJoCo scene, scripted expert, `dkmp.sim`) stands in for the "
    "paper's phantom and ex vivo livers; see the README for what that simplifies.",
    "toy": "**Analytic toy data** (`dkmp.data.synthetic`: no physics, a linear-spring force, a "
    "flat "
    "drawing for the image), not the simulator: these numbers say that the code works, not how "
    "the methods do on tissue.",
}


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
            f"{deep['image_size']} × {deep['image_size']} pixels instead of the paper's "
            f"{PAPER_IMAGE_SIZE} × {PAPER_IMAGE_SIZE} image, and trains its autoencoder for at "
            f"most {deep['autoencoder_epochs']} "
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
