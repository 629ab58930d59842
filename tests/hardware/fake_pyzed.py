"""A fake of exactly the ``pyzed.sl`` calls :mod:`dkmp.hardware.zed` makes (ZED SDK 4.x
names), strict: an attribute the real SDK does not have is an AttributeError here too.

The fake camera sees a tilted plane through a pinhole (the left camera's intrinsics below) and
reports it as the SDK does in ``COORDINATE_SYSTEM.IMAGE`` with ``UNIT.METER``; a test sets
``Camera.connected`` (serials), ``Camera.fail_grab`` and ``Camera.holes``.
"""

from __future__ import annotations

import enum
from types import SimpleNamespace

import numpy as np

W, H = 80, 60
FX, FY, CX, CY = 70.0, 71.0, 39.5, 29.5


class ERROR_CODE(enum.Enum):  # noqa: N801 (the SDK's names)
    SUCCESS = 0
    CAMERA_NOT_DETECTED = 1
    END_OF_SVOFILE_REACHED = 2


RESOLUTION = enum.Enum("RESOLUTION", "HD2K HD1080 HD720 VGA")
DEPTH_MODE = enum.Enum("DEPTH_MODE", "NEURAL ULTRA QUALITY PERFORMANCE")
UNIT = enum.Enum("UNIT", "METER MILLIMETER")
COORDINATE_SYSTEM = enum.Enum("COORDINATE_SYSTEM", "IMAGE RIGHT_HANDED_Y_UP")
VIEW = enum.Enum("VIEW", "LEFT RIGHT")
MEASURE = enum.Enum("MEASURE", "XYZ XYZRGBA DEPTH")
TIME_REFERENCE = enum.Enum("TIME_REFERENCE", "IMAGE CURRENT")


class InitParameters:
    __slots__ = (
        "camera_resolution",
        "camera_fps",
        "depth_mode",
        "coordinate_units",
        "coordinate_system",
        "serial",
    )

    def __init__(self) -> None:
        self.camera_resolution = RESOLUTION.HD720
        self.camera_fps = 30
        self.depth_mode = DEPTH_MODE.NEURAL
        self.coordinate_units = UNIT.MILLIMETER  # the SDK's default: millimetres
        self.coordinate_system = COORDINATE_SYSTEM.IMAGE
        self.serial = None

    def set_from_serial_number(self, serial: int) -> None:
        self.serial = int(serial)


class RuntimeParameters:
    __slots__ = ()


class Mat:
    __slots__ = ("_data",)

    def __init__(self) -> None:
        self._data = None

    def get_data(self) -> np.ndarray:
        return self._data


class _Timestamp:
    def __init__(self, ns: int) -> None:
        self._ns = ns

    def get_milliseconds(self) -> int:
        return self._ns // 1_000_000


def scene_depth() -> np.ndarray:
    """The plane's depth (m) at each pixel: 0.5 m tilted along u."""
    v, u = np.mgrid[0:H, 0:W]
    return 0.5 + 0.002 * u + 0.0 * v


def scene_bgra() -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return np.stack([u * 3, v * 4, np.full_like(u, 200), np.full_like(u, 255)], -1).astype(np.uint8)


class Camera:
    connected: list[int] = [31415926]
    fail_grab = False
    holes: list[tuple[int, int]] = []
    opened: list[InitParameters] = []

    def __init__(self) -> None:
        self._open = False
        self._frames = 0
        self._serial = None

    @staticmethod
    def get_device_list():
        return [SimpleNamespace(serial_number=s) for s in Camera.connected]

    def open(self, init: InitParameters) -> ERROR_CODE:
        if not Camera.connected or (
            init.serial is not None and init.serial not in Camera.connected
        ):
            return ERROR_CODE.CAMERA_NOT_DETECTED
        self._serial = init.serial if init.serial is not None else Camera.connected[0]
        self._init = init
        Camera.opened.append(init)
        self._open = True
        return ERROR_CODE.SUCCESS

    def get_camera_information(self):
        left = SimpleNamespace(fx=FX, fy=FY, cx=CX, cy=CY)
        config = SimpleNamespace(
            calibration_parameters=SimpleNamespace(left_cam=left),
            resolution=SimpleNamespace(width=W, height=H),
        )
        return SimpleNamespace(serial_number=self._serial, camera_configuration=config)

    def grab(self, runtime: RuntimeParameters) -> ERROR_CODE:
        assert isinstance(runtime, RuntimeParameters) and self._open
        if Camera.fail_grab:
            return ERROR_CODE.END_OF_SVOFILE_REACHED
        self._frames += 1
        return ERROR_CODE.SUCCESS

    def retrieve_image(self, mat: Mat, view) -> ERROR_CODE:
        assert view is VIEW.LEFT
        mat._data = scene_bgra()
        return ERROR_CODE.SUCCESS

    def retrieve_measure(self, mat: Mat, measure) -> ERROR_CODE:
        assert measure is MEASURE.XYZ
        v, u = np.mgrid[0:H, 0:W]
        z = scene_depth()
        scale = 1.0 if self._init.coordinate_units is UNIT.METER else 1000.0
        xyz = np.stack([(u - CX) / FX * z, (v - CY) / FY * z, z, np.zeros_like(z)], -1) * scale
        if self._init.coordinate_system is not COORDINATE_SYSTEM.IMAGE:
            xyz[..., 1] *= -1  # (a y-up frame, as the SDK would give)
        xyz = xyz.astype(np.float32)
        for k, (r, c) in enumerate(Camera.holes):
            xyz[r, c, :3] = np.nan if k % 2 == 0 else np.inf  # the SDK uses both
        mat._data = xyz
        return ERROR_CODE.SUCCESS

    def get_timestamp(self, reference) -> _Timestamp:
        assert reference is TIME_REFERENCE.IMAGE
        return _Timestamp(1_700_000_000_000_000_000 + self._frames * 66_666_667)

    def close(self) -> None:
        self._open = False
