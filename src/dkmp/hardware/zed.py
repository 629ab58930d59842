"""A Stereolabs ZED camera (the paper's ZED2) through the ZED SDK's ``pyzed.sl``.

``pyzed`` comes with the ZED SDK (and CUDA), not from PyPI: install the SDK, then its Python
package (``python -m pip install pyzed`` from the SDK's folder).  The camera is opened with its
left view as the image and the SDK's depth turned into points (``MEASURE.XYZ``) in the left
camera's optical frame (``COORDINATE_SYSTEM.IMAGE``: x right, y down, z forward; metres).

**Tested against a fake of exactly the calls used** (``tests/hardware/fake_pyzed.py``), never
on a camera; the calls are those of ZED SDK 4.x.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.hardware.camera import CameraError, CameraFrame, Intrinsics

#: The camera modes this backend offers (the ZED2's), by name.
RESOLUTIONS = ("HD2K", "HD1080", "HD720", "VGA")
DEPTH_MODES = ("NEURAL", "ULTRA", "QUALITY", "PERFORMANCE")


def _sdk() -> Any:
    try:
        import pyzed.sl as sl
    except ImportError as exc:
        raise CameraError(
            f"ZED camera: the ZED SDK's pyzed is not installed ({exc}); it comes with the ZED "
            "SDK (stereolabs.com), not from PyPI"
        ) from None
    return sl


def list_zed_serials(sl: Any = None) -> list[str]:
    """The serial numbers of the ZED cameras connected."""
    sl = sl or _sdk()
    return [str(d.serial_number) for d in sl.Camera.get_device_list()]


class ZedCamera:
    """A ZED camera as a :class:`dkmp.hardware.camera.Camera`.

    Parameters
    ----------
    serial : str, optional
        The camera's serial number; None takes the first the SDK finds.
    resolution : str
        One of :data:`RESOLUTIONS`.
    depth_mode : str
        One of :data:`DEPTH_MODES`.
    fps : int
    sl : module, optional
        ``pyzed.sl`` or a stand-in (the tests' fake); None imports the SDK's.
    """

    def __init__(
        self,
        serial: str | None = None,
        resolution: str = "HD720",
        depth_mode: str = "NEURAL",
        fps: int = 15,
        sl: Any = None,
    ) -> None:
        if resolution not in RESOLUTIONS:
            raise InputError(f"camera resolution: expected one of {', '.join(RESOLUTIONS)}, "
                             f"got {resolution!r}")  # fmt: skip
        if depth_mode not in DEPTH_MODES:
            raise InputError(f"camera depth mode: expected one of {', '.join(DEPTH_MODES)}, "
                             f"got {depth_mode!r}")  # fmt: skip
        if isinstance(fps, bool) or not isinstance(fps, int) or fps <= 0:
            raise InputError(f"camera fps: expected a positive whole number, got {fps!r}")
        if serial is not None and not str(serial).isdigit():
            raise InputError(f"camera serial: expected the ZED's serial number, got {serial!r}")
        self.serial, self.resolution, self.depth_mode, self.fps = (
            serial,
            resolution,
            depth_mode,
            fps,
        )
        self.name = f"ZED camera {serial}" if serial else "ZED camera"
        self._sl = sl
        self._camera: Any = None
        self._intrinsics: Intrinsics | None = None

    def connect(self) -> None:
        """Open the camera (the one of ``serial``, or the first)."""
        if self._camera is not None:
            return
        sl = self._sl = self._sl or _sdk()
        init = sl.InitParameters()
        init.camera_resolution = getattr(sl.RESOLUTION, self.resolution)
        init.camera_fps = self.fps
        init.depth_mode = getattr(sl.DEPTH_MODE, self.depth_mode)
        init.coordinate_units = sl.UNIT.METER
        init.coordinate_system = sl.COORDINATE_SYSTEM.IMAGE
        if self.serial is not None:
            init.set_from_serial_number(int(self.serial))
        camera = sl.Camera()
        status = camera.open(init)
        if status != sl.ERROR_CODE.SUCCESS:
            found = list_zed_serials(sl)
            raise CameraError(
                f"{self.name}: cannot open it ({status}; connected: "
                f"{', '.join(found) if found else 'none'})"
            )
        info = camera.get_camera_information()
        left = info.camera_configuration.calibration_parameters.left_cam
        size = info.camera_configuration.resolution
        self._intrinsics = Intrinsics(
            int(size.width), int(size.height), float(left.fx), float(left.fy),
            float(left.cx), float(left.cy),
        )  # fmt: skip
        self.serial = str(info.serial_number)
        self.name = f"ZED camera {self.serial}"
        self._camera = camera

    def read(self) -> CameraFrame:
        """Grab the next frame: the left image and the depth's points."""
        if self._camera is None:
            raise CameraError(f"{self.name}: not connected (call connect() first)")
        sl, camera = self._sl, self._camera
        status = camera.grab(sl.RuntimeParameters())
        if status != sl.ERROR_CODE.SUCCESS:
            raise CameraError(f"{self.name}: no frame ({status})")
        image, xyz = sl.Mat(), sl.Mat()
        camera.retrieve_image(image, sl.VIEW.LEFT)
        camera.retrieve_measure(xyz, sl.MEASURE.XYZ)
        bgra = np.asarray(image.get_data())
        points = np.asarray(xyz.get_data(), dtype=np.float32)[..., :3].copy()
        intr = self._intrinsics
        if bgra.shape[:2] != (intr.height, intr.width) or points.shape[:2] != bgra.shape[:2]:
            raise CameraError(
                f"{self.name}: image {bgra.shape} and depth {points.shape} do not match the "
                f"camera's {intr.width}x{intr.height}"
            )
        # The SDK marks pixels without depth with NaN or ±inf.
        points[~np.isfinite(points).all(axis=-1)] = np.nan
        stamp = camera.get_timestamp(sl.TIME_REFERENCE.IMAGE).get_milliseconds() / 1000.0
        rgb = np.ascontiguousarray(bgra[..., 2::-1], dtype=np.uint8)
        return CameraFrame(rgb, points, intr, float(stamp), self.serial or "")

    def close(self) -> None:
        camera, self._camera = self._camera, None
        if camera is not None:
            camera.close()
