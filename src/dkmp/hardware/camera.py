"""One interface for the lab's camera: one frame is an RGB image and an organized point cloud.

A :class:`Camera` connects, reads one :class:`CameraFrame` at a time (the colour image, the
points of every pixel in the camera's optical frame — x right, y down, z forward, metres, NaN
where the camera found no depth — its pinhole intrinsics, the stamp and the serial) and closes.
:meth:`CameraFrame.cloud` turns a frame into the dataset's coloured cloud in the robot base frame
through the hand-eye calibration (:class:`dkmp.frames.RigidTransform`, camera → base), the cloud
a surgeon clicks the landmarks in.

Backends, one module each: :mod:`dkmp.hardware.realsense` (Intel RealSense through
``pyrealsense2``) and :mod:`dkmp.hardware.zed` (the ZED SDK's ``pyzed.sl``).  Still to come: a
replay of recorded frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dkmp.errors import DkmpError, InputError
from dkmp.frames import RigidTransform


class CameraError(DkmpError):
    """A camera that cannot be found, opened or read; the message is one line naming it."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour image (pixels): ``u = fx x / z + cx``, ``v = fy y / z
    + cy``; the image is ``width`` × ``height``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One frame of a camera.

    Attributes
    ----------
    rgb : ndarray of uint8, shape (H, W, 3)
    points : ndarray of float32, shape (H, W, 3)
        Each pixel's point in the camera's optical frame (m); NaN where there is no depth.
    intrinsics : Intrinsics
    stamp : float
        Seconds on the camera's own clock.
    serial : str
    """

    rgb: np.ndarray
    points: np.ndarray
    intrinsics: Intrinsics
    stamp: float
    serial: str

    def __post_init__(self) -> None:
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            raise InputError(
                f"rgb: expected uint8 ({h}, {w}, 3), got {self.rgb.dtype} {self.rgb.shape}"
            )
        if self.points.shape != (h, w, 3):
            raise InputError(f"points: expected ({h}, {w}, 3), got {self.points.shape}")

    def cloud(self, base_from_camera: RigidTransform) -> np.ndarray:
        """The pixels with depth as the dataset's cloud: ``(P, 6)`` float32, x y z in the base
        frame (m) and r g b in 0..1, in pixel order."""
        if base_from_camera.parent != "base":
            raise InputError(
                f"calibration: expected a transform into 'base', got '{base_from_camera.child}' "
                f"→ '{base_from_camera.parent}'"
            )
        flat = self.points.reshape(-1, 3).astype(float)
        keep = np.isfinite(flat).all(axis=1)
        xyz = base_from_camera.apply(flat[keep])
        rgb = self.rgb.reshape(-1, 3)[keep].astype(np.float32) / 255.0
        return np.concatenate([xyz.astype(np.float32), rgb], axis=1)


class Camera(Protocol):
    """A camera: ``connect()``, ``read()`` the next :class:`CameraFrame`, ``close()``; ``name``
    names the part in error messages."""

    name: str

    def connect(self) -> None: ...

    def read(self) -> CameraFrame: ...

    def close(self) -> None: ...
