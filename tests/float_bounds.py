"""How far two evaluations of one computation can differ, from the arithmetic.

A test that compares two code paths (one scene and a batch, numpy and torch, folded and plain
network) must allow what any conforming CPU and BLAS may compute, not what one machine did:
OpenBLAS picks its kernels per CPU (``OPENBLAS_CORETYPE`` forces one), and a kernel may sum a
dot product in any order and fuse its multiply-adds.  The rounding model is the standard one
(Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., 2002, §3.1): an inner
product of ``n`` terms plus a bias, computed in any order, with or without FMA, lies within
``γ_{n+1} · (Σ|a_i b_i| + |c|)`` of the exact one, ``γ_n = n u / (1 − n u)``, ``u`` the unit
roundoff.

:func:`network_bound` carries those errors through the endpoint network (a running error
analysis, first order in ``u``): each layer's rounding reaches the output through the network's
own Jacobian at that input (the ReLUs' branches as the exact evaluation takes them), so the
bound sees the cancellations of the weights; a unit whose pre-activation lies within its error
of zero may take either branch, and enters with both.  For every output it returns a number no
float32 evaluation on any CPU can differ from the exact value by more, up to terms of order
``u²`` (some 1e-14 of it); two evaluations differ by at most the sum of their bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Unit roundoff of float32 and float64 (round to nearest).
U32 = 2.0**-24
U64 = 2.0**-53
#: Scenes per block of :func:`network_bound` (it keeps a Jacobian of ~1200 × 128 per scene).
_BLOCK = 8


def gamma(n: int, u: float) -> float:
    """``γ_n = n u / (1 − n u)``: the relative error bound of an ``n``-term inner product."""
    if n * u >= 1:
        raise ValueError(f"gamma: n u = {n * u} must be below 1")
    return n * u / (1.0 - n * u)


@dataclass(frozen=True)
class Layer:
    """An affine layer ``x W* + b*`` as some implementation evaluates it in float32.

    Attributes
    ----------
    weight, bias : ndarray, shapes (n_in, n_out) and (n_out,)
        The float32 numbers the implementation multiplies with.
    exact_weight, exact_bias : ndarray, same shapes, float64
        The layer of the real function both implementations stand for.  They differ from the
        float32 ones where an implementation rounded derived weights (the folded network's
        standardizers, for example).
    weight_slack, bias_slack : ndarray or float
        Bounds on how far ``exact_weight`` and ``exact_bias`` lie from the real layer:
        nonzero where they were themselves derived in float64.
    """

    weight: np.ndarray
    bias: np.ndarray
    exact_weight: np.ndarray
    exact_bias: np.ndarray
    weight_slack: np.ndarray | float = 0.0
    bias_slack: np.ndarray | float = 0.0

    def rounding(self, h: np.ndarray) -> np.ndarray:
        """Bound on ``|fl32(h W + b) − (h W* + b*)|`` for an exact input ``h`` (N, n_in), and
        on the float64 reference's own rounding: (N, n_out)."""
        n = self.weight.shape[0] + 1
        size = np.abs(h)
        return (
            gamma(n, U32) * (size @ np.abs(self.weight.astype(np.float64)) + np.abs(self.bias))
            + gamma(n, U64) * (size @ np.abs(self.exact_weight) + np.abs(self.exact_bias))
            + size @ (np.abs(self.weight - self.exact_weight) + self.weight_slack)
            + np.abs(self.bias - self.exact_bias)
            + self.bias_slack
        )


