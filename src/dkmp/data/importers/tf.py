"""A small transform buffer for ``/tf`` and ``/tf_static``, in the manner of tf2.

Every frame has at most one parent; an edge child → parent is either static (one transform) or
dynamic (stamped transforms, interpolated: position linearly, rotation by slerp). A lookup
chains the edges from the source frame up to the first frame it shares with the target, and
back down to the target, for many times at once.

Quaternions are ROS's ``(x, y, z, w)``. A transform ``T_parent_child`` maps a point given in the
child frame into the parent frame: ``p_parent = R @ p_child + t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp.data.importers.streams import NS, BagClock
from dkmp.errors import DatasetError
from dkmp.frames import quaternion_matrix


def normalize_quaternions(q: np.ndarray, name: str) -> np.ndarray:
    """``q`` (N, 4) scaled to unit norm; raises naming ``name`` for a zero or non-finite one."""
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~np.isfinite(norm) | (norm < 1e-9))
    if bad.size:
        raise DatasetError(f"{name}: message {bad[0]} has an invalid quaternion {q[bad[0]]}")
    return q / norm[:, None]


def slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions.

    Parameters
    ----------
    q0, q1 : ndarray, shape (N, 4)
    w : ndarray, shape (N,)
        0 gives ``q0``, 1 gives ``q1``.

    Returns
    -------
    ndarray, shape (N, 4), unit norm
    """
    dot = np.einsum("nk,nk->n", q0, q1)
    # q and -q are one rotation: go the short way round.
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    angle = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(angle)
    near = sin < 1e-9  # (almost) the same rotation: a normalised lerp is exact enough
    safe = np.where(near, 1.0, sin)
    a = np.where(near, 1 - w, np.sin((1 - w) * angle) / safe)
    b = np.where(near, w, np.sin(w * angle) / safe)
    q = a[:, None] * q0 + b[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass(frozen=True, eq=False)
class _Edge:
    """child → parent. ``stamps`` is None for a static edge (then one row of each array)."""

    parent: str
    topic: str
    stamps: np.ndarray | None  # (N,) int64 ns, strictly increasing
    translations: np.ndarray  # (N, 3) metres
    rotations: np.ndarray  # (N, 4) unit quaternions
    max_gap: int  # ns; a lookup inside a longer gap is refused


class TransformBuffer:
    """Static and time-interpolated transforms, and chained lookups between frames.

    Parameters
    ----------
    clock : BagClock
        For times in error messages.
    tolerance : float
        Seconds a dynamic transform is held before its first and after its last stamp; beyond
        that a lookup is an extrapolation and fails.
    """

    def __init__(self, clock: BagClock, tolerance: float = 0.05) -> None:
        self.clock = clock
        self.tolerance = int(round(tolerance * NS))
        self._edges: dict[str, _Edge] = {}

    # -- building ---------------------------------------------------------------------------

    def add_static(
        self, parent: str, child: str, translation: np.ndarray, rotation: np.ndarray, topic: str
    ) -> None:
        """Add (or replace, as a re-published ``/tf_static`` does) the static edge child → parent.

        ``translation`` (3,) metres, ``rotation`` (4,) quaternion ``(x, y, z, w)``.
        """
        q = normalize_quaternions(np.asarray(rotation, float).reshape(1, 4), f"{topic} '{child}'")
        self._add(child, _Edge(parent, topic, None, np.reshape(translation, (1, 3)), q, 0))

    def add_dynamic(
        self,
        parent: str,
        child: str,
        stamps: np.ndarray,
        translations: np.ndarray,
        rotations: np.ndarray,
        topic: str,
        max_gap: int,
    ) -> None:
        """Add the dynamic edge child → parent.

        Parameters
        ----------
        stamps : ndarray of int64, shape (N,)
            Strictly increasing nanoseconds (checked by the caller).
        translations : ndarray, shape (N, 3)
        rotations : ndarray, shape (N, 4)
        topic : str
        max_gap : int
            Nanoseconds; see :func:`dkmp.data.importers.streams.gap_limit`.
        """
        q = normalize_quaternions(np.asarray(rotations, float), f"{topic} frame '{child}'")
        edge = _Edge(parent, topic, np.asarray(stamps), np.asarray(translations, float), q, max_gap)
        self._add(child, edge)

    def add_moving_frame(
        self,
        parent: str,
        child: str,
        stamps: np.ndarray,
        translations: np.ndarray,
        rotations: np.ndarray,
        topic: str,
        max_gap: int,
    ) -> None:
        """Add the poses of ``child`` in ``parent`` from a pose topic as a dynamic edge.

        Unlike a ``/tf`` edge, ``child`` may already have a parent through ``/tf_static``
        (``panda_link8 → panda_EE`` when the pose topic is the EE's): the static edges from
        ``child`` up to its root are then turned round (each inverted), so that
        ``child`` hangs off ``parent`` and its static tree off ``child``.  A dynamic ``/tf``
        edge on that way cannot be turned round (its interpolation would change): an error.
        Arguments as for :meth:`add_dynamic`.
        """
        chain = self._chain(child)
        moving = [c for c in chain[:-1] if self._edges[c].stamps is not None]
        if moving:
            edge = self._edges[moving[0]]
            raise DatasetError(
                f"{topic}: frame '{child}' already moves in {edge.topic} (through "
                f"'{moving[0]}' → '{edge.parent}'); a pose topic can stand only for a frame "
                "whose way to its tf root is static"
            )
        if self._chain(parent)[-1] == chain[-1]:
            raise DatasetError(
                f"{topic}: the poses' frame '{parent}' and '{child}' are already in one tf "
                f"tree (rooted at '{chain[-1]}'): the poses would close a loop"
            )
        edges = [(c, self._edges.pop(c)) for c in chain[:-1]]
        for c, edge in edges:
            r = quaternion_matrix(edge.rotations)[0]
            inverse_t = -(r.T @ edge.translations[0])
            inverse_q = edge.rotations * np.array([-1.0, -1.0, -1.0, 1.0])  # the conjugate
            self._edges[edge.parent] = _Edge(
                c, edge.topic, None, inverse_t.reshape(1, 3), inverse_q, 0
            )
        self.add_dynamic(parent, child, stamps, translations, rotations, topic, max_gap)

    def _add(self, child: str, edge: _Edge) -> None:
        if child == edge.parent:
            raise DatasetError(f"{edge.topic}: frame '{child}' is given as its own parent")
        old = self._edges.get(child)
        replaces_static = old is not None and old.stamps is None and edge.stamps is None
        if old is not None and not (replaces_static and old.parent == edge.parent):
            if old.parent == edge.parent:
                raise DatasetError(
                    f"{edge.topic}: transform '{edge.parent}' → '{child}' is both static "
                    f"({old.topic if old.stamps is None else edge.topic}) and dynamic"
                )
            raise DatasetError(
                f"{edge.topic}: frame '{child}' has two parents, '{old.parent}' ({old.topic}) "
                f"and '{edge.parent}' ({edge.topic}); tf allows one"
            )
        self._edges[child] = edge
        self._chain(child)  # refuse a loop as soon as it is made

    # -- looking up -------------------------------------------------------------------------

    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root."""
        chain = [frame]
        while chain[-1] in self._edges:
            parent = self._edges[chain[-1]].parent
            if parent in chain:
                raise DatasetError(f"tf: frames {' → '.join(chain + [parent])} form a loop")
            chain.append(parent)
        return chain

    def _path(self, target: str, source: str) -> tuple[list[str], list[str]]:
        """Frames from ``source`` up to the common ancestor, and from ``target`` up to it."""
        up = self._chain(source)
        down = self._chain(target)
        common = next((f for f in up if f in down), None)
        if common is None:
            for frame in (source, target):
                if frame not in self._edges and not any(
                    e.parent == frame for e in self._edges.values()
                ):
                    raise DatasetError(
                        f"no transform from '{source}' to '{target}': frame '{frame}' is in "
                        "neither /tf nor /tf_static"
                    )
            raise DatasetError(
                f"no transform from '{source}' to '{target}': they are in separate tf trees "
                f"(rooted at '{up[-1]}' and '{down[-1]}')"
            )
        return up[: up.index(common)], down[: down.index(common)]

    def dynamic_stamps(self, target: str, source: str) -> np.ndarray:
        """Stamps (ns, sorted) of every dynamic edge between the two frames; empty if static."""
        up, down = self._path(target, source)
        stamps = [self._edges[f].stamps for f in up + down if self._edges[f].stamps is not None]
        if not stamps:
            return np.zeros(0, dtype=np.int64)
        return np.unique(np.concatenate(stamps))

    def dynamic_limit(self, target: str, source: str) -> int:
        """The smallest ``max_gap`` (ns) of the dynamic edges between the two frames."""
        up, down = self._path(target, source)
        gaps = [self._edges[f].max_gap for f in up + down if self._edges[f].stamps is not None]
        return min(gaps) if gaps else 0

    def _edge_at(self, child: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotation matrices (N, 3, 3) and translations (N, 3) of child → parent at ``times``."""
        edge = self._edges[child]
        n = times.shape[0]
        if edge.stamps is None:
            r = quaternion_matrix(edge.rotations)
            return np.broadcast_to(r, (n, 3, 3)), np.broadcast_to(edge.translations, (n, 3))
        s = edge.stamps
        name = f"{edge.topic}: transform '{edge.parent}' → '{child}'"
        early = np.flatnonzero(times < s[0] - self.tolerance)
        late = np.flatnonzero(times > s[-1] + self.tolerance)
        if early.size or late.size:
            t = times[early[0]] if early.size else times[late[0]]
            raise DatasetError(
                f"{name}: needed at {self.clock.at(t)}, but it is known only from "
                f"{self.clock.at(s[0])} to {self.clock.at(s[-1])} (no extrapolation beyond "
                f"tf.tolerance = {self.tolerance / NS} s)"
            )
        hi = np.clip(np.searchsorted(s, times, side="right"), 1, max(1, s.shape[0] - 1))
        lo = hi - 1
        if s.shape[0] == 1:
            hi = lo
        width = s[hi] - s[lo]
        inside = (times > s[lo]) & (times < s[hi])
        gap = np.flatnonzero(inside & (width > edge.max_gap))
        if gap.size:
            k = gap[0]
            raise DatasetError(
                f"{name}: clock jump forwards: no transform between {self.clock.at(s[lo[k]])} "
                f"and {self.clock.at(s[hi[k]])} ({width[k] / NS:.3f} s), needed at "
                f"{self.clock.at(times[k])}"
            )
        w = np.clip((times - s[lo]) / np.where(width > 0, width, 1), 0.0, 1.0)
        trans = edge.translations[lo] + w[:, None] * (edge.translations[hi] - edge.translations[lo])
        rot = slerp(edge.rotations[lo], edge.rotations[hi], w)
        return quaternion_matrix(rot), trans

    def _up(self, frames: list[str], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Transform from ``frames[0]`` to the parent of ``frames[-1]`` (identity if empty)."""
        n = times.shape[0]
        rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        trans = np.zeros((n, 3))
        for child in frames:
            r, t = self._edge_at(child, times)
            rot = r @ rot
            trans = np.einsum("nij,nj->ni", r, trans) + t
        return rot, trans

    def lookup(self, target: str, source: str, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The transform taking points in ``source`` to ``target`` at each time.

        Parameters
        ----------
        target, source : str
            Frame ids.
        times : ndarray of int64, shape (N,)
            Nanoseconds.

        Returns
        -------
        rotations : ndarray, shape (N, 3, 3)
        translations : ndarray, shape (N, 3)
            ``p_target = rotations[i] @ p_source + translations[i]``.

        Raises
        ------
        DatasetError
            An unknown frame, unconnected frames, a time outside a dynamic transform's stamps
            (beyond the tolerance), or a time inside a clock jump of one.
        """
        times = np.asarray(times, dtype=np.int64).reshape(-1)
        up, down = self._path(target, source)
        r_up, t_up = self._up(up, times)  # source → common ancestor
        r_down, t_down = self._up(down, times)  # target → common ancestor
        r_inv = np.transpose(r_down, (0, 2, 1))
        rot = r_inv @ r_up
        trans = np.einsum("nij,nj->ni", r_inv, t_up - t_down)
        return rot, trans

    def transform_points(
        self, target: str, source: str, time: int, points: np.ndarray
    ) -> np.ndarray:
        """``points`` (P, 3) given in ``source`` at ``time`` (ns), expressed in ``target``."""
        rot, trans = self.lookup(target, source, np.array([time]))
        return points @ rot[0].T + trans[0]
