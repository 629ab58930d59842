"""Probabilistic movement primitives (ProMP): phase → basis → weight distribution.

A trajectory ``y(z)`` of ``D`` dimensions over the phase ``z ∈ [0, 1]`` is ``Ψ(z) w`` with
``Ψ(z) = I_D ⊗ φ(z)ᵀ`` and normalized Gaussian basis functions ``φ`` (Paraschos et al., 2013,
paper ref. [26]).  Weights are ordered dimension-major: ``w = [w_x(1..n), w_y(1..n), w_z(1..n)]``,
so ``K = D · n_basis`` (30 for the paper's 3-D, 10-basis ProMP).

The weight distribution ``w ~ N(μ_w, Σ_w)`` and the observation noise ``σ²`` are learned by
maximum a-posteriori Expectation-Maximization (Gomez-Gonzalez et al., 2016, paper ref. [28]) from
demonstrations of any length and sampling time.  Conditioning on start, via and end points is
Gaussian conditioning (Paraschos et al., 2013, Eq. 5).

This module knows nothing of files, torch or the simulator.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.errors import ConvergenceWarning, InputError

_LOG_2PI = float(np.log(2.0 * np.pi))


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


# ---------------------------------------------------------------------------------------------
# Weight distribution


@dataclass(frozen=True, eq=False)
class WeightDistribution:
    """A Gaussian over ProMP weights, possibly batched.

    Attributes
    ----------
    mean : ndarray, shape (..., K)
    cov : ndarray, shape (..., K, K)
        Broadcasts against ``mean`` (a single (K, K) covariance may serve a whole batch).
    basis : NormalizedGaussianBasis
    n_dims : int
    """

    mean: np.ndarray
    cov: np.ndarray
    basis: NormalizedGaussianBasis
    n_dims: int

    def _weights(self, w: np.ndarray) -> np.ndarray:
        return w.reshape(*w.shape[:-1], self.n_dims, self.basis.n_basis)

    def mean_trajectory(self, z: np.ndarray) -> np.ndarray:
        """Mean positions ``Ψ(z) μ_w``.

        Parameters
        ----------
        z : array_like, shape (T,)

        Returns
        -------
        ndarray, shape (..., T, D)
        """
        return np.swapaxes(self._weights(self.mean) @ self.basis(z).T, -1, -2)

    def covariance_trajectory(self, z: np.ndarray, noise_var: float = 0.0) -> np.ndarray:
        """Per-step covariance ``Ψ_t Σ_w Ψ_tᵀ + σ² I``.

        Parameters
        ----------
        z : array_like, shape (T,)
        noise_var : float
            Observation noise ``σ²`` to add (0 gives the band of the mean movement).

        Returns
        -------
        ndarray, shape (..., T, D, D)
        """
        phi = self.basis(z)  # (T, n)
        n, d = self.basis.n_basis, self.n_dims
        # (Ψ_t Σ Ψ_tᵀ)_{ab} = Σ_{ij} φ_i(t) Σ_{(a,i),(b,j)} φ_j(t): contract j with a matrix
        # product, then i with an elementwise product (much faster than one 4-operand einsum).
        left = self.cov.reshape(*self.cov.shape[:-2], d * n, d, n) @ phi.T  # (..., dn, d, T)
        left = left.reshape(*self.cov.shape[:-2], d, n, d, phi.shape[0])
        out = np.einsum("...aibt,ti->...tab", left, phi)
        if noise_var:
            out = out + noise_var * np.eye(d)
        return out

    def sample(self, n_samples: int, random_state: int | np.random.Generator | None) -> np.ndarray:
        """Draw weight vectors.

        Returns
        -------
        ndarray, shape (n_samples, ..., K)
        """
        rng = np.random.default_rng(random_state)
        cov = np.broadcast_to(self.cov, (*self.mean.shape, self.mean.shape[-1]))
        # Conditioned covariances are positive semi-definite only up to rounding: take a
        # symmetric square root with negative eigenvalues clipped instead of a Cholesky factor.
        vals, vecs = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, -1, -2)))
        root = vecs * np.sqrt(np.clip(vals, 0.0, None))[..., None, :]
        eps = rng.standard_normal((n_samples, *self.mean.shape))
        return self.mean + np.einsum("...kj,s...j->s...k", root, eps)

    def sample_trajectories(
        self, z: np.ndarray, n_samples: int, random_state: int | np.random.Generator | None
    ) -> np.ndarray:
        """Trajectories of sampled weights, shape (n_samples, ..., T, D)."""
        w = self.sample(n_samples, random_state)
        return np.einsum("tn,...dn->...td", self.basis(z), self._weights(w))


# ---------------------------------------------------------------------------------------------
# Demonstrations → EM statistics

#: Phases of two demonstrations that differ by at most this much everywhere are one sampling
#: (one Gram matrix): equally spaced demonstrations of different durations map to phases that
#: differ by rounding only (about 1e-16).
PHASE_TOLERANCE = 1e-9

#: EM accelerations ``ProMP(acceleration=...)`` accepts: ``"squarem"`` (Varadhan & Roland
#: 2008, for one sampling) or ``None`` (plain EM).
ACCELERATIONS = ("squarem", None)


def _is_real(value: object) -> bool:
    """A finite real number (not a bool, not text)."""
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and bool(np.isfinite(value))
    )


@dataclass(frozen=True, eq=False)
class _Block:
    """Demonstrations of one length: rows ``index`` of the input, values (n, T, D), phases
    (n, T), and ``sum_sq``, the sum of all the values squared."""

    index: np.ndarray
    values: np.ndarray
    phases: np.ndarray
    sum_sq: float


@dataclass(frozen=True, eq=False)
class _EMStatistics:
    """What EM needs of the (centred, scaled) demonstrations, per sampling group ``g``.

    gram (G, n, n): ``ΦᵀΦ``; proj (N, K): ``vec(ΦᵀỸ_i)`` dimension-major; group (N,): the group
    of each demonstration; sizes (G,): members; obs_per_demo (G,): scalar observations ``T·D``
    of one member; yy (G,): ``Σ_i |Ỹ_i|²``; centre (D,) and scale: ``Ỹ = (Y − centre) / scale``;
    data_var: ``scale²`` (the data's own).
    """

    gram: np.ndarray
    proj: np.ndarray
    group: np.ndarray
    sizes: np.ndarray
    obs_per_demo: np.ndarray
    yy: np.ndarray
    centre: np.ndarray
    scale: float
    data_var: float


@dataclass(frozen=True, eq=False)
class _GroupSums:
    """Raw sums over the demonstrations of one sampling group (before centring/scaling):
    members ``index`` (n_g,), samples per demonstration ``t_len``, basis ``phi`` (T, n),
    ``sum_y`` = Σ y (D,), ``sum_sq`` = Σ |y|², and ``proj`` = vec(ΦᵀY_i) per member (n_g, K)."""

    index: np.ndarray
    t_len: int
    phi: np.ndarray
    sum_y: np.ndarray
    sum_sq: float
    proj: np.ndarray


def _first_bad_row(ok: np.ndarray) -> int:
    return int(np.flatnonzero(~ok)[0])


def _phases_of(times: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Phases (n, T) of stacked sampling times (n, T), computed in place in ``times`` (a fresh
    array of the caller's, no temporaries of its size); errors name ``times[i]``."""
    t = times
    finite = np.isfinite(t).all(axis=1)
    increasing = (t[:, 1:] > t[:, :-1]).all(axis=1)
    ok = finite & increasing
    if not ok.all():
        i = index[_first_bad_row(ok)]
        raise InputError(f"times[{i}]: time: expected finite, strictly increasing values")
    t -= t[:, :1].copy()
    t /= t[:, -1:].copy()
    return t


def _demonstration_blocks(
    trajectories: Any, times: Any, n_dims: int, n_phases: int | None
) -> list[_Block]:
    """Validate the demonstrations and stack those of equal length (with their phases).

    The stacked values may be the caller's own array (an (N, T, D) input): never write to them.
    """
    if isinstance(trajectories, np.ndarray) and trajectories.ndim == 3:
        arrays: list[np.ndarray] | None = None
        n = trajectories.shape[0]
    elif isinstance(trajectories, list | tuple):
        arrays, n = list(trajectories), len(trajectories)
    else:
        raise InputError(
            "trajectories: expected a list of arrays of shape (T, D) or an array (N, T, D), got "
            f"{type(trajectories).__name__}"
        )
    if n < 2:
        raise InputError("trajectories: expected a list of at least 2 arrays of shape (T, D)")
    if times is not None and len(times) != n:
        raise InputError(f"times: expected {n} arrays (one per trajectory), got {len(times)}")
    by_length: dict[int, list[int]] = {}
    if arrays is None:
        stacked = np.asarray(trajectories, dtype=float)
        if stacked.shape[2] != n_dims or stacked.shape[1] < 2:
            raise InputError(
                f"trajectories: expected shape (N, T, {n_dims}) with T >= 2, got {stacked.shape}"
            )
        by_length[stacked.shape[1]] = list(range(n))
    elif len({y.shape if isinstance(y, np.ndarray) else None for y in arrays}) == 1 and (
        isinstance(arrays[0], np.ndarray)
        and arrays[0].ndim == 2
        and arrays[0].shape[0] >= 2
        and arrays[0].shape[1] == n_dims
    ):
        # All of one shape (the common case): stack at once, no per-demonstration checks.
        stacked = np.concatenate(arrays).astype(float, copy=False).reshape(n, -1, n_dims)
        arrays = None
        by_length[stacked.shape[1]] = list(range(n))
    else:
        for i, y in enumerate(arrays):
            try:
                y = np.asarray(y, dtype=float)
            except (TypeError, ValueError):
                raise InputError(
                    f"trajectories[{i}]: expected numbers of shape (T, {n_dims})"
                ) from None
            if y.ndim != 2 or y.shape[1] != n_dims or y.shape[0] < 2:
                raise InputError(
                    f"trajectories[{i}]: expected finite values of shape (T, {n_dims}) with "
                    f"T >= 2, got shape {y.shape}"
                )
            arrays[i] = y
            by_length.setdefault(y.shape[0], []).append(i)
    blocks = []
    for t_len, rows in by_length.items():
        index = np.asarray(rows, dtype=np.intp)
        if arrays is None:
            values = stacked
        else:
            values = np.concatenate([arrays[i] for i in rows]).reshape(len(rows), t_len, n_dims)
        # The sum of squares is needed anyway, and is finite only if every value is: look
        # for the bad row only when it is not.
        sum_sq = float(np.vdot(values, values))
        if not np.isfinite(sum_sq):
            finite = np.isfinite(values).all(axis=(1, 2))
            if finite.all():
                i = index[int(np.abs(values).max(axis=(1, 2)).argmax())]
                raise InputError(
                    f"trajectories[{i}]: values too large (their squares overflow); rescale them"
                )
            i = index[_first_bad_row(finite)]
            raise InputError(
                f"trajectories[{i}]: expected finite values of shape (T, {n_dims}) with T >= 2, "
                "got NaN or inf"
            )
        if times is None:
            phases = np.broadcast_to(np.linspace(0.0, 1.0, t_len), (index.size, t_len))
        else:
            phases = _phases_of(_stacked_times(times, rows, t_len), index)
        blocks.append(_Block(index, values, phases, sum_sq))
    if n_phases is not None:
        if not isinstance(n_phases, int | np.integer) or isinstance(n_phases, bool) or n_phases < 2:
            raise InputError(f"n_phases: expected an integer >= 2 or None, got {n_phases!r}")
        blocks = [_resampled(blocks, int(n_phases))]
    return blocks


def _stacked_times(times: Any, rows: list[int], t_len: int) -> np.ndarray:
    """Sampling times of ``rows`` as a new (n, T) float array; errors name ``times[i]``."""
    if isinstance(times, np.ndarray) and times.ndim == 2 and times.shape[1] == t_len:
        return np.array(times[rows], dtype=float)
    picked = [times[i] for i in rows]
    for i, t in zip(rows, picked):
        # ``.shape`` of an array is far cheaper than np.shape (this runs once per demo).
        shape = t.shape if isinstance(t, np.ndarray) else np.shape(t)
        if shape != (t_len,):
            raise InputError(
                f"times[{i}]: expected shape ({t_len},) like trajectories[{i}], got {shape}"
            )
    try:
        return np.concatenate(picked, dtype=float).reshape(len(rows), t_len)
    except (TypeError, ValueError):
        raise InputError("times: expected arrays of numbers (seconds)") from None


def _resampled(blocks: list[_Block], n_phases: int) -> _Block:
    """All demonstrations linearly interpolated at ``n_phases`` equally spaced phases."""
    grid = np.linspace(0.0, 1.0, n_phases)
    index, values = [], []
    for b in blocks:
        n_b, t_len = b.phases.shape
        # One search for all rows: row r's phases shifted by 2r keep the whole array sorted.
        offset = 2.0 * np.arange(n_b)[:, None]
        flat = (b.phases + offset).ravel()
        targets = (grid + offset).ravel()
        row_start = np.arange(0, n_b * t_len, t_len).repeat(n_phases)
        pos = np.searchsorted(flat, targets, side="right") - 1
        pos = np.clip(pos, row_start, row_start + t_len - 2)  # segment [pos, pos + 1]
        w = ((targets - flat[pos]) / (flat[pos + 1] - flat[pos]))[:, None]
        y = b.values.reshape(n_b * t_len, -1)
        index.append(b.index)
        values.append((y[pos] * (1.0 - w) + y[pos + 1] * w).reshape(n_b, n_phases, -1))
    idx, y = np.concatenate(index), np.concatenate(values)
    return _Block(idx, y, np.broadcast_to(grid, (idx.size, n_phases)), float(np.vdot(y, y)))


def _group_phases(phases: np.ndarray, tol: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Rows of ``phases`` (n, T) that agree within ``tol`` everywhere, as (rows, phases)."""
    everyone = np.arange(phases.shape[0])
    # One sampling for all (the usual case) costs two column reductions, no temporaries.
    if phases.strides[0] == 0 or (phases.max(axis=0) - phases.min(axis=0)).max() <= tol:
        return [(everyone, phases[0])]
    remaining = everyone
    groups = []
    while remaining.size:
        rep = phases[remaining[0]]
        close = np.abs(phases[remaining] - rep).max(axis=1) <= tol
        groups.append((remaining[close], rep))
        remaining = remaining[~close]
    return groups


def _matvec(mats: np.ndarray, vecs: np.ndarray) -> np.ndarray:
    """``mats[g] @ vecs[g]`` for stacks (G, K, K) and (G, K) → (G, K)."""
    return (mats @ vecs[..., None])[..., 0]


def _spd_inverse(mats: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and log-determinants of symmetric positive definite matrices (G, K, K).

    A Cholesky factor and its triangular inverse per matrix (LAPACK potrf + trtri): about
    three times faster than ``np.linalg.inv`` for the 30 × 30 matrices of a ProMP.
    """
    lapack = _lapack()
    inv = np.empty_like(mats)
    logdet = np.empty(mats.shape[0])
    for g in range(mats.shape[0]):
        chol, info = lapack.dpotrf(mats[g], lower=1, clean=1)
        if info == 0:
            chol_inv, info = lapack.dtrtri(chol, lower=1)
        if info != 0:
            raise InputError(
                f"{what} is not positive definite (EM lost precision: are the demonstrations "
                "degenerate, e.g. all identical?)"
            )
        inv[g] = chol_inv.T @ chol_inv
        logdet[g] = 2.0 * np.log(chol.diagonal()).sum()
    return inv, logdet


@functools.cache
def _lapack() -> Any:
    """scipy's LAPACK wrappers, imported on first use: fitting needs them, prediction does not
    (importing scipy.linalg costs about 0.1 s)."""
    from scipy.linalg import lapack

    return lapack


# ---------------------------------------------------------------------------------------------
# MAP-EM (Gomez-Gonzalez et al., 2016) on per-group sums, in the centred and scaled units


@dataclass(frozen=True)
class _MAPPriors:
    """The priors of the MAP-EM and the closed forms they enter, in one place for both EM
    paths: an inverse-Wishart prior ``IW(Σ_w; ψ₀, ν₀)`` with ``ψ₀ = psi_scale · I`` and an
    inverse-gamma prior ``IG(σ²; a₀, b₀)``, flat on ``μ_w``."""

    n_weights: int
    dof: float  # ν₀
    weight_scale: float  # the prior's mode with no data, relative to s²
    noise_count: float
    noise_scale: float

    # Derived constants (read every EM iteration, so computed once).
    @functools.cached_property
    def dof_term(self) -> float:
        """``ν₀ + K + 1``."""
        return self.dof + self.n_weights + 1

    @functools.cached_property
    def psi_scale(self) -> float:
        """``ψ₀ = psi_scale · I``: the mode ``ψ₀ / (ν₀ + K + 1)`` is ``weight_scale · I``."""
        return self.weight_scale * self.dof_term

    @functools.cached_property
    def a0(self) -> float:
        return 0.5 * self.noise_count

    @functools.cached_property
    def b0(self) -> float:
        return self.a0 * self.noise_scale

    def log_prior(self, logdet_cov: float, trace_psi_cov_inv: float, noise: float) -> float:
        """``log IW(Σ_w) + log IG(σ²)`` without normalising constants, from ``log|Σ_w|``,
        ``tr(ψ₀ Σ_w⁻¹)`` and ``σ²``."""
        return (
            -0.5 * self.dof_term * logdet_cov
            - 0.5 * trace_psi_cov_inv
            - (self.a0 + 1) * math.log(noise)
            - self.b0 / noise
        )

    def covariance(
        self, psi: np.ndarray, expected_scatter: np.ndarray, n_demos: float
    ) -> np.ndarray:
        """M-step for ``Σ_w``: ``(ψ₀ + Σ_i E[(w_i − μ)(w_i − μ)ᵀ]) / (ν₀ + N + K + 1)``."""
        return (psi + expected_scatter) * (1.0 / (self.dof_term + n_demos))

    def noise(self, expected_sse: float, n_obs: float) -> float:
        """M-step for ``σ²``: ``(2 b₀ + Σ_i E|y_i − Ψ_i w_i|²) / (2 a₀ + n_obs + 2)``."""
        return (2 * self.b0 + expected_sse) / (2 * self.a0 + n_obs + 2)


@dataclass(frozen=True, eq=False)
class _EMStart:
    """EM's starting parameters (scaled units)."""

    mean: np.ndarray
    cov: np.ndarray
    noise: float


#: What an EM path returns: mean (K,), cov (K, K), noise, the objective at every iterate,
#: and whether it stopped by ``tol``.
_EMResult = tuple[np.ndarray, np.ndarray, float, list[float], bool]


def _initial_parameters(
    priors: _MAPPriors,
    big_g: np.ndarray,
    p_sum: np.ndarray,
    s_sum: np.ndarray,
    yy: np.ndarray,
    n_g: np.ndarray,
    n_obs: float,
) -> _EMStart:
    """EM's start: the distribution of the per-demonstration MAP weights under the isotropic
    prior, ``w_i = (G_g + r I)⁻¹ p_i`` with ``r = prior_noise_scale / prior_weight_scale``,
    computed from the per-group sums (``p`` = Σ p_i, ``S`` = Σ p_i p_iᵀ) alone."""
    k = priors.n_weights
    eye = np.eye(k)
    ridge_inv, _ = _spd_inverse(
        big_g + (priors.noise_scale / priors.weight_scale) * eye, "a Gram matrix"
    )
    n_demos = float(n_g.sum())
    mean = _matvec(ridge_inv, p_sum).sum(axis=0) / n_demos
    r_s = ridge_inv @ s_sum  # (G, K, K)
    second = (r_s @ ridge_inv).sum(axis=0)  # Σ_i w_i w_iᵀ
    cov = (priors.psi_scale * eye + second - n_demos * np.outer(mean, mean)) / (
        priors.dof_term + n_demos
    )
    # Σ_i |ỹ_i − Φ w_i|² = Σ |ỹ_i|² − 2 tr(R S) + tr(R G R S) per group, with R = (G + rI)⁻¹.
    resid = (
        float(yy.sum())
        - 2.0 * float(np.einsum("gkl,glk->", ridge_inv, s_sum))
        + float(np.einsum("gkl,glk->", big_g @ ridge_inv, r_s))
    )
    return _EMStart(mean, 0.5 * (cov + cov.T), priors.noise(resid, n_obs))


def _last_change(objective: list[float], n_obs: float) -> float:
    """The last iteration's improvement of the objective, per scalar observation."""
    return (objective[-1] - objective[-2]) / n_obs if len(objective) > 1 else float("inf")


def _converged(objective: list[float], n_obs: float, tol: float) -> bool:
    """EM's stopping rule: the last iteration improved by less than ``tol`` nats per scalar
    observation."""
    return _last_change(objective, n_obs) < tol


def _em_grouped(
    priors: _MAPPriors,
    big_g: np.ndarray,
    p: np.ndarray,
    big_s: np.ndarray,
    yy: np.ndarray,
    n_g: np.ndarray,
    obs_per_demo: np.ndarray,
    start: _EMStart,
    max_iter: int,
    tol: float,
) -> _EMResult:
    """MAP-EM for any number of sampling groups ``g`` (Gram ``G_g``, sums ``p_g``, ``S_g``,
    ``yy_g`` = Σ |ỹ_i|² over the ``n_g`` members).  Returns (mean, cov, noise, objective,
    converged) in the scaled units."""
    k = priors.n_weights
    eye = np.eye(k)
    n_demos = float(n_g.sum())
    group_obs = n_g * obs_per_demo
    n_obs = float(group_obs.sum())
    psi0 = priors.psi_scale * eye
    mean, cov, noise = start.mean, start.cov, start.noise
    objective: list[float] = []
    converged = False
    for _ in range(max_iter):
        # E-step: posterior covariance A_g = (Σ⁻¹ + G_g / σ²)⁻¹ per sampling group; the
        # posterior mean of demonstration i is m_i = A_g (Σ⁻¹μ + p_i / σ²).  Everything
        # below uses per-group sums (p = Σ p_i, S = Σ p_i p_iᵀ) in vector form.
        inv, logdet = _spd_inverse(cov[None], "the weight covariance")
        cov_inv, logdet_cov = inv[0], float(logdet[0])
        post_cov, logdet_prec = _spd_inverse(cov_inv + big_g / noise, "a posterior precision")
        h = big_g @ mean  # G μ, (G, K)
        a_h, a_p = _matvec(post_cov, h), _matvec(post_cov, p)
        tr_as = np.einsum("gkl,glk->g", post_cov, big_s)

        # Objective at the current parameters (Woodbury form of the marginal likelihood):
        # Σ_i [r_i / σ² − u_iᵀ A u_i] with u_i = (p_i − G μ) / σ², summed per group.
        rr = yy - 2.0 * (p @ mean) + n_g * (h @ mean)
        u_a_u = (
            tr_as - 2.0 * np.einsum("gk,gk->g", p, a_h) + n_g * np.einsum("gk,gk->g", h, a_h)
        ) / noise**2
        loglik = -0.5 * float(
            (
                group_obs * (_LOG_2PI + np.log(noise))
                + n_g * (logdet_prec + logdet_cov)
                + rr / noise
                - u_a_u
            ).sum()
        )
        trace_psi = priors.psi_scale * float(np.trace(cov_inv))
        objective.append(loglik + priors.log_prior(logdet_cov, trace_psi, noise))
        if _converged(objective, n_obs, tol):
            converged = True
            break

        # M-step.  With c = Σ⁻¹μ, a = A c and q = A p:  Σ_i m_i = n a + q / σ², and
        # Σ_i m_i m_iᵀ = n a aᵀ + (a qᵀ + q aᵀ) / σ² + A S A / σ⁴.
        c = cov_inv @ mean
        a_c = _matvec(post_cov, c)
        asa = post_cov @ big_s @ post_cov
        cross = a_c.T @ a_p
        second = (a_c.T * n_g) @ a_c + (cross + cross.T) / noise + asa.sum(axis=0) / noise**2
        # Expected squared residuals Σ_i [|ỹ_i|² − 2 m_iᵀ p_i + tr(G (m_i m_iᵀ + A))], with
        # Σ_i m_iᵀ p_i = cᵀ q + tr(A S) / σ² and tr(G Σ_i m_i m_iᵀ) from the same terms.
        g_a, g_q = _matvec(big_g, a_c), _matvec(big_g, a_p)
        tr_gm2 = (
            n_g * np.einsum("gk,gk->g", a_c, g_a)
            + 2.0 * np.einsum("gk,gk->g", a_c, g_q) / noise
            + np.einsum("gkl,glk->g", big_g, asa) / noise**2
        )
        sse = (
            yy
            - 2.0 * (a_p @ c + tr_as / noise)
            + tr_gm2
            + n_g * np.einsum("gkl,glk->g", big_g, post_cov)
        )
        mean = (n_g @ a_c + a_p.sum(axis=0) / noise) / n_demos
        scatter = second - n_demos * np.outer(mean, mean) + np.einsum("g,gkl->kl", n_g, post_cov)
        cov = priors.covariance(psi0, scatter, n_demos)
        cov = 0.5 * (cov + cov.T)
        noise = priors.noise(float(sse.sum()), n_obs)
    return mean, cov, noise, objective, converged


def _whitening(gram: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Cholesky factor ``L`` of a Gram matrix ``ΦᵀΦ`` (n, n) and its inverse, or ``None`` when
    it is not safe to whiten with: not positive definite, or a condition number that may
    exceed 1e8 (bounded by ``‖L‖²_F ‖L⁻¹‖²_F``; one sampling of ``T ≥ n`` phases spread over
    [0, 1] has about 3500 for the paper's 10 basis functions)."""
    lapack = _lapack()
    chol, info = lapack.dpotrf(gram, lower=1, clean=1)
    if info != 0:
        return None
    chol_inv, info = lapack.dtrtri(chol, lower=1)
    if info != 0 or float(np.vdot(chol, chol)) * float(np.vdot(chol_inv, chol_inv)) > 1e8:
        return None
    return chol, chol_inv


#: A parameter iterate of the whitened EM: (mean μ̃ (K,), covariance Σ̃ (K, K), noise σ²).
_Theta = tuple[np.ndarray, np.ndarray, float]


class _WhitenedEM:
    """The EM of :func:`_em_grouped` for one sampling group, in whitened weights.

    With ``B = I_D ⊗ ΦᵀΦ = R Rᵀ`` (``R = I_D ⊗ L``, ``whitening = (L, L⁻¹)``) the weights
    ``v = Rᵀ w`` see the orthonormal basis ``Φ R⁻ᵀ``: a demonstration's projection
    ``p̃_i = R⁻¹ p_i`` is ``v_i`` plus white noise, ``p̃_i ~ N(μ̃, M)`` with ``M = Σ̃ + σ² I``,
    and the rest of ``ỹ_i`` is noise alone.  Then the posterior covariance is
    ``Ã = σ² (I − σ² M⁻¹)``, the posterior mean ``m̃_i = μ̃ + (I − σ² M⁻¹)(p̃_i − μ̃)``, and
    the M-step and the marginal likelihood need one Cholesky factor of ``M`` and one of ``Σ̃``
    (for the prior) per step, with the centred scatter ``S_c`` of the ``p̃_i`` computed once.
    The EM map is that of :func:`_em_grouped` under ``v = Rᵀ w`` (the prior maps to
    ``ψ̃₀ = Rᵀ ψ₀ R``), up to rounding: a test holds the two paths to each other.
    """

    def __init__(
        self,
        priors: _MAPPriors,
        whitening: tuple[np.ndarray, np.ndarray],
        n_dims: int,
        p: np.ndarray,
        s: np.ndarray,
        yy: float,
        n_demos: float,
        obs_per_demo: float,
    ) -> None:
        k = priors.n_weights
        n = n_demos
        chol_gram, chol_gram_inv = whitening
        nb = chol_gram.shape[0]
        self.priors = priors
        self.k = k
        self.n = n
        self.n_obs = n * obs_per_demo
        self.r, self.r_inv = np.zeros((k, k)), np.zeros((k, k))
        for d in range(n_dims):  # the block diagonals I_D ⊗ L and I_D ⊗ L⁻¹
            self.r[d * nb : (d + 1) * nb, d * nb : (d + 1) * nb] = chol_gram
            self.r_inv[d * nb : (d + 1) * nb, d * nb : (d + 1) * nb] = chol_gram_inv
        self.r_t = np.ascontiguousarray(self.r.T)
        self.logdet_b = n_dims * 2.0 * float(np.log(chol_gram.diagonal()).sum())
        self.p_bar = self.r_inv @ p / n  # mean of the p̃_i
        s_t = self.r_inv @ s @ self.r_inv.T  # Σ p̃_i p̃_iᵀ
        self.s_c = s_t - n * np.outer(self.p_bar, self.p_bar)
        self.resid_perp = yy - float(np.trace(s_t))  # Σ |ỹ_i|² − |p̃_i|²: what Φ cannot fit
        self.perp_obs = self.n_obs - n * k
        self.const = self.n_obs * _LOG_2PI
        self.psi = priors.psi_scale * (self.r_t @ self.r)
        lapack = _lapack()
        self.potrf, self.trtri, self.trtrs = lapack.dpotrf, lapack.dtrtri, lapack.dtrtrs

    def whiten(self, start: _EMStart) -> _Theta:
        return self.r_t @ start.mean, self.r_t @ start.cov @ self.r, start.noise

    def unwhiten(self, theta: _Theta) -> tuple[np.ndarray, np.ndarray, float]:
        mu, sig, noise = theta
        cov = self.r_inv.T @ (0.5 * (sig + sig.T)) @ self.r_inv
        return self.r_inv.T @ mu, 0.5 * (cov + cov.T), noise

    def evaluate(
        self, theta: _Theta, strict: bool, objective: bool = True
    ) -> tuple[float, _Theta] | None:
        """The objective at ``theta`` (NaN when not ``objective``) and the EM update of
        ``theta``.

        A ``theta`` that is no valid parameter (``Σ̃`` or ``M`` not positive definite, or
        ``σ² ≤ 0``, as an extrapolated iterate may be) raises :class:`InputError` when
        ``strict``, else gives ``None``; without ``objective``, only ``M`` and ``σ²`` are
        checked (the update needs no more).
        """
        mu, sig, noise = theta
        k, n = self.k, self.n
        m = sig.copy()
        m.ravel()[:: k + 1] += noise  # M = Σ̃ + σ² I (a view of the diagonal)
        chol_m, info_m = self.potrf(m, lower=1, clean=1, overwrite_a=1)
        chol_s, info_s = self.potrf(sig, lower=1, clean=1) if objective else (None, 0)
        if info_s != 0 or info_m != 0 or not noise > 0:
            if not strict:
                return None
            what = "the weight covariance" if info_s != 0 else "a posterior precision"
            raise InputError(
                f"{what} is not positive definite (EM lost precision: are the demonstrations "
                "degenerate, e.g. all identical?)"
            )
        logdet_m = 2.0 * float(np.log(chol_m.diagonal()).sum())
        # Zero upper triangles (``clean``) stay zero in the triangular inverse W = L_M⁻¹.
        w_m, _ = self.trtri(chol_m, lower=1, overwrite_c=1)
        m_inv = w_m.T.dot(w_m)
        s_c = self.s_c
        dev = self.p_bar - mu
        m_dev = m_inv.dot(dev)
        y = m_inv.dot(s_c)
        priors = self.priors
        value = math.nan
        if objective:
            quad = float(np.vdot(m_inv, s_c)) + n * float(dev.dot(m_dev))  # Σ_i |p̃_i − μ̃|²_M⁻¹
            loglik = -0.5 * (
                self.const
                + n * logdet_m
                + quad
                + self.perp_obs * math.log(noise)
                + self.resid_perp / noise
            )
            logdet_cov = 2.0 * float(np.log(chol_s.diagonal()).sum()) - self.logdet_b  # log|Σ_w|
            # tr(Σ_w⁻¹) = tr(R Σ̃⁻¹ Rᵀ) = |L_Σ̃⁻¹ Rᵀ|²_F
            x, _ = self.trtrs(chol_s, self.r_t, lower=1)
            trace_psi = priors.psi_scale * float(np.vdot(x, x))
            value = loglik + priors.log_prior(logdet_cov, trace_psi, noise)

        # M-step with the gain Γ = Σ̃ M⁻¹ = I − σ² M⁻¹:  Σ_i m̃_i = n (μ̃ + Γ (p̄ − μ̃)), the
        # scatter of the m̃_i is Γ S_c Γ, the posterior covariance Ã = σ² Γ (trace
        # k σ² − σ⁴ |W|²_F), and E|ỹ_i − Φ w_i|² sums to the unfitted part plus
        # σ⁴ tr(M⁻² Σ (p̃_i − μ̃)(p̃_i − μ̃)ᵀ) plus n tr Ã.
        sq = noise * noise
        new_mu = self.p_bar - noise * m_dev  # μ̃ + Γ (p̄ − μ̃)
        sse = (
            self.resid_perp
            + sq * (float(np.vdot(m_inv, y)) + n * float(m_dev.dot(m_dev)))
            + n * (k * noise - sq * float(np.vdot(w_m, w_m)))
        )
        # Γ S_c Γ + n Ã = (Γ S_c + n σ² I) Γ, and Γ S_c = S_c − σ² M⁻¹ S_c.
        h = s_c - noise * y
        h.ravel()[:: k + 1] += n * noise
        # Only the lower triangle of Σ̃ is read (by potrf) until ``unwhiten`` symmetrizes it.
        new_sig = priors.covariance(self.psi, h - noise * h.dot(m_inv), n)
        return value, (new_mu, new_sig, priors.noise(sse, self.n_obs))


def _plain_em(
    evaluate: Callable[[Any, bool], tuple[float, Any] | None],
    theta: Any,
    n_obs: float,
    max_iter: int,
    tol: float,
) -> tuple[Any, list[float], bool, int, float]:
    """EM iterations ``θ ← F(θ)`` until :func:`_converged`; returns what :func:`_squarem`
    does: the last iterate, the objective at every iterate, whether ``tol`` stopped it, the
    steps and the last change."""
    objective: list[float] = []
    for _ in range(max_iter):
        value, update = evaluate(theta, True)
        objective.append(value)
        if _converged(objective, n_obs, tol):
            break
        theta = update
    else:
        return theta, objective, False, len(objective), _last_change(objective, n_obs)
    return theta, objective, True, len(objective), _last_change(objective, n_obs)


def _squarem(
    evaluate: Callable[..., tuple[float, Any] | None],
    theta: Any,
    n_obs: float,
    max_iter: int,
    tol: float,
) -> tuple[Any, list[float], bool, int, float]:
    """EM accelerated by SQUAREM (Varadhan & Roland 2008, scheme S3, with the adaptive step
    bound and the monotonicity safeguard of their R package).

    A cycle takes two EM steps ``θ₁ = F(θ₀)``, ``θ₂ = F(θ₁)``, extrapolates along
    ``r = θ₁ − θ₀`` and ``v = θ₂ − 2θ₁ + θ₀`` to ``θ′ = θ₀ + 2αr + α²v`` with
    ``α = |r| / |v|`` clipped to ``[1, α_max]``, and keeps ``F(θ′)`` if it is a valid parameter
    whose objective is not below that of ``θ₀``; otherwise it falls back to ``θ₂`` (plain EM,
    which never decreases the objective), and ``α_max`` shrinks fourfold if the step had used
    it.  ``α_max`` starts at 1 and grows fourfold whenever a cycle's ``α`` reached it.  ``θ`` is
    a tuple of arrays and floats; ``evaluate(θ, strict, objective=True)`` gives the objective
    at ``θ`` (needed unless ``objective`` is false) and ``F(θ)``, or ``None`` for an invalid
    ``θ`` when not ``strict``.

    The stopping rule is plain EM's (:func:`_converged`): every cycle starts with an EM step,
    and when that step improves the objective by less than ``tol`` nats per scalar observation
    the iteration stops at its result.

    Returns
    -------
    theta, objective (at the start and after every cycle), converged, steps (``evaluate``
    calls: ``max_iter`` unless converged first), final change (the last first-step
    improvement, per observation).
    """
    value, t1 = evaluate(theta, True)
    objective, steps, alpha_max, change = [value], 1, 1.0, float("inf")
    while steps < max_iter:
        value_1, t2 = evaluate(t1, True)
        steps += 1
        change = (value_1 - value) / n_obs
        if change < tol or steps == max_iter:  # converged, or no budget left for a cycle
            objective.append(value_1)
            return t1, objective, change < tol, steps, change
        r = [a - b for a, b in zip(t1, theta)]
        v = [a - 2.0 * b + c for a, b, c in zip(t2, t1, theta)]
        r_norm = math.sqrt(sum(float(np.vdot(x, x)) for x in r))
        v_norm = math.sqrt(sum(float(np.vdot(x, x)) for x in v))
        alpha = min(alpha_max, max(1.0, r_norm / v_norm)) if v_norm > 0 else 1.0
        accepted = None
        if alpha > 1.0 and steps + 3 <= max_iter:  # θ′, F(θ′), and θ₂ if rejected
            trial = tuple(
                a + (2.0 * alpha) * b + (alpha * alpha) * c for a, b, c in zip(theta, r, v)
            )
            out = evaluate(trial, False, False)  # its F only: no objective needed
            steps += 1
            if out is not None:
                stabilized = out[1]
                out = evaluate(stabilized, False)
                steps += 1
                if out is not None and out[0] >= value:
                    accepted = stabilized, out
            if accepted is None:
                if alpha == alpha_max:
                    alpha_max = max(1.0, alpha_max / 4.0)
                alpha = 1.0
        if alpha == alpha_max:
            alpha_max *= 4.0
        if accepted is None:  # plain EM: θ₂
            accepted = t2, evaluate(t2, True)
            steps += 1
        theta, (value, t1) = accepted
        objective.append(value)
    return theta, objective, False, steps, change


# ---------------------------------------------------------------------------------------------
# ProMP with EM


class ProMP:
    """ProMP learned by MAP Expectation-Maximization, conditioned by Gaussian conditioning.

    The fit is scale-free: demonstrations are centred on their mean position and divided by
    their spread ``s`` (the root-mean-square distance of all samples from that mean, per
    coordinate) before EM, and the priors are stated relative to ``s²``.  Fitting data scaled
    by any factor therefore gives the same trajectories scaled by that factor (metres or
    millimetres alike), and translating the data translates the fit.

    Parameters
    ----------
    n_dims : int
        Dimensions of the movement (3 for a tool position).
    n_basis : int
        Basis functions per dimension (paper: 10).
    width : float or None
        Basis width, see :class:`NormalizedGaussianBasis`.
    max_iter : int
        Largest number of EM steps.
    tol : float
        Stop when the objective improves by less than ``tol`` nats per scalar observation in
        one iteration (scale-free, like scikit-learn's per-sample criterion for mixtures).  A fit
        that reaches ``max_iter`` first is flagged (``converged_``) and warned about.
    prior_weight_scale : float
        Scale of the inverse-Wishart prior on ``Σ_w`` relative to the data: with no data the
        prior's mode is ``prior_weight_scale · s² · I``.  The default 2e-3 is (1 mm)² for
        retractions spread over about 22 mm (the simulated datasets'), which keeps the
        covariance of 30 strongly correlated weights positive definite without visibly
        widening it.
    prior_dof : float or None
        Degrees of freedom ``ν_0`` of that prior; ``None`` takes ``K + 2``, the weakest prior
        with a finite mean.
    prior_noise_scale : float
        Prior guess of the observation noise ``σ²`` relative to ``s²`` (default 2e-5, about
        (0.1 mm)² for the same data).
    prior_noise_count : float
        How many observations that guess is worth (inverse-gamma prior).
    acceleration : {"squarem", None}
        ``"squarem"`` (default): when all demonstrations share one sampling, EM is accelerated
        by SQUAREM [3]_, which extrapolates along the last two EM steps and keeps the result
        only if it does not lower the objective.  EM on few demonstrations crawls along weakly
        determined directions of ``Σ_w``; SQUAREM needs about half the steps to stop and stops
        nearer the optimum.  The stopping rule is the same (an EM step gaining less than
        ``tol``).  Demonstrations of several samplings run plain EM either way (its iterates,
        and so every model trained on exact times, are unchanged).  ``None``: plain EM.

    Attributes
    ----------
    mean_ : ndarray, shape (K,)
    cov_ : ndarray, shape (K, K)
    noise_var_ : float
    data_var_ : float
        ``s²`` of the demonstrations the ProMP was fitted on (their units squared).
    objective_ : ndarray, shape (n_iterates,)
        Log-likelihood of the demonstrations plus the log prior (without normalising
        constants) at every EM iterate (with SQUAREM: the start and the iterate kept by each
        cycle), in the data's units; it never decreases.
    n_iter_ : int
        EM steps computed (E-step, objective, M-step), extrapolated ones included; at most
        ``max_iter``.
    converged_ : bool
        Whether EM stopped by ``tol`` before ``max_iter``.
    final_change_ : float
        The last improvement of the objective, nats per scalar observation.
    n_groups_ : int
        Distinct phase samplings found (demonstrations sharing one share a Gram matrix).

    References
    ----------
    .. [1] Paraschos, A., Daniel, C., Peters, J., Neumann, G. (2013). Probabilistic movement
       primitives. Advances in Neural Information Processing Systems 26 (paper ref. [26]).
    .. [2] Gomez-Gonzalez, S., Neumann, G., Schölkopf, B., Peters, J. (2016). Using
       probabilistic movement primitives for striking movements. IEEE-RAS Humanoids
       (paper ref. [28]): the EM algorithm with an inverse-Wishart prior.
    .. [3] Varadhan, R., Roland, C. (2008). Simple and globally convergent methods for
       accelerating the convergence of any EM algorithm. Scandinavian Journal of Statistics
       35(2), 335-353.
    """

    def __init__(
        self,
        n_dims: int = 3,
        n_basis: int = 10,
        width: float | None = None,
        *,
        max_iter: int = 100,
        tol: float = 1e-4,
        prior_weight_scale: float = 2e-3,
        prior_dof: float | None = None,
        prior_noise_scale: float = 2e-5,
        prior_noise_count: float = 1.0,
        acceleration: str | None = "squarem",
    ) -> None:
        if acceleration not in ACCELERATIONS:
            raise InputError(
                f"acceleration: expected one of {list(ACCELERATIONS)}, got {acceleration!r}"
            )
        if not isinstance(n_dims, int | np.integer) or n_dims < 1:
            raise InputError(f"n_dims: expected a positive integer, got {n_dims!r}")
        if not isinstance(max_iter, int | np.integer) or max_iter < 1:
            raise InputError(f"max_iter: expected a positive integer, got {max_iter!r}")
        for name, value in (("tol", tol), ("prior_noise_count", prior_noise_count)):
            if not (_is_real(value) and value >= 0):
                raise InputError(f"{name}: expected a number >= 0, got {value!r}")
        for name, value in (
            ("prior_weight_scale", prior_weight_scale),
            ("prior_noise_scale", prior_noise_scale),
        ):
            if not (_is_real(value) and value > 0):
                raise InputError(f"{name}: expected a number > 0, got {value!r}")
        self.basis = NormalizedGaussianBasis(int(n_basis), width)
        self.n_dims = int(n_dims)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.prior_weight_scale = float(prior_weight_scale)
        k = self.n_weights
        if prior_dof is not None and not (_is_real(prior_dof) and prior_dof > k - 1):
            raise InputError(f"prior_dof: expected a number > K - 1 = {k - 1}, got {prior_dof!r}")
        self.prior_dof = float(k + 2 if prior_dof is None else prior_dof)
        self.prior_noise_scale = float(prior_noise_scale)
        self.prior_noise_count = float(prior_noise_count)
        self.acceleration = acceleration

    # -- parameters ---------------------------------------------------------------------------

    @property
    def n_basis(self) -> int:
        return self.basis.n_basis

    @property
    def n_weights(self) -> int:
        """``K = n_dims · n_basis``."""
        return self.n_dims * self.basis.n_basis

    @property
    def is_fitted(self) -> bool:
        return hasattr(self, "mean_")

    def _check_fitted(self) -> None:
        if not self.is_fitted:
            raise InputError("this ProMP is not fitted yet; call fit() or load one")

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments, JSON-ready."""
        return {
            "n_dims": self.n_dims,
            "n_basis": self.basis.n_basis,
            "width": self.basis.width,
            "max_iter": self.max_iter,
            "tol": self.tol,
            "prior_weight_scale": self.prior_weight_scale,
            "prior_dof": self.prior_dof,
            "prior_noise_scale": self.prior_noise_scale,
            "prior_noise_count": self.prior_noise_count,
            "acceleration": self.acceleration,
        }

    def get_state(self) -> dict[str, np.ndarray]:
        """Fitted arrays (copies): ``mean``, ``cov``, ``noise_var``, ``data_var``,
        ``objective``."""
        self._check_fitted()
        return {
            "mean": self.mean_.copy(),
            "cov": self.cov_.copy(),
            "noise_var": np.array([self.noise_var_]),
            "data_var": np.array([self.data_var_]),
            "objective": self.objective_.copy(),
        }

    @classmethod
    def from_state(cls, params: dict[str, Any], state: dict[str, np.ndarray]) -> ProMP:
        """Rebuild a fitted ProMP from :meth:`get_params` and :meth:`get_state` output."""
        promp = cls(**params)
        k = promp.n_weights
        mean = np.array(state["mean"], dtype=float)
        cov = np.array(state["cov"], dtype=float)
        if mean.shape != (k,) or cov.shape != (k, k):
            raise InputError(
                f"ProMP state: expected mean ({k},) and cov ({k}, {k}), got {mean.shape} and "
                f"{cov.shape}"
            )
        promp.mean_, promp.cov_ = mean, cov
        promp.noise_var_ = float(np.asarray(state["noise_var"]).reshape(-1)[0])
        promp.data_var_ = float(np.asarray(state.get("data_var", [np.nan])).reshape(-1)[0])
        promp.objective_ = np.array(state.get("objective", np.zeros(0)), dtype=float)
        promp.n_iter_ = int(promp.objective_.size)
        promp.converged_ = True
        promp.final_change_ = float("nan")
        return promp

    @property
    def distribution(self) -> WeightDistribution:
        """The learned (prior) weight distribution."""
        self._check_fitted()
        return WeightDistribution(self.mean_, self.cov_, self.basis, self.n_dims)

    # -- learning -----------------------------------------------------------------------------

    def _statistics(self, trajectories: Any, times: Any, n_phases: int | None) -> _EMStatistics:
        """Group the demonstrations by phase sampling and reduce them to EM's statistics.

        One pass over the data per group gives the raw sums ``Σ y``, ``Σ |y|²`` and
        ``vec(ΦᵀY_i)``; centring and scaling are applied to those sums afterwards (the centre
        c moves ``vec(ΦᵀY_i)`` by ``c ⊗ Φᵀ1``), so the data are never copied to be centred.
        """
        blocks = _demonstration_blocks(trajectories, times, self.n_dims, n_phases)
        k, d = self.n_weights, self.n_dims
        n_demos = sum(b.index.size for b in blocks)
        raw: list[_GroupSums] = []
        for block in blocks:
            for members, z in _group_phases(block.phases, PHASE_TOLERANCE):
                whole = members.size == block.index.size
                y = block.values if whole else block.values[members]
                n_g, t_len = y.shape[:2]
                phi = self.basis(z)  # (T, n)
                # vec(Φᵀ Y_i), dimension-major: one matrix product of the (n_g·D, T) rows.
                proj = (np.swapaxes(y, 1, 2).reshape(-1, t_len) @ phi).reshape(n_g, k)
                raw.append(
                    _GroupSums(
                        index=block.index[members],
                        t_len=t_len,
                        phi=phi,
                        # Σ_t y_t = Σ_j (Φᵀ Y)_j: the normalized basis sums to one at every t.
                        sum_y=proj.reshape(n_g, d, -1).sum(axis=(0, 2)),
                        sum_sq=block.sum_sq if whole else float(np.vdot(y, y)),
                        proj=proj,
                    )
                )
        count = sum(r.index.size * r.t_len for r in raw)
        centre = sum(r.sum_y for r in raw) / count
        data_var = max(0.0, (sum(r.sum_sq for r in raw) / count - float(centre @ centre)) / d)
        # Constant data carry no scale; keep their units (the priors are then absolute).
        scale = float(np.sqrt(data_var)) if data_var > 0 else 1.0
        proj = np.empty((n_demos, k))
        group = np.empty(n_demos, dtype=np.intp)
        yy = np.empty(len(raw))
        for g, r in enumerate(raw):
            shift = np.outer(centre, r.phi.sum(axis=0)).ravel()  # c ⊗ Φᵀ1
            proj[r.index] = (r.proj - shift) * (1.0 / scale)
            group[r.index] = g
            n_samples = r.index.size * r.t_len
            centred_sq = r.sum_sq - 2.0 * float(centre @ r.sum_y) + n_samples * (centre @ centre)
            yy[g] = centred_sq / scale**2
        return _EMStatistics(
            np.stack([r.phi.T @ r.phi for r in raw]),
            proj,
            group,
            np.array([r.index.size for r in raw], dtype=float),
            np.array([r.t_len * d for r in raw], dtype=float),
            yy,
            centre,
            scale,
            data_var,
        )

    def _block_diag(self, gram: np.ndarray) -> np.ndarray:
        """``I_D ⊗ G`` for a stack of (n, n) Gram matrices → (G, K, K)."""
        n, k = self.basis.n_basis, self.n_weights
        out = np.zeros((gram.shape[0], k, k))
        for d in range(self.n_dims):
            out[:, d * n : (d + 1) * n, d * n : (d + 1) * n] = gram
        return out

    def fit(
        self,
        trajectories: Sequence[np.ndarray] | np.ndarray,
        times: Sequence[np.ndarray] | np.ndarray | None = None,
        *,
        n_phases: int | None = None,
    ) -> ProMP:
        """Learn ``μ_w``, ``Σ_w`` and ``σ²`` by MAP-EM.

        The model is ``w_i ~ N(μ_w, Σ_w)``, ``y_i = Ψ_i w_i + ε``, ``ε ~ N(0, σ² I)``, with an
        inverse-Wishart prior on ``Σ_w`` and an inverse-gamma prior on ``σ²`` (flat on
        ``μ_w``).  The E-step gives the posterior ``N(m_i, S_i)`` of each demonstration's
        weights, the M-step the maximizers of the expected log posterior.  Demonstrations
        recorded at the same phases (within :data:`PHASE_TOLERANCE`) share ``S_i``, so both
        steps run on per-group sums of the data (``Σ_i vec(ΦᵀY_i)`` and its outer products):
        an iteration costs the same for 6 or 6000 demonstrations of one sampling.  The
        objective (``objective_``) is evaluated in closed form with the Woodbury identity.
        When all demonstrations share one sampling (equal sampling, or ``n_phases``), the
        same EM runs in whitened weights, where the basis is orthonormal and a step needs two
        30 × 30 Cholesky factors (see ``_WhitenedEM``): without acceleration its iterates are
        those of the general path to rounding; with SQUAREM (the default) it stops in fewer
        steps, nearer the optimum (see ``acceleration``).

        Parameters
        ----------
        trajectories : sequence of ndarray, each of shape (T_i, D), or ndarray (N, T, D)
            Demonstrations; lengths may differ.
        times : sequence of ndarray, each of shape (T_i,), or ndarray (N, T), optional
            Sampling times of each demonstration (mapped to the phase by
            :func:`phase_from_time`); ``None`` assumes equally spaced samples.
        n_phases : int, optional
            Resample every demonstration at this many equally spaced phases (linear
            interpolation) before fitting: one sampling for all, so demonstrations of many
            different lengths fit as fast as equal ones.  ``None`` (default) fits the exact
            samples.

        Returns
        -------
        self
        """
        stats = self._statistics(trajectories, times, n_phases)
        k = self.n_weights
        priors = _MAPPriors(
            k,
            self.prior_dof,
            self.prior_weight_scale,
            self.prior_noise_count,
            self.prior_noise_scale,
        )
        n_g = stats.sizes  # (G,)
        n_obs = float((n_g * stats.obs_per_demo).sum())
        # Per-group sums of the projections and their outer products: all EM needs.
        if n_g.size == 1:
            p_sum, s_sum = stats.proj.sum(axis=0)[None], (stats.proj.T @ stats.proj)[None]
        else:
            members = [np.flatnonzero(stats.group == g) for g in range(n_g.size)]
            p_sum = np.stack([stats.proj[idx].sum(axis=0) for idx in members])  # (G, K)
            s_sum = np.stack([stats.proj[idx].T @ stats.proj[idx] for idx in members])
        big_g = self._block_diag(stats.gram)  # (G, K, K)
        start = _initial_parameters(priors, big_g, p_sum, s_sum, stats.yy, n_g, n_obs)
        whitening = _whitening(stats.gram[0]) if n_g.size == 1 else None
        if whitening is not None:
            em = _WhitenedEM(
                priors,
                whitening,
                self.n_dims,
                p_sum[0],
                s_sum[0],
                float(stats.yy[0]),
                float(n_g[0]),
                float(stats.obs_per_demo[0]),
            )
            run = _squarem if self.acceleration == "squarem" else _plain_em
            theta, objective, converged, n_iter, change = run(
                em.evaluate, em.whiten(start), n_obs, self.max_iter, self.tol
            )
            mean, cov, noise = em.unwhiten(theta)
        else:
            mean, cov, noise, objective, converged = _em_grouped(
                priors,
                big_g,
                p_sum,
                s_sum,
                stats.yy,
                n_g,
                stats.obs_per_demo,
                start,
                self.max_iter,
                self.tol,
            )
            n_iter, change = len(objective), _last_change(objective, n_obs)
        dof_term = priors.dof_term
        a0 = priors.a0

        # Back to the data's units: y = s ỹ + centre, and a constant offset is the weight
        # vector centre ⊗ 1 because the normalized basis sums to one at every phase.
        s, s2 = stats.scale, stats.scale**2
        self.mean_ = s * mean + np.repeat(stats.centre, self.n_basis)
        self.cov_ = s2 * cov
        self.noise_var_ = float(s2 * noise)
        self.data_var_ = stats.data_var
        self.prior_weight_var_ = self.prior_weight_scale * s2
        self.prior_noise_var_ = self.prior_noise_scale * s2
        # The objective in the data's units differs by the change of variables only (a
        # constant): −n_obs log s for the likelihood, and the priors' terms in log s.
        shift = -np.log(s) * (n_obs + dof_term * k + 2 * (a0 + 1))
        self.objective_ = np.asarray(objective) + shift
        self.n_iter_ = n_iter
        self.converged_ = converged
        self.final_change_ = float(change)
        self.n_groups_ = int(n_g.size)
        if not converged:
            warnings.warn(
                f"ProMP EM did not converge in max_iter={self.max_iter} iterations (last change "
                f"{self.final_change_:.2g} nats per observation, tol {self.tol:g}); raise max_iter "
                "or tol",
                ConvergenceWarning,
                stacklevel=2,
            )
        return self

    def project(
        self,
        trajectories: Sequence[np.ndarray] | np.ndarray,
        times: Sequence[np.ndarray] | np.ndarray | None = None,
    ) -> np.ndarray:
        """Per-demonstration weights by regularized least squares (the prior's ridge).

        Centred and scaled like :meth:`fit`, so the ridge pulls towards the data's mean, not
        towards the origin.

        Returns
        -------
        ndarray, shape (N, K)
        """
        stats = self._statistics(trajectories, times, None)
        ridge = self.prior_noise_scale / self.prior_weight_scale
        lhs = (self._block_diag(stats.gram) + ridge * np.eye(self.n_weights))[stats.group]
        weights = np.linalg.solve(lhs, stats.proj[..., None])[..., 0]
        return stats.scale * weights + np.repeat(stats.centre, self.n_basis)

    def trajectory(self, weights: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Positions of weight vectors: (..., K) → (..., T, D)."""
        w = np.asarray(weights, dtype=float)
        if w.shape[-1:] != (self.n_weights,):
            raise InputError(f"weights: expected shape (..., {self.n_weights}), got {w.shape}")
        w = w.reshape(*w.shape[:-1], self.n_dims, self.basis.n_basis)
        return np.einsum("tn,...dn->...td", self.basis(z), w)

    # -- conditioning -------------------------------------------------------------------------

    def _conditioning_gain(
        self, phases: np.ndarray, covariances: np.ndarray | float, batch: tuple[int, ...] = ()
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Observation matrix ``H`` (MD, K), transposed gain ``Lᵀ`` (..., MD, K) and
        conditioned covariance ``Σ'`` (..., K, K) — the only place the equations live."""
        self._check_fitted()
        z = np.asarray(phases, dtype=float).reshape(-1)
        m, d = z.size, self.n_dims
        if m == 0 or not np.isfinite(z).all():
            raise InputError(
                f"phases: expected finite phases of shape (M,), got {np.shape(phases)}"
            )
        if np.ndim(covariances) == 0:
            var = float(covariances)
            if not (np.isfinite(var) and var > 0):
                raise InputError(f"covariances: expected a positive variance, got {covariances}")
            r = np.kron(np.eye(m), var * np.eye(d))
        else:
            c = np.asarray(covariances, dtype=float)
            if c.shape[-3:] != (m, d, d) or c.ndim not in (3, 4):
                raise InputError(
                    f"covariances: expected shape ({m}, {d}, {d}) or (N, {m}, {d}, {d}), got "
                    f"{c.shape}"
                )
            if c.ndim == 4 and c.shape[:1] != batch:
                raise InputError(
                    f"covariances: a batch of covariances needs values of shape (N, {m}, {d}) "
                    f"with the same N; got {c.shape} for a batch of {batch or 'none'}"
                )
            if not np.isfinite(c).all():
                raise InputError("covariances: contain NaN or inf")
            r = np.zeros((*c.shape[:-3], m * d, m * d))
            for j in range(m):
                r[..., j * d : (j + 1) * d, j * d : (j + 1) * d] = c[..., j, :, :]
        phi = self.basis(z)  # (M, n)
        # H = stack_j (I_D ⊗ φ(z_j)ᵀ): row j·D + a, column a·n + i holds φ_i(z_j).
        h = np.einsum("ab,mi->mabi", np.eye(d), phi).reshape(m * d, self.n_weights)
        hs = h @ self.cov_  # (MD, K)
        s = hs @ h.T + r  # (..., MD, MD)
        gain_t = np.linalg.solve(s, np.broadcast_to(hs, (*s.shape[:-2], *hs.shape)))
        cov = self.cov_ - np.swapaxes(gain_t, -1, -2) @ hs
        return h, gain_t, 0.5 * (cov + np.swapaxes(cov, -1, -2))

    def condition(
        self,
        phases: np.ndarray,
        values: np.ndarray,
        covariances: np.ndarray | float,
    ) -> WeightDistribution:
        """Condition the learned distribution on positions at given phases.

        Gaussian conditioning on ``y_j = Ψ(z_j) w + ε_j`` with ``ε_j ~ N(0, Σ_j)`` for all
        ``j`` jointly (Paraschos et al., 2013, Eq. 5)::

            S  = H Σ_w Hᵀ + R,   L = Σ_w Hᵀ S⁻¹
            μ' = μ_w + L (y - H μ_w),   Σ' = Σ_w - L H Σ_w

        where ``H`` stacks the ``Ψ(z_j)`` and ``R`` the ``Σ_j``.  The whole batch is done with
        matrix products, no loop over it.

        Parameters
        ----------
        phases : array_like, shape (M,)
            Where to condition, e.g. ``[0.0, 1.0]`` for start and end.
        values : array_like, shape (M, D) or (N, M, D)
            Desired positions; a leading batch dimension conditions N cases at once.
        covariances : float or array_like, shape (M, D, D) or (N, M, D, D)
            Uncertainty of each desired position; a float is an isotropic variance for all.

        Returns
        -------
        WeightDistribution
            ``mean`` of shape (K,) or (N, K); ``cov`` of shape (K, K), or (N, K, K) when the
            covariances differ per batch element.
        """
        y = self._check_values(phases, values)
        h, gain_t, cov = self._conditioning_gain(phases, covariances, y.shape[:-2])
        return self._posterior(h, gain_t, cov, y)

    def conditioner(self, phases: np.ndarray, covariances: np.ndarray | float) -> ProMPConditioner:
        """Precompute conditioning at fixed phases and uncertainties (see :meth:`condition`).

        Gain and conditioned covariance do not depend on the conditioned values, so a
        conditioner maps any batch of values to posteriors with one matrix product.
        """
        if np.ndim(covariances) == 4:
            raise InputError("covariances: a conditioner takes one set of covariances (M, D, D)")
        h, gain_t, cov = self._conditioning_gain(phases, covariances)
        return ProMPConditioner(self, np.asarray(phases, float).reshape(-1), h, gain_t, cov)

    def _check_values(self, phases: np.ndarray, values: np.ndarray) -> np.ndarray:
        m, d = np.size(phases), self.n_dims
        y = np.asarray(values, dtype=float)
        if y.shape[-2:] != (m, d) or y.ndim not in (2, 3):
            raise InputError(f"values: expected shape ({m}, {d}) or (N, {m}, {d}), got {y.shape}")
        if not np.isfinite(y).all():
            raise InputError("values: contain NaN or inf")
        return y

    def _posterior(
        self, h: np.ndarray, gain_t: np.ndarray, cov: np.ndarray, y: np.ndarray
    ) -> WeightDistribution:
        innov = y.reshape(*y.shape[:-2], -1) - h @ self.mean_
        if gain_t.ndim == 2:
            mean = self.mean_ + innov @ gain_t
        else:
            mean = self.mean_ + np.einsum("...jk,...j->...k", gain_t, innov)
        return WeightDistribution(mean, cov, self.basis, self.n_dims)


@dataclass(frozen=True, eq=False)
class ProMPConditioner:
    """Conditioning of one fitted ProMP at fixed phases and uncertainties.

    Attributes
    ----------
    promp : ProMP
    phases : ndarray, shape (M,)
    h : ndarray, shape (M·D, K)
    gain_t : ndarray, shape (M·D, K)
        Transposed gain ``Lᵀ``.
    cov : ndarray, shape (K, K)
        Conditioned covariance ``Σ'`` (the same for every value).
    """

    promp: ProMP
    phases: np.ndarray
    h: np.ndarray
    gain_t: np.ndarray
    cov: np.ndarray

    def __call__(self, values: np.ndarray) -> WeightDistribution:
        """Posterior for values of shape (M, D) or (N, M, D)."""
        y = self.promp._check_values(self.phases, values)
        return self.promp._posterior(self.h, self.gain_t, self.cov, y)

    def trajectory_map(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The posterior mean trajectory at phases ``z`` as an affine map of the values.

        ``μ' = μ_w + (y - H μ_w) Lᵀ`` is affine in ``y``, and so is ``Ψ(z) μ'``; with the
        returned ``offset`` and ``gain`` the mean trajectory of values ``y`` of shape
        (..., M, D) is ``offset + y.reshape(..., M·D) @ gain``, reshaped to (..., T, D).

        Returns
        -------
        offset : ndarray, shape (T·D,)
        gain : ndarray, shape (M·D, T·D)
        """
        promp = self.promp
        offset_w = promp.mean_ - (self.h @ promp.mean_) @ self.gain_t  # (K,)
        rows = np.vstack([offset_w, self.gain_t])  # (1 + M·D, K)
        traj = promp.trajectory(rows, z)  # (1 + M·D, T, D)
        flat = traj.reshape(traj.shape[0], -1)
        return flat[0], flat[1:]
