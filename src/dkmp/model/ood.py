"""The scene envelope: is a scene like the ones the model was trained on?

A network extrapolates without warning: a model trained on 36 ex vivo demonstrations predicted
a 460 mm retraction, with a ±1 mm band, for a grasp point moved 20 cm below the scene.  Every
prediction therefore carries

* an **in-distribution score**: the Mahalanobis distance of its Eq. 1 features from the training
  features, with the covariance regularised by the landmark-click noise (a direction the
  training scenes never varied in is not infinitely improbable, only as improbable as a few
  millimetres of mis-click make it), and a **threshold** calibrated on the validation split as
  a conformal quantile: at least ``coverage`` of in-distribution scenes score below it
  (Vovk et al., 2005; for n validation scenes the ⌈(n + 1) · coverage⌉-th smallest score);
* three **named plausibility checks** of the landmark geometry:

  - ``left_right_swapped``: the dissection line points against the training scenes' direction
    (``left`` and ``right`` exchanged, or a mirrored scene);
  - ``next_off_line``: the next dissection point is farther from the line ``left``–``right``
    than the training scenes ever were (with a margin), or lies beyond its ends;
  - ``grasp_wrong_side``: the grasp point lies past the dissection line on the attached side,
    away from the lowest point of the liver bed (``start``), further than any training or
    validation scene's grasp did by more than the clicking tolerance.

All of it is numpy only, and cheap: one matrix product per batch gives the whitened features
and the geometry, and for one scene the rest is arithmetic on a few floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dkmp.errors import InputError, ModelFileError

#: Names of the plausibility checks, in report order.
CHECK_NAMES: tuple[str, ...] = ("left_right_swapped", "next_off_line", "grasp_wrong_side")

#: What each check means, for messages and the GUI.
CHECK_DESCRIPTIONS: dict[str, str] = {
    "left_right_swapped": "the dissection line points the other way than in every training "
    "scene: are 'left' and 'right' swapped?",
    "next_off_line": "the next dissection point is not on or near the dissection line",
    "grasp_wrong_side": "the grasping point lies further beyond the dissection line, on the "
    "attached side (away from the lowest point of the liver bed), than in any training scene "
    "(by more than the clicking tolerance)",
}


@dataclass(frozen=True)
class EnvelopeConfig:
    """How the envelope is fitted.

    Parameters
    ----------
    coverage : float
        Fraction of in-distribution scenes that must pass (conformal, on the validation split).
    click_noise : float
        Standard deviation (m) added to every feature's variance: the landmark-click noise
        below which differences between scenes mean nothing (a surgeon clicks to a few mm).
    next_off_line_margin : float
        Factor on the largest distance of the next point from the line in the training and
        validation scenes; the check fails beyond it (and beyond ``next_off_line_min``).
    next_off_line_min : float
        Smallest tolerated distance (m) of the next point from the line.
    line_end_margin : float
        How far (fraction of the line's length) the next point may lie beyond either end.
    grasp_side_tolerance : float
        How much further (m) beyond the dissection line than the deepest training or
        validation grasp a grasp point may lie before it is on the wrong side (clicking noise).
        The straight line through the line's ends is the reference, and the free flap a
        demonstrator grasps can lie beyond it (a line bent by the cuts, a flap folded back by
        earlier retractions): the simulated demonstrations hold grasps up to 15 mm beyond.
        As for the next point, one scene sets the limit: a demonstration clicked far past the
        line widens the check for every prediction (look at the training data's verdicts).
    """

    coverage: float = 0.95
    click_noise: float = 0.002
    next_off_line_margin: float = 1.5
    next_off_line_min: float = 0.010
    line_end_margin: float = 0.1
    grasp_side_tolerance: float = 0.005

    def __post_init__(self) -> None:
        if not (0.5 <= self.coverage < 1.0):
            raise InputError(f"coverage: expected a fraction in [0.5, 1), got {self.coverage!r}")
        for name in ("click_noise", "next_off_line_min", "grasp_side_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a positive distance in metres, got {value!r}")
        if not (self.next_off_line_margin >= 1 and self.line_end_margin >= 0):
            raise InputError("next_off_line_margin must be >= 1 and line_end_margin >= 0")


@dataclass(frozen=True)
class Verdict:
    """Whether one scene lies inside the envelope, and why not.

    Attributes
    ----------
    score : float
        Mahalanobis distance of the scene's features from the training features.
    threshold : float
        The calibrated threshold of the score.
    failed : tuple of str
        Names of the failed plausibility checks (:data:`CHECK_NAMES`).
    """

    score: float
    threshold: float
    failed: tuple[str, ...] = ()

    @property
    def in_distribution(self) -> bool:
        """The score is within the threshold and every plausibility check passed."""
        return self.score <= self.threshold and not self.failed

    @property
    def excess(self) -> float:
        """How many thresholds beyond the envelope the score lies (0 inside)."""
        return max(0.0, self.score / self.threshold - 1.0)

    def message(self) -> str:
        """One line for a surgeon or a log."""
        if self.in_distribution:
            return f"in distribution (score {self.score:.2f} <= {self.threshold:.2f})"
        parts = []
        if self.score > self.threshold:
            parts.append(
                f"the scene is unlike the training scenes (score {self.score:.2f} > threshold "
                f"{self.threshold:.2f})"
            )
        parts += [f"{name}: {CHECK_DESCRIPTIONS[name]}" for name in self.failed]
        return "outside the training envelope: " + "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return {
            "score": self.score,
            "threshold": self.threshold,
            "in_distribution": self.in_distribution,
            "failed_checks": list(self.failed),
        }


@dataclass(frozen=True, eq=False)
class Judgement:
    """Verdicts of a batch of scenes, as arrays (cheap for a thousand scenes).

    Attributes
    ----------
    scores : ndarray, shape (N,)
    threshold : float
    failed : ndarray of bool, shape (N, len(CHECK_NAMES))
        Which plausibility checks each scene fails, in the order of :data:`CHECK_NAMES`.
    """

    scores: np.ndarray
    threshold: float
    failed: np.ndarray
    all_inside: bool

    @property
    def in_distribution(self) -> np.ndarray:
        """(N,) bools: score within the threshold and every check passed."""
        return (self.scores <= self.threshold) & ~self.failed.any(axis=1)

    @property
    def excess(self) -> np.ndarray:
        """(N,) thresholds beyond the envelope (0 inside)."""
        return np.maximum(0.0, self.scores / self.threshold - 1.0)

    def __len__(self) -> int:
        return self.scores.shape[0]

    def verdict(self, i: int) -> Verdict:
        """The :class:`Verdict` of scene ``i``."""
        names = tuple(n for n, bad in zip(CHECK_NAMES, self.failed[i]) if bad)
        return Verdict(float(self.scores[i]), self.threshold, names)


#: Rows of the difference vectors the geometry checks need, as combinations of the Eq. 1
#: features f1..f7 (see dkmp.landmarks): line = right − left = f2 − f1, next − left = −f5,
#: grasp − left = f4 − f1, start − left = −f1.
_GEOMETRY = np.array(
    [
        [-1, 1, 0, 0, 0, 0, 0],  # line
        [0, 0, 0, 0, -1, 0, 0],  # next − left
        [-1, 0, 0, 1, 0, 0, 0],  # grasp − left
        [-1, 0, 0, 0, 0, 0, 0],  # start − left
    ],
    dtype=float,
)


@dataclass(frozen=True, eq=False)
class SceneEnvelope:
    """The training scenes' envelope (fit with :meth:`fit`, or load with :meth:`from_state`).

    Attributes
    ----------
    mean : ndarray, shape (21,)
        Mean training features (flattened (7, 3), metres).
    whitening : ndarray, shape (21, 21)
        ``W`` with ``WᵀΣ W = I`` for the regularised training covariance ``Σ``.
    threshold : float
    line_direction : ndarray, shape (3,)
        Mean unit direction of the dissection line (left → right) in training.
    next_off_line_max : float
        Largest tolerated distance (m) of the next point from the line.
    grasp_beyond_line_max : float
        Largest tolerated distance (m) of the grasp point beyond the line, on the attached side:
        the deepest training or validation grasp there plus ``config.grasp_side_tolerance``
        (keyword-only).
    config : EnvelopeConfig
    calibration : dict
        How the threshold was set (number of validation scenes, their scores' quantiles).
    """

    mean: np.ndarray
    whitening: np.ndarray
    threshold: float
    line_direction: np.ndarray
    next_off_line_max: float
    # Keyword-only: a caller passing the older positional order fails at once, not in judge().
    grasp_beyond_line_max: float = field(kw_only=True)
    config: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    calibration: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # One product per batch: whitened features, the swap statistic and the geometry.
        line_stat = _GEOMETRY[0][:, None] * self.line_direction[None, :]  # (7, 3) → line·u
        geometry = np.kron(_GEOMETRY.T, np.eye(3))  # (21, 12): four 3-vectors
        proj = np.hstack([self.whitening, line_stat.reshape(21, 1), geometry])
        object.__setattr__(self, "_proj", proj)
        # Only the whitened part is centred; the geometry is of the scene itself.
        object.__setattr__(self, "_shift", np.r_[self.mean @ self.whitening, np.zeros(13)])

    # -- fitting ------------------------------------------------------------------------------

    @classmethod
    def fit(
        cls, train_features: np.ndarray, val_features: np.ndarray, config: EnvelopeConfig
    ) -> SceneEnvelope:
        """Fit to training features and calibrate on validation features.

        Parameters
        ----------
        train_features, val_features : ndarray, shape (N, 7, 3) and (M, 7, 3)
        config : EnvelopeConfig
        """
        x = np.asarray(train_features, float).reshape(len(train_features), 21)
        x_val = np.asarray(val_features, float).reshape(len(val_features), 21)
        if x.shape[0] < 2 or x_val.shape[0] < 1:
            raise InputError("envelope: needs at least 2 training and 1 validation scenes")
        mean = x.mean(axis=0)
        cov = np.cov(x, rowvar=False) + config.click_noise**2 * np.eye(21)
        vals, vecs = np.linalg.eigh(cov)
        whitening = vecs / np.sqrt(vals)
        feats = x.reshape(-1, 7, 3)
        lines = feats[:, 1] - feats[:, 0]  # f2 − f1 = right − left, (N, 3)
        direction = (lines / np.linalg.norm(lines, axis=1, keepdims=True)).mean(axis=0)
        direction /= np.linalg.norm(direction)
        both = np.concatenate([x, x_val])
        off_line = _next_off_line(both.reshape(-1, 7, 3))
        with np.errstate(divide="ignore", invalid="ignore"):  # a start on the line: no side
            depths = _grasp_beyond_line(both.reshape(-1, 7, 3))
        depths = depths[np.isfinite(depths)]
        beyond = max(0.0, float(depths.max())) if depths.size else 0.0
        provisional = cls(
            mean,
            whitening,
            np.inf,
            direction,
            max(config.next_off_line_min, config.next_off_line_margin * float(off_line.max())),
            config,
            grasp_beyond_line_max=beyond + config.grasp_side_tolerance,
        )
        val_scores = provisional.scores(x_val)
        n = val_scores.size
        rank = math.ceil((n + 1) * config.coverage)
        ordered = np.sort(val_scores)
        # With too few validation scenes for the conformal rank, the largest score is the
        # tightest honest threshold (coverage n / (n + 1) instead of the asked fraction).
        threshold = float(ordered[min(rank, n) - 1])
        calibration = {
            "method": "conformal quantile of the validation scores",
            "n_validation": int(n),
            "coverage": config.coverage,
            "rank": int(min(rank, n)),
            "guaranteed_coverage": (min(rank, n)) / (n + 1),
            "validation_score_median": float(np.median(val_scores)),
            "validation_score_max": float(ordered[-1]),
        }
        return cls(
            mean,
            whitening,
            threshold,
            direction,
            provisional.next_off_line_max,
            config,
            calibration,
            grasp_beyond_line_max=provisional.grasp_beyond_line_max,
        )

    # -- scoring ------------------------------------------------------------------------------

    def scores(self, features: np.ndarray) -> np.ndarray:
        """Mahalanobis distances of features (N, 21) or (N, 7, 3) → (N,)."""
        x = np.asarray(features, float).reshape(-1, 21)
        z = (x - self.mean) @ self.whitening
        return np.sqrt(np.einsum("nk,nk->n", z, z))

    def judge(self, features: np.ndarray) -> Judgement:
        """Scores and plausibility checks of features (N, 21) of N scenes."""
        out = np.asarray(features, float).reshape(-1, 21) @ self._proj
        if out.shape[0] == 1:  # one scene: plain floats are several times faster than numpy
            row = (out[0] - self._shift).tolist()
            score = math.hypot(*row[:21])
            failed = self._checks(row[21], row[22:])
            inside = score <= self.threshold and not any(failed)
            return Judgement(np.array([score]), self.threshold, np.array([failed]), inside)
        out -= self._shift  # in place, whole rows (a strided part would be slower)
        scores = np.sqrt(np.einsum("nk,nk->n", out[:, :21], out[:, :21]))
        # The checks take a dozen passes over the batch: over rows, not strided columns.
        geometry = np.ascontiguousarray(out[:, 21:].T)  # (13, N)
        failed = np.stack(self._checks(geometry[0], geometry[1:]), axis=1)
        inside = bool((scores <= self.threshold).all() and not failed.any())
        return Judgement(scores, self.threshold, failed, inside)

    def _checks(self, along, vectors):
        """The plausibility checks, in the order of :data:`CHECK_NAMES`, from ``line · u_train``
        and the four difference vectors (line, next − left, grasp − left, start − left) as 12
        components.  Written with arithmetic and comparisons only, so the same code runs on
        floats (one scene) and on (N,) arrays (a batch)."""
        line, nxt, grasp, start = vectors[0:3], vectors[3:6], vectors[6:9], vectors[9:12]
        cfg = self.config
        swapped = along < 0
        length2 = _dot(line, line)
        t = _dot(nxt, line) / length2  # where along the line the next point projects
        off2 = _dot(nxt, nxt) - t * t * length2  # squared distance from the (infinite) line
        off_line = (
            (off2 > self.next_off_line_max**2)
            | (t < -cfg.line_end_margin)
            | (t > 1 + cfg.line_end_margin)
        )
        # Side of the line: the component perpendicular to the line of (grasp − left), against
        # that of (start − left), which points to the free (already dissected) side.
        s_perp = _reject(start, line, length2)
        g_perp = _reject(grasp, line, length2)
        side = _dot(g_perp, s_perp)  # = |s_perp| × the grasp's signed distance from the line
        wrong_side = side < -self.grasp_beyond_line_max * _dot(s_perp, s_perp) ** 0.5
        return swapped, off_line, wrong_side

    # -- persistence --------------------------------------------------------------------------

    def get_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(JSON-ready description, arrays) for a model directory."""
        desc = {
            "threshold": self.threshold,
            "next_off_line_max": self.next_off_line_max,
            "grasp_beyond_line_max": self.grasp_beyond_line_max,
            "config": {k: getattr(self.config, k) for k in self.config.__dataclass_fields__},
            "calibration": dict(self.calibration),
        }
        arrays = {
            "mean": self.mean,
            "whitening": self.whitening,
            "line_direction": self.line_direction,
        }
        return desc, arrays

    @classmethod
    def from_state(
        cls, desc: dict[str, Any], arrays: dict[str, np.ndarray], where: str
    ) -> SceneEnvelope:
        """Inverse of :meth:`get_state`; :class:`ModelFileError` naming what is wrong."""
        try:
            config = EnvelopeConfig(**desc["config"])
            threshold = float(desc["threshold"])
            off_line = float(desc["next_off_line_max"])
            # Files written before the limit was calibrated: the tolerance alone, as then.
            beyond = float(desc.get("grasp_beyond_line_max", config.grasp_side_tolerance))
            mean = np.asarray(arrays["mean"], float)
            whitening = np.asarray(arrays["whitening"], float)
            direction = np.asarray(arrays["line_direction"], float)
        except (KeyError, TypeError, ValueError, InputError) as exc:
            raise ModelFileError(f"{where}: the scene envelope is incomplete ({exc})") from None
        if mean.shape != (21,) or whitening.shape != (21, 21) or direction.shape != (3,):
            raise ModelFileError(f"{where}: the scene envelope's arrays have the wrong shapes")
        finite = all(np.isfinite(a).all() for a in (mean, whitening, direction))
        limits = (threshold, off_line, beyond)
        if not (finite and all(math.isfinite(v) and v > 0 for v in limits)):
            raise ModelFileError(
                f"{where}: the scene envelope holds non-finite or non-positive values"
            )
        calibration = desc.get("calibration", {})
        return cls(
            mean,
            whitening,
            threshold,
            direction,
            off_line,
            config,
            dict(calibration),
            grasp_beyond_line_max=beyond,
        )


def _dot(a, b):
    """Dot product of two 3-vectors given as three components (floats or (N,) arrays)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _reject(v, line, length2):
    """The component of ``v`` perpendicular to ``line`` (components as in :func:`_dot`)."""
    k = _dot(v, line) / length2
    return [v[0] - k * line[0], v[1] - k * line[1], v[2] - k * line[2]]


def _grasp_beyond_line(features: np.ndarray) -> np.ndarray:
    """Signed distances (N,) of the grasp point beyond the (infinite) dissection line, on the
    side away from the lowest point of the liver bed (negative on that point's side), measured
    perpendicular to the line towards that point; features (N, 7, 3).  The quantity the
    ``grasp_wrong_side`` check compares with ``grasp_beyond_line_max``."""
    line = features[:, 1] - features[:, 0]  # right − left = f2 − f1
    grasp, start = features[:, 3] - features[:, 0], -features[:, 0]  # f4 − f1, −f1
    length2 = np.einsum("nd,nd->n", line, line)[:, None]
    s_perp = start - np.einsum("nd,nd->n", start, line)[:, None] / length2 * line
    g_perp = grasp - np.einsum("nd,nd->n", grasp, line)[:, None] / length2 * line
    return -np.einsum("nd,nd->n", g_perp, s_perp) / np.linalg.norm(s_perp, axis=1)


def _next_off_line(features: np.ndarray) -> np.ndarray:
    """Distances (N,) of the next point from the (infinite) dissection line, features (N, 7, 3)."""
    line = features[:, 1] - features[:, 0]
    nxt = -features[:, 4]
    t = np.einsum("nd,nd->n", nxt, line) / np.einsum("nd,nd->n", line, line)
    return np.linalg.norm(nxt - t[:, None] * line, axis=1)
