"""What a landmark proposal is and what a proposer takes: the types every proposer and every
user of a proposal share.

* :class:`Proposal`, five :class:`LandmarkProposal` in the order of
  :data:`dkmp.landmarks.LANDMARK_NAMES`: per landmark a position, a confidence in [0, 1], a
  reason in words and how it was made (:data:`SOURCES`); a landmark below the proposal's
  threshold (:data:`DEFAULT_CONFIDENCE_THRESHOLD`) is the surgeon's to click
  (:meth:`Proposal.low_confidence`);
* the interfaces a proposer plugs into: :class:`LandmarkProposer` (the whole proposer),
  :class:`PointSegmenter` (labels for an unlabelled cloud), :class:`SegmentationIds` (which
  label is which structure), :class:`Camera` (or only its optical centre, :class:`Viewpoint`);
* :func:`check_cloud`, the cloud every proposer takes.

Everything here is numpy; nothing imports MuJoCo. Lengths are metres.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, Protocol, runtime_checkable

import numpy as np

from dkmp._validate import check_int, check_real
from dkmp.errors import InputError
from dkmp.landmarks import LANDMARK_NAMES, Landmarks
from dkmp.perception.objects import OBJECT_IDS

#: Landmarks with a confidence below this are left for the surgeon to click.
DEFAULT_CONFIDENCE_THRESHOLD = 0.5

#: How a proposal was made, per landmark (:attr:`LandmarkProposal.source`).
SOURCES: tuple[str, ...] = (
    "tip",  # the tool tip's visible cap
    "shaft",  # extrapolated from the tool's shaft (tip hidden)
    "line",  # the end of the points on the dissection line
    "mirrored",  # the hidden end of the line mirrored from the other one
    "neck",  # the caudal end of the gallbladder lying in its bed
    "folded-flap",  # the caudal end of a displaced gallbladder flap (a guess)
    "known",  # confirmed earlier in the same surgery
    "none",  # nothing to go on
)


# -- what a proposal is -----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LandmarkProposal:
    """One proposed landmark.

    Attributes
    ----------
    name : str
        One of :data:`dkmp.landmarks.LANDMARK_NAMES`.
    position : ndarray, shape (3,), or None
        Proposed position (m, scene frame); ``None`` when nothing supports a guess.
    confidence : float
        In [0, 1]; below the proposal's threshold the surgeon is asked to click.
    reason : str
        What the proposal rests on, or why it is uncertain, in words.
    source : str
        How it was made, one of :data:`SOURCES`.
    n_points : int
        Cloud points it was estimated from.
    """

    name: str
    position: np.ndarray | None
    confidence: float
    reason: str
    source: str
    n_points: int = 0

    def __post_init__(self) -> None:
        if self.name not in LANDMARK_NAMES:
            raise InputError(
                f"name: expected one of {', '.join(LANDMARK_NAMES)}, got {self.name!r}"
            )
        check_real(f"{self.name}: confidence", self.confidence, 0.0, 1.0)
        if self.source not in SOURCES:
            raise InputError(f"{self.name}: source must be one of {SOURCES}, got {self.source!r}")
        if self.position is not None:
            pos = np.array(self.position, dtype=float)
            if pos.shape != (3,) or not np.isfinite(pos).all():
                raise InputError(
                    f"{self.name}: position must be three finite numbers, got {self.position!r}"
                )
            pos.setflags(write=False)
            object.__setattr__(self, "position", pos)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: position as a list (or null), the rest as they are."""
        return {
            "position": None if self.position is None else [float(v) for v in self.position],
            "confidence": round(float(self.confidence), 4),
            "reason": self.reason,
            "source": self.source,
            "n_points": int(self.n_points),
        }


