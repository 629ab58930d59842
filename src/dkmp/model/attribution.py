"""Why the network predicted this endpoint: exact integrated gradients per feature.

The paper shows a surgeon the inputs (the seven feature vectors) and the output (the trajectory)
but leaves the network between them a black box.  Integrated gradients (Sundararajan et al.,
2017, "Axiomatic attribution for deep networks", ICML) split the difference between the
predicted endpoint and that of a baseline scene (here: the mean training scene) into one
contribution per input, with **completeness**: the contributions add up to exactly
``g(f) − g(f̄)``.  For a ReLU network the integral along the straight path from the baseline is
a finite sum: the network is linear between the points where a unit switches on or off, so
:func:`integrated_gradients` finds every switch along the path and adds each piece's gradient
times its length — exact up to rounding, no Riemann-sum error.

The result is grouped by feature vector f1..f7 (:data:`dkmp.landmarks.FEATURE_NAMES`) and put
in a sentence a surgeon can read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp.errors import InputError
from dkmp.landmarks import FEATURE_DESCRIPTIONS, FEATURE_NAMES
from dkmp.model.endpoint import NumpyEndpointNet, Standardizer

#: Short labels of the features for sentences, in words.
FEATURE_GIST: dict[str, str] = {
    "left_from_start": "where the left end of the dissection line lies (f1)",
    "right_from_start": "where the right end of the dissection line lies (f2)",
    "next_from_start": "how far dissection has progressed to the next point (f3)",
    "grasp_from_start": "where the grasper holds the gallbladder (f4)",
    "left_from_next": "the next dissection point's place relative to the line's left end (f5)",
    "right_from_next": "the next dissection point's place relative to the line's right end (f6)",
    "grasp_from_next": "the grasp relative to the next dissection point, the tension there (f7)",
}
_AXES = (("right", "left"), ("cranially", "caudally"), ("ventrally", "dorsally"))


@dataclass(frozen=True, eq=False)
class Attribution:
    """Contributions of the inputs to one predicted endpoint (model frame, metres).

    Attributes
    ----------
    per_input : ndarray, shape (7, 3, 3)
        ``[k, c, a]``: contribution of coordinate ``c`` of feature ``f_{k+1}`` to endpoint axis
        ``a``.  Sums over ``k, c`` to ``endpoint − baseline_endpoint``.
    endpoint, baseline_endpoint : ndarray, shape (3,)
        ``g(f)`` and ``g(f̄)`` in the model frame.
    n_segments : int
        Linear pieces of positive length on the path from the baseline (a measure of how
        non-linear it was).  An earlier implementation, walking the path piece by piece,
        also counted the tiny steps it took past each switch point (about 1.4 times as many).
    """

    per_input: np.ndarray
    endpoint: np.ndarray
    baseline_endpoint: np.ndarray
    n_segments: int

    @property
    def per_feature(self) -> np.ndarray:
        """Contribution of each feature vector to each endpoint axis, shape (7, 3)."""
        return self.per_input.sum(axis=1)

    @property
    def completeness_error(self) -> float:
        """|Σ contributions − (endpoint − baseline)|, metres (rounding only)."""
        diff = self.endpoint - self.baseline_endpoint
        return float(np.abs(self.per_input.sum(axis=(0, 1)) - diff).max())

    def shares(self, axis: int) -> np.ndarray:
        """Signed share (7,) of each feature in the change along ``axis`` (sums to 1)."""
        change = self.endpoint[axis] - self.baseline_endpoint[axis]
        if change == 0:
            return np.zeros(len(FEATURE_NAMES))
        return self.per_feature[:, axis] / change

    def _clause(self, axis: int) -> tuple[str, str]:
        """How far the endpoint moves along ``axis`` against the baseline's, and the features
        that moved it most, each with its own signed contribution in millimetres (a feature
        pulling the other way is said so, instead of a share beyond 100 %)."""
        diff = self.endpoint[axis] - self.baseline_endpoint[axis]
        sign = 1.0 if diff >= 0 else -1.0
        word = _AXES[axis][0 if diff >= 0 else 1]
        mm = self.per_feature[:, axis] * 1000.0 * sign  # positive: towards ``word``
        order = np.argsort(-np.abs(mm))
        main = [int(k) for k in order[:2] if abs(mm[k]) >= 0.5] or [int(order[0])]
        reasons = "; ".join(
            f"{FEATURE_GIST[FEATURE_NAMES[k]]} {abs(mm[k]):.0f} mm "
            + (word if mm[k] >= 0 else f"the other way ({_AXES[axis][1 if diff >= 0 else 0]})")
            for k in main
        )
        return f"{abs(diff) * 1000:.0f} mm further {word}", reasons

    def sentence(self) -> str:
        """What makes this retraction differ from the average one, in words: the lateral
        direction first (it depends on where the next cut is), then the largest other change,
        each with the features that moved it most and by how many millimetres."""
        diff = self.endpoint - self.baseline_endpoint
        how, why = self._clause(0)
        text = f"The retraction goes {how} than for the average training scene: {why}."
        dominant = int(np.argmax(np.abs(diff)))
        if dominant != 0 and abs(diff[dominant]) > 2 * abs(diff[0]):
            how, why = self._clause(dominant)
            text += f" It also ends {how}: {why}."
        return text

    def to_dict(self) -> dict:
        return {
            "method": "integrated gradients (exact, piecewise linear), baseline: mean training "
            "scene",
            "per_feature": {
                name: self.per_feature[k].tolist() for k, name in enumerate(FEATURE_NAMES)
            },
            "endpoint_model_frame": self.endpoint.tolist(),
            "baseline_endpoint_model_frame": self.baseline_endpoint.tolist(),
            "sentence": self.sentence(),
            "descriptions": dict(FEATURE_DESCRIPTIONS),
            "units": "metres",
        }


def integrated_gradients(
    net: NumpyEndpointNet,
    x_scaler: Standardizer,
    y_scaler: Standardizer,
    x: np.ndarray,
    baseline: np.ndarray,
) -> Attribution:
    """Exact integrated gradients of ``g(x) = ŷ⁻¹(net(x̂(x)))`` from ``baseline`` to ``x``.

    Parameters
    ----------
    net : NumpyEndpointNet
    x_scaler, y_scaler : Standardizer
    x, baseline : ndarray, shape (21,)
        Flattened Eq. 1 features of the scene and of the baseline scene.

    Returns
    -------
    Attribution
    """
    x, x0 = np.asarray(x, float).reshape(-1), np.asarray(baseline, float).reshape(-1)
    n_in = net.config.n_inputs
    if x.shape != (n_in,) or x0.shape != (n_in,):
        raise InputError(f"features: expected {n_in} numbers, got {x.shape} and {x0.shape}")
    weights = [w.astype(np.float64) for w in net.weights_t]  # (in, out), forward order
    biases = [b.astype(np.float64) for b in net.biases]
    inv_std = 1.0 / np.asarray(x_scaler.std, float)
    y_std = np.asarray(y_scaler.std, float)
    skip_after = net.config.layers_per_block - 1
    start = (x0 - x_scaler.mean) * inv_std  # standardized input at α = 0
    delta = (x - x0) * inv_std  # its change per unit α
    alphas = _switch_points(weights, biases, start, delta)
    # ∫ ∂out/∂x̂ dα: the network is linear on each piece, (out, in) → (in, out).
    integrated = _integrated_jacobian(weights, biases, skip_after, alphas, start, delta).T
    # ∂g/∂x = diag(1/s) ∂net/∂x̂ · diag(s'); IG_i = (x_i − x0_i) ∫ ∂g/∂x_i dα.
    per_input = delta[:, None] * integrated * y_std[None, :]
    endpoint = _forward(weights, biases, skip_after, (x - x_scaler.mean) * inv_std)
    base = _forward(weights, biases, skip_after, start)
    to_world = lambda out: out * y_std + y_scaler.mean  # noqa: E731
    return Attribution(
        per_input.reshape(7, -1, per_input.shape[1]),
        to_world(endpoint),
        to_world(base),
        int(np.count_nonzero(np.diff(alphas) > 0)),
    )


#: Most linear pieces followed along one path; past them the path is cut short (a safeguard
#: for pathological weights: a trained network has a few hundred).
MAX_SEGMENTS = 100_000


def _switch_points(weights, biases, start, delta) -> np.ndarray:
    """The α in [0, 1] where a unit of the network switches on or off along
    ``start + α · delta``, sorted, with 0 and 1 (or the point :data:`MAX_SEGMENTS` stops at).

    Layer by layer: between two consecutive points already found, every layer input so far is
    linear in α, so each pre-activation of the next layer is too and crosses zero at most once,
    where its values at the two ends change sign.  The crossings become new points, where the
    pre-activations follow by linear interpolation.  One matrix product per layer for all
    points, instead of one forward pass per piece.  (The skip connection joins only at the
    head, which is linear: it adds no switch points.)
    """
    alphas = np.array([0.0, 1.0])
    h = np.stack([start, start + delta])  # the layer's input at the points
    for w, b in zip(weights[:-1], biases[:-1]):
        z = h @ w + b
        k, unit = np.nonzero(z[:-1] * z[1:] < 0)  # interval k: points k and k + 1
        if k.size:
            frac = (z[k, unit] / (z[k, unit] - z[k + 1, unit]))[:, None]
            new_alphas = alphas[k] + frac[:, 0] * (alphas[k + 1] - alphas[k])
            new_z = z[k] + frac * (z[k + 1] - z[k])
            order = np.argsort(np.concatenate([alphas, new_alphas]), kind="stable")
            order = order[: MAX_SEGMENTS + 1]
            alphas = np.concatenate([alphas, new_alphas])[order]
            z = np.concatenate([z, new_z])[order]
        h = np.maximum(z, 0.0)
    return alphas


def _integrated_jacobian(weights, biases, skip_after, alphas, start, delta) -> np.ndarray:
    """``Σ length · ∂out/∂x̂`` over the linear pieces between ``alphas``, shape (out, in).

    Each piece's on/off pattern is the one at its middle; then three rows per piece go back
    through the layers (cheaper than carrying the input directions forward), each weighted by
    its piece's length from the start so that the sum can close the last product.
    """
    head = weights[-1].T  # ∂out/∂(h2 + h1): the same for block 2's output and the skip
    total = np.zeros(head.shape)
    # Pieces in blocks of _PIECES_AT_ONCE: the memory stays bounded at MAX_SEGMENTS pieces.
    for lo in range(0, alphas.size - 1, _PIECES_AT_ONCE):
        ends = alphas[lo : lo + _PIECES_AT_ONCE + 1]
        masks = []
        h = start + (0.5 * (ends[:-1] + ends[1:]))[:, None] * delta
        for w, b in zip(weights[:-1], biases[:-1]):  # the skip joins after: no unit sees it
            z = h @ w + b
            masks.append(z > 0)
            h = np.maximum(z, 0.0)
        weighted = np.diff(ends)[:, None, None] * head  # (M, out, width)
        grad = weighted
        for i in range(len(weights) - 2, -1, -1):
            if i == skip_after:  # grad is ∂out/∂h1 through block 2; add the skip's share
                grad = grad + weighted
            grad = grad * masks[i][:, None, :]
            if i:  # one product for all pieces' rows
                grad = (grad.reshape(-1, grad.shape[2]) @ weights[i].T).reshape(grad.shape)
        total += grad.sum(axis=0)
    # The first layer's product is the same for every piece: close it once, after the sum.
    return total @ weights[0].T


#: Linear pieces taken through the backward pass at once (a few tens of MB of arrays).
_PIECES_AT_ONCE = 4096


def _forward(weights, biases, skip_after, x):
    h = x
    for i, (w, b) in enumerate(zip(weights[:-1], biases[:-1])):
        h = np.maximum(h @ w + b, 0.0)
        if i == skip_after:
            skip = h
    return (h + skip) @ weights[-1] + biases[-1]
