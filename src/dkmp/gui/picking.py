"""Picking a point of the cloud with a click: the click's ray, and the point it selects.

A browser reports a click on the 3-D view as a ray (origin and direction in the scene frame);
the point cloud itself is not a clickable object.  :func:`pick` finds the cloud point the
surgeon meant:

1. the points within ``radius_px`` of the ray *on screen* (the distance from the ray divided by
   the depth along it, times the focal length in pixels) are under the cursor;
2. of those, the ones on the visible surface: within ``surface_depth`` of the nearest to the
   camera (a click selects what is seen, not a point behind it);
3. of those, the one nearest to the ray on screen.

No point under the cursor means a click on empty space (``None``): the page says so instead of
jumping to a far point.

This is close to, not the same as, the rule of the simulated surgeon whose clicks made the
training landmarks (:func:`dkmp.sim.recovery.pick_point`): that one takes the point under the
cursor nearest to the camera, and with none under the cursor the nearest on screen.  Both
select a point of the visible surface under the cursor; the one here may lie up to
``surface_depth`` deeper and is the one the cursor is on, not the frontmost at the cursor's
edge.

:class:`ViewCamera` is a browser's camera as it reports it (position, orientation, vertical
field of view, canvas size; the OpenCV convention: x right, y down, z forward), with the
projection of scene points to pixels and the ray through a pixel — what a test needs to click
exactly where a point is drawn.

numpy only; about 1 ms per 100 000 points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dkmp.errors import InputError

#: Cloud points within this many pixels of the click on screen are under the cursor.
PICK_RADIUS_PX = 6.0
#: Points at most this far (m) behind the nearest one under the cursor are on the same surface:
#: about twice the stereo cloud's depth noise at the scene's distance (a click at the edge of
#: the gallbladder then still reaches the liver bed point just behind it that it aims at).
SURFACE_DEPTH = 0.006


def _vector(name: str, value: object, size: int = 3) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected {size} numbers, got {value!r}") from None
    if v.shape != (size,) or not np.isfinite(v).all():
        raise InputError(f"{name}: expected {size} finite numbers, got {value!r}")
    return v


def _points(points: object) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise InputError("points: expected an array of shape (P, 3) (or (P, 6))") from None
    if p.ndim != 2 or p.shape[1] not in (3, 6):
        raise InputError(f"points: expected shape (P, 3) or (P, 6), got {p.shape}")
    return p[:, :3]


def quaternion_matrix(wxyz: object) -> np.ndarray:
    """The rotation matrix (3, 3) of a unit quaternion ``(w, x, y, z)``."""
    q = _vector("wxyz", wxyz, 4)
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise InputError(f"wxyz: expected a unit quaternion, got {q.tolist()}")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class ViewCamera:
    """A browser's view of the scene (scene frame; OpenCV camera axes).

    Attributes
    ----------
    position : ndarray, shape (3,)
        Camera centre (m).
    rotation : ndarray, shape (3, 3)
        Scene-from-camera rotation: columns are the camera's x (right), y (down) and z
        (forward) axes in the scene frame.
    fov : float
        Vertical field of view (rad).
    width, height : int
        Canvas size in pixels.
    """

    position: np.ndarray
    rotation: np.ndarray
    fov: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (0.0 < self.fov < math.pi):
            raise InputError(f"fov: expected a vertical field of view in (0, pi), got {self.fov}")
        if self.width < 1 or self.height < 1:
            raise InputError(
                f"width, height: expected a canvas of at least 1 x 1 px, got "
                f"{self.width} x {self.height}"
            )

    @classmethod
    def from_pose(
        cls, position: object, wxyz: object, fov: float, width: int, height: int
    ) -> ViewCamera:
        """From a camera pose as a browser reports it (``wxyz``: scene-from-camera)."""
        return cls(
            _vector("position", position),
            quaternion_matrix(wxyz),
            float(fov),
            int(width),
            int(height),
        )

    @classmethod
    def of_client(cls, camera: object) -> ViewCamera:
        """From a viser ``CameraHandle`` (``client.camera``)."""
        return cls.from_pose(
            camera.position, camera.wxyz, camera.fov, camera.image_width, camera.image_height
        )

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (the same horizontally and vertically)."""
        return 0.5 * self.height / math.tan(0.5 * self.fov)

    def project(self, points: object) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of scene points.

        Parameters
        ----------
        points : array_like, shape (N, 3) or (3,)

        Returns
        -------
        pixels : ndarray, shape (N, 2) or (2,)
            Column and row (from the top-left corner, in pixels of the canvas).
        depth : ndarray, shape (N,) or ()
            Distance along the viewing direction (m); negative behind the camera.
        """
        p = np.asarray(points, dtype=float)
        single = p.ndim == 1
        local = (p.reshape(-1, 3) - self.position) @ self.rotation
        depth = local[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = local[:, :2] / depth[:, None] * self.focal_px
        uv += np.array([0.5 * self.width, 0.5 * self.height])
        return (uv[0], depth[0]) if single else (uv, depth)

    def ray(self, pixel: object) -> tuple[np.ndarray, np.ndarray]:
        """Origin (3,) and unit direction (3,) of the ray through ``pixel`` (column, row)."""
        u, v = _vector("pixel", pixel, 2)
        local = np.array(
            [(u - 0.5 * self.width) / self.focal_px, (v - 0.5 * self.height) / self.focal_px, 1.0]
        )
        d = self.rotation @ local
        return self.position.copy(), d / np.linalg.norm(d)


@dataclass(frozen=True)
class Pick:
    """The cloud point a click selected.

    Attributes
    ----------
    index : int
        Row of the point in the cloud.
    point : ndarray, shape (3,)
        Its position (scene frame, m).
    distance_px : float
        Its distance from the click on screen (pixels).
    depth : float
        Its distance along the ray (m).
    """

    index: int
    point: np.ndarray
    distance_px: float
    depth: float


def screen_distances(
    points: np.ndarray, origin: np.ndarray, direction: np.ndarray, focal_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Distance on screen (pixels; inf behind the camera) and depth along the ray (m) of every
    point (P, 3) from the ray ``origin`` + t ``direction`` (unit)."""
    rel = points - origin
    along = rel @ direction
    perp = np.sqrt(np.maximum(np.einsum("ij,ij->i", rel, rel) - along * along, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        px = np.where(along > 1e-9, perp / along * focal_px, np.inf)
    return px, along


def pick(
    points: object,
    origin: object,
    direction: object,
    focal_px: float,
    radius_px: float = PICK_RADIUS_PX,
    surface_depth: float = SURFACE_DEPTH,
) -> Pick | None:
    """The cloud point a click on the ray ``origin`` + t ``direction`` selects (module
    docstring), or ``None`` when no point lies under the cursor.

    Parameters
    ----------
    points : array_like, shape (P, 3) or (P, 6)
        The cloud (x, y, z first; colours are ignored).
    origin, direction : array_like, shape (3,)
        The click's ray in the cloud's frame (the direction need not be unit length).
    focal_px : float
        The view's focal length in pixels (:attr:`ViewCamera.focal_px`): turns distances from
        the ray into pixels on screen.
    radius_px : float
        How far from the click on screen a point may be and still be under the cursor.
    surface_depth : float
        Depth (m) of the visible surface behind the nearest point under the cursor.

    Returns
    -------
    Pick or None

    Raises
    ------
    InputError
        A malformed cloud, ray or setting (the message names it).
    """
    cloud = _points(points)
    o = _vector("origin", origin)
    d = _vector("direction", direction)
    length = float(np.linalg.norm(d))
    if length < 1e-12:
        raise InputError("direction: the ray has no direction (zero vector)")
    d = d / length
    for name, value in (("focal_px", focal_px), ("radius_px", radius_px)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"{name}: expected a positive number of pixels, got {value!r}")
    if not (math.isfinite(surface_depth) and surface_depth >= 0):
        raise InputError(f"surface_depth: expected a depth >= 0 m, got {surface_depth!r}")
    if len(cloud) == 0:
        return None
    px, along = screen_distances(cloud, o, d, float(focal_px))
    under = np.flatnonzero(px <= radius_px)
    if under.size == 0:
        return None
    front = float(along[under].min())
    visible = under[along[under] <= front + surface_depth]
    best = int(visible[np.argmin(px[visible])])
    return Pick(best, cloud[best].copy(), float(px[best]), float(along[best]))


def nearest_point(points: object, target: object) -> tuple[int, np.ndarray, float]:
    """The cloud point nearest to ``target`` (3,): its row, position (3,) and distance (m) —
    where a dragged marker lands."""
    cloud = _points(points)
    t = _vector("target", target)
    if len(cloud) == 0:
        raise InputError("points: the cloud is empty")
    dist = np.linalg.norm(cloud - t, axis=1)
    k = int(np.argmin(dist))
    return k, cloud[k].copy(), float(dist[k])
