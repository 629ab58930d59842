"""Recover the five landmarks from a coloured point cloud of the simulated scene.

The scene's objects have distinct hues (:data:`dkmp.sim.scene.COLOURS`). Every point is given
the object whose reference colour is nearest after dividing the colour by its largest channel
(which removes most of the shading). Then:

* ``grasp`` / ``next``: the centre of the grasper's / instrument's tip marker (a sphere of
  known radius). The visible cap of a sphere, sampled uniformly in the image, has its centroid
  ``2/3 r`` in front of the centre towards the camera; that offset is taken back.
* ``left`` / ``right``: the two ends of the dissection-line band (lowest / highest x), moved
  in by the band's radius.
* ``start``: the neck end of the gallbladder (its caudal-most points), which lies on the
  lowest point of the liver bed.
"""

from __future__ import annotations

import numpy as np

from dkmp.errors import InputError
from dkmp.sim.anatomy import RIM_LIFT
from dkmp.sim.scene import (
    COLOURS,
    GRASPER_TIP_RADIUS,
    INSTRUMENT_TIP_RADIUS,
    LINE_RADIUS,
)

#: Classes told apart by colour; ``shaft`` stands for the near-grey instrument shafts.
_REFERENCE = {
    name: COLOURS[name]
    for name in ("tray", "liver", "gallbladder", "dissection_line", "grasper_tip", "instrument_tip")
}
_REFERENCE["shaft"] = (1.0, 1.0, 1.0)
#: Points whose chroma (largest minus smallest channel, 0..1) is below this are grey: the
#: instrument shafts (their hue is only noise).
GREY_CHROMA = 0.05
#: Fraction (and minimum count) of extreme points averaged for an end of the line or the neck.
EXTREME_FRACTION = 0.03
EXTREME_MIN = 3
#: Thickness (m) of the slab of caudal-most gallbladder points averaged for ``start``.
NECK_SLAB = 0.0015
#: Quantile of the gallbladder points' y taken as the neck end.
NECK_QUANTILE = 0.002
#: Half-depth (m, in y) of the slab around the band's median y that holds the band.
BAND_HALF_DEPTH = 0.004
#: Fewest points an object needs to be located.
MIN_POINTS = 3


def classify_colours(rgb: np.ndarray) -> np.ndarray:
    """Object name index per point, shape (P,), into ``list(_REFERENCE)``; -1 if grey.

    Parameters
    ----------
    rgb : ndarray, shape (P, 3)
        Colours in 0..1.
    """
    rgb = np.asarray(rgb, dtype=float)
    peak = rgb.max(axis=1, keepdims=True)
    norm = rgb / np.maximum(peak, 1e-6)
    refs = np.asarray(list(_REFERENCE.values()), dtype=float)
    refs = refs / refs.max(axis=1, keepdims=True)
    dist = ((norm[:, None, :] - refs[None, :, :]) ** 2).sum(axis=2)
    out = dist.argmin(axis=1)
    chroma = peak[:, 0] - rgb.min(axis=1)
    out[chroma < GREY_CHROMA] = -1
    return out


def _points(cloud: np.ndarray, cls: np.ndarray, name: str) -> np.ndarray:
    k = list(_REFERENCE).index(name)
    pts = cloud[cls == k, :3].astype(float)
    if len(pts) < MIN_POINTS:
        raise InputError(
            f"point_cloud: found {len(pts)} points of the {name.replace('_', ' ')}; need at least "
            f"{MIN_POINTS} to locate it (is it occluded or outside the crop?)"
        )
    return pts


def _sphere_centre(pts: np.ndarray, radius: float, camera_position: np.ndarray) -> np.ndarray:
    centroid = np.median(pts, axis=0)
    towards_camera = camera_position - centroid
    towards_camera /= np.linalg.norm(towards_camera)
    return centroid - 2.0 / 3.0 * radius * towards_camera


def _extreme(pts: np.ndarray, key: np.ndarray, lowest: bool) -> np.ndarray:
    n = max(EXTREME_MIN, int(EXTREME_FRACTION * len(pts)))
    order = np.argsort(key if lowest else -key)[:n]
    return pts[order].mean(axis=0)


def recover_landmarks(point_cloud: np.ndarray, camera_position: np.ndarray) -> np.ndarray:
    """Estimate ``start, left, right, next, grasp`` from a coloured cloud of the scene.

    Parameters
    ----------
    point_cloud : ndarray, shape (P, 6)
        x, y, z (m, world frame) and r, g, b (0..1), as stored in a demonstration.
    camera_position : ndarray, shape (3,)
        Where the camera that took the cloud was (m), e.g. ``CameraConfig().position``.

    Returns
    -------
    ndarray, shape (5, 3)
        The landmarks in the order of :data:`dkmp.landmarks.LANDMARK_NAMES`.

    Raises
    ------
    InputError
        The cloud has the wrong shape, or an object is (nearly) missing from it.
    """
    cloud = np.asarray(point_cloud, dtype=float)
    if cloud.ndim != 2 or cloud.shape[1] != 6:
        raise InputError(f"point_cloud: expected shape (P, 6), got {cloud.shape}")
    cam = np.asarray(camera_position, dtype=float)
    if cam.shape != (3,):
        raise InputError(f"camera_position: expected shape (3,), got {cam.shape}")
    cls = classify_colours(cloud[:, 3:])

    grasp = _sphere_centre(_points(cloud, cls, "grasper_tip"), GRASPER_TIP_RADIUS, cam)
    nxt = _sphere_centre(_points(cloud, cls, "instrument_tip"), INSTRUMENT_TIP_RADIUS, cam)
    band = _points(cloud, cls, "dissection_line")
    # The band runs across at nearly constant y; stray points of other objects are dropped.
    band = band[np.abs(band[:, 1] - np.median(band[:, 1])) <= BAND_HALF_DEPTH]
    # Band ends: the visible top of a capsule lies about 2/3 r above its axis, and the
    # round end cap reaches r beyond the end point.
    left = _extreme(band, band[:, 0], lowest=True) + np.array([LINE_RADIUS, 0.0, 0.0])
    right = _extreme(band, band[:, 0], lowest=False) - np.array([LINE_RADIUS, 0.0, 0.0])
    left[2] -= 2.0 / 3.0 * LINE_RADIUS
    right[2] -= 2.0 / 3.0 * LINE_RADIUS
    gb = _points(cloud, cls, "gallbladder")
    # A robust minimum (a low quantile) so that a few stray points cannot move the neck.
    neck_y = np.quantile(gb[:, 1], NECK_QUANTILE)
    neck = gb[np.abs(gb[:, 1] - neck_y) <= NECK_SLAB]
    start = np.array([np.median(neck[:, 0]), neck[:, 1].mean(), neck[:, 2].min() - RIM_LIFT])
    return np.stack([start, left, right, nxt, grasp])
