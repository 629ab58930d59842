"""Landmarks as a surgeon clicks them in the point cloud (the paper's GUI, Fig. 3c).

The surgeon looks at the scene, aims at each landmark and clicks; the GUI takes the cloud point
nearest to the click's ray (the cloud itself is what can be clicked). The clicked landmarks are
therefore points of the measured cloud, with the cloud's depth noise, holes and flying pixels,
near but not at the intended places. The click-noise model:

* the click lands at the intended point's pixel plus a Gaussian offset with std
  :attr:`ClickModel.sigma_px` (per landmark, in pixels of the HD720 view; multiplied by the
  operator's ``click_scale``). The tool tips are sharp targets (3 px, about 2 mm at the scene's
  0.35 m); the ends of the dissection line are where the line meets the gallbladder's edge,
  judged less exactly (5 px); the *lowest point of the liver bed* is a judgement over a smooth
  surface (9 px, about 6 mm);
* the GUI picks, among the cloud points within :attr:`ClickModel.pick_radius_px` of the ray
  on screen, the one nearest to the camera (what is seen under the cursor); when none is that
  close (a hole in the cloud), the point nearest to the ray on screen;
* the intended points are the exact landmarks of the scene (the centre of a tool's tip is
  aimed at, but a click can only land on its visible surface, in front of the centre);
* the GUI shows the picked point: a surgeon sees when it landed on the wrong structure (more
  than :attr:`ClickModel.accept_distance` (8 mm) from the intended point, e.g. on a tool's shaft in
  front of it or on the liver far behind a hole) and clicks again, up to
  :attr:`ClickModel.max_clicks` times.

:func:`recover_landmarks` returns the clicked landmarks; the exact ones stay with the
demonstration as ``landmarks_exact``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.sim.camera import CameraConfig


@dataclass(frozen=True)
class ClickModel:
    """Click noise per landmark (see the module docstring).

    Attributes
    ----------
    sigma_px : tuple of 5 float
        Std of the click offset in pixels (HD720) for ``start, left, right, next, grasp``.
    pick_radius_px : float
        Cloud points within this distance of the ray (in pixels at their depth) count as
        under the cursor.
    accept_distance : float
        A pick farther than this (m) from the intended point is seen to be wrong and redone.
    max_clicks : int
        Clicks per landmark at most (the last one is kept).
    """

    sigma_px: tuple[float, float, float, float, float] = (9.0, 5.0, 5.0, 3.0, 3.0)
    pick_radius_px: float = 1.5
    accept_distance: float = 0.008
    max_clicks: int = 3

    def __post_init__(self) -> None:
        if len(self.sigma_px) != len(LANDMARK_NAMES) or min(self.sigma_px) < 0:
            raise InputError(
                f"sigma_px: expected {len(LANDMARK_NAMES)} values >= 0, got {self.sigma_px}"
            )
        if not self.pick_radius_px > 0:
            raise InputError(f"pick_radius_px: expected > 0, got {self.pick_radius_px}")
        if not self.accept_distance > 0 or self.max_clicks < 1:
            raise InputError(
                f"accept_distance, max_clicks: expected > 0 m and >= 1, got "
                f"{self.accept_distance}, {self.max_clicks}"
            )


DEFAULT_CLICKS = ClickModel()


def _ray(camera: CameraConfig, pixel: np.ndarray) -> np.ndarray:
    """Unit world direction of the ray through continuous pixel (column, row), shape (3,)."""
    f = camera.focal_px
    x = (pixel[0] - camera.width / 2) / f
    y = -(pixel[1] - camera.height / 2) / f
    return _exact.unit(_exact.matvec(camera.rotation(), np.array([x, y, -1.0])))


def pick_point(cloud_xyz: np.ndarray, camera: CameraConfig, pixel: np.ndarray, radius_px: float):
    """The cloud point a click at ``pixel`` selects, shape (3,) (see the module docstring)."""
    origin = np.asarray(camera.position, float)
    ray = _ray(camera, pixel)
    rel = cloud_xyz - origin
    along = _exact.dot_last(rel, ray)
    perp = np.linalg.norm(rel - along[:, None] * ray[None, :], axis=1)
    # Distances from the ray in pixels at each point's depth (what the cursor is near on screen).
    angular = np.where(along > 0, perp / np.maximum(along, 1e-9) * camera.focal_px, np.inf)
    near = angular <= radius_px
    if near.any():
        idx = np.flatnonzero(near)
        return cloud_xyz[idx[np.argmin(along[idx])]].copy()
    return cloud_xyz[int(np.argmin(angular))].copy()


def recover_landmarks(
    point_cloud: np.ndarray,
    intended: np.ndarray,
    camera: CameraConfig,
    rng: np.random.Generator | None = None,
    clicks: ClickModel = DEFAULT_CLICKS,
    scale: float = 1.0,
) -> np.ndarray:
    """The five landmarks as a surgeon clicks them in ``point_cloud``.

    Parameters
    ----------
    point_cloud : ndarray, shape (P, 6)
        x, y, z (m, world frame) and r, g, b, as stored in a demonstration.
    intended : ndarray, shape (5, 3)
        Where the surgeon aims (the exact landmarks), order of
        :data:`dkmp.landmarks.LANDMARK_NAMES`.
    camera : CameraConfig
        The view the surgeon clicks in (the camera that took the cloud).
    rng : numpy.random.Generator, optional
        Click noise; ``None`` clicks exactly at the intended pixels.
    clicks : ClickModel
    scale : float
        Multiplies the click noise (the operator's care).

    Returns
    -------
    ndarray, shape (5, 3)

    Raises
    ------
    InputError
        The cloud or the intended points have the wrong shape, or the cloud is empty.
    """
    cloud = np.asarray(point_cloud, dtype=float)
    if cloud.ndim != 2 or cloud.shape[1] != 6 or len(cloud) == 0:
        raise InputError(f"point_cloud: expected a non-empty (P, 6) array, got {cloud.shape}")
    aim = np.asarray(intended, dtype=float)
    if aim.shape != (len(LANDMARK_NAMES), 3):
        raise InputError(f"intended: expected shape (5, 3), got {aim.shape}")
    if not scale >= 0:
        raise InputError(f"scale: expected >= 0, got {scale}")
    pixels, _ = camera.project(aim)
    out = np.empty_like(aim)
    for k in range(len(LANDMARK_NAMES)):
        for _ in range(clicks.max_clicks):
            offset = np.zeros(2)
            if rng is not None:
                offset = rng.normal(0.0, clicks.sigma_px[k] * scale, 2)
            out[k] = pick_point(cloud[:, :3], camera, pixels[k] + offset, clicks.pick_radius_px)
            if _exact.norm(out[k] - aim[k]) <= clicks.accept_distance:
                break
    return out
