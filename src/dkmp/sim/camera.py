"""The fixed ZED2-like camera: RGB, metric depth, segmentation and the coloured point cloud.

Intrinsics
----------
The ZED2's left camera at HD720 (1280 x 720) has a focal length of about 528 px and a 120 mm
stereo baseline; the default :class:`CameraConfig` halves the resolution to 640 x 360, so
``fx = fy = 264 px``, ``cx = 320``, ``cy = 180`` (a vertical field of view of 68.6 degrees).
The camera hangs above the scene on the caudal side and looks down at the liver bed, tilted
about 28 degrees from the vertical; image right is world +x.

Depth noise
-----------
Stereo depth error grows with the square of the distance: ``sigma_z = k z^2`` with
``k = sigma_disparity / (fx_px * baseline)``; with a disparity error of 0.25 px at 640 x 360 this
gives ``k = 0.25 / (264 * 0.12) = 0.0079 1/m`` (0.4 mm at the scene's 0.23 m). Colours get a
small Gaussian noise too (std :data:`COLOUR_NOISE`). The noise is applied along each pixel's ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp.errors import InputError
from dkmp.sim import _mujoco

#: ZED2 HD720 focal length (px) and stereo baseline (m); the defaults scale them to the image.
ZED2_HD720_FOCAL_PX = 528.0
ZED2_HD720_WIDTH = 1280
ZED2_BASELINE = 0.12
#: Stereo disparity error in pixels at the rendered resolution.
DISPARITY_STD_PX = 0.25
#: Std of the colour noise added to the point cloud (colours in 0..1).
COLOUR_NOISE = 0.01


@dataclass(frozen=True)
class CameraConfig:
    """Resolution, pose and noise of the camera.

    Attributes
    ----------
    width, height : int
        Image size in pixels (16:9 like the ZED2).
    position : tuple of 3 float
        Camera centre in the world frame (m).
    target : tuple of 3 float
        Point the optical axis goes through (m).
    depth_noise : float or None
        ``k`` of ``sigma_z = k z^2`` in 1/m; ``None`` derives it from the ZED2 baseline and
        :data:`DISPARITY_STD_PX`.
    max_points : int
        The stored cloud is randomly subsampled to at most this many points.
    crop_margin : float
        Keep only points within this distance (m) of the gallbladder's bounding box in x, y.
    image_roi : tuple of 4 int
        ``(top, left, height, width)`` in pixels: the part of the image that holds the
        gallbladder, the dissection line and both instrument tips in every simulated scene
        (checked by a test on the segmentation). Stored in the dataset's metadata, so an
        image-based method (DeepMP) can crop to it instead of spending its pixels on drape.
    """

    width: int = 640
    height: int = 360
    position: tuple[float, float, float] = (0.0, -0.04, 0.15)
    target: tuple[float, float, float] = (0.0, 0.0, -0.01)
    depth_noise: float | None = None
    max_points: int = 20000
    crop_margin: float = 0.045
    image_roi: tuple[int, int, int, int] = (105, 238, 160, 160)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise InputError(
                f"camera: image size must be at least 16 x 16, got {self.width} x {self.height}"
            )
        if self.max_points < 1:
            raise InputError(f"max_points: expected >= 1, got {self.max_points}")
        top, left, h, w = self.image_roi
        if min(top, left) < 0 or h < 1 or w < 1 or top + h > self.height or left + w > self.width:
            raise InputError(
                f"image_roi: expected (top, left, height, width) inside the {self.width} x "
                f"{self.height} image, got {self.image_roi}"
            )

    @property
    def focal_px(self) -> float:
        """Focal length in pixels at this resolution (ZED2 HD720 scaled)."""
        return ZED2_HD720_FOCAL_PX * self.width / ZED2_HD720_WIDTH

    @property
    def fovy_deg(self) -> float:
        """Vertical field of view in degrees."""
        return float(np.degrees(2 * np.arctan(self.height / 2 / self.focal_px)))

    @property
    def noise_coefficient(self) -> float:
        """``k`` (1/m) of the depth noise ``sigma_z = k z^2``."""
        if self.depth_noise is not None:
            return float(self.depth_noise)
        return DISPARITY_STD_PX / (self.focal_px * ZED2_BASELINE)

    def rotation(self) -> np.ndarray:
        """Camera-to-world rotation, shape (3, 3), columns = camera x, y, z (z points back)."""
        pos = np.asarray(self.position, float)
        forward = np.asarray(self.target, float) - pos
        forward /= np.linalg.norm(forward)
        x_axis = np.cross(forward, [0.0, 0.0, 1.0])
        if np.linalg.norm(x_axis) < 1e-9:
            x_axis = np.array([1.0, 0.0, 0.0])
        x_axis /= np.linalg.norm(x_axis)
        z_axis = -forward
        y_axis = np.cross(z_axis, x_axis)
        return np.stack([x_axis, y_axis, z_axis], axis=1)

    def mjcf(self) -> str:
        """The ``<camera>`` element for the scene's worldbody."""
        rot = self.rotation()
        xy = " ".join(f"{v:.6g}" for v in np.concatenate([rot[:, 0], rot[:, 1]]))
        pos = " ".join(f"{v:.6g}" for v in self.position)
        return f'<camera name="zed2" pos="{pos}" xyaxes="{xy}" fovy="{self.fovy_deg:.6g}"/>'


