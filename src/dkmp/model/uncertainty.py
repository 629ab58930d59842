"""A calibrated region for the predicted endpoint: split conformal prediction.

The paper's band comes from the ProMP alone, conditioned on the endpoint with a fixed small
uncertainty, so it is ±1 mm whether the scene is easy, hard or unseen.  Here the endpoint's
uncertainty is calibrated on the validation split (which the network never trained on):

* the nonconformity of a validation scene is its endpoint error divided by the scene's
  difficulty ``σ(x) = c + d(x)``, with ``d`` the envelope's Mahalanobis score
  (:mod:`dkmp.model.ood`) and ``c`` the median validation score — scenes far from the training data
  get wider regions (a locally weighted conformal region; Lei et al., 2018, "Distribution-free
  predictive inference for regression", JASA);
* ``q`` is the ⌈(n + 1) · coverage⌉-th smallest nonconformity; the region of a new scene is the
  ball of radius ``q · σ(x)`` around its predicted endpoint, which holds the true endpoint with
  probability at least ``coverage`` for scenes exchangeable with the validation ones, whatever
  the network (Vovk et al., 2005).

For the trajectory band the ball is turned into an isotropic Gaussian of the same 90 % (or
``coverage``) radius: ``σ_end = radius / sqrt(χ²₃⁻¹(coverage))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dkmp.errors import InputError, ModelFileError


def chi3_quantile(p: float) -> float:
    """Quantile of the χ² distribution with 3 degrees of freedom (numpy only: bisection on
    the CDF ``P(χ²₃ ≤ x) = erf(sqrt(x/2)) − sqrt(2x/π) e^{−x/2}``)."""
    if not 0.0 < p < 1.0:
        raise InputError(f"p: expected a probability in (0, 1), got {p!r}")

    def cdf(x: float) -> float:
        return math.erf(math.sqrt(x / 2)) - math.sqrt(2 * x / math.pi) * math.exp(-x / 2)

    lo, hi = 0.0, 100.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class ConformalRegion:
    """Calibrated endpoint region (see the module docstring).

    Attributes
    ----------
    coverage : float
    quantile : float
        ``q``: the calibrated nonconformity (dimensionless).
    offset : float
        ``c`` of the difficulty ``σ(x) = c + d(x)``.
    n_calibration : int
        Validation scenes it was calibrated on.
    guaranteed_coverage : float
        What the rank guarantees: ``rank / (n + 1)`` (at least ``coverage`` when there are
        enough validation scenes; with too few, the largest nonconformity is used).
    """

    coverage: float
    quantile: float
    offset: float
    n_calibration: int
    guaranteed_coverage: float

    def __post_init__(self) -> None:
        # ``χ²₃⁻¹(coverage)`` depends on the coverage alone and its bisection takes tens of
        # microseconds, as long as the rest of a prediction: derived once here (a frozen
        # instance cannot change its coverage; ``dataclasses.replace`` runs this again).
        if not 0.0 < self.coverage < 1.0:
            raise InputError(f"coverage: expected a fraction in (0, 1), got {self.coverage!r}")
        object.__setattr__(self, "_gaussian_root", math.sqrt(chi3_quantile(self.coverage)))

    @classmethod
    def fit(cls, errors: np.ndarray, scores: np.ndarray, coverage: float = 0.9) -> ConformalRegion:
        """Calibrate on validation endpoint errors (N,) (metres) and their envelope scores."""
        errors, scores = np.asarray(errors, float), np.asarray(scores, float)
        if errors.shape != scores.shape or errors.ndim != 1 or errors.size < 1:
            raise InputError("calibration: expected errors and scores of the same shape (N,)")
        if not (np.isfinite(errors).all() and np.isfinite(scores).all()):
            raise InputError("calibration: errors and scores must be finite")
        if not 0.5 <= coverage < 1.0:
            raise InputError(f"coverage: expected a fraction in [0.5, 1), got {coverage!r}")
        offset = float(np.median(scores)) if scores.size else 1.0
        offset = max(offset, 1e-6)
        nonconformity = np.sort(errors / (offset + scores))
        n = errors.size
        rank = min(math.ceil((n + 1) * coverage), n)
        return cls(coverage, float(nonconformity[rank - 1]), offset, n, rank / (n + 1))

    def radius(self, scores: np.ndarray | float) -> np.ndarray | float:
        """Region radius (m) for scenes with these envelope scores."""
        return self.quantile * (self.offset + scores)

    def gaussian_std(self, scores: np.ndarray | float) -> np.ndarray | float:
        """The per-axis std (m) of the isotropic Gaussian with the same ``coverage`` radius."""
        return self.gaussian_std_of_radius(self.radius(scores))

    def gaussian_std_of_radius(self, radius: np.ndarray | float) -> np.ndarray | float:
        """:meth:`gaussian_std` for regions whose :meth:`radius` is already known."""
        return radius / self._gaussian_root

    def to_dict(self) -> dict:
        return {
            "method": "split conformal, normalized by the envelope score",
            "coverage": self.coverage,
            "quantile": self.quantile,
            "offset": self.offset,
            "n_calibration": self.n_calibration,
            "guaranteed_coverage": self.guaranteed_coverage,
        }

    @classmethod
    def from_dict(cls, d: object, where: str) -> ConformalRegion:
        try:
            values = (
                float(d["coverage"]),
                float(d["quantile"]),
                float(d["offset"]),
                int(d["n_calibration"]),
                float(d["guaranteed_coverage"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(
                f"{where}: the endpoint calibration is incomplete ({exc})"
            ) from None
        # Checked before constructing, which rejects a coverage outside (0, 1) on its own.
        if not all(math.isfinite(v) and v > 0 for v in values[:3]) or values[0] >= 1:
            raise ModelFileError(f"{where}: the endpoint calibration holds invalid values")
        return cls(*values)
