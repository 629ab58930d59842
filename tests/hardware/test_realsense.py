"""The RealSense backend through the SDK's own software device: depth and colour sensors fed
with frames made here, the SDK's real alignment and point-cloud code, no camera."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from dkmp.frames import RigidTransform
from dkmp.hardware.camera import CameraError
from dkmp.hardware.realsense import RealSenseCamera

try:
    import pyrealsense2 as rs
except ImportError as exc:  # the wheel, or the system's libusb under it
    if os.environ.get("DKMP_REQUIRE_SDKS") == "1":
        raise RuntimeError(f"DKMP_REQUIRE_SDKS=1 but pyrealsense2 is not usable: {exc}") from None
    pytest.skip(f"pyrealsense2 is not usable here ({exc})", allow_module_level=True)

W, H = 64, 48
# A whole-pixel principal point: with a half-pixel one the SDK's alignment leaves holes even
# between two identical cameras (its splatting rounds the footprints' edges).
FX, FY, CX, CY = 50.0, 52.0, 32.0, 23.0
DEPTH_UNITS = 0.001  # m per z16 count


def _intrinsics():
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, FX, FY, CX, CY
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    return intr


def _stream(kind, uid, fmt, bpp):
    s = rs.video_stream()
    s.type, s.index, s.uid, s.width, s.height, s.fps = kind, 0, uid, W, H, 30
    s.bpp, s.fmt, s.intrinsics = bpp, fmt, _intrinsics()
    return s


class SoftwareCamera:
    """A software device with a depth and a colour sensor, behind a syncer."""

    def __init__(self, depth: np.ndarray, rgb: np.ndarray) -> None:
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Depth")
        self.color_sensor = self.device.add_sensor("Color")
        self.depth_profile = self.depth_sensor.add_video_stream(
            _stream(rs.stream.depth, 0, rs.format.z16, 2)
        )
        self.color_profile = self.color_sensor.add_video_stream(
            _stream(rs.stream.color, 1, rs.format.rgb8, 3)
        )
        self.depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
        # The depth camera at the colour camera (a D400's depth is registered to its colour by
        # extrinsics like these; rs.extrinsics() starts as all zeros, not the identity).
        same_place = rs.extrinsics()
        same_place.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        same_place.translation = [0.0, 0.0, 0.0]
        self.depth_profile.register_extrinsics_to(self.color_profile, same_place)
        self.device.create_matcher(rs.matchers.default)
        self.syncer = rs.syncer()
        self.depth_sensor.open(self.depth_profile)
        self.color_sensor.open(self.color_profile)
        self.depth_sensor.start(self.syncer)
        self.color_sensor.start(self.syncer)
        self.depth, self.rgb, self.number = depth, rgb, 0

    def push(self, color: bool = True) -> None:
        # The camera's clock in ms from its start (the SDK's syncer matches the two streams'
        # frames by these stamps; with a software device it pairs them from a zero start).
        stamp = 33.0 * self.number
        d = rs.software_video_frame()
        d.pixels, d.bpp, d.stride = self.depth.tobytes(), 2, 2 * W
        d.timestamp, d.domain, d.frame_number = (
            stamp,
            rs.timestamp_domain.hardware_clock,
            self.number,
        )
        d.profile, d.depth_units = self.depth_profile.as_video_stream_profile(), DEPTH_UNITS
        self.depth_sensor.on_video_frame(d)
        if color:
            c = rs.software_video_frame()
            c.pixels, c.bpp, c.stride = self.rgb.tobytes(), 3, 3 * W
            c.timestamp, c.domain = stamp, rs.timestamp_domain.hardware_clock
            c.frame_number, c.profile = self.number, self.color_profile.as_video_stream_profile()
            self.color_sensor.on_video_frame(c)
        self.number += 1

    def close(self) -> None:
        for sensor in (self.depth_sensor, self.color_sensor):
            sensor.stop()
            sensor.close()


def _scene(tilted: bool = False):
    v, u = np.mgrid[0:H, 0:W]
    depth = (400 + 2 * u + v) if tilted else np.full((H, W), 450)  # 0.40-0.57 m, or 0.45 m
    depth = depth.astype(np.uint16)
    depth[5, 7] = 0  # no depth there
    rgb = np.stack([u * 4, v * 5, np.full_like(u, 77)], axis=-1).astype(np.uint8)
    return depth, rgb


def _read(depth, rgb):
    cam = SoftwareCamera(depth, rgb)
    try:
        for _ in range(3):  # the syncer pairs the streams once it has seen a few frames
            cam.push()
        camera = RealSenseCamera("0042", width=W, height=H, frames=cam.syncer)
        camera.connect()  # nothing to start: the frames come from the software device
        return camera.read()
    finally:
        cam.close()


def _pinhole(depth):
    """The pinhole model at each pixel's index (the SDK's convention), depth in metres."""
    v, u = np.mgrid[0:H, 0:W]
    z = depth.astype(np.float64) * DEPTH_UNITS
    out = np.stack([(u - CX) / FX * z, (v - CY) / FY * z, z], axis=-1)
    out[depth == 0] = np.nan
    return out


def test_a_frame_comes_back_as_points_of_every_pixel_in_the_optical_frame():
    depth, rgb = _scene()
    frame = _read(depth, rgb)
    assert frame.intrinsics.width == W and frame.intrinsics.fx == FX and frame.intrinsics.cy == CY
    assert frame.serial == "0042" and round(frame.stamp / 0.033) in (0, 1, 2)
    np.testing.assert_array_equal(frame.rgb, rgb)
    # A flat scene with the depth camera where the colour camera is: the SDK's alignment is the
    # identity, so every pixel keeps its own depth; float32 arithmetic in the SDK on
    # coordinates under 0.5 m is within a few ulps (6e-8 each).
    got = frame.points.astype(np.float64)
    np.testing.assert_allclose(got, _pinhole(depth), rtol=0, atol=1e-6)
    assert np.isnan(got[5, 7]).all() and np.isfinite(got).all(axis=-1).sum() == W * H - 1
    base_from_camera = RigidTransform(np.eye(3), np.array([0.5, 0.0, 0.7]), "base", "camera")
    cloud = frame.cloud(base_from_camera)
    assert cloud.shape == (W * H - 1, 6) and cloud.dtype == np.float32
    np.testing.assert_allclose(cloud[0, :3], _pinhole(depth)[0, 0] + [0.5, 0.0, 0.7], atol=1e-6)
    np.testing.assert_allclose(cloud[0, 3:], rgb[0, 0] / 255.0, atol=1e-7)


def test_a_tilted_scene_keeps_the_pinhole_geometry_where_the_alignment_has_depth():
    """On a slope the SDK's alignment leaves a few colour pixels without depth (it splats each
    depth pixel's footprint onto the colour image); every point it does give lies on the
    pinhole ray of its pixel at the depth of that pixel or a neighbour's."""
    depth, rgb = _scene(tilted=True)
    got = _read(depth, rgb).points.astype(np.float64)
    finite = np.isfinite(got).all(axis=-1)
    assert finite.mean() > 0.5, finite.mean()
    expected = _pinhole(depth)
    # On the ray: x/z and y/z of the pixel, within float32 rounding.
    v, u = np.mgrid[0:H, 0:W]
    np.testing.assert_allclose(got[finite][:, 0] / got[finite][:, 2], ((u - CX) / FX)[finite],
                               rtol=0, atol=1e-6)  # fmt: skip
    np.testing.assert_allclose(got[finite][:, 1] / got[finite][:, 2], ((v - CY) / FY)[finite],
                               rtol=0, atol=1e-6)  # fmt: skip
    # At most one pixel's step of depth (3 mm here) from the pixel's own.
    assert np.nanmax(np.abs(got[finite][:, 2] - expected[finite][:, 2])) <= 0.003 + 1e-6


