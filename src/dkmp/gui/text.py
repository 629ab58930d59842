"""What the surgeon's screen says in words: the predicted direction, the in-distribution
verdict, the times beside the paper's, the outcome.  Plain functions of numbers (no browser),
so the page and its log say the same thing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dkmp.landmarks import GRASP, LEFT, NEXT, RIGHT

#: The paper's mean time to select the five landmarks in its GUI, s (Sec. IV.C).
PAPER_PICKING_SECONDS: dict[str, float] = {"phantom": 44.0, "ex-vivo": 64.0}

#: Where a class of next dissection point lies, in words.
_WHERE = {"left": "on the left", "right": "on the right", "middle": "in the middle"}
#: The class of next dissection point each lateral direction of a retraction serves (the
#: paper's rule: pull to the right for a next point on the left, and vice versa).
_CLASS_OF_PULL = {"right": "left", "left": "right", "middle": "middle"}


def _lateral_threshold() -> float:
    from dkmp.model.metrics import DirectionRule

    return DirectionRule().lateral


def predicted_direction(grasp: np.ndarray, endpoint: np.ndarray) -> dict[str, Any]:
    """The direction of a predicted retraction and the class of next point it serves.

    Parameters
    ----------
    grasp, endpoint : ndarray, shape (3,)
        Start and end of the retraction (scene frame, m).

    Returns
    -------
    dict
        ``pull`` (``right``, ``left`` or ``middle``: lateral beyond the direction rule's
        threshold or not), ``serves`` (the class of next point that pull is for),
        ``cranial_mm``, ``ventral_mm``, ``lateral_mm`` (displacement, x to the right).
    """
    d = (np.asarray(endpoint, float) - np.asarray(grasp, float)) * 1e3
    lateral = _lateral_threshold() * 1e3
    pull = "right" if d[0] >= lateral else "left" if d[0] <= -lateral else "middle"
    return {
        "pull": pull,
        "serves": _CLASS_OF_PULL[pull],
        "lateral_mm": float(d[0]),
        "cranial_mm": float(d[1]),
        "ventral_mm": float(d[2]),
    }


def next_point_class(landmarks: np.ndarray) -> tuple[str, float]:
    """Where the marked next point lies along the marked dissection line: its class (thirds
    of the line: ``left``, ``middle``, ``right``) and its fraction from the left end (0..1)."""
    p = np.asarray(landmarks, float)
    line = p[RIGHT] - p[LEFT]
    length2 = float(line @ line)
    s = 0.5 if length2 <= 0 else float(np.clip((p[NEXT] - p[LEFT]) @ line / length2, 0, 1))
    cls = "left" if s < 1 / 3 else "right" if s > 2 / 3 else "middle"
    return cls, s


def direction_text(landmarks: np.ndarray, endpoint: np.ndarray) -> str:
    """One or two sentences: where the retraction goes, and whether that fits the marked
    next point."""
    d = predicted_direction(landmarks[GRASP], endpoint)
    cls, s = next_point_class(landmarks)
    where = {"right": "to the right", "left": "to the left", "middle": "towards the middle"}
    text = (
        f"Predicted direction: **{where[d['pull']]}** ({d['lateral_mm']:+.0f} mm lateral, "
        f"{d['cranial_mm']:+.0f} mm cranial, {d['ventral_mm']:+.0f} mm ventral): the "
        f"retraction for a next point **{_WHERE[d['serves']]}**."
    )
    fits = "fits" if d["serves"] == cls else "does **not** fit"
    return (
        text + f" Your next point lies {100 * s:.0f} % along the line ({_WHERE[cls]}): it {fits}."
    )


#: The plausibility checks of :mod:`dkmp.model.ood` as a surgeon reads them.
CHECK_WORDS: dict[str, str] = {
    "left_right_swapped": "the ends of the dissection line look swapped: the left end lies "
    "where the right end lies in every training scene",
    "next_off_line": "the next dissection point is not on the dissection line",
    "grasp_wrong_side": "the grasping point lies beyond the dissection line, on the attached "
    "side of the gallbladder",
}


def verdict_reasons(verdict) -> list[str]:
    """Why a scene is outside the training envelope, one plain sentence per reason."""
    reasons = []
    if verdict.score > verdict.threshold:
        reasons.append(
            f"the scene is unlike the training scenes (its score {verdict.score:.1f} is above "
            f"the threshold {verdict.threshold:.1f})"
        )
    reasons += [CHECK_WORDS.get(name, name.replace("_", " ")) for name in verdict.failed]
    return reasons


def validation_words(message: str) -> str:
    """A landmark validation error (:func:`dkmp.landmarks.validate_landmarks`) in words."""
    import re

    from dkmp.gui.state import LANDMARK_TITLES

    text = re.sub(r"^landmarks(\[\d+\])?: ", "", message)
    m = re.match(r"landmarks 'left' and 'right' are ([\d.]+) mm apart.*at least ([\d.]+) mm", text)
    if m:
        return (
            f"the left and right ends of the dissection line are {float(m[1]):.1f} mm apart "
            f"(at least {float(m[2]):.0f} mm expected): pick one of them again"
        )
    m = re.match(
        r"landmark '(\w+)' is ([\d.]+) m from the other landmarks; expected at most ([\d.]+)", text
    )
    if m and m[1] in LANDMARK_TITLES:
        return (
            f"the {LANDMARK_TITLES[m[1]].lower()} is {1e3 * float(m[2]):.0f} mm from the other "
            f"landmarks (at most {1e3 * float(m[3]):.0f} mm expected): a mis-click? Pick it again"
        )
    return text


def verdict_text(verdict) -> str:
    """The in-distribution score against its threshold, and the failed checks (the warning
    itself is the page's banner, :func:`dkmp.gui.app._warning_html`)."""
    if verdict.in_distribution:
        return (
            f"In distribution: score {verdict.score:.2f} within the threshold "
            f"{verdict.threshold:.2f} of the training scenes."
        )
    return "**Outside the training envelope:** " + "; ".join(verdict_reasons(verdict)) + "."


def picking_time_text(seconds: float | None, scenario: str | None, prefilled: bool = False) -> str:
    """The landmark-selection time beside the paper's (``prefilled``: the landmarks came
    from a proposal, so no click may be needed)."""
    paper = (
        f"paper: {PAPER_PICKING_SECONDS['phantom']:.0f} s on the phantom, "
        f"{PAPER_PICKING_SECONDS['ex-vivo']:.0f} s ex vivo"
    )
    if seconds is None:
        if prefilled:
            return f"Landmark selection: pre-filled, no click yet ({paper})"
        return f"Landmark selection: not started ({paper})"
    mine = f"{seconds:.1f} s"
    if scenario in PAPER_PICKING_SECONDS:
        ratio = seconds / PAPER_PICKING_SECONDS[scenario]
        mine += f", {ratio:.2f}× the paper's {scenario} mean"
    return f"Landmark selection: {mine} ({paper})"


def prediction_time_text(seconds: float, scenario: str | None) -> str:
    from dkmp.experiments.reproduce import PAPER_INFERENCE_MS

    paper = ", ".join(f"{v} ms {k}" for k, v in PAPER_INFERENCE_MS.items())
    return f"Prediction time: {seconds * 1e3:.2f} ms (paper, on CPU: {paper})"


def outcome_rows(outcome) -> list[tuple[str, str]]:
    """The outcome record as (field, value) rows for the page."""
    from dkmp.robot.control.outcome import STOP_REASONS

    reason = outcome.stop_reason + (f" ({outcome.fault})" if outcome.fault else "")
    rows = [
        ("stop", f"{reason}: {STOP_REASONS.get(outcome.stop_reason, '')}"),
        ("message", outcome.message),
        ("final force", f"{outcome.final_force_N:.2f} N (limit {outcome.force_limit_N} N)"),
        ("peak force", f"{outcome.peak_force_N:.2f} N"),
        ("distance", f"{outcome.distance_m * 1e3:.1f} mm"),
        ("duration", f"{outcome.duration_s:.2f} s robot time ({outcome.wall_seconds:.1f} s wall)"),
        ("reached the predicted endpoint", "yes" if outcome.reached_end else "no"),
    ]
    if outcome.stop_cause:
        from dkmp.robot.control.trigger import STOP_CAUSES

        rows.insert(1, ("stopped by", STOP_CAUSES.get(outcome.stop_cause, outcome.stop_cause)))
    return rows


def markdown_table(rows: list[tuple[str, str]]) -> str:
    body = "\n".join(f"| {k} | {v.replace('|', '/')} |" for k, v in rows)
    return "| | |\n|---|---|\n" + body
