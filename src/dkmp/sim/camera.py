"""The fixed ZED2-like stereo camera: RGB, depth, segmentation and the coloured point cloud.

Intrinsics and placement
------------------------
The ZED2's left camera at HD720 (1280 x 720) has a focal length of about 528 px (vertical field
of view 68.6 degrees) and a 120 mm stereo baseline; it measures depth from 0.3 m on (Stereolabs'
minimum range). The scene is rendered at HD720, where depth and the point cloud are computed;
the RGB image stored with a demonstration is that image averaged down by
:attr:`CameraConfig.image_downsample` (640 x 360 by default), as a recording pipeline would keep
it. The camera hangs 0.35-0.37 m from the liver bed on the caudal side, tilted about 34 degrees
from the vertical, so that every landmark lies beyond the 0.3 m minimum; image right is
world +x. Depth noise, holes and flying pixels: :mod:`dkmp.sim.stereo`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.sim import _mujoco
from dkmp.sim.objects import CAMERA_NAME, OBJECT_IDS
from dkmp.sim.stereo import StereoNoise, noisy_depth

#: ZED2 HD720 focal length (px), image width (px) and stereo baseline (m); minimum depth (m).
ZED2_HD720_FOCAL_PX = 528.0
ZED2_HD720_WIDTH = 1280
ZED2_BASELINE = 0.12
ZED2_MIN_DEPTH = 0.3
#: Largest depth kept in the cloud (m): beyond the table nothing of interest is seen.
MAX_DEPTH = 1.0
#: Std of the colour noise added to the point cloud (colours in 0..1).
COLOUR_NOISE = 0.01


@dataclass(frozen=True)
class CameraConfig:
    """Resolution, pose and noise of the camera.

    Attributes
    ----------
    width, height : int
        Rendered (sensor) image size in pixels, 16:9 like the ZED2's HD720 mode.
    image_downsample : int
        The stored RGB image (and segmentation) is the rendered one reduced by this factor.
    position : tuple of 3 float
        Camera centre in the world frame (m).
    target : tuple of 3 float
        Point the optical axis goes through (m).
    min_depth : float
        Nearest measurable depth (m); nearer pixels are holes.
    noise : StereoNoise
        Disparity noise, holes and flying pixels.
    max_points : int
        The stored cloud is randomly subsampled to at most this many points.
    crop_margin : float
        Keep only points within this distance (m) of the gallbladder's bounding box in x, y.
    image_roi : tuple of 4 int
        ``(top, left, height, width)`` in pixels of the *stored* image: the part that holds the
        gallbladder, the dissection line and both instrument tips in every simulated scene
        (checked by a test on the segmentation). Stored in the dataset's metadata, so an
        image-based method (DeepMP) can crop to it.
    """

    width: int = 1280
    height: int = 720
    image_downsample: int = 2
    position: tuple[float, float, float] = (0.0, -0.205, 0.27)
    target: tuple[float, float, float] = (0.0, 0.0, -0.025)
    min_depth: float = ZED2_MIN_DEPTH
    noise: StereoNoise = field(default_factory=StereoNoise)
    max_points: int = 20000
    crop_margin: float = 0.03
    image_roi: tuple[int, int, int, int] = (118, 262, 128, 128)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise InputError(
                f"camera: image size must be at least 16 x 16, got {self.width} x {self.height}"
            )
        if (
            self.image_downsample < 1
            or self.width % self.image_downsample
            or (self.height % self.image_downsample)
        ):
            raise InputError(
                f"image_downsample: expected a positive divisor of {self.width} and "
                f"{self.height}, got {self.image_downsample}"
            )
        if self.max_points < 1:
            raise InputError(f"max_points: expected >= 1, got {self.max_points}")
        if not self.min_depth > 0:
            raise InputError(f"min_depth: expected > 0 m, got {self.min_depth}")
        top, left, h, w = self.image_roi
        sw, sh = self.image_size
        if min(top, left) < 0 or h < 1 or w < 1 or top + h > sh or left + w > sw:
            raise InputError(
                f"image_roi: expected (top, left, height, width) inside the {sw} x {sh} stored "
                f"image, got {self.image_roi}"
            )

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the stored image in pixels."""
        return self.width // self.image_downsample, self.height // self.image_downsample

    @property
    def focal_px(self) -> float:
        """Focal length in pixels at the rendered resolution (ZED2 HD720 scaled)."""
        return ZED2_HD720_FOCAL_PX * self.width / ZED2_HD720_WIDTH

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view in degrees."""
        return math.degrees(2 * math.atan(self.height / 2 / self.focal_px))

    @property
    def baseline(self) -> float:
        """Stereo baseline (m)."""
        return ZED2_BASELINE

    def rotation(self) -> np.ndarray:
        """Camera-to-world rotation, shape (3, 3), columns = camera x, y, z (z points back)."""
        pos = np.asarray(self.position, float)
        forward = np.asarray(self.target, float) - pos
        forward /= _exact.norm(forward)
        x_axis = np.cross(forward, [0.0, 0.0, 1.0])
        if _exact.norm(x_axis) < 1e-9:
            x_axis = np.array([1.0, 0.0, 0.0])
        x_axis /= _exact.norm(x_axis)
        z_axis = -forward
        y_axis = np.cross(z_axis, x_axis)
        return np.stack([x_axis, y_axis, z_axis], axis=1)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (column, row) at the rendered resolution and depth of world points.

        Parameters
        ----------
        points : ndarray, shape (..., 3)

        Returns
        -------
        pixels : ndarray, shape (..., 2)
            Continuous (column, row); pixel (c, r) covers [c, c + 1) x [r, r + 1).
        depth : ndarray, shape (...)
            Distance along the optical axis (m).
        """
        local = _exact.matmul(
            np.asarray(points, float) - np.asarray(self.position), self.rotation()
        )
        depth = -local[..., 2]
        f = self.focal_px
        col = self.width / 2 + f * local[..., 0] / depth
        row = self.height / 2 - f * local[..., 1] / depth
        return np.stack([col, row], axis=-1), depth

    def pixel_rays(self) -> np.ndarray:
        """World-frame ray directions scaled to unit depth along the axis, shape (H, W, 3).

        Computed once per camera configuration (read-only)."""
        return _pixel_rays(self)


