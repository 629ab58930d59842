"""Stamps of one topic: order and clock-jump checks, gaps, and resampling onto a common clock.

Stamps are integer nanoseconds (as ROS keeps them) so that a demonstration's clock can be laid
exactly; values are interpolated in float seconds relative to the first tick, which keeps full
float64 precision over hours of bag time.

Checks, per topic, in the order the bag delivered the messages:

* **clock jump backwards**: a stamp earlier than every stamp before it by more than
  ``Checks.jump`` (a restarted clock, a replayed log);
* **unsorted stamps**: a stamp earlier than (or equal to) one before it, by less than that
  (out-of-order delivery); reordered with ``Checks.sort``, else an error;
* **clock jump forwards**: inside a demonstration, two neighbouring samples further apart than
  :func:`gap_limit` (a frozen clock or a dead publisher: interpolating across would invent data).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from dkmp.data.importers.topicmap import Checks
from dkmp.errors import DatasetError

log = logging.getLogger(__name__)

NS = 1_000_000_000  # nanoseconds per second


@dataclass(frozen=True)
class BagClock:
    """Says where a stamp lies, in seconds since the bag's first message (``origin_ns``)."""

    origin_ns: int

    def seconds(self, ns: int | np.integer) -> float:
        return (int(ns) - self.origin_ns) / NS

    def at(self, ns: int | np.integer) -> str:
        return f"{self.seconds(ns):.3f} s"


def order_stamps(stamps: np.ndarray, name: str, checks: Checks, clock: BagClock) -> np.ndarray:
    """Check the order of one topic's stamps and return the order to use them in.

    Parameters
    ----------
    stamps : ndarray of int64, shape (N,)
        Nanoseconds, in the order the bag delivered the messages.
    name : str
        The topic (and frame), for messages.
    checks : Checks
    clock : BagClock

    Returns
    -------
    ndarray of int, shape (M,), M <= N
        Indices into ``stamps`` giving strictly increasing stamps (``arange(N)`` when they were
        already; with ``checks.sort``, sorted, later repeats of a stamp dropped).

    Raises
    ------
    DatasetError
        A zero stamp (never set), a clock jump backwards, or unsorted stamps without
        ``checks.sort``; the message names the topic, the message index and its stamp.
    """
    n = stamps.shape[0]
    zero = np.flatnonzero(stamps == 0)
    if zero.size:
        raise DatasetError(
            f"{name}: message {zero[0]} has a zero header stamp (never set); use "
            'stamps = "bag" in the topic map to take the bag\'s receive times'
        )
    if n < 2:
        return np.arange(n)
    # Compare each stamp with the latest one before it, so that a slow drift out of order is
    # caught as well as a single step back.
    latest = np.maximum.accumulate(stamps)[:-1]
    back = latest - stamps[1:]  # > 0: earlier than something already seen
    jump = np.flatnonzero(back > checks.jump * NS)
    if jump.size:
        i = int(jump[0]) + 1
        raise DatasetError(
            f"{name}: clock jump: the stamp of message {i} ({clock.at(stamps[i])}) is "
            f"{back[i - 1] / NS:.3f} s before an earlier message's (more than checks.jump = "
            f"{checks.jump} s)"
        )
    unsorted = np.flatnonzero(back >= 0)
    if not unsorted.size:
        return np.arange(n)
    i = int(unsorted[0]) + 1
    if not checks.sort:
        raise DatasetError(
            f"{name}: unsorted stamps: message {i} ({clock.at(stamps[i])}) is stamped "
            f"{'at' if back[i - 1] == 0 else 'before'} an earlier message "
            f"({unsorted.size} out of order in all); set checks.sort = true to reorder them"
        )
    order = np.argsort(stamps, kind="stable")
    keep = np.concatenate([[True], np.diff(stamps[order]) > 0])
    log.warning(
        "%s: %d message(s) out of order (first: message %d at %s) put in order, %d repeated "
        "stamps dropped",
        name,
        unsorted.size,
        i,
        clock.at(stamps[i]),
        int((~keep).sum()),
    )
    return order[keep]


def gap_limit(stamps: np.ndarray, checks: Checks) -> int:
    """Longest allowed gap between neighbouring samples (ns): ``checks.gap_periods`` median
    periods of the topic, and at least ``checks.min_gap`` seconds.

    Parameters
    ----------
    stamps : ndarray of int64, shape (N,)
        Strictly increasing.
    """
    floor = int(checks.min_gap * NS)
    if stamps.shape[0] < 2:
        return floor
    return max(floor, int(checks.gap_periods * float(np.median(np.diff(stamps)))))


def window(stamps: np.ndarray, start: int, stop: int, margin: int) -> np.ndarray:
    """Indices of the samples a window ``[start, stop]`` needs (all ns).

    The samples inside it, and the neighbour on either side when it lies within ``margin`` of
    the window: the ticks near the window's ends are interpolated between those.
    """
    n = stamps.shape[0]
    lo = int(np.searchsorted(stamps, start, side="left"))
    hi = int(np.searchsorted(stamps, stop, side="right"))
    if lo > 0 and stamps[lo - 1] >= start - margin:
        lo -= 1
    if hi < n and stamps[hi] <= stop + margin:
        hi += 1
    return np.arange(lo, hi)


def check_gaps(stamps: np.ndarray, limit: int, name: str, what: str, clock: BagClock) -> None:
    """Raise if two neighbouring ``stamps`` (ns, increasing) are more than ``limit`` apart.

    ``what`` says where (e.g. ``"demonstration 3"``) for the message.
    """
    if stamps.shape[0] < 2:
        return
    gaps = np.diff(stamps)
    big = np.flatnonzero(gaps > limit)
    if big.size:
        i = int(big[0])
        raise DatasetError(
            f"{name}: clock jump forwards in {what}: no message between {clock.at(stamps[i])} "
            f"and {clock.at(stamps[i + 1])} ({gaps[i] / NS:.3f} s; at most {limit / NS:.3f} s "
            "allowed, see checks.gap_periods and checks.min_gap)"
        )


def ticks(start: int, stop: int, rate: float) -> np.ndarray:
    """The common clock of a demonstration (ns, int64).

    ``start + k / rate`` for k = 0, 1, ..., and then ``stop`` itself: the end of a retraction
    is its endpoint, so it is kept exactly. When less than a tenth of a period is left after the
    last whole period, the last tick moves to ``stop`` instead of adding one, so the last step
    lies between 0.1 and 1.1 periods. A window shorter than one period gives a single tick (an
    empty demonstration).
    """
    if stop < start:
        return np.zeros(0, dtype=np.int64)
    period = NS / rate
    n = int(np.floor((stop - start) / period + 1e-9)) + 1
    grid = start + np.round(np.arange(n) * period).astype(np.int64)
    if n < 2:
        return grid
    rest = stop - int(grid[-1])
    if rest > period / 10:
        grid = np.append(grid, np.int64(stop))
    elif rest > 0:
        grid[-1] = stop
    return grid


def interpolate(stamps: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Linear interpolation of samples onto other times.

    Parameters
    ----------
    stamps : ndarray of int64, shape (N,)
        Strictly increasing nanoseconds, N >= 1.
    values : ndarray, shape (N, D)
    at : ndarray of int64, shape (M,)
        Times within ``[stamps[0], stamps[-1]]``.

    Returns
    -------
    ndarray of float64, shape (M, D)
    """
    origin = at[0] if at.shape[0] else 0
    x = (stamps - origin) / NS
    xi = (at - origin) / NS
    return np.stack([np.interp(xi, x, values[:, d]) for d in range(values.shape[1])], axis=1)