@dataclass(frozen=True, eq=False)
class Proposal:
    """The five proposed landmarks of one scene.

    Attributes
    ----------
    landmarks : tuple of 5 LandmarkProposal
        In the order of :data:`dkmp.landmarks.LANDMARK_NAMES`.
    threshold : float
        Confidence below which a landmark is left to the surgeon.
    labels_from : str
        Where the point labels came from (``"point labels"``, ``"segmentation image"``,
        ``"segmenter"``, ``"none"``).
    proposer : str
        Which proposer made it.
    """

    landmarks: tuple[LandmarkProposal, ...]
    threshold: float = DEFAULT_CONFIDENCE_THRESHOLD
    labels_from: str = "none"
    proposer: str = "geometric"

    def __post_init__(self) -> None:
        names = tuple(p.name for p in self.landmarks)
        if names != LANDMARK_NAMES:
            raise InputError(
                f"proposal: expected the landmarks {', '.join(LANDMARK_NAMES)} in that order, "
                f"got {', '.join(names) or 'none'}"
            )
        check_real("threshold", self.threshold, 0.0, 1.0)

    def __getitem__(self, name: str) -> LandmarkProposal:
        if name not in LANDMARK_NAMES:
            raise KeyError(name)
        return self.landmarks[LANDMARK_NAMES.index(name)]

    @property
    def positions(self) -> np.ndarray:
        """Proposed positions, shape (5, 3); a row of NaN where nothing was proposed."""
        out = np.full((len(LANDMARK_NAMES), 3), np.nan)
        for k, p in enumerate(self.landmarks):
            if p.position is not None:
                out[k] = p.position
        return out

    @property
    def confidences(self) -> np.ndarray:
        """Confidence per landmark, shape (5,)."""
        return np.array([p.confidence for p in self.landmarks])

    def low_confidence(self) -> list[str]:
        """Names of the landmarks the surgeon should click (confidence below the threshold,
        or no position), in order; :func:`~dkmp.perception.proposal.decision.decide` applies
        the rule to a whole set."""
        return [
            p.name for p in self.landmarks if p.position is None or p.confidence < self.threshold
        ]

    def with_positions(self, corrections: Mapping[str, Sequence[float]]) -> np.ndarray:
        """The proposed positions with the surgeon's corrections put in, shape (5, 3).

        Parameters
        ----------
        corrections : mapping of str to 3 floats
            Landmarks the surgeon clicked (or moved), by name.

        Raises
        ------
        InputError
            An unknown name, a correction that is not three finite numbers, or a landmark with
            neither a proposed position nor a correction.
        """
        out = self.positions
        for name, value in corrections.items():
            if name not in LANDMARK_NAMES:
                raise InputError(
                    f"corrections: unknown landmark {name!r}; expected {', '.join(LANDMARK_NAMES)}"
                )
            row = np.asarray(value, dtype=float)
            if row.shape != (3,) or not np.isfinite(row).all():
                raise InputError(f"corrections: '{name}' must be three finite numbers")
            out[LANDMARK_NAMES.index(name)] = row
        missing = [
            n for n, row in zip(LANDMARK_NAMES, out, strict=True) if not np.isfinite(row).all()
        ]
        if missing:
            raise InputError(
                f"proposal: no position for {', '.join(missing)}; the surgeon has to click it"
            )
        return out

    def as_landmarks(self) -> Landmarks:
        """The proposal as validated :class:`~dkmp.landmarks.Landmarks` (whatever the
        confidences; :func:`~dkmp.perception.proposal.decision.decide` says whether to use it).

        Raises
        ------
        InputError
            A landmark has no position, or the five fail :func:`dkmp.landmarks.validate_landmarks`.
        """
        return Landmarks.from_array(self.with_positions({}))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (landmark name → :meth:`LandmarkProposal.to_dict`)."""
        return {
            "proposer": self.proposer,
            "labels_from": self.labels_from,
            "threshold": self.threshold,
            "low_confidence": self.low_confidence(),
            "landmarks": {p.name: p.to_dict() for p in self.landmarks},
        }

    def table(self) -> str:
        """The proposal as a few lines of text for a terminal (millimetres)."""
        lines = [
            f"proposed landmarks ({self.proposer}, labels from {self.labels_from}; confidence "
            f"threshold {self.threshold:.2f}):"
        ]
        for p in self.landmarks:
            if p.position is None:
                where = "          (none)          "
            else:
                x, y, z = p.position * 1000.0
                where = f"[{x:7.1f} {y:7.1f} {z:7.1f}] mm"
            flag = "  CLICK" if p.name in self.low_confidence() else ""
            lines.append(f"  {p.name:<6} {where}  conf {p.confidence:4.2f}{flag}  {p.reason}")
        return "\n".join(lines)


# -- interfaces -------------------------------------------------------------------------------


@runtime_checkable
class Camera(Protocol):
    """What the proposer needs of a camera (:class:`dkmp.sim.camera.CameraConfig` has it).

    Attributes
    ----------
    position : sequence of 3 float
        Optical centre in the scene frame (m): lines of sight start here.
    width, height : int
        Size in pixels of the image :meth:`project` returns pixel coordinates in.
    """

    position: Sequence[float]
    width: int
    height: int

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (column, row) of shape (..., 2) and depth of shape (...) of points (..., 3)."""
        ...