@functools.lru_cache(maxsize=2)
def _pixel_rays(camera: CameraConfig) -> np.ndarray:
    f = camera.focal_px
    cols = (np.arange(camera.width) + 0.5 - camera.width / 2) / f
    rows = (np.arange(camera.height) + 0.5 - camera.height / 2) / f
    xc, yc = np.meshgrid(cols, -rows)
    cam = np.stack([xc, yc, -np.ones_like(xc)], axis=-1)
    rays = _exact.matmul(cam, camera.rotation().T)
    rays.setflags(write=False)
    return rays


#: The default camera (frozen, safe to share).
DEFAULT_CAMERA = CameraConfig()


@dataclass(eq=False)
class Frame:
    """One view of the scene.

    Attributes
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
        Stored image (rendered image reduced by ``image_downsample``).
    rgb_full : ndarray, shape (H, W, 3), uint8
        Rendered image (colours of the point cloud).
    depth : ndarray, shape (H, W), float32
        Exact metric depth along the optical axis (m).
    segmentation : ndarray, shape (h, w), int32
        Object id per stored pixel (:data:`dkmp.sim.objects.OBJECT_IDS`).
    segmentation_full : ndarray, shape (H, W), int32
    """

    rgb: np.ndarray
    rgb_full: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    segmentation_full: np.ndarray


