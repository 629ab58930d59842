"""Tests of the baselines (DeepMP, nearest neighbour, ridge, ProMP mean) on synthetic scenes.

The synthetic scenes tie everything to one lateral parameter ``u`` in [-1, 1]: the next
dissection point lies at ``0.04 u`` along the dissection line, the image shows a yellow disc at
a column proportional to ``u``, and the demonstrated retraction ends ``-0.03 u`` metres to the
side (retract to the right when the next cut is on the left, as in the paper).  So the image
(for DeepMP) and the landmarks (for the references) both determine the trajectory up to a
little unobservable jitter.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from float_bounds import U64, assert_within
from float_bounds_extra import float32_image_average

from dkmp.data import CLASSES, Demonstration
from dkmp.errors import InputError, ModelFileError, OutputExistsError
from dkmp.experiments.baselines import (
    BASELINES,
    DeepMP,
    DeepMPConfig,
    NearestNeighbourBaseline,
    ProMPMeanBaseline,
    RidgeBaseline,
    RidgeConfig,
)
from dkmp.experiments.baselines.deepmp import ConvAutoencoder, DeepMPHead, preprocess_images
from dkmp.model.metrics import demonstrated_trajectories
from dkmp.model.persist import DESCRIPTION_FILE as MODEL_JSON
from dkmp.model.persist import WEIGHTS_FILE
from dkmp.model.promp import resample

torch.set_num_threads(1)

IMAGE_SIDE = 48  # pixels of the synthetic images (resized by DeepMP to its image_size)
MODEL_SIDE = 32  # DeepMP image_size in the tests (4×4×3 latent): small for speed
N_STEPS = 50
LATERAL = {"left": -0.7, "middle": 0.0, "right": 0.7}  # centre of u per class
LATERAL_JITTER = 0.3  # ±u around the class centre
LINE_HALF = 0.04  # m, half length of the dissection line
RETRACT = np.array([-0.03, 0.04, 0.05])  # m, displacement per unit u (x) and fixed (y, z)


def make_demos(n: int, seed: int) -> list[Demonstration]:
    """``n`` synthetic demonstrations, classes cycling left, middle, right."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:IMAGE_SIDE, 0:IMAGE_SIDE]
    demos = []
    for i in range(n):
        cls = CLASSES[i % len(CLASSES)]
        u = LATERAL[cls] + rng.uniform(-LATERAL_JITTER, LATERAL_JITTER)
        start = rng.normal(0.0, 0.0005, 3)
        left = start + [-LINE_HALF, 0.03, 0.0]
        right = start + [LINE_HALF, 0.03, 0.0]
        nxt = start + [LINE_HALF * u, 0.03, 0.0]
        grasp = start + [rng.uniform(-0.002, 0.002), 0.06, 0.01]
        n_samples = int(rng.integers(30, 61))
        duration = rng.uniform(2.0, 4.0)
        time = np.linspace(0.0, duration, n_samples)
        z = time / duration
        disp = RETRACT * [u, 1.0, 1.0]
        # Stretch sideways late (z²), pull cranially steadily, lift early (sine): a curved path.
        path = np.stack([disp[0] * z**2, disp[1] * z, disp[2] * np.sin(0.5 * np.pi * z)], axis=1)
        positions = grasp + path + rng.normal(0.0, 2e-4, path.shape)
        image = np.empty((IMAGE_SIDE, IMAGE_SIDE, 3))
        image[:] = (90, 60, 60)
        image += rng.normal(0.0, 8.0, image.shape)
        centre = IMAGE_SIDE / 2 + u * IMAGE_SIDE / 3
        disc = (cols - centre) ** 2 + (rows - IMAGE_SIDE / 2) ** 2 < (IMAGE_SIDE / 8) ** 2
        image[disc] = (230, 200, 40)
        demos.append(
            Demonstration(
                time=time,
                positions=positions,
                forces=np.zeros((n_samples, 3)),
                landmarks=np.stack([start, left, right, nxt, grasp]),
                next_class=cls,
                scenario="phantom",
                specimen="synthetic",
                image=np.clip(image, 0, 255).astype(np.uint8),
                point_cloud=np.zeros((0, 6), dtype=np.float32),
            )
        )
    return demos


