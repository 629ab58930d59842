"""The ZED backend against a fake of exactly the pyzed.sl calls it makes (tests/hardware/
fake_pyzed.py; the ZED SDK is not on PyPI and has not run here)."""

from __future__ import annotations

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.hardware.camera import CameraError
from dkmp.hardware.zed import ZedCamera, list_zed_serials

from . import fake_pyzed as sl


@pytest.fixture(autouse=True)
def _fresh():
    sl.Camera.connected, sl.Camera.fail_grab, sl.Camera.holes = [31415926], False, []
    sl.Camera.opened = []
    yield


def test_a_frame_is_the_left_image_and_the_depths_points_in_metres():
    sl.Camera.holes = [(3, 4), (10, 20)]
    camera = ZedCamera("31415926", resolution="HD720", depth_mode="NEURAL", fps=15, sl=sl)
    camera.connect()
    init = sl.Camera.opened[-1]
    assert init.coordinate_units is sl.UNIT.METER
    assert init.coordinate_system is sl.COORDINATE_SYSTEM.IMAGE and init.serial == 31415926
    assert (init.camera_resolution, init.depth_mode, init.camera_fps) == (
        sl.RESOLUTION.HD720, sl.DEPTH_MODE.NEURAL, 15,
    )  # fmt: skip
    frame = camera.read()
    camera.close()
    assert frame.serial == "31415926" and frame.stamp == pytest.approx(1.7e9 + 0.066, abs=1e-3)
    assert (frame.intrinsics.fx, frame.intrinsics.cx, frame.intrinsics.width) == (70.0, 39.5, 80)
    bgra = sl.scene_bgra()
    np.testing.assert_array_equal(frame.rgb, bgra[..., [2, 1, 0]])
    v, u = np.mgrid[0 : sl.H, 0 : sl.W]
    z = sl.scene_depth()
    expected = np.stack([(u - sl.CX) / sl.FX * z, (v - sl.CY) / sl.FY * z, z], -1)
    expected[3, 4] = expected[10, 20] = np.nan  # NaN and inf from the SDK: both missing
    # The SDK's float32, read back: within half an ulp of coordinates under 1 m (6e-8).
    np.testing.assert_allclose(frame.points, expected, rtol=0, atol=1e-7)


def test_errors_name_the_camera_in_one_line():
    with pytest.raises(CameraError, match=r"^ZED camera 42: cannot open it .*connected: 31415926"):
        ZedCamera("42", sl=sl).connect()
    sl.Camera.connected = []
    with pytest.raises(CameraError, match=r"connected: none\)"):
        ZedCamera(sl=sl).connect()
    sl.Camera.connected = [7]
    camera = ZedCamera(sl=sl)
    with pytest.raises(CameraError, match="ZED camera: not connected"):
        camera.read()
    camera.connect()
    assert camera.name == "ZED camera 7" and list_zed_serials(sl) == ["7"]
    sl.Camera.fail_grab = True
    with pytest.raises(CameraError, match=r"^ZED camera 7: no frame \(ERROR_CODE\.END_OF_SVO"):
        camera.read()
    camera.close()
    camera.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"resolution": "4K"}, "camera resolution: expected one of HD2K"),
        ({"depth_mode": "FAST"}, "camera depth mode: expected one of NEURAL"),
        ({"fps": 0}, "camera fps: expected a positive whole number"),
        ({"serial": "abc"}, "camera serial: expected the ZED's serial number"),
    ],
)
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(InputError, match=match):
        ZedCamera(sl=sl, **kwargs)


def test_without_the_sdk_the_error_says_where_it_comes_from(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_pyzed(name, *args, **kwargs):
        if name.startswith("pyzed"):
            raise ImportError("No module named 'pyzed'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyzed)
    with pytest.raises(CameraError, match=r"the ZED SDK's pyzed is not installed .*not from PyPI"):
        ZedCamera().connect()


def test_dkmp_cameras_lists_each_backend_in_one_line(capsys, monkeypatch):
    import sys

    from dkmp.cli.main import main

    monkeypatch.setitem(sys.modules, "pyzed", type(sys)("pyzed"))
    monkeypatch.setitem(sys.modules, "pyzed.sl", sl)
    sl.Camera.connected = [7, 8]
    assert main(["cameras"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-2:] == ["zed 7", "zed 8"]
    assert out[0].startswith("realsense: ")  # none connected here, or its SDK not usable
    assert main(["cameras", "--json"]) == 0
    import json

    assert json.loads(capsys.readouterr().out)["zed"] == {"serials": ["7", "8"]}
