"""The settling tail of a predicted trajectory is dropped before execution (the back-swing of
the ProMP mean made the executor's path turn by up to 80° within a millimetre: force spikes)."""

from __future__ import annotations

import numpy as np
import pytest

from dkmp.assist.assisted import trim_settling_tail
from dkmp.errors import InputError
from dkmp.robot.control.executor import retraction_vector


def _bell(n: int = 100) -> np.ndarray:
    """A straight retraction along +y with a bell-shaped speed profile, shape (n, 3)."""
    phase = np.linspace(0.0, 1.0, n)
    y = 0.04 * (phase - np.sin(2 * np.pi * phase) / (2 * np.pi))
    return np.stack([np.zeros(n), y, 0.5 * y], axis=1)


#: The last 20 points (mm) of a phantom prediction of the default model (seed 2, first step):
#: the mean slows down, overshoots and swings back by 0.6 mm.
REAL_TAIL_MM = np.array(
    [
        [-24.17, 18.95, 17.51],
        [-24.43, 19.56, 17.77],
        [-24.67, 20.15, 18.02],
        [-24.88, 20.72, 18.26],
        [-25.08, 21.26, 18.49],
        [-25.25, 21.76, 18.69],
        [-25.39, 22.22, 18.88],
        [-25.51, 22.63, 19.05],
        [-25.61, 22.99, 19.19],
        [-25.69, 23.30, 19.30],
        [-25.74, 23.56, 19.39],
        [-25.77, 23.76, 19.45],
        [-25.78, 23.90, 19.49],
        [-25.77, 23.99, 19.51],
        [-25.75, 24.04, 19.50],
        [-25.71, 24.04, 19.47],
        [-25.66, 23.99, 19.42],
        [-25.60, 23.91, 19.36],
        [-25.53, 23.80, 19.28],
        [-25.45, 23.66, 19.18],
    ]
)


def test_overshoot_and_back_swing_of_a_real_prediction_are_dropped():
    head = np.linspace([0.0, 0.0, 0.0], REAL_TAIL_MM[0], 81)[:-1]
    traj = np.vstack([head, REAL_TAIL_MM]) * 1e-3
    kept = trim_settling_tail(traj)
    assert 80 < len(kept) <= 93  # the swing back (from point 94 on) and the slow end go
    np.testing.assert_array_equal(kept, traj[: len(kept)])  # a prefix, copied
    # The continuation goes on the way the retraction went, not back down.
    before = traj[85] - traj[80]
    direction = retraction_vector(kept)
    assert direction @ before / np.linalg.norm(before) > 0.95
    assert retraction_vector(traj) @ before < 0  # what the untrimmed mean would have done
    assert np.linalg.norm(kept[-1] - traj[-1]) < 1e-3


def test_smooth_stop_keeps_all_but_the_slowest_steps():
    path = _bell()
    kept = trim_settling_tail(path)
    assert 80 < len(kept) < len(path)
    assert np.linalg.norm(kept[-1] - path[-1]) < 2e-3  # 3 % of the path


def test_fast_back_swing_is_cut_at_its_turn():
    path = _bell(60)[:45]  # still fast at its end
    back = path[-1] - np.outer(np.arange(1, 6), [0.0, 3e-4, 1.5e-4])
    kept = trim_settling_tail(np.vstack([path, back]))
    assert len(kept) <= len(path)
    assert retraction_vector(kept) @ np.array([0.0, 2.0, 1.0]) > 0


def test_a_trajectory_without_tail_and_a_still_one_are_kept():
    line = np.outer(np.linspace(0, 1, 20), [0.01, 0.02, 0.0])
    assert np.array_equal(trim_settling_tail(line), line)
    still = np.zeros((5, 3))
    assert np.array_equal(trim_settling_tail(still), still)


def test_curved_retraction_keeps_its_turn():
    # Stretch ventrally, then turn cranially (a quarter circle): no step points backwards.
    a = np.linspace(0.0, np.pi / 2, 80)
    arc = np.stack([np.zeros_like(a), 0.03 * (1 - np.cos(a)), 0.03 * np.sin(a)], axis=1)
    kept = trim_settling_tail(arc)
    assert len(kept) == len(arc)


def test_bad_shape_is_refused():
    with pytest.raises(InputError, match="trajectory"):
        trim_settling_tail(np.zeros((1, 3)))