@pytest.fixture(scope="module")
def splits() -> tuple[list[Demonstration], list[Demonstration], list[Demonstration]]:
    demos = make_demos(60, seed=0)
    for i, d in enumerate(demos):
        d.validate(f"synthetic demonstration {i}")
    return demos[:36], demos[36:48], demos[48:]


def trajectory_error(pred: np.ndarray, demos: list[Demonstration]) -> float:
    """Eq. 4: mean point distance (m) between predicted and demonstrated trajectories."""
    target = demonstrated_trajectories(demos, pred.shape[1])
    return float(np.linalg.norm(pred - target, axis=-1).mean())


def mean_trajectory_error(train: list[Demonstration], test: list[Demonstration]) -> float:
    """Error of predicting the training mean trajectory for every test scene."""
    mean = demonstrated_trajectories(train, N_STEPS).mean(axis=0)
    return trajectory_error(np.broadcast_to(mean, (len(test), N_STEPS, 3)), test)


def small_config(**changes: object) -> DeepMPConfig:
    settings = dict(
        image_size=MODEL_SIDE,
        autoencoder_epochs=60,
        head_epochs=150,
        patience=30,
        batch_size=8,
        progress=False,
    )
    settings.update(changes)
    return DeepMPConfig(**settings)


@pytest.fixture(scope="module")
def deepmp(splits) -> DeepMP:
    train, val, _ = splits
    return DeepMP(small_config()).fit(train, val)


# ---------------------------------------------------------------------------------------------
# DeepMP architecture and images


@pytest.mark.parametrize(("side", "latent"), [(128, 16), (256, 32)])
def test_autoencoder_latent_and_output_shapes(side: int, latent: int) -> None:
    torch.manual_seed(0)
    ae = ConvAutoencoder().eval()
    x = torch.rand(1, 3, side, side)
    with torch.no_grad():
        z = ae.encode(x)
        rec = ae.decode(z)
        weights = DeepMPHead(latent, 30, 0.25).eval()(z)
    assert z.shape == (1, 3, latent, latent)
    assert rec.shape == x.shape
    assert float(rec.min()) > 0.0 and float(rec.max()) < 1.0  # sigmoid output
    assert weights.shape == (1, 30)


def test_encoder_channels_follow_deepmp() -> None:
    convs = [m for m in ConvAutoencoder().encoder if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [16, 8, 3]
    assert all(c.kernel_size == (3, 3) and c.padding == (1, 1) for c in convs)
    head_convs = [m for m in DeepMPHead(16, 30, 0.25).features if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in head_convs] == [32, 16, 8, 4]


def test_preprocess_resizes_without_touching_the_input() -> None:
    demo = make_demos(1, seed=3)[0]
    demo.image[:] = 128
    before = demo.image.copy()
    x = preprocess_images([demo], 16)
    assert x.shape == (1, 3, 16, 16) and x.dtype == torch.float32
    # A flat image stays flat: float32 antialiased resampling 48 → 16 (at most 7 taps per
    # pass, weights normalized in float32), within 31 u ≈ 9.3e-7 of the value.
    tol = float32_image_average(128 / 255, taps=7)
    assert tol < 1e-6
    np.testing.assert_allclose(x.numpy(), 128 / 255, rtol=0, atol=tol)
    np.testing.assert_array_equal(demo.image, before)


def test_preprocess_rejects_missing_images() -> None:
    demo = make_demos(1, seed=3)[0]
    demo.image = np.zeros((0, 0, 3), dtype=np.uint8)
    with pytest.raises(InputError, match=r"demos\[0\]\.image.*images=True"):
        preprocess_images([demo], 32)
    demo.image = np.zeros((8, 8, 3))
    with pytest.raises(InputError, match="uint8"):
        preprocess_images([demo], 32)


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"image_size": 100}, "image_size"),
        ({"dropout": 1.0}, "dropout"),
        ({"head_lr": -1.0}, "head_lr"),
        ({"batch_size": 0}, "batch_size"),
    ],
)
def test_deepmp_config_rejects_bad_values(changes: dict, name: str) -> None:
    with pytest.raises(InputError, match=name):
        DeepMPConfig(**changes)