class _Sensitivity:
    """∂(current values)/∂(error sources) for a block of scenes, as a signed part ``s`` and an
    uncertain part ``a ≥ 0`` (the derivative lies within ``s ± a``), both (N, n_sources, n),
    with each source's bound in ``errors`` (N, n_sources)."""

    def __init__(self, errors: np.ndarray) -> None:
        n, width = errors.shape
        self.errors = errors
        self.s = np.broadcast_to(np.eye(width), (n, width, width)).copy()
        self.a = np.zeros_like(self.s)

    def bound(self) -> np.ndarray:
        """Bound on the current values' error (N, n)."""
        total = np.abs(self.s)
        total += self.a
        return np.matmul(self.errors[:, None, :], total)[:, 0]

    def linear(self, weight: np.ndarray, new_errors: np.ndarray) -> None:
        """Through ``x W``, then a rounding of bound ``new_errors`` (N, n_out) on the result."""
        n, k, _ = self.s.shape
        width = weight.shape[1]
        s = np.zeros((n, k + width, width))
        a = np.zeros_like(s)
        np.matmul(self.s, weight, out=s[:, :k])
        np.matmul(self.a, np.abs(weight), out=a[:, :k])
        s[:, k:] = np.eye(width)
        self.s, self.a = s, a
        self.errors = np.concatenate([self.errors, new_errors], axis=1)

    def relu(self, z: np.ndarray) -> None:
        """Through the ReLUs at pre-activations ``z`` (N, n): slope 1 where surely positive,
        0 where surely negative, either where ``|z|`` is within its error."""
        err = self.bound()
        on = (z > err)[:, None, :]
        either = (np.abs(z) <= err)[:, None, :]
        if either.any():
            self.a += either * np.abs(self.s)
            self.a *= on | either
        else:
            self.a *= on
        self.s *= on

    def plus(self, other: _Sensitivity) -> None:
        """The sum of the current values and ``other``'s (whose sources are a prefix)."""
        k = other.s.shape[1]
        self.s[:, :k] += other.s
        self.a[:, :k] += other.a

    def copy(self) -> _Sensitivity:
        out = _Sensitivity.__new__(_Sensitivity)
        out.s, out.a, out.errors = self.s.copy(), self.a.copy(), self.errors
        return out