@runtime_checkable
class PointSegmenter(Protocol):
    """Labels the points of a cloud with :class:`SegmentationIds` ids (a learned segmenter
    plugs in here)."""

    def segment(self, cloud: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Labels of shape (P,) (int) and their probability of shape (P,) in [0, 1] for a
        cloud of shape (P, 6)."""
        ...


@runtime_checkable
class LandmarkProposer(Protocol):
    """Proposes the five landmarks of one scene (see :mod:`dkmp.perception.proposal`)."""

    def propose(
        self,
        cloud: np.ndarray,
        segmentation_labels: np.ndarray | None = None,
        camera: Camera | Viewpoint | None = None,
    ) -> Proposal:
        """Parameters: the cloud (P, 6) (x, y, z in m; r, g, b in 0..1), labels per point (P,)
        or a segmentation image (h, w) with the (full) camera that took it, and the camera --
        a :class:`Camera`, a :class:`Viewpoint` (its position only, as a ``--cloud`` .npz
        gives it) or None (lines of sight straight down)."""
        ...


@dataclass(frozen=True)
class SegmentationIds:
    """Label ids of the structures the proposer looks for (default: the simulator's
    :data:`dkmp.perception.objects.OBJECT_IDS`). A lab's segmenter with other ids passes its own."""

    liver: int = OBJECT_IDS["liver"]
    gallbladder: int = OBJECT_IDS["gallbladder"]
    dissection_line: int = OBJECT_IDS["dissection_line"]
    grasper: int = OBJECT_IDS["grasper"]
    grasper_tip: int = OBJECT_IDS["grasper_tip"]
    instrument: int = OBJECT_IDS["instrument"]
    instrument_tip: int = OBJECT_IDS["instrument_tip"]

    def __post_init__(self) -> None:
        values = [getattr(self, f.name) for f in fields(self)]
        for f, v in zip(fields(self), values, strict=True):
            check_int(f"segmentation id {f.name}", v, 0, 2**31 - 1)
        if len(set(values)) != len(values):
            raise InputError(f"segmentation ids must differ from each other, got {asdict(self)}")

    def tools(self) -> tuple[int, ...]:
        """Ids of everything that can stand in front of tissue (the tools)."""
        return (self.grasper, self.grasper_tip, self.instrument, self.instrument_tip)


# -- inputs -----------------------------------------------------------------------------------


def check_cloud(cloud: object, what: str = "cloud") -> np.ndarray:
    """``cloud`` as a float64 array of shape (P, 6) (x, y, z in m; r, g, b in 0..1).

    Raises
    ------
    InputError
        Not numbers, not (P, 6) with P >= 1, or NaN/inf in it (named ``what``).
    """
    try:
        arr = np.asarray(cloud, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected numbers of shape (P, 6): {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 6 or arr.shape[0] < 1:
        raise InputError(
            f"{what}: expected shape (P, 6) (x, y, z in metres, r, g, b in 0..1), got {arr.shape}"
        )
    if not np.isfinite(arr).all():
        row = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise InputError(f"{what}: point {row} is not finite ({arr[row].tolist()})")
    return arr


@dataclass(frozen=True)
class Viewpoint:
    """A camera known only by its optical centre: enough for the lines of sight when the labels
    come per point (a segmentation image needs a full :class:`Camera`).

    Attributes
    ----------
    position : tuple of 3 float
        Optical centre in the scene frame (m).
    """

    position: tuple[float, float, float]

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=float)
        if pos.shape != (3,) or not np.isfinite(pos).all():
            raise InputError(f"camera position: expected 3 finite numbers, got {self.position!r}")
        object.__setattr__(self, "position", tuple(float(v) for v in pos))
