"""Test helper: record a known demonstration into a ROS 2 bag with rosbags' own writer.

The fake setup is the paper's: a Panda whose hand (``panda_hand``, moving in ``/tf``) carries a
force-torque sensor (``ft_sensor``, static, rotated 90° about z) and the grasper
(``grasper_tip``, static, 0.1 m along the hand's z); a ZED2-like camera (``zed2_left``, static,
tilted) sees the scene; a foot pedal (``/pedal``, std_msgs/Bool) is held while recording.

:func:`record` turns demonstrations into a list of :class:`Message` (which a test can edit to
make a bad bag) and :func:`write_bag` writes them with sqlite3 or mcap storage.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
NS = 1_000_000_000
BASE = "panda_link0"
CAMERA = "zed2_left"
T0 = 1_700_000_000 * NS  # bag time of the first message: a realistic epoch stamp
DEMO_GAP = 2 * NS  # idle time between two demonstrations

#: Static transforms (parent, child, translation, quaternion xyzw).
CAMERA_POSE = (BASE, CAMERA, (0.45, -0.35, 0.62), (0.2705981, -0.2705981, 0.6532815, 0.6532815))
SENSOR_MOUNT = ("panda_hand", "ft_sensor", (0.0, 0.0, 0.05), (0.0, 0.0, 0.7071068, 0.7071068))
TIP_MOUNT = ("panda_hand", "grasper_tip", (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))


@dataclass(frozen=True)
class Message:
    """One message to write: topic, ROS 2 type, bag (receive) time in ns, the message."""

    topic: str
    msgtype: str
    time: int
    msg: object


def quat_matrix(q) -> np.ndarray:
    """Rotation matrix (3, 3) of one quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def hand_yaw(t: np.ndarray) -> np.ndarray:
    """Yaw (rad) of the hand about the base z axis at times t (s): it turns slowly."""
    return 0.4 * np.sin(0.7 * t)


def hand_rotation(yaw: np.ndarray) -> np.ndarray:
    """Orientations (x, y, z, w) of the hand pointing down (pi about x), then turned by
    ``yaw`` about the base z axis: qz(yaw) * qx(pi) = (cos(yaw/2), sin(yaw/2), 0, 0).

    Between two such rotations tf's slerp turns the yaw linearly, which is how :func:`record`
    samples the sensor's orientation between transforms.
    """
    return np.stack([np.cos(yaw / 2), np.sin(yaw / 2), 0 * yaw, 0 * yaw], 1)


# -- messages ---------------------------------------------------------------------------------


def header(stamp: int, frame: str):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS),
        frame_id=frame,
    )


def _vec(cls: str, v):
    return T[cls](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(q):
    return T["geometry_msgs/msg/Quaternion"](
        x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])
    )


def pose_msg(stamp: int, frame: str, position, rotation):
    pose = T["geometry_msgs/msg/Pose"](
        position=_vec("geometry_msgs/msg/Point", position), orientation=_quat(rotation)
    )
    return T["geometry_msgs/msg/PoseStamped"](header=header(stamp, frame), pose=pose)


def wrench_msg(stamp: int, frame: str, force):
    wrench = T["geometry_msgs/msg/Wrench"](
        force=_vec("geometry_msgs/msg/Vector3", force),
        torque=_vec("geometry_msgs/msg/Vector3", (0.01, -0.02, 0.0)),
    )
    return T["geometry_msgs/msg/WrenchStamped"](header=header(stamp, frame), wrench=wrench)


def tf_msg(transforms):
    """transforms: iterable of (stamp, parent, child, translation, quaternion)."""
    out = []
    for stamp, parent, child, t, q in transforms:
        transform = T["geometry_msgs/msg/Transform"](
            translation=_vec("geometry_msgs/msg/Vector3", t), rotation=_quat(q)
        )
        out.append(
            T["geometry_msgs/msg/TransformStamped"](
                header=header(stamp, parent), child_frame_id=child, transform=transform
            )
        )
    return T["tf2_msgs/msg/TFMessage"](transforms=out)


