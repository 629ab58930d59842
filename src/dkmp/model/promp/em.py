"""MAP Expectation-Maximization for a ProMP's weight distribution, on per-group sums.

The model is ``w_i ~ N(μ_w, Σ_w)``, ``y_i = Ψ_i w_i + ε``, ``ε ~ N(0, σ² I)`` with an
inverse-Wishart prior on ``Σ_w`` and an inverse-gamma prior on ``σ²`` (Gomez-Gonzalez et al.,
2016, paper ref. [28]).  Everything here works in the centred and scaled units of
:class:`dkmp.model.promp.demos.EMStatistics`; :meth:`dkmp.model.promp.model.ProMP.fit` maps
the result back.

* :class:`MAPPriors`: the priors and the closed forms they enter (both EM paths).
* :func:`_em_grouped`: EM for any number of phase samplings (Gram matrices).
* :class:`_WhitenedEM`: the same EM map for one sampling, in whitened weights.
* :func:`_plain_em` and :func:`_squarem`: iterate an EM map, plainly or with SQUAREM.
* :func:`fit_map_em`: choose the path and run it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.model.promp.demos import EMStatistics

_LOG_2PI = float(np.log(2.0 * np.pi))

#: EM accelerations ``ProMP(acceleration=...)`` accepts: ``"squarem"`` (Varadhan & Roland
#: 2008, for one sampling) or ``None`` (plain EM).
ACCELERATIONS = ("squarem", None)


def _matvec(mats: np.ndarray, vecs: np.ndarray) -> np.ndarray:
    """``mats[g] @ vecs[g]`` for stacks (G, K, K) and (G, K) → (G, K)."""
    return (mats @ vecs[..., None])[..., 0]


def _spd_inverse(mats: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Inverses and log-determinants of symmetric positive definite matrices (G, K, K).

    A Cholesky factor and its triangular inverse per matrix (LAPACK potrf + trtri), which
    exploits the symmetry that ``np.linalg.inv`` ignores: faster for the 30 × 30 matrices of
    a ProMP (docs/performance.md), and a failed factor says the matrix is not positive definite.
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
    (importing scipy.linalg would lengthen every ``dkmp predict``; docs/performance.md)."""
    from scipy.linalg import lapack

    return lapack


# ---------------------------------------------------------------------------------------------
# MAP-EM (Gomez-Gonzalez et al., 2016) on per-group sums, in the centred and scaled units


@dataclass(frozen=True)
class MAPPriors:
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
    priors: MAPPriors,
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
    priors: MAPPriors,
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
        priors: MAPPriors,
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
# Running EM on the demonstrations' statistics


@dataclass(frozen=True, eq=False)
class EMFit:
    """What :func:`fit_map_em` found, in the centred and scaled units.

    Attributes
    ----------
    mean : ndarray, shape (K,)
    cov : ndarray, shape (K, K)
    noise : float
    objective : list of float
        The objective at every iterate (with SQUAREM: the start and the iterate each cycle
        kept).
    converged : bool
        Whether ``tol`` stopped EM before ``max_iter``.
    n_iter : int
        EM steps computed, extrapolated ones included.
    change : float
        The last improvement of the objective, nats per scalar observation.
    """

    mean: np.ndarray
    cov: np.ndarray
    noise: float
    objective: list[float]
    converged: bool
    n_iter: int
    change: float


def block_diag(gram: np.ndarray, n_dims: int) -> np.ndarray:
    """``I_D ⊗ G`` for a stack of (n, n) Gram matrices (G, n, n) → (G, K, K), ``K = D · n``."""
    n = gram.shape[-1]
    k = n_dims * n
    out = np.zeros((gram.shape[0], k, k))
    for d in range(n_dims):
        out[:, d * n : (d + 1) * n, d * n : (d + 1) * n] = gram
    return out


def _group_sums(stats: EMStatistics) -> tuple[np.ndarray, np.ndarray]:
    """Per sampling group, ``Σ p_i`` (G, K) and ``Σ p_i p_iᵀ`` (G, K, K) of the projections
    ``p_i = vec(ΦᵀỸ_i)``: all that EM needs of them."""
    proj = stats.proj
    if stats.sizes.size == 1:
        return proj.sum(axis=0)[None], (proj.T @ proj)[None]
    members = [np.flatnonzero(stats.group == g) for g in range(stats.sizes.size)]
    p_sum = np.stack([proj[idx].sum(axis=0) for idx in members])
    s_sum = np.stack([proj[idx].T @ proj[idx] for idx in members])
    return p_sum, s_sum


def fit_map_em(
    stats: EMStatistics,
    priors: MAPPriors,
    n_dims: int,
    acceleration: str | None,
    max_iter: int,
    tol: float,
) -> EMFit:
    """MAP-EM on the demonstrations' statistics, from :func:`_initial_parameters`.

    All demonstrations of one sampling, whose Gram matrix is safe to whiten with
    (:func:`_whitening`), run :class:`_WhitenedEM`, iterated by :func:`_squarem` (``acceleration
    = "squarem"``) or :func:`_plain_em` (``None``); several samplings run :func:`_em_grouped`,
    plain EM either way.  Both stop by :func:`_converged` or after ``max_iter`` steps.

    Parameters
    ----------
    stats : EMStatistics
    priors : MAPPriors
    n_dims : int
    acceleration : {"squarem", None}
    max_iter : int
    tol : float
        Nats per scalar observation.

    Returns
    -------
    EMFit
    """
    n_g = stats.sizes  # (G,)
    n_obs = stats.n_obs
    p_sum, s_sum = _group_sums(stats)
    big_g = block_diag(stats.gram, n_dims)  # (G, K, K)
    start = _initial_parameters(priors, big_g, p_sum, s_sum, stats.yy, n_g, n_obs)
    whitening = _whitening(stats.gram[0]) if n_g.size == 1 else None
    if whitening is not None:
        em = _WhitenedEM(
            priors,
            whitening,
            n_dims,
            p_sum[0],
            s_sum[0],
            float(stats.yy[0]),
            float(n_g[0]),
            float(stats.obs_per_demo[0]),
        )
        run = _squarem if acceleration == "squarem" else _plain_em
        theta, objective, converged, n_iter, change = run(
            em.evaluate, em.whiten(start), n_obs, max_iter, tol
        )
        mean, cov, noise = em.unwhiten(theta)
    else:
        mean, cov, noise, objective, converged = _em_grouped(
            priors, big_g, p_sum, s_sum, stats.yy, n_g, stats.obs_per_demo, start, max_iter, tol
        )
        n_iter, change = len(objective), _last_change(objective, n_obs)
    return EMFit(mean, cov, noise, objective, converged, n_iter, change)
