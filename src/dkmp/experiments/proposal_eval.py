"""How good the proposed landmarks are, and what they do to DKMP: ``python -m
dkmp.experiments.proposal_eval``.

On a simulated dataset (which stores the exact landmarks, the clicked ones, the point cloud and
the segmentation of every scene) this measures

* the proposal error of each landmark against ``landmarks_exact`` (median and 95th percentile,
  mm) -- of all proposals, of the confident ones (at or above the threshold) and, for
  comparison, of the simulated surgeon's clicks (``landmarks``); over every scene of the file
  (the proposer learns nothing, so it needs no held-out split);
* how many landmarks per scene fall below the confidence threshold: the clicks the surgeon
  still makes, per scene alone and with the start carried over within a surgery (the liver bed
  does not move: the start confirmed at the first retraction of a surgery -- proposed if
  confident, clicked otherwise -- is known at the later ones);
* DKMP's endpoint error and direction success on the test split with the exact, the clicked and
  the proposed landmarks (as proposed; with the low-confidence ones clicked; and with the start
  carried over as well).

Usage::

    python -m dkmp.experiments.proposal_eval --data phantom.h5 --model MODEL [--out report.json]

The simulated scene's camera is read from the dataset's metadata (``metadata["camera"]``, as
``dkmp simulate`` writes it); a dataset without it has no way to map its segmentation onto the
cloud and is refused with an error.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.errors import DatasetError, DkmpError, InputError
from dkmp.landmarks import LANDMARK_NAMES, START, validate_landmarks
from dkmp.perception.proposal import (
    DEFAULT_CONFIDENCE_THRESHOLD,
    GeometricProposer,
    LandmarkProposer,
    Proposal,
)

MM = 1000.0
#: The paper's time for clicking the five landmarks per retraction (s), by scenario.
PAPER_CLICK_SECONDS = {"phantom": 44.0, "ex-vivo": 64.0}


def camera_from_metadata(metadata: dict[str, Any]):
    """The simulated camera a dataset was made with, from its metadata; None without one.

    Parameters
    ----------
    metadata : dict
        :attr:`dkmp.data.DemonstrationSet.metadata`; ``dkmp simulate`` stores the camera as
        ``metadata["camera"]`` (the fields of :class:`dkmp.sim.camera.CameraConfig`).

    Returns
    -------
    dkmp.sim.camera.CameraConfig or None

    Raises
    ------
    DatasetError
        ``metadata["camera"]`` is there but does not describe a camera.
    """
    raw = metadata.get("camera") if isinstance(metadata, dict) else None
    if raw is None:
        return None
    from dkmp.sim.camera import CameraConfig
    from dkmp.sim.stereo import StereoNoise

    try:
        fields = dict(raw)
        noise = fields.pop("noise", None)
        for key in ("position", "target", "image_roi"):
            if key in fields:
                fields[key] = tuple(fields[key])
        camera = CameraConfig(**fields)
        if noise is not None:
            camera = replace(camera, noise=StereoNoise(**dict(noise)))
        return camera
    except (TypeError, ValueError) as exc:
        raise DatasetError(
            f"metadata 'camera': does not describe a camera ({type(exc).__name__}: {exc})"
        ) from None


def scene_labels(demo) -> np.ndarray | None:
    """The demonstration's segmentation image, or None if it has none (or it was not read)."""
    seg = demo.segmentation
    if seg is None or np.asarray(seg).size == 0:
        return None
    return seg


@dataclass(frozen=True)
class ProposalRun:
    """The proposals for a list of scenes.

    Attributes
    ----------
    proposals : list of Proposal
        One per scene, without anything carried over.
    carried : list of Proposal
        The same with the start carried over within each surgery (equal to ``proposals`` for
        a surgery's first scene, or where the dataset does not say which surgery a scene is
        from).
    seconds : float
        Mean time of one proposal (s).
    """

    proposals: list[Proposal]
    carried: list[Proposal]
    seconds: float


