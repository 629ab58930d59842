"""How much the force against the pull rises over the first millimetres of the simulated
demonstrations: the margin behind the executor's rise check (``SafetyConfig.rise_after`` and
``min_rise``, docs/robot.md).

    dkmp simulate --scenario phantom --demos 36 --seed 0 --out /tmp/phantom.h5
    python scripts/force-rise.py /tmp/phantom.h5 [more.h5 ...]

For each file and each travel (10, 15, 20 mm of path from the start): the smallest, the 5th
percentile and the median over the demonstrations of ``−(F(s) − F(0))·u``, ``u`` the direction
from the start to the tool at that travel (N).
"""

from __future__ import annotations

import sys

import numpy as np

from dkmp.data import read_dataset

TRAVELS_MM = (10, 15, 20)


def rises(path: str) -> dict[int, np.ndarray]:
    dataset = read_dataset(path, images=False, point_clouds=False)
    out: dict[int, list[float]] = {mm: [] for mm in TRAVELS_MM}
    for demo in dataset.demos:
        p, f = np.asarray(demo.positions), np.asarray(demo.forces)
        travelled = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
        for mm in TRAVELS_MM:
            k = int(np.searchsorted(travelled, mm / 1000))
            if k >= len(travelled):
                continue  # shorter than that travel
            u = (p[k] - p[0]) / np.linalg.norm(p[k] - p[0])
            out[mm].append(float(-(f[k] - f[0]) @ u))
    return {mm: np.array(v) for mm, v in out.items()}


def main(paths: list[str]) -> int:
    if not paths:
        print(__doc__, file=sys.stderr)
        return 2
    print("| file | travel | demos | min (N) | 5th pct (N) | median (N) |")
    print("|---|---|---|---|---|---|")
    for path in paths:
        for mm, r in rises(path).items():
            print(
                f"| {path} | {mm} mm | {len(r)} | {r.min():.3f} | "
                f"{np.percentile(r, 5):.3f} | {np.median(r):.3f} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
