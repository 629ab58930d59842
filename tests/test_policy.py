import json
import math

import float_bounds as fb
import numpy as np
import pytest
import torch

from dkmp.errors import InputError, ModelFileError
from dkmp.landmarks import GRASP, LEFT, RIGHT, Landmarks, compute_features
from dkmp.model.metrics import evaluate_trajectories
from dkmp.model.policy import DKMPPolicy
from dkmp.model.uncertainty import chi3_quantile


def test_network_architecture(trained_policy):
    net = trained_policy.torch_network()
    linear = net.linear_layers()
    assert len(linear) == 9  # 8 hidden layers of 128 + the output layer
    assert [lay.out_features for lay in linear[:8]] == [128] * 8
    assert linear[0].in_features == 21 and linear[-1].out_features == 3
    # The skip connection: block 2's output is added to block 1's.
    x = torch.randn(4, 21)
    h1 = net.block1(x)
    torch.testing.assert_close(net(x), net.head(net.block2(h1) + h1))


def test_numpy_forward_equals_torch(trained_policy, toy_phantom):
    x = np.stack([d.landmarks for d in toy_phantom.demos[:10]])
    feats = trained_policy.x_scaler.transform(Landmarks.from_array(x[0]).features().reshape(1, -1))
    with torch.no_grad():
        ref = trained_policy.torch_network()(torch.as_tensor(feats, dtype=torch.float32))
    # Two float32 evaluations of one network: each within its bound of the exact value.
    x = Landmarks.from_array(x[0]).features().reshape(1, -1)
    _, bound = fb.standardized_bound(trained_policy, x)
    fb.assert_within(trained_policy.net(feats), ref.numpy(), 2 * bound, "numpy and torch")


def test_folded_standardizers_equal_the_plain_network(trained_policy, toy_phantom):
    """The prediction path folds the scalers into the first and last layers: same function."""
    pts = np.stack([d.landmarks for d in toy_phantom.demos[:20]])
    x = np.stack([Landmarks.from_array(p).features().reshape(-1) for p in pts])
    policy = trained_policy
    plain = policy.y_scaler.inverse(policy.net(policy.x_scaler.transform(x)))
    folded = policy.predict_endpoint(pts) - pts[:, 4]  # grasp frame
    _, plain_error = fb.plain_bound(policy, x)
    _, folded_error = fb.folded_bound(policy, x)
    # The grasp added and taken away again: two float64 roundings of the world endpoint.
    shift = 4 * fb.U64 * (np.abs(pts[:, 4]) + np.abs(plain))
    fb.assert_within(folded, plain, plain_error + folded_error + shift, "folded and plain")


def test_beats_training_mean_on_held_out(trained_policy, toy_phantom):
    train, test = toy_phantom.subset("train"), toy_phantom.subset("test")
    pred = trained_policy.predict_endpoint(np.stack([d.landmarks for d in test]))
    true = np.stack([d.positions[-1] for d in test])
    err_net = np.linalg.norm(pred - true, axis=1).mean()
    mean_end = np.mean([d.positions[-1] for d in train], axis=0)
    err_mean = np.linalg.norm(mean_end - true, axis=1).mean()
    assert err_net < 0.6 * err_mean
    metrics = evaluate_trajectories(trained_policy.predict_trajectories(test), test)
    assert metrics.endpoint_mm == pytest.approx(
        1000
        * np.linalg.norm(trained_policy.predict_trajectories(test)[:, -1] - true, axis=1).mean()
    )
    assert metrics.success_rate >= 0.8


def test_prediction_starts_at_grasp_and_ends_at_endpoint(trained_policy, landmarks):
    pred = trained_policy.predict(landmarks)
    assert pred.mean.shape == (100, 3) and pred.cov.shape == (100, 3, 3)
    np.testing.assert_allclose(pred.mean[0], landmarks[4], atol=3e-4)
    np.testing.assert_allclose(pred.mean[-1], pred.endpoint, atol=3e-3)
    assert pred.std[50].min() > pred.std[0].max()
    # The precomputed affine map of the default phases equals conditioning + basis.
    via_basis = pred.weights.mean_trajectory(pred.phases) + pred.origin
    np.testing.assert_allclose(pred.mean, via_basis, atol=1e-12)
    batch = np.stack([landmarks, landmarks + 0.002])
    bp = trained_policy.predict(batch, n_steps=20)
    assert bp.mean.shape == (2, 20, 3)
    # The float32 network rounds a batch and a single scene differently (BLAS kernels): each
    # endpoint within its bound, carried through the conditioning's linear map.
    one = trained_policy.predict(landmarks, 20)
    phases = np.linspace(0.0, 1.0, 20)
    _, end_error = fb.endpoint_bound(trained_policy, landmarks[None])
    _, gain = trained_policy._conditioner.trajectory_map(phases)
    values = np.stack([one.start, one.endpoint - one.origin])[None]
    tol = (2 * end_error @ np.abs(gain[3:])).reshape(20, 3)
    tol += fb.conditioned_mean_slack(trained_policy, values, phases)[0]
    fb.assert_within(bp.mean[0], one.mean, tol, "a batch's mean and one scene's")
    d = pred.to_dict()
    assert len(d["trajectory"]) == 100 and set(d["features"]) >= {"grasp_from_next"}
    json.dumps(d)


