"""The five landmarks as the surgeon picks them: a guided sequence with re-picking, undo and
reset, and the time it took (the paper's 44 s on the phantom, 64 s ex vivo).

:class:`LandmarkSet` knows nothing of browsers or clouds: it is told where each click landed
and keeps the landmarks, which one the next click sets, an undo history and the click times.

With a landmark proposal (:mod:`dkmp.perception.proposal`) the set can be *pre-filled*
(:meth:`LandmarkSet.prefill`): the landmarks proposed with a confidence at or above the
proposal's threshold are set (marked as proposed, with their confidence), the others are left
for the surgeon, and the guided sequence starts at the first of those.  A re-pick or a move of
a proposed landmark is a *correction* (:attr:`LandmarkSet.corrections`; undo takes it back).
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
#: The hints follow the paper's definitions (Sec. II.A): the lowest point of the liver bed is
#: where the separation began, the reference of the other four.
LANDMARK_HINTS: dict[str, str] = {
    "start": "the lowest point of the liver bed, where the separation of the gallbladder began "
    "(on the liver, below the gallbladder's detached part)",
    "left": "the left-most point of the dissection line, where the gallbladder is still "
    "attached to the liver bed",
    "right": "the right-most point of the dissection line, where the gallbladder is still "
    "attached to the liver bed",
    "next": "the tip of your dissecting instrument, on the dissection line where you will cut next",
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
#: Marker colours (RGB 0..255), one per landmark: none of them the tissue's (red liver,
#: yellow-green gallbladder) or the tools' (dark instrument, cyan grasper), and each marker
#: drawn with a dark outline (:meth:`dkmp.gui.drawing.SceneDrawer.landmarks`).
LANDMARK_COLORS: dict[str, tuple[int, int, int]] = {
    "start": (255, 255, 255),
    "left": (30, 110, 255),
    "right": (230, 40, 230),
    "next": (110, 255, 40),
    "grasp": (255, 130, 0),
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
    to set ``active_before``; ``corrected`` when it replaced a proposed landmark."""

    name: str
    before: np.ndarray | None
    active_before: str | None
    corrected: bool = False


