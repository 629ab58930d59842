"""The rating of one assisted retraction: a stated rule in place of the surgeon's judgement.

In the paper (Sec. III.E) "the gallbladder retractions performed by the semi-autonomous
assistance were evaluated by the clinical expert based on the correct retraction direction and
force".  :class:`RatingRule` makes that judgement a rule with named parts, each kept with its
measured value and its threshold (:class:`Rating`), so a reader who disagrees with the rule can
re-rate the retractions from the record:

``cranial``, ``ventral``, ``lateral``
    The direction, by :class:`dkmp.model.metrics.DirectionRule` (the same rule as the test-set
    rating of Fig. 4) applied to the *executed* displacement of the grasper, from where the
    retraction started to where the executor stopped (scene frame: x lateral, y cranial,
    z ventral).  Lateral: a pull to the right (+x) for a next point on the left third of the
    line, to the left for one on the right third, and less than ``lateral`` either way for one
    in the middle.
``tension``
    The tension reached *at the next dissection point*, not at the grasp: the force the
    attachment (the connective tissue the surgeon cuts next) carries at the next point when the
    retraction stops, interpolated along the dissection line between the line's vertices
    (:func:`tension_along_line`).  It must reach ``min_tension_fraction`` of what the simulated
    demonstrators' own retractions reach there (:data:`DEMONSTRATOR_TENSION_N`, the median over
    their retractions, measured by :func:`measure_demonstrator_tension`).  At rest it is about
    0.01 N.  On the phantom a pull the wrong way leaves it near 0.05 N (the far end of the line
    carries the load) against 0.23 N for the right way; the stiffer ex vivo wall spreads the
    load along the whole line (0.07 N the wrong way, 0.08 N the right way), so there the
    direction parts, not this one, tell the two apart.
``force_limit``
    The force limit respected: the largest wrist force measured during the retraction is at
    most the limit plus ``force_tolerance_fraction`` of it (the executor stops within one
    control period of the limit; more would be an overshoot the surgeon did not allow).
``penetration``
    No penetration of the liver: the deepest penetration of the gallbladder wall into the liver
    bed seen during the retraction (:meth:`dkmp.sim.scene.Scene.penetration`, sampled every
    control period) is at most ``max_penetration``, which is above the contact model's own
    compliance (below 0.7 mm at rest, ``docs/simulation.md``): deeper means the retraction
    pressed the tissue into the liver.
``completed``
    The retraction ran and ended normally (force limit reached, or the continuation beyond the
    trajectory ended below it).  A fault (a safe hold), a refusal (outside the model's training
    envelope) or a surgeon's stop is not a successful retraction.

A retraction succeeds when every part holds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.model.metrics import DirectionRule

#: The parts of a rating, in the order of the report.
PARTS: tuple[str, ...] = (
    "cranial",
    "ventral",
    "lateral",
    "tension",
    "force_limit",
    "penetration",
    "completed",
)
#: Stop reasons of a completed retraction.
COMPLETED_STOPS = ("force_limit", "extension_end")
#: Median tension (N) at the next dissection point that the simulated demonstrators reach just
#: before the cut, per scenario: ``measure_demonstrator_tension(scenario, 6, seed=0)``
#: (36 retractions each, apart from every dataset's scenes; 10th-90th percentiles 0.237-0.400 N
#: on the phantom, 0.084-0.108 N ex vivo).
DEMONSTRATOR_TENSION_N: dict[str, float] = {"phantom": 0.313, "ex-vivo": 0.089}


@dataclass(frozen=True)
class RatingPart:
    """One criterion of a rating.

    Attributes
    ----------
    ok : bool
    value : float or str
        What was measured (SI units: m, N; a stop reason for ``completed``).
    threshold : str
        The criterion in words with its number(s).
    """

    ok: bool
    value: float | str
    threshold: str

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "value": self.value, "threshold": self.threshold}


@dataclass(frozen=True)
class Rating:
    """A rated retraction: every part and the verdict.

    Attributes
    ----------
    parts : dict of str to RatingPart
        Keyed by :data:`PARTS`.
    """

    parts: Mapping[str, RatingPart]

    @property
    def success(self) -> bool:
        return all(p.ok for p in self.parts.values())

    @property
    def direction_ok(self) -> bool:
        return all(self.parts[k].ok for k in ("cranial", "ventral", "lateral"))

    def failed_parts(self) -> list[str]:
        return [k for k in PARTS if not self.parts[k].ok]

    def to_dict(self) -> dict[str, Any]:
        return {
            "success": self.success,
            "failed": self.failed_parts(),
            "parts": {k: self.parts[k].to_dict() for k in PARTS},
        }


@dataclass(frozen=True)
class RatingRule:
    """The rule of the module docstring, with its thresholds.

    Attributes
    ----------
    direction : DirectionRule
        Cranial, ventral and lateral thresholds (m).
    min_tension_fraction : float
        The tension at the next dissection point must reach this fraction of the
        demonstrators' (:data:`DEMONSTRATOR_TENSION_N`).
    force_tolerance_fraction : float
        The peak force may exceed the limit by this fraction of it.
    max_penetration : float
        Deepest allowed penetration of the wall into the liver (m).
    """

    direction: DirectionRule = field(default_factory=DirectionRule)
    min_tension_fraction: float = 0.5
    force_tolerance_fraction: float = 0.05
    max_penetration: float = 0.001

    def __post_init__(self) -> None:
        from dkmp._validate import check_real

        check_real("min_tension_fraction", self.min_tension_fraction, 0.0, 1.0)
        check_real("force_tolerance_fraction", self.force_tolerance_fraction, 0.0, 1.0)
        check_real("max_penetration", self.max_penetration, 0.0, 0.05)

    def to_dict(self) -> dict[str, float]:
        d = self.direction
        return {
            "min_cranial_m": d.min_cranial,
            "min_ventral_m": d.min_ventral,
            "lateral_m": d.lateral,
            "min_tension_fraction": self.min_tension_fraction,
            "force_tolerance_fraction": self.force_tolerance_fraction,
            "max_penetration_m": self.max_penetration,
        }

    def min_tension(self, scenario: str) -> float:
        """The tension (N) the next dissection point must reach in ``scenario``."""
        from dkmp.scenario import check_scenario

        return self.min_tension_fraction * DEMONSTRATOR_TENSION_N[check_scenario(scenario)]

    def rate(
        self,
        scenario: str,
        next_class: str,
        displacement: np.ndarray,
        tension: float,
        force_limit: float,
        peak_force: float,
        penetration: float,
        stop_reason: str,
    ) -> Rating:
        """Rate one retraction.

        Parameters
        ----------
        scenario : str
            ``phantom`` or ``ex-vivo`` (the demonstrators' tension of reference).
        next_class : str
            ``left``, ``middle`` or ``right``: the class of the next dissection point.
        displacement : ndarray, shape (3,)
            Executed grasper displacement, end minus start (m, scene frame).
        tension : float
            Attachment force at the next dissection point when the retraction stopped (N).
        force_limit : float
            The scenario's force limit (N).
        peak_force : float
            Largest measured wrist force during the retraction (N).
        penetration : float
            Deepest penetration of the wall into the liver during the retraction (m).
        stop_reason : str
            The executor's stop reason (:data:`dkmp.robot.control.outcome.STOP_REASONS`).

        Returns
        -------
        Rating
        """
        d = np.asarray(displacement, float)
        if d.shape != (3,) or not np.isfinite(d).all():
            raise InputError(f"displacement: expected 3 finite numbers (m), got {d!r}")
        for name, value in (
            ("tension", tension),
            ("force_limit", force_limit),
            ("peak_force", peak_force),
            ("penetration", penetration),
        ):
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"{name}: expected a finite number >= 0, got {value!r}")
        rule = self.direction
        mm = 1e3
        lateral_text = {
            "left": f"pulled right: d_x >= {rule.lateral * mm:.0f} mm (next point on the left)",
            "right": f"pulled left: d_x <= -{rule.lateral * mm:.0f} mm (next point on the right)",
            "middle": f"towards the middle: |d_x| < {rule.lateral * mm:.0f} mm",
        }
        if next_class not in lateral_text:
            raise InputError(f"next_class: expected left, middle or right, got {next_class!r}")
        cranial_ok, ventral_ok, lateral_ok = (bool(p[0]) for p in rule.parts(d[None], [next_class]))
        min_tension = self.min_tension(scenario)
        max_force = force_limit * (1.0 + self.force_tolerance_fraction)
        parts = {
            "cranial": RatingPart(
                cranial_ok,
                float(d[1]),
                f"d_y >= {rule.min_cranial * mm:.0f} mm",
            ),
            "ventral": RatingPart(
                ventral_ok,
                float(d[2]),
                f"d_z >= {rule.min_ventral * mm:.0f} mm",
            ),
            "lateral": RatingPart(lateral_ok, float(d[0]), lateral_text[next_class]),
            "tension": RatingPart(
                bool(tension >= min_tension),
                float(tension),
                f"attachment force at the next point >= {min_tension:.3f} N "
                f"({self.min_tension_fraction:g} x the demonstrators' "
                f"{DEMONSTRATOR_TENSION_N[scenario]:.3f} N)",
            ),
            "force_limit": RatingPart(
                bool(peak_force <= max_force),
                float(peak_force),
                f"peak wrist force <= {max_force:.3f} N (limit {force_limit:g} N + "
                f"{100 * self.force_tolerance_fraction:g} %)",
            ),
            "penetration": RatingPart(
                bool(penetration <= self.max_penetration),
                float(penetration),
                f"deepest penetration into the liver <= {self.max_penetration * mm:g} mm",
            ),
            "completed": RatingPart(
                stop_reason in COMPLETED_STOPS,
                stop_reason,
                "stopped at the force limit or at the end of the continuation",
            ),
        }
        return Rating(parts)


def tension_along_line(scene: Any) -> tuple[np.ndarray, np.ndarray]:
    """The attachment's force along the current dissection line.

    Parameters
    ----------
    scene : dkmp.sim.scene.Scene

    Returns
    -------
    arc : ndarray, shape (C,)
        Normalised arc length (0 left end, 1 right end) of the line's vertices.
    tension : ndarray, shape (C,)
        Magnitude (N) of the force each line vertex's attachment carries (zero where the
        column is dissected to the fundus cap and its line vertex is free).
    """
    from dkmp.sim.dissection import polyline_arclength

    forces = np.linalg.norm(scene.attachment_forces(), axis=1)
    line = scene.attachment.line_vertices()
    inside = line < len(forces)  # a column cut through the last row has no line vertex
    tension = np.zeros(len(line))
    tension[inside] = forces[line[inside]]
    return polyline_arclength(scene.dissection_line()), tension


def tension_at(scene: Any, s: float) -> float:
    """The attachment's force (N) at position ``s`` (0..1) along the current dissection line,
    interpolated between the line's vertices (:func:`tension_along_line`)."""
    arc, tension = tension_along_line(scene)
    return float(np.interp(float(s), arc, tension))