def test_save_load_identical(trained_policy, tmp_path, landmarks):
    trained_policy.save(tmp_path / "m")
    loaded = DKMPPolicy.load(tmp_path / "m")
    batch = landmarks + np.random.default_rng(0).normal(0, 0.003, (5, 5, 3))
    a, b = trained_policy.predict(batch), loaded.predict(batch)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert loaded.history is not None and loaded.history.best_epoch >= 0
    with pytest.raises(Exception, match="force=True"):
        trained_policy.save(tmp_path / "m")


def test_same_seed_same_model(toy_phantom, fast_config, trained_policy, landmarks):
    again = DKMPPolicy(fast_config).fit(toy_phantom.subset("train"), toy_phantom.subset("val"))
    np.testing.assert_array_equal(
        again.predict(landmarks).mean, trained_policy.predict(landmarks).mean
    )


def test_load_errors(trained_policy, tmp_path):
    with pytest.raises(ModelFileError, match="no such directory"):
        DKMPPolicy.load(tmp_path / "nothing")
    d = tmp_path / "m"
    trained_policy.save(d)
    weights = d / "weights.safetensors"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="truncated"):
        DKMPPolicy.load(d)
    weights.write_bytes(data)
    desc = json.loads((d / "model.json").read_text())
    (d / "model.json").write_text(json.dumps({**desc, "kind": "deepmp"}))
    with pytest.raises(ModelFileError, match="expected 'dkmp-policy'"):
        DKMPPolicy.load(d)
    (d / "model.json").write_text(json.dumps({**desc, "format_version": 7}))
    with pytest.raises(ModelFileError, match="version 7"):
        DKMPPolicy.load(d)
    (d / "model.json").write_text("{ not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        DKMPPolicy.load(d)
    (d / "model.json").unlink()
    with pytest.raises(ModelFileError, match="model.json is missing"):
        DKMPPolicy.load(d)


def test_untrained_and_bad_landmarks(trained_policy):
    with pytest.raises(InputError, match="not trained"):
        DKMPPolicy().predict(np.zeros((5, 3)))
    with pytest.raises(InputError, match="'left' and 'right'"):
        trained_policy.predict(np.zeros((5, 3)))
    for call in (trained_policy.predict, trained_policy.predict_endpoint):
        with pytest.raises(InputError, match="landmarks: expected numbers of shape"):
            call([["a", "b", "c"]] * 5)
        with pytest.raises(InputError, match=r"landmarks: expected shape .* got shape \(2, 4, 3\)"):
            call(np.zeros((2, 4, 3)))


def test_prediction_moves_with_the_scene(trained_policy, landmarks):
    """In the grasp frame, shifting every landmark shifts the whole trajectory by the same."""
    shift = np.array([0.05, -0.03, 0.01])
    a, b = trained_policy.predict(landmarks), trained_policy.predict(landmarks + shift)
    # The features of the moved scene round differently in their last bits; each endpoint
    # lies within its bound of its exact value, and the map carries that to the trajectory.
    scenes = np.stack([landmarks, landmarks + shift])
    _, end_error = fb.endpoint_bound(trained_policy, scenes)
    inputs = np.stack([np.r_[p.endpoint - p.origin, p.origin, 1.0] for p in (a, b)])
    tol = fb.affine_mean_error(trained_policy, end_error.sum(axis=0, keepdims=True), inputs)
    tol = tol.max(axis=0).reshape(-1, 3) + 2 * fb.U64 * np.abs(b.mean)  # and the shift's sum
    fb.assert_within(b.mean, a.mean + shift, tol, "the moved scene's trajectory")
    samples = a.sample_trajectories(3, random_state=0)
    assert samples.shape == (3, 100, 3)
    np.testing.assert_allclose(samples[:, 0], np.broadcast_to(landmarks[4], (3, 3)), atol=1e-3)


def test_world_frame_is_available(toy_phantom, fast_config, landmarks):
    from dataclasses import replace

    world = DKMPPolicy(replace(fast_config, frame="world")).fit(
        toy_phantom.subset("train"), toy_phantom.subset("val")
    )
    pred = world.predict(landmarks)
    np.testing.assert_allclose(pred.mean[0], landmarks[4], atol=3e-4)
    assert np.all(pred.origin == 0)
    _assert_fast_equals_straightforward(world, _scenes(toy_phantom, landmarks))
    with pytest.raises(InputError, match="frame"):
        replace(fast_config, frame="robot")


def test_adapt_fine_tunes_a_copy_towards_the_new_tissue(trained_policy, toy_phantom, fast_config):
    from dkmp.data.synthetic import toy_dataset

    ex = toy_dataset("ex-vivo", 60, seed=5)
    train, val, test = ex.subset("train")[:10], ex.subset("val"), ex.subset("test")
    before = trained_policy.predict_trajectories(test).copy()
    adapted = trained_policy.adapt(train, val, promp_demos=[*toy_phantom.subset("train"), *train])
    true = np.stack([d.positions[-1] for d in test])

    def error(policy):
        return np.linalg.norm(
            policy.predict_endpoint(np.stack([d.landmarks for d in test])) - true, axis=1
        ).mean()

    assert error(adapted) < error(trained_policy)
    np.testing.assert_array_equal(trained_policy.predict_trajectories(test), before)  # unchanged
    assert adapted.training_summary["n_train"] == 10 and "adapted_from" in adapted.training_summary
    assert adapted.x_scaler is trained_policy.x_scaler  # the weights keep their meaning


def _scenes(toy_phantom, landmarks) -> np.ndarray:
    """Held-out scenes, and scenes outside the envelope: far grasp points, a swapped line, a
    scene moved 1 m (same features), a noisy one."""
    test = np.stack([d.landmarks for d in toy_phantom.subset("test")])
    far = test[:3].copy()
    far[:, GRASP, 2] -= 0.2
    swapped = test[3:5].copy()
    swapped[:, [LEFT, RIGHT]] = swapped[:, [RIGHT, LEFT]]
    noisy = landmarks + np.random.default_rng(3).normal(0, 0.01, (5, 3))
    return np.concatenate([test, far, swapped, test[:2] + [1.0, -0.5, 0.25], noisy[None]])


def _assert_fast_equals_straightforward(policy: DKMPPolicy, scenes: np.ndarray) -> None:
    """Every field of a prediction, one scene and batched, against the plain computation: Eq. 1,
    the network with its standardizers, the envelope's score, the conditioned ProMP and the
    calibrated (and, outside the envelope, widened) endpoint spread."""
    cfg = policy.config
    covs = np.stack([cfg.start_std**2 * np.eye(3), cfg.end_std**2 * np.eye(3)])
    conditioner = policy.promp.conditioner(np.array([0.0, 1.0]), covs)
    phases = np.linspace(0.0, 1.0, cfg.n_steps)
    root = math.sqrt(chi3_quantile(policy.calibration.coverage))
    batch = policy.predict(scenes)
    assert batch.mean.shape == (len(scenes), cfg.n_steps, 3)
    # What the arithmetic allows (tests/float_bounds.py): the prediction path evaluates the
    # network folded, in float32, batched or for one scene; the plain computation below
    # evaluates it unfolded.  Each lies within its bound of the exact value.
    feats = compute_features(scenes).reshape(len(scenes), -1)
    _, fast_error = fb.endpoint_bound(policy, scenes)
    _, plain_error = fb.plain_bound(policy, feats)
    score_error = fb.score_tolerance(policy.envelope, feats)
    inside = []
    for i, pts in enumerate(scenes):
        features = Landmarks.from_array(pts).features()
        x = features.reshape(1, -1)
        origin = pts[GRASP] if cfg.frame == "grasp" else np.zeros(3)
        start = pts[GRASP] - origin
        end = policy.y_scaler.inverse(policy.net(policy.x_scaler.transform(x)))[0]
        score = float(policy.envelope.scores(x)[0])
        radius = policy.calibration.quantile * (policy.calibration.offset + score)
        std = max(cfg.end_std, radius / root)
        verdict = policy.envelope.judge(x).verdict(0)
        excess = 0.0
        if not verdict.in_distribution:
            excess = max(verdict.excess, 1.0 if verdict.failed else 0.0)
            std += excess * np.linalg.norm(end - start)
        mean = conditioner(np.stack([start, end])).mean_trajectory(phases) + origin
        inside.append(verdict.in_distribution)
        # Endpoint: two float32 evaluations of the network, and the origin added (float64).
        end_tol = fast_error[i] + plain_error[i] + 2 * fb.U64 * np.abs(end + origin)
        # Mean: that difference through the affine map, two float64 evaluations of it, and
        # the origin added.
        u = np.r_[end, pts[GRASP], 1.0][None]
        mean_tol = fb.affine_mean_error(policy, end_tol[None], u).reshape(-1, 3)
        values = np.stack([start, end])[None]
        mean_tol += fb.conditioned_mean_slack(policy, values, phases)[0]
        mean_tol += 2 * fb.U64 * np.abs(mean)
        # The score: two float64 products; the radius is affine in it; the std widens with
        # the endpoint's displacement outside the envelope.
        radius_tol = policy.calibration.quantile * score_error[i] * (1 + 4 * fb.U64)
        radius_tol += 4 * fb.U64 * radius
        std_tol = radius_tol / root + excess * math.hypot(*end_tol) + 8 * fb.U64 * std

        one = policy.predict(pts)
        for pred, k in ((one, ...), (batch, i)):
            np.testing.assert_array_equal(pred.features[k], features)
            np.testing.assert_array_equal(pred.origin[k], origin)
            np.testing.assert_array_equal(pred.start[k], start)
            fb.assert_within(pred.endpoint[k], end + origin, end_tol, "endpoint")
            fb.assert_within(pred.mean[k], mean, mean_tol, "mean")
            fb.assert_within(pred.judgement.scores[k], score, score_error[i], "score")
            fb.assert_within(np.asarray(pred.endpoint_std)[k], std, std_tol, "endpoint std")
            fb.assert_within(np.asarray(pred.endpoint_radius)[k], radius, radius_tol, "radius")
            assert pred.judgement.failed[k if k is not ... else 0].tolist() == [
                name in verdict.failed
                for name in ("left_right_swapped", "next_off_line", "grasp_wrong_side")
            ]
        assert isinstance(one.endpoint_std, float) and isinstance(one.endpoint_radius, float)
        assert one.phases is policy.predict(pts, n_steps=cfg.n_steps).phases
        # One scene and a batch of one take different paths (plain floats, arrays): the same.
        of_one = policy.predict(pts[None])
        for name in ("mean", "endpoint", "origin", "start", "endpoint_std", "endpoint_radius"):
            np.testing.assert_array_equal(np.asarray(getattr(of_one, name))[0], getattr(one, name))
        np.testing.assert_array_equal(of_one.judgement.scores, one.judgement.scores)
        # The float32 network rounds a batch and a single scene differently (BLAS kernels):
        # both within the bound of the exact value.
        fb.assert_within(batch.endpoint[i], one.endpoint, 2 * fast_error[i], "batch and one")
        u_one = np.r_[one.endpoint - one.origin, pts[GRASP], 1.0][None]
        one_tol = fb.affine_mean_error(policy, 2 * fast_error[i][None], u_one).reshape(-1, 3)
        fb.assert_within(batch.mean[i], one.mean, one_tol, "batch and one, mean")
    assert any(inside) and not all(inside)  # both kinds of scene were tried


def test_fast_prediction_equals_the_straightforward_computation(
    trained_policy, toy_phantom, landmarks
):
    _assert_fast_equals_straightforward(trained_policy, _scenes(toy_phantom, landmarks))


class _ConstantNetwork:
    """Stands in for the policy's folded network: every endpoint is ``value`` (model frame)."""

    def __init__(self, value: list[float]) -> None:
        self.value = np.array(value)

    def __call__(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        out = np.empty((x.shape[0], 3)) if out is None else out
        out[...] = self.value
        return out

    def one(self, x: np.ndarray) -> np.ndarray:
        return self.value.copy()


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_prediction_that_is_not_finite_is_refused(trained_policy, landmarks, monkeypatch, value):
    monkeypatch.setattr(trained_policy, "_fast_net", _ConstantNetwork([0.01, value, 0.02]))
    for pts in (landmarks, np.stack([landmarks] * 70), landmarks[None]):
        for n_steps in (None, 20):
            with pytest.raises(InputError, match="prediction: the network's endpoint or the"):
                trained_policy.predict(pts, n_steps)


def test_a_huge_but_finite_endpoint_gives_its_trajectory(trained_policy, landmarks, monkeypatch):
    """Beyond the bound that makes testing every point unnecessary, the points are tested: a
    finite endpoint of 1e200 m is absurd, but the trajectory is finite and returned as before."""

    monkeypatch.setattr(trained_policy, "_fast_net", _ConstantNetwork([1e200, 0.0, 0.0]))
    for pts in (landmarks, np.stack([landmarks] * 70)):
        pred = trained_policy.predict(pts)
        assert np.isfinite(pred.mean).all() and np.abs(pred.mean).max() > 1e199


def test_a_predictions_phases_cannot_change_the_next_prediction(trained_policy, landmarks):
    first = trained_policy.predict(landmarks)
    with pytest.raises(ValueError, match="read-only"):
        first.phases[1] = 0.5
    np.testing.assert_array_equal(trained_policy.predict(landmarks).phases, first.phases)
