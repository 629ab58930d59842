"""The simulated expert: retracts the gallbladder like the paper's demonstrators.

From the grasping point the expert first *stretches* (mostly ventrally, with the lateral
component that suits the next dissection point) and then *follows the gallbladder's
curvature* (turning cranially, folding the gallbladder back over the liver), the two phases
the paper describes (Sec. V). Laterally it pulls to the right (+x) when the next dissection
point is on the left third of the line, to the left when it is on the right third, and leans
only a little in the middle third (away from the side of the middle third the point is on).
The lateral pull grows with how far out the next point lies.

The retraction is force limited as in the paper (Sec. III.E), by the same executor that runs
the predicted retractions (:meth:`dkmp.robot.control.executor.Executor.run`): the expert plans the
next target every control period (two physics steps) and the executor streams it, stops when
the wrist force reaches the scenario's force limit (:func:`dkmp.scenario.force_limit`), and
stops in a safe hold on any fault (a force spike of the contact model, say: the episode then
redoes the retraction).  The expert itself ends the pull once the force reaches the tension it
aims at (its profile's pull strength times the limit) with the rule met.  While pulling it
corrects its direction when its displacement lags behind what the next point needs (its
profile's correction gain). A retraction that still misses the direction rule with the
expert's margins is discarded and redone from the same state with a stronger lateral pull
(attempts are counted).

Everything runs through the physics: the positions are the tool tip's, the forces what its
wrist sensor measured.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.scenario import force_limit
from dkmp.sim.operators import OperatorProfile
from dkmp.sim.scene import Scene

#: Lateral sign of the retraction per class of the next dissection point.
LATERAL_SIGN: dict[str, float] = {"left": 1.0, "middle": 0.0, "right": -1.0}


@dataclass(frozen=True)
class ExpertConfig:
    """What every simulated expert shares (the style is in :mod:`dkmp.sim.operators`).

    Attributes
    ----------
    sample_rate : float
        Recording rate in Hz.
    check_steps : int
        Physics steps between two force checks while moving.
    margin_lateral, margin_cranial, margin_ventral : float
        The expert's own margins over the direction rule (m): lateral for left/right classes,
        cranial and ventral for all.
    middle_max_lateral : float
        Largest lateral displacement (m) the expert accepts for the middle class.
    max_length : float
        Longest path (m); reached only if the tissue never builds the target tension.
    settle_time : float
        Time (s) recorded after the stop while the grasper settles.
    max_attempts : int
        Retractions tried before giving up on the rule.
    retry_lateral_gain : float
        Each retry multiplies the components that fell short by this.
    max_speed : float
        The demonstrator's speed limit (m/s) in the executor: above the fastest operator's
        cruise speed with its ripple, so it only catches a plan gone wrong.
    """

    sample_rate: float = 25.0
    check_steps: int = 2
    margin_lateral: float = 0.013
    margin_cranial: float = 0.008
    margin_ventral: float = 0.008
    middle_max_lateral: float = 0.006
    max_length: float = 0.16
    settle_time: float = 0.25
    max_attempts: int = 5
    retry_lateral_gain: float = 1.35
    max_speed: float = 0.12


@dataclass(frozen=True)
class RetractionPlan:
    """The drawn parameters of one retraction (stored in the demonstration's ``extra``)."""

    next_class: str
    stretch: tuple[float, float, float]
    follow: tuple[float, float, float]
    bend_start: float
    bend_length: float
    cruise_speed: float
    accel_time: float
    speed_ripple: float
    ripple_freq: float
    ripple_phase: float
    tremor: float
    tremor_freq: float
    tremor_phase: float
    target_force: float
    force_limit: float
    correction_gain: float
    correction_period: float

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(eq=False)
class Retraction:
    """One recorded retraction.

    Attributes
    ----------
    time : ndarray, shape (T,)
        Seconds from the start of the retraction.
    positions : ndarray, shape (T, 3)
        Tool tip (m).
    forces : ndarray, shape (T, 3)
        Tissue force on the tool (N), as measured by the wrist sensor.
    plan : RetractionPlan
    reached_target : bool
        Whether the force reached the target before ``max_length``.
    rule_met : bool
        Whether the final displacement satisfies the rule with the expert's margins.
    max_penetration : float
        Deepest contact penetration seen at the samples (m).
    corrections : int
        How many times the expert steered back.
    fault : str or None
        The executor's fault kind if a fault stopped this retraction (it then ended in the safe
        hold), else None.
    faults : tuple of str
        Fault kinds of the executor that stopped earlier attempts at this retraction (set by
        the episode, which redoes faulted attempts).
    """

    time: np.ndarray
    positions: np.ndarray
    forces: np.ndarray
    plan: RetractionPlan
    reached_target: bool
    rule_met: bool
    max_penetration: float
    corrections: int
    fault: str | None = None
    faults: tuple[str, ...] = ()


def _unit(v: np.ndarray) -> np.ndarray:
    return _exact.unit(v)


def plan_retraction(
    scenario: str,
    next_class: str,
    next_s: float,
    profile: OperatorProfile,
    rng: np.random.Generator,
    lateral_gain: float = 1.0,
    cranial_gain: float = 1.0,
    ventral_gain: float = 1.0,
) -> RetractionPlan:
    """Draw one retraction's plan from ``profile`` for a next point at ``next_s`` on the line.

    Parameters
    ----------
    scenario : str
        Sets the force limit.
    next_class : str
        ``left``, ``middle`` or ``right`` (the third of the line ``next_s`` lies in).
    next_s : float
        Position of the next dissection point along the line in [0, 1].
    profile : OperatorProfile
    rng : numpy.random.Generator
    lateral_gain, cranial_gain, ventral_gain : float
        Scale the lateral, cranial and ventral components (a retry after an attempt that fell
        short in that direction).
    """
    if next_class not in LATERAL_SIGN:
        raise InputError(f"next_class: expected left, middle or right, got {next_class!r}")
    sign = LATERAL_SIGN[next_class]
    u = 2.0 * next_s - 1.0  # -1 left end, +1 right end
    if sign == 0.0:
        # Lean a little away from the side of the middle third the point is on.
        lean = -profile.middle_lean * rng.uniform(0.3, 1.0) * u / (1.0 / 3.0)
        lat_stretch = lean
        lat_follow = lean * rng.uniform(0.5, 1.0)
    else:
        # Pull harder the farther out the point lies (0.8x at the third's border, 1.2x at the end).
        outward = 0.8 + 0.4 * np.clip((abs(u) - 1.0 / 3.0) / (2.0 / 3.0), 0.0, 1.0)
        lat_stretch = sign * lateral_gain * outward * rng.uniform(*profile.lateral)
        lat_follow = lat_stretch * rng.uniform(0.6, 1.0)
    stretch = _unit(
        np.array([lat_stretch, cranial_gain * rng.uniform(*profile.cranial), ventral_gain])
    )
    follow = _unit(
        np.array([lat_follow, cranial_gain, ventral_gain * rng.uniform(*profile.follow_ventral)])
    )
    bend = rng.uniform(*profile.bend_length)
    limit = force_limit(scenario)
    return RetractionPlan(
        next_class=next_class,
        stretch=tuple(float(v) for v in stretch),  # type: ignore[arg-type]
        follow=tuple(float(v) for v in follow),  # type: ignore[arg-type]
        bend_start=float(rng.uniform(0.4, 0.8) * bend),
        bend_length=float(bend),
        cruise_speed=float(rng.uniform(*profile.speed)),
        accel_time=float(rng.uniform(0.2, 0.5)),
        speed_ripple=float(rng.uniform(0.05, 0.2)),
        ripple_freq=float(rng.uniform(0.4, 1.2)),
        ripple_phase=float(rng.uniform(0, 2 * np.pi)),
        tremor=float(profile.tremor),
        tremor_freq=float(rng.uniform(0.2, 0.6)),
        tremor_phase=float(rng.uniform(0, 2 * np.pi)),
        target_force=float(rng.uniform(*profile.pull_strength) * limit),
        force_limit=float(limit),
        correction_gain=float(profile.correction_gain),
        correction_period=float(profile.correction_period),
    )


def rule_met(disp: np.ndarray, next_class: str, cfg: ExpertConfig) -> bool:
    """Whether displacement ``disp`` (shape (3,), m) satisfies the rule with the margins."""
    sign = LATERAL_SIGN[next_class]
    if disp[1] < cfg.margin_cranial or disp[2] < cfg.margin_ventral:
        return False
    if sign == 0.0:
        return bool(abs(disp[0]) <= cfg.middle_max_lateral)
    return bool(sign * disp[0] >= cfg.margin_lateral)


def shortfall(disp: np.ndarray, next_class: str, cfg: ExpertConfig) -> tuple[bool, bool, bool]:
    """Which of (lateral, cranial, ventral) fall short of the expert's margins."""
    sign = LATERAL_SIGN[next_class]
    lateral = sign != 0.0 and sign * disp[0] < cfg.margin_lateral
    return bool(lateral), bool(disp[1] < cfg.margin_cranial), bool(disp[2] < cfg.margin_ventral)


def _correction(
    disp: np.ndarray, fraction: float, next_class: str, cfg: ExpertConfig, gain: float
) -> np.ndarray:
    """Steering (unnormalised direction change) when the displacement lags behind the rule.

    ``fraction`` is how far the force has come towards the target (0..1): the nearer the stop,
    the more of the margins the displacement should already have.
    """
    sign = LATERAL_SIGN[next_class]
    need = min(1.0, 0.3 + fraction)
    out = np.zeros(3)
    if sign != 0.0 and sign * disp[0] < need * cfg.margin_lateral:
        out[0] = sign
    if sign == 0.0 and abs(disp[0]) > 0.6 * cfg.middle_max_lateral:
        out[0] = -np.sign(disp[0])
    if disp[1] < need * cfg.margin_cranial:
        out[1] = 1.0
    if disp[2] < need * cfg.margin_ventral:
        out[2] = 1.0
    return gain * 0.5 * out


class _ExpertGuide:
    """The expert's plan as a :class:`dkmp.robot.control.executor.Guide`: one target per control
    period; steers at the recording samples; ends when the tension it aims at is reached with
    the rule met, or at ``max_length`` (the force limit itself is the executor's stop)."""

    end_reason = "goal_reached"

    def __init__(
        self, scene: Scene, plan: RetractionPlan, cfg: ExpertConfig, per_sample: int
    ) -> None:
        self.scene, self.plan, self.cfg, self.per_sample = scene, plan, cfg, per_sample
        self.stretch = np.asarray(plan.stretch)
        self.follow = np.asarray(plan.follow)
        self.progress, self.reached_end = 0.0, False
        self.corrections, self.worst = 0, scene.penetration()
        self.why = ""

    def begin(self, tool: np.ndarray, dt: float) -> None:
        self.start, self.point, self.dt = tool.copy(), tool.copy(), dt
        self.steer = np.zeros(3)
        self.next_correction = self.plan.correction_period
        self.k = 0  # control periods done
        self.sample_time = 0.0
        self.timestep = self.scene.config.timestep
        self.chunk = int(round(dt / self.timestep))

    def next_target(self, position: np.ndarray, force: np.ndarray) -> np.ndarray | None:
        plan, cfg = self.plan, self.cfg
        if self.k > 0:
            if self.k % self.per_sample == 0:
                self.worst = max(self.worst, self.scene.penetration())
            magnitude = _exact.norm(force)
            disp = position - self.start
            if magnitude >= plan.target_force and rule_met(disp, plan.next_class, cfg):
                self.why = f"the expert's tension of {plan.target_force:.2f} N, with the rule met"
                return None
            if self.progress >= cfg.max_length:
                self.why = f"the expert's longest path ({cfg.max_length * 1e3:.0f} mm)"
                return None
            if self.k % self.per_sample == 0:
                t = self.sample_time + self.per_sample * self.chunk * self.timestep
                if t >= self.next_correction and plan.correction_gain > 0:
                    self.next_correction += plan.correction_period
                    fraction = min(1.0, magnitude / plan.target_force)
                    change = _correction(disp, fraction, plan.next_class, cfg, plan.correction_gain)
                    if np.any(change):
                        self.corrections += 1
                    self.steer = 0.7 * self.steer + change
        # Times as the recording's: sample start plus the physics steps into the sample.
        within = self.k % self.per_sample
        if self.k > 0 and within == 0:
            self.sample_time += self.per_sample * self.chunk * self.timestep
        t_now = self.sample_time + (within + 1) * self.chunk * self.timestep
        ramp = min(1.0, t_now / plan.accel_time)
        ripple = 1 + plan.speed_ripple * math.sin(
            2 * math.pi * plan.ripple_freq * t_now + plan.ripple_phase
        )
        ds = plan.cruise_speed * ramp * ripple * self.chunk * self.timestep
        w = np.clip((self.progress - plan.bend_start) / plan.bend_length, 0.0, 1.0)
        w = w * w * (3 - 2 * w)
        direction = _unit((1 - w) * self.stretch + w * self.follow + self.steer)
        self.point = self.point + direction * ds
        self.progress += ds
        wobble = (
            plan.tremor
            * math.sin(2 * math.pi * plan.tremor_freq * t_now + plan.tremor_phase)
            * min(1.0, self.progress / 0.01)
        )
        self.k += 1
        return self.point + wobble * _LATERAL_AXIS

    def end_message(self, force: float) -> str:
        return f"reached {self.why} at {force:.2f} N"


_LATERAL_AXIS = np.array([1.0, 0.0, 0.0])


def retract(scene: Scene, plan: RetractionPlan, cfg: ExpertConfig = ExpertConfig()) -> Retraction:
    """Perform one retraction on ``scene`` (grasping, at rest) and record it.

    The expert plans; the force-limited executor (:meth:`dkmp.robot.control.executor.Executor.run`)
    pulls, with the scene's tool as the robot (:class:`dkmp.sim.scene_robot.SceneRobot`), the
    plan's force limit and the demonstrator's speed limit, and the confirm given by the
    demonstrator's own hand (an auto trigger).  After the stop the tool holds while the tissue
    settles for ``cfg.settle_time``.

    Parameters
    ----------
    scene : Scene
    plan : RetractionPlan
    cfg : ExpertConfig

    Returns
    -------
    Retraction

    A fault of the executor (a force spike of the contact model, say) ends the pull in the
    safe hold like a limit stop; the recording then says so (``Retraction.fault``) and the
    episode redoes the retraction.
    """
    from dkmp.robot.control.executor import Executor
    from dkmp.robot.control.trigger import AutoTrigger
    from dkmp.scenario import SafetyConfig
    from dkmp.sim.scene_robot import SceneRobot

    if scene.grasp_vertex < 0:
        raise InputError("scene: the tool must hold the tissue before a retraction")
    steps = max(1, int(round(1.0 / (cfg.sample_rate * scene.config.timestep))))
    chunk = max(1, min(cfg.check_steps, steps))
    if steps % chunk:
        raise InputError(
            f"check_steps: expected a divisor of the {steps} physics steps per sample, got "
            f"{cfg.check_steps}"
        )
    per_sample = steps // chunk
    robot = SceneRobot(scene, chunk)
    safety = SafetyConfig(force_limit=plan.force_limit, max_speed=cfg.max_speed)
    guide = _ExpertGuide(scene, plan, cfg, per_sample)
    outcome = Executor(robot, safety, AutoTrigger()).run(guide)
    positions = list(outcome.positions[::per_sample])
    forces = list(outcome.forces[::per_sample])
    # Hold until the next recording sample (the stop fell between two), then settle.
    stopped_in = (len(outcome.times) - 1) % per_sample
    settle_samples = int(round(cfg.settle_time * cfg.sample_rate))
    todo = [per_sample - stopped_in] if stopped_in else []
    todo += [per_sample] * (settle_samples - (1 if stopped_in else 0) - (0 if stopped_in else 1))
    worst = guide.worst if stopped_in else max(guide.worst, scene.penetration())
    for n in todo:
        scene.step(n * chunk)
        positions.append(scene.grasper_position())
        forces.append(scene.tissue_force())
        worst = max(worst, scene.penetration())
    positions_arr = np.asarray(positions)
    return Retraction(
        time=np.arange(len(positions_arr)) * (steps * scene.config.timestep),
        positions=positions_arr,
        forces=np.asarray(forces),
        plan=plan,
        reached_target=bool(outcome.final_force_N >= plan.target_force),
        rule_met=rule_met(positions_arr[-1] - positions_arr[0], plan.next_class, cfg),
        max_penetration=float(worst),
        corrections=guide.corrections,
        fault=outcome.fault,
    )
