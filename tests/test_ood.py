"""The scene envelope: no confident nonsense outside the training distribution."""

from __future__ import annotations

import json

import float_bounds as fb
import float_bounds_extra as fx
import numpy as np
import pytest

from dkmp.errors import DkmpError, ModelFileError
from dkmp.landmarks import GRASP, LEFT, NEXT, RIGHT, compute_features
from dkmp.model.ood import CHECK_NAMES, EnvelopeConfig, SceneEnvelope
from dkmp.model.policy import DKMPPolicy


@pytest.fixture(scope="module")
def test_scenes(toy_phantom) -> np.ndarray:
    return np.stack([d.landmarks for d in toy_phantom.subset("test")])


def test_held_out_scenes_pass_and_carry_their_score(trained_policy, test_scenes):
    pred = trained_policy.predict(test_scenes)
    assert pred.in_distribution.all()
    assert all(v.score <= v.threshold and not v.failed for v in pred.verdict)
    # Inside the envelope the endpoint's spread is the calibrated one (see test_uncertainty):
    # the same float64 operations on the same scores, so the same numbers on any CPU.
    calibrated = trained_policy.calibration.gaussian_std(pred.judgement.scores)
    np.testing.assert_array_equal(pred.endpoint_std, calibrated)
    one = trained_policy.predict(test_scenes[0])
    # One scene is scored with plain floats, the batch with one product: rounding apart.
    x = compute_features(test_scenes[0]).reshape(1, 21)
    tol = fx.judge_score_tolerance(trained_policy.envelope, x)[0]
    assert one.in_distribution and abs(one.verdict.score - pred.verdict[0].score) <= tol
    d = one.to_dict()
    assert d["in_distribution"]["in_distribution"] is True
    assert d["in_distribution"]["score"] == one.verdict.score  # the same float, written out
    json.dumps(d)


def _moved(scenes: np.ndarray, what: str) -> np.ndarray:
    """The measured bad scenes of the reliability issue, made from good ones."""
    s = scenes.copy()
    if what == "grasp 20 cm below":
        s[:, GRASP, 2] -= 0.20
    elif what == "grasp 25 cm to the side":
        s[:, GRASP, 0] += 0.25
    elif what == "scene scaled 3x":
        s = s * 3.0
    elif what == "left and right swapped":
        s[:, [LEFT, RIGHT]] = s[:, [RIGHT, LEFT]]
    elif what == "next 3 cm off the line":
        s[:, NEXT, 1] += 0.03
    elif what == "grasp beyond the line":
        line_y = 0.5 * (s[:, LEFT, 1] + s[:, RIGHT, 1])
        s[:, GRASP, 1] = line_y + 0.02
    return s


@pytest.mark.parametrize(
    "what, check",
    [
        ("grasp 20 cm below", None),
        ("grasp 25 cm to the side", None),
        ("scene scaled 3x", None),
        ("left and right swapped", "left_right_swapped"),
        ("next 3 cm off the line", "next_off_line"),
        ("grasp beyond the line", "grasp_wrong_side"),
    ],
)
def test_out_of_distribution_scenes_are_flagged_with_a_wide_band(
    trained_policy, test_scenes, what, check
):
    bad = _moved(test_scenes, what)
    pred = trained_policy.predict(bad)
    assert not pred.in_distribution.any(), what
    if check is not None:
        assert all(check in v.failed for v in pred.verdict), [v.failed for v in pred.verdict]
    # Never a ±1 mm band on a long pull: the endpoint's std is at least the displacement, and
    # the band at the end of the trajectory shows it; the mean still ends at the endpoint.
    displacement = np.linalg.norm(pred.endpoint - bad[:, GRASP], axis=1)
    assert (pred.endpoint_std >= displacement).all()
    assert (pred.std[:, -1].min(axis=1) >= 0.9 * displacement).all()
    start_spread = pred.std[:, 0].max(axis=1)
    assert (start_spread < 0.01 * displacement).all()  # the start stays pinned to the grasp
    # Conditioning with the policy's end_std pulls the mean's end towards the prior's by
    # R S⁻¹ (y − Hμ) (R the conditioning's covariance, S = H Σ Hᵀ + R), millimetres for
    # scenes this far out: the end is the endpoint less that pull, to the rounding of two
    # float64 computations (each the exact one for S perturbed by n γ_{n+1} ‖S‖, so within
    # n γ_{n+1} κ(S)² ‖y − Hμ‖), and of the conditioned mean (tests/float_bounds_extra.py).
    cfg, cond = trained_policy.config, trained_policy._conditioner
    r = np.diag(np.repeat([cfg.start_std**2, cfg.end_std**2], 3))
    s = cond.h @ cond.promp.cov_ @ cond.h.T + r
    innov = pred.conditioned_on.reshape(len(bad), -1) - cond.h @ cond.promp.mean_
    pull = np.linalg.solve(s, innov.T).T @ r
    solve_error = 2 * 6 * fb.gamma(7, fb.U64) * np.linalg.cond(s) ** 2 * np.abs(innov).max()
    tol = fx.conditioner_mean_slack(cond, pred.conditioned_on, np.ones(1))[:, 0] + solve_error
    fb.assert_within(pred.mean[:, -1], pred.endpoint - pull[:, 3:], tol, "the mean's end")
    assert (np.linalg.norm(pull[:, 3:], axis=1) < 0.1 * displacement).all()  # still near it
    samples = pred.sample_trajectories(400, random_state=0)
    spread = samples[:, :, -1].std(axis=0).min(axis=1)
    # Sampling: 400 draws estimate a std within 0.2 of it far beyond 3 standard errors (0.035).
    np.testing.assert_allclose(spread, pred.std[:, -1].min(axis=1), rtol=0.2)
    assert np.isfinite(pred.mean).all()
    assert all("outside the training envelope" in v.message() for v in pred.verdict)


