"""Simulated demonstration datasets: one demonstration per (seed, index), in worker processes.

Each demonstration's randomness comes from ``numpy.random.default_rng([seed, index])`` only, so
a dataset is the same, byte for byte, whatever the number of workers. Classes are assigned in
turn (``left, middle, right, left, ...``) so that ``n_demos`` divisible by three gives exactly
``n_demos / 3`` per class; ex vivo specimens alternate within each class. Dissection progress is
stratified within each class over [0, 1] (from fully attached to nearly separated), and the
next dissection point is spread over its class's third of the dissection line.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np

from dkmp.data import CLASSES, Demonstration, DemonstrationSet
from dkmp.errors import DatasetError, InputError
from dkmp.sim.anatomy import SPECIMENS
from dkmp.sim.camera import CameraConfig, point_cloud, render
from dkmp.sim.expert import ExpertConfig, Retraction, retract
from dkmp.sim.scene import SceneConfig, SceneSpec, build_scene, segmentation_lookup

#: Where the next dissection point lies on the line (u in [-1, 1]) for each class: inside the
#: class's third of the line, kept clear of the borders between thirds.
NEXT_U_RANGE: dict[str, tuple[float, float]] = {
    "left": (-0.92, -0.42),
    "middle": (-0.24, 0.24),
    "right": (0.42, 0.92),
}
#: Range of the grasp's across-coordinate and of its place on the free flap (neck=0, line=1).
GRASP_U_RANGE = (-0.45, 0.45)
GRASP_FRACTION_RANGE = (0.05, 0.3)
#: Attempts per demonstration; a retry pulls more laterally (gain grows by LATERAL_RETRY_GAIN).
MAX_ATTEMPTS = 6
LATERAL_RETRY_GAIN = 0.35
#: Smallest dataset that gets the paper split stored (one per class in each split).
MIN_SPLIT_DEMOS = 9
#: Version of the generator, stored in the metadata.
GENERATOR_VERSION = 1


@dataclass(frozen=True)
class GenerationConfig:
    """Everything that shapes a simulated dataset besides scenario, size and seed."""

    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = CameraConfig()
    expert: ExpertConfig = ExpertConfig()
    segmentation: bool = True


def demo_spec(scenario: str, n_demos: int, seed: int, index: int) -> tuple[SceneSpec, str]:
    """Scene specification and class of demonstration ``index`` (deterministic)."""
    rng = np.random.default_rng([seed, index, 0])
    cls = CLASSES[index % len(CLASSES)]
    per_class = -(-n_demos // len(CLASSES))
    j = index // len(CLASSES)
    specimens = list(SPECIMENS[scenario])
    specimen = specimens[j % len(specimens)]
    progress = float(np.clip((j + rng.uniform()) / per_class, 0.0, 1.0))
    spec = SceneSpec(
        scenario=scenario,
        specimen=specimen,
        progress=progress,
        grasp_u=float(rng.uniform(*GRASP_U_RANGE)),
        grasp_fraction=float(rng.uniform(*GRASP_FRACTION_RANGE)),
        next_u=float(rng.uniform(*NEXT_U_RANGE[cls])),
    )
    return spec, cls


def simulate_demo(
    scenario: str,
    n_demos: int,
    seed: int,
    index: int,
    config: GenerationConfig = GenerationConfig(),
) -> Demonstration:
    """Build the scene, photograph it, let the expert retract, and return the record."""
    spec, cls = demo_spec(scenario, n_demos, seed, index)
    scene = build_scene(spec, config.scene, config.camera)
    rng = np.random.default_rng([seed, index, 1])
    frame = render(scene.model, scene.data, config.camera, segmentation_lookup(scene.model))
    margin = config.camera.crop_margin
    lo = scene.line_points[:, :2].min(axis=0) - margin
    hi = scene.line_points[:, :2].max(axis=0) + margin
    lo[1] = scene.anatomy.neck_y - margin
    cloud, _ = point_cloud(frame, config.camera, rng, crop=(lo, hi))
    rec: Retraction | None = None
    attempts = 0
    for attempts in range(1, MAX_ATTEMPTS + 1):
        scene.reset()
        gain = 1.0 + LATERAL_RETRY_GAIN * (attempts - 1)
        rec = retract(scene, cls, rng, config.expert, lateral_gain=gain)
        if rec.rule_met:
            break
    if rec is None or not rec.rule_met:
        raise DatasetError(
            f"demonstration {index}: the expert could not meet the retraction rule in "
            f"{MAX_ATTEMPTS} attempts ({spec})"
        )
    extra = {
        "progress": spec.progress,
        "force_limit": scene.material.force_limit,
        "target_force": rec.target_force,
        "reached_target": rec.reached_target,
        "material": scene.material.name,
        "grasp_u": spec.grasp_u,
        "grasp_fraction": spec.grasp_fraction,
        "next_u": spec.next_u,
        "expert_attempts": attempts,
        "camera_position": [float(v) for v in config.camera.position],
        "simulated": True,
    }
    return Demonstration(
        time=rec.time.astype(np.float64),
        positions=rec.positions.astype(np.float64),
        forces=rec.forces.astype(np.float64),
        landmarks=scene.landmarks.astype(np.float64),
        next_class=cls,
        scenario=scenario,
        specimen=spec.specimen,
        image=frame.rgb,
        point_cloud=cloud,
        segmentation=frame.segmentation if config.segmentation else None,
        extra=extra,
    )


def _work(job: tuple[str, int, int, int, GenerationConfig]) -> tuple[int, Demonstration]:
    scenario, n_demos, seed, index, config = job
    return index, simulate_demo(scenario, n_demos, seed, index, config)


def _check(scenario: str, n_demos: int, n_workers: int) -> None:
    if scenario not in SPECIMENS:
        raise InputError(f"scenario: expected one of {', '.join(SPECIMENS)}, got {scenario!r}")
    if not isinstance(n_demos, int) or n_demos < 3 or n_demos % len(CLASSES):
        raise InputError(
            f"n_demos: expected a multiple of 3 (uniform classes) of at least 3, got {n_demos!r}"
        )
    if not isinstance(n_workers, int) or n_workers < 1:
        raise InputError(f"n_workers: expected a positive integer, got {n_workers!r}")


def iter_demos(
    scenario: str,
    n_demos: int,
    seed: int,
    n_workers: int = 2,
    config: GenerationConfig = GenerationConfig(),
) -> Iterator[tuple[int, Demonstration]]:
    """Yield ``(index, demonstration)`` as they finish (any order)."""
    _check(scenario, n_demos, n_workers)
    jobs = [(scenario, n_demos, int(seed), i, config) for i in range(n_demos)]
    if n_workers == 1:
        for job in jobs:
            yield _work(job)
        return
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(processes=n_workers) as pool:
        yield from pool.imap_unordered(_work, jobs, chunksize=1)


def generate_dataset(
    scenario: str,
    n_demos: int,
    seed: int,
    n_workers: int = 2,
    progress: bool = True,
    config: GenerationConfig = GenerationConfig(),
) -> DemonstrationSet:
    """Simulate ``n_demos`` demonstrations of ``scenario`` and return them with the paper split.

    Parameters
    ----------
    scenario : str
        ``phantom`` or ``ex-vivo``.
    n_demos : int
        A multiple of three (uniform classes); the paper has 252 (phantom) and 270 (ex vivo).
    seed : int
        Same seed, same dataset (whatever ``n_workers``).
    n_workers : int
        Worker processes (``spawn`` context); 1 runs in this process.
    progress : bool
        Show a tqdm progress bar on stderr.
    config : GenerationConfig

    Returns
    -------
    DemonstrationSet
        Demonstrations in index order, with ``with_paper_split(seed)`` applied (no split for
        fewer than nine demonstrations).
    """
    _check(scenario, n_demos, n_workers)
    demos: list[Demonstration | None] = [None] * n_demos
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_demos, desc=f"simulating {scenario}", unit="demo")
    try:
        for index, demo in iter_demos(scenario, n_demos, seed, n_workers, config):
            demos[index] = demo
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    metadata = {
        "generator": "dkmp.sim",
        "generator_version": GENERATOR_VERSION,
        "scenario": scenario,
        "seed": int(seed),
        "n_demos": n_demos,
        "specimens": list(SPECIMENS[scenario]),
        "camera": asdict(config.camera),
        "image_roi": list(config.camera.image_roi),
        "scene": asdict(config.scene),
        "expert": asdict(config.expert),
        "seconds": round(time.perf_counter() - start, 3),
    }
    dataset = DemonstrationSet([d for d in demos if d is not None], metadata=metadata)
    if n_demos < MIN_SPLIT_DEMOS:
        return dataset  # too few to split (three classes x three splits)
    return dataset.with_paper_split(int(seed))
