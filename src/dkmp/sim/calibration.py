"""Force-displacement curves of the tissue presets on a reference scene (see materials)."""

from __future__ import annotations

import numpy as np

from dkmp.errors import InputError
from dkmp.sim.anatomy import SPECIMENS
from dkmp.sim.scene import SceneSpec, build_scene

#: Reference pull: progress, grasp place and direction (ventral, cranial and to the right,
#: as for a next dissection point on the left; unit vector).
REFERENCE_PROGRESS = 0.5
REFERENCE_GRASP_FRACTION = 0.2
REFERENCE_DIRECTION = np.array([0.5, 0.3, 1.0]) / np.linalg.norm([0.5, 0.3, 1.0])
#: Quasi-static pulling speed (m/s) and settling time (s) before each reading.
PULL_SPEED = 0.01
SETTLE_TIME = 0.3


def force_displacement(scenario: str, specimen: str, displacements: np.ndarray) -> np.ndarray:
    """Tissue force magnitude (N) after pulling the reference grasp by each displacement.

    Parameters
    ----------
    scenario, specimen : str
        Which anatomy and tissue preset (every specimen has its own material).
    displacements : ndarray, shape (K,)
        Increasing displacements in metres along :data:`REFERENCE_DIRECTION`.

    Returns
    -------
    ndarray, shape (K,)
    """
    disp = np.asarray(displacements, dtype=float)
    if disp.ndim != 1 or disp.size == 0 or (np.diff(disp) <= 0).any() or disp[0] < 0:
        raise InputError(f"displacements: expected increasing values >= 0, got {disp!r}")
    if scenario not in SPECIMENS or specimen not in SPECIMENS[scenario]:
        raise InputError(f"specimen: unknown {scenario}/{specimen}")
    scene = build_scene(
        SceneSpec(scenario, specimen, REFERENCE_PROGRESS, 0.0, REFERENCE_GRASP_FRACTION, 0.0)
    )
    dt = scene.config.timestep
    grasp = scene.grasp_point
    out = np.empty_like(disp)
    current = 0.0
    for k, target in enumerate(disp):
        while current < target:
            current = min(target, current + PULL_SPEED * dt)
            scene.command_grasper(grasp + REFERENCE_DIRECTION * current)
            scene.step()
        scene.step(int(round(SETTLE_TIME / dt)))
        out[k] = np.linalg.norm(scene.tissue_force())
    return out
