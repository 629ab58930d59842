"""Phase and basis of a ProMP: time → phase ``z ∈ [0, 1]`` → normalized Gaussian basis ``φ(z)``.

A demonstration's times map linearly onto the phase, so demonstrations of any duration and
sampling rate share one basis.  The basis functions sum to one at every phase, which is what
lets a constant offset of a trajectory be the weight vector ``c ⊗ 1`` (used when the EM undoes
its centring, :mod:`dkmp.model.promp.model`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp.errors import InputError

# ---------------------------------------------------------------------------------------------
# Phase


def phase_from_time(time: np.ndarray) -> np.ndarray:
    """Map times of one demonstration linearly onto the phase [0, 1].

    Parameters
    ----------
    time : array_like, shape (T,)
        Strictly increasing times (any unit).

    Returns
    -------
    ndarray, shape (T,)
        ``(t - t_0) / (t_{T-1} - t_0)``.
    """
    t = np.asarray(time, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"time: expected shape (T,) with T >= 2, got {t.shape}")
    if not (np.isfinite(t).all() and (np.diff(t) > 0).all()):
        raise InputError("time: expected finite, strictly increasing values")
    return (t - t[0]) / (t[-1] - t[0])


def resample(time: np.ndarray, positions: np.ndarray, n_steps: int) -> np.ndarray:
    """Resample a demonstration at ``n_steps`` equally spaced phases (linear interpolation).

    Parameters
    ----------
    time : array_like, shape (T,)
    positions : array_like, shape (T, D)
    n_steps : int

    Returns
    -------
    ndarray, shape (n_steps, D)
    """
    z = phase_from_time(time)
    y = np.asarray(positions, dtype=float)
    if y.ndim != 2 or y.shape[0] != z.size:
        raise InputError(f"positions: expected shape ({z.size}, D), got {y.shape}")
    grid = np.linspace(0.0, 1.0, int(n_steps))
    return np.stack([np.interp(grid, z, y[:, d]) for d in range(y.shape[1])], axis=1)


# ---------------------------------------------------------------------------------------------
# Basis


@dataclass(frozen=True)
class NormalizedGaussianBasis:
    """Normalized Gaussian basis functions on the phase [0, 1].

    ``b_i(z) = exp(-(z - c_i)² / (2 h²))`` with centres ``c_i`` equally spaced over [0, 1], and
    ``φ_i(z) = b_i(z) / Σ_j b_j(z)`` so the functions sum to one at every phase.

    Parameters
    ----------
    n_basis : int
        Number of basis functions per dimension (the paper uses 10).
    width : float or None
        Standard deviation ``h`` of each Gaussian in phase units.  ``None`` takes the spacing
        between neighbouring centres, ``1 / (n_basis - 1)``, which gives a smooth overlap.
    """

    n_basis: int = 10
    width: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.n_basis, int | np.integer) or self.n_basis < 2:
            raise InputError(f"n_basis: expected an integer >= 2, got {self.n_basis!r}")
        if self.width is not None and not (np.isfinite(self.width) and self.width > 0):
            raise InputError(f"width: expected a positive number or None, got {self.width!r}")
        centres = np.linspace(0.0, 1.0, self.n_basis)
        centres.setflags(write=False)
        # Derived constants of a frozen object, set once here rather than per evaluation.
        object.__setattr__(self, "_centres", centres)
        h = float(self.width) if self.width is not None else 1.0 / (self.n_basis - 1)
        object.__setattr__(self, "_h", h)

    @property
    def centres(self) -> np.ndarray:
        """Centres ``c_i``, shape (n_basis,)."""
        return self._centres

    @property
    def h(self) -> float:
        """The Gaussian standard deviation actually used."""
        return self._h

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Evaluate the basis.

        Parameters
        ----------
        z : array_like, shape (..., T)
            Phases; values outside [0, 1] are extrapolated smoothly.

        Returns
        -------
        ndarray, shape (..., T, n_basis)
        """
        u = (np.asarray(z, dtype=float)[..., None] - self._centres) * (1.0 / self._h)
        logits = np.square(u)
        logits *= -0.5
        # Subtract the row maximum before exponentiating: the ratio is unchanged and no row
        # underflows to 0/0 far outside [0, 1].
        logits -= logits.max(axis=-1, keepdims=True)
        b = np.exp(logits, out=logits)
        b /= b.sum(axis=-1, keepdims=True)
        return b
