"""What the surgeon's screen says in its panel: the title, the landmark list, the proposal, the
robot's state, the prediction, the surgery table and the override banner, each from the app's
state (:class:`PanelText`, mixed into :class:`dkmp.gui.app.SurgeonApp`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from dkmp.gui.base import (
    Phase,
)
from dkmp.gui.state import LANDMARK_HINTS, LANDMARK_TITLES, Proposed
from dkmp.gui.text import (
    direction_text,
    prediction_time_text,
    verdict_reasons,
    verdict_text,
)
from dkmp.landmarks import LANDMARK_NAMES


class PanelText:
    """The panel's texts, from the app's state (read under its lock)."""

    def _title_text(self) -> str:
        if self.model_error:
            model = f"⚠ **The model could not be loaded:** {self.model_error}"
        elif self.policy is None:
            model = f"Model: {self.model_label} ({self.model_progress or 'loading'}...)"
        else:
            model = f"Model: {self.model_label}"
        return f"### The surgeon's screen\n{self.source.title}  \n{model}"

    def _steps_text(self) -> str:
        lines = []
        marks = self.landmarks
        proposed, corrected = set(marks.proposed), set(marks.corrected)
        for k, name in enumerate(LANDMARK_NAMES):
            done = marks.get(name) is not None
            mark = "✓" if done else "○"
            title = f"{k + 1}. {LANDMARK_TITLES[name]}"
            note = proposal_note(
                marks.proposal.get(name), name in proposed, name in corrected, done
            )
            if name in marks.carried:
                note += " — *carried over from the last attempt*"
            if name in marks.times and done:
                note += f" ({marks.times[name]:.1f} s)"
            if name == marks.active:
                lines.append(f"→ **{title}** — *click {LANDMARK_HINTS[name]}*{note}")
            else:
                lines.append(f"{mark} {title}{note}")
        return "  \n".join(lines)

    def _proposal_text(self) -> str:
        """The pre-fill in words: what was proposed, what is left, the corrections."""
        if not self.propose:
            return ""
        if self.proposal_error:
            return f"⚠ **No proposal:** {self.proposal_error} — pick the five landmarks."
        marks = self.landmarks
        if not marks.proposal:
            return "Proposing the landmarks..." if self.phase is Phase.LOADING else ""
        filled, left = marks.prefilled, marks.left_open
        words = {n: LANDMARK_TITLES[n].lower() for n in LANDMARK_NAMES}
        parts = [
            f"**Pre-filled from the proposal:** {len(filled)} of {len(LANDMARK_NAMES)} "
            f"landmarks (confidence ≥ {marks.threshold:.2f})."
        ]
        if left:
            parts.append(
                "Left for you (uncertain): "
                + ", ".join(f"{words[n]} ({marks.proposal[n].confidence:.2f})" for n in left)
                + "."
            )
        else:
            parts.append("Check them; correct any with its *Pick again* button.")
        corrected = marks.corrected
        parts.append(
            f"Corrections: **{marks.corrections}**"
            + (f" ({', '.join(words[n] for n in corrected)})" if corrected else "")
            + "."
        )
        return "  \n".join(parts)

    def _robot_text(self) -> str:
        phase = self.phase
        if not self.source.can_execute:
            return "Recorded scene: there is no robot here; the prediction is logged only."
        if phase is Phase.MOVING:
            m = self._motion
            force = m.get("force")
            shown = "" if force is None else f" — {force:.2f} N"
            return f"**The robot is retracting**{shown}. Press Stop to stop it."
        if phase is Phase.PLANNED:
            if self.armed:
                return (
                    "**The robot is armed with this plan.** Press Confirm to retract; Stop, "
                    "Space or Esc stops it."
                )
            block = self._arm_block()
            if block is not None:
                return f"**Not armed:** {block}."
            return "Arming the robot..."
        if phase is Phase.EXECUTED:
            out = self.outcome
            if out is not None and not out.ok:
                cause = f" ({out.stop_cause.replace('_', ' ')})" if out.stop_cause else ""
                return (
                    f"Retraction stopped: {out.stop_reason.replace('_', ' ')}{cause}; the robot "
                    "holds the tissue. **Retry from here** plans again from where the tissue "
                    "is; **Cut** goes on to the next step."
                )
            return "Retraction done: the robot holds the tissue. Cut at the next dissection point."
        if phase is Phase.CUTTING:
            return "Cutting, easing off and grasping again..."
        if phase is Phase.DONE:
            return "The surgery is over."
        return ""

    def _surgery_text(self) -> str:
        rows = []
        for k, r in enumerate(self.log.retractions):
            out = r.get("outcome") or {}
            force = out.get("final_force_N")
            picking = r.get("picking_seconds")
            pred = r.get("prediction") or {}
            proposal = r.get("proposal") or {}
            extra = ""
            if self.propose:
                extra = (
                    f" {len(proposal.get('prefilled', []))} / {r.get('corrections', 0)} |"
                    if proposal
                    else " — |"
                )
            rows.append(
                f"| {k + 1} | {r.get('next_class') or '?'} | "
                f"{'?' if picking is None else f'{picking:.1f}'} |{extra} "
                f"{pred.get('predict_ms', float('nan')):.2f} | {out.get('stop_reason', '—')} | "
                f"{'—' if force is None else f'{force:.2f}'} | "
                f"{'yes' if r.get('cut') else '—'} |"
            )
        if self.propose:
            head = (
                "| # | next | landmarks (s) | proposed / corrected | predict (ms) | stop | "
                "force (N) | cut |\n|---|---|---|---|---|---|---|---|\n"
            )
        else:
            head = "| # | next | landmarks (s) | predict (ms) | stop | force (N) | cut |\n"
            head += "|---|---|---|---|---|---|---|\n"
        where = f"Log: `{self.log.path}`" if self.log.path else "Log: not saved"
        return (head + "\n".join(rows) if rows else "No retraction yet.") + f"\n\n{where}"

    def _prediction_text(self) -> str:
        plan = self.plan
        parts = [
            direction_text(plan.landmarks, np.asarray(plan.prediction.endpoint)),
            verdict_text(plan.verdict),
            prediction_time_text(plan.predict_seconds, self.scenario),
            f"Endpoint region (calibrated): {1e3 * float(plan.prediction.endpoint_radius):.1f} mm "
            "radius; band: ±2 σ of the ProMP.",
        ]
        if self.plan_shown_seconds is not None:
            parts.append(
                f"On the page {self.plan_shown_seconds:.2f} s after your last change (the "
                f"prediction {plan.predict_seconds * 1e3:.2f} ms of it, the explanation "
                f"{getattr(self, 'attribution_seconds', 0.0) * 1e3:.0f} ms, the drawing the rest)."
            )
        if self.view is not None and self.view.exact is not None:
            err = np.linalg.norm(plan.landmarks - self.view.exact, axis=1) * 1e3
            parts.append(
                "Clicks from the true landmarks (simulation): "
                + ", ".join(f"{n} {e:.1f} mm" for n, e in zip(LANDMARK_NAMES, err))
            )
        if self.attribution is not None:
            parts.append("Why: " + self.attribution.sentence())
        return "  \n".join(parts)

    def _override_line(self) -> str:
        """The banner's last line, from the same state as everything else."""
        if self._override_generation == self._generation and self.plan is not None:
            if self.armed:
                return "Override confirmed: the robot is armed despite this warning."
            return "Override confirmed: arming the robot despite this warning."
        return "The robot is not armed: tick the override, then confirm it in its dialog."