def network_bound(
    layers: list[Layer], skip_after: int, x: np.ndarray, x_error: np.ndarray | float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The endpoint network ``head(B2(B1(x)) + B1(x))``, ReLU after every hidden layer.

    Parameters
    ----------
    layers : list of Layer
        Hidden layers in order, then the head.
    skip_after : int
        Index of the hidden layer whose output the skip connection adds after the last one.
    x : ndarray, shape (N, n_in), float64
        The exact input.
    x_error : ndarray or float
        Bound on how far the implementation's float32 input lies from ``x``.

    Returns
    -------
    reference : ndarray, shape (N, n_out)
        The network in float64 (the exact weights).
    bound : ndarray, shape (N, n_out)
        No float32 evaluation lies further than this from the exact value (first order).
    """
    x = np.asarray(x, np.float64)
    x_error = np.broadcast_to(np.asarray(x_error, np.float64), x.shape)
    blocks = [
        _network_block(layers, skip_after, x[i : i + _BLOCK], x_error[i : i + _BLOCK])
        for i in range(0, len(x), _BLOCK)
    ]
    return np.concatenate([b[0] for b in blocks]), np.concatenate([b[1] for b in blocks])


def _network_block(
    layers: list[Layer], skip_after: int, x: np.ndarray, x_error: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    sens = _Sensitivity(x_error)
    h = x
    for k, layer in enumerate(layers[:-1]):
        z = h @ layer.exact_weight + layer.exact_bias
        sens.linear(layer.exact_weight, layer.rounding(h))
        sens.relu(z)
        h = np.maximum(z, 0.0)
        if k == skip_after:
            skip_h, skip = h, sens.copy()
    h = h + skip_h
    sens.plus(skip)
    # The skip connection's one rounded addition, as a source of its own.
    sens.linear(np.eye(h.shape[1]), (U32 + U64) * np.abs(h))
    head = layers[-1]
    out = h @ head.exact_weight + head.exact_bias
    sens.linear(head.exact_weight, head.rounding(h))
    return out, sens.bound()


def plain_layers(net) -> list[Layer]:
    """:class:`dkmp.model.endpoint.NumpyEndpointNet` (and torch's module with its weights): the
    float32 weights are the exact ones."""
    return [
        Layer(w, b, w.astype(np.float64), b.astype(np.float64))
        for w, b in zip(net.weights_t, net.biases)
    ]


def standardized_bound(policy, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``net(x̂(x))`` of ``policy`` for features (N, 21), in standardized target units, as
    ``policy.net(policy.x_scaler.transform(x))`` or torch's module evaluates it: the reference
    and the bound on any float32 evaluation's distance to the exact value."""
    x64 = policy.x_scaler.transform(x)
    # The standardized input: two float64 roundings, then one to float32.
    x_error = (U32 + 2 * U64) * np.abs(x64) * (1 + U32)
    layers = plain_layers(policy.net)
    return network_bound(layers, policy.net.config.layers_per_block - 1, x64, x_error)


def plain_bound(policy, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``ŷ⁻¹(net(x̂(x)))`` of ``policy`` for features (N, 21), evaluated as
    ``policy.y_scaler.inverse(policy.net(policy.x_scaler.transform(x)))``: the reference and
    the bound (m) on any float32 evaluation's distance to the exact value."""
    out, bound = standardized_bound(policy, x)
    std = np.abs(np.asarray(policy.y_scaler.std, np.float64))
    ref = policy.y_scaler.inverse(out)
    # The inverse in float64 on a float32 output: its error scales by std, plus two roundings.
    return ref, bound * std + 2 * U64 * (np.abs(ref) + std * bound)


def folded_bound(policy, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same function as :func:`plain_bound`, evaluated as the prediction path does (the
    standardizers folded into the first and last layers, the biases as weights of a constant
    unit: ``dkmp.model.endpoint.FoldedNetwork``); the bound holds for its batch and one-scene
    paths alike."""
    fast = policy._fast_net
    net = policy.net
    s = np.asarray(policy.x_scaler.std, np.float64)
    m = np.asarray(policy.x_scaler.mean, np.float64)
    w1 = net.weights_t[0].astype(np.float64)
    exact_w = [w1 / s[:, None]] + [w.astype(np.float64) for w in net.weights_t[1:-1]]
    exact_b = [net.biases[0] - (m / s) @ w1] + [b.astype(np.float64) for b in net.biases[1:-1]]
    # The first layer's masters in float64: one quotient per weight; the bias a 21-term
    # product of rounded quotients and a subtraction.
    w_slack = U64 * np.abs(exact_w[0])
    b_slack = gamma(23, U64) * (np.abs(net.biases[0]) + np.abs(m / s) @ np.abs(w1))
    layers = []
    for k, (aug, w, b) in enumerate(zip(fast.layers, exact_w, exact_b)):
        # The folded layer holds the weights in rows [:-1] and the bias in row -1 of the
        # columns [:-1] (the last column only copies the constant unit).
        slack = (w_slack, b_slack) if k == 0 else (0.0, 0.0)
        layers.append(Layer(aug[:-1, :-1], aug[-1, :-1], w, b, *slack))
    y_std = np.asarray(policy.y_scaler.std, np.float64)
    y_mean = np.asarray(policy.y_scaler.mean, np.float64)
    head_w = net.weights_t[-1].astype(np.float64) * y_std
    head_b = net.biases[-1].astype(np.float64) * y_std + y_mean
    # After the skip connection the constant unit holds 2 and the head's bias row is halved:
    # 2 × fl(c / 2) = fl(c) exactly, so the bias is the doubled row.
    layers.append(
        Layer(
            fast.head[:-1],
            2 * fast.head[-1],
            head_w,
            head_b,
            U64 * np.abs(head_w),
            2 * U64 * (np.abs(net.biases[-1]) * y_std + np.abs(y_mean)),
        )
    )
    x_error = U32 * np.abs(x)  # the features rounded to float32
    return network_bound(layers, fast.skip_after, np.asarray(x, np.float64), x_error)


def endpoint_bound(policy, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The endpoints of scenes (N, 5, 3) in the model frame as the exact network gives them,
    and the bound (N, 3) on how far the prediction path's float32 evaluation (batched or one
    scene) can lie from them."""
    from dkmp.landmarks import compute_features

    x = compute_features(np.asarray(landmarks, float)).reshape(len(landmarks), -1)
    return folded_bound(policy, x)


def conditioned_mean_slack(policy, values: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """Bound on how far two float64 evaluations of the conditioned mean at ``phases`` (T,) can
    differ for the same values (N, 2, 3) — the conditioner's ``w' = μ + (y − Hμ) Lᵀ`` then
    ``Ψ w'``, or the precomputed affine map of the same gain: every term of either is bounded
    by ``|Ψ| (|μ| + (|y| + |H||μ|) |Lᵀ|)``, and no chain of sums is longer than
    ``K + M·D + n_basis``.  Returns (N, T, 3)."""
    cond = policy._conditioner
    promp = cond.promp
    mu = np.abs(promp.mean_)
    y = np.abs(np.asarray(values, float)).reshape(len(values), -1)
    terms = mu + (y + np.abs(cond.h) @ mu) @ np.abs(cond.gain_t)  # (N, K)
    psi = np.abs(promp.basis(np.asarray(phases, float)))  # (T, n_basis)
    d, nb = promp.n_dims, promp.basis.n_basis
    size = np.einsum("tb,ndb->ntd", psi, terms.reshape(-1, d, nb))
    chain = promp.n_weights + cond.h.shape[0] + nb
    return 3 * gamma(chain, U64) * size


def affine_mean_error(policy, end_error: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Bound on how far two evaluations of the mean trajectories at the default phases can
    differ when their endpoints differ by at most ``end_error`` (N, 3) (model frame): the map
    ``[e, g, 1] @ M`` is affine, so the endpoint's difference goes through ``|M_e|``; each
    product of 7 terms adds its float64 rounding.  ``inputs`` (N, 7) are ``[e, g, 1]``.
    Returns (N, T·3)."""
    m = np.abs(policy._mean_map)
    return end_error @ m[:3] + 2 * gamma(7, U64) * (np.abs(inputs) @ m)


def score_tolerance(envelope, x: np.ndarray) -> np.ndarray:
    """Bound on how far the envelope's two evaluations of the Mahalanobis score of features
    (N, 21) can differ: ``|(x − m) W|`` (:meth:`SceneEnvelope.scores`) and ``|x W − m W|``
    (:meth:`SceneEnvelope.judge`), each a 21-term float64 product per component."""
    x = np.asarray(x, float).reshape(-1, 21)
    w = np.abs(envelope.whitening)
    m = envelope.mean
    g = gamma(22, U64)
    dz = g * (np.abs(x) @ w + np.abs(m @ envelope.whitening)) + (g + U64) * (np.abs(x - m) @ w)
    z = (x - m) @ envelope.whitening
    score = np.sqrt(np.einsum("nk,nk->n", z, z))
    return np.sqrt(np.einsum("nk,nk->n", dz, dz)) + 2 * gamma(23, U64) * score


def assert_within(actual, desired, bound, what: str) -> None:
    """``|actual − desired| ≤ bound`` elementwise, with the worst case in the message."""
    actual, desired = np.asarray(actual, float), np.asarray(desired, float)
    diff = np.abs(actual - desired)
    bound = np.broadcast_to(np.asarray(bound, float), diff.shape)
    if not (diff <= bound).all():
        k = np.unravel_index(np.argmax(diff - bound), diff.shape)
        raise AssertionError(
            f"{what}: differ by {diff[k]:.3g} at {k}, beyond the arithmetic's bound {bound[k]:.3g}"
        )
