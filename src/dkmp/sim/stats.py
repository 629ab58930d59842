"""Summary statistics of a dataset: ``python -m dkmp.sim.stats FILE.h5 [FILE.h5 ...]``.

Prints trajectory length (mm, mean +- std), per-class endpoint spread (std of the endpoint
minus the grasping point, mm, per axis) and peak wrist force (N, mean +- std, max).
"""

from __future__ import annotations

import sys

import numpy as np

from dkmp.data import CLASSES, Demonstration, read_dataset

MM = 1000.0


def summarise(demos: list[Demonstration]) -> dict[str, object]:
    """Statistics of ``demos`` (see the module docstring) as a JSON-ready dict."""
    lengths = np.array(
        [np.linalg.norm(np.diff(d.positions, axis=0), axis=1).sum() * MM for d in demos]
    )
    peaks = np.array([np.linalg.norm(d.forces, axis=1).max() for d in demos])
    samples = np.array([len(d.time) for d in demos])
    out: dict[str, object] = {
        "n": len(demos),
        "length_mm": (float(lengths.mean()), float(lengths.std())),
        "samples": (int(samples.min()), float(samples.mean()), int(samples.max())),
        "peak_force_N": (float(peaks.mean()), float(peaks.std()), float(peaks.max())),
    }
    for cls in CLASSES:
        disp = np.array([(d.endpoint - d.landmarks[4]) * MM for d in demos if d.next_class == cls])
        out[f"endpoint_{cls}_mean_mm"] = np.round(disp.mean(axis=0), 1).tolist()
        out[f"endpoint_{cls}_std_mm"] = np.round(disp.std(axis=0), 1).tolist()
    return out


def main(argv: list[str]) -> int:
    for path in argv:
        ds = read_dataset(path, images=False, point_clouds=False)
        print(path)
        for key, value in summarise(ds.demos).items():
            print(
                f"  {key}: {np.round(value, 2).tolist() if not isinstance(value, int) else value}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