def proposal_note(p: Proposed | None, proposed: bool, corrected: bool, done: bool) -> str:
    """What the landmark list says of a landmark's proposal ("" without one)."""
    if p is None or (done and not p.filled):
        return ""
    if proposed:
        where = " — carried over from an earlier step" if p.source == "known" else ""
        return f" — *proposed (confidence {p.confidence:.2f})*{where}"
    if corrected:
        return f" — corrected (proposed with confidence {p.confidence:.2f})"
    if p.filled:
        return ""
    if p.point is None:
        return " — *no proposal: click it*"
    return f" — *proposal uncertain (confidence {p.confidence:.2f}): click it*"


def warning_html(verdict: Any, armed_line: str) -> str:
    """The out-of-distribution warning as a red banner (HTML; the reasons in words,
    escaped), ending with what the robot does (``armed_line``, from the app's one state)."""
    import html

    reasons = "".join(f"<li>{html.escape(r)}</li>" for r in verdict_reasons(verdict))
    return (
        '<div style="background:#c92a2a;color:white;padding:8px 10px;border-radius:4px;'
        'font-size:0.9em"><b>⚠ Outside what the model was trained on.</b>'
        f'<ul style="margin:4px 0 4px 18px;padding:0">{reasons}</ul>'
        f"<i>{html.escape(armed_line)}</i></div>"
    )
