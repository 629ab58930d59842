"""Attribution per prediction: completeness, sensitivity to the weights, zero for ignored
inputs."""

from __future__ import annotations

import copy

import float_bounds_extra as fx
import numpy as np
import pytest
from float_bounds import U64, assert_within, endpoint_bound

from dkmp.landmarks import FEATURE_NAMES, compute_features
from dkmp.model.attribution import integrated_gradients


@pytest.fixture(scope="module")
def scenes(toy_phantom):
    return [d.landmarks for d in toy_phantom.subset("test")]


def _bounds(policy, net, x):
    """The rounding bounds of the integrated gradients of ``net`` from the mean training scene
    (tests/float_bounds_extra.py)."""
    bounds = fx.ig_bounds(net, policy.x_scaler, policy.y_scaler, x, policy.envelope.mean)
    assert np.isfinite(bounds.walk).all() and np.isfinite(bounds.completeness).all()
    return bounds


def _assert_complete(a, bounds):
    """Completeness to what the arithmetic allows: the pieces' rounding and that of the two
    forward passes (some 1e-13 m; a piece lost or counted twice moves it by its share)."""
    total = a.per_input.sum(axis=(0, 1))
    assert_within(total, a.endpoint - a.baseline_endpoint, bounds.completeness, "completeness")


def test_contributions_add_up_to_the_change_from_the_baseline(trained_policy, scenes):
    policy = trained_policy
    for pts in scenes[:5]:
        a = policy.explain(pts)
        x = compute_features(pts).reshape(1, -1)
        _assert_complete(a, _bounds(policy, policy.net, x[0]))
        assert a.per_feature.shape == (7, 3) and a.n_segments >= 1
        # The attribution's endpoint is the policy's: float64 and the float32 fast path, each
        # within its bound of the exact value, and the grasp added and taken away (float64).
        fast = policy.predict_endpoint(pts) - pts[4]
        _, fast_error = endpoint_bound(policy, pts[None])
        _, own_error = fx.float64_plain_bound(policy, x)
        shift = 4 * U64 * (np.abs(pts[4]) + np.abs(fast))
        assert_within(a.endpoint, fast, fast_error[0] + own_error[0] + shift, "endpoint")
    text = a.sentence()
    assert "mm further" in text and "average training scene" in text
    assert text.startswith("The retraction goes") and ("right" in text or "left" in text)
    # Signed millimetres per feature, never a share beyond 100 % (a feature pulling the other
    # way is said so).
    assert "%" not in text and text.count(" mm ") >= 2
    d = a.to_dict()
    assert set(d["per_feature"]) == set(FEATURE_NAMES)


def test_the_sentence_names_what_each_feature_moved_in_millimetres():
    from dkmp.model.attribution import Attribution

    per_input = np.zeros((7, 3, 3))
    per_input[5, 0, 0] = 0.014  # f6 pulls 14 mm to the right
    per_input[4, 0, 0] = -0.004  # f5 4 mm back to the left
    a = Attribution(per_input, np.array([0.010, 0.0, 0.0]), np.zeros(3), n_segments=3)
    text = a.sentence()
    assert text.startswith("The retraction goes 10 mm further right than for the average")
    assert "line's right end (f6) 14 mm right" in text
    assert "line's left end (f5) 4 mm the other way (left)" in text


def test_random_weights_give_other_attributions(trained_policy, scenes):
    net = copy.deepcopy(trained_policy.net)
    rng = np.random.default_rng(0)
    for w in net.weights_t:
        w[...] = rng.normal(0, 1 / np.sqrt(w.shape[0]), w.shape).astype(np.float32)
    x = trained_policy.predict(scenes[0]).features.reshape(-1)
    base = trained_policy.envelope.mean
    trained = integrated_gradients(
        trained_policy.net, trained_policy.x_scaler, trained_policy.y_scaler, x, base
    )
    random = integrated_gradients(net, trained_policy.x_scaler, trained_policy.y_scaler, x, base)
    _assert_complete(random, _bounds(trained_policy, net, x))
    a, b = trained.per_input.ravel(), random.per_input.ravel()
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.9


