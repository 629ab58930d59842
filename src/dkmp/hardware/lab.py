"""The lab setup file: which arm, camera and wrist sensor a lab has, its calibration and limits.

A TOML file, validated before anything connects: an unknown key, a missing one or a value of
the wrong kind is an :class:`~dkmp.errors.InputError` naming the file and the key (as the bag
importer's topic map)::

    scenario = "ex-vivo"             # phantom | ex-vivo: the paper's force limit is the ceiling
    calibration = "calib.json"       # camera → robot base (dkmp-transform), beside this file

    [robot]
    kind = "franka"                  # sim | franka
    host = "172.16.0.2"              # the arm's FCI address
    tool_offset = [0.0, 0.0, 0.30]   # grasper tip in the end effector's frame, m

    [camera]
    kind = "zed"                     # sim | zed | realsense | replay
    serial = "12345678"              # (replay: file = "recording.h5")

    [ft]
    kind = "netft"                   # sim | robot (the arm's own estimate) | netft
    host = "192.168.1.1"
    counts_per_force = 1000000.0     # the box's calibration page
    counts_per_torque = 1000000.0
    mount = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]   # sensor axes in the end effector's frame

    [safety]
    force_limit = 1.0                # N; a new lab starts at 1 N, up to the scenario's limit
    workspace_min = [0.30, -0.20, 0.00]
    workspace_max = [0.70, 0.20, 0.40]
    max_travel = 0.10

The rules beyond the kinds: a real arm needs a real camera, a calibration file, a real wrist
force source (its own estimate or a sensor) and a bounded safety table
(:meth:`dkmp.scenario.SafetyConfig.check_real_robot`); the simulated arm has only the simulated
sensor.  Simplified: this module reads and checks the file and builds the force sensor;
``dkmp execute --setup`` takes a simulated lab's limits and calibration, and refuses a real arm
(no command drives one yet).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.data.importers import _schema as v
from dkmp.data.importers._schema import Table
from dkmp.errors import DkmpError, InputError
from dkmp.frames import RigidTransform
from dkmp.hardware.netft import FACTORY_COUNTS, RDT_PORT
from dkmp.robot.base import BASE_FRAME
from dkmp.scenario import SCENARIOS, SafetyConfig, force_limit

ROBOTS = ("sim", "franka")
CAMERAS = ("sim", "zed", "realsense", "replay")
FORCE_SOURCES = ("sim", "robot", "netft")
#: The force limit (N) of a lab file that does not set one: low, until the lab has seen its
#: setup stop at it and raises it towards the paper's (4 N phantom, 2.5 N ex vivo).
NEW_LAB_FORCE_LIMIT = 1.0
#: Keys of ``[safety]`` passed to :class:`~dkmp.scenario.SafetyConfig` as they are.
SAFETY_KEYS = ("max_travel", "max_speed", "max_extra_distance")


@dataclass(frozen=True)
class RobotSpec:
    kind: str
    host: str | None = None
    tool_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class CameraSpec:
    kind: str
    serial: str | None = None
    file: Path | None = None


@dataclass(frozen=True)
class ForceSpec:
    kind: str
    host: str | None = None
    port: int = RDT_PORT
    counts_per_force: float = FACTORY_COUNTS
    counts_per_torque: float = FACTORY_COUNTS
    mount: np.ndarray = field(default_factory=lambda: np.eye(3))
    sign: int = 1


@dataclass(frozen=True, eq=False)
class LabSetup:
    """A validated lab file (see the module docstring).

    Attributes
    ----------
    path : Path
    scenario : str
    robot, camera, ft : RobotSpec, CameraSpec, ForceSpec
    calibration : RigidTransform or None
        Camera → robot base, loaded and checked.
    safety : SafetyConfig
        The scenario's limits with the file's force limit, workspace and travel.
    safety_overrides : dict
        What the file sets of them (the force limit always: 1 N when not given), for a
        command that starts from its own limits (the simulated scene's workspace, say).
    """

    path: Path
    scenario: str
    robot: RobotSpec
    camera: CameraSpec
    ft: ForceSpec
    calibration: RigidTransform | None
    safety: SafetyConfig
    safety_overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def real(self) -> bool:
        """Whether the setup drives a real arm."""
        return self.robot.kind != "sim"

    def wrench_source(self, orientation):
        """The file's external wrist sensor, mounted (its ``mount`` and ``sign``), as the arm
        adapter's ``wrench_source``: ``orientation`` returns the end effector's rotation now.
        None when the force comes from the arm's estimate or the simulator."""
        sensor = self.force_sensor()
        if sensor is None:
            return None
        from dkmp.hardware.force import MountedSensor

        return MountedSensor(sensor, self.ft.mount, orientation, self.ft.sign)

    def force_sensor(self):
        """The external wrist sensor the file names (not connected, not mounted: see
        :meth:`wrench_source`), or None when the force comes from the arm's estimate or the
        simulator."""
        if self.ft.kind != "netft":
            return None
        from dkmp.hardware.netft import NetFTSensor

        return NetFTSensor(
            self.ft.host,
            self.ft.port,
            counts_per_force=self.ft.counts_per_force,
            counts_per_torque=self.ft.counts_per_torque,
        )


def _rotation_rows(value: object) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError(f"expected three rows of three numbers, got {value!r}")
    r = np.array([v.vector3(row) for row in value], dtype=float)
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise ValueError("expected a rotation (orthonormal rows, determinant +1)")
    return r


def _port(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 < value < 65536:
        raise ValueError(f"expected a port 1..65535, got {value!r}")
    return value


def _robot(t: Table | None) -> RobotSpec:
    if t is None:
        return RobotSpec("sim")
    kind = t.get("kind", v.choice(ROBOTS), "sim")
    host = t.get("host", v.text)
    if kind == "franka" and host is None:
        raise t.fail("host", "missing: a franka arm needs its FCI address")
    return RobotSpec(kind, host, t.get("tool_offset", v.vector3, (0.0, 0.0, 0.0)))


def _camera(t: Table | None, folder: Path) -> CameraSpec:
    if t is None:
        return CameraSpec("sim")
    kind = t.get("kind", v.choice(CAMERAS), "sim")
    serial = t.get("serial", v.text)
    file = t.get("file", v.text)
    if kind == "replay":
        if file is None:
            raise t.fail("file", "missing: a replay camera needs a dataset file")
        path = folder / file
        if not path.is_file():
            raise t.fail("file", f"no such file {path}")
        return CameraSpec(kind, serial, path)
    if file is not None:
        raise t.fail("file", f"only a replay camera reads a file, not a {kind} camera")
    return CameraSpec(kind, serial)


def _force(t: Table | None, robot: str) -> ForceSpec:
    default = "sim" if robot == "sim" else "robot"
    if t is None:
        return ForceSpec(default)
    kind = t.get("kind", v.choice(FORCE_SOURCES), default)
    host = t.get("host", v.text)
    if kind == "netft" and host is None:
        raise t.fail("host", "missing: a Net F/T needs its address")
    mount = t.get("mount", _rotation_rows, np.eye(3))
    return ForceSpec(
        kind,
        host,
        t.get("port", _port, RDT_PORT),
        t.get("counts_per_force", v.positive, FACTORY_COUNTS),
        t.get("counts_per_torque", v.positive, FACTORY_COUNTS),
        mount,
        int(t.get("sign", v.sign, 1.0)),
    )


def _safety(t: Table | None, scenario: str, path: Path) -> tuple[SafetyConfig, dict[str, Any]]:
    ceiling = force_limit(scenario)
    overrides: dict[str, Any] = {}
    limit = NEW_LAB_FORCE_LIMIT
    if t is not None:
        limit = t.get("force_limit", v.positive, NEW_LAB_FORCE_LIMIT)
        if limit > ceiling:
            raise t.fail(
                "force_limit",
                f"{limit} N is above the {scenario} limit of the paper ({ceiling} N)",
            )
        for side in ("workspace_min", "workspace_max"):
            box = t.get(side, v.vector3)
            if box is not None:
                overrides[side] = box
        for key in SAFETY_KEYS:
            value = t.get(key, v.positive)
            if value is not None:
                overrides[key] = value
    try:
        return SafetyConfig(force_limit=limit, **overrides), {"force_limit": limit, **overrides}
    except InputError as exc:
        raise InputError(f"{path}: [safety]: {exc}") from None


_TOP = ("scenario", "calibration", "robot", "camera", "ft", "safety")


def parse_lab(content: dict[str, Any], path: Path) -> LabSetup:
    """Validate parsed TOML ``content`` (read from ``path``) into a :class:`LabSetup`."""
    top = Table(path, content, "", _TOP)
    scenario = top.require("scenario", v.choice(SCENARIOS))
    robot = _robot(top.table("robot", ("kind", "host", "tool_offset")))
    camera = _camera(top.table("camera", ("kind", "serial", "file")), path.parent)
    ft_keys = ("kind", "host", "port", "counts_per_force", "counts_per_torque", "mount", "sign")
    ft = _force(top.table("ft", ft_keys), robot.kind)
    safety_keys = ("force_limit", "workspace_min", "workspace_max", *SAFETY_KEYS)
    safety, overrides = _safety(top.table("safety", safety_keys), scenario, path)
    calibration = None
    name = top.get("calibration", v.text)
    if name is not None:
        try:
            calibration = RigidTransform.load(path.parent / name)
        except DkmpError as exc:
            raise top.fail("calibration", str(exc)) from None
        if calibration.parent != BASE_FRAME:
            raise top.fail(
                "calibration",
                f"expected a transform into the robot's '{BASE_FRAME}' frame, got "
                f"'{calibration.child}' → '{calibration.parent}'",
            )
    if robot.kind == "sim":
        if calibration is not None and calibration.child != "scene":
            raise top.fail(
                "calibration",
                f"the simulated arm's calibration takes the simulated scene's frame 'scene' to "
                f"'base', got '{calibration.child}' → '{calibration.parent}'",
            )
        if ft.kind != "sim":
            raise InputError(f"{path}: key 'ft.kind': the simulated arm has only the sim sensor")
        if camera.kind not in ("sim", "replay"):
            raise InputError(
                f"{path}: key 'camera.kind': a {camera.kind} camera needs a real arm "
                "(robot.kind = 'franka'); the simulated arm sees the sim or a replay camera"
            )
    else:
        if camera.kind in ("sim", "replay"):
            raise InputError(
                f"{path}: key 'camera.kind': a real arm needs a real camera, not a "
                f"{camera.kind} one"
            )
        if ft.kind == "sim":
            raise InputError(f"{path}: key 'ft.kind': a real arm has no simulated sensor")
        if calibration is None:
            raise InputError(
                f"{path}: key 'calibration': missing: a real arm needs the camera-to-base "
                "calibration (dkmp calibrate)"
            )
        try:
            safety.check_real_robot()
        except InputError as exc:
            raise InputError(f"{path}: [safety]: {exc}") from None
    return LabSetup(path, scenario, robot, camera, ft, calibration, safety, overrides)


def load_lab(path: str | Path) -> LabSetup:
    """Read and validate the lab file at ``path`` (TOML); see :func:`parse_lab`."""
    path = Path(path)
    return parse_lab(v.read_toml(path, "lab"), path)
