"""The scripted expert: retracts the gallbladder like the paper's demonstrators.

From the grasping point the expert first *stretches* (mostly ventrally, up, with the lateral
component that suits the next dissection point) and then *follows the gallbladder's curvature*
(turning cranially, folding the gallbladder back over the liver). Laterally it pulls to the
right (+x) when the next dissection point is on the left, to the left when it is on the right,
and stays near the middle when it is in the middle. It moves at a human-like, varying speed and
stops when the wrist force reaches its target tension (a random fraction of the scenario's
force limit), but not before its path satisfies the retraction rule with a margin. Everything
runs through the physics: the positions are the grasper tip's, the forces what its wrist sensor
measured.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp.errors import InputError
from dkmp.sim.scene import Scene

#: Lateral sign of the retraction per class of the next dissection point.
LATERAL_SIGN: dict[str, float] = {"left": 1.0, "middle": 0.0, "right": -1.0}


@dataclass(frozen=True)
class ExpertConfig:
    """Behaviour of the scripted expert; ranges are sampled uniformly per demonstration.

    Attributes
    ----------
    sample_rate : float
        Recording rate in Hz.
    speed : (float, float)
        Cruise speed range of the grasper in m/s.
    target_fraction : (float, float)
        Target tension as a fraction of the scenario's force limit.
    lateral_stretch, lateral_follow : (float, float)
        Lateral component (relative to the ventral one = 1, resp. cranial one = 1) of the
        stretch and follow directions for left/right classes.
    middle_lateral : float
        Largest lateral component for the middle class.
    cranial_stretch : (float, float)
        Cranial component of the stretch direction (ventral = 1).
    ventral_follow : (float, float)
        Ventral component of the follow direction (cranial = 1).
    bend_length : (float, float)
        Path length (m) over which the direction turns from stretch to follow.
    wobble : float
        Amplitude (m) of the slow lateral hand wobble.
    margin_lateral, margin_cranial, margin_ventral : float
        The expert keeps pulling until its displacement exceeds these (m): lateral for
        left/right classes, cranial and ventral for all.
    middle_max_lateral : float
        Largest lateral displacement (m) allowed for the middle class.
    max_length : float
        Longest path (m); reached only if the tissue never builds the target tension.
    settle_time : float
        Time (s) recorded after the stop while the grasper settles.
    """

    sample_rate: float = 25.0
    speed: tuple[float, float] = (0.015, 0.028)
    target_fraction: tuple[float, float] = (0.6, 0.92)
    lateral_stretch: tuple[float, float] = (0.45, 0.8)
    lateral_follow: tuple[float, float] = (0.35, 0.75)
    middle_lateral: float = 0.04
    cranial_stretch: tuple[float, float] = (0.25, 0.5)
    ventral_follow: tuple[float, float] = (0.25, 0.6)
    bend_length: tuple[float, float] = (0.012, 0.03)
    wobble: float = 0.0012
    margin_lateral: float = 0.012
    margin_cranial: float = 0.007
    margin_ventral: float = 0.007
    middle_max_lateral: float = 0.006
    max_length: float = 0.13
    settle_time: float = 0.4


@dataclass(eq=False)
class Retraction:
    """One recorded retraction.

    Attributes
    ----------
    time : ndarray, shape (T,)
    positions : ndarray, shape (T, 3)
        Grasper tip (m).
    forces : ndarray, shape (T, 3)
        Tissue force on the grasper (N), as measured by the wrist sensor.
    target_force : float
        Tension (N) the expert aimed for.
    reached_target : bool
        Whether the force reached ``target_force`` before ``max_length``.
    rule_met : bool
        Whether the final displacement satisfies the retraction rule with the margins.
    """

    time: np.ndarray
    positions: np.ndarray
    forces: np.ndarray
    target_force: float
    reached_target: bool
    rule_met: bool


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def plan_directions(
    next_class: str, cfg: ExpertConfig, rng: np.random.Generator, lateral_gain: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Stretch and follow directions, each a unit vector of shape (3,).

    ``lateral_gain`` scales the lateral components (a retry after a too-medial attempt).
    """
    if next_class not in LATERAL_SIGN:
        raise InputError(f"next_class: expected left, middle or right, got {next_class!r}")
    sign = LATERAL_SIGN[next_class]
    if sign == 0.0:
        lat1 = rng.uniform(-cfg.middle_lateral, cfg.middle_lateral)
        lat2 = rng.uniform(-cfg.middle_lateral, cfg.middle_lateral)
    else:
        lat1 = sign * lateral_gain * rng.uniform(*cfg.lateral_stretch)
        lat2 = sign * lateral_gain * rng.uniform(*cfg.lateral_follow)
    stretch = _unit(np.array([lat1, rng.uniform(*cfg.cranial_stretch), 1.0]))
    follow = _unit(np.array([lat2, 1.0, rng.uniform(*cfg.ventral_follow)]))
    return stretch, follow