def measure_demonstrator_tension(
    scenario: str, n_episodes: int = 6, seed: int = 0, steps_per_episode: int = 6
) -> dict[str, Any]:
    """The tension the simulated demonstrators reach at the next dissection point.

    Runs ``n_episodes`` episodes of the dataset simulation's kind (:mod:`dkmp.sim.surgery`:
    the expert retracts, the surgeon cuts under the tension, the expert eases off and grasps
    again) on scenes of their own random stream, and measures :func:`tension_at` the next
    point right before each cut.  No camera, no clicks.  Faulted attempts are redone as in
    the datasets.

    Parameters
    ----------
    scenario : str
    n_episodes, steps_per_episode : int
    seed : int

    Returns
    -------
    dict
        ``median_N``, ``p10_N``, ``p90_N`` and every value (``tension_N``, with the class of
        the next point in ``classes``).
    """
    from dkmp._validate import check_int
    from dkmp.scenario import check_scenario
    from dkmp.sim.expert import DemonstrationFault, ExpertConfig, plan_retraction, retract
    from dkmp.sim.generate import plan_dataset, scenario_salt
    from dkmp.sim.operators import get_profile
    from dkmp.sim.scene import GRASP_SETTLE_TIME, build_scene
    from dkmp.sim.surgery import CUT_HOLD_TIME, relax_and_release

    check_scenario(scenario)
    n_episodes = check_int("n_episodes", n_episodes, 1, 1000)
    steps_per_episode = check_int("steps_per_episode", steps_per_episode, 3, 300)
    if steps_per_episode % 3:
        raise InputError(f"steps_per_episode: expected a multiple of 3, got {steps_per_episode}")
    cfg = ExpertConfig()
    values: list[float] = []
    classes: list[str] = []
    for e in range(n_episodes):
        plan = plan_dataset(scenario, steps_per_episode, seed + e, stream="tension-reference")[0]
        rng = np.random.default_rng([seed + e, scenario_salt(scenario, "tension-reference"), 9])
        profile = get_profile(plan.operator)
        scene = build_scene(plan.first_scene_spec())
        try:
            for k, step in enumerate(plan.steps):
                if k > 0:
                    scene.grasp(scene.grasp_vertex_for(step.grasp_u, step.grasp_fraction))
                    scene.settle(GRASP_SETTLE_TIME)
                scene.set_next_point(step.next_s)
                before = scene.snapshot()
                for _attempt in range(cfg.max_attempts):
                    rplan = plan_retraction(scenario, step.next_class, scene.next_s, profile, rng)
                    try:
                        rec = retract(scene, rplan, cfg)
                        break
                    except DemonstrationFault:
                        scene.restore(before)
                else:
                    continue  # every attempt faulted: no value for this step
                values.append(tension_at(scene, scene.next_s))
                classes.append(step.next_class)
                scene.cut(half_width=step.cut_half_width)
                scene.settle(CUT_HOLD_TIME)
                if k + 1 < len(plan.steps):
                    relax_and_release(scene, rec.positions[0])
        finally:
            scene.close()
    v = np.asarray(values)
    return {
        "scenario": scenario,
        "n": len(v),
        "median_N": float(np.median(v)),
        "p10_N": float(np.percentile(v, 10)),
        "p90_N": float(np.percentile(v, 90)),
        "tension_N": v.tolist(),
        "classes": classes,
    }