def test_no_frame_within_the_timeout_is_one_line_naming_the_camera():
    depth, rgb = _scene()
    cam = SoftwareCamera(depth, rgb)
    try:
        camera = RealSenseCamera("0042", timeout=0.05, frames=cam.syncer)
        with pytest.raises(
            CameraError,
            match=r"^RealSense camera 0042: no frame with depth and colour within 0\.05 s",
        ):
            camera.read()
    finally:
        cam.close()


def test_depth_without_colour_is_not_a_frame():
    depth, rgb = _scene()
    cam = SoftwareCamera(depth, rgb)
    try:
        for _ in range(3):
            cam.push(color=False)
        camera = RealSenseCamera("0042", timeout=0.2, frames=cam.syncer)
        with pytest.raises(CameraError, match=r"no frame with depth and colour within 0\.2 s"):
            camera.read()
    finally:
        cam.close()


def test_a_camera_that_is_not_there_is_named():
    camera = RealSenseCamera("123456789")
    with pytest.raises(CameraError, match=r"^RealSense camera 123456789: no RealSense camera is "
                       r"connected|^RealSense camera 123456789: not connected"):  # fmt: skip
        camera.connect()
    with pytest.raises(CameraError, match="not connected"):
        camera.read()
    camera.close()


def test_a_frame_streamed_while_reading():
    """Frames pushed from another thread at 30 Hz, as a camera streams: each read is whole."""
    depth, rgb = _scene()
    cam = SoftwareCamera(depth, rgb)
    stop = threading.Event()

    def stream():
        while not stop.is_set():
            cam.push()
            time.sleep(1 / 30)

    feeder = threading.Thread(target=stream, daemon=True)
    feeder.start()
    try:
        camera = RealSenseCamera("0042", width=W, height=H, frames=cam.syncer)
        stamps = [camera.read().stamp for _ in range(3)]
    finally:
        stop.set()
        feeder.join(2)
        cam.close()
    assert stamps == sorted(stamps) and len(set(stamps)) == 3
