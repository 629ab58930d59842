"""Simulated demonstration datasets: surgeries (episodes) of several retractions, in workers.

A dataset of ``n_demos`` demonstrations is made of episodes of :data:`EPISODE_LENGTH`
retractions (the last one may be shorter), each a surgery on one specimen by one operator
(:mod:`dkmp.sim.surgery`). Within an episode each class of next dissection point appears
equally often in a random order, so ``n_demos`` divisible by three gives exactly
``n_demos / 3`` per class; ex vivo specimens alternate from one episode to the next. Episodes
start at dissection progress stratified over [0, :data:`START_PROGRESS_MAX`] in a random
order; each cut advances the line, so the demonstrations cover the procedure from fully
attached to nearly separated. The next dissection point lies anywhere along the line; its class
is the third of the line it lies in.

Random streams: every draw comes from ``numpy.random.default_rng([seed, salt, ...])`` where
``salt`` is derived from the scenario's name (:func:`scenario_salt`), so the phantom and ex vivo
datasets made with the same seed share nothing (no cross-scenario twins), and a dataset is the
same, byte for byte, whatever the number of workers.
"""

from __future__ import annotations

import multiprocessing
import time
import zlib
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from dkmp._pool import close_pool
from dkmp.data import CLASSES, Demonstration, DemonstrationSet
from dkmp.errors import InputError
from dkmp.sim.anatomy import SPECIMENS
from dkmp.sim.camera import CameraConfig
from dkmp.sim.expert import ExpertConfig
from dkmp.sim.looks import sample_lighting
from dkmp.sim.operators import PROFILES
from dkmp.sim.scene import SceneConfig
from dkmp.sim.surgery import EpisodeConfig, EpisodePlan, EpisodeStreams, StepPlan, run_episode

#: Retractions per simulated surgery (a multiple of three: every class equally often).
EPISODE_LENGTH = 6
#: Episodes start at a dissection progress up to this (the cuts advance it further).
START_PROGRESS_MAX = 0.8
#: Ranges of the planned grasp (across; along the free flap from the neck) and of the cut's
#: lateral half-width (m).
GRASP_U_RANGE = (-0.5, 0.5)
GRASP_FRACTION_RANGE = (0.45, 0.9)
CUT_HALF_WIDTH_RANGE = (0.004, 0.009)
#: Largest shift (m) of the specimen on the table from one surgery to the next, in x and y.
MAX_OFFSET = 0.006
#: Smallest dataset that gets the paper split stored (one per class in each split).
MIN_SPLIT_DEMOS = 9
#: Version of the generator, stored in the metadata.
GENERATOR_VERSION = 2


@dataclass(frozen=True)
class GenerationConfig:
    """Everything that shapes a simulated dataset besides scenario, size and seed.

    Attributes
    ----------
    scene, camera, expert
        See :class:`SceneConfig`, :class:`CameraConfig`, :class:`ExpertConfig`.
    segmentation : bool
        Store the per-pixel object ids with every image.
    store_scene_model : bool
        Store each demonstration's compiled MuJoCo model (MJB with the state as a keyframe,
        about 0.2-0.5 MB compressed each), so it can be replayed.
    """

    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = field(default_factory=CameraConfig)
    expert: ExpertConfig = ExpertConfig()
    segmentation: bool = True
    store_scene_model: bool = False

    def episode_config(self) -> EpisodeConfig:
        return EpisodeConfig(
            scene=self.scene,
            camera=self.camera,
            expert=self.expert,
            segmentation=self.segmentation,
            store_scene_model=self.store_scene_model,
        )


def scenario_salt(scenario: str, stream: str = "dataset") -> int:
    """A fixed number derived from the scenario's name, part of every random stream.

    ``stream`` keeps other uses of the simulator apart from the datasets: the surgeries of
    the robotic assistance (``"assist"``) never repeat a training scene.
    """
    if stream == "dataset":
        return zlib.crc32(f"dkmp.sim/{scenario}".encode())
    return zlib.crc32(f"dkmp.sim/{scenario}/{stream}".encode())


def _check(scenario: str, n_demos: int, n_workers: int = 1) -> None:
    if scenario not in SPECIMENS:
        raise InputError(f"scenario: expected one of {', '.join(SPECIMENS)}, got {scenario!r}")
    if not isinstance(n_demos, int) or n_demos < 3 or n_demos % len(CLASSES):
        raise InputError(
            f"n_demos: expected a multiple of 3 (uniform classes) of at least 3, got {n_demos!r}"
        )
    if not isinstance(n_workers, int) or n_workers < 1:
        raise InputError(f"n_workers: expected a positive integer, got {n_workers!r}")


