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

from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.errors import InputError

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
# ProMP with EM


class ProMP:
    """ProMP learned by MAP Expectation-Maximization, conditioned by Gaussian conditioning.

    Parameters
    ----------
    n_dims : int
        Dimensions of the movement (3 for a tool position).
    n_basis : int
        Basis functions per dimension (paper: 10).
    width : float or None
        Basis width, see :class:`NormalizedGaussianBasis`.
    max_iter : int
        Largest number of EM iterations.
    tol : float
        Stop when the objective improves by less than ``tol`` nats per scalar observation in
        one iteration (scale-free, like scikit-learn's per-sample criterion for mixtures).  EM
        has a long, flat tail here: on 250 demonstrations of 100 steps the default stops after
        some 20 to 30 iterations with the mean movement within 1 mm and the spread within 1 % of the
        fully converged solution (see ``benchmarks/bench_core.py``).
    prior_weight_var : float
        Scale of the inverse-Wishart prior on ``Σ_w``: with no data the prior's mode is
        ``prior_weight_var · I``.  In squared metres; the default, (1 mm)², keeps the covariance
        of 30 strongly correlated weights positive definite without visibly widening it.
    prior_dof : float or None
        Degrees of freedom ``ν_0`` of that prior; ``None`` takes ``K + 2``, the weakest prior
        with a finite mean.
    prior_noise_var : float
        Prior guess of the observation noise ``σ²`` (squared metres; default (0.1 mm)²).
    prior_noise_count : float
        How many observations that guess is worth (inverse-gamma prior).

    Attributes
    ----------
    mean_ : ndarray, shape (K,)
    cov_ : ndarray, shape (K, K)
    noise_var_ : float
    objective_ : ndarray, shape (n_iter_,)
        Log-likelihood of the demonstrations plus the log prior at every EM iterate; EM never
        decreases it.  With the priors switched off it is the plain log-likelihood.
    n_iter_ : int
    """

    def __init__(
        self,
        n_dims: int = 3,
        n_basis: int = 10,
        width: float | None = None,
        *,
        max_iter: int = 100,
        tol: float = 1e-4,
        prior_weight_var: float = 1e-6,
        prior_dof: float | None = None,
        prior_noise_var: float = 1e-8,
        prior_noise_count: float = 1.0,
    ) -> None:
        if not isinstance(n_dims, int | np.integer) or n_dims < 1:
            raise InputError(f"n_dims: expected a positive integer, got {n_dims!r}")
        if not isinstance(max_iter, int | np.integer) or max_iter < 1:
            raise InputError(f"max_iter: expected a positive integer, got {max_iter!r}")
        for name, value in (("tol", tol), ("prior_noise_count", prior_noise_count)):
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"{name}: expected a number >= 0, got {value!r}")
        for name, value in (
            ("prior_weight_var", prior_weight_var),
            ("prior_noise_var", prior_noise_var),
        ):
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a number > 0, got {value!r}")
        self.basis = NormalizedGaussianBasis(int(n_basis), width)
        self.n_dims = int(n_dims)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.prior_weight_var = float(prior_weight_var)
        k = self.n_weights
        if prior_dof is not None and not (np.isfinite(prior_dof) and prior_dof > k - 1):
            raise InputError(f"prior_dof: expected a number > K - 1 = {k - 1}, got {prior_dof!r}")
        self.prior_dof = float(k + 2 if prior_dof is None else prior_dof)
        self.prior_noise_var = float(prior_noise_var)
        self.prior_noise_count = float(prior_noise_count)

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
            "prior_weight_var": self.prior_weight_var,
            "prior_dof": self.prior_dof,
            "prior_noise_var": self.prior_noise_var,
            "prior_noise_count": self.prior_noise_count,
        }

    def get_state(self) -> dict[str, np.ndarray]:
        """Fitted arrays (copies): ``mean``, ``cov``, ``noise_var``, ``objective``."""
        self._check_fitted()
        return {
            "mean": self.mean_.copy(),
            "cov": self.cov_.copy(),
            "noise_var": np.array([self.noise_var_]),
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
        promp.objective_ = np.array(state.get("objective", np.zeros(0)), dtype=float)
        promp.n_iter_ = int(promp.objective_.size)
        return promp

    @property
    def distribution(self) -> WeightDistribution:
        """The learned (prior) weight distribution."""
        self._check_fitted()
        return WeightDistribution(self.mean_, self.cov_, self.basis, self.n_dims)

    # -- learning -----------------------------------------------------------------------------

    def _sufficient_statistics(
        self, trajectories: list[np.ndarray], times: list[np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sufficient statistics of the demonstrations for EM.

        Returns
        -------
        gram : ndarray, shape (G, n, n)
            ``ΦᵀΦ`` of each distinct phase sampling (demonstrations recorded at the same
            phases share one Gram matrix, which makes the E-step one inverse per group).
        group : ndarray of int, shape (N,)
            Which Gram matrix each demonstration uses.
        proj : ndarray, shape (N, K)
            ``vec(ΦᵀY)``, dimension-major.
        yy : ndarray, shape (N,)
            ``Σ_t |y_t|²``.
        counts : ndarray, shape (N,)
            Number of scalar observations ``T · D``.
        """
        if isinstance(trajectories, np.ndarray) and trajectories.ndim == 3:
            trajectories = list(trajectories)
        if not isinstance(trajectories, list | tuple) or len(trajectories) < 2:
            raise InputError("trajectories: expected a list of at least 2 arrays of shape (T, D)")
        if times is not None and len(times) != len(trajectories):
            raise InputError(
                f"times: expected {len(trajectories)} arrays (one per trajectory), got {len(times)}"
            )
        d = self.n_dims
        arrays: list[np.ndarray] = []
        keys: dict[bytes, int] = {}
        phases: list[np.ndarray] = []
        group = np.empty(len(trajectories), dtype=np.intp)
        for i, y in enumerate(trajectories):
            y = np.asarray(y, dtype=float)
            if y.ndim != 2 or y.shape[1] != d or y.shape[0] < 2 or not np.isfinite(y).all():
                raise InputError(
                    f"trajectories[{i}]: expected finite values of shape (T, {d}) with T >= 2, "
                    f"got shape {y.shape}"
                )
            if times is None:
                z = np.linspace(0.0, 1.0, y.shape[0])
            else:
                if np.shape(times[i]) != (y.shape[0],):
                    raise InputError(
                        f"times[{i}]: expected shape ({y.shape[0]},) like trajectories[{i}], "
                        f"got {np.shape(times[i])}"
                    )
                try:
                    z = phase_from_time(times[i])
                except InputError as exc:
                    raise InputError(f"times[{i}]: {exc}") from None
            key = z.tobytes()
            if key not in keys:
                keys[key] = len(phases)
                phases.append(z)
            group[i] = keys[key]
            arrays.append(y)
        # One basis evaluation and one stacked projection per distinct phase sampling.
        grams = np.empty((len(phases), self.basis.n_basis, self.basis.n_basis))
        proj = np.empty((len(arrays), self.n_weights))
        for g, z in enumerate(phases):
            phi = self.basis(z)
            grams[g] = phi.T @ phi
            idx = np.flatnonzero(group == g)
            ys = np.stack([arrays[i] for i in idx])  # (n_g, T, D)
            proj[idx] = np.einsum("tn,itd->idn", phi, ys).reshape(idx.size, -1)
        yy = np.array([np.einsum("td,td->", y, y) for y in arrays])
        counts = np.array([y.size for y in arrays], dtype=float)
        return grams, group, proj, yy, counts

    def _block_diag(self, gram: np.ndarray) -> np.ndarray:
        """``I_D ⊗ G`` for a stack of (n, n) Gram matrices → (G, K, K)."""
        n, k = self.basis.n_basis, self.n_weights
        out = np.zeros((gram.shape[0], k, k))
        for d in range(self.n_dims):
            out[:, d * n : (d + 1) * n, d * n : (d + 1) * n] = gram
        return out

    def fit(self, trajectories: list[np.ndarray], times: list[np.ndarray] | None = None) -> ProMP:
        """Learn ``μ_w``, ``Σ_w`` and ``σ²`` by MAP-EM.

        The model is ``w_i ~ N(μ_w, Σ_w)``, ``y_i = Ψ_i w_i + ε``, ``ε ~ N(0, σ² I)``, with an
        inverse-Wishart prior on ``Σ_w`` and an inverse-gamma prior on ``σ²`` (flat on
        ``μ_w``).  The E-step computes the posterior ``N(m_i, S_i)`` of each demonstration's
        weights, the M-step the maximizers of the expected log posterior; the objective (see
        ``objective_``) is evaluated in closed form with the Woodbury identity.

        Parameters
        ----------
        trajectories : list of ndarray, each of shape (T_i, D)
            Demonstrations; lengths may differ.
        times : list of ndarray, each of shape (T_i,), optional
            Sampling times of each demonstration (mapped to the phase by
            :func:`phase_from_time`); ``None`` assumes equally spaced samples.

        Returns
        -------
        self
        """
        gram, group, proj, yy, counts = self._sufficient_statistics(trajectories, times)
        big_g = self._block_diag(gram)  # (G, K, K)
        n_demos, k = proj.shape
        group_size = np.bincount(group, minlength=gram.shape[0]).astype(float)
        n_obs = counts.sum()
        eye = np.eye(k)
        psi0 = self.prior_weight_var * (self.prior_dof + k + 1) * eye
        a0 = 0.5 * self.prior_noise_count
        b0 = 0.5 * self.prior_noise_count * self.prior_noise_var

        members = [np.flatnonzero(group == g) for g in range(gram.shape[0])]

        def per_group(mats: np.ndarray, vecs: np.ndarray) -> np.ndarray:
            """``mats[group[i]] @ vecs[i]`` for every demonstration, shape (N, K).

            A loop over the (usually few) distinct samplings with one matrix product each,
            instead of gathering an (N, K, K) stack."""
            out = np.empty_like(vecs)
            for g, idx in enumerate(members):
                out[idx] = vecs[idx] @ mats[g].T
            return out

        # Initialise from per-demonstration MAP weights under the isotropic prior.
        ridge = self.prior_noise_var / self.prior_weight_var
        w0 = per_group(np.linalg.inv(big_g + ridge * eye), proj)
        mean = w0.mean(axis=0)
        dev = w0 - mean
        cov = (psi0 + dev.T @ dev) / (self.prior_dof + n_demos + k + 1)
        resid = (
            yy
            - 2 * np.einsum("ik,ik->i", w0, proj)
            + np.einsum("ik,ik->i", w0, per_group(big_g, w0))
        )
        noise = (2 * b0 + resid.sum()) / (2 * a0 + counts.sum() + 2)

        objective: list[float] = []
        for _ in range(self.max_iter):
            # E-step: posterior N(m_i, S_i) of each demonstration's weights; S_i depends only
            # on the demonstration's phase sampling, so it is computed once per group.
            cov_inv = np.linalg.inv(cov)
            chol = np.linalg.cholesky(cov_inv + big_g / noise)  # (G, K, K)
            post_cov_g = np.linalg.inv(chol @ np.swapaxes(chol, -1, -2))
            post_mean = per_group(post_cov_g, cov_inv @ mean + proj / noise)

            # Objective at the current parameters (Woodbury form of the marginal likelihood).
            logdet_prec = 2 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)[group]
            _, logdet_cov = np.linalg.slogdet(cov)
            g_mean = (big_g @ mean)[group]  # (N, K)
            rr = yy - 2 * proj @ mean + g_mean @ mean
            u = (proj - g_mean) / noise
            quad = rr / noise - np.einsum("ik,ik->i", u, per_group(post_cov_g, u))
            loglik = (
                -0.5
                * (
                    counts * _LOG_2PI + logdet_prec + logdet_cov + counts * np.log(noise) + quad
                ).sum()
            )
            log_prior = (
                -0.5 * (self.prior_dof + k + 1) * logdet_cov
                - 0.5 * np.trace(psi0 @ cov_inv)
                - (a0 + 1) * np.log(noise)
                - b0 / noise
            )
            objective.append(float(loglik + log_prior))
            if len(objective) > 1 and (objective[-1] - objective[-2]) / n_obs < self.tol:
                break

            # M-step.
            mean = post_mean.mean(axis=0)
            dev = post_mean - mean
            sum_post_cov = np.einsum("g,gkl->kl", group_size, post_cov_g)
            cov = (psi0 + dev.T @ dev + sum_post_cov) / (self.prior_dof + n_demos + k + 1)
            cov = 0.5 * (cov + cov.T)
            trace_gs = np.einsum("gkl,glk->g", big_g, post_cov_g)[group]
            sse = (
                yy
                - 2 * np.einsum("ik,ik->i", post_mean, proj)
                + np.einsum("ik,ik->i", post_mean, per_group(big_g, post_mean))
                + trace_gs
            )
            noise = (2 * b0 + sse.sum()) / (2 * a0 + counts.sum() + 2)

        self.mean_, self.cov_, self.noise_var_ = mean, cov, float(noise)
        self.objective_ = np.asarray(objective)
        self.n_iter_ = len(objective)
        return self

    def project(
        self, trajectories: list[np.ndarray], times: list[np.ndarray] | None = None
    ) -> np.ndarray:
        """Per-demonstration weights by regularized least squares (the prior's ridge).

        Returns
        -------
        ndarray, shape (N, K)
        """
        gram, group, proj, _, _ = self._sufficient_statistics(trajectories, times)
        ridge = self.prior_noise_var / self.prior_weight_var
        lhs = (self._block_diag(gram) + ridge * np.eye(self.n_weights))[group]
        return np.linalg.solve(lhs, proj[..., None])[..., 0]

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