@dataclass(frozen=True)
class Proposed:
    """A landmark as the proposal gave it (see :meth:`LandmarkSet.prefill`).

    Attributes
    ----------
    point : ndarray, shape (3,), or None
        The proposed position (None: nothing was proposed).
    confidence : float
    reason : str
        What the proposal rests on, in words.
    source : str
        How it was made (:data:`dkmp.perception.proposal.SOURCES`).
    filled : bool
        Whether it was pre-filled (confidence at or above the threshold).
    """

    point: np.ndarray | None
    confidence: float
    reason: str
    source: str
    filled: bool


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
        """Clear every landmark, the history, the times and any proposal (a new scene)."""
        self.first_click: float | None = None
        self.last_click: float | None = None
        self.ready_at: float | None = None
        self.clicks = 0
        #: Per landmark, the seconds from the surgeon's previous action (or from the moment
        #: the scene was ready) to the latest setting of it.
        self.times: dict[str, float] = {}
        self.accepted_at: float | None = None
        self.clear()

    def start_timer(self) -> None:
        """The scene is ready to pick on (cloud shown, model loaded): the selection time runs
        from now, whatever loading took before.  Without it, from the first click."""
        if self.ready_at is None:
            self.ready_at = float(self._clock())

    def clear(self) -> None:
        """Clear every landmark, the history and any proposal, but keep the clicks and the
        picking time: the surgeon's *Reset* within one scene, whose effort still counts."""
        self._points: dict[str, np.ndarray | None] = dict.fromkeys(LANDMARK_NAMES)
        self._history: list[_Change] = []
        self.active: str | None = LANDMARK_NAMES[0]
        #: The proposal per landmark (empty without one), as :meth:`prefill` received it.
        self.proposal: dict[str, Proposed] = {}
        #: Proposal threshold (None without a proposal).
        self.threshold: float | None = None
        #: Re-picks and moves of proposed landmarks (an undo takes one back).
        self.corrections = 0
        self._as_proposed: set[str] = set()  # pre-filled and not changed since
        self._carried: set[str] = set()  # carried over from the last retraction, unchanged

    # -- a proposal ------------------------------------------------------------------------------

    def prefill(self, proposal: Any, keep_effort: bool = False) -> list[str]:
        """Set the landmarks ``proposal`` is confident of, after clearing everything.

        Parameters
        ----------
        proposal : dkmp.perception.proposal.Proposal
            Or anything with ``landmarks`` (each with ``name``, ``position`` (3,) or None,
            ``confidence``, ``reason``, ``source``) and ``threshold``.
        keep_effort : bool
            Keep the clicks and the picking time so far (a reset to the proposal within one
            scene, :meth:`clear`); default: a new scene (:meth:`reset`).

        Returns
        -------
        list of str
            The names pre-filled (confidence at or above the threshold, with a position), in
            order; the guided sequence goes on at the first landmark left open.  Pre-filling is
            not a click: the picking time starts at the surgeon's first click.

        Raises
        ------
        InputError
            A proposed position that is not three finite numbers, or an unknown name.
        """
        if keep_effort:
            self.clear()
        else:
            self.reset()
        threshold = float(proposal.threshold)
        entries: dict[str, Proposed] = {}
        for item in proposal.landmarks:
            name = _check_name(item.name)
            point = None if item.position is None else _check_point(name, item.position)
            confidence = float(item.confidence)
            filled = point is not None and confidence >= threshold
            entries[name] = Proposed(
                point, confidence, str(item.reason), str(getattr(item, "source", "")), filled
            )
            if filled:
                self._points[name] = point.copy()
                self._as_proposed.add(name)
        self.proposal, self.threshold = entries, threshold
        self.active = self._next_unset()
        return [n for n in LANDMARK_NAMES if n in entries and entries[n].filled]

    def carry_over(self, points: dict[str, np.ndarray]) -> None:
        """Keep landmarks of the retraction before (a retry on the same scene): they are set
        and marked carried over; the guided sequence goes on at the first one not given.
        Like proposed ones they must be looked at: :attr:`needs_acceptance`."""
        for name, point in points.items():
            self._points[_check_name(name)] = _check_point(name, point)
            self._carried.add(name)
        self.active = self._next_unset()

    @property
    def carried(self) -> list[str]:
        """The landmarks carried over from the retraction before and not changed since."""
        return [n for n in LANDMARK_NAMES if n in self._carried]

    @property
    def needs_acceptance(self) -> bool:
        """Whether some landmark was set for the surgeon (proposed, or carried over) and not
        touched since: a plan on it is armed only after :meth:`accept`."""
        return bool(self._as_proposed or self._carried)

    def accept(self) -> None:
        """The surgeon accepts the landmarks as they are (one action, timed)."""
        now = float(self._clock())
        self.accepted_at = now
        self.last_click = now
        if self.first_click is None:
            self.first_click = now

    @property
    def proposed(self) -> list[str]:
        """The landmarks that still hold their proposed position (pre-filled, not re-picked
        or moved since)."""
        return [n for n in LANDMARK_NAMES if n in self._as_proposed]

    @property
    def prefilled(self) -> list[str]:
        """The landmarks the proposal pre-filled (whether corrected since or not)."""
        return [n for n in LANDMARK_NAMES if n in self.proposal and self.proposal[n].filled]

    @property
    def left_open(self) -> list[str]:
        """The landmarks the proposal left for the surgeon (below the threshold)."""
        return [n for n in LANDMARK_NAMES if n in self.proposal and not self.proposal[n].filled]

    @property
    def corrected(self) -> list[str]:
        """The pre-filled landmarks the surgeon has re-picked or moved (even onto the same
        point)."""
        kept = set(self.proposed)
        return [n for n in self.prefilled if n not in kept]

    def is_proposed(self, name: str) -> bool:
        """Whether landmark ``name`` holds its proposed position."""
        return _check_name(name) in self.proposed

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
        """Seconds from the moment the scene was ready (:meth:`start_timer`; else the first
        click) to the surgeon's latest landmark action, an acceptance included (None before
        any)."""
        if self.last_click is None:
            return None
        begin = self.ready_at if self.ready_at is not None else self.first_click
        return self.last_click - begin

    @property
    def can_undo(self) -> bool:
        return bool(self._history)

    @property
    def last_changed(self) -> str | None:
        """The landmark of the latest change still in the history (None: none)."""
        return self._history[-1].name if self._history else None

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

    def _touch(self, name: str) -> None:
        now = float(self._clock())
        before = self.last_click if self.last_click is not None else self.ready_at
        if self.first_click is None:
            self.first_click = now
        self.times[name] = 0.0 if before is None else now - before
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
        corrected = name in self._as_proposed
        self._history.append(_Change(name, previous, self.active, corrected))
        if corrected:
            self.corrections += 1
            self._as_proposed.discard(name)
        self._carried.discard(name)
        self._points[name] = point
        self._touch(name)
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
        if change.corrected:
            self.corrections -= 1
            self._as_proposed.add(change.name)
        self.active = change.name if change.before is None else change.active_before
        if self.active is None:
            self.active = self._next_unset()
        return change.name

    def proposal_summary(self) -> dict[str, Any] | None:
        """What the proposal did for this retraction (None without one): the landmarks
        ``prefilled``, ``left_open`` (for the surgeon), ``corrected`` and still ``proposed``,
        the ``corrections`` made, the ``threshold`` and per landmark its ``confidence``,
        ``source`` and ``reason``."""
        if not self.proposal:
            return None
        return {
            "threshold": self.threshold,
            "prefilled": self.prefilled,
            "left_open": self.left_open,
            "proposed": self.proposed,
            "corrected": self.corrected,
            "corrections": self.corrections,
            "landmarks": {
                n: {
                    "position": None if p.point is None else p.point.tolist(),
                    "confidence": round(p.confidence, 4),
                    "source": p.source,
                    "reason": p.reason,
                    "filled": p.filled,
                }
                for n, p in self.proposal.items()
            },
        }

    def to_dict(self) -> dict[str, Any]:
        """The landmarks set so far (lists, metres), the clicks and the time (and the
        proposal's summary when pre-filled)."""
        out = {
            "landmarks": {n: (None if p is None else p.tolist()) for n, p in self._points.items()},
            "clicks": self.clicks,
            "picking_seconds": self.picking_seconds,
            "seconds_per_landmark": dict(self.times),
            "carried_over": self.carried,
        }
        if self.proposal:
            out["proposal"] = self.proposal_summary()
        return out
