"""An Intel RealSense depth camera (D400 series) through Intel's ``pyrealsense2``.

``pip install 'dkmp[realsense]'`` (the wheel needs the system's ``libusb-1.0``).  The camera
streams depth (z16) and colour (rgb8); each frame's depth is aligned to the colour image by the
SDK (``rs.align``) and turned into points by the SDK's own ``rs.pointcloud``, so the points are
in the colour camera's optical frame, one per colour pixel, with the colour stream's intrinsics.

Tested through the SDK's software device (``rs.software_device``: depth and colour sensors fed
with frames a test makes, ``tests/hardware/test_realsense.py``), which runs the library's real
alignment and point-cloud code without a camera; finding and starting a real device
(:meth:`RealSenseCamera.connect` with the SDK's pipeline) has not run here.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.hardware.camera import CameraError, CameraFrame, Intrinsics


def _sdk() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # the package, or libusb under it
        raise CameraError(
            f"RealSense camera: pyrealsense2 is not usable ({exc}); pip install "
            "'dkmp[realsense]' (and the system's libusb-1.0)"
        ) from None
    return rs


def frame_from_frameset(frames: Any, serial: str, name: str = "RealSense camera") -> CameraFrame:
    """A :class:`CameraFrame` from an SDK frameset holding one depth and one colour frame."""
    rs = _sdk()
    try:
        aligned = rs.align(rs.stream.color).process(frames)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
    except RuntimeError as exc:
        raise CameraError(f"{name}: cannot align depth to colour ({exc})") from None
    if not depth or not color:
        raise CameraError(f"{name}: the frameset lacks a depth or a colour frame")
    intr = color.profile.as_video_stream_profile().get_intrinsics()
    w, h = intr.width, intr.height
    rgb = np.asanyarray(color.get_data())
    if rgb.shape != (h, w, 3):
        raise CameraError(f"{name}: colour frame of shape {rgb.shape}, expected rgb8 ({h}, {w}, 3)")
    points = rs.pointcloud().calculate(depth)
    xyz = np.asanyarray(points.get_vertices()).view(np.float32).reshape(h, w, 3).copy()
    # The SDK puts pixels without depth at the origin: mark them as missing.
    xyz[xyz[..., 2] <= 0] = np.nan
    intrinsics = Intrinsics(w, h, float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy))
    return CameraFrame(rgb.copy(), xyz, intrinsics, frames.get_timestamp() / 1000.0, serial)


class RealSenseCamera:
    """A RealSense camera as a :class:`dkmp.hardware.camera.Camera`.

    Parameters
    ----------
    serial : str, optional
        The camera's serial number; None takes the only one connected.
    width, height, fps : int
        The streams' mode (both streams).
    timeout : float
        Seconds :meth:`read` waits for a frame.
    frames : object, optional
        Where framesets come from instead of the SDK's pipeline: anything with
        ``wait_for_frames(timeout_ms)`` (a test's software device behind an ``rs.syncer``).
    """

    def __init__(
        self,
        serial: str | None = None,
        width: int = 1280,
        height: int = 720,
        fps: int = 30,
        timeout: float = 1.0,
        frames: Any = None,
    ) -> None:
        for label, value in (("width", width), ("height", height), ("fps", fps)):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise InputError(f"camera {label}: expected a positive whole number, got {value!r}")
        if not timeout > 0:
            raise InputError(f"camera timeout: expected a positive number, got {timeout!r}")
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self.timeout = float(timeout)
        self.name = f"RealSense camera {serial}" if serial else "RealSense camera"
        self._frames = frames
        self._pipeline: Any = None

    def connect(self) -> None:
        """Start the depth and colour streams (the only camera, or the one of ``serial``)."""
        if self._frames is not None or self._pipeline is not None:
            return
        rs = _sdk()
        serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not serials:
            raise CameraError(f"{self.name}: no RealSense camera is connected")
        if self.serial is None:
            if len(serials) > 1:
                raise CameraError(
                    f"{self.name}: {len(serials)} cameras connected ({', '.join(serials)}); "
                    "name one with its serial"
                )
            self.serial = serials[0]
            self.name = f"RealSense camera {self.serial}"
        elif self.serial not in serials:
            raise CameraError(f"{self.name}: not connected (connected: {', '.join(serials)})")
        config = rs.config()
        config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        pipeline = rs.pipeline()
        try:
            pipeline.start(config)
        except RuntimeError as exc:
            raise CameraError(f"{self.name}: cannot start {self.width}x{self.height} at "
                              f"{self.fps} Hz ({exc})") from None  # fmt: skip
        self._pipeline = pipeline

    def read(self) -> CameraFrame:
        """The next frame (waits up to ``timeout``)."""
        source = self._frames if self._frames is not None else self._pipeline
        if source is None:
            raise CameraError(f"{self.name}: not connected (call connect() first)")
        # A frameset may hold one stream only (the first after a start, or a dropped frame of
        # the other): wait on for one that holds both, within the timeout.
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            try:
                if left <= 0:
                    raise RuntimeError("timed out")
                frames = source.wait_for_frames(max(1, int(left * 1000)))
            except RuntimeError as exc:
                raise CameraError(
                    f"{self.name}: no frame with depth and colour within {self.timeout} s ({exc})"
                ) from None
            if frames.get_depth_frame() and frames.get_color_frame():
                return frame_from_frameset(frames, self.serial or "", self.name)

    def close(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            try:
                pipeline.stop()
            except RuntimeError:
                pass  # already stopped (a camera unplugged)