def test_default_config_is_128_pixels() -> None:
    cfg = DeepMPConfig()
    assert cfg.image_size == 128 and cfg.latent_size == 16
    assert cfg.dropout == 0.25 and cfg.n_basis == 10


# ---------------------------------------------------------------------------------------------
# DeepMP training


def test_autoencoder_beats_the_mean_image(deepmp: DeepMP, splits) -> None:
    train, _, test = splits
    x_test = preprocess_images(test, MODEL_SIDE).permute(0, 2, 3, 1).numpy()
    mean_image = preprocess_images(train, MODEL_SIDE).permute(0, 2, 3, 1).numpy().mean(axis=0)
    mse_mean = float(((x_test - mean_image) ** 2).mean())
    mse_ae = float(((deepmp.reconstruct(test) - x_test) ** 2).mean())
    assert mse_ae < 0.7 * mse_mean, (mse_ae, mse_mean)


def test_deepmp_beats_the_mean_trajectory_on_held_out_scenes(deepmp: DeepMP, splits) -> None:
    train, _, test = splits
    pred = deepmp.predict_trajectories(test, N_STEPS)
    assert pred.shape == (len(test), N_STEPS, 3)
    err, err_mean = trajectory_error(pred, test), mean_trajectory_error(train, test)
    assert err < 0.6 * err_mean, (err, err_mean)
    # The lateral end position follows the image: left scenes retract to the right (+x).
    end_x = pred[:, -1, 0] - np.stack([d.landmarks[4, 0] for d in test])
    classes = np.array([d.next_class for d in test])
    assert end_x[classes == "left"].min() > end_x[classes == "right"].max()


def test_deepmp_history_and_early_stopping(deepmp: DeepMP) -> None:
    h = deepmp.history_
    for stage, key in (("autoencoder", "mse"), ("head", "rmse")):
        val = np.asarray(h[f"{stage}_val_{key}"])
        assert len(val) == len(h[f"{stage}_train_{key}"]) >= 1
        assert h[f"{stage}_best_epoch"] == int(np.argmin(val))
    assert h["autoencoder_active_channels"] == 3  # no dead latent channel
    # Training lowered the head's validation error from its start (the training mean weights).
    assert min(h["head_val_rmse"]) < 0.7 * h["head_val_rmse"][0]


def test_deepmp_same_seed_same_predictions(splits) -> None:
    train, val, test = splits
    cfg = small_config(autoencoder_epochs=3, head_epochs=5)
    torch.manual_seed(123)
    rng_before = torch.get_rng_state()
    a = DeepMP(cfg).fit(train, val).predict_trajectories(test, N_STEPS)
    assert torch.equal(torch.get_rng_state(), rng_before)  # the caller's RNG is untouched
    torch.manual_seed(456)  # the caller's global seed must not matter, only config.seed
    b = DeepMP(cfg).fit(train, val).predict_trajectories(test, N_STEPS)
    c = DeepMP(small_config(autoencoder_epochs=3, head_epochs=5, seed=1)).fit(train, val)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c.predict_trajectories(test, N_STEPS))


def test_deepmp_uses_only_the_image(deepmp: DeepMP, splits) -> None:
    _, _, test = splits
    moved = make_demos(len(test), seed=99)
    for d, src in zip(moved, test, strict=True):
        d.image = src.image
    np.testing.assert_array_equal(
        deepmp.predict_trajectories(moved, N_STEPS), deepmp.predict_trajectories(test, N_STEPS)
    )