def test_only_the_outliers_of_a_batch_are_widened(trained_policy, test_scenes):
    mixed = test_scenes.copy()
    mixed[0, GRASP, 2] -= 0.2
    pred = trained_policy.predict(mixed)
    assert not pred.in_distribution[0] and pred.in_distribution[1:].all()
    inside = trained_policy.predict(test_scenes[1:])
    # Batches of other sizes: the float32 network and the products round differently (BLAS
    # kernels), each endpoint within its bound of the exact value (tests/float_bounds.py),
    # and that carried through the affine mean map; the scores likewise.
    _, end_error = fb.endpoint_bound(trained_policy, test_scenes[1:])
    inputs = np.c_[inside.endpoint - inside.origin, test_scenes[1:, GRASP], np.ones(len(end_error))]
    tol = fb.affine_mean_error(trained_policy, 2 * end_error, inputs).reshape(inside.mean.shape)
    fb.assert_within(pred.mean[1:], inside.mean, tol, "the mean in two batches")
    assert pred.endpoint_std[0] > 0.05
    x = compute_features(test_scenes[1:]).reshape(-1, 21)
    score_tol = fx.judge_score_tolerance(trained_policy.envelope, x)
    fb.assert_within(pred.judgement.scores[1:], inside.judgement.scores, score_tol, "scores")
    _, std_tol = fx.spread_tolerance(trained_policy, inside.judgement.scores, score_tol)
    fb.assert_within(pred.endpoint_std[1:], inside.endpoint_std, std_tol, "endpoint std")


def test_conformal_threshold_covers_the_stated_fraction():
    """On scenes drawn from one distribution, at least ``coverage`` of fresh scenes pass (up to
    sampling error), and the threshold is the conformal rank of the validation scores."""
    rng = np.random.default_rng(0)
    base = np.array(
        [
            [0.0, 0.0, 0.0],
            [-0.02, 0.05, 0.01],
            [0.02, 0.05, 0.01],
            [0.0, 0.05, 0.01],
            [0.0, 0.02, 0.015],
        ]
    )

    def scenes(n):
        return base + rng.normal(0, 0.004, (n, 5, 3))

    config = EnvelopeConfig(coverage=0.9)
    env = SceneEnvelope.fit(compute_features(scenes(400)), compute_features(scenes(199)), config)
    assert env.calibration["rank"] == 180 and env.calibration["n_validation"] == 199
    fresh = env.scores(compute_features(scenes(4000)))
    assert 0.87 <= (fresh <= env.threshold).mean() <= 0.95
    with pytest.raises(Exception, match="coverage"):
        EnvelopeConfig(coverage=1.0)


def _scenes_with_grasp_beyond(rng, beyond: np.ndarray) -> np.ndarray:
    """Scenes (N, 5, 3) whose grasp lies ``beyond`` (m) past the dissection line, on the side
    away from the liver bed's lowest point (negative: on its side); the line runs along x."""
    n = len(beyond)
    s = np.zeros((n, 5, 3))
    s[:, 0] = [0.0, 0.0, 0.01]  # start: the liver bed's side is y < 0.05
    s[:, LEFT], s[:, RIGHT] = [-0.02, 0.05, 0.01], [0.02, 0.05, 0.01]
    s[:, NEXT] = [0.0, 0.05, 0.01]
    s[:, NEXT, 0] = rng.uniform(-0.015, 0.015, n)
    s[:, GRASP, 0] = rng.uniform(-0.015, 0.015, n)
    s[:, GRASP, 1] = 0.05 + beyond
    s[:, GRASP, 2] = 0.01 + rng.uniform(0.0, 0.01, n)  # height off the plane: not a side
    return s


