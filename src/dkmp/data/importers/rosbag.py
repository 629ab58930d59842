"""Read a ROS 2 bag (sqlite3 or mcap storage) into a :class:`~dkmp.data.DemonstrationSet`.

:func:`import_bag` is the whole job, in an order that fails early and never half-way through a
file (it writes nothing; ``dkmp import-bag`` hands its result to the atomic
:func:`~dkmp.data.write_dataset`):

1. the topic map and the labels file are validated before the bag is opened;
2. every topic the map names must be in the bag with an accepted message type;
3. pass one reads the motion topics (pose, wrench, ``/tf``, ``/tf_static``, trigger) and checks
   each topic's stamps (order, clock jumps);
4. the bag is cut into demonstrations (trigger presses or time ranges); each is resampled onto
   one clock in the base frame (gaps inside it are clock jumps; an empty one is skipped, logged);
5. pass two picks, for each demonstration, the image and point cloud within the ``[snapshot]``
   window (2 s before to 0.5 s after its start, by default) and after the previous
   demonstration's end: the last before the start, else the first after it; it decodes only
   those (which ones goes into the provenance);
6. every demonstration is validated, and the provenance goes into the set's metadata.

``rosbags`` is imported here only inside functions, so importing this module is cheap.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.data import Demonstration, DemonstrationSet
from dkmp.data.importers import messages as m
from dkmp.data.importers.assemble import (
    BaseForces,
    Motion,
    Samples,
    TfPoses,
    TopicPoses,
    resample_motion,
)
from dkmp.data.importers.labels import DemoLabel, Labels, load_labels
from dkmp.data.importers.segments import range_segments, trigger_segments
from dkmp.data.importers.streams import NS, BagClock, gap_limit, order_stamps
from dkmp.data.importers.tf import TransformBuffer, normalize_quaternions
from dkmp.data.importers.topicmap import TopicMap, load_topic_map
from dkmp.errors import DatasetError, InputError

log = logging.getLogger(__name__)

#: Storage formats by the suffix of the bag's storage file.
STORAGE_SUFFIXES: dict[str, str] = {".db3": "sqlite3", ".mcap": "mcap"}

#: How much later than the end of a snapshot window an image or cloud stamped inside it may
#: have been written to the bag (transport and processing latency); pass two reads up to there.
SNAPSHOT_LATENCY_NS = 5 * NS

#: The topic-map key that names each role's topic, for messages.
_ROLE_KEYS = {
    "pose": "pose.topic",
    "wrench": "wrench.topic",
    "image": "image.topic",
    "cloud": "cloud.topic",
    "trigger": "demos.trigger",
}


@dataclass(frozen=True)
class SkippedDemo:
    """A demonstration of the bag that was not imported, and why."""

    index: int
    reason: str


@dataclass(eq=False)
class BagImport:
    """What :func:`import_bag` found.

    Attributes
    ----------
    dataset : DemonstrationSet
        The imported demonstrations (no split), provenance in ``metadata``.
    skipped : list of SkippedDemo
    """

    dataset: DemonstrationSet
    skipped: list[SkippedDemo] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# Inputs


def load_inputs(
    topic_map: str | Path | TopicMap, labels: str | Path | Labels | None = None
) -> tuple[TopicMap, Labels]:
    """Validate the topic map and the labels file (``labels``, else the map's ``labels``).

    Raises
    ------
    InputError
        Naming the file and the key.
    """
    tmap = topic_map if isinstance(topic_map, TopicMap) else load_topic_map(topic_map)
    if isinstance(labels, Labels):
        lab = labels
    elif labels is not None:
        lab = load_labels(labels)
    elif tmap.labels is not None:
        lab = load_labels(tmap.labels)
    else:
        raise InputError(f"{tmap.path}: key 'labels': missing, and no --labels file was given")
    if tmap.specimen is None and lab.specimen is None:
        for label in lab.demos.values():
            if not label.skip and label.specimen is None:
                raise InputError(
                    f"{lab.path}: key 'demos.{label.index}.specimen': missing, and neither the "
                    f"labels file nor {tmap.path} sets 'specimen'"
                )
    return tmap, lab


def storage_format(bag: Path) -> str:
    """``sqlite3`` or ``mcap``, from the bag's storage file(s)."""
    files = [bag] if bag.is_file() else sorted(bag.iterdir())
    found = {STORAGE_SUFFIXES[f.suffix] for f in files if f.suffix in STORAGE_SUFFIXES}
    return "+".join(sorted(found)) or "unknown"


# ---------------------------------------------------------------------------------------------
# Bag access


@contextlib.contextmanager
def _open_bag(bag: Path) -> Iterator[Any]:
    from rosbags.rosbag2 import Reader, ReaderError

    if not bag.exists():
        raise DatasetError(f"{bag}: no such bag")
    if bag.suffix == ".bag":
        raise DatasetError(f"{bag}: a ROS 1 bag; dkmp import-bag reads ROS 2 bags")
    try:
        reader = Reader(bag)
        reader.open()
    except (ReaderError, OSError) as exc:
        raise DatasetError(f"{bag}: not a readable ROS 2 bag ({exc})") from None
    try:
        yield reader
    finally:
        reader.close()


def _messages(reader: Any, connections: list, bag: Path, stop: int | None = None) -> Iterator:
    """``(connection, receive time ns, raw bytes)`` of the connections, bag errors named."""
    from rosbags.rosbag2 import ReaderError

    if not connections:
        return
    try:
        yield from reader.messages(connections=connections, stop=stop)
    except ReaderError as exc:
        raise DatasetError(f"{bag}: cannot read messages ({exc})") from None


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    # The message types dkmp reads are the same in every ROS 2 distribution.
    return get_typestore(Stores.ROS2_HUMBLE)


def _deserialize(store: Any, raw: bytes, msgtype: str, topic: str, index: int) -> Any:
    try:
        return store.deserialize_cdr(raw, msgtype)
    except Exception as exc:  # rosbags' generated decoders raise many kinds on corrupt bytes
        raise DatasetError(
            f"{topic}: message {index} cannot be decoded as {msgtype} ({exc})"
        ) from None


@dataclass(eq=False)
class _Session:
    """One import under way: the open bag and what the passes over it share."""

    path: Path
    reader: Any
    tmap: TopicMap
    labels: Labels
    store: Any
    clock: BagClock
    types: dict[str, str] = field(default_factory=dict)  # topic → message type, used ones
    buffer: TransformBuffer | None = None

    def messages(self, topics: set[str], stop: int | None = None) -> Iterator:
        conns = [c for c in self.reader.connections if c.topic in topics]
        return _messages(self.reader, conns, self.path, stop)

    def decode(self, raw: bytes, topic: str, index: int) -> Any:
        return _deserialize(self.store, raw, self.types[topic], topic, index)


def _topic_types(reader: Any, tmap: TopicMap, bag: Path) -> dict[str, str]:
    """Topic → message type of every topic used; raises for a missing topic or a wrong type."""
    available = {name: info.msgtype for name, info in reader.topics.items()}
    wanted = [(role, topic, _ROLE_KEYS[role]) for role, topic in tmap.topics().items()]
    wanted += [
        ("tf", topic, key)
        for topic, key in ((tmap.tf.dynamic, "tf.dynamic"), (tmap.tf.static, "tf.static"))
        if topic in available
    ]
    used = {}
    for role, topic, key in wanted:
        if topic not in available:
            raise DatasetError(
                f"{bag}: topic {topic} ({key} in {tmap.path.name}) is not in the bag; it has "
                f"{', '.join(sorted(available)) or 'no topics'}"
            )
        msgtype = m.normalize_type(available[topic] or "")
        if msgtype not in m.ROLE_TYPES[role]:
            raise DatasetError(
                f"{bag}: topic {topic} ({key}) has message type {available[topic] or 'mixed'}; "
                f"expected {' or '.join(m.ROLE_TYPES[role])}"
            )
        used[topic] = msgtype
    trigger = tmap.demos.trigger
    if trigger is not None and (used[trigger] == m.JOY) != (tmap.demos.button is not None):
        problem = "missing" if used[trigger] == m.JOY else "only a sensor_msgs/msg/Joy has buttons"
        raise InputError(
            f"{tmap.path}: key 'demos.button': {problem}; {trigger} is a {used[trigger]} topic"
        )
    if tmap.pose.tf_frame is not None and tmap.tf.dynamic not in available:
        raise DatasetError(
            f"{bag}: pose.tf_frame '{tmap.pose.tf_frame}' needs topic {tmap.tf.dynamic}, which "
            "is not in the bag"
        )
    return used


# ---------------------------------------------------------------------------------------------
# Pass one: the motion topics


class _Rows:
    """Column lists of one topic's messages, in bag order."""

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.columns: dict[str, list] = {}

    def add(self, stamp: int, **values: Any) -> None:
        self.stamps.append(stamp)
        for key, value in values.items():
            self.columns.setdefault(key, []).append(value)

    def ordered(self, name: str, tmap: TopicMap, clock: BagClock) -> tuple[np.ndarray, dict]:
        """Stamps (strictly increasing) and columns in that order, after the stamp checks."""
        stamps = np.array(self.stamps, dtype=np.int64)
        order = order_stamps(stamps, name, tmap.checks, clock)
        return stamps[order], {k: np.asarray(v)[order] for k, v in self.columns.items()}


@dataclass(eq=False)
class _Recorded:
    pose: _Rows = field(default_factory=_Rows)
    wrench: _Rows = field(default_factory=_Rows)
    trigger: _Rows = field(default_factory=_Rows)
    tf: dict[str, _Rows] = field(default_factory=dict)  # child frame → rows with 'parent'
    tf_static: list[tuple] = field(default_factory=list)


def _read_pass_one(session: _Session) -> _Recorded:
    tmap = session.tmap
    roles = {topic: role for role, topic in tmap.topics().items() if role not in ("image", "cloud")}
    roles.update({t: "tf" for t in (tmap.tf.dynamic, tmap.tf.static) if t in session.types})
    rec = _Recorded()
    counts: dict[str, int] = {}
    header_clock = tmap.stamps == "header"
    for conn, received, raw in session.messages(set(roles)):
        topic, msgtype = conn.topic, session.types[conn.topic]
        index = counts[topic] = counts.get(topic, -1) + 1
        msg = session.decode(raw, topic, index)
        role = roles[topic]
        if role == "tf":
            _add_transforms(rec, msg, topic == tmap.tf.static, received, header_clock)
            continue
        stamp = m.stamp_ns(msg.header.stamp) if header_clock and msgtype != m.BOOL else received
        if role == "pose":
            frame, position, rotation = m.pose_of(msg)
            rec.pose.add(stamp, frame=frame, value=position, rotation=rotation)
        elif role == "wrench":
            frame, force = m.force_of(msg)
            rec.wrench.add(stamp, frame=frame, value=force)
        else:
            rec.trigger.add(stamp, pressed=m.pressed(msg, msgtype, tmap.demos.button, topic))
    return rec


def _add_transforms(rec: _Recorded, msg: Any, static: bool, received: int, header: bool) -> None:
    for parent, child, stamp, translation, rotation in m.transforms_of(msg):
        if static:
            rec.tf_static.append((parent, child, translation, rotation))
        else:
            rows = rec.tf.setdefault(child, _Rows())
            rows.add(stamp if header else received, parent=parent, t=translation, q=rotation)


def _transform_buffer(rec: _Recorded, tmap: TopicMap, clock: BagClock) -> TransformBuffer:
    buffer = TransformBuffer(clock, tmap.tf.tolerance)
    for parent, child, translation, rotation in rec.tf_static:
        buffer.add_static(parent, child, translation, rotation, tmap.tf.static)
    for child, rows in rec.tf.items():
        name = f"{tmap.tf.dynamic} frame '{child}'"
        stamps, cols = rows.ordered(name, tmap, clock)
        parents = sorted(set(cols["parent"].tolist()))
        if len(parents) > 1:
            raise DatasetError(
                f"{name}: the parent changes over time ({', '.join(parents)}); tf allows one"
            )
        buffer.add_dynamic(
            parents[0],
            child,
            stamps,
            cols["t"],
            cols["q"],
            tmap.tf.dynamic,
            gap_limit(stamps, tmap.checks),
        )
    if tmap.pose.child_frame is not None:
        _add_pose_frame(buffer, rec, tmap, clock)
    return buffer


def _add_pose_frame(buffer: TransformBuffer, rec: _Recorded, tmap: TopicMap, clock: BagClock):
    """The pose topic as the moving frame ``[pose] child_frame`` of the tf tree."""
    topic, child = tmap.pose.topic, tmap.pose.child_frame
    samples = _samples(rec.pose, topic, tmap, clock)
    if samples.stamps.size == 0:
        raise DatasetError(f"{topic}: no pose messages for child_frame '{child}'")
    if tmap.pose.frame is not None:
        parents = [tmap.pose.frame]
    else:
        parents = sorted(set(samples.frames.tolist()))
        if "" in parents:
            raise DatasetError(
                f"{topic}: a pose with an empty header.frame_id; set [pose] frame in "
                f"{tmap.path.name} to make the poses the transforms of '{child}'"
            )
        if len(parents) > 1:
            raise DatasetError(
                f"{topic}: the poses' frame changes over time ({', '.join(parents)}); as the "
                f"transforms of '{child}' they need one (tf allows one parent)"
            )
    buffer.add_moving_frame(
        parents[0], child, samples.stamps, samples.values, samples.rotations, topic, samples.limit
    )


def _samples(rows: _Rows, name: str, tmap: TopicMap, clock: BagClock) -> Samples:
    stamps, cols = rows.ordered(name, tmap, clock)
    if stamps.size == 0:
        return Samples(name, stamps, np.zeros((0, 3)), np.zeros(0, object), np.zeros((0, 4)), 0)
    return Samples(
        name,
        stamps,
        cols["value"].astype(float),
        cols["frame"].astype(object),
        # Recorded quaternions are often a little off unit norm; the tip offset needs rotations.
        normalize_quaternions(cols["rotation"].astype(float), name) if "rotation" in cols else None,
        gap_limit(stamps, tmap.checks),
    )


def _segments(rec: _Recorded, tmap: TopicMap, clock: BagClock, bag: Path) -> list[tuple[int, int]]:
    if tmap.demos.trigger is None:
        return range_segments(tmap.demos.ranges, clock)
    topic = tmap.demos.trigger
    stamps, cols = rec.trigger.ordered(topic, tmap, clock)
    segments = trigger_segments(stamps, cols.get("pressed", np.zeros(0, bool)), topic, clock)
    if not segments:
        raise DatasetError(
            f"{bag}: trigger {topic} is never pressed ({stamps.size} messages): no demonstrations"
        )
    return segments


# ---------------------------------------------------------------------------------------------
# Pass two: one image and one cloud per demonstration


def _read_snapshots(
    session: _Session, topic: str, starts: np.ndarray, earliest: np.ndarray
) -> list[tuple[int, Any] | None]:
    """For each start (ns), the ``(stamp, message)`` of the message of ``topic`` within the
    map's ``[snapshot]`` window (``before`` s before to ``after`` s after it) and not before
    ``earliest`` (the previous demonstration's end): the last one at or before the start (the
    scene before the pull), else the first one after it (a snapshot triggered by the press);
    None if there is none. Only the chosen messages are deserialised: a bag's clouds are
    large."""
    tmap = session.tmap
    low = np.maximum(starts - int(round(tmap.snapshot.before * NS)), earliest)
    high = starts + int(round(tmap.snapshot.after * NS))
    best = [(np.inf, 0)] * starts.shape[0]  # (|stamp - start|, stamp) of the pick so far
    chosen: list[tuple[int, int, bytes] | None] = [None] * starts.shape[0]
    stamps = []
    stop = int(high.max()) + SNAPSHOT_LATENCY_NS + 1
    for index, (_, received, raw) in enumerate(session.messages({topic}, stop)):
        if len(raw) < 12:
            raise DatasetError(f"{topic}: message {index} is truncated ({len(raw)} bytes)")
        stamp = m.header_stamp_ns(raw) if tmap.stamps == "header" else received
        stamps.append(stamp)
        for d in np.flatnonzero((low <= stamp) & (stamp <= high)):
            # At or before the start, the latest first; after it, the earliest first.
            offset = stamp - int(starts[d])
            key = (0, -offset) if offset <= 0 else (1, offset)
            if key < best[d]:
                best[d], chosen[d] = key, (stamp, index, raw)
    order_stamps(np.array(stamps, dtype=np.int64), topic, tmap.checks, session.clock)
    decoded: dict[int, Any] = {}
    out: list[tuple[int, Any] | None] = []
    for pick in chosen:
        if pick is None:
            out.append(None)
            continue
        stamp, index, raw = pick
        if index not in decoded:
            decoded[index] = session.decode(raw, topic, index)
        out.append((stamp, decoded[index]))
    return out


def _image(msg: Any, msgtype: str, topic: str) -> np.ndarray:
    if msgtype == m.COMPRESSED_IMAGE:
        return m.compressed_rgb(msg, topic)
    return m.image_rgb(msg, topic)


def _cloud(msg: Any, stamp: int, topic: str, base: str, buffer: TransformBuffer) -> np.ndarray:
    """A PointCloud2 as the dataset's (P, 6) float32 cloud in the base frame."""
    xyz, rgb = m.cloud_points(msg, topic)
    frame = msg.header.frame_id.lstrip("/")
    if not frame:
        raise DatasetError(f"{topic}: point cloud with an empty header.frame_id")
    if frame != base:
        try:
            xyz = buffer.transform_points(base, frame, stamp, xyz)
        except DatasetError as exc:
            raise DatasetError(f"{topic}: {exc}") from None
    return np.concatenate([xyz, rgb], axis=1).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# The whole import


@dataclass(eq=False)
class _Kept:
    """A demonstration that is being imported, as its parts arrive."""

    index: int
    window: tuple[int, int]
    label: DemoLabel
    motion: Motion
    image: tuple[int, np.ndarray] | None = None  # (stamp ns, (H, W, 3) uint8)
    cloud: tuple[int, np.ndarray] | None = None  # (stamp ns, (P, 6) float32)


def _check_label_keys(labels: Labels, n_segments: int, tmap: TopicMap) -> None:
    extra = [i for i in labels.demos if i >= n_segments]
    if extra:
        raise InputError(
            f"{labels.path}: labels for demonstrations {', '.join(map(str, extra))}, but "
            f"[demos] of {tmap.path.name} cuts the bag into {n_segments} (0..{n_segments - 1})"
        )


def _sources(session: _Session, rec: _Recorded) -> tuple[TopicPoses | TfPoses, BaseForces]:
    """Where tool positions and forces come from, in the base frame."""
    tmap, clock, buffer = session.tmap, session.clock, session.buffer
    if tmap.pose.tf_frame is not None:
        poses: TopicPoses | TfPoses = TfPoses(
            buffer, tmap.base_frame, tmap.pose.tf_frame, tmap.pose.tip_offset, tmap.tf.dynamic
        )
    else:
        samples = _samples(rec.pose, tmap.pose.topic, tmap, clock)
        poses = TopicPoses(samples, tmap.base_frame, tmap.pose.frame, tmap.pose.tip_offset, buffer)
    wrench = _samples(rec.wrench, tmap.wrench.topic, tmap, clock)
    forces = BaseForces(wrench, tmap.base_frame, tmap.wrench.frame, tmap.wrench.sign, buffer)
    return poses, forces


def _motions(
    session: _Session,
    segments: list[tuple[int, int]],
    poses: TopicPoses | TfPoses,
    forces: BaseForces,
    skipped: list[SkippedDemo],
) -> list[_Kept]:
    """Resample each labelled, non-empty demonstration; the others go to ``skipped``."""
    labels, clock = session.labels, session.clock
    kept = []
    for i, (start, stop) in enumerate(segments):
        what = f"demonstration {i} ({clock.at(start)} to {clock.at(stop)})"
        label = labels.demos.get(i)
        if label is not None and label.skip:
            skipped.append(SkippedDemo(i, f"{what}: labelled skip = true in {labels.path.name}"))
            continue
        motion = resample_motion(poses, forces, start, stop, session.tmap.rate, clock, what)
        if isinstance(motion, str):
            skipped.append(SkippedDemo(i, f"{what}: empty ({motion})"))
            continue
        if label is None:
            raise InputError(
                f"{labels.path}: no entry for {what}; add an entry demos.{i} with its "
                "next_class and landmarks (or skip = true)"
            )
        kept.append(_Kept(i, (start, stop), label, motion))
    return kept


def _attach_snapshots(
    session: _Session,
    kept: list[_Kept],
    segments: list[tuple[int, int]],
    skipped: list[SkippedDemo],
) -> list[_Kept]:
    """Give each demonstration its image and cloud (:func:`_read_snapshots`); skip (logged)
    those that have none in their window."""
    tmap, clock = session.tmap, session.clock
    if not kept:
        return kept
    starts = np.array([k.motion.ticks[0] for k in kept], dtype=np.int64)
    # Never a snapshot from before the previous demonstration (kept or not) had ended.
    ends = [stop for _, stop in segments]
    earliest = np.array(
        [ends[k.index - 1] + 1 if k.index > 0 else np.iinfo(np.int64).min for k in kept],
        dtype=np.int64,
    )
    for role, topic in (("image", tmap.image), ("cloud", tmap.cloud)):
        if topic is None:
            continue
        for k, pick in zip(kept, _read_snapshots(session, topic, starts, earliest)):
            if pick is None:
                continue
            stamp, msg = pick
            if role == "image":
                k.image = (stamp, _image(msg, session.types[topic], topic))
            else:
                k.cloud = (stamp, _cloud(msg, stamp, topic, tmap.base_frame, session.buffer))
    out = []
    snap = tmap.snapshot
    for k, low in zip(kept, earliest):
        missing = [
            t for t, got in ((tmap.image, k.image), (tmap.cloud, k.cloud)) if t and got is None
        ]
        if missing:
            start = k.motion.ticks[0]
            reason = (
                f"demonstration {k.index}: no {missing[0]} message from {snap.before:g} s before "
                f"to {snap.after:g} s after its start {clock.at(start)}"
                + (f", after the previous one's end {clock.at(low - 1)}" if k.index > 0 else "")
                + " ([snapshot] before/after)"
            )
            skipped.append(SkippedDemo(k.index, reason))
            continue
        out.append(k)
    return out


def _landmarks(session: _Session, k: _Kept) -> np.ndarray:
    """The labelled landmarks (5, 3) in the base frame at the demonstration's start."""
    labels, base = session.labels, session.tmap.base_frame
    if labels.frame is None or labels.frame == base:
        return k.label.landmarks
    try:
        return session.buffer.transform_points(
            base, labels.frame, int(k.motion.ticks[0]), k.label.landmarks
        )
    except DatasetError as exc:
        raise DatasetError(f"landmarks of {labels.path.name} (frame): {exc}") from None


def _demonstration(session: _Session, k: _Kept) -> Demonstration:
    tmap, labels, ticks = session.tmap, session.labels, k.motion.ticks
    extra = {
        "bag": session.path.name,
        "bag_index": k.index,
        "bag_time_ns": [int(ticks[0]), int(ticks[-1])],
        "window_ns": list(k.window),
    }
    if k.image is not None:
        extra["image_stamp_ns"] = k.image[0]
    if k.cloud is not None:
        extra["cloud_stamp_ns"] = k.cloud[0]
    demo = Demonstration(
        time=(ticks - ticks[0]) / NS,
        positions=k.motion.positions,
        forces=k.motion.forces,
        landmarks=np.asarray(_landmarks(session, k), dtype=float),
        next_class=k.label.next_class,
        scenario=tmap.scenario,
        specimen=k.label.specimen or labels.specimen or tmap.specimen,
        image=k.image[1] if k.image else np.zeros((0, 0, 3), dtype=np.uint8),
        point_cloud=k.cloud[1] if k.cloud else np.zeros((0, 6), dtype=np.float32),
        extra=extra,
    )
    demo.validate(f"{session.path}: demonstration {k.index}")
    return demo


def _provenance(session: _Session, kept: list[_Kept], skipped: list[SkippedDemo]) -> dict[str, Any]:
    from dkmp import __version__

    tmap, clock, bag = session.tmap, session.clock, session.path
    return {
        "generator": "dkmp import-bag",
        "bag": {
            "name": bag.name,
            "path": str(bag),
            "storage": storage_format(bag),
            "ros_distro": session.reader.ros_distro,
            "start_ns": clock.origin_ns,
        },
        "topics": dict(sorted(session.types.items())),
        "stamps": tmap.stamps,
        "rate_hz": tmap.rate,
        "base_frame": tmap.base_frame,
        "demos": [
            {
                "bag_index": k.index,
                "start_ns": int(k.motion.ticks[0]),
                "stop_ns": int(k.motion.ticks[-1]),
                "start_s": clock.seconds(k.motion.ticks[0]),
                "stop_s": clock.seconds(k.motion.ticks[-1]),
                **{
                    f"{role}_{key}": value
                    for role, pick in (("image", k.image), ("cloud", k.cloud))
                    if pick is not None
                    for key, value in (
                        ("stamp_ns", int(pick[0])),
                        ("offset_s", (int(pick[0]) - int(k.motion.ticks[0])) / NS),
                    )
                },
            }
            for k in kept
        ],
        "snapshot": {"before_s": tmap.snapshot.before, "after_s": tmap.snapshot.after},
        "skipped": [{"bag_index": s.index, "reason": s.reason} for s in skipped],
        "topic_map": {"file": str(tmap.path), "content": tmap.content},
        "labels": {"file": str(session.labels.path), "content": session.labels.content},
        "dkmp_version": __version__,
        "rosbags_version": importlib.metadata.version("rosbags"),
        "imported_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def import_bag(
    bag: str | Path,
    topic_map: str | Path | TopicMap,
    labels: str | Path | Labels | None = None,
) -> BagImport:
    """Read the demonstrations of a ROS 2 bag as the topic map describes them.

    Parameters
    ----------
    bag : path-like
        A ROS 2 bag directory (with ``metadata.yaml``), or its ``.db3`` / ``.mcap`` file.
    topic_map : path-like or TopicMap
        See :mod:`dkmp.data.importers.topicmap` and ``docs/import-bag.md``.
    labels : path-like or Labels, optional
        The labels file (:mod:`dkmp.data.importers.labels`); default: the map's ``labels`` key.

    Returns
    -------
    BagImport
        The demonstrations (positions and forces in the base frame, resampled at the map's
        rate, time from 0 at each start) with their provenance, and the skipped ones.

    Raises
    ------
    InputError
        A malformed topic map or labels file, or labels that do not match the bag.
    DatasetError
        A missing topic, an unknown message type, a clock jump, unsorted stamps, a missing
        transform, an undecodable message, or no demonstration left to import.
    """
    bag = Path(bag)
    tmap, lab = load_inputs(topic_map, labels)
    try:
        return _import(bag, tmap, lab)
    except DatasetError as exc:
        if str(exc).startswith(str(bag)):
            raise
        raise DatasetError(f"{bag}: {exc}") from None


def _import(bag: Path, tmap: TopicMap, labels: Labels) -> BagImport:
    store = _typestore()
    skipped: list[SkippedDemo] = []
    with _open_bag(bag) as reader:
        session = _Session(bag, reader, tmap, labels, store, BagClock(int(reader.start_time)))
        session.types = _topic_types(reader, tmap, bag)
        rec = _read_pass_one(session)
        session.buffer = _transform_buffer(rec, tmap, session.clock)
        poses, forces = _sources(session, rec)
        segments = _segments(rec, tmap, session.clock, bag)
        _check_label_keys(labels, len(segments), tmap)
        try:
            kept = _motions(session, segments, poses, forces, skipped)
            kept = _attach_snapshots(session, kept, segments, skipped)
        except DatasetError as exc:
            pose = tmap.pose
            if "separate tf trees" in str(exc) and pose.child_frame is None and pose.topic:
                raise DatasetError(
                    f"{exc}; if {tmap.pose.topic} is the pose of a frame of one of them (the "
                    "flange or EE, with no /tf of its own), name it with [pose] child_frame"
                ) from None
            raise
        skipped.sort(key=lambda s: s.index)
        for s in skipped:
            log.warning("%s: skipped %s", bag.name, s.reason)
        if not kept:
            raise DatasetError(
                f"{bag}: no demonstration to import ({len(segments)} found, all skipped"
                + (f"; first: {skipped[0].reason})" if skipped else ")")
            )
        demos = [_demonstration(session, k) for k in kept]
        metadata = _provenance(session, kept, skipped)
    return BagImport(DemonstrationSet(demos, metadata=metadata), skipped)
