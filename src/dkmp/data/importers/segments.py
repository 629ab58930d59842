"""Where demonstrations start and stop: a trigger topic's presses, or explicit time ranges.

A segment is ``(start_ns, stop_ns)`` on the bag's clock. Segments are numbered 0, 1, ... in time
order; that number is the demonstration's index in the bag, the key of its labels.
"""

from __future__ import annotations

import logging

import numpy as np

from dkmp.data.importers.streams import NS, BagClock

log = logging.getLogger(__name__)


def trigger_segments(
    stamps: np.ndarray, pressed: np.ndarray, topic: str, clock: BagClock
) -> list[tuple[int, int]]:
    """Segments during which a trigger was pressed.

    A segment starts at the first message that says pressed after one that did not (or at the
    first message), and stops at the next message that says released; a press still held at
    the last message stops there (logged).

    Parameters
    ----------
    stamps : ndarray of int64, shape (N,)
        Strictly increasing nanoseconds.
    pressed : ndarray of bool, shape (N,)
    topic : str
    clock : BagClock

    Returns
    -------
    list of (start_ns, stop_ns)
    """
    if stamps.shape[0] == 0:
        return []
    state = np.concatenate([[False], pressed.astype(bool)])
    starts = np.flatnonzero(~state[:-1] & state[1:])
    stops = np.flatnonzero(state[:-1] & ~state[1:])
    segments = [(int(stamps[a]), int(stamps[b])) for a, b in zip(starts, stops)]
    if starts.size > stops.size:
        a = starts[-1]
        log.warning(
            "%s: pressed at %s and never released; the demonstration stops at the last "
            "message (%s)",
            topic,
            clock.at(stamps[a]),
            clock.at(stamps[-1]),
        )
        segments.append((int(stamps[a]), int(stamps[-1])))
    return segments


def range_segments(
    ranges: tuple[tuple[float, float], ...], clock: BagClock
) -> list[tuple[int, int]]:
    """Segments from ``(start, stop)`` pairs in seconds since the bag's first message."""
    return [(clock.origin_ns + round(a * NS), clock.origin_ns + round(b * NS)) for a, b in ranges]
