import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.landmarks import (
    FEATURE_DESCRIPTIONS,
    FEATURE_NAMES,
    LandmarkLimits,
    Landmarks,
    compute_features,
    validate_landmarks,
)


def test_eq1_hand_computed(hand_landmarks):
    f = compute_features(hand_landmarks)
    expected = np.array(
        [
            [-0.02, 0.05, 0.01],  # left - start
            [0.02, 0.05, 0.01],  # right - start
            [-0.01, 0.05, 0.01],  # next - start
            [0.0, 0.02, 0.015],  # grasp - start
            [-0.01, 0.0, 0.0],  # left - next
            [0.03, 0.0, 0.0],  # right - next
            [0.01, -0.03, 0.005],  # grasp - next
        ]
    )
    # Each feature one float64 subtraction of coordinates ≤ 0.05 m: within an ulp of 0.1
    # (1.4e-17) of the decimal numbers; 1e-15 leaves room.
    np.testing.assert_allclose(f, expected, rtol=0, atol=1e-15)
    assert len(FEATURE_NAMES) == 7 and set(FEATURE_DESCRIPTIONS) == set(FEATURE_NAMES)


def test_batched_matches_single_and_does_not_mutate(landmarks):
    rng = np.random.default_rng(0)
    batch = landmarks + rng.normal(0, 0.003, (4, 5, 3))
    before = batch.copy()
    f = compute_features(batch)
    assert f.shape == (4, 7, 3)
    # Each feature is one subtraction of two coordinates in either path (the products with
    # the 0/±1 operator add only exact zeros): equal, bit for bit.
    for i in range(4):
        np.testing.assert_array_equal(f[i], compute_features(batch[i]))
    np.testing.assert_array_equal(batch, before)


def test_landmarks_object_roundtrip(landmarks):
    lm = Landmarks.from_dict(
        {n: v for n, v in zip(("start", "left", "right", "next", "grasp"), landmarks.tolist())}
    )
    np.testing.assert_array_equal(lm.as_array(), landmarks)
    np.testing.assert_array_equal(lm.features(), compute_features(landmarks))  # one path
    assert Landmarks.from_dict(lm.to_dict()).to_dict() == lm.to_dict()
    names = [n for n, _, _ in lm.describe_features()]
    assert names == list(FEATURE_NAMES)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda a: a[:4], r"shape \(5, 3\)"),
        (lambda a: np.vstack([a, a[:1]]), r"got shape \(6, 3\)"),
        (lambda a: a.__setitem__((3, 1), np.nan) or a, "'next' is not finite"),
        (lambda a: a.__setitem__((4, 2), np.inf) or a, "'grasp' is not finite"),
        (lambda a: a.__setitem__(2, a[1] + 0.001) or a, "dissection line is degenerate"),
        (lambda a: a.__setitem__(0, [2.0, 0.0, 0.0]) or a, "'start' is .* from the other"),
    ],
)
def test_bad_input_names_the_landmark(landmarks, mutate, message):
    with pytest.raises(InputError, match=message):
        compute_features(mutate(landmarks.copy()))


def test_batch_error_names_the_index(landmarks):
    batch = np.stack([landmarks] * 3)
    batch[2, 4] = np.nan
    with pytest.raises(InputError, match=r"landmarks\[2\]: landmark 'grasp'"):
        validate_landmarks(batch)


def test_dict_errors():
    with pytest.raises(InputError, match="missing \\['grasp'\\]"):
        Landmarks.from_dict(
            {"start": [0, 0, 0], "left": [0, 0, 0], "right": [1, 0, 0], "next": [0, 0, 0]}
        )
    with pytest.raises(InputError, match="'left' must be three numbers"):
        Landmarks.from_dict(
            {
                "start": [0, 0, 0],
                "left": [0, 0],
                "right": [0.1, 0, 0],
                "next": [0, 0, 0],
                "grasp": [0, 0, 0],
            }
        )


