"""A simulated surgery: retract, cut, re-grasp, retract ... on one scene, without a reset.

An *episode* is one surgery on one specimen by one operator. It starts from a straight
dissection line at some progress and then, for every step of its plan: the operator grasps the
free part of the gallbladder, the surgeon shows the next dissection point with the instrument,
the camera takes the image and the point cloud, the landmarks are clicked, the operator
retracts (force limited), the surgeon cuts at the next dissection point while the tissue is
held under tension, the operator eases off and lets go, and the tissue settles. The scene's
state carries over from one step to the next: the line advances where it was cut, and may
curve. Each step is one demonstration.

Randomness: the plan (:class:`EpisodePlan`, drawn in :mod:`dkmp.sim.generate`) and the
execution stream both come from seeds that include the scenario, the dataset seed and the
episode index, so a dataset is the same whatever the number of worker processes and the two
scenarios share no random draws.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp import _exact
from dkmp.data import Demonstration
from dkmp.errors import InputError
from dkmp.landmarks import validate_landmarks
from dkmp.sim.camera import CameraConfig, point_cloud
from dkmp.sim.dissection import CLASS_RANGES
from dkmp.sim.expert import (
    ExpertConfig,
    Retraction,
    plan_retraction,
    retract,
    shortfall,
)
from dkmp.sim.looks import Lighting
from dkmp.sim.operators import get_profile
from dkmp.sim.recovery import recover_landmarks
from dkmp.sim.scene import GRASP_SETTLE_TIME, Scene, SceneConfig, SceneSpec, build_scene

#: After the cut the tissue is held this long (s) before the force is read again.
CUT_HOLD_TIME = 0.1
#: The operator eases the grasper back towards where the retraction started over this time (s),
#: lets go, and the tissue settles for the second time (s).
RELAX_TIME = 0.25
RELEASE_SETTLE_TIME = 0.45
#: ... to this height (m) above the retraction's start.
RELAX_HEIGHT = 0.02


@dataclass(frozen=True)
class StepPlan:
    """One retraction of an episode, as drawn before the simulation.

    Attributes
    ----------
    next_class : str
        Third of the line the next dissection point lies in.
    s_in_class : float
        Where in that third (0..1); the point is at ``lo + s_in_class * (hi - lo)`` of the
        line's length.
    grasp_u, grasp_fraction : float
        Grasp across the gallbladder (-1..1) and along the free flap (neck 0, line 1).
    cut_half_width : float
        Lateral half-width (m) of the cut that follows the retraction.
    lighting : Lighting
    """

    next_class: str
    s_in_class: float
    grasp_u: float
    grasp_fraction: float
    cut_half_width: float
    lighting: Lighting

    @property
    def next_s(self) -> float:
        lo, hi = CLASS_RANGES[self.next_class]
        return lo + self.s_in_class * (hi - lo)


@dataclass(frozen=True)
class EpisodePlan:
    """One surgery: specimen, placement, operator, start of the line and its steps."""

    scenario: str
    specimen: str
    index: int
    first_demo: int
    start_progress: float
    offset: tuple[float, float]
    operator: str
    steps: tuple[StepPlan, ...]

    def first_scene_spec(self) -> SceneSpec:
        """The scene at the surgery's start, grasped as its first step plans."""
        first = self.steps[0]
        return SceneSpec(
            scenario=self.scenario,
            specimen=self.specimen,
            progress=self.start_progress,
            grasp_u=first.grasp_u,
            grasp_fraction=first.grasp_fraction,
            next_u=2.0 * first.next_s - 1.0,
            offset=self.offset,
        )


@dataclass(frozen=True)
class EpisodeStreams:
    """An episode's random streams, kept apart so that, e.g., the number of valid pixels in a
    point cloud cannot change what the expert does next."""

    expert: np.random.Generator
    camera: np.random.Generator
    clicks: np.random.Generator


@dataclass(frozen=True)
class EpisodeConfig:
    """Everything besides the plan that shapes an episode's demonstrations."""

    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = CameraConfig()
    expert: ExpertConfig = ExpertConfig()
    segmentation: bool = True
    store_scene_model: bool = False


