"""The five surgical landmarks and the seven interpretable feature vectors of Eq. 1.

Coordinates are metres in the world frame of the paper: x lateral (towards the *right* end of
the dissection line), y cranial (backwards), z ventral (up).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from dkmp.errors import InputError

#: Landmark names in the order used by every (..., 5, 3) array in dkmp.
LANDMARK_NAMES: tuple[str, ...] = ("start", "left", "right", "next", "grasp")
#: Row of each landmark in a (..., 5, 3) array; use these instead of bare indices.
LANDMARK_INDEX: dict[str, int] = {name: i for i, name in enumerate(LANDMARK_NAMES)}
START, LEFT, RIGHT, NEXT, GRASP = (LANDMARK_INDEX[n] for n in LANDMARK_NAMES)

#: What each landmark is, in the surgeon's words (paper, Sec. II.A).
LANDMARK_DESCRIPTIONS: dict[str, str] = {
    "start": "lowest point of the liver bed",
    "left": "left-most point of the dissection line",
    "right": "right-most point of the dissection line",
    "next": "next dissection point (tip of the surgeon's instrument)",
    "grasp": "grasping point (centre of the grasper tip)",
}

#: Eq. 1 as a (7, 5) matrix acting on the stacked landmarks: f = D @ p.  Row k is feature f_{k+1}.
_FEATURE_OPERATOR = np.array(
    [
        # start left right next grasp
        [-1, 1, 0, 0, 0],  # f1 = p_left  - p_start
        [-1, 0, 1, 0, 0],  # f2 = p_right - p_start
        [-1, 0, 0, 1, 0],  # f3 = p_next  - p_start
        [-1, 0, 0, 0, 1],  # f4 = p_grasp - p_start
        [0, 1, 0, -1, 0],  # f5 = p_left  - p_next
        [0, 0, 1, -1, 0],  # f6 = p_right - p_next
        [0, 0, 0, -1, 1],  # f7 = p_grasp - p_next
    ],
    dtype=float,
)
_FEATURE_OPERATOR.setflags(write=False)

#: Short machine names of the seven features (rows of the (7, 3) matrix).
FEATURE_NAMES: tuple[str, ...] = (
    "left_from_start",
    "right_from_start",
    "next_from_start",
    "grasp_from_start",
    "left_from_next",
    "right_from_next",
    "grasp_from_next",
)

#: What each feature tells a surgeon (paper, Sec. II.A).
FEATURE_DESCRIPTIONS: dict[str, str] = {
    "left_from_start": "f1: left end of the dissection line, seen from the lowest liver-bed point "
    "(dissection progress)",
    "right_from_start": "f2: right end of the dissection line, seen from the lowest liver-bed "
    "point (dissection progress)",
    "next_from_start": "f3: next dissection point, seen from the lowest liver-bed point "
    "(dissection progress)",
    "grasp_from_start": "f4: grasping point, seen from the lowest liver-bed point "
    "(dissection progress)",
    "left_from_next": "f5: left end of the dissection line, seen from the next dissection point "
    "(where on the line the next cut is)",
    "right_from_next": "f6: right end of the dissection line, seen from the next dissection point "
    "(where on the line the next cut is)",
    "grasp_from_next": "f7: grasping point, seen from the next dissection point "
    "(current tension at the dissection line)",
}


@dataclass(frozen=True)
class LandmarkLimits:
    """Plausibility limits used when validating landmarks.

    Parameters
    ----------
    min_dissection_line : float
        Smallest allowed distance between ``left`` and ``right`` in metres; closer ends make the
        dissection line (and so features f5, f6) degenerate.
    max_extent : float
        Largest allowed distance in metres of any landmark from the centroid of the other four;
        a landmark farther away lies outside any surgical workspace (usually a mis-click).
    """

    min_dissection_line: float = 0.005
    max_extent: float = 0.30

    def __post_init__(self) -> None:
        if not (self.min_dissection_line >= 0 and np.isfinite(self.min_dissection_line)):
            raise InputError(f"min_dissection_line must be >= 0, got {self.min_dissection_line}")
        if not (self.max_extent > 0 and np.isfinite(self.max_extent)):
            raise InputError(f"max_extent must be > 0, got {self.max_extent}")
        # Both limits as one comparison on the squared lengths of (line, five offsets from
        # the centroid), see ``check_scenes``: −line² <= −min², (25/16) offset² <= max².
        # (x * x, not x**2: an absurd limit gives inf here instead of an OverflowError.)
        low, high = self.min_dissection_line, self.max_extent
        bound = np.array([-(low * low)] + [high * high] * 5)
        bound.setflags(write=False)
        object.__setattr__(self, "_check_bound", bound)
        object.__setattr__(self, "_line2_min", low * low)
        object.__setattr__(self, "_offset2_max", high * high)


DEFAULT_LIMITS = LandmarkLimits()


#: Eq. 1 and, below it, the offsets of the landmarks from their centroid (used by the
#: workspace check), as one (12, 5) operator: one product gives features and checks.
_FEATURES_AND_OFFSETS = np.vstack([_FEATURE_OPERATOR, np.eye(5) - 0.2])
_FEATURES_AND_OFFSETS.setflags(write=False)
_N_FEATURES = _FEATURE_OPERATOR.shape[0]

#: What one product must give for the checks of a valid scene, (14, 5): Eq. 1 (rows 0–6), the
#: dissection line ``right − left`` (7), the offsets from the centroid (8–12) and the grasp
#: point itself (13; exact, and a new array rather than a view of the caller's landmarks).
_CHECKED = np.vstack([_FEATURES_AND_OFFSETS[:7], [[0, -1, 1, 0, 0]], _FEATURES_AND_OFFSETS[7:]])
_CHECKED = np.vstack([_CHECKED, np.eye(5)[GRASP]])
_CHECKED.setflags(write=False)
_LINE_ROW, _GRASP_ROW = 7, 13
#: The same operator on flattened scenes (N, 15), a scene per row, in two parts: features and
#: grasp point (15, 7·3 + 3), and line and offsets (15, 6·3).  Every feature is the difference
#: of two coordinates (coefficients ±1, the others 0), so exactly what ``p_a − p_b`` gives.
_FLAT = np.kron(_CHECKED, np.eye(3)).T
_FEATURES_FLAT = np.ascontiguousarray(np.hstack([_FLAT[:, : 3 * _LINE_ROW], _FLAT[:, -3:]]))
_FEATURES_FLAT.setflags(write=False)
_LENGTHS_FLAT = np.ascontiguousarray(_FLAT[:, 3 * _LINE_ROW : 3 * _GRASP_ROW])
_LENGTHS_FLAT.setflags(write=False)
#: Sums the squared components of the six vectors (18, 6), scaled for one comparison with
#: ``LandmarkLimits._check_bound``: −line², and (25/16) offset² (the distance of a landmark from
#: the centroid of the other four is 5/4 of its distance from the centroid of all five).
_SUM3 = np.kron(np.diag([-1.0] + [25.0 / 16.0] * 5), np.ones((3, 1)))
_SUM3.setflags(write=False)


def _apply(operator: np.ndarray, batch: np.ndarray) -> np.ndarray:
    """``operator`` (R, 5) applied to every scene of ``batch`` (N, 5, 3) → (N, R, 3).

    One matrix product over the whole batch (``operator @ batch`` would loop over N)."""
    n = batch.shape[0]
    flat = batch.transpose(1, 0, 2).reshape(5, n * 3)
    return (operator @ flat).reshape(-1, n, 3).transpose(1, 0, 2)


class CheckedScenes(NamedTuple):
    """Landmarks that passed :func:`validate_landmarks`, with what the checks computed.

    Attributes
    ----------
    points : ndarray, shape (5, 3) or (N, 5, 3)
        The landmarks as float64 (the caller's array itself when it already was one).
    features : ndarray, shape (7, 3) or (N, 7, 3)
        Eq. 1 (a view into a new array; for a batch, with rows of 24 numbers).
    grasp : ndarray, shape (3,) or (N, 3)
        The grasp point, in a new array (also a view into that one).
    """

    points: np.ndarray
    features: np.ndarray
    grasp: np.ndarray


def _as_points(points: object, what: str, copy: bool) -> np.ndarray:
    """``points`` as a float64 array of shape (5, 3) or (N, 5, 3), or an InputError."""
    try:
        arr = np.array(points, dtype=float, copy=True) if copy else np.asarray(points, float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected numbers of shape (5, 3) or (N, 5, 3): {exc}") from None
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (5, 3):
        raise InputError(
            f"{what}: expected shape (5, 3) or (N, 5, 3) with landmarks "
            f"{', '.join(LANDMARK_NAMES)}; got shape {arr.shape}"
        )
    return arr


def check_scenes(
    points: object, limits: LandmarkLimits = DEFAULT_LIMITS, what: str = "landmarks"
) -> CheckedScenes:
    """The checks of :func:`validate_landmarks`, returning the features they computed.

    For a batch, one product gives the features, the dissection line, the offsets from the
    centroid and the grasp point, and a valid batch (nearly every one) costs that product, a
    test for NaN and inf, and one comparison; one scene is checked with plain floats first.
    When anything fails, the checks are repeated one by one to name what is wrong.  The
    limits are thus written three times (floats, the combined comparison, the one-by-one
    checks); the tests hold the three to each other, and a scene that the combined comparison
    refuses by a rounding difference at a limit, but the one-by-one checks pass, is accepted.

    Parameters
    ----------
    points : array_like, shape (5, 3) or (N, 5, 3)
    limits : LandmarkLimits
    what : str
        Name of the input, used in error messages.

    Returns
    -------
    CheckedScenes

    Raises
    ------
    InputError
        As :func:`validate_landmarks`.
    """
    arr = _as_points(points, what, copy=False)
    if arr.ndim == 2:
        # One scene: fifteen numbers, for which plain floats beat numpy's per-call cost.
        if not _plausible_one(arr.tolist(), limits):
            _raise_invalid(arr, limits, what)
        out = _CHECKED @ arr  # (14, 3)
        return CheckedScenes(arr, out[:_N_FEATURES], out[_GRASP_ROW])
    # NaN would fail the comparison below by itself, but inf would first warn in the product.
    if not np.isfinite(arr).all():
        _raise_invalid(arr, limits, what)
    n = arr.shape[0]
    flat = arr.reshape(n, 15)
    # line² >= min² and every (25/16) offset² <= max², as one comparison (False for NaN).
    # Absurd coordinates (1e200 m) overflow to inf, which fails it too: no warning for that.
    with np.errstate(over="ignore", invalid="ignore"):
        vectors = flat @ _LENGTHS_FLAT  # (N, 18): line, offsets
        lengths2 = np.square(vectors, out=vectors) @ _SUM3
    if not (lengths2 <= limits._check_bound).all():
        _raise_invalid(arr, limits, what)
    out = flat @ _FEATURES_FLAT  # (N, 24): features, grasp point
    feats = out[:, : 3 * _N_FEATURES].reshape(n, _N_FEATURES, 3)
    return CheckedScenes(arr, feats, out[:, 3 * _N_FEATURES :])


def _plausible_one(rows: list[list[float]], limits: LandmarkLimits) -> bool:
    """The limits of :func:`validate_landmarks` for one scene given as five [x, y, z] lists:
    True when all hold (False for NaN or inf, which no comparison passes)."""
    (sx, sy, sz), (lx, ly, lz), (rx, ry, rz), (nx, ny, nz), (gx, gy, gz) = rows
    dx, dy, dz = rx - lx, ry - ly, rz - lz
    if not dx * dx + dy * dy + dz * dz >= limits._line2_min:
        return False
    cx = 0.2 * (sx + lx + rx + nx + gx)
    cy = 0.2 * (sy + ly + ry + ny + gy)
    cz = 0.2 * (sz + lz + rz + nz + gz)
    high = limits._offset2_max
    for x, y, z in rows:
        x, y, z = x - cx, y - cy, z - cz
        if not (x * x + y * y + z * z) * (25.0 / 16.0) <= high:
            return False
    return True


def _raise_invalid(arr: np.ndarray, limits: LandmarkLimits, what: str) -> None:
    """The checks one by one, raising the InputError of the first that fails (returns only
    for a scene the combined comparison failed by a rounding difference at a limit)."""
    batched = arr.ndim == 3

    def where(i: int) -> str:
        return f"{what}[{i}]" if batched else what

    if not np.isfinite(arr).all():
        i, k = np.argwhere(~np.isfinite(arr.reshape(-1, 5, 3)).all(axis=2))[0]
        raise InputError(
            f"{where(i)}: landmark '{LANDMARK_NAMES[k]}' is not finite "
            f"({arr.reshape(-1, 5, 3)[i, k].tolist()}); expected three finite coordinates in "
            "metres"
        )
    out = _apply(_FEATURES_AND_OFFSETS, arr) if batched else (_FEATURES_AND_OFFSETS @ arr)[None]
    feats, offset = out[:, :_N_FEATURES], out[:, _N_FEATURES:]
    line = feats[:, 1] - feats[:, 0]  # f2 − f1 = p_right − p_left
    line2 = np.einsum("nd,nd->n", line, line)
    if (line2 < limits.min_dissection_line**2).any():
        i = int(np.flatnonzero(line2 < limits.min_dissection_line**2)[0])
        raise InputError(
            f"{where(i)}: landmarks 'left' and 'right' are {np.sqrt(line2[i]) * 1000:.2f} mm "
            f"apart; the dissection line is degenerate (expected at least "
            f"{limits.min_dissection_line * 1000:.1f} mm)"
        )
    # The distance of a landmark from the centroid of the other four is 5/4 of its distance
    # from the centroid of all five: |p_k − (S − p_k)/4| = 5/4 |p_k − S/5|.
    dist2 = np.einsum("nkd,nkd->nk", offset, offset) * (25.0 / 16.0)  # (N, 5)
    if (dist2 > limits.max_extent**2).any():
        i, k = np.argwhere(dist2 > limits.max_extent**2)[0]
        raise InputError(
            f"{where(i)}: landmark '{LANDMARK_NAMES[k]}' is {np.sqrt(dist2[i, k]):.3f} m from the "
            f"other landmarks; expected at most {limits.max_extent:.3f} m (outside the workspace, "
            "a mis-click?)"
        )


def validate_landmarks(
    points: np.ndarray, limits: LandmarkLimits = DEFAULT_LIMITS, what: str = "landmarks"
) -> np.ndarray:
    """Check landmark arrays and return them as a new float array.

    Parameters
    ----------
    points : array_like, shape (5, 3) or (N, 5, 3)
        Landmarks in the order of :data:`LANDMARK_NAMES`, metres.
    limits : LandmarkLimits
        Plausibility limits.
    what : str
        Name of the input, used in error messages.

    Returns
    -------
    numpy.ndarray, shape like ``points``
        A float64 copy (the caller's array is never changed).

    Raises
    ------
    InputError
        Wrong shape, NaN/inf, a degenerate dissection line, or a landmark outside the workspace;
        the message names the landmark (and the sample index for batches).
    """
    arr = _as_points(points, what, copy=True)
    check_scenes(arr, limits, what)
    return arr


def compute_features(
    points: np.ndarray, limits: LandmarkLimits | None = DEFAULT_LIMITS
) -> np.ndarray:
    """Feature matrix of Eq. 1.

    Parameters
    ----------
    points : array_like, shape (5, 3) or (N, 5, 3)
        Landmarks in the order of :data:`LANDMARK_NAMES`.
    limits : LandmarkLimits or None
        Validate with these limits first (see :func:`validate_landmarks`); ``None`` skips
        validation (for pre-validated data).

    Returns
    -------
    numpy.ndarray, shape (7, 3) or (N, 7, 3)
        Rows f1..f7 as named in :data:`FEATURE_NAMES`.
    """
    if limits is not None:
        return check_scenes(points, limits).features
    arr = np.asarray(points, dtype=float)
    return _apply(_FEATURE_OPERATOR, arr) if arr.ndim == 3 else _FEATURE_OPERATOR @ arr


@dataclass(frozen=True, eq=False)
class Landmarks:
    """The five named landmarks of one surgical scene (metres, world frame).

    Construct with :meth:`from_array` or :meth:`from_dict` to validate the input.
    """

    start: np.ndarray
    left: np.ndarray
    right: np.ndarray
    next: np.ndarray
    grasp: np.ndarray

    @classmethod
    def from_array(cls, points: np.ndarray, limits: LandmarkLimits = DEFAULT_LIMITS) -> Landmarks:
        """Build from a (5, 3) array in the order of :data:`LANDMARK_NAMES`."""
        arr = validate_landmarks(points, limits)
        if arr.ndim != 2:
            raise InputError(f"landmarks: expected one scene of shape (5, 3), got {arr.shape}")
        arr.setflags(write=False)
        return cls(*(arr[k] for k in range(5)))

    @classmethod
    def from_dict(
        cls, mapping: Mapping[str, object], limits: LandmarkLimits = DEFAULT_LIMITS
    ) -> Landmarks:
        """Build from ``{"start": [x, y, z], ...}`` with exactly the five names."""
        if not isinstance(mapping, Mapping):
            raise InputError(
                f"landmarks: expected a mapping with keys {', '.join(LANDMARK_NAMES)}, "
                f"got {type(mapping).__name__}"
            )
        missing = [n for n in LANDMARK_NAMES if n not in mapping]
        extra = [n for n in mapping if n not in LANDMARK_NAMES]
        if missing or extra:
            raise InputError(
                f"landmarks: missing {missing or 'none'}, unknown {extra or 'none'}; expected "
                f"exactly {', '.join(LANDMARK_NAMES)}"
            )
        rows = []
        for name in LANDMARK_NAMES:
            try:
                row = np.asarray(mapping[name], dtype=float)
            except (TypeError, ValueError):
                raise InputError(
                    f"landmarks: landmark '{name}' must be three numbers, got {mapping[name]!r}"
                ) from None
            if row.shape != (3,):
                raise InputError(
                    f"landmarks: landmark '{name}' must be three numbers [x, y, z], got shape "
                    f"{row.shape}"
                )
            rows.append(row)
        return cls.from_array(np.stack(rows), limits)

    def as_array(self) -> np.ndarray:
        """The landmarks as a new (5, 3) array."""
        return np.stack([self.start, self.left, self.right, self.next, self.grasp]).copy()

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready ``{"start": [x, y, z], ...}``."""
        return {n: [float(v) for v in getattr(self, n)] for n in LANDMARK_NAMES}

    def features(self) -> np.ndarray:
        """The (7, 3) feature matrix of Eq. 1."""
        return compute_features(self.as_array(), limits=None)

    def describe_features(self) -> list[tuple[str, str, np.ndarray]]:
        """Each feature as (name, description, vector) for display to a surgeon."""
        feats = self.features()
        return [(n, FEATURE_DESCRIPTIONS[n], feats[k]) for k, n in enumerate(FEATURE_NAMES)]