class Renderer:
    """Headless renderer of the camera (one OpenGL context; close it, or use ``with``)."""

    def __init__(self, model: object, camera: CameraConfig) -> None:
        mujoco = _mujoco.load()
        self._mujoco = mujoco
        self.camera = camera
        self._renderer = mujoco.Renderer(model, camera.height, camera.width)

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def render(self, model: object, data: object, seg_table: np.ndarray) -> Frame:
        """Render RGB, depth and segmentation.

        Parameters
        ----------
        model, data : mujoco.MjModel, mujoco.MjData
        seg_table : ndarray of int, shape (ngeom,)
            Object id per geom; flexes are the gallbladder.
        """
        mujoco = self._mujoco
        r = self._renderer
        r.update_scene(data, camera=CAMERA_NAME)
        rgb_full = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(data, camera=CAMERA_NAME)
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        r.update_scene(data, camera=CAMERA_NAME)
        seg_raw = r.render()
        r.disable_segmentation_rendering()
        obj_id, obj_type = seg_raw[..., 0], seg_raw[..., 1]
        seg = np.zeros(obj_id.shape, dtype=np.int32)
        is_geom = (obj_type == int(mujoco.mjtObj.mjOBJ_GEOM)) & (obj_id >= 0)
        seg[is_geom] = seg_table[np.clip(obj_id[is_geom], 0, len(seg_table) - 1)]
        seg[(obj_type == int(mujoco.mjtObj.mjOBJ_FLEX)) & (obj_id >= 0)] = OBJECT_IDS["gallbladder"]
        k = self.camera.image_downsample
        h, w = rgb_full.shape[0] // k, rgb_full.shape[1] // k
        rgb = rgb_full.reshape(h, k, w, k, 3).mean(axis=(1, 3)).round().astype(np.uint8)
        return Frame(
            rgb=rgb,
            rgb_full=rgb_full,
            depth=depth,
            segmentation=seg[k // 2 :: k, k // 2 :: k].copy(),
            segmentation_full=seg,
        )


#: Height range (m) of anything in the scene that can fall inside a crop (table to lifted tools).
SCENE_Z_RANGE = (-0.06, 0.12)


def _pixel_window(
    camera: CameraConfig, crop: tuple[np.ndarray, np.ndarray] | None
) -> tuple[slice, slice]:
    """Rows and columns of the image that can see the crop box (all of it without a crop)."""
    if crop is None:
        return slice(0, camera.height), slice(0, camera.width)
    lo, hi = crop
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in SCENE_Z_RANGE]
    )
    pix, depth = camera.project(corners)
    if (depth <= 0).any():
        return slice(0, camera.height), slice(0, camera.width)
    c0, r0 = np.floor(pix.min(axis=0)).astype(int) - 2
    c1, r1 = np.ceil(pix.max(axis=0)).astype(int) + 2
    return (
        slice(max(0, r0), min(camera.height, r1)),
        slice(max(0, c0), min(camera.width, c1)),
    )


def point_cloud(
    frame: Frame,
    camera: CameraConfig,
    rng: np.random.Generator,
    crop: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Coloured point cloud in the world frame, as the stereo camera measures it.

    Parameters
    ----------
    frame : Frame
    camera : CameraConfig
    rng : numpy.random.Generator
        Source of the depth and colour noise, the holes, the flying pixels and the subsampling.
    crop : (lo, hi) of shape (2,) each, optional
        Keep points with ``lo <= (x, y) <= hi``.

    Returns
    -------
    cloud : ndarray, shape (P, 6), float32
        x, y, z (m), r, g, b (0..1); ``P <= camera.max_points``.
    labels : ndarray, shape (P,), int32
        Object id of every point (ground truth, for tests and previews; a flying pixel keeps
        the id of the pixel it was measured at).
    """
    rays = camera.pixel_rays()
    rows, cols = _pixel_window(camera, crop)
    sub_depth = noisy_depth(
        frame.depth[rows, cols].astype(float),
        frame.rgb_full[rows, cols],
        rays[rows, cols],
        camera.focal_px,
        camera.baseline,
        camera.noise,
        rng,
    )
    # Only the window around the crop is measured (the rest would be cropped away anyway).
    depth = np.full(frame.depth.shape, np.nan)
    depth[rows, cols] = sub_depth
    valid = np.isfinite(depth) & (depth >= camera.min_depth) & (depth < MAX_DEPTH)
    z = depth[valid]
    xyz = np.asarray(camera.position, float) + rays[valid] * z[:, None]
    labels = frame.segmentation_full[valid]
    keep = np.ones(len(xyz), dtype=bool)
    if crop is not None:
        lo, hi = crop
        keep = (xyz[:, :2] >= lo).all(axis=1) & (xyz[:, :2] <= hi).all(axis=1)
    idx = np.flatnonzero(keep)
    if idx.size > camera.max_points:
        idx = np.sort(rng.choice(idx, camera.max_points, replace=False))
    rgb = frame.rgb_full[valid][idx].astype(float) / 255.0
    rgb = np.clip(rgb + rng.normal(0.0, COLOUR_NOISE, rgb.shape), 0.0, 1.0)
    cloud = np.concatenate([xyz[idx], rgb], axis=1).astype(np.float32)
    return cloud, labels[idx].astype(np.int32)