def test_deepmp_save_load_round_trip(deepmp: DeepMP, splits, tmp_path) -> None:
    _, _, test = splits
    path = tmp_path / "deepmp"
    deepmp.save(path)
    loaded = DeepMP.load(path)
    np.testing.assert_array_equal(
        loaded.predict_trajectories(test, N_STEPS), deepmp.predict_trajectories(test, N_STEPS)
    )
    assert loaded.config == deepmp.config
    assert loaded.history_["head_val_rmse"] == deepmp.history_["head_val_rmse"]
    meta = json.loads((path / MODEL_JSON).read_text())
    assert meta["kind"] == "dkmp-baseline-deepmp" and meta["format_version"] == 2
    with pytest.raises(OutputExistsError):
        deepmp.save(path)
    deepmp.save(path, force=True)


def test_deepmp_load_reports_bad_directories(deepmp: DeepMP, tmp_path) -> None:
    with pytest.raises(ModelFileError, match="no such directory"):
        DeepMP.load(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelFileError, match="missing"):
        DeepMP.load(tmp_path / "empty")
    path = tmp_path / "model"
    deepmp.save(path)
    weights = path / WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(ModelFileError, match="truncated"):
        DeepMP.load(path)
    (path / MODEL_JSON).write_text("{not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        DeepMP.load(path)


def test_loading_a_foreign_model_fails_clearly(splits, tmp_path) -> None:
    train, val, _ = splits
    RidgeBaseline().fit(train, val).save(tmp_path / "ridge")
    expected = "kind 'dkmp-baseline-ridge', expected 'dkmp-baseline-deepmp'"
    with pytest.raises(ModelFileError, match=expected):
        DeepMP.load(tmp_path / "ridge")
    with pytest.raises(ModelFileError, match="expected 'dkmp-baseline-promp-mean'"):
        ProMPMeanBaseline.load(tmp_path / "ridge")


def test_predict_before_fit_and_bad_n_steps(deepmp: DeepMP, splits) -> None:
    _, _, test = splits
    for cls in BASELINES.values():
        with pytest.raises(InputError, match="not fitted"):
            cls().predict_trajectories(test)
    with pytest.raises(InputError, match="n_steps"):
        deepmp.predict_trajectories(test, n_steps=1)
    with pytest.raises(InputError, match="demos"):
        deepmp.predict_trajectories(test[0])


# ---------------------------------------------------------------------------------------------
# Reference baselines


def test_nearest_neighbour_returns_the_training_trajectory(splits) -> None:
    train, val, _ = splits
    nn_model = NearestNeighbourBaseline().fit(train, val)
    np.testing.assert_array_equal(nn_model.neighbours(train), np.arange(len(train)))
    pred = nn_model.predict_trajectories(train, N_STEPS)
    # The same interpolation and the same shift, in the same order: the same numbers.
    for i, d in enumerate(train):
        expected = resample(d.time, d.positions, N_STEPS)
        expected = expected - expected[0] + d.landmarks[4]
        np.testing.assert_array_equal(pred[i], expected)
        np.testing.assert_array_equal(pred[i, 0], d.landmarks[4])  # (x − x) + g = g


def test_nearest_neighbour_follows_the_features(splits) -> None:
    train, _, test = splits
    nn_model = NearestNeighbourBaseline().fit(train, [])
    idx = nn_model.neighbours(test)
    # Classes touch at their borders (u = ±0.35), so a few neighbours may be of the next class.
    agree = np.mean([train[j].next_class == d.next_class for j, d in zip(idx, test, strict=True)])
    assert agree >= 0.75
    err = trajectory_error(nn_model.predict_trajectories(test, N_STEPS), test)
    assert err < 0.5 * mean_trajectory_error(train, test)


def test_ridge_beats_the_mean_and_hits_its_conditions(splits) -> None:
    train, val, test = splits
    ridge = RidgeBaseline().fit(train, val)
    pred = ridge.predict_trajectories(test, N_STEPS)
    err, err_mean = trajectory_error(pred, test), mean_trajectory_error(train, test)
    assert err < 0.3 * err_mean, (err, err_mean)
    grasp = np.stack([d.landmarks[4] for d in test])
    # Conditioned with a variance of 1e-8 m² (0.1 mm std): within two of those, not rounding.
    np.testing.assert_allclose(pred[:, 0], grasp, atol=2e-4)  # start: the grasping point
    np.testing.assert_allclose(pred[:, -1], ridge.predict_endpoints(test), atol=2e-4)
    # Endpoint error (Eq. 3) well below the spread of the endpoints.
    end = np.stack([d.endpoint for d in test])
    assert np.linalg.norm(ridge.predict_endpoints(test) - end, axis=1).mean() < 3e-3
    assert ridge.alpha_ == min(ridge.val_errors_, key=ridge.val_errors_.get)
    assert set(ridge.val_errors_) == set(RidgeConfig().alphas)


def test_ridge_needs_a_validation_split(splits) -> None:
    train, _, _ = splits
    with pytest.raises(InputError, match="val"):
        RidgeBaseline().fit(train, [])
    with pytest.raises(InputError, match="alphas"):
        RidgeConfig(alphas=(0.0,))


def test_promp_mean_starts_at_the_grasping_point(splits) -> None:
    train, val, test = splits
    model = ProMPMeanBaseline().fit(train, val)
    pred = model.predict_trajectories(test, N_STEPS)
    grasp = np.stack([d.landmarks[4] for d in test])
    np.testing.assert_array_equal(pred[:, 0], grasp)  # (m − m) + g = g exactly
    # One shape for all scenes, only translated: each point is (m − m0) + g, and less the
    # start g again; two float64 roundings of it each, so within 2u(|p − g| + |p|) of
    # m − m0 (~1e-17 m here).
    shapes = pred - pred[:, :1]
    tol = 2 * U64 * (np.abs(shapes) + np.abs(pred))
    assert_within(shapes, np.broadcast_to(shapes[0], shapes.shape), tol + tol[0], "shapes")
    # Close to the demonstrated mean displacement (the ProMP mean of the training set).
    demo = demonstrated_trajectories(train, N_STEPS)
    mean_disp = (demo - demo[:, :1]).mean(axis=0)
    assert np.abs(shapes[0] - mean_disp).max() < 2e-3


def test_references_leave_the_demonstrations_alone(splits) -> None:
    train, val, test = splits
    before = [(d.positions.copy(), d.time.copy(), d.landmarks.copy()) for d in train + test]
    for cls in (NearestNeighbourBaseline, RidgeBaseline, ProMPMeanBaseline):
        cls().fit(train, val).predict_trajectories(test, N_STEPS)
    for d, (pos, t, lm) in zip(train + test, before, strict=True):
        np.testing.assert_array_equal(d.positions, pos)
        np.testing.assert_array_equal(d.time, t)
        np.testing.assert_array_equal(d.landmarks, lm)


@pytest.mark.parametrize("cls", [NearestNeighbourBaseline, RidgeBaseline, ProMPMeanBaseline])
def test_reference_save_load_round_trip(cls, splits, tmp_path) -> None:
    train, val, test = splits
    model = cls().fit(train, val)
    model.save(tmp_path / "m")
    loaded = cls.load(tmp_path / "m")
    assert loaded.name == model.name
    np.testing.assert_array_equal(
        loaded.predict_trajectories(test, 37), model.predict_trajectories(test, 37)
    )
    (tmp_path / "m" / WEIGHTS_FILE).write_bytes(b"")
    with pytest.raises(ModelFileError, match="truncated"):
        cls.load(tmp_path / "m")
    (tmp_path / "m" / WEIGHTS_FILE).unlink()
    with pytest.raises(ModelFileError, match=f"'{WEIGHTS_FILE}' is missing"):
        cls.load(tmp_path / "m")
