"""From a bag's samples to demonstrations: poses and forces in the base frame, on one clock.

Nothing here reads a bag; :mod:`dkmp.data.importers.rosbag` hands over the samples of each topic
(stamps already checked and in order) and a :class:`~dkmp.data.importers.tf.TransformBuffer`.

For one demonstration window ``[start, stop]``:

1. the tool positions (a PoseStamped topic, or a tf frame) and the wrist forces are taken in
   the base frame at their own stamps (forces rotated by the sensor's orientation at each
   stamp);
2. a gap between neighbouring samples longer than the topic's gap limit is a clock jump;
3. the common clock runs at the map's rate from the latest first sample to the earliest last
   one (within the window), ending exactly there (the end of a retraction is its endpoint, see
   :func:`~dkmp.data.importers.streams.ticks`), and both are interpolated linearly onto it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from dkmp.data.importers import streams
from dkmp.data.importers.streams import NS, BagClock
from dkmp.data.importers.tf import TransformBuffer
from dkmp.errors import DatasetError
from dkmp.frames import quaternion_matrix

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Samples:
    """One topic's samples in stamp order.

    Attributes
    ----------
    name : str
        The topic, for messages.
    stamps : ndarray of int64, shape (N,)
        Strictly increasing nanoseconds.
    values : ndarray, shape (N, 3)
        Positions (m) or forces (N) in the frame of each message.
    frames : ndarray of str, shape (N,)
        ``header.frame_id`` of each message.
    rotations : ndarray, shape (N, 4), or None
        Orientations ``(x, y, z, w)`` of poses.
    limit : int
        Gap limit, ns (:func:`dkmp.data.importers.streams.gap_limit`).
    """

    name: str
    stamps: np.ndarray
    values: np.ndarray
    frames: np.ndarray
    rotations: np.ndarray | None
    limit: int


def _into_base(
    buffer: TransformBuffer,
    base: str,
    frames: np.ndarray,
    stamps: np.ndarray,
    vectors: np.ndarray,
    name: str,
    points: bool,
) -> np.ndarray:
    """Vectors (N, 3) given in per-sample ``frames`` at ``stamps``, expressed in ``base``;
    ``points`` adds the translation (positions), else only rotates (forces)."""
    out = np.empty_like(vectors)
    for frame in np.unique(frames):
        sel = frames == frame
        if frame == "":
            raise DatasetError(
                f"{name}: messages with an empty header.frame_id; name their frame in the topic "
                "map ('frame')"
            )
        if frame == base:
            out[sel] = vectors[sel]
            continue
        try:
            rot, trans = buffer.lookup(base, str(frame), stamps[sel])
        except DatasetError as exc:
            raise DatasetError(f"{name}: {exc}") from None
        out[sel] = np.einsum("nij,nj->ni", rot, vectors[sel]) + (trans if points else 0.0)
    return out


class TopicPoses:
    """Tool positions from a ``PoseStamped`` topic, in the base frame.

    Parameters
    ----------
    samples : Samples
    base : str
    frame : str or None
        Overrides the messages' frame ids.
    tip_offset : array_like, shape (3,)
        The tip in the pose's frame, metres.
    buffer : TransformBuffer
    """

    def __init__(
        self, samples: Samples, base: str, frame: str | None, tip_offset, buffer: TransformBuffer
    ) -> None:
        self.samples, self.base, self.frame, self.buffer = samples, base, frame, buffer
        self.offset = np.asarray(tip_offset, dtype=float)
        self.name, self.limit = samples.name, samples.limit

    def window(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (N,) and base-frame tip positions (N, 3) the window needs."""
        s = self.samples
        idx = streams.window(s.stamps, start, stop, s.limit)
        tips = s.values[idx] + np.einsum(
            "nij,j->ni", quaternion_matrix(s.rotations[idx]), self.offset
        )
        frames = np.full(idx.size, self.frame, dtype=object) if self.frame else s.frames[idx]
        return s.stamps[idx], _into_base(
            self.buffer, self.base, frames, s.stamps[idx], tips, s.name, points=True
        )