def test_grasp_side_limit_is_calibrated_on_the_training_scenes():
    """The demonstrations themselves may grasp past the straight line (a bent line, a folded
    flap): the limit is the deepest training or validation grasp there plus the tolerance, so
    no training-like scene is refused, and one beyond all of them is."""
    rng = np.random.default_rng(3)
    config = EnvelopeConfig()
    train_beyond = np.r_[rng.uniform(-0.03, 0.0, 60), 0.012]
    train = compute_features(_scenes_with_grasp_beyond(rng, train_beyond))
    val = compute_features(_scenes_with_grasp_beyond(rng, rng.uniform(-0.03, 0.008, 20)))
    env = SceneEnvelope.fit(train, val, config)
    # The deepest grasp's depth, a few float64 operations on centimetre features (~1e-18 m
    # of rounding each), plus the tolerance: 1e-12 m is far above.
    assert env.grasp_beyond_line_max == pytest.approx(
        0.012 + config.grasp_side_tolerance, abs=1e-12
    )
    wrong_side = CHECK_NAMES.index("grasp_wrong_side")
    fresh = _scenes_with_grasp_beyond(rng, np.array([0.0, 0.012, 0.0165, 0.0175, 0.03]))
    failed = env.judge(compute_features(fresh).reshape(-1, 21)).failed[:, wrong_side]
    assert failed.tolist() == [False, False, False, True, True]
    # One scene takes the plain-float path: the same verdicts.
    for scene, bad in zip(fresh, failed):
        assert env.judge(compute_features(scene).reshape(1, 21)).failed[0, wrong_side] == bad
    # Training grasps all on the liver bed's side: the tolerance alone, as before.
    inside = compute_features(_scenes_with_grasp_beyond(rng, rng.uniform(-0.03, -0.001, 61)))
    # No depth beyond the line: max(0, ...) + the tolerance, exactly the tolerance.
    assert SceneEnvelope.fit(inside[:60], inside[60:], config).grasp_beyond_line_max == (
        config.grasp_side_tolerance
    )
    # Saved and loaded: the calibrated limit; a model file written before the calibration
    # loads with the tolerance alone.
    desc, arrays = env.get_state()
    loaded = SceneEnvelope.from_state(desc, arrays, "model.json")
    assert loaded.grasp_beyond_line_max == env.grasp_beyond_line_max
    del desc["grasp_beyond_line_max"]
    old = SceneEnvelope.from_state(desc, arrays, "model.json")
    assert old.grasp_beyond_line_max == config.grasp_side_tolerance
    desc["grasp_beyond_line_max"] = -1.0
    with pytest.raises(ModelFileError, match="non-positive"):
        SceneEnvelope.from_state(desc, arrays, "model.json")


def test_envelope_survives_save_and_load(trained_policy, tmp_path, test_scenes):
    trained_policy.save(tmp_path / "m")
    loaded = DKMPPolicy.load(tmp_path / "m")
    bad = _moved(test_scenes, "left and right swapped")
    a, b = trained_policy.predict(bad), loaded.predict(bad)
    assert [v.to_dict() for v in a.verdict] == [v.to_dict() for v in b.verdict]
    np.testing.assert_array_equal(a.endpoint_std, b.endpoint_std)
    assert set(CHECK_NAMES) >= set(a.verdict[0].failed)


def test_edited_model_description_is_detected(trained_policy, tmp_path, landmarks):
    trained_policy.save(tmp_path / "m")
    path = tmp_path / "m" / "model.json"
    desc = json.loads(path.read_text())
    path.write_text(json.dumps(desc))  # reformatting alone is harmless
    DKMPPolicy.load(tmp_path / "m").predict(landmarks)
    desc["config"]["frame"] = "world"
    path.write_text(json.dumps(desc, indent=2))
    with pytest.raises(ModelFileError, match="edited after saving"):
        DKMPPolicy.load(tmp_path / "m")


def test_non_finite_parameters_are_refused_on_load_and_after_training(
    trained_policy, tmp_path, toy_phantom, fast_config
):
    bias = trained_policy.net.biases[0]
    saved = bias[3]
    try:
        bias[3] = np.nan
        trained_policy.save(tmp_path / "nan")
    finally:
        bias[3] = saved
    with pytest.raises(ModelFileError, match=r"net\.block1\.0\.bias"):
        DKMPPolicy.load(tmp_path / "nan")
    # One flipped sample in one demonstration must not train a NaN model silently.
    train = toy_phantom.subset("train")
    broken = [d for d in train]
    first = broken[0]
    positions = first.positions.copy()
    positions[5, 1] = -2e305
    from dataclasses import replace

    broken[0] = replace(first, positions=positions)
    with pytest.raises(DkmpError):
        DKMPPolicy(fast_config).fit(broken, toy_phantom.subset("val"))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c.update(n_basis=None), "n_basis"),
        (lambda c: c.update(n_steps=10**12), "n_steps"),
        (lambda c: c.update(end_std="wide"), "end_std"),
        (lambda c: c["network"].update(width=-3), "width"),
        (lambda c: c.update(network=[1, 2]), "network"),
    ],
)
def test_model_config_of_the_wrong_type_is_one_clear_error(trained_policy, tmp_path, edit, message):
    """A hand-edited (or hostile) model.json: a named error, never a traceback or a huge
    allocation.  The checksum is recomputed here so that the type checks are what fails."""
    from dkmp.model.persist import _description_sha256

    trained_policy.save(tmp_path / "m")
    path = tmp_path / "m" / "model.json"
    desc = json.loads(path.read_text())
    edit(desc["config"])
    desc["description_sha256"] = _description_sha256(desc)
    path.write_text(json.dumps(desc))
    with pytest.raises(ModelFileError, match=message):
        DKMPPolicy.load(tmp_path / "m")