def cloud_crop(scene: Scene, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """x, y box around the line, the neck and the tools, grown by ``margin``."""
    marks = scene.landmarks
    pts = np.concatenate([scene.dissection_line()[:, :2], marks[:, :2]])
    return pts.min(axis=0) - margin, pts.max(axis=0) + margin


def _retract_until_rule(
    scene: Scene, plan: EpisodePlan, step: StepPlan, rng: np.random.Generator, cfg: ExpertConfig
) -> tuple[Retraction, int]:
    """Retract; redo from the same state (stronger lateral pull) while the rule is missed."""
    profile = get_profile(plan.operator)
    before = scene.snapshot()
    gains = np.ones(3)  # lateral, cranial, ventral
    attempt = 1
    faults: list[str] = []
    while True:
        rplan = plan_retraction(plan.scenario, step.next_class, scene.next_s, profile, rng, *gains)
        rec = retract(scene, rplan, cfg)
        if rec.fault is not None and attempt < cfg.max_attempts:
            # The executor's safety checks stopped it (a contact-model force spike): redo from
            # the same state with a fresh plan, as a demonstrator would after a safety stop.
            faults.append(rec.fault)
            scene.restore(before)
            attempt += 1
            continue
        rec.faults = tuple(faults)
        if rec.rule_met or attempt >= cfg.max_attempts:
            # After the last attempt the demonstration is kept as it is (and marked: rule_met,
            # expert_fault): people's demonstrations are not all perfect either.
            return rec, attempt
        # Redo from the same state, pulling more in the directions that fell short.
        short = shortfall(rec.positions[-1] - rec.positions[0], step.next_class, cfg)
        gains *= np.where(short, cfg.retry_lateral_gain, 1.0)
        scene.restore(before)
        attempt += 1


def relax_and_release(scene: Scene, start: np.ndarray, seconds: float = RELAX_TIME) -> None:
    """Ease the grasper back over ``start`` (in ``seconds``), open the jaws, let the tissue
    settle."""
    # Back to just above where the retraction started: pressing the held tissue down onto the
    # liver at the speed of this move would push it into the liver.
    scene.move_grasper(start + np.array([0.0, 0.0, RELAX_HEIGHT]), seconds, relax=True)
    scene.release()
    scene.command_grasper(scene.grasper_position() + np.array([0.0, 0.0, 0.02]))
    scene.settle(RELEASE_SETTLE_TIME, relax=True)


def run_episode(
    plan: EpisodePlan, rng: EpisodeStreams, config: EpisodeConfig = EpisodeConfig()
) -> list[Demonstration]:
    """Simulate the episode and return its demonstrations in order.

    Parameters
    ----------
    plan : EpisodePlan
    rng : EpisodeStreams
        The execution streams (expert's draws, stereo noise, clicks).
    config : EpisodeConfig
    """
    profile = get_profile(plan.operator)
    scene = build_scene(
        plan.first_scene_spec(),
        config.scene,
        config.camera,
    )
    demos: list[Demonstration] = []
    try:
        for k, step in enumerate(plan.steps):
            if k > 0:
                scene.grasp(scene.grasp_vertex_for(step.grasp_u, step.grasp_fraction))
                scene.settle(GRASP_SETTLE_TIME)
            scene.set_next_point(step.next_s)
            scene.set_lighting(step.lighting)
            demos.append(_one_step(scene, plan, k, step, profile.click_scale, rng, config))
            if k + 1 < len(plan.steps):
                relax_and_release(scene, demos[-1].positions[0])
    finally:
        scene.close()
    return demos


def _one_step(
    scene: Scene,
    plan: EpisodePlan,
    k: int,
    step: StepPlan,
    click_scale: float,
    rng: EpisodeStreams,
    config: EpisodeConfig,
) -> Demonstration:
    cam = config.camera
    frame = scene.render()
    exact = scene.landmarks
    cloud, _ = point_cloud(frame, cam, rng.camera, crop=cloud_crop(scene, cam.crop_margin))
    clicked, clicked_ok = click_landmarks(cloud, exact, cam, rng.clicks, click_scale)
    model_bytes = scene.scene_model_bytes() if config.store_scene_model else None
    hidden = hidden_state(scene, plan, k, step)
    rest_force = _exact.norm(scene.tissue_force())
    # A demonstration that misses the rule after every retry is kept as it is (and marked):
    # people's demonstrations are not all perfect either; docs/simulation.md gives the rate.
    rec, attempts = _retract_until_rule(scene, plan, step, rng.expert, config.expert)
    before_cut = _exact.norm(scene.tissue_force())
    released = scene.cut(half_width=step.cut_half_width)
    scene.settle(CUT_HOLD_TIME)
    after_cut = _exact.norm(scene.tissue_force())
    extra = {
        **hidden,
        "retraction": rec.plan.to_dict(),
        "target_force": rec.plan.target_force,
        "force_limit": rec.plan.force_limit,
        "reached_target": rec.reached_target,
        "landmarks_clicked": clicked_ok,
        "expert_attempts": attempts,
        "expert_faults": list(rec.faults),
        "expert_fault": rec.fault,
        "rule_met": rec.rule_met,
        "expert_corrections": rec.corrections,
        "rest_force": rest_force,
        "max_penetration": rec.max_penetration,
        "force_before_cut": before_cut,
        "force_after_cut": after_cut,
        "cut_vertices": [int(v) for v in released],
        "camera_position": [float(v) for v in cam.position],
        "simulated": True,
    }
    return Demonstration(
        time=rec.time.astype(np.float64),
        positions=rec.positions.astype(np.float64),
        forces=rec.forces.astype(np.float64),
        landmarks=clicked.astype(np.float64),
        next_class=step.next_class,
        scenario=plan.scenario,
        specimen=plan.specimen,
        image=frame.rgb,
        point_cloud=cloud,
        segmentation=frame.segmentation if config.segmentation else None,
        extra=extra,
        landmarks_exact=exact.astype(np.float64),
        scene_model=model_bytes,
    )


#: Rounds of clicking the five landmarks before the surgeon's clicks are given up on.
MAX_CLICK_ROUNDS = 5


def click_landmarks(
    cloud: np.ndarray,
    exact: np.ndarray,
    cam: CameraConfig,
    rng: np.random.Generator,
    scale: float,
) -> tuple[np.ndarray, bool]:
    """The clicked landmarks; clicked again while the GUI would refuse them (too close ends).

    After :data:`MAX_CLICK_ROUNDS` refused rounds the exact landmarks are used (and marked).
    """
    for _ in range(MAX_CLICK_ROUNDS):
        clicked = recover_landmarks(cloud, exact, cam, rng, scale=scale)
        try:
            validate_landmarks(clicked)
        except InputError:
            continue
        return clicked, True
    return exact.copy(), False


def hidden_state(scene: Scene, plan: EpisodePlan, k: int, step: StepPlan) -> dict[str, object]:
    """Every scene parameter a method does not see directly (for oracle regressions)."""
    r, c = scene.layout.row_col(scene.grasp_vertex)
    line = scene.attachment.boundary
    grasp_uv = scene.layout.uv[scene.grasp_vertex]
    return {
        "episode": plan.index,
        "step": k,
        "progress": scene.progress(),
        "start_progress": plan.start_progress,
        "line_rows": [int(v) for v in line],
        "next_s": scene.next_s,
        "next_u": 2.0 * scene.next_s - 1.0,
        "grasp_vertex": int(scene.grasp_vertex),
        "grasp_row": int(r),
        "grasp_col": int(c),
        "grasp_u": float(grasp_uv[0]),
        "grasp_v": float(grasp_uv[1]),
        "grasp_rows_from_line": int(line[c] - r),
        "grasp_plan": {"u": step.grasp_u, "fraction": step.grasp_fraction},
        "cut_half_width": step.cut_half_width,
        "material": scene.material.to_dict(),
        "operator": get_profile(plan.operator).to_dict(),
        "lighting": step.lighting.to_dict(),
        "specimen_offset": [float(v) for v in plan.offset],
        "specimen_appearance": plan.specimen,
    }