def image_msg(stamp: int, rgb: np.ndarray, encoding: str = "bgr8"):
    h, w, _ = rgb.shape
    pixels = rgb[:, :, ::-1] if encoding == "bgr8" else rgb
    return T["sensor_msgs/msg/Image"](
        header=header(stamp, CAMERA),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * 3,
        data=np.ascontiguousarray(pixels).reshape(-1),
    )


def compressed_msg(stamp: int, rgb: np.ndarray, fmt: str = "png"):
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format=fmt.upper())
    return T["sensor_msgs/msg/CompressedImage"](
        header=header(stamp, CAMERA),
        format=fmt,
        data=np.frombuffer(buf.getvalue(), dtype=np.uint8),
    )


def cloud_msg(stamp: int, frame: str, xyz: np.ndarray, rgb01: np.ndarray, nan_points: int = 3):
    """A PointCloud2 with x, y, z (float32) and PCL's packed float32 rgb; a few NaN points
    (no depth) are appended, as a ZED2 publishes them."""
    n = xyz.shape[0] + nan_points
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    rec["x"][: xyz.shape[0]], rec["y"][: xyz.shape[0]], rec["z"][: xyz.shape[0]] = xyz.T
    rec["x"][xyz.shape[0] :] = np.nan
    c = np.round(rgb01 * 255).astype(np.uint32)
    rec["rgb"][: xyz.shape[0]] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    field = T["sensor_msgs/msg/PointField"]
    fields = [
        field(name=name, offset=4 * i, datatype=7, count=1)
        for i, name in enumerate(("x", "y", "z", "rgb"))
    ]
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(stamp, frame),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * n,
        data=rec.view(np.uint8).copy(),
        is_dense=False,
    )


def bool_msg(value: bool):
    return T["std_msgs/msg/Bool"](data=value)


def joy_msg(stamp: int, buttons):
    return T["sensor_msgs/msg/Joy"](
        header=header(stamp, ""), axes=np.zeros(2, np.float32), buttons=np.array(buttons, np.int32)
    )


# -- recording --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Recorded:
    """What a test needs to know about the recording: each demo's window (ns)."""

    messages: list[Message]
    windows: list[tuple[int, int]]


def _linear(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, t_src, values[:, d]) for d in range(values.shape[1])], 1)


