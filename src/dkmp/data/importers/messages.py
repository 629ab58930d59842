"""Deserialised ROS 2 messages to numpy arrays: poses, wrenches, transforms, images, clouds.

The functions read the fields of the message objects that ``rosbags`` returns (plain attribute
access, so they need no ``rosbags`` import themselves). Message type names are the ROS 2 ones,
``package/msg/Name``.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Any

import numpy as np

from dkmp.errors import DatasetError

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
BOOL = "std_msgs/msg/Bool"
JOY = "sensor_msgs/msg/Joy"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

#: The message types accepted for each role of the topic map.
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "pose": (POSE_STAMPED,),
    "wrench": (WRENCH_STAMPED,),
    "image": (IMAGE, COMPRESSED_IMAGE),
    "cloud": (POINT_CLOUD2,),
    "trigger": (BOOL, JOY),
    "tf": (TF_MESSAGE,),
}

#: Channels of the raw image encodings we decode, and their order of colours.
_ENCODINGS: dict[str, tuple[int, tuple[int, ...]]] = {
    "rgb8": (3, (0, 1, 2)),
    "bgr8": (3, (2, 1, 0)),
    "rgba8": (4, (0, 1, 2)),
    "bgra8": (4, (2, 1, 0)),
    "mono8": (1, (0, 0, 0)),
}

#: sensor_msgs/PointField datatypes as numpy types.
_FIELD_TYPES: dict[int, str] = {
    1: "i1",
    2: "u1",
    3: "i2",
    4: "u2",
    5: "i4",
    6: "u4",
    7: "f4",
    8: "f8",
}


def normalize_type(msgtype: str) -> str:
    """``pkg/Name`` (ROS 1 spelling) as ``pkg/msg/Name``; ROS 2 names unchanged."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header_stamp_ns(raw: bytes | memoryview) -> int:
    """The ``header.stamp`` of a CDR-serialised message that starts with a ``std_msgs/Header``,
    read from its first bytes without deserialising the (possibly large) rest.

    The CDR encapsulation header's second byte says the byte order (1: little endian); the
    stamp (int32 sec, uint32 nanosec) follows it.
    """
    order = "<" if raw[1] == 1 else ">"
    sec = np.frombuffer(raw, dtype=f"{order}i4", count=1, offset=4)[0]
    nanosec = np.frombuffer(raw, dtype=f"{order}u4", count=1, offset=8)[0]
    return int(sec) * 1_000_000_000 + int(nanosec)


def pose_of(msg: Any) -> tuple[str, np.ndarray, np.ndarray]:
    """Frame id, position (3,) and orientation ``(x, y, z, w)`` (4,) of a PoseStamped."""
    p, q = msg.pose.position, msg.pose.orientation
    frame = msg.header.frame_id.lstrip("/")
    return frame, np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])


def force_of(msg: Any) -> tuple[str, np.ndarray]:
    """Frame id and force (3,), newtons, of a WrenchStamped (the torque is not used)."""
    f = msg.wrench.force
    return msg.header.frame_id.lstrip("/"), np.array([f.x, f.y, f.z])


def transforms_of(msg: Any) -> Iterator[tuple[str, str, int, np.ndarray, np.ndarray]]:
    """``(parent, child, stamp_ns, translation (3,), rotation (4,))`` of each transform in a
    TFMessage."""
    for ts in msg.transforms:
        t, q = ts.transform.translation, ts.transform.rotation
        yield (
            ts.header.frame_id.lstrip("/"),
            ts.child_frame_id.lstrip("/"),
            stamp_ns(ts.header.stamp),
            np.array([t.x, t.y, t.z]),
            np.array([q.x, q.y, q.z, q.w]),
        )


def pressed(msg: Any, msgtype: str, button: int | None, topic: str) -> bool:
    """Whether a trigger message (Bool, or a Joy button) says 'recording'."""
    if msgtype == BOOL:
        return bool(msg.data)
    buttons = msg.buttons
    if button is None or button >= len(buttons):
        raise DatasetError(
            f"{topic}: demos.button = {button}, but the Joy messages have {len(buttons)} buttons"
        )
    return bool(buttons[button])