def rule_met(disp: np.ndarray, next_class: str, cfg: ExpertConfig) -> bool:
    """Whether displacement ``disp`` (shape (3,), m) satisfies the rule with the margins."""
    sign = LATERAL_SIGN[next_class]
    if disp[1] < cfg.margin_cranial or disp[2] < cfg.margin_ventral:
        return False
    if sign == 0.0:
        return True
    return sign * disp[0] >= cfg.margin_lateral


def retract(
    scene: Scene,
    next_class: str,
    rng: np.random.Generator,
    cfg: ExpertConfig = ExpertConfig(),
    lateral_gain: float = 1.0,
) -> Retraction:
    """Perform one retraction on ``scene`` (which must be at rest) and record it.

    Parameters
    ----------
    scene : Scene
    next_class : str
        ``left``, ``middle`` or ``right``.
    rng : numpy.random.Generator
        All of the expert's variation comes from here.
    cfg : ExpertConfig
    lateral_gain : float
        Scales the lateral components of the plan.

    Returns
    -------
    Retraction
    """
    grasp = scene.grasp_point
    stretch, follow = plan_directions(next_class, cfg, rng, lateral_gain)
    bend = rng.uniform(*cfg.bend_length)
    bend_start = rng.uniform(0.3, 0.7) * bend
    cruise = rng.uniform(*cfg.speed)
    accel_time = rng.uniform(0.2, 0.5)  # s to reach cruise speed, like a hand starting
    speed_ripple = rng.uniform(0.05, 0.2)
    ripple_freq = rng.uniform(0.4, 1.2)  # Hz
    ripple_phase = rng.uniform(0, 2 * np.pi)
    wobble_freq = rng.uniform(0.2, 0.6)  # Hz
    wobble_phase = rng.uniform(0, 2 * np.pi)
    target = rng.uniform(*cfg.target_fraction) * scene.material.force_limit
    lateral_axis = np.array([1.0, 0.0, 0.0])

    dt_sample = 1.0 / cfg.sample_rate
    steps = max(1, int(round(dt_sample / scene.config.timestep)))
    times, positions, forces = [0.0], [scene.grasper_position()], [scene.tissue_force()]
    arc = 0.0
    point = grasp.copy()
    t = 0.0
    reached = False
    stopping_at = None
    settle_samples = int(round(cfg.settle_time * cfg.sample_rate))
    while True:
        t += dt_sample
        if stopping_at is None:
            ramp = min(1.0, t / accel_time)
            speed = (
                cruise
                * ramp
                * (1 + speed_ripple * np.sin(2 * np.pi * ripple_freq * t + ripple_phase))
            )
            ds = speed * dt_sample
            # Direction turns smoothly from stretch to follow between bend_start and +bend.
            w = np.clip((arc - bend_start) / bend, 0.0, 1.0)
            w = w * w * (3 - 2 * w)
            direction = _unit((1 - w) * stretch + w * follow)
            point = point + direction * ds
            arc += ds
        wobble = (
            cfg.wobble * np.sin(2 * np.pi * wobble_freq * t + wobble_phase) * min(1, arc / 0.01)
        )
        scene.command_grasper(point + wobble * lateral_axis)
        scene.step(steps)
        pos = scene.grasper_position()
        force = scene.tissue_force()
        times.append(t)
        positions.append(pos)
        forces.append(force)
        if stopping_at is None:
            magnitude = np.linalg.norm(force)
            strong = magnitude >= target
            at_limit = magnitude >= scene.material.force_limit
            if (
                (strong and rule_met(pos - grasp, next_class, cfg))
                or at_limit
                or (arc >= cfg.max_length)
            ):
                reached = bool(strong)
                stopping_at = len(times)
        elif len(times) - stopping_at >= settle_samples:
            break
    return Retraction(
        time=np.asarray(times),
        positions=np.asarray(positions),
        forces=np.asarray(forces),
        target_force=float(target),
        reached_target=reached,
        rule_met=rule_met(positions[-1] - grasp, next_class, cfg),
    )
