"""Attribution per prediction: completeness, sensitivity to the weights, zero for ignored
inputs."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dkmp.attribution import integrated_gradients
from dkmp.landmarks import FEATURE_NAMES


@pytest.fixture(scope="module")
def scenes(toy_phantom):
    return [d.landmarks for d in toy_phantom.subset("test")]


def test_contributions_add_up_to_the_change_from_the_baseline(trained_policy, scenes):
    for pts in scenes[:5]:
        a = trained_policy.explain(pts)
        change = a.endpoint - a.baseline_endpoint
        assert a.completeness_error <= 1e-6 * max(np.abs(change).max(), 1e-3)
        assert a.per_feature.shape == (7, 3) and a.n_segments >= 1
        # The attribution's endpoint is the policy's (float64 vs the float32 fast path).
        np.testing.assert_allclose(
            a.endpoint, trained_policy.predict_endpoint(pts) - pts[4], atol=1e-6
        )
    text = a.sentence()
    assert "mm further" in text and "average training scene" in text and "%" in text
    assert text.startswith("The retraction goes") and ("right" in text or "left" in text)
    d = a.to_dict()
    assert set(d["per_feature"]) == set(FEATURE_NAMES)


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
    assert random.completeness_error < 1e-6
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
    assert np.all(a.per_feature[4] == 0.0)
    assert np.abs(a.per_feature[[0, 1, 2, 3, 5, 6]]).sum() > 0
    assert a.completeness_error < 1e-6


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
            scale = np.abs(expected).max()
            np.testing.assert_allclose(a.per_input, expected, rtol=0, atol=1e-9 * scale)


def test_the_path_is_cut_after_max_segments(trained_policy, scenes, monkeypatch):
    import dkmp.attribution

    monkeypatch.setattr(dkmp.attribution, "MAX_SEGMENTS", 5)
    a = trained_policy.explain(scenes[0])
    assert a.n_segments == 5 and a.completeness_error > 1e-6


def test_pieces_through_the_backward_pass_in_blocks_give_the_same(
    trained_policy, scenes, monkeypatch
):
    """The pieces go back through the network in blocks (bounded memory): a block size that
    splits the path many times gives the same attribution."""
    import dkmp.attribution

    whole = trained_policy.explain(scenes[1])
    monkeypatch.setattr(dkmp.attribution, "_PIECES_AT_ONCE", 7)
    blocks = trained_policy.explain(scenes[1])
    assert whole.n_segments > 3 * 7  # several blocks
    scale = np.abs(whole.per_input).max()
    np.testing.assert_allclose(blocks.per_input, whole.per_input, rtol=0, atol=1e-12 * scale)
