"""Simulated surgeries with the robotic assistance: the paper's final evaluation (Sec. III.E,
IV.B, Fig. 5) on the simulated scene and the simulated Panda.

A *surgery* (:func:`run_surgery`) dissects one gallbladder from fully attached to separated in
one continuous simulation (:class:`dkmp.assist.assisted.AssistedSurgery`; no reset between
retractions).  Every step:

1. the simulated surgeon chooses the next dissection point anywhere along the current line
   (:meth:`Surgeon.choose_next`: where the dissection lags, with a random spread);
2. clicks the five landmarks in the point cloud (the click-noise model of the datasets) and
   confirms; if DKMP's envelope check refuses the clicked scene, the surgeon clicks again (at
   most ``click_rounds`` rounds; then the retraction is refused and counted as failed).
   With ``TrialConfig(landmarks="proposed")`` (``dkmp trial --landmarks proposed``) the
   landmark proposal (:mod:`dkmp.perception.proposal`, on the camera's cloud with its segmentation)
   comes first: the landmarks it is confident of are taken as proposed and the surgeon clicks
   only the others (from the second retraction on the start is the one confirmed at the first:
   the liver bed does not move); a proposed set that fails validation, or that the envelope
   check refuses, the surgeon clicks anew in full at the next round.  Every retraction records
   the proposal, which landmarks it executed as proposed (``landmarks_proposed``) and the
   clicks it took (``clicks_first_round``: those the proposal left; ``clicks``: with the
   re-click rounds);
3. DKMP predicts (timed);
4. the simulated Panda executes the prediction under the scenario's force limit
   (:class:`dkmp.robot.control.executor.Executor`), while the scene is watched every control
   period (penetration into the liver);
5. the retraction is rated (:class:`dkmp.assist.rating.RatingRule`);
6. the surgeon cuts at the next point, then goes on cutting along the line on either side as
   long as the tissue there is still under tension (the rating's tension threshold,
   :meth:`dkmp.assist.rating.RatingRule.min_tension`) and at most ``max_cuts_per_step``
   cuts in all;
7. the arm eases off, lets go and grasps the free gallbladder again; the next step follows,
   until the gallbladder is separated or ``max_retractions`` retractions were made.

:func:`run_trial` runs several surgeries per scenario (in worker processes, each surgery
seeded on its own: the same seed gives the same trial whatever the number of workers) and
:mod:`dkmp.assist.trial_report` writes the report.

What differs from the paper, stated here and in the README: the organs are the simulator's
specimens (one phantom, two ex vivo livers; the paper's surgeries were on unseen organs); the
surgeon is simulated (their choice of next points, their clicks, and a rule in place of their
rating); landmark selection takes no time here (the paper: 44 s and 64 s on average).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from dkmp.assist.rating import RatingRule, tension_along_line, tension_at
from dkmp.errors import InputError
from dkmp.scenario import check_scenario

#: The paper's surgeries (Sec. IV.B): five per scenario, the retractions per class of the next
#: dissection point, how many the clinical expert rated successful, and the average times.
#: (The text gives the ex vivo left count as "17 18"; 17 + 19 + 16 = 52.)
PAPER_SURGERIES: dict[str, dict[str, Any]] = {
    "phantom": {
        "surgeries": 5,
        "retractions": 35,
        "successful": 32,
        "classes": {"left": 6, "middle": 17, "right": 12},
        "predict_ms": 3.4,
        "landmark_selection_s": 44.0,
    },
    "ex-vivo": {
        "surgeries": 5,
        "retractions": 52,
        "successful": 48,
        "classes": {"left": 17, "middle": 19, "right": 16},
        "predict_ms": 5.3,
        "landmark_selection_s": 64.0,
    },
}
#: Samples of the executed path kept per second in the trial record (the full record at the
#: control rate is in the outcome files).
PATH_RATE_HZ = 25.0
#: Where a trial's landmarks come from (:attr:`TrialConfig.landmarks`).
LANDMARK_SOURCES = ("clicked", "proposed")


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default ``z``).

    Parameters
    ----------
    successes, n : int
        ``0 <= successes <= n``; ``n = 0`` gives ``(0, 1)``.

    Returns
    -------
    tuple of float
        Lower and upper bound in [0, 1].
    """
    if not (isinstance(n, int | np.integer) and isinstance(successes, int | np.integer)):
        raise InputError(f"successes, n: expected whole numbers, got {successes!r}, {n!r}")
    if n < 0 or not 0 <= successes <= n:
        raise InputError(f"successes, n: expected 0 <= successes <= n, got {successes}, {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


@dataclass(frozen=True)
class SurgeonConfig:
    """How the simulated surgeon works.

    Attributes
    ----------
    max_retractions : int
        Retractions at most per surgery (a gallbladder not separated by then is reported so).
    max_cuts_per_step : int
        Cuts at most while one retraction holds the tissue.
    lag_power : float
        The next point is drawn in a column with probability proportional to the rows of
        attachment it has left to this power (the surgeon keeps the line even); 0 draws the
        columns uniformly.
    click_rounds : int
        Rounds of clicking before a scene the model refuses is given up on.
    start_progress : float
        Dissection progress at the start of a surgery (0: fully attached).
    """

    max_retractions: int = 20
    max_cuts_per_step: int = 4
    lag_power: float = 2.0
    click_rounds: int = 3
    start_progress: float = 0.0

    def __post_init__(self) -> None:
        from dkmp._validate import check_int, check_real

        check_int("max_retractions", self.max_retractions, 1, 200)
        check_int("max_cuts_per_step", self.max_cuts_per_step, 1, 50)
        check_real("lag_power", self.lag_power, 0.0, 10.0)
        check_int("click_rounds", self.click_rounds, 1, 20)
        check_real("start_progress", self.start_progress, 0.0, 0.9)


@dataclass(frozen=True)
class TrialConfig:
    """One trial: surgeries per scenario, seed, the surgeon, the rating and the executor.

    Attributes
    ----------
    surgeries : int
        Surgeries per scenario (the paper: five).
    seed : int
        Draws every surgery (specimen placement, grasps, lighting, the surgeon's choices and
        clicks, the camera noise).
    surgeon : SurgeonConfig
    rating : RatingRule
    allow_ood : bool
        Execute predictions for scenes outside the model's training envelope instead of
        refusing them (the paper's system had no such check).
    landmarks : str
        ``clicked`` (the simulated surgeon clicks all five) or ``proposed`` (the landmark
        proposal's confident ones are taken, the surgeon clicks the rest; module docstring).
    confidence_threshold : float
        With ``proposed``: landmarks proposed below this confidence are clicked.
    """

    surgeries: int = 5
    seed: int = 0
    surgeon: SurgeonConfig = field(default_factory=SurgeonConfig)
    rating: RatingRule = field(default_factory=RatingRule)
    allow_ood: bool = False
    landmarks: str = "clicked"
    confidence_threshold: float = 0.5

    def __post_init__(self) -> None:
        from dkmp._validate import check_int, check_real

        check_int("surgeries", self.surgeries, 1, 100)
        check_int("seed", self.seed, 0, 2**32 - 1)
        if self.landmarks not in LANDMARK_SOURCES:
            raise InputError(
                f"landmarks: expected one of {', '.join(LANDMARK_SOURCES)}, got {self.landmarks!r}"
            )
        check_real("confidence_threshold", self.confidence_threshold, 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        return {
            "surgeries": self.surgeries,
            "seed": self.seed,
            "surgeon": asdict(self.surgeon),
            "rating": self.rating.to_dict(),
            "allow_ood": self.allow_ood,
            "landmarks": self.landmarks,
            "confidence_threshold": self.confidence_threshold,
        }


def surgery_seed(seed: int, scenario: str, index: int) -> int:
    """The seed of surgery ``index`` of ``scenario`` in the trial of ``seed`` (0..2**32-1)."""
    from dkmp.scenario import SCENARIOS

    ss = np.random.SeedSequence([int(seed), SCENARIOS.index(check_scenario(scenario)), index])
    return int(ss.generate_state(1)[0])


class Surgeon:
    """The simulated surgeon's choices (see the module docstring).

    Parameters
    ----------
    config : SurgeonConfig
    rng : numpy.random.Generator
    """

    def __init__(self, config: SurgeonConfig, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng

    def choose_next(self, scene: Any) -> float:
        """A next dissection point ``s`` (0..1 along the current line) where attachment is
        left: a column drawn by how far it lags, then a point anywhere in its share of the
        line (halfway to its neighbours)."""
        att = scene.attachment
        left = (att.last_row - att.boundary).astype(float)
        if not (left > 0).any():
            raise InputError("scene: nothing is left to dissect")
        weight = np.where(left > 0, left**self.config.lag_power, 0.0)
        column = int(self.rng.choice(len(left), p=weight / weight.sum()))
        arc, _ = tension_along_line(scene)
        lo = arc[column] if column == 0 else 0.5 * (arc[column - 1] + arc[column])
        hi = arc[column] if column == len(arc) - 1 else 0.5 * (arc[column] + arc[column + 1])
        if column == 0:
            lo = 0.0
        if column == len(arc) - 1:
            hi = 1.0
        return float(self.rng.uniform(lo, hi))

    def further_cuts(self, scene: Any, s: float, taut: Callable[[float], bool]) -> list[float]:
        """Where to cut next while the tissue is held: the line's vertices beside ``s``,
        alternately right and left and outwards, each side until the first slack one (as
        ``taut`` says) or a column dissected to the end.  Positions along the current line."""
        att = scene.attachment
        arc, _ = tension_along_line(scene)
        nearest = int(np.argmin(np.abs(arc - s)))
        sides = {1: nearest, -1: nearest}
        out: list[float] = []
        open_sides = [1, -1]
        while open_sides and len(out) < self.config.max_cuts_per_step - 1:
            for side in list(open_sides):
                sides[side] += side
                c = sides[side]
                if not 0 <= c < len(arc) or att.boundary[c] >= att.last_row:
                    open_sides.remove(side)
                    continue
                if not taut(float(arc[c])):
                    open_sides.remove(side)
                    continue
                out.append(float(arc[c]))
                if len(out) >= self.config.max_cuts_per_step - 1:
                    break
        return out


ProgressCallback = Callable[[dict[str, Any]], None]


def _decimate(times: np.ndarray, rate: float) -> np.ndarray:
    """Indices of samples about ``1 / rate`` s apart, first and last kept."""
    if len(times) == 0:
        return np.zeros(0, int)
    grid = np.arange(times[0], times[-1], 1.0 / rate)
    idx = np.unique(np.r_[np.searchsorted(times, grid), len(times) - 1])
    return idx[idx < len(times)]


def run_surgery(
    policy: Any,
    scenario: str,
    index: int,
    config: TrialConfig = TrialConfig(),
    progress: ProgressCallback | None = None,
) -> dict[str, Any]:
    """One surgery of the trial (see the module docstring).

    Parameters
    ----------
    policy : dkmp.model.policy.DKMPPolicy
    scenario : str
    index : int
        The surgery's number in the trial (from 0): with ``config.seed`` it draws the surgery.
    config : TrialConfig
    progress : callable, optional
        Receives one dict per retraction (scenario, surgery, retraction, class, stop reason,
        success) as it is rated.

    Returns
    -------
    dict
        JSON-ready record: the surgery's ``retractions`` (every measured quantity, the rating
        with its parts, the cuts, the executed path at :data:`PATH_RATE_HZ`), ``outcomes``
        (the full executor records, one per retraction, base frame), the ``timeline`` (force
        over simulation time with the cuts) and how the surgery ended.
    """
    from dkmp.assist.assisted import AssistedSurgery
    from dkmp.sim.anatomy import SPECIMENS

    check_scenario(scenario)
    cfg, rule = config.surgeon, config.rating
    seed = surgery_seed(config.seed, scenario, index)
    specimens = list(SPECIMENS[scenario])
    specimen = specimens[index % len(specimens)]
    wall0 = time.perf_counter()
    surgeon = Surgeon(cfg, np.random.default_rng([seed, 11]))
    retractions: list[dict[str, Any]] = []
    outcomes: list[dict[str, Any]] = []
    error = None
    with AssistedSurgery(
        scenario,
        seed=seed,
        steps=cfg.max_retractions,
        start_progress=cfg.start_progress,
        specimen=specimen,
    ) as surgery:
        limit = surgery.safety.force_limit
        min_tension = rule.min_tension(scenario)
        start_time = surgery.scene.time
        known_start: np.ndarray | None = None  # confirmed at an executed retraction
        try:
            while True:
                record, outcome = _one_retraction(
                    surgery, surgeon, policy, config, limit, known_start
                )
                if config.landmarks == "proposed" and record["stop_reason"] != "refused":
                    known_start = np.asarray(record["landmarks_used"][0], float)
                record["surgery"] = index
                retractions.append(record)
                outcomes.append(outcome)
                # The surgeon dissects while the tissue is taut.
                cuts = [surgery.cut()]
                for s in surgeon.further_cuts(
                    surgery.scene,
                    surgery.scene.next_s,
                    lambda s: tension_at(surgery.scene, s) >= min_tension,
                ):
                    cuts.append(surgery.cut(s))
                record["cuts"] = cuts
                record["progress_after"] = surgery.scene.progress()
                if progress is not None:
                    progress(
                        {
                            "scenario": scenario,
                            "surgery": index,
                            "retraction": record["retraction"],
                            "next_class": record["next_class"],
                            "stop_reason": record["stop_reason"],
                            "success": record["rating"]["success"],
                            "progress": record["progress_after"],
                            "clicks": record["clicks"],
                        }
                    )
                if surgery.separated or not surgery.next_step():
                    break
        except Exception as exc:  # noqa: BLE001 (a simulation failure ends this surgery only)
            error = f"{type(exc).__name__}: {exc}"
        separated = surgery.separated
        final_progress = surgery.scene.progress()
        sim_seconds = surgery.scene.time - start_time
    return {
        "scenario": scenario,
        "surgery": index,
        "seed": seed,
        "specimen": specimen,
        "start_progress": cfg.start_progress,
        "final_progress": final_progress,
        "separated": separated,
        "error": error,
        "retractions": retractions,
        "outcomes": outcomes,
        "simulated_seconds": sim_seconds,
        "wall_seconds": time.perf_counter() - wall0,
    }


def propose_for(observation: Any, camera: Any, threshold: float, known_start=None):
    """The landmark proposal for one observation of an assisted surgery
    (:class:`dkmp.assist.assisted.Observation`): on its cloud, with the camera's
    segmentation image mapped onto the points, ``known_start`` (3,) carried over if given."""
    from dkmp.perception.proposal import GeometricProposer

    proposer = GeometricProposer(threshold=threshold)
    known = None if known_start is None else {"start": np.asarray(known_start, float)}
    return proposer.propose(
        observation.cloud, observation.frame.segmentation_full, camera, known=known
    )


def combine_landmarks(proposal: Any, clicked: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """The proposal's confident landmarks with the surgeon's clicks for the others.

    Parameters
    ----------
    proposal : dkmp.perception.proposal.Proposal
    clicked : ndarray, shape (5, 3)
        The surgeon's clicks of all five (only the low-confidence rows are used).

    Returns
    -------
    landmarks : ndarray, shape (5, 3)
    proposed : list of str
        The landmarks taken from the proposal (the others were clicked).  When the proposal
        refuses the combined set (:func:`dkmp.perception.proposal.decide`: it fails
        :func:`dkmp.landmarks.validate_landmarks`), the surgeon's five clicks and an empty list.
    """
    from dkmp.landmarks import LANDMARK_NAMES
    from dkmp.perception.proposal import decide

    clicked = np.asarray(clicked, float)
    left = set(proposal.low_confidence())
    clicks = {n: clicked[k] for k, n in enumerate(LANDMARK_NAMES) if n in left}
    decision = decide(proposal, clicks)
    if decision.refused:
        return clicked.copy(), []
    return decision.landmarks.as_array(), list(decision.proposed)


def _one_retraction(
    surgery: Any,
    surgeon: Surgeon,
    policy: Any,
    config: TrialConfig,
    limit: float,
    known_start: np.ndarray | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Steps 1-5 of the module docstring; the record and the outcome's full record."""
    from dkmp.landmarks import LANDMARK_NAMES
    from dkmp.robot.control.trigger import AutoTrigger

    scene = surgery.scene
    s = surgeon.choose_next(scene)
    surgery.set_next_point(s)
    obs = surgery.observe()
    line_before = scene.dissection_line()
    proposal, proposal_ms = None, None
    if config.landmarks == "proposed":
        t0 = time.perf_counter()
        proposal = propose_for(obs, surgery.camera, config.confidence_threshold, known_start)
        proposal_ms = (time.perf_counter() - t0) * 1e3
    rounds, predict_ms, clicks, first_clicks = 0, [], 0, 0
    proposed: list[str] = []
    while True:
        rounds += 1
        clicked, clicked_ok = surgery.click(obs)
        used, proposed = clicked, []
        if proposal is not None and rounds == 1:
            # The first round confirms the proposal; after a refusal the surgeon clicks anew.
            used, proposed = combine_landmarks(proposal, clicked)
        clicks += len(LANDMARK_NAMES) - len(proposed)
        if rounds == 1:
            first_clicks = clicks
        assistance = surgery.predict(policy, used)
        predict_ms.append(assistance.predict_seconds * 1e3)
        if assistance.in_distribution or config.allow_ood or rounds >= config.surgeon.click_rounds:
            break
    arc, line_tension_before = tension_along_line(scene)
    tension_before = float(np.interp(s, arc, line_tension_before))
    penetration = [scene.penetration()]
    watch_failures: list[str] = []

    def watch() -> None:
        try:
            penetration.append(scene.penetration())
        except Exception as exc:  # noqa: BLE001 (kept, and raised below: never rated without)
            watch_failures.append(f"{type(exc).__name__}: {exc}")

    outcome = surgery.execute(assistance, AutoTrigger(), allow_ood=config.allow_ood, watch=watch)
    if watch_failures:
        # The penetration part of the rating would pass on the samples that were taken: a
        # surgery whose measurement broke is reported as an error, not rated.
        raise RuntimeError(
            f"the penetration measurement failed in {len(watch_failures)} control periods "
            f"of the retraction ({watch_failures[0]})"
        )
    arc_after, line_tension = tension_along_line(scene)
    tension = float(np.interp(s, arc_after, line_tension))
    positions = surgery.to_scene(outcome.positions) if len(outcome.positions) else np.zeros((0, 3))
    displacement = positions[-1] - positions[0] if len(positions) else np.zeros(3)
    peak = outcome.peak_force_N
    rating = config.rating.rate(
        surgery.scenario,
        obs.next_class,
        displacement,
        tension,
        limit,
        peak,
        float(max(penetration)),
        outcome.stop_reason,
    )
    keep = _decimate(outcome.times, PATH_RATE_HZ)
    summary = {k: v for k, v in outcome.to_dict().items() if not isinstance(v, list)}
    record = {
        "retraction": surgery.step,
        "next_class": obs.next_class,
        "next_s": float(s),
        "landmarks_exact": obs.exact.tolist(),
        "landmarks_clicked": np.asarray(clicked).tolist(),
        "landmarks_used": np.asarray(used).tolist(),
        "landmarks_source": "proposed" if proposed else "clicked",
        "landmarks_proposed": proposed,
        "landmarks_error_mm": dict(
            zip(LANDMARK_NAMES, (np.linalg.norm(used - obs.exact, axis=1) * 1e3).tolist())
        ),
        "clicks": clicks,
        "clicks_first_round": first_clicks,
        "proposal": None
        if proposal is None
        else {
            **proposal.to_dict(),
            "propose_ms": proposal_ms,
            "error_mm": {
                p.name: None
                if p.position is None
                else float(np.linalg.norm(p.position - obs.exact[k]) * 1e3)
                for k, p in enumerate(proposal.landmarks)
            },
        },
        "clicks_valid": bool(clicked_ok),
        "click_rounds": rounds,
        "in_distribution": assistance.in_distribution,
        "verdict": assistance.prediction.verdict.message(),
        "predict_ms": predict_ms[-1],
        "predict_ms_all_rounds": predict_ms,
        "endpoint_scene": np.asarray(assistance.prediction.endpoint).tolist(),
        "trajectory_scene": assistance.trajectory_scene.tolist(),
        "dissection_line": line_before.tolist(),
        "grasp": np.asarray(obs.exact[4]).tolist(),
        "stop_reason": outcome.stop_reason,
        "fault": outcome.fault,
        "message": outcome.message,
        "final_force_N": outcome.final_force_N,
        "peak_force_N": peak,
        "force_limit_N": limit,
        "distance_m": outcome.distance_m,
        "duration_s": outcome.duration_s,
        "reached_end": outcome.reached_end,
        "displacement_m": displacement.tolist(),
        "tension_before_N": tension_before,
        "tension_N": tension,
        "line_tension_N": line_tension.tolist(),
        "line_arc": arc_after.tolist(),
        "max_penetration_m": float(max(penetration)),
        "rating": rating.to_dict(),
        "executed_scene": positions[keep].tolist(),
        "times": outcome.times[keep].tolist(),
        "force_magnitude_N": np.linalg.norm(outcome.forces[keep], axis=1).tolist()
        if len(keep)
        else [],
        "outcome": summary,
        "state": surgery.state(),
    }
    return record, outcome.to_dict()


# ---------------------------------------------------------------------------------------------
# Several surgeries


def _job(args: tuple[str, str, int, TrialConfig]) -> dict[str, Any]:
    """One surgery in a worker process (the policy loaded from its directory)."""
    from dkmp.model.policy import DKMPPolicy

    model, scenario, index, config = args
    policy = DKMPPolicy.load(model)
    return run_surgery(policy, scenario, index, config, progress=_queue_progress)


_QUEUE = None


def _init_worker(queue) -> None:  # pragma: no cover (runs in the workers)
    global _QUEUE
    _QUEUE = queue
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _queue_progress(event: dict[str, Any]) -> None:
    if _QUEUE is not None:
        _QUEUE.put(event)


def run_trial(
    models: dict[str, str],
    config: TrialConfig = TrialConfig(),
    workers: int = 1,
    progress: ProgressCallback | None = None,
    on_surgery: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """Run ``config.surgeries`` surgeries for every scenario of ``models``.

    Parameters
    ----------
    models : dict of str to path
        Scenario → DKMP model directory.
    config : TrialConfig
    workers : int
        Processes running surgeries side by side (1: in this process).  The results do not
        depend on it.
    progress : callable, optional
        Receives one dict per rated retraction (see :func:`run_surgery`).
    on_surgery : callable, optional
        Receives each surgery's record when it is done (in any order).

    Returns
    -------
    dict of str to list of dict
        Scenario → its surgeries' records (:func:`run_surgery`) in order.
    """
    from dkmp._validate import check_int

    workers = check_int("workers", workers, 1, 64)
    jobs = [
        (str(model), scenario, k, config)
        for scenario, model in models.items()
        for k in range(config.surgeries)
    ]
    for _, scenario, _, _ in jobs:
        check_scenario(scenario)
    results: dict[tuple[str, int], dict[str, Any]] = {}
    if workers == 1 or len(jobs) == 1:
        from dkmp.model.policy import DKMPPolicy

        policies = {scenario: DKMPPolicy.load(model) for scenario, model in models.items()}
        for _model, scenario, k, cfg in jobs:
            result = run_surgery(policies[scenario], scenario, k, cfg, progress)
            results[(scenario, k)] = result
            if on_surgery is not None:
                on_surgery(result)
    else:
        _run_parallel(jobs, workers, progress, on_surgery, results)
    return {
        scenario: [results[(scenario, k)] for k in range(config.surgeries)] for scenario in models
    }


def _run_parallel(
    jobs: Sequence[tuple[str, str, int, TrialConfig]],
    workers: int,
    progress: ProgressCallback | None,
    on_surgery: Callable[[dict[str, Any]], None] | None,
    results: dict[tuple[str, int], dict[str, Any]],
) -> None:
    import multiprocessing as mp
    import queue as queue_module

    from dkmp._pool import close_pool

    ctx = mp.get_context("spawn")
    events = ctx.Queue()

    def drain(timeout: float) -> None:
        try:
            event = events.get(timeout=timeout)
        except queue_module.Empty:
            return
        if progress is not None:
            progress(event)

    with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(events,)) as pool:
        pending = [pool.apply_async(_job, (job,)) for job in jobs]
        while pending:
            drain(0.2)
            for job in [p for p in pending if p.ready()]:
                pending.remove(job)
                result = job.get()  # re-raises a worker's error here
                results[(result["scenario"], result["surgery"])] = result
                if on_surgery is not None:
                    on_surgery(result)
        while True:  # events still in the queue
            try:
                event = events.get(timeout=0.2)
            except queue_module.Empty:
                break
            if progress is not None:
                progress(event)
        close_pool(pool)
