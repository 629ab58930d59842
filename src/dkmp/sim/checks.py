"""Measurements of how credible the simulated data are (used by the tests and the docs).

``python -m dkmp.sim.checks --scene`` prints the scene's own checks: the wrist force of a
separated gallbladder held clear of the liver against its weight, the deepest penetration of a
grasper commanded 15 mm into the liver, and the force before and after a cut under load.

``python -m dkmp.sim.checks PHANTOM.h5 EX_VIVO.h5`` prints, from two datasets made with the
same seed: the matched-index endpoint correlation across the scenarios (twins), the scenario
probe (linear probe accuracy and image distance ratio), the landmark-recovery error per
landmark (median and 95th percentile), the deepest penetration, the direction-rule rate of the
demonstrations (with the clicked and with the exact grasp point), the peak forces and the
retraction lengths.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from dkmp.data import Demonstration, read_dataset
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.model.metrics import DirectionRule

GRASP = LANDMARK_NAMES.index("grasp")
MM = 1000.0
#: Images are compared at this size (columns, rows), area-averaged.
PROBE_SIZE = (32, 18)


def endpoint_twin_correlation(a: Sequence[Demonstration], b: Sequence[Demonstration]) -> float:
    """Correlation of matched-index retraction vectors across two datasets.

    The displacements (endpoint minus grasp point, (n, 3) each for the first
    ``n = min(len(a), len(b))`` demonstrations) are standardised per axis within each dataset
    and correlated as one sequence of ``3 n`` numbers. Twins (demonstration i alike in both)
    give values near 1; independent datasets near 0, with a standard error of about
    ``1 / sqrt(3 n)``.
    """
    n = min(len(a), len(b))
    if n < 2:
        raise ValueError("need at least two matched demonstrations")

    def standardised(demos: Sequence[Demonstration]) -> np.ndarray:
        d = np.stack([x.endpoint - x.positions[0] for x in demos[:n]])
        return ((d - d.mean(axis=0)) / np.maximum(d.std(axis=0), 1e-12)).ravel()

    return float(np.corrcoef(standardised(a), standardised(b))[0, 1])


def probe_features(images: Sequence[np.ndarray]) -> np.ndarray:
    """Images reduced to :data:`PROBE_SIZE` by area averaging, as rows in 0..1, (N, F)."""
    w, h = PROBE_SIZE
    out = []
    for img in images:
        img = np.asarray(img, float) / 255.0
        rows = np.array_split(np.arange(img.shape[0]), h)
        cols = np.array_split(np.arange(img.shape[1]), w)
        small = np.array([[img[r][:, c].mean(axis=(0, 1)) for c in cols] for r in rows])
        out.append(small.ravel())
    return np.asarray(out)


def linear_probe_accuracy(
    features: np.ndarray, labels: np.ndarray, folds: int = 5, seed: int = 0, ridge: float = 1.0
) -> float:
    """Cross-validated accuracy of a linear classifier (ridge regression on +-1 labels).

    Parameters
    ----------
    features : ndarray, shape (N, F)
    labels : ndarray of bool or int, shape (N,)
        Two classes.
    """
    x = np.asarray(features, float)
    y = np.where(np.asarray(labels).astype(bool), 1.0, -1.0)
    order = np.random.default_rng(seed).permutation(len(x))
    correct = 0
    for fold in np.array_split(order, folds):
        train = np.setdiff1d(order, fold)
        mu = x[train].mean(axis=0)
        xt = x[train] - mu
        # Dual form: the features outnumber the images.
        alpha = np.linalg.solve(xt @ xt.T + ridge * np.eye(len(train)), y[train] - y[train].mean())
        w = xt.T @ alpha
        pred = np.sign((x[fold] - mu) @ w + y[train].mean())
        correct += int((pred == y[fold]).sum())
    return correct / len(x)


def distance_ratio(features: np.ndarray, labels: np.ndarray) -> float:
    """Mean distance between images of different scenarios over the mean within a scenario."""
    x = np.asarray(features, float)
    lab = np.asarray(labels).astype(bool)
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2)
    same = lab[:, None] == lab[None, :]
    off_diagonal = ~np.eye(len(x), dtype=bool)
    return float(d[~same].mean() / d[same & off_diagonal].mean())


def recovery_errors(demos: Sequence[Demonstration]) -> np.ndarray:
    """Distance (m) of the clicked from the exact landmarks, shape (N, 5)."""
    return np.stack(
        [
            np.linalg.norm(d.landmarks - d.landmarks_exact, axis=1)
            for d in demos
            if d.landmarks_exact is not None
        ]
    )


def rule_rates(demos: Sequence[Demonstration]) -> tuple[float, float]:
    """Direction-rule rate of the demonstrations: with the clicked and the exact grasp point."""
    rule = DirectionRule()
    end = np.stack([d.endpoint for d in demos])
    classes = [d.next_class for d in demos]
    clicked = rule.rate(np.stack([d.landmarks[GRASP] for d in demos]), end, classes)
    exact = rule.rate(np.stack([d.positions[0] for d in demos]), end, classes)
    return float(clicked.mean()), float(exact.mean())


def _pull(scene, direction, distance: float, speed: float = 0.02) -> None:
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    start = scene.grasper_position()
    steps = int(distance / speed / scene.config.timestep)
    for k in range(1, steps + 1):
        scene.command_grasper(start + direction * distance * k / steps)
        scene.step()


def scene_checks() -> None:
    """Print the scene's checks (see the module docstring)."""
    from dkmp.sim.scene import SceneSpec, build_scene

    for scenario, specimen in (
        ("phantom", "phantom-1"),
        ("ex-vivo", "liver-a"),
        ("ex-vivo", "liver-b"),
    ):
        scene = build_scene(SceneSpec(scenario, specimen, 0.5, 0.0, 0.6, 0.0))
        scene.release_attachment()
        _pull(scene, (0, 0, 1), 0.10)
        scene.settle(1.5)
        weight = scene.material.mass * 9.81
        force = float(np.linalg.norm(scene.tissue_force()))
        print(
            f"{specimen}: separated gallbladder held clear: wrist {force:.3f} N, weight "
            f"{weight:.3f} N, ratio {force / weight:.3f} (organ contacts "
            f"{scene.contact_count(organ_only=True)})"
        )
        scene.close()
    scene = build_scene(SceneSpec("phantom", "phantom-1", 0.3, 0.0, 0.5, 0.0))
    start = scene.grasper_position()
    worst = 0.0
    for k in range(1, 201):
        scene.command_grasper(start - np.array([0.0, 0.0, 0.015]) * min(1.0, k / 100))
        scene.step(2)
        worst = max(worst, scene.penetration())
    print(
        f"grasper commanded 15 mm into the liver: deepest penetration {worst * MM:.2f} mm, "
        f"wrist force {np.linalg.norm(scene.tissue_force()):.1f} N"
    )
    scene = build_scene(SceneSpec("ex-vivo", "liver-b", 0.4, 0.0, 0.8, 0.0))
    _pull(scene, (0.2, 0.3, 1.0), 0.04)
    scene.settle(0.2)
    before = float(np.linalg.norm(scene.tissue_force()))
    released = scene.cut(half_width=0.008)
    scene.settle(0.2)
    after = float(np.linalg.norm(scene.tissue_force()))
    print(
        f"cut under load (liver-b, 40 mm pull, {released.size} vertices released): "
        f"{before:.2f} N -> {after:.2f} N"
    )


