"""The lab setup file: every rule, and every bad key named with its file."""

from __future__ import annotations

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.frames import RigidTransform
from dkmp.hardware.lab import NEW_LAB_FORCE_LIMIT, load_lab
from dkmp.hardware.netft import NetFTSensor

REAL = """\
scenario = "ex-vivo"
calibration = "calib.json"

[robot]
kind = "franka"
host = "172.16.0.2"
tool_offset = [0.0, 0.0, 0.3]

[camera]
kind = "zed"
serial = "12345678"

[ft]
kind = "netft"
host = "192.168.1.1"
counts_per_force = 1000000.0
mount = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]

[safety]
force_limit = 1.5
workspace_min = [0.3, -0.2, 0.0]
workspace_max = [0.7, 0.2, 0.4]
max_travel = 0.1
"""


def _write(tmp_path, content, calibration=("base", "camera")):
    if calibration is not None:
        t = RigidTransform(np.eye(3), np.array([0.4, 0.0, 0.6]), *calibration, source="test")
        t.save(tmp_path / "calib.json", force=True)
    path = tmp_path / "lab.toml"
    path.write_text(content)
    return path


def test_a_real_lab_file_is_read_whole(tmp_path):
    lab = load_lab(_write(tmp_path, REAL))
    assert lab.real and lab.scenario == "ex-vivo"
    assert (lab.robot.kind, lab.robot.host, lab.robot.tool_offset) == (
        "franka",
        "172.16.0.2",
        (0.0, 0.0, 0.3),
    )
    assert (lab.camera.kind, lab.camera.serial) == ("zed", "12345678")
    np.testing.assert_array_equal(lab.ft.mount, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert lab.calibration.parent == "base" and lab.calibration.child == "camera"
    assert lab.safety.force_limit == 1.5 and lab.safety.max_travel == 0.1
    lab.safety.check_real_robot()
    sensor = lab.force_sensor()
    assert isinstance(sensor, NetFTSensor) and sensor.name == "Net F/T at 192.168.1.1:49152"


def test_a_new_lab_starts_at_1_n_and_the_simulated_setup_is_the_default(tmp_path):
    lab = load_lab(_write(tmp_path, 'scenario = "phantom"\n', calibration=None))
    assert not lab.real and lab.robot.kind == lab.camera.kind == lab.ft.kind == "sim"
    assert lab.safety.force_limit == NEW_LAB_FORCE_LIMIT == 1.0 and lab.force_sensor() is None


def _edit(old: str, new: str) -> str:
    assert old in REAL
    return REAL.replace(old, new)


BAD = [
    ("scenaro = 1\n" + REAL, r"unknown key 'scenaro' \(known here: scenario"),
    (_edit('scenario = "ex-vivo"\n', ""), r"key 'scenario': missing"),
    (_edit('kind = "franka"', 'kind = "ur5"'), r"key 'robot.kind': expected one of sim, franka"),
    (_edit('host = "172.16.0.2"\n', ""), r"key 'robot.host': missing: a franka arm needs"),
    (_edit('kind = "zed"', 'kind = "sim"'), r"key 'camera.kind': a real arm needs a real camera"),
    (
        _edit('kind = "zed"\nserial = "12345678"', 'kind = "replay"\nfile = "calib.json"'),
        r"key 'camera.kind': a real arm needs a real camera, not a replay one",
    ),
    (_edit('kind = "netft"', 'kind = "sim"'), r"key 'ft.kind': a real arm has no simulated"),
    (_edit('host = "192.168.1.1"\n', ""), r"key 'ft.host': missing: a Net F/T needs"),
    (_edit("mount = [[0, -1, 0]", "mount = [[0, 1, 0]"), r"key 'ft.mount': expected a rotation"),
    (_edit("force_limit = 1.5", "force_limit = 3.0"), r"3.0 N is above the ex-vivo limit .*2.5 N"),
    (_edit("max_travel = 0.1\n", ""), r"\[safety\]: safety: a real arm needs max_travel"),
    (_edit("max_travel = 0.1", "max_travel = 0.3"), r"max_travel = 0.3 exceeds the real-arm cap"),
    (_edit("workspace_max = [0.7, 0.2, 0.4]\n", ""), r"a workspace box bounded on every side"),
    (_edit('calibration = "calib.json"\n', ""), r"key 'calibration': missing: a real arm needs"),
    (_edit('calibration = "calib.json"', 'calibration = "nope.json"'), r"key 'calibration': "),
    (_edit('[camera]\nkind = "zed"', '[camera]\nkind = "zed"\nfile = "x.h5"'), r"only a replay"),
    (_edit("[ft]\n", "[ft]\nport = 0\n"), r"key 'ft.port': expected a port 1..65535"),
]


@pytest.mark.parametrize("content, match", BAD)
def test_a_bad_lab_file_names_the_key(tmp_path, content, match):
    path = _write(tmp_path, content)
    with pytest.raises(InputError, match=match) as info:
        load_lab(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def test_the_simulated_arm_takes_only_simulated_parts(tmp_path):
    sim = 'scenario = "phantom"\n[camera]\nkind = "zed"\n'
    with pytest.raises(InputError, match=r"a zed camera needs a real arm"):
        load_lab(_write(tmp_path, sim, calibration=None))
    sim = 'scenario = "phantom"\n[ft]\nkind = "netft"\nhost = "10.0.0.1"\n'
    with pytest.raises(InputError, match=r"the simulated arm has only the sim sensor"):
        load_lab(_write(tmp_path, sim, calibration=None))
    replay = 'scenario = "phantom"\n[camera]\nkind = "replay"\nfile = "gone.h5"\n'
    with pytest.raises(InputError, match=r"key 'camera.file': no such file"):
        load_lab(_write(tmp_path, replay, calibration=None))


def test_the_simulated_arm_takes_the_scenes_calibration(tmp_path):
    sim = 'scenario = "phantom"\ncalibration = "calib.json"\n'
    with pytest.raises(InputError, match=r"the simulated arm's calibration takes .* 'scene'"):
        load_lab(_write(tmp_path, sim, calibration=("base", "camera")))
    lab = load_lab(_write(tmp_path, sim, calibration=("base", "scene")))
    assert lab.calibration.child == "scene" and lab.wrench_source(lambda: np.eye(3)) is None


def test_the_wrench_source_is_the_mounted_box(tmp_path):
    lab = load_lab(_write(tmp_path, REAL))
    source = lab.wrench_source(lambda: np.eye(3))
    np.testing.assert_array_equal(source.mount, [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert source.sign == 1.0 and source.sensor.name == "Net F/T at 192.168.1.1:49152"


def test_a_calibration_into_another_frame_is_refused(tmp_path):
    path = _write(tmp_path, REAL, calibration=("world", "camera"))
    with pytest.raises(InputError, match=r"expected a transform into the robot's 'base' frame"):
        load_lab(path)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(InputError, match=r"lab.toml: no such lab file"):
        load_lab(tmp_path / "lab.toml")
    with pytest.raises(InputError, match=r"not valid TOML"):
        load_lab(_write(tmp_path, "[robot", calibration=None))