def image_rgb(msg: Any, topic: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8 or mono8) as RGB, (H, W, 3) uint8."""
    enc = msg.encoding.lower()
    if enc not in _ENCODINGS:
        raise DatasetError(
            f"{topic}: image encoding {msg.encoding!r} is not supported; expected one of "
            f"{', '.join(_ENCODINGS)}"
        )
    channels, order = _ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * channels or data.size < h * step:
        raise DatasetError(
            f"{topic}: image of {w}x{h} {enc} with step {step} needs {h * step} bytes, the "
            f"message has {data.size}"
        )
    rows = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    return np.ascontiguousarray(rows[:, :, list(order)])


def compressed_rgb(msg: Any, topic: str) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (JPEG or PNG, decoded by Pillow) as (H, W, 3) uint8."""
    from PIL import Image, UnidentifiedImageError

    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    try:
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"), dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise DatasetError(
            f"{topic}: cannot decode the compressed image (format {msg.format!r}): {exc}"
        ) from None


def _field_dtype(fields: list, names: tuple[str, ...], topic: str) -> dict[str, tuple]:
    """name → (numpy type, offset) of the point fields we read."""
    found = {f.name: f for f in fields}
    out = {}
    for name in names:
        f = found[name]
        if f.datatype not in _FIELD_TYPES or int(f.count) not in (0, 1):
            raise DatasetError(
                f"{topic}: point field '{name}' has datatype {f.datatype} and count {f.count}; "
                "expected one number"
            )
        out[name] = (_FIELD_TYPES[f.datatype], int(f.offset))
    return out


def cloud_points(msg: Any, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """Points and colours of a ``sensor_msgs/PointCloud2``.

    Needs fields x, y, z and a packed ``rgb`` or ``rgba`` (float32 or uint32 holding
    0x00RRGGBB, the PCL convention). Points with a non-finite coordinate (no depth) are dropped.

    Returns
    -------
    xyz : ndarray, shape (P, 3), float64
        In the cloud's frame, metres.
    rgb : ndarray, shape (P, 3), float32
        Colours in 0..1.
    """
    fields = list(msg.fields)
    names = {f.name for f in fields}
    colour = "rgb" if "rgb" in names else "rgba" if "rgba" in names else None
    if not {"x", "y", "z"} <= names or colour is None:
        raise DatasetError(
            f"{topic}: point cloud fields are {sorted(names)}; expected x, y, z and rgb or rgba"
        )
    layout = _field_dtype(fields, ("x", "y", "z", colour), topic)
    if layout[colour][0] in ("f4", "u4", "i4"):
        layout[colour] = ("u4", layout[colour][1])  # the packed bytes, whatever they claim
    else:
        raise DatasetError(f"{topic}: point field '{colour}' must be a packed 4-byte colour")
    order = ">" if msg.is_bigendian else "<"
    step, h, w = int(msg.point_step), int(msg.height), int(msg.width)
    row_step = int(msg.row_step)
    dtype = np.dtype(
        {
            "names": list(layout),
            "formats": [order + t for t, _ in layout.values()],
            "offsets": [o for _, o in layout.values()],
            "itemsize": step,
        }
    )
    data = np.asarray(msg.data, dtype=np.uint8)
    if row_step < w * step or data.size < h * row_step:
        raise DatasetError(
            f"{topic}: point cloud of {w}x{h} points of {step} bytes (row step {row_step}) "
            f"needs {h * row_step} bytes, the message has {data.size}"
        )
    rows = data[: h * row_step].reshape(h, row_step)[:, : w * step]
    points = np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dtype)
    xyz = np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float64)
    packed = points[colour].astype(np.uint32)
    rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1)
    keep = np.isfinite(xyz).all(axis=1)
    return xyz[keep], (rgb[keep] / np.float32(255)).astype(np.float32)