def main(argv: list[str]) -> int:
    if argv == ["--scene"]:
        scene_checks()
        return 0
    if len(argv) != 2:
        print("usage: python -m dkmp.sim.checks --scene | PHANTOM.h5 EX_VIVO.h5")
        return 2
    sets = [read_dataset(p) for p in argv]
    a, b = sets[0].demos, sets[1].demos
    twins = endpoint_twin_correlation(a, b)
    print(f"endpoint twin correlation (n = {min(len(a), len(b))}): {twins:+.3f}")
    imgs = [d.image for d in a] + [d.image for d in b]
    labels = np.array([True] * len(a) + [False] * len(b))
    feats = probe_features(imgs)
    print(f"linear probe accuracy (5-fold): {linear_probe_accuracy(feats, labels):.3f}")
    print(f"between / within image distance: {distance_ratio(feats, labels):.2f}")
    for name, demos in zip(argv, (a, b)):
        err = recovery_errors(demos) * MM
        print(f"{name}: landmark-recovery error (mm), median / 95th percentile")
        for k, lm in enumerate(LANDMARK_NAMES):
            print(f"  {lm:6s} {np.median(err[:, k]):5.1f} / {np.percentile(err[:, k], 95):5.1f}")
        pen = max(d.extra["max_penetration"] for d in demos) * MM
        clicked, exact = rule_rates(demos)
        peaks = np.array([np.linalg.norm(d.forces, axis=1).max() for d in demos])
        lengths = np.array(
            [np.linalg.norm(np.diff(d.positions, axis=0), axis=1).sum() * MM for d in demos]
        )
        attempts = np.array([d.extra["expert_attempts"] for d in demos])
        cut = np.array(
            [1 - d.extra["force_after_cut"] / d.extra["force_before_cut"] for d in demos]
        )
        fell_back = sum(not d.extra.get("landmarks_clicked", True) for d in demos)
        print(f"  deepest penetration {pen:.2f} mm")
        print(f"  direction rule: {clicked:.1%} (clicked grasp), {exact:.1%} (exact grasp)")
        print(f"  peak force {peaks.mean():.2f} +- {peaks.std():.2f} N (max {peaks.max():.2f})")
        print(f"  path length {lengths.mean():.1f} +- {lengths.std():.1f} mm")
        print(f"  expert attempts: {np.bincount(attempts).tolist()} (index = attempts)")
        print(
            f"  force drop at the cut: median {np.median(cut):.1%}, 5-95 % "
            f"{np.percentile(cut, 5):.1%}-{np.percentile(cut, 95):.1%}"
        )
        print(f"  landmarks not accepted after the click rounds (exact used): {fell_back}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