#: The default camera (frozen, safe to share).
DEFAULT_CAMERA = CameraConfig()


@dataclass(eq=False)
class Frame:
    """One rendered view.

    Attributes
    ----------
    rgb : ndarray, shape (H, W, 3), uint8
    depth : ndarray, shape (H, W), float32
        Metric depth along the optical axis (m), noise-free.
    segmentation : ndarray, shape (H, W), int32
        Object id per pixel (:data:`dkmp.sim.scene.OBJECT_IDS`).
    """

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray


def render(model: object, data: object, camera: CameraConfig, seg_table: dict[int, int]) -> Frame:
    """Render RGB, depth and segmentation from the ``zed2`` camera (headless).

    Parameters
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
        A scene compiled with ``camera.mjcf()`` in its worldbody.
    camera : CameraConfig
    seg_table : dict of int to int
        Geom id to object id; flexes are the gallbladder.
    """
    mujoco = _mujoco.load()
    from dkmp.sim.scene import OBJECT_IDS

    renderer = mujoco.Renderer(model, camera.height, camera.width)
    try:
        renderer.update_scene(data, camera="zed2")
        rgb = renderer.render().copy()
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera="zed2")
        depth = renderer.render().astype(np.float32)
        renderer.disable_depth_rendering()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera="zed2")
        seg_raw = renderer.render()
    finally:
        renderer.close()
    obj_id, obj_type = seg_raw[..., 0], seg_raw[..., 1]
    seg = np.zeros(obj_id.shape, dtype=np.int32)
    is_geom = obj_type == int(mujoco.mjtObj.mjOBJ_GEOM)
    lut = np.zeros(max(model.ngeom, 1), dtype=np.int32)
    for gid, oid in seg_table.items():
        lut[gid] = oid
    seg[is_geom] = lut[np.clip(obj_id[is_geom], 0, model.ngeom - 1)]
    seg[obj_type == int(mujoco.mjtObj.mjOBJ_FLEX)] = OBJECT_IDS["gallbladder"]
    seg[obj_id < 0] = OBJECT_IDS["background"]
    return Frame(rgb=rgb, depth=depth, segmentation=seg)


def pixel_rays(camera: CameraConfig) -> np.ndarray:
    """World-frame ray directions scaled to unit depth along the axis, shape (H, W, 3)."""
    f = camera.focal_px
    cols = (np.arange(camera.width) + 0.5 - camera.width / 2) / f
    rows = (np.arange(camera.height) + 0.5 - camera.height / 2) / f
    xc, yc = np.meshgrid(cols, -rows)
    cam = np.stack([xc, yc, -np.ones_like(xc)], axis=-1)
    return cam @ camera.rotation().T


def point_cloud(
    frame: Frame,
    camera: CameraConfig,
    rng: np.random.Generator,
    crop: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy coloured point cloud in the world frame.

    Parameters
    ----------
    frame : Frame
    camera : CameraConfig
    rng : numpy.random.Generator
        Source of the depth and colour noise and of the subsampling.
    crop : (lo, hi) of shape (2,) each, optional
        Keep points with ``lo <= (x, y) <= hi``.

    Returns
    -------
    cloud : ndarray, shape (P, 6), float32
        x, y, z (m), r, g, b (0..1); ``P <= camera.max_points``.
    labels : ndarray, shape (P,), int32
        Object id of every point (ground truth, for tests and previews).
    """
    depth = frame.depth.astype(float)
    valid = (depth > 0) & (depth < 1.0) & (frame.segmentation > 0)
    rays = pixel_rays(camera)[valid]
    z = depth[valid]
    z_noisy = z + rng.normal(0.0, 1.0, z.shape) * camera.noise_coefficient * z**2
    xyz = np.asarray(camera.position, float) + rays * z_noisy[:, None]
    rgb = frame.rgb[valid].astype(float) / 255.0
    rgb = np.clip(rgb + rng.normal(0.0, COLOUR_NOISE, rgb.shape), 0.0, 1.0)
    labels = frame.segmentation[valid]
    keep = np.ones(len(xyz), dtype=bool)
    if crop is not None:
        lo, hi = crop
        keep = (xyz[:, :2] >= lo).all(axis=1) & (xyz[:, :2] <= hi).all(axis=1)
    idx = np.flatnonzero(keep)
    if idx.size > camera.max_points:
        idx = np.sort(rng.choice(idx, camera.max_points, replace=False))
    cloud = np.concatenate([xyz[idx], rgb[idx]], axis=1).astype(np.float32)
    return cloud, labels[idx].astype(np.int32)