def run_proposer(
    demos: Sequence,
    camera,
    proposer: LandmarkProposer | None = None,
    everything: Sequence | None = None,
) -> ProposalRun:
    """Propose the landmarks of every scene in ``demos``.

    Parameters
    ----------
    demos : sequence of Demonstration
        Scenes with their point cloud and segmentation.
    camera : Camera or None
    proposer : LandmarkProposer, optional
        Default :class:`~dkmp.perception.proposal.GeometricProposer`.
    everything : sequence of Demonstration, optional
        Where to find each surgery's first scene (default ``demos``); a scene's surgery and
        step are ``extra["episode"]`` and ``extra["step"]`` as the simulator stores them.

    Returns
    -------
    ProposalRun
    """
    proposer = proposer if proposer is not None else GeometricProposer()
    everything = list(everything) if everything is not None else list(demos)
    start = time.perf_counter()
    proposals = [proposer.propose(d.point_cloud, scene_labels(d), camera) for d in demos]
    seconds = (time.perf_counter() - start) / max(len(demos), 1)
    firsts = {
        d.extra.get("episode"): d
        for d in everything
        if d.extra.get("step") == 0 and d.extra.get("episode") is not None
    }
    known_start: dict[Any, np.ndarray] = {}
    carried = []
    for d, p in zip(demos, proposals, strict=True):
        episode, step = d.extra.get("episode"), d.extra.get("step")
        first = firsts.get(episode)
        if first is None or step in (None, 0):
            carried.append(p)
            continue
        if episode not in known_start:
            q = proposer.propose(first.point_cloud, scene_labels(first), camera)
            qs = q["start"]
            confirmed = qs.position is not None and qs.confidence >= q.threshold
            known_start[episode] = qs.position if confirmed else first.landmarks[START]
        carried.append(
            proposer.propose(
                d.point_cloud, scene_labels(d), camera, known={"start": known_start[episode]}
            )  # type: ignore[call-arg]
        )
    return ProposalRun(proposals, carried, seconds)


def _stats(errors_mm: np.ndarray) -> dict[str, float | int | None]:
    e = np.asarray(errors_mm, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"n": 0, "median_mm": None, "p95_mm": None}
    return {
        "n": int(e.size),
        "median_mm": round(float(np.median(e)), 2),
        "p95_mm": round(float(np.percentile(e, 95)), 2),
    }


def proposal_errors(demos: Sequence, proposals: Sequence[Proposal]) -> dict[str, Any]:
    """Errors of the proposals and of the clicks against the exact landmarks, per landmark.

    Returns
    -------
    dict
        ``{name: {"all": stats, "confident": stats, "clicked": stats, "proposed": n,
        "by_source": {source: stats}}}`` with stats ``{"n", "median_mm", "p95_mm"}``.
    """
    exact = np.stack([_exact(d) for d in demos])
    clicked = np.stack([d.landmarks for d in demos])
    pos = np.stack([p.positions for p in proposals])
    conf = np.stack([p.confidences for p in proposals])
    threshold = proposals[0].threshold if proposals else DEFAULT_CONFIDENCE_THRESHOLD
    err = np.linalg.norm(pos - exact, axis=2) * MM  # NaN where nothing was proposed
    err_click = np.linalg.norm(clicked - exact, axis=2) * MM
    out: dict[str, Any] = {}
    for k, name in enumerate(LANDMARK_NAMES):
        ok = conf[:, k] >= threshold
        sources = np.array([p.landmarks[k].source for p in proposals])
        out[name] = {
            "all": _stats(err[:, k]),
            "confident": _stats(err[ok, k]),
            "clicked": _stats(err_click[:, k]),
            "by_source": {s: _stats(err[sources == s, k]) for s in sorted(set(sources))},
        }
    return out


def corrections(proposals: Sequence[Proposal]) -> dict[str, Any]:
    """Landmarks per scene below the threshold (the clicks the surgeon makes).

    Returns
    -------
    dict
        ``mean`` per scene, ``histogram`` (scenes with 0..5 corrections), ``per_landmark``
        (fraction of scenes where that landmark is clicked), ``none_needed`` (fraction of
        scenes with no click at all).
    """
    low = np.array([[n in p.low_confidence() for n in LANDMARK_NAMES] for p in proposals])
    counts = low.sum(axis=1)
    return {
        "mean": round(float(counts.mean()), 3),
        "histogram": [int((counts == c).sum()) for c in range(len(LANDMARK_NAMES) + 1)],
        "per_landmark": {
            n: round(float(low[:, k].mean()), 3) for k, n in enumerate(LANDMARK_NAMES)
        },
        "none_needed": round(float((counts == 0).mean()), 3),
    }


def _exact(demo) -> np.ndarray:
    if demo.landmarks_exact is None:
        raise DatasetError(
            "a scene has no 'landmarks_exact': the proposal error needs a simulated dataset"
        )
    return demo.landmarks_exact