def test_an_input_the_network_ignores_gets_exactly_zero(trained_policy, scenes):
    net = copy.deepcopy(trained_policy.net)
    ignored = [12, 13, 14]  # f5 = left − next: all three coordinates
    net.weights_t[0][ignored, :] = 0.0  # (in, out): no path from these inputs
    x = trained_policy.predict(scenes[0]).features.reshape(-1)
    a = integrated_gradients(
        net, trained_policy.x_scaler, trained_policy.y_scaler, x, trained_policy.envelope.mean
    )
    # Exactly: their rows of the first layer's weights are zero, so every product that
    # reaches them is a sum of zeros.
    assert np.all(a.per_feature[4] == 0.0)
    assert np.abs(a.per_feature[[0, 1, 2, 3, 5, 6]]).sum() > 0
    _assert_complete(a, _bounds(trained_policy, net, x))


def _walk(net, x_scaler, y_scaler, x, baseline) -> np.ndarray:
    """Integrated gradients (7, 3, 3) the straightforward way, for reference: from α = 0, one
    forward pass finds the units' pattern and the next α where a unit switches; one backward
    pass gives that piece's Jacobian; step there, and again until α = 1."""
    w = [a.astype(np.float64) for a in net.weights_t]
    b = [a.astype(np.float64) for a in net.biases]
    inv_std, last = 1.0 / x_scaler.std, net.config.layers_per_block - 1
    start, delta = (baseline - x_scaler.mean) * inv_std, (x - baseline) * inv_std
    total, alpha = np.zeros((3, len(x))), 0.0
    while alpha < 1.0:
        h, step, masks = np.stack([start + alpha * delta, delta]), 1.0 - alpha, []
        for wi, bi in zip(w[:-1], b[:-1]):
            z = h @ wi
            z[0] += bi
            on = (z[0] > 0) | ((z[0] == 0) & (z[1] > 0))
            crossing = z[0] * z[1] < 0
            if crossing.any():
                step = min(step, float((-z[0, crossing] / z[1, crossing]).min()))
            h, masks = z * on, [*masks, on]
        grad = w[-1].T
        for i in range(len(masks) - 1, -1, -1):
            grad = ((grad + w[-1].T * (i == last)) * masks[i]) @ w[i].T
        step = max(step, 1e-12)  # a unit exactly at a switch: move past it
        total += min(step, 1.0 - alpha) * grad
        alpha += step
    return (delta[:, None] * total.T * y_scaler.std).reshape(7, 3, 3)


def test_equals_walking_the_path_piece_by_piece(trained_policy, scenes):
    net = copy.deepcopy(trained_policy.net)
    rng = np.random.default_rng(1)
    for w in net.weights_t:  # a second network, with other switches
        w[...] = rng.normal(0, 1.5 / np.sqrt(w.shape[0]), w.shape).astype(np.float32)
    base = trained_policy.envelope.mean
    for model in (trained_policy.net, net):
        for pts in scenes[:4]:
            x = trained_policy.predict(pts).features.reshape(-1)
            a = integrated_gradients(
                model, trained_policy.x_scaler, trained_policy.y_scaler, x, base
            )
            expected = _walk(model, trained_policy.x_scaler, trained_policy.y_scaler, x, base)
            assert a.n_segments > 10  # enough switches to test their search
            # Two float64 computations of one integral: each one's products and sums, its
            # switch points' rounding, and the walk's least step (1e-12) past a switch.
            bounds = _bounds(trained_policy, model, x)
            tol = bounds.jacobian + bounds.switches + bounds.walk
            assert_within(a.per_input, expected, tol, "integrated gradients and the walk")


def test_the_path_is_cut_after_max_segments(trained_policy, scenes, monkeypatch):
    import dkmp.model.attribution

    monkeypatch.setattr(dkmp.model.attribution, "MAX_SEGMENTS", 5)
    a = trained_policy.explain(scenes[0])
    # Not rounding: the pieces left out are missing from the sum (the full path's
    # completeness holds to some 1e-13 m, test_contributions_add_up...).
    assert a.n_segments == 5 and a.completeness_error > 1e-6


def test_pieces_through_the_backward_pass_in_blocks_give_the_same(
    trained_policy, scenes, monkeypatch
):
    """The pieces go back through the network in blocks (bounded memory): a block size that
    splits the path many times gives the same attribution."""
    import dkmp.model.attribution

    whole = trained_policy.explain(scenes[1])
    monkeypatch.setattr(dkmp.model.attribution, "_PIECES_AT_ONCE", 7)
    blocks = trained_policy.explain(scenes[1])
    assert whole.n_segments > 3 * 7  # several blocks
    # The same switch points; the products and sums in other BLAS shapes and another order.
    x = compute_features(scenes[1]).reshape(-1)
    tol = 2 * _bounds(trained_policy, trained_policy.net, x).jacobian
    assert_within(blocks.per_input, whole.per_input, tol, "blocks and the whole path")
