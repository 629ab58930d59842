"""The topic map of ``dkmp import-bag``: which bag topics hold which part of a demonstration.

A topic map is a TOML file (documented with an example in ``docs/import-bag.md``)::

    base_frame = "panda_link0"   # every position, force and point ends up in this frame
    scenario = "ex-vivo"         # phantom | ex-vivo
    specimen = "liver-1"
    rate = 25.0                  # Hz of the resampled demonstrations
    # class and landmarks per demonstration (dkmp.data.importers.labels)
    labels = "labels.toml"

    [pose]                       # the grasper tip: a PoseStamped topic, or a tf child frame
    topic = "/franka/tool_pose"
    [wrench]                     # the wrist force-torque sensor
    topic = "/ft_sensor/wrench"
    [image]                      # optional: Image or CompressedImage
    topic = "/zed2/left/image_rect_color"
    [cloud]                      # optional: PointCloud2 with x, y, z and rgb/rgba
    topic = "/zed2/point_cloud/cloud_registered"
    [demos]                      # a pedal (Bool) or Joy button, or explicit time ranges
    trigger = "/pedal"

:func:`load_topic_map` validates the whole file before any bag is opened: an unknown key, a
missing one, or a value of the wrong kind raises :class:`~dkmp.errors.InputError` naming the
file and the key, so a typo never passes silently.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dkmp.data.importers import _schema as v
from dkmp.data.importers._schema import Table
from dkmp.errors import InputError
from dkmp.scenario import SCENARIOS

#: Clocks a demonstration's stamps can be taken from: the messages' own ``header.stamp``
#: (headerless messages such as ``std_msgs/Bool`` fall back to the bag's receive time), or the
#: bag's receive time for every message.
STAMP_SOURCES: tuple[str, ...] = ("header", "bag")

DEFAULT_RATE = 25.0  # Hz, the rate of dkmp's simulated demonstrations


@dataclass(frozen=True)
class PoseSpec:
    """Where the grasper-tip position comes from.

    Attributes
    ----------
    topic : str or None
        A ``geometry_msgs/msg/PoseStamped`` topic (its ``header.frame_id`` is resolved to the
        base frame through tf when it differs from it).
    tf_frame : str or None
        Instead of ``topic``: a tf child frame whose origin is the tool, looked up in the base
        frame at the stamps of the ``/tf`` transforms between the two.
    frame : str or None
        With ``topic``: the frame of the poses when their ``header.frame_id`` is empty or
        wrong; None takes each message's.
    tip_offset : tuple of 3 floats
        Tip position in the pose's own frame, metres (zero when the pose is the tip).
    child_frame : str or None
        With ``topic``: the tf frame the poses are the pose of (for example ``panda_EE`` when
        the arm is driven by franky or libfranka and publishes no ``/tf`` for its flange).
        Each pose becomes the transform from the pose's frame to this one at its stamp, so
        that a wrench or a cloud in a frame hanging off it through ``/tf_static`` resolves.
    """

    topic: str | None
    tf_frame: str | None
    frame: str | None
    tip_offset: tuple[float, float, float]
    child_frame: str | None = None


@dataclass(frozen=True)
class WrenchSpec:
    """The wrist force-torque sensor (``geometry_msgs/msg/WrenchStamped``).

    Attributes
    ----------
    topic : str
    frame : str or None
        The sensor frame; ``None`` takes each message's ``header.frame_id``.
    sign : float
        +1 when the sensor reports the force on the tool (the dataset's convention), -1 when it
        reports the force the tool exerts.
    """

    topic: str
    frame: str | None
    sign: float


@dataclass(frozen=True)
class DemoSpec:
    """How the bag is cut into demonstrations: a trigger topic, or explicit time ranges.

    Attributes
    ----------
    trigger : str or None
        ``std_msgs/msg/Bool`` (true = recording) or ``sensor_msgs/msg/Joy`` topic.
    button : int or None
        Index into ``Joy.buttons`` (pressed = recording); required for a Joy trigger.
    ranges : tuple of (start, stop) pairs
        Seconds since the bag's first message, when there is no trigger.
    """

    trigger: str | None
    button: int | None
    ranges: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class SnapshotSpec:
    """Which image and cloud belong to a demonstration: within ``before`` seconds before and
    ``after`` seconds after its start, the last one at or before the start (the scene before the
    pull), else the first one after it (a snapshot taken at the pedal press belongs to that
    demonstration); never one stamped before the previous demonstration's end."""

    before: float
    after: float


DEFAULT_SNAPSHOT = SnapshotSpec(2.0, 0.5)


@dataclass(frozen=True)
class TfSpec:
    """The tf topics and how far a transform may be held past its first or last stamp (s)."""

    dynamic: str
    static: str
    tolerance: float


@dataclass(frozen=True)
class Checks:
    """Limits of the per-topic stamp checks (see :mod:`dkmp.data.importers.streams`).

    Attributes
    ----------
    jump : float
        Seconds; a stamp going backwards by more than this is a clock jump, by less (or a
        repeated stamp) the stamps are unsorted.
    gap_periods : float
        A gap between two samples inside a demonstration longer than this many median periods
        of the topic...
    min_gap : float
        ...and longer than this many seconds is a clock jump forwards.
    sort : bool
        Put unsorted stamps in order (logged) instead of failing; clock jumps always fail.
    """

    jump: float
    gap_periods: float
    min_gap: float
    sort: bool


@dataclass(frozen=True)
class TopicMap:
    """A validated topic map (see the module docstring and ``docs/import-bag.md``).

    Attributes
    ----------
    path : Path
        The file it was read from.
    content : dict
        The file's content as parsed (kept for the dataset's provenance).
    base_frame : str
    scenario : str
    specimen : str or None
        Default specimen; the labels file may set it per demonstration.
    rate : float
        Resampling rate, Hz.
    stamps : str
        One of :data:`STAMP_SOURCES`.
    labels : Path or None
        The labels sidecar, resolved against the topic map's folder.
    pose, wrench : PoseSpec, WrenchSpec
    image, cloud : str or None
        Topics of the optional image and point cloud.
    demos : DemoSpec
    tf : TfSpec
    checks : Checks
    snapshot : SnapshotSpec
    """

    path: Path
    content: dict[str, Any]
    base_frame: str
    scenario: str
    specimen: str | None
    rate: float
    stamps: str
    labels: Path | None
    pose: PoseSpec
    wrench: WrenchSpec
    image: str | None
    cloud: str | None
    demos: DemoSpec
    tf: TfSpec
    checks: Checks
    snapshot: SnapshotSpec = DEFAULT_SNAPSHOT

    def topics(self) -> dict[str, str]:
        """The topics the map names, by role (``pose``, ``wrench``, ``image``, ...)."""
        roles = {
            "pose": self.pose.topic,
            "wrench": self.wrench.topic,
            "image": self.image,
            "cloud": self.cloud,
            "trigger": self.demos.trigger,
        }
        return {role: topic for role, topic in roles.items() if topic is not None}


# ---------------------------------------------------------------------------------------------
# The tables of a topic map


def _pose(t: Table) -> PoseSpec:
    topic = t.get("topic", v.topic)
    tf_frame = t.get("tf_frame", v.frame_name)
    if (topic is None) == (tf_frame is None):
        raise t.fail("topic", "give exactly one of 'topic' (a PoseStamped topic) or 'tf_frame'")
    frame = t.get("frame", v.frame_name)
    if frame is not None and tf_frame is not None:
        raise t.fail("frame", "only a pose 'topic' has a frame; 'tf_frame' is one already")
    offset = t.get("tip_offset", v.vector3, (0.0, 0.0, 0.0))
    child = t.get("child_frame", v.frame_name)
    if child is not None and topic is None:
        raise t.fail("child_frame", "only a pose 'topic' has a child_frame; 'tf_frame' is one")
    if child is not None and child == frame:
        raise t.fail("child_frame", f"is the pose's own frame '{frame}'")
    return PoseSpec(topic, tf_frame, frame, offset, child)


def _wrench(t: Table) -> WrenchSpec:
    spec = WrenchSpec(
        t.require("topic", v.topic), t.get("frame", v.frame_name), t.get("sign", v.sign, 1.0)
    )
    return spec


def _stream_topic(t: Table | None) -> str | None:
    if t is None:
        return None
    topic = t.require("topic", v.topic)
    return topic


def _demos(t: Table) -> DemoSpec:
    trigger = t.get("trigger", v.topic)
    button = t.get("button", v.index)
    ranges = t.get("ranges", v.ranges, ())
    if (trigger is None) == (not ranges):
        raise t.fail("trigger", "give exactly one of 'trigger' (a topic) or 'ranges'")
    if button is not None and trigger is None:
        raise t.fail("button", "only a Joy 'trigger' has a button")
    return DemoSpec(trigger, button, ranges)


def _tf(t: Table | None) -> TfSpec:
    if t is None:
        return TfSpec("/tf", "/tf_static", 0.05)
    spec = TfSpec(
        t.get("dynamic", v.topic, "/tf"),
        t.get("static", v.topic, "/tf_static"),
        t.get("tolerance", v.non_negative, 0.05),
    )
    return spec


def _snapshot(t: Table | None) -> SnapshotSpec:
    if t is None:
        return DEFAULT_SNAPSHOT
    return SnapshotSpec(
        t.get("before", v.non_negative, DEFAULT_SNAPSHOT.before),
        t.get("after", v.non_negative, DEFAULT_SNAPSHOT.after),
    )


def _checks(t: Table | None) -> Checks:
    if t is None:
        return Checks(0.5, 10.0, 0.2, False)
    spec = Checks(
        t.get("jump", v.positive, 0.5),
        t.get("gap_periods", v.positive, 10.0),
        t.get("min_gap", v.positive, 0.2),
        t.get("sort", v.flag, False),
    )
    return spec


_TOP_KEYS = (
    "base_frame",
    "scenario",
    "specimen",
    "rate",
    "stamps",
    "labels",
    "pose",
    "wrench",
    "image",
    "cloud",
    "demos",
    "tf",
    "checks",
    "snapshot",
)


def parse_topic_map(content: dict[str, Any], path: Path) -> TopicMap:
    """Validate parsed TOML ``content`` (read from ``path``) into a :class:`TopicMap`.

    Raises
    ------
    InputError
        Naming ``path`` and the key: unknown, missing, or of the wrong kind.
    """
    top = Table(path, content, "", _TOP_KEYS)
    base_frame = top.require("base_frame", v.frame_name)
    scenario = top.require("scenario", v.choice(SCENARIOS))
    specimen = top.get("specimen", v.text)
    rate = top.get("rate", v.positive, DEFAULT_RATE)
    stamps = top.get("stamps", v.choice(STAMP_SOURCES), "header")
    labels = top.get("labels", v.text)
    pose = _pose(
        top.table("pose", ("topic", "tf_frame", "frame", "tip_offset", "child_frame"), True)
    )
    wrench = _wrench(top.table("wrench", ("topic", "frame", "sign"), True))
    image = _stream_topic(top.table("image", ("topic",)))
    cloud = _stream_topic(top.table("cloud", ("topic",)))
    demos = _demos(top.table("demos", ("trigger", "button", "ranges"), True))
    tf = _tf(top.table("tf", ("dynamic", "static", "tolerance")))
    checks = _checks(top.table("checks", ("jump", "gap_periods", "min_gap", "sort")))
    snapshot = _snapshot(top.table("snapshot", ("before", "after")))
    if tf.dynamic == tf.static:
        raise InputError(f"{path}: keys 'tf.dynamic' and 'tf.static' name the same topic")
    labels_path = None if labels is None else (path.parent / labels)
    return TopicMap(
        path=path,
        content=content,
        base_frame=base_frame,
        scenario=scenario,
        specimen=specimen,
        rate=rate,
        stamps=stamps,
        labels=labels_path,
        pose=pose,
        wrench=wrench,
        image=image,
        cloud=cloud,
        demos=demos,
        tf=tf,
        checks=checks,
        snapshot=snapshot,
    )


def load_topic_map(path: str | Path) -> TopicMap:
    """Read and validate the topic map at ``path`` (TOML).

    Raises
    ------
    InputError
        The file is missing or not TOML, or a key is unknown, missing or wrong (the message names
        the file and the key).
    """
    path = Path(path)
    return parse_topic_map(v.read_toml(path, "topic map"), path)
