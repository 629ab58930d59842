"""The five landmarks as the surgeon picks them: a guided sequence with re-picking, undo and
reset, and the time it took (the paper's 44 s on the phantom, 64 s ex vivo).

:class:`LandmarkSet` knows nothing of browsers or clouds: it is told where each click landed
and keeps the landmarks, which one the next click sets, an undo history and the click times.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.landmarks import LANDMARK_NAMES

#: Each landmark in plain words (the page's title for it) and a one-line hint where to click.
LANDMARK_TITLES: dict[str, str] = {
    "start": "Lowest point of the liver bed",
    "left": "Left end of the dissection line",
    "right": "Right end of the dissection line",
    "next": "Next dissection point",
    "grasp": "Grasping point",
}
LANDMARK_HINTS: dict[str, str] = {
    "start": "the deepest point of the liver bed, at the gallbladder's neck where dissection began",
    "left": "where the line still attaching the gallbladder meets its edge, on the left",
    "right": "where the line still attaching the gallbladder meets its edge, on the right",
    "next": "the tip of the dissecting instrument, where you will cut next",
    "grasp": "the centre of the grasper's tip, where it holds the gallbladder",
}
#: The markers' labels in the 3-D view (short: five of them share the view with the arrows).
LANDMARK_LABELS: dict[str, str] = {
    "start": "1 lowest point",
    "left": "2 left end",
    "right": "3 right end",
    "next": "4 next point",
    "grasp": "5 grasp",
}
#: Marker colours (RGB 0..255), one per landmark.
LANDMARK_COLORS: dict[str, tuple[int, int, int]] = {
    "start": (255, 200, 0),
    "left": (30, 120, 255),
    "right": (220, 40, 220),
    "next": (255, 60, 40),
    "grasp": (0, 200, 200),
}


def _check_name(name: str) -> str:
    if name not in LANDMARK_NAMES:
        raise InputError(f"landmark: expected one of {', '.join(LANDMARK_NAMES)}, got {name!r}")
    return name


def _check_point(name: str, point: object) -> np.ndarray:
    try:
        p = np.array(point, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected three coordinates in metres, got {point!r}") from None
    if p.shape != (3,) or not np.isfinite(p).all():
        raise InputError(f"{name}: expected three finite coordinates in metres, got {point!r}")
    return p


@dataclass(frozen=True)
class _Change:
    """One undoable change: landmark ``name`` was ``before`` (None: unset), the next click was
    to set ``active_before``."""

    name: str
    before: np.ndarray | None
    active_before: str | None


class LandmarkSet:
    """The landmarks of one retraction while they are picked.

    The sequence is guided: the next click sets :attr:`active`, which starts at ``start`` and
    moves on to the next unset landmark in the order of
    :data:`dkmp.landmarks.LANDMARK_NAMES`.  :meth:`select` makes any landmark the active one
    again (to re-pick it); :meth:`move` puts one somewhere else directly (a dragged marker);
    :meth:`undo` takes back the last change; :meth:`reset` clears everything.

    Parameters
    ----------
    clock : callable, optional
        Seconds (monotonic); the click times are read from it.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self.reset()

    # -- what is set ---------------------------------------------------------------------------

    def reset(self) -> None:
        """Clear every landmark, the history and the times."""
        self._points: dict[str, np.ndarray | None] = dict.fromkeys(LANDMARK_NAMES)
        self._history: list[_Change] = []
        self.active: str | None = LANDMARK_NAMES[0]
        self.first_click: float | None = None
        self.last_click: float | None = None
        self.clicks = 0

    def get(self, name: str) -> np.ndarray | None:
        """Landmark ``name`` (3,), or None while unset."""
        p = self._points[_check_name(name)]
        return None if p is None else p.copy()

    @property
    def missing(self) -> list[str]:
        """The unset landmarks, in order."""
        return [n for n in LANDMARK_NAMES if self._points[n] is None]

    @property
    def complete(self) -> bool:
        return not self.missing

    def as_array(self) -> np.ndarray:
        """The five landmarks, shape (5, 3), order of ``LANDMARK_NAMES``.

        Raises
        ------
        InputError
            Some are still unset (named).
        """
        if not self.complete:
            raise InputError(f"landmarks: not set yet: {', '.join(self.missing)}")
        return np.stack([self._points[n] for n in LANDMARK_NAMES])

    @property
    def picking_seconds(self) -> float | None:
        """Seconds from the first to the latest landmark click (None before a click)."""
        if self.first_click is None or self.last_click is None:
            return None
        return self.last_click - self.first_click

    @property
    def can_undo(self) -> bool:
        return bool(self._history)

    # -- changes -------------------------------------------------------------------------------

    def _next_unset(self, after: str | None = None) -> str | None:
        missing = self.missing
        if not missing:
            return None
        if after is not None:
            later = [n for n in missing if LANDMARK_NAMES.index(n) > LANDMARK_NAMES.index(after)]
            if later:
                return later[0]
        return missing[0]

    def _touch(self) -> None:
        now = float(self._clock())
        if self.first_click is None:
            self.first_click = now
        self.last_click = now
        self.clicks += 1

    def place(self, point: object) -> str:
        """Set the active landmark to ``point`` (3,) and move on; returns its name.

        Raises
        ------
        InputError
            Every landmark is set and none is selected for re-picking, or the point is not
            three finite numbers.
        """
        if self.active is None:
            raise InputError(
                "landmarks: all five are set; choose the one to pick again, or undo or reset"
            )
        name = self.active
        return self._set(name, _check_point(name, point))

    def move(self, name: str, point: object) -> str:
        """Put landmark ``name`` at ``point`` (3,) directly (a dragged marker)."""
        _check_name(name)
        return self._set(name, _check_point(name, point))

    def _set(self, name: str, point: np.ndarray) -> str:
        previous = self._points[name]
        self._history.append(_Change(name, previous, self.active))
        self._points[name] = point
        self._touch()
        if self.active == name or self.active is None or self._points[self.active] is not None:
            self.active = self._next_unset(after=name)
        return name

    def select(self, name: str) -> None:
        """Make ``name`` the landmark the next click sets (to re-pick it)."""
        self.active = _check_name(name)

    def undo(self) -> str | None:
        """Take back the last change; returns the landmark it concerned (None: nothing to
        undo).  That landmark becomes the active one."""
        if not self._history:
            return None
        change = self._history.pop()
        self._points[change.name] = change.before
        self.active = change.name if change.before is None else change.active_before
        if self.active is None:
            self.active = self._next_unset()
        return change.name

    def to_dict(self) -> dict[str, Any]:
        """The landmarks set so far (lists, metres), the clicks and the time."""
        return {
            "landmarks": {n: (None if p is None else p.tolist()) for n, p in self._points.items()},
            "clicks": self.clicks,
            "picking_seconds": self.picking_seconds,
        }
