"""Preview figures of simulated demonstrations (PNG, matplotlib Agg)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dkmp.data import Demonstration
from dkmp.landmarks import LANDMARK_NAMES

#: Millimetres per metre, for labelled plots.
MM = 1000.0
#: Marker colour per landmark in the top view.
_LANDMARK_COLOURS = ("white", "red", "blue", "magenta", "cyan")


def write_previews(
    demos: list[Demonstration], directory: str | os.PathLike, prefix: str
) -> list[Path]:
    """Write RGB image, point-cloud top view with landmarks, and trajectory + force per demo.

    Parameters
    ----------
    demos : list of Demonstration
    directory : path-like
        Created if missing.
    prefix : str
        File-name prefix (e.g. the scenario).

    Returns
    -------
    list of Path
        The PNG files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for k, demo in enumerate(demos):
        stem = f"{prefix}_{k:02d}_{demo.next_class}"
        path = out / f"{stem}_rgb.png"
        plt.imsave(path, demo.image)
        written.append(path)

        fig, ax = plt.subplots(figsize=(6, 5))
        pc = demo.point_cloud
        ax.scatter(pc[:, 0] * MM, pc[:, 1] * MM, c=pc[:, 3:], s=2, marker="s", linewidths=0)
        for name, point, colour in zip(LANDMARK_NAMES, demo.landmarks, _LANDMARK_COLOURS):
            ax.scatter(
                point[0] * MM,
                point[1] * MM,
                s=60,
                c=colour,
                edgecolors="black",
                label=name,
                zorder=3,
            )
        traj = demo.positions * MM
        ax.plot(traj[:, 0], traj[:, 1], color="yellow", lw=2, label="trajectory", zorder=2)
        ax.set_xlabel("x (mm, towards the right end of the line)")
        ax.set_ylabel("y (mm, cranial)")
        ax.set_aspect("equal")
        ax.legend(loc="lower right", fontsize=7)
        ax.set_title(
            f"{demo.scenario} {demo.specimen} {demo.next_class} "
            f"progress {demo.extra.get('progress', float('nan')):.2f}"
        )
        path = out / f"{stem}_cloud_top.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(path)

        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        disp = (demo.positions - demo.landmarks[4]) * MM
        for i, axis in enumerate("xyz"):
            axes[0].plot(demo.time, disp[:, i], label=f"{axis} - grasp")
        axes[0].set_xlabel("time (s)")
        axes[0].set_ylabel("displacement from grasping point (mm)")
        axes[0].legend()
        force = np.linalg.norm(demo.forces, axis=1)
        axes[1].plot(demo.time, force, label="|F|")
        for i, axis in enumerate("xyz"):
            axes[1].plot(demo.time, demo.forces[:, i], lw=0.8, label=f"F{axis}")
        limit = demo.extra.get("force_limit")
        if limit is not None:
            axes[1].axhline(limit, color="red", ls="--", label="force limit")
        axes[1].set_xlabel("time (s)")
        axes[1].set_ylabel("wrist force (N)")
        axes[1].legend(fontsize=7)
        path = out / f"{stem}_trajectory_force.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(path)
    return written