def plan_dataset(
    scenario: str, n_demos: int, seed: int, stream: str = "dataset"
) -> list[EpisodePlan]:
    """The episodes of a dataset, drawn before any simulation (deterministic).

    Parameters
    ----------
    scenario : str
    n_demos : int
        A multiple of three.
    seed : int
    stream : str
        See :func:`scenario_salt`.

    Returns
    -------
    list of EpisodePlan
        In dataset order; their steps add up to ``n_demos``.
    """
    _check(scenario, n_demos)
    salt = scenario_salt(scenario, stream)
    n_episodes = -(-n_demos // EPISODE_LENGTH)
    lengths = [EPISODE_LENGTH] * (n_episodes - 1) + [n_demos - EPISODE_LENGTH * (n_episodes - 1)]
    rng = np.random.default_rng([int(seed), salt, 0])
    # Progress strata in a random order, operators in turn from a random start.
    ranks = rng.permutation(n_episodes)
    starts = (ranks + rng.uniform(size=n_episodes)) / n_episodes * START_PROGRESS_MAX
    operators = list(PROFILES)
    first_operator = int(rng.integers(len(operators)))
    specimens = list(SPECIMENS[scenario])
    plans = []
    first_demo = 0
    for e, length in enumerate(lengths):
        erng = np.random.default_rng([int(seed), salt, e + 1, 0])
        classes = erng.permutation(np.repeat(CLASSES, length // len(CLASSES)))
        steps = tuple(
            StepPlan(
                next_class=str(cls),
                s_in_class=float(erng.uniform()),
                grasp_u=float(erng.uniform(*GRASP_U_RANGE)),
                grasp_fraction=float(erng.uniform(*GRASP_FRACTION_RANGE)),
                cut_half_width=float(erng.uniform(*CUT_HALF_WIDTH_RANGE)),
                lighting=sample_lighting(scenario, erng),
            )
            for cls in classes
        )
        offset = erng.uniform(-MAX_OFFSET, MAX_OFFSET, 2)
        plans.append(
            EpisodePlan(
                scenario=scenario,
                specimen=specimens[e % len(specimens)],
                index=e,
                first_demo=first_demo,
                start_progress=float(starts[e]),
                offset=(float(offset[0]), float(offset[1])),
                operator=operators[(first_operator + e) % len(operators)],
                steps=steps,
            )
        )
        first_demo += length
    return plans


def _episode_rng(plan: EpisodePlan, seed: int) -> EpisodeStreams:
    """Separate streams for the expert, the camera and the clicks of one episode."""
    base = [int(seed), scenario_salt(plan.scenario), plan.index + 1]
    return EpisodeStreams(
        expert=np.random.default_rng(base + [1]),
        camera=np.random.default_rng(base + [2]),
        clicks=np.random.default_rng(base + [3]),
    )


def _work(job: tuple[EpisodePlan, int, GenerationConfig]) -> tuple[int, list[Demonstration]]:
    plan, seed, config = job
    demos = run_episode(plan, _episode_rng(plan, seed), config.episode_config())
    return plan.first_demo, demos


def simulate_demo(
    scenario: str,
    n_demos: int,
    seed: int,
    index: int,
    config: GenerationConfig = GenerationConfig(),
) -> Demonstration:
    """Demonstration ``index`` of the dataset ``(scenario, n_demos, seed)``.

    The scene is stateful, so this simulates the episode that holds ``index`` up to it.
    """
    plans = plan_dataset(scenario, n_demos, seed)
    if not 0 <= index < n_demos:
        raise InputError(f"index: expected 0..{n_demos - 1}, got {index}")
    for plan in plans:
        if plan.first_demo <= index < plan.first_demo + len(plan.steps):
            k = index - plan.first_demo
            short = replace(plan, steps=plan.steps[: k + 1])
            demos = run_episode(short, _episode_rng(plan, seed), config.episode_config())
            return demos[k]
    raise InputError(f"index: {index} is in no episode")  # unreachable for a valid index


def iter_demos(
    scenario: str,
    n_demos: int,
    seed: int,
    n_workers: int = 2,
    config: GenerationConfig = GenerationConfig(),
) -> Iterator[tuple[int, Demonstration]]:
    """Yield ``(index, demonstration)`` as episodes finish (any order of episodes)."""
    _check(scenario, n_demos, n_workers)
    jobs = [(plan, int(seed), config) for plan in plan_dataset(scenario, n_demos, seed)]
    if n_workers == 1:
        results: Iterator[tuple[int, list[Demonstration]]] = map(_work, jobs)
        for first, demos in results:
            for k, demo in enumerate(demos):
                yield first + k, demo
        return
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(processes=n_workers) as pool:
        for first, demos in pool.imap_unordered(_work, jobs, chunksize=1):
            for k, demo in enumerate(demos):
                yield first + k, demo
        close_pool(pool)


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
        "episode_length": EPISODE_LENGTH,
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


__all__ = [
    "CameraConfig",
    "ExpertConfig",
    "GenerationConfig",
    "SceneConfig",
    "generate_dataset",
    "iter_demos",
    "plan_dataset",
    "scenario_salt",
    "simulate_demo",
]