def workflow_landmarks(demo, proposal: Proposal, clicked_when: str) -> tuple[np.ndarray, int]:
    """The landmarks DKMP gets for one scene with a proposal.

    Parameters
    ----------
    demo : Demonstration
    proposal : Proposal
    clicked_when : {"missing", "low"}
        Which proposed landmarks the surgeon's clicks (``demo.landmarks``) replace: only
        those without a position (``"missing"``: the proposal as it is), or every one below
        the threshold (``"low"``: the workflow).

    Returns
    -------
    landmarks : ndarray, shape (5, 3)
    clicked : int
        How many came from the clicks (all five when the proposed set is invalid).
    """
    pos = proposal.positions
    if clicked_when == "low":
        replace_mask = np.array([n in proposal.low_confidence() for n in LANDMARK_NAMES])
    else:
        replace_mask = ~np.isfinite(pos).all(axis=1)
    pos[replace_mask] = demo.landmarks[replace_mask]
    try:
        validate_landmarks(pos)
    except InputError:
        return demo.landmarks.copy(), len(LANDMARK_NAMES)
    return pos, int(replace_mask.sum())


def dkmp_comparison(policy, demos: Sequence, run: ProposalRun) -> dict[str, Any]:
    """DKMP's Table-I numbers on ``demos`` with exact, clicked and proposed landmarks.

    Returns
    -------
    dict
        Per variant (``exact``, ``clicked``, ``proposed``, ``proposed_low_clicked``,
        ``proposed_low_clicked_start_carried``): the metrics of
        :func:`dkmp.model.metrics.evaluate_trajectories` (endpoint mm, trajectory mm, direction
        success) and, for the proposed ones, how many landmarks came from clicks.
    """
    from dkmp.model.metrics import evaluate_trajectories

    variants: dict[str, tuple[list[np.ndarray], int]] = {
        "exact": ([_exact(d) for d in demos], 0),
        "clicked": ([d.landmarks for d in demos], len(demos) * len(LANDMARK_NAMES)),
    }
    for name, props, when in (
        ("proposed", run.proposals, "missing"),
        ("proposed_low_clicked", run.proposals, "low"),
        ("proposed_low_clicked_start_carried", run.carried, "low"),
    ):
        rows = [workflow_landmarks(d, p, when) for d, p in zip(demos, props, strict=True)]
        variants[name] = ([r[0] for r in rows], sum(r[1] for r in rows))
    out = {}
    n_steps = policy.config.n_steps
    for name, (landmarks, n_clicked) in variants.items():
        scenes = [replace(d, landmarks=lm) for d, lm in zip(demos, landmarks, strict=True)]
        pred = policy.predict(np.stack(landmarks), n_steps).mean
        metrics = evaluate_trajectories(pred, scenes).to_dict()
        metrics = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in metrics.items()}
        out[name] = {**metrics, "landmarks_clicked": int(n_clicked)}
    return out


def evaluate(
    dataset, policy=None, split: str = "test", proposer: LandmarkProposer | None = None
) -> dict[str, Any]:
    """The whole report for one dataset (see the module docstring).

    Parameters
    ----------
    dataset : DemonstrationSet
        Read with images and point clouds; simulated (``landmarks_exact``).
    policy : DKMPPolicy, optional
        Without one, the DKMP comparison is left out.
    split : str
        Split of the DKMP comparison.
    proposer : LandmarkProposer, optional

    Returns
    -------
    dict
        JSON-ready.
    """
    demos = list(dataset.demos)
    if not demos:
        raise DatasetError("the dataset holds no demonstrations")
    if any(d.point_cloud.shape[0] == 0 for d in demos):
        raise DatasetError("the point clouds were not read (read_dataset(point_clouds=True))")
    camera = camera_from_metadata(dataset.metadata)
    if camera is None and any(scene_labels(d) is not None for d in demos):
        raise DatasetError(
            "the metadata has no 'camera' (as dkmp simulate writes it) to map the "
            "segmentation images onto the point clouds"
        )
    run = run_proposer(demos, camera, proposer)
    scenario = demos[0].scenario
    corr = corrections(run.proposals)
    corr_carried = corrections(run.carried)
    paper = PAPER_CLICK_SECONDS.get(scenario)
    report: dict[str, Any] = {
        "scenario": scenario,
        "n_scenes": len(demos),
        "threshold": run.proposals[0].threshold,
        "labels_from": run.proposals[0].labels_from,
        "proposal_seconds": round(run.seconds, 4),
        "proposal_error": proposal_errors(demos, run.proposals),
        "corrections": corr,
        "corrections_start_carried": corr_carried,
        "paper_click_seconds": paper,
        "click_seconds_if_proportional": None
        if paper is None
        else {
            "per_scene": round(paper * corr["mean"] / len(LANDMARK_NAMES), 1),
            "start_carried": round(paper * corr_carried["mean"] / len(LANDMARK_NAMES), 1),
        },
    }
    if policy is not None:
        test = dataset.subset(split)
        if not test:
            raise DatasetError(f"the split {split!r} holds no demonstrations")
        index = {id(d): k for k, d in enumerate(demos)}
        picked = [index[id(d)] for d in test]
        sub = ProposalRun(
            [run.proposals[k] for k in picked], [run.carried[k] for k in picked], run.seconds
        )
        report["dkmp_split"] = split
        report["dkmp"] = dkmp_comparison(policy, test, sub)
    return report