def record(
    demos,
    *,
    pose_via: str = "topic",
    wrench_rate: int = 4,
    image: str = "raw",
    idle: int = DEMO_GAP,
    snapshot_at: int = -NS // 10,
    hand_tf: bool = True,
) -> Recorded:
    """The messages of a session in which ``demos`` were recorded one after the other.

    Parameters
    ----------
    demos : list of Demonstration
        Positions/forces in the base frame; their own ``time`` is the pose sampling.
    pose_via : "topic" or "tf"
        ``/tool_pose`` PoseStamped (of the tip, in the base frame), or the hand in ``/tf``.
        ``/tf`` always carries the hand (the wrench needs it).
    wrench_rate : int
        Wrench messages per pose sample (linearly interpolated between, as a faster sensor).
    image : "raw", "png" or "jpeg"
    idle : int
        Nanoseconds between demonstrations (the pedal is up, nothing moves).
    snapshot_at : int
        Nanoseconds from the pedal press to the camera snapshot (negative: before it).
    hand_tf : bool
        False: no ``/tf`` for the hand (an arm driven by franky or libfranka publishes only the
        tool's pose topic); the static mounts stay.
    """
    out = [
        Message("/tf_static", "tf2_msgs/msg/TFMessage", T0, tf_msg([(T0, *CAMERA_POSE)])),
        Message(
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            T0,
            tf_msg([(T0, *SENSOR_MOUNT), (T0, *TIP_MOUNT)]),
        ),
        Message("/pedal", "std_msgs/msg/Bool", T0, bool_msg(False)),
    ]
    windows = []
    start = T0 + NS
    r_cam, t_cam = quat_matrix(CAMERA_POSE[3]), np.array(CAMERA_POSE[2])
    r_sensor = quat_matrix(SENSOR_MOUNT[3])
    for demo in demos:
        stamps = start + np.round(demo.time * NS).astype(np.int64)
        # The snapshot: by default shortly before the pedal goes down.
        snap = start + snapshot_at
        rgb = demo.image
        img = image_msg(snap, rgb) if image == "raw" else compressed_msg(snap, rgb, image)
        img_type = "sensor_msgs/msg/Image" if image == "raw" else "sensor_msgs/msg/CompressedImage"
        out.append(Message("/zed2/image", img_type, snap, img))
        xyz_cam = (demo.point_cloud[:, :3].astype(float) - t_cam) @ r_cam
        out.append(
            Message(
                "/zed2/cloud",
                "sensor_msgs/msg/PointCloud2",
                snap,
                cloud_msg(snap, CAMERA, xyz_cam, demo.point_cloud[:, 3:]),
            )
        )
        out.append(Message("/pedal", "std_msgs/msg/Bool", int(stamps[0]), bool_msg(True)))
        yaw = hand_yaw((stamps - T0) / NS)
        rotations = hand_rotation(yaw)
        tip = np.array(TIP_MOUNT[2])
        for k, stamp in enumerate(stamps):
            r_hand = quat_matrix(rotations[k])
            hand = demo.positions[k] - r_hand @ tip
            if hand_tf:
                out.append(
                    Message(
                        "/tf",
                        "tf2_msgs/msg/TFMessage",
                        int(stamp),
                        tf_msg([(int(stamp), BASE, "panda_hand", hand, rotations[k])]),
                    )
                )
            if pose_via == "topic":
                msg = pose_msg(int(stamp), BASE, demo.positions[k], rotations[k])
                out.append(Message("/tool_pose", "geometry_msgs/msg/PoseStamped", int(stamp), msg))
        fine = np.linspace(0, 1, (len(stamps) - 1) * wrench_rate + 1)
        t_fine = stamps[0] + np.round(fine * (stamps[-1] - stamps[0])).astype(np.int64)
        force_base = _linear((stamps - stamps[0]) / NS, demo.forces, (t_fine - stamps[0]) / NS)
        # The sensor rotates with the hand: it reports the force in its own frame.
        yaw_at = np.interp((t_fine - stamps[0]) / NS, (stamps - stamps[0]) / NS, yaw)
        hand_at = hand_rotation(yaw_at)
        for k, stamp in enumerate(t_fine):
            r = quat_matrix(hand_at[k]) @ r_sensor
            msg = wrench_msg(int(stamp), "ft_sensor", r.T @ force_base[k])
            out.append(Message("/ft/wrench", "geometry_msgs/msg/WrenchStamped", int(stamp), msg))
        out.append(Message("/pedal", "std_msgs/msg/Bool", int(stamps[-1]), bool_msg(False)))
        windows.append((int(stamps[0]), int(stamps[-1])))
        start = int(stamps[-1]) + idle
    return Recorded(sorted(out, key=lambda m: m.time), windows)


def write_bag(path: Path, messages: list[Message], storage: str = "sqlite3") -> Path:
    """Write ``messages`` (in the order given, with their bag times) into a new bag."""
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for m in messages:
            key = (m.topic, m.msgtype)
            if key not in conns:
                conns[key] = writer.add_connection(m.topic, m.msgtype, typestore=STORE)
            writer.write(conns[key], int(m.time), STORE.serialize_cdr(m.msg, m.msgtype))
    return path


def restamp(message: Message, stamp: int) -> Message:
    """The same message with another ``header.stamp`` (the bag time is kept)."""
    msg = message.msg
    if message.msgtype == "tf2_msgs/msg/TFMessage":
        transforms = [
            replace(ts, header=header(stamp, ts.header.frame_id)) for ts in msg.transforms
        ]
        return replace(message, msg=replace(msg, transforms=transforms))
    return replace(message, msg=replace(msg, header=header(stamp, msg.header.frame_id)))
