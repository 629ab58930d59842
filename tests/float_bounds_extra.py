"""More bounds from the arithmetic, for the tests beyond ``test_policy`` (see float_bounds.py).

The same rounding model: any inner product of ``n`` terms, in any order, with or without FMA,
lies within ``γ_n Σ|terms|`` of the exact one; elementwise ``+ − × ÷ √`` are correctly rounded
(IEEE 754), so the same elementwise operations on the same numbers give the same result on any
CPU.  Each function returns a bound that no conforming evaluation exceeds (first order in the
unit roundoff ``u``), except :func:`em_drift`, an estimate whose assumption its docstring states.
"""

from __future__ import annotations

import types
from dataclasses import dataclass

import float_bounds as fb
import numpy as np
from float_bounds import U32, U64, gamma

# -- conditioning (dkmp.model.promp.model) --------------------------------------------------------


def conditioner_mean_slack(cond, values: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """:func:`float_bounds.conditioned_mean_slack` for any ``ProMPConditioner``: how far two
    float64 evaluations of its mean trajectory at ``phases`` (T,) can differ for values
    (N, M, D) with the same gain.  Returns (N, T, D)."""
    return fb.conditioned_mean_slack(types.SimpleNamespace(_conditioner=cond), values, phases)


def conditioner_weight_slack(cond, values: np.ndarray) -> np.ndarray:
    """How far two float64 evaluations of the conditioned weight mean ``μ + (y − Hμ) Lᵀ`` can
    differ for values (N, M, D) with the same gain: each term is bounded by
    ``|μ| + (|y| + |H||μ|) |Lᵀ|`` and no chain of sums is longer than ``K + M·D``, plus the
    two additions.  Returns (N, K)."""
    mu = np.abs(cond.promp.mean_)
    y = np.abs(np.asarray(values, float)).reshape(len(values), -1)
    terms = mu + (y + np.abs(cond.h) @ mu) @ np.abs(cond.gain_t)
    return 2 * gamma(cond.promp.n_weights + cond.h.shape[0] + 2, U64) * terms


# -- the scene envelope (dkmp.model.ood) and the calibrated spread (dkmp.model.uncertainty)
# -------------


def judge_score_tolerance(envelope, x: np.ndarray) -> np.ndarray:
    """How far two evaluations of :meth:`SceneEnvelope.judge` can differ in the score of
    features (N, 21) — a batch of another size, or one scene (plain floats): each whitened
    component is ``fl(x W) − m W`` (a 21-term float64 product, then a subtraction of the same
    stored ``m W``), the score its norm (21 squares summed, a square root).  Returns (N,)."""
    x = np.asarray(x, float).reshape(-1, 21)
    w = envelope.whitening
    z = x @ w - envelope.mean @ w
    dz = 2 * gamma(22, U64) * (np.abs(x) @ np.abs(w) + np.abs(z))
    score = np.sqrt(np.einsum("nk,nk->n", z, z))
    return np.sqrt(np.einsum("nk,nk->n", dz, dz)) + 2 * gamma(23, U64) * score


def spread_tolerance(policy, scores: np.ndarray, score_error: np.ndarray):
    """Bounds on how far two evaluations of the calibrated region radius and endpoint std of
    scenes inside the envelope can differ when their scores differ by at most ``score_error``:
    ``radius = q (c + s)`` (two roundings), ``std = max(end_std, radius / r)`` (one more; the
    maximum is exact and 1-Lipschitz).  Returns (radius_tol, std_tol), each (N,)."""
    cal = policy.calibration
    scores = np.asarray(scores, float)
    radius = cal.radius(scores)
    radius_tol = cal.quantile * score_error * (1 + 4 * U64) + 4 * U64 * radius
    std = cal.gaussian_std_of_radius(radius)
    return radius_tol, cal.gaussian_std_of_radius(radius_tol) * (1 + 2 * U64) + 6 * U64 * std


# -- the float64 evaluation of the plain network (dkmp.model.attribution) -------------------------


@dataclass(frozen=True)
class _Layer64(fb.Layer):
    """A layer evaluated in float64 with the float32 weights widened exactly: the evaluation
    and the float64 reference each round within ``γ_{n+1} (|h||W| + |b|)``."""

    def rounding(self, h: np.ndarray) -> np.ndarray:
        n = self.weight.shape[0] + 1
        size = np.abs(h) @ np.abs(self.exact_weight) + np.abs(self.exact_bias)
        return 2 * gamma(n, U64) * size


def _network_bound64(
    layers: list[fb.Layer], skip_after: int, x: np.ndarray, x_error: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`float_bounds.network_bound` for a float64 evaluation: the same running error
    analysis, with the skip connection's addition rounded in float64."""
    x = np.asarray(x, np.float64)
    x_error = np.broadcast_to(np.asarray(x_error, np.float64), x.shape)
    refs, bounds = [], []
    for i in range(0, len(x), 8):
        sens = fb._Sensitivity(x_error[i : i + 8])
        h = x[i : i + 8]
        for k, layer in enumerate(layers[:-1]):
            z = h @ layer.exact_weight + layer.exact_bias
            sens.linear(layer.exact_weight, layer.rounding(h))
            sens.relu(z)
            h = np.maximum(z, 0.0)
            if k == skip_after:
                skip_h, skip = h, sens.copy()
        h = h + skip_h
        sens.plus(skip)
        sens.linear(np.eye(h.shape[1]), 2 * U64 * np.abs(h))
        head = layers[-1]
        refs.append(h @ head.exact_weight + head.exact_bias)
        sens.linear(head.exact_weight, head.rounding(h))
        bounds.append(sens.bound())
    return np.concatenate(refs), np.concatenate(bounds)


def float64_plain_bound(policy, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``ŷ⁻¹(net(x̂))`` of features (N, 21) as :mod:`dkmp.model.attribution` evaluates it (float64,
    ``x̂ = (x − m) · fl(1/s)``): the reference (m) and the bound (m) on its distance to the
    exact value."""
    x64 = policy.x_scaler.transform(x)
    # Attribution's x̂ and the reference's: within 3 and 2 float64 roundings of (x − m) / s.
    x_error = 6 * U64 * np.abs(x64)
    net = policy.net
    layers = [
        _Layer64(w, b, w.astype(np.float64), b.astype(np.float64))
        for w, b in zip(net.weights_t, net.biases)
    ]
    out, bound = _network_bound64(layers, net.config.layers_per_block - 1, x64, x_error)
    std = np.abs(np.asarray(policy.y_scaler.std, np.float64))
    ref = policy.y_scaler.inverse(out)
    return ref, bound * std + 2 * U64 * (np.abs(ref) + std * bound)


# -- exact integrated gradients (dkmp.model.attribution) ------------------------------------------


@dataclass(frozen=True)
class IGBounds:
    """Bounds (7, 3, 3) on the rounding of exact integrated gradients along
    ``start + α · delta``, first order, in metres.

    Attributes
    ----------
    jacobian : ndarray
        :func:`dkmp.model.attribution.integrated_gradients`' products and sums of the pieces'
        Jacobians, given the switch points (the same for any block size): two evaluations with
        other BLAS shapes (blocks of ``_PIECES_AT_ONCE``) differ by at most twice this.
    switches : ndarray
        What its switch points' rounding adds: each misplaced by ``δα`` moves
        ``δα · |ΔJ| · |delta| · s'``.
    walk : ndarray
        The same two for the test's reference walk (``test_attribution._walk``): its products,
        its step lengths (which carry the rounding of the slopes) and its steps past a switch,
        at least 1e-12 long.
    completeness : ndarray, shape (3,)
        Bound on ``|Σ contributions − (g(x) − g(x₀))|`` per endpoint axis: ``jacobian`` and
        ``switches`` summed over the inputs, the two float64 forward passes, and the sum of
        the 63 contributions.
    n_pieces : int
    """

    jacobian: np.ndarray
    switches: np.ndarray
    walk: np.ndarray
    completeness: np.ndarray
    n_pieces: int


def _forward(w, b, h: np.ndarray, slope: np.ndarray):
    """Direct float64 forward pass of points ``h`` (N, in) with their slopes ``dh/dα``: per
    hidden layer, its input, pre-activation and their slopes, (N, ·) each."""
    out = []
    for wi, bi in zip(w[:-1], b[:-1]):
        z = h @ wi + bi
        z_slope = slope @ wi
        out.append((h, z, slope, z_slope))
        on = z > 0
        h, slope = z * on, z_slope * on
    return out


def _rounding(fw, zmax, p: int) -> list[np.ndarray]:
    """Each hidden layer's rounding at point ``p`` of a forward pass ``fw``
    (:func:`_with_unsure`): its product and, for a switch point, its interpolation (four
    roundings of numbers as large as the unit's largest pre-activation ``zmax``)."""
    return [layer[5][p] + 4 * U64 * z for layer, z in zip(fw, zmax)]


def _unit_errors(w, wa, fw, rounding, x_error, p: int, layer: int, units: np.ndarray):
    """First-order bounds on the rounding of the pre-activations ``units`` of ``layer`` at point
    ``p`` of the forward pass ``fw``, and of their slopes: every earlier layer's ``rounding``
    (and the input's ``x_error``) reaches them through the network's own Jacobian at the
    point, taken back from the units, so the weights' cancellations are seen.  A unit whose
    pre-activation lies within its crude error of zero (:func:`ig_bounds`) may take either
    branch: it enters the uncertain part with both."""
    g = np.zeros((units.size, w[layer].shape[1]))
    g[np.arange(units.size), units] = 1.0
    a = np.zeros_like(g)  # the uncertain part of the Jacobian (≥ 0)
    err = np.zeros(units.size)
    slope_err = np.zeros(units.size)
    for m in range(layer, -1, -1):
        total = np.abs(g) + a
        err += total @ rounding[m]
        n = w[m].shape[0] + 1
        slope_err += total @ (gamma(n, U64) * (np.abs(fw[m][2][p]) @ wa[m]))
        g, a = g @ w[m].T, a @ wa[m].T  # back to layer m's input
        if m:
            z, unsure = fw[m - 1][1][p], fw[m - 1][4][p]
            on = z > 0
            a = (a + unsure * np.abs(g)) * (on | unsure)
            g = g * on
    return err + (np.abs(g) + a) @ x_error, slope_err


def _output_error(w, wa, b, skip_after: int, fw, rounding, x_error, p: int) -> np.ndarray:
    """First-order bound on the rounding of the float64 network's output at point ``p`` of
    ``fw``: the head's product and the skip connection's addition, then every hidden layer's
    ``rounding`` and the input's ``x_error`` through the Jacobian (as :func:`_unit_errors`)."""
    n_hidden = len(w) - 1
    relu = [np.maximum(fw[m][1][p], 0.0) for m in range(n_hidden)]
    top = relu[-1] + relu[skip_after]
    head = w[-1].T  # (out, width)
    err = gamma(w[-1].shape[0] + 1, U64) * (np.abs(top) @ wa[-1] + np.abs(b[-1]))
    err += wa[-1].T @ (U64 * np.abs(top))  # the skip's addition
    g, a = head.copy(), np.zeros_like(head)
    for m in range(n_hidden - 1, -1, -1):
        if m == skip_after and m != n_hidden - 1:
            g = g + head
        z, unsure = fw[m][1][p], fw[m][4][p]
        on = z > 0
        a = (a + unsure * np.abs(g)) * (on | unsure)
        g = g * on
        err += (np.abs(g) + a) @ rounding[m]
        g, a = g @ w[m].T, a @ wa[m].T
    return err + (np.abs(g) + a) @ x_error


def _with_unsure(w, wa, b, fw, x_error: np.ndarray, zmax) -> list:
    """``fw`` with, per layer, which units' pre-activations lie within a crude bound of their
    rounding (absolute values through the layers) of zero, and each product's own rounding
    (``γ_{n+1}`` of its absolute terms): (h, z, slope_in, slope, unsure, product rounding)."""
    crude = x_error
    out = []
    for m, (h, z, slope_in, slope) in enumerate(fw):
        product = gamma(w[m].shape[0] + 1, U64) * (np.abs(h) @ wa[m] + np.abs(b[m]))
        crude = crude @ wa[m] + product + 4 * U64 * zmax[m]
        out.append((h, z, slope_in, slope, np.abs(z) <= crude, product))
    return out


def ig_bounds(net, x_scaler, y_scaler, x: np.ndarray, baseline: np.ndarray) -> IGBounds:
    """:class:`IGBounds` of :func:`dkmp.model.attribution.integrated_gradients` for features ``x``
    (21,) from ``baseline`` (21,), from the pieces the path takes (its own switch points and
    patterns), the network's weights and first-order bounds on the rounding of the switching
    units' pre-activations (:func:`_unit_errors`)."""
    from dkmp.model.attribution import _switch_points

    w = [a.astype(np.float64) for a in net.weights_t]
    b = [a.astype(np.float64) for a in net.biases]
    wa = [np.abs(a) for a in w]
    n_hidden = len(w) - 1
    skip_after = net.config.layers_per_block - 1
    inv_std = 1.0 / np.asarray(x_scaler.std, float)
    y_std = np.abs(np.asarray(y_scaler.std, float))
    x, x0 = np.asarray(x, float).reshape(-1), np.asarray(baseline, float).reshape(-1)
    start, delta = (x0 - x_scaler.mean) * inv_std, (x - x0) * inv_std
    alphas = _switch_points(w, b, start, delta)

    def points(a: np.ndarray):
        """The forward pass at α = ``a`` (N,), with a bound on its input's rounding (which
        covers the forward passes at the path's ends, 0 and 1, too)."""
        h = start + a[:, None] * delta
        x_error = 6 * U64 * (np.abs(start) + np.abs(a[:, None] * delta))
        return _forward(w, b, h, np.broadcast_to(delta, h.shape)), x_error

    # Every point the path computed: the largest pre-activation of each unit (what an
    # interpolated switch point's rounding scales with), the switch points and the ends.
    fw_all, all_error = points(alphas)
    zmax = [np.abs(layer[1]).max(axis=0) for layer in fw_all]
    fw_all = _with_unsure(w, wa, b, fw_all, all_error, zmax)

    # The pieces of positive length, with the patterns and slopes at their middles.
    lengths = np.diff(alphas)
    keep = lengths > 0
    lo, hi, lengths = alphas[:-1][keep], alphas[1:][keep], lengths[keep]
    n_p = len(lengths)
    fw_mid, mid_error = points(0.5 * (lo + hi))
    fw_mid = _with_unsure(w, wa, b, fw_mid, mid_error, zmax)
    masks = [layer[1] > 0 for layer in fw_mid]
    slopes = [layer[3] for layer in fw_mid]
    # A pattern at a middle that rounding might flip (a very short piece) counts its whole
    # share either way; candidates by the crude bound, then the first-order one.
    either = [mask.copy() for mask in masks]
    flip = np.zeros(n_p, bool)
    for layer in range(n_hidden):
        for p in np.flatnonzero(fw_mid[layer][4].any(axis=1)):
            near = np.flatnonzero(fw_mid[layer][4][p])
            rounding = _rounding(fw_mid, zmax, p)
            err, _ = _unit_errors(w, wa, fw_mid, rounding, mid_error[p], p, layer, near)
            unsure = near[np.abs(fw_mid[layer][1][p, near]) <= err]
            either[layer][p, unsure] = True
            flip[p] |= unsure.size > 0

    # The backward pass of each piece (the Jacobian's rows, from the head down) and the map
    # from each layer's units to the input, T_i = diag(mask_i) ∂z_i/∂x̂: a rounding in the
    # pass at layer i's units reaches the result through T_i, with its signs.
    head = w[-1].T  # (out, width): ∂out/∂(h2 + h1)
    n_out, n_in = head.shape[0], w[0].shape[0]
    weighted = lengths[:, None, None] * head  # (P, out, width)
    # Roundings in the pass, by the layer whose units they sit at: the length's product, the
    # skip's addition, each product by W_iᵀ (γ_width of its absolute terms).
    at_layer = [np.zeros((n_p, n_out, wi.shape[1])) for wi in w[:-1]]
    at_layer[n_hidden - 1] += U64 * np.abs(weighted)
    at_layer[skip_after] += U64 * np.abs(weighted)
    grad = weighted
    for i in range(n_hidden - 1, -1, -1):
        if i == skip_after:
            grad = grad + weighted
            at_layer[i] += U64 * np.abs(grad)
        grad = grad * masks[i][:, None, :]
        if i:
            at_layer[i - 1] += gamma(w[i].shape[1], U64) * (np.abs(grad) @ wa[i].T)
            grad = grad @ w[i].T
    first = grad  # (P, out, width): each piece's rows at the first layer's units
    jac = first @ w[0].T  # (P, out, in): length × the piece's Jacobian
    chain = np.zeros((n_out, n_in))
    d = np.repeat(w[0].T[:, None, :], n_p, axis=1)  # ∂z_0/∂x̂ per piece, (width, P, in)
    for i in range(n_hidden):
        if i:
            prev = masks[i - 1].T[:, :, None] * d
            d = (w[i].T @ prev.reshape(prev.shape[0], -1)).reshape(-1, n_p, n_in)
        t = masks[i].T[:, :, None] * np.abs(d)  # |T_i|, (width, P, in)
        chain += np.matmul(at_layer[i], np.swapaxes(t, 0, 1)).sum(axis=0)
    size_first = np.abs(first).sum(axis=0) @ wa[0].T  # Σ_p |rows| through |W_1ᵀ|
    # IG sums the pieces' rows at the first layer (a sum of P numbers in any order, in blocks
    # or not), then closes with one product by W_1ᵀ; the walk closes each piece, scales it by
    # its length and sums the P results.
    ig_chain = chain + (gamma(n_p, U64) + gamma(w[0].shape[1], U64)) * size_first
    walk_chain = chain + gamma(w[0].shape[1], U64) * size_first
    walk_chain += gamma(n_p + 1, U64) * np.abs(jac).sum(axis=0)
    scale = np.abs(delta)[:, None] * y_std[None, :]  # (in, out): per_input = delta J s'

    def per_input(bound_out_in: np.ndarray) -> np.ndarray:
        return (bound_out_in.T * scale).reshape(7, -1, len(y_std))

    contributions = per_input(np.abs(jac).sum(axis=0))  # ≥ |per_input|
    # A piece whose pattern rounding might flip: its whole share either way, with the
    # Jacobian's absolute values through the layers.
    flipped = np.zeros((n_out, n_in))
    if flip.any():
        g = np.broadcast_to(np.abs(head), (int(flip.sum()), *head.shape))
        g_skip = g
        for i in range(n_hidden - 1, -1, -1):
            if i == skip_after:
                g = g + g_skip
            g = (g * either[i][flip][:, None, :]) @ wa[i].T
        flipped = 2 * np.einsum("p,poi->oi", lengths[flip], g)
    jacobian = per_input(ig_chain + flipped) + 2 * U64 * contributions
    jacobian_walk = per_input(walk_chain + flipped) + 2 * U64 * contributions

    # Switch points: between consecutive pieces, the units whose pattern changes there.  A
    # switch misplaced by δα moves δα |ΔJ| of the integral; unit j switches where its
    # pre-activation crosses zero, so δα ≤ e_j / |dz_j/dα|, plus the arithmetic of α.
    at_switch = (np.flatnonzero(keep) + 1)[:-1]  # hi[k] = alphas[at_switch[k]]
    sw = np.zeros((n_out, n_in))
    sw_walk = np.zeros_like(sw)
    for k in range(n_p - 1):
        alpha = hi[k]
        rounding = None
        d_alpha = d_walk = 0.0
        for layer in range(n_hidden):
            changed = np.flatnonzero(masks[layer][k] != masks[layer][k + 1])
            if not changed.size:
                continue
            q = at_switch[k]
            if rounding is None:
                rounding = _rounding(fw_all, zmax, q)
            err, slope_err = _unit_errors(w, wa, fw_all, rounding, all_error[q], q, layer, changed)
            s = np.minimum(np.abs(slopes[layer][k]), np.abs(slopes[layer][k + 1]))[changed]
            if not (s > 0).all():
                raise ValueError("ig_bounds: a unit switches with zero slope")
            d_alpha = max(d_alpha, float(np.max(err / s)))
            # The walk steps by −z/slope from its last point, at most α back: the slope's own
            # rounding moves the step in proportion.
            d_walk = max(d_walk, float(np.max((err + alpha * slope_err) / s)))
        d_alpha += 4 * U64 * alpha
        d_walk += 4 * U64 * alpha + 1e-12  # the walk's least step past a switch
        jump = np.abs(jac[k + 1] / lengths[k + 1] - jac[k] / lengths[k])
        sw += d_alpha * jump
        sw_walk += d_walk * jump
    switches = per_input(sw)
    walk = per_input(sw_walk) + jacobian_walk

    # Completeness: the contributions' errors summed over the inputs, the two float64 forward
    # passes (at α = 0 and 1, which they see as (x0 − m)/s and (x − m)/s rounded: within a
    # few roundings of the path's ends), and the sum of the 63 contributions.
    forward_error = forward_size = 0.0
    no_interpolation = [0 * z for z in zmax]
    for q in (0, len(alphas) - 1):
        rounding = _rounding(fw_all, no_interpolation, q)
        forward_error = forward_error + _output_error(
            w, wa, b, skip_after, fw_all, rounding, all_error[q], q
        )
        top = np.maximum(fw_all[-1][1][q], 0) + np.maximum(fw_all[skip_after][1][q], 0)
        forward_size = forward_size + np.abs(top @ w[-1] + b[-1])
    completeness = (
        (jacobian + switches).sum(axis=(0, 1))
        + forward_error * y_std
        + gamma(64, U64) * contributions.sum(axis=(0, 1))
        + 4 * U64 * (forward_size * y_std + np.abs(y_scaler.mean))
    )
    return IGBounds(jacobian, switches, walk, completeness, n_p)


# -- EM (dkmp.model.promp.em) --------------------------------------------------------------------


def em_drift(fit, phases: list[np.ndarray] | None = None, steps: int | None = None) -> float:
    """Relative drift of EM's parameters (mean, covariance, noise) between two evaluations
    of ``steps`` EM steps (default ``fit.n_iter_``) of the same data, with other rounding:
    ``2 · steps · γ_K · (κ(ΦᵀΦ) + κ(Σ_w))``.

    Each step of either path (:func:`dkmp.model.promp.em._em_grouped` solves with the Gram matrices
    and inverts the weight covariance; ``_WhitenedEM`` multiplies by the Gram's Cholesky factor
    and its inverse) perturbs the iterate by at most ``γ_K κ`` of its size, ``κ`` the
    condition number of the matrices it inverts.  An estimate, not a bound: it assumes that
    EM's map does not amplify an earlier step's perturbation (near its fixed point it
    contracts), so that the perturbations add up.  ``phases`` are the samplings of the
    demonstrations (default: one of 100 equally spaced phases)."""
    if phases is None:
        phases = [np.linspace(0.0, 1.0, 100)]
    kappa_gram = 0.0
    for z in phases:
        phi = fit.basis(np.asarray(z, float))
        kappa_gram = max(kappa_gram, float(np.linalg.cond(phi.T @ phi)))
    kappa = kappa_gram + float(np.linalg.cond(fit.cov_))
    n = fit.n_iter_ if steps is None else steps
    return 2 * n * gamma(fit.n_weights, U64) * kappa


def spd_rounding(cov: np.ndarray, logdet_weight: float, quad: float) -> float:
    """Bound on the rounding of ``a log|C| + q`` evaluated through a backward-stable
    factorization of the symmetric positive definite ``C`` (n, n) — Cholesky, or the
    symmetric eigendecomposition scipy's densities use — where ``q = rᵀ B C⁻¹ r``-like terms
    total ``quad`` (≥ 0): the factors are exact for ``C + ΔC`` with
    ``‖ΔC‖₂ ≤ n γ_{n+1} ‖C‖₂`` (Higham, Thm. 10.3, and LAPACK's bound for the eigenvalues),
    which moves ``log|C|`` by at most ``‖ΔC‖ tr(C⁻¹)`` and each such term by at most
    ``‖ΔC‖ ‖C⁻¹‖`` of itself.  The numbers added at the end are the caller's to bound."""
    n = cov.shape[0]
    vals = np.linalg.eigvalsh(cov)
    if not vals[0] > 0:
        raise ValueError("spd_rounding: not positive definite")
    delta = n * gamma(n + 1, U64) * vals[-1]
    return delta * (abs(logdet_weight) * float(np.sum(1.0 / vals)) + abs(quad) / vals[0])


# -- small helpers ------------------------------------------------------------------------


def float32_image_average(c: float, taps: int, passes: int = 2) -> float:
    """Bound on how far a float32 separable resampling of a constant image ``c`` can lie from
    ``c``: each pass sums ``taps`` terms with weights normalized in float32 (each weight one
    rounding, the sum ``γ_taps``), so within ``(2 taps + 1) u`` of ``c`` relatively; and
    ``c`` itself is one float32 rounding of a quotient."""
    return ((2 * taps + 1) * passes + 1) * U32 * (1 + U32) ** 8 * abs(c)