def markdown(report: dict[str, Any]) -> str:
    """The report as markdown tables (millimetres)."""

    def cell(s: dict[str, Any]) -> str:
        if not s["n"]:
            return "–"
        return f"{s['median_mm']:.1f} / {s['p95_mm']:.1f} (n={s['n']})"

    lines = [
        f"Landmark proposal on {report['n_scenes']} simulated {report['scenario']} scenes "
        f"(labels from {report['labels_from']}, threshold {report['threshold']:.2f}, "
        f"{report['proposal_seconds'] * 1000:.0f} ms per scene)",
        "",
        "| landmark | proposed, all: median / p95 mm | proposed, confident | clicked | "
        "left to the surgeon |",
        "|---|---|---|---|---|",
    ]
    per = report["corrections"]["per_landmark"]
    for name in LANDMARK_NAMES:
        e = report["proposal_error"][name]
        lines.append(
            f"| {name} | {cell(e['all'])} | {cell(e['confident'])} | {cell(e['clicked'])} | "
            f"{per[name] * 100:.0f} % |"
        )
    c, cc = report["corrections"], report["corrections_start_carried"]
    lines += [
        "",
        f"Clicks per scene (landmarks below the threshold): {c['mean']:.2f} of 5 "
        f"(scenes with 0..5 clicks: {c['histogram']}); with the start carried over within a "
        f"surgery: {cc['mean']:.2f} (histogram {cc['histogram']}).",
    ]
    t = report.get("click_seconds_if_proportional")
    if t is not None:
        lines.append(
            f"The paper's surgeons took {report['paper_click_seconds']:.0f} s for five clicks; "
            f"if the time scales with the clicks: {t['per_scene']:.0f} s per scene, "
            f"{t['start_carried']:.0f} s with the start carried over."
        )
    if "dkmp" in report:
        lines += [
            "",
            f"DKMP on the {report['dkmp_split']} split:",
            "",
            "| landmarks | endpoint mm (mean ± std) | trajectory mm | direction success | "
            "landmarks clicked |",
            "|---|---|---|---|---|",
        ]
        for name, m in report["dkmp"].items():
            lines.append(
                f"| {name.replace('_', ' ')} | {m['endpoint_mm']:.1f} ± {m['endpoint_std_mm']:.1f} "
                f"| {m['trajectory_mm']:.1f} ± {m['trajectory_std_mm']:.1f} | "
                f"{m['success_rate'] * 100:.0f} % | {m['landmarks_clicked']} of "
                f"{m['n'] * len(LANDMARK_NAMES)} |"
            )
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    from dkmp._validate import path_type

    p = argparse.ArgumentParser(
        prog="python -m dkmp.experiments.proposal_eval",
        description="Measure the landmark proposer on a simulated dataset: proposal error per "
        "landmark against the exact landmarks, the clicks left to the surgeon, and DKMP's "
        "endpoint error and direction success with proposed, clicked and exact landmarks.",
    )
    p.add_argument("--data", type=path_type, required=True, help="simulated dataset (.h5)")
    p.add_argument("--model", type=path_type, help="DKMP model directory (for the comparison)")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--out", type=path_type, help="write the report as JSON here")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the evaluation; returns the exit status (0 done, 1 a bad input)."""
    from dkmp._io import Output, check_outputs, require_input, write_json
    from dkmp.data import read_dataset
    from dkmp.errors import about
    from dkmp.model.policy import load_policy

    args = build_parser().parse_args(argv)
    try:
        data = require_input("--data", args.data)
        inputs: dict[str, Path] = {"--data": data}
        if args.model is not None:
            inputs["--model"] = require_input("--model", args.model, "directory")
        if args.out is not None:
            check_outputs([Output("--out", args.out)], inputs, args.force)
        policy = load_policy(args.model, "--model") if args.model is not None else None
        with about("--data", data):
            dataset = read_dataset(data)
            report = evaluate(dataset, policy, args.split)
        report = {
            "data": str(data),
            "model": None if args.model is None else str(args.model),
            **report,
        }
        if args.out is not None:
            write_json(args.out, report, force=args.force)
    except DkmpError as exc:
        print(f"proposal_eval: error: {exc.cli_message()}", file=sys.stderr)
        return 1
    sys.stdout.write(markdown(report))
    if args.out is not None:
        print(f"report → {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
