"""The ProMP itself: the learned weight distribution, EM fitting, and Gaussian conditioning.

A trajectory ``y(z)`` of ``D`` dimensions over the phase ``z ∈ [0, 1]`` is ``Ψ(z) w`` with
``Ψ(z) = I_D ⊗ φ(z)ᵀ`` and normalized Gaussian basis functions ``φ`` (Paraschos et al., 2013,
paper ref. [26]; :mod:`dkmp.model.promp.basis`).  Weights are ordered dimension-major:
``w = [w_x(1..n), w_y(1..n), w_z(1..n)]``, so ``K = D · n_basis`` (30 for the paper's 3-D,
10-basis ProMP).

* :class:`WeightDistribution`: ``w ~ N(μ, Σ)``, possibly batched, and what it implies for
  trajectories (mean, per-step covariance, samples).
* :class:`ProMP`: the prior ``N(μ_w, Σ_w)`` and noise ``σ²``, learned by MAP-EM
  (:mod:`dkmp.model.promp.em` on the statistics of :mod:`dkmp.model.promp.demos`), and
  conditioning on points (Paraschos et al., 2013, Eq. 5): the equations live in
  :meth:`ProMP._conditioning_gain` and :meth:`ProMP._posterior`, nowhere else.
* :class:`ProMPConditioner`: that conditioning precomputed at fixed phases and uncertainties.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.errors import ConvergenceWarning, InputError
from dkmp.model.promp.basis import NormalizedGaussianBasis
from dkmp.model.promp.demos import EMStatistics, em_statistics
from dkmp.model.promp.em import ACCELERATIONS, EMFit, MAPPriors, block_diag, fit_map_em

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


def _is_real(value: object) -> bool:
    """A finite real number (not a bool, not text)."""
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and bool(np.isfinite(value))
    )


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
        recorded at the same phases (within :data:`~dkmp.model.promp.demos.PHASE_TOLERANCE`)
        share ``S_i``, so both steps run on per-group sums of the data (``Σ_i vec(ΦᵀY_i)`` and
        its outer products): an iteration costs the same for 6 or 6000 demonstrations of one
        sampling.  The objective (``objective_``) is evaluated in closed form with the Woodbury
        identity.  When all demonstrations share one sampling (equal sampling, or
        ``n_phases``), the same EM runs in whitened weights, where the basis is orthonormal and
        a step needs two 30 × 30 Cholesky factors (see ``dkmp.model.promp.em._WhitenedEM``):
        without acceleration its iterates are those of the general path to rounding; with
        SQUAREM (the default) it stops in fewer steps, nearer the optimum (see
        ``acceleration``).

        The steps: :func:`~dkmp.model.promp.demos.em_statistics` reduces the demonstrations
        to centred, scaled sums; :func:`~dkmp.model.promp.em.fit_map_em` runs EM on them;
        ``_set_fitted`` maps the result back to the data's units.

        Parameters
        ----------
        trajectories : sequence of ndarray, each of shape (T_i, D), or ndarray (N, T, D)
            Demonstrations; lengths may differ.
        times : sequence of ndarray, each of shape (T_i,), or ndarray (N, T), optional
            Sampling times of each demonstration (mapped to the phase by
            :func:`~dkmp.model.promp.basis.phase_from_time`); ``None`` assumes equally spaced
            samples.
        n_phases : int, optional
            Resample every demonstration at this many equally spaced phases (linear
            interpolation) before fitting: one sampling for all, so demonstrations of many
            different lengths fit as fast as equal ones.  ``None`` (default) fits the exact
            samples.

        Returns
        -------
        self
        """
        stats = em_statistics(self.basis, self.n_dims, trajectories, times, n_phases)
        priors = self._priors()
        found = fit_map_em(stats, priors, self.n_dims, self.acceleration, self.max_iter, self.tol)
        self._set_fitted(stats, priors, found)
        if not found.converged:
            warnings.warn(
                f"ProMP EM did not converge in max_iter={self.max_iter} iterations (last change "
                f"{self.final_change_:.2g} nats per observation, tol {self.tol:g}); raise max_iter "
                "or tol",
                ConvergenceWarning,
                stacklevel=2,
            )
        return self

    def _priors(self) -> MAPPriors:
        """The MAP-EM's priors, relative to the data's spread ``s²``."""
        return MAPPriors(
            self.n_weights,
            self.prior_dof,
            self.prior_weight_scale,
            self.prior_noise_count,
            self.prior_noise_scale,
        )

    def _set_fitted(self, stats: EMStatistics, priors: MAPPriors, found: EMFit) -> None:
        """Store EM's result in the data's units (the fitted attributes ``*_``)."""
        # y = s ỹ + centre, and a constant offset is the weight vector centre ⊗ 1 because the
        # normalized basis sums to one at every phase.
        s, s2 = stats.scale, stats.scale**2
        self.mean_ = s * found.mean + np.repeat(stats.centre, self.n_basis)
        self.cov_ = s2 * found.cov
        self.noise_var_ = float(s2 * found.noise)
        self.data_var_ = stats.data_var
        self.prior_weight_var_ = self.prior_weight_scale * s2
        self.prior_noise_var_ = self.prior_noise_scale * s2
        # The objective in the data's units differs by the change of variables only (a
        # constant): −n_obs log s for the likelihood, and the priors' terms in log s.
        k = self.n_weights
        shift = -np.log(s) * (stats.n_obs + priors.dof_term * k + 2 * (priors.a0 + 1))
        self.objective_ = np.asarray(found.objective) + shift
        self.n_iter_ = found.n_iter
        self.converged_ = found.converged
        self.final_change_ = float(found.change)
        self.n_groups_ = int(stats.sizes.size)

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
        stats = em_statistics(self.basis, self.n_dims, trajectories, times, None)
        ridge = self.prior_noise_scale / self.prior_weight_scale
        lhs = (block_diag(stats.gram, self.n_dims) + ridge * np.eye(self.n_weights))[stats.group]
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