def test_limits_are_configurable(landmarks):
    with pytest.raises(InputError, match="degenerate"):
        validate_landmarks(landmarks, LandmarkLimits(min_dissection_line=0.05))
    with pytest.raises(InputError, match="min_dissection_line"):
        LandmarkLimits(min_dissection_line=-1)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda a: a.__setitem__((3, 1), np.nan), "landmark 'next' is not finite"),
        (lambda a: a.__setitem__((0, 0), -np.inf), "landmark 'start' is not finite"),
        (lambda a: a.__setitem__(2, a[1] + 0.001), "landmarks 'left' and 'right' are 1.73 mm"),
        (lambda a: a.__setitem__(1, [2.0, 0.0, 0.0]), "landmark 'start' is 0.501 m from the"),
        (lambda a: a.__setitem__(4, [1e200, 0.0, 0.0]), r"landmark '\w+' is inf m from the"),
    ],
)
def test_single_and_batch_checks_name_the_same_fault(landmarks, mutate, message):
    """One scene is checked with plain floats, a batch with one product; both then repeat the
    checks one by one for the message, which names the scene of a batch."""
    bad = landmarks.copy()
    mutate(bad)
    with pytest.raises(InputError, match=f"^landmarks: {message}"):
        compute_features(bad)
    batch = np.stack([landmarks, bad, landmarks])
    with pytest.raises(InputError, match=rf"^landmarks\[1\]: {message}"):
        compute_features(batch)


def test_check_scenes_gives_the_features_and_a_new_grasp_point(landmarks):
    from dkmp.landmarks import check_scenes

    rng = np.random.default_rng(1)
    batch = landmarks + rng.normal(0, 0.003, (6, 5, 3))
    for pts in (landmarks, batch):
        checked = check_scenes(pts)
        # Differences of two coordinates: exactly what the subtraction gives.
        reference = np.stack([pts[..., k, :] - pts[..., 0, :] for k in (1, 2, 3, 4)], axis=-2)
        np.testing.assert_array_equal(checked.features[..., :4, :], reference)
        np.testing.assert_array_equal(checked.features, compute_features(pts, limits=None))
        np.testing.assert_array_equal(checked.grasp, pts[..., 4, :])
        assert not np.shares_memory(checked.grasp, pts)


def test_limits_hold_exactly_where_the_distances_say(landmarks):
    """The combined comparison of the fast check decides as the distances do (up to rounding
    at the limit itself), for one scene and for a batch."""
    rng = np.random.default_rng(2)
    limits = LandmarkLimits()
    scenes, expected = [], []
    for _ in range(200):
        s = landmarks.copy()
        direction = rng.normal(size=3)
        s[2] = s[1] + direction / np.linalg.norm(direction) * rng.uniform(0.0049, 0.0051)
        s[0] += rng.normal(size=3) * rng.uniform(0.0, 0.2)
        others = [np.delete(s, k, axis=0).mean(axis=0) for k in range(5)]
        far = max(np.linalg.norm(s[k] - others[k]) for k in range(5))
        line = np.linalg.norm(s[2] - s[1])
        margin = min(abs(line - limits.min_dissection_line), abs(far - limits.max_extent))
        # The two checks compute these distances differently (norms of means here, squared
        # sums of differences from the centroid there): a few roundings of coordinates under
        # 0.5 m (~1e-16 m) apart; skip the scenes within 1e-12 m of a limit, where either
        # answer is right.
        if margin < 1e-12:
            continue
        scenes.append(s)
        expected.append(line >= limits.min_dissection_line and far <= limits.max_extent)
    assert 20 < sum(expected) < len(expected) - 20  # both sides of the limits are tried
    for s, ok in zip(scenes, expected):
        try:
            validate_landmarks(s, limits)
            passed = True
        except InputError:
            passed = False
        assert passed == ok
        batch = np.stack([landmarks, s])
        try:
            validate_landmarks(batch, limits)
            passed = True
        except InputError as exc:
            assert str(exc).startswith("landmarks[1]")
            passed = False
        assert passed == ok