class TfPoses:
    """Tool positions as the origin (plus a tip offset) of a tf frame, in the base frame.

    Sampled at the stamps of the dynamic transforms between the two frames, so that no position
    is interpolated twice.
    """

    def __init__(
        self, buffer: TransformBuffer, base: str, frame: str, tip_offset, topic: str
    ) -> None:
        self.buffer, self.base, self.frame = buffer, base, frame
        self.offset = np.asarray(tip_offset, dtype=float)
        self.name = f"{topic} frame '{frame}'"
        self.stamps = buffer.dynamic_stamps(base, frame)
        if self.stamps.size == 0:
            raise DatasetError(
                f"pose.tf_frame '{frame}' is joined to '{base}' by static transforms only; the "
                "tool cannot move"
            )
        self.limit = buffer.dynamic_limit(base, frame)

    def window(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (N,) and base-frame tip positions (N, 3) the window needs."""
        stamps = self.stamps[streams.window(self.stamps, start, stop, self.limit)]
        rot, trans = self.buffer.lookup(self.base, self.frame, stamps)
        return stamps, np.einsum("nij,j->ni", rot, self.offset) + trans


class BaseForces:
    """Wrist forces on the tool, rotated into the base frame at each sample's stamp.

    Parameters
    ----------
    samples : Samples
    base : str
    frame : str or None
        The sensor frame; overrides the messages' frame ids.
    sign : float
        +1 or -1 (see :class:`dkmp.data.importers.topicmap.WrenchSpec`).
    buffer : TransformBuffer
    """

    def __init__(
        self, samples: Samples, base: str, frame: str | None, sign: float, buffer: TransformBuffer
    ) -> None:
        self.samples, self.base, self.frame, self.buffer = samples, base, frame, buffer
        self.sign = sign
        self.name, self.limit = samples.name, samples.limit

    def window(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (N,) and base-frame forces (N, 3), newtons, the window needs."""
        s = self.samples
        idx = streams.window(s.stamps, start, stop, s.limit)
        frames = np.full(idx.size, self.frame, dtype=object) if self.frame else s.frames[idx]
        forces = self.sign * s.values[idx]
        return s.stamps[idx], _into_base(
            self.buffer, self.base, frames, s.stamps[idx], forces, s.name, points=False
        )


@dataclass(frozen=True, eq=False)
class Motion:
    """A demonstration's resampled motion.

    Attributes
    ----------
    ticks : ndarray of int64, shape (T,)
        Bag time of each sample, ns.
    positions : ndarray, shape (T, 3)
        Tool-tip positions in the base frame, metres.
    forces : ndarray, shape (T, 3)
        Force on the tool in the base frame, newtons.
    """

    ticks: np.ndarray
    positions: np.ndarray
    forces: np.ndarray


def resample_motion(
    poses: TopicPoses | TfPoses,
    forces: BaseForces,
    start: int,
    stop: int,
    rate: float,
    clock: BagClock,
    what: str,
) -> Motion | str:
    """Poses and forces of the window ``[start, stop]`` (ns) on a common clock at ``rate`` Hz.

    Returns
    -------
    Motion, or str
        The reason the demonstration is empty (to be skipped), when fewer than two ticks are
        covered by both streams.

    Raises
    ------
    DatasetError
        A clock jump forwards (a gap) in either stream inside the window, or a missing
        transform.
    """
    parts = []
    for source in (poses, forces):
        stamps, values = source.window(start, stop)
        streams.check_gaps(stamps, source.limit, source.name, what, clock)
        if stamps.size == 0:
            return f"no {source.name} messages in it"
        parts.append((source, stamps, values))
    lo = max([start] + [int(s[0]) for _, s, _ in parts])
    hi = min([stop] + [int(s[-1]) for _, s, _ in parts])
    grid = streams.ticks(lo, hi, rate)
    if grid.size < 2:
        return (
            f"fewer than 2 samples at {rate:g} Hz ({max(hi - lo, 0) / NS:.3f} s covered by both "
            f"pose and force in a window of {(stop - start) / NS:.3f} s)"
        )
    slack = max(source.limit for source, _, _ in parts)
    if lo - start > slack or stop - hi > slack:
        log.warning(
            "%s runs from %s to %s, but pose and force data cover only %s to %s; cut to that",
            what,
            clock.at(start),
            clock.at(stop),
            clock.at(lo),
            clock.at(hi),
        )
    (_, ps, pv), (_, fs, fv) = parts
    return Motion(grid, streams.interpolate(ps, pv, grid), streams.interpolate(fs, fv, grid))
