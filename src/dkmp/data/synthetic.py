"""A small analytic stand-in scene, for tests and for trying dkmp without MuJoCo.

This is *not* the simulator (:mod:`dkmp.sim` is): no physics, the tissue is a linear spring and
the image is a flat top-view drawing.  It follows the same geometry and the same expert rule so
that every part of the learning and evaluation pipeline can be exercised in a second:

* the dissection line runs laterally (x) and moves cranially (+y) with dissection progress;
* the next dissection point lies in the left, middle or right third of the line (the class);
* the expert pulls from the grasp point ventrally (+z) and cranially (+y), to the right (+x)
  for a left next point, to the left for a right one, towards the middle for a middle one,
  with human-like variation in endpoint, speed and path curvature.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from dkmp.data import CLASSES, Demonstration, DemonstrationSet
from dkmp.errors import InputError


@dataclass(frozen=True)
class ToyTissue:
    """Parameters of one toy scenario.

    Attributes
    ----------
    stiffness : float
        Linear spring constant of the gallbladder, N/m.
    pull_scale : float
        How far the expert pulls relative to the ex vivo default (looser tissue → farther).
    endpoint_noise : float
        Standard deviation of the expert's endpoint, m.
    """

    stiffness: float
    pull_scale: float
    endpoint_noise: float


#: Toy scenarios: the phantom's latex gallbladder is looser (longer, more spread pulls).
TOY_TISSUES: dict[str, ToyTissue] = {
    "phantom": ToyTissue(stiffness=55.0, pull_scale=1.3, endpoint_noise=0.006),
    "ex-vivo": ToyTissue(stiffness=75.0, pull_scale=1.0, endpoint_noise=0.003),
}

#: The two toy livers differ in the width of their dissection line (metres).
_SPECIMEN_WIDTH_SHIFT = {"liver-1": -0.003, "liver-2": 0.003}
_IMAGE_SIZE = 64  # pixels of the toy top-view image
_VIEW_HALF_WIDTH = 0.12  # metres from the image centre to its border


def _draw_image(landmarks: np.ndarray) -> np.ndarray:
    """Top-view RGB drawing: liver (red-brown), gallbladder (green), grasper, instrument."""
    n = _IMAGE_SIZE
    u = (np.arange(n) + 0.5) / n * 2 * _VIEW_HALF_WIDTH - _VIEW_HALF_WIDTH
    gx, gy = np.meshgrid(u, u[::-1])  # image rows go from cranial (top) to caudal
    img = np.empty((n, n, 3), dtype=np.uint8)
    img[:] = (120, 40, 30)
    start, left, right, nxt, grasp = landmarks
    centre = 0.5 * (left + grasp)
    half_len = 0.5 * np.linalg.norm(left[:2] - grasp[:2]) + 0.02
    half_wid = 0.5 * np.linalg.norm(right[:2] - left[:2]) + 0.005
    gb = ((gx - centre[0]) / half_wid) ** 2 + ((gy - centre[1]) / half_len) ** 2 <= 1
    img[gb] = (90, 140, 60)
    near_grasp = (gx - grasp[0]) ** 2 + (gy - grasp[1]) ** 2 <= 0.006**2
    img[near_grasp] = (30, 30, 30)
    # The instrument: a grey rod from outside the view (caudal, right) to the next point.
    t = np.linspace(0, 1, 200)[:, None]
    rod = nxt[:2] + t * (np.array([0.1, -0.12]))
    cols = np.clip(
        ((rod[:, 0] + _VIEW_HALF_WIDTH) / (2 * _VIEW_HALF_WIDTH) * n).astype(int), 0, n - 1
    )
    rows = np.clip(
        ((_VIEW_HALF_WIDTH - rod[:, 1]) / (2 * _VIEW_HALF_WIDTH) * n).astype(int), 0, n - 1
    )
    img[rows, cols] = (200, 200, 210)
    return img


def _point_cloud(landmarks: np.ndarray, rng: np.random.Generator, n_points: int) -> np.ndarray:
    """Points scattered on the liver bed plane and around the landmarks, with colours."""
    bed = np.column_stack(
        [
            rng.uniform(-0.1, 0.1, n_points),
            rng.uniform(-0.05, 0.15, n_points),
            rng.normal(0.0, 0.001, n_points),
        ]
    )
    colours = np.tile([0.47, 0.16, 0.12], (n_points, 1))
    near = np.repeat(landmarks, 20, axis=0) + rng.normal(0, 0.002, (100, 3))
    near_col = np.tile([0.35, 0.55, 0.24], (100, 1))
    return np.vstack([np.hstack([bed, colours]), np.hstack([near, near_col])]).astype(np.float32)


def toy_demonstration(
    scenario: str, next_class: str, specimen: str, rng: np.random.Generator
) -> Demonstration:
    """One toy demonstration; all randomness from ``rng``."""
    tissue = TOY_TISSUES[scenario]
    progress = rng.uniform(0.0, 0.9)
    specimen_shift = _SPECIMEN_WIDTH_SHIFT.get(specimen, 0.0)
    start = np.array([0.0, 0.0, 0.0]) + rng.normal(0, 0.002, 3)
    y_line = 0.02 + 0.07 * progress
    half = 0.022 + 0.008 * np.sin(np.pi * progress) + specimen_shift
    left = np.array([-half, y_line, 0.004 + 0.01 * progress]) + rng.normal(0, 0.001, 3)
    right = np.array([half, y_line, 0.004 + 0.01 * progress]) + rng.normal(0, 0.001, 3)
    c = CLASSES.index(next_class)
    frac = rng.uniform(c / 3 + 0.03, (c + 1) / 3 - 0.03)
    nxt = left + frac * (right - left)
    grasp = np.array([rng.normal(0, 0.004), y_line - 0.03 - 0.01 * rng.random(), 0.015])
    # Expert rule: lateral away from the next point's side, cranial and ventral.
    lateral = {"left": 1.0, "middle": 0.0, "right": -1.0}[next_class] * (
        0.025 + 0.02 * abs(frac - 0.5)
    ) - (0.3 * grasp[0] if next_class == "middle" else 0.0)
    disp = tissue.pull_scale * np.array([lateral, 0.03 + 0.02 * progress, 0.035 - 0.01 * progress])
    disp = disp + rng.normal(0, tissue.endpoint_noise, 3)
    # Curved path: stretch first (fast rise), then follow the curvature (a bulge upwards).
    duration = rng.uniform(2.0, 4.0)
    n_steps = int(duration * 30)
    time = np.linspace(0.0, duration, n_steps)
    s = time / duration
    warp = rng.uniform(0.7, 1.4)
    s = s**warp
    along = 3 * s**2 - 2 * s**3
    bulge = rng.uniform(0.005, 0.015) * np.sin(np.pi * along)
    positions = grasp + along[:, None] * disp + bulge[:, None] * np.array([0.0, -0.3, 1.0])
    stretch = positions - grasp
    forces = -tissue.stiffness * stretch + rng.normal(0, 0.02, stretch.shape)
    landmarks = np.stack([start, left, right, nxt, grasp])
    return Demonstration(
        time=time,
        positions=positions,
        forces=forces,
        landmarks=landmarks,
        next_class=next_class,
        scenario=scenario,
        specimen=specimen,
        image=_draw_image(landmarks),
        point_cloud=_point_cloud(landmarks, rng, 400),
        extra={
            # The scene's hidden parameters (what dkmp.experiments.baselines.oracle may read).
            "progress": float(progress),
            "next_fraction": float(frac),
            "specimen_shift": float(specimen_shift),
            "generator": "dkmp.data.synthetic (analytic toy)",
        },
    )


def toy_dataset(scenario: str, n_demos: int, seed: int, salted: bool = False) -> DemonstrationSet:
    """A class-balanced toy dataset with the paper's split stored.

    Parameters
    ----------
    scenario : {"phantom", "ex-vivo"}
    n_demos : int
        A multiple of 3 (6 for ex vivo, whose two specimens are balanced per class), >= 9.
    seed : int
    salted : bool
        Draw from a stream salted with the scenario's name, in a drawn order of the classes, so
        that the two scenarios' sets of one seed share nothing (no cross-scenario twins at
        matched indices; what ``dkmp reproduce`` uses).  False (default) gives the sets of
        earlier versions, which the tests' fixtures are built on: both scenarios of one seed
        then draw from the same stream with the classes in the same order.
    """
    if scenario not in TOY_TISSUES:
        raise InputError(f"scenario: expected one of {', '.join(TOY_TISSUES)}, got {scenario!r}")
    specimens = ["phantom-1"] if scenario == "phantom" else ["liver-1", "liver-2"]
    step = 3 * len(specimens)
    if n_demos < 9 or n_demos % step:
        raise InputError(f"n_demos: expected a multiple of {step} that is >= 9, got {n_demos}")
    if not isinstance(salted, bool):
        raise InputError(f"salted: expected True or False, got {salted!r}")
    cases = [(CLASSES[i % 3], specimens[(i // 3) % len(specimens)]) for i in range(n_demos)]
    if salted:
        rng = np.random.default_rng([seed, zlib.crc32(f"dkmp.data.synthetic/{scenario}".encode())])
        cases = [cases[i] for i in rng.permutation(n_demos)]
    else:
        rng = np.random.default_rng(seed)
    demos = [toy_demonstration(scenario, cls, specimen, rng) for cls, specimen in cases]
    meta = {"generator": "dkmp.data.synthetic", "scenario": scenario, "seed": seed}
    if salted:
        meta["salted"] = True
    return DemonstrationSet(demos, metadata=meta).with_paper_split(seed)
