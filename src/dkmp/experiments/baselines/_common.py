"""Input checks and data access shared by the baselines."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dkmp.data import Demonstration, stack_landmarks
from dkmp.errors import InputError
from dkmp.landmarks import GRASP, compute_features, validate_landmarks
from dkmp.model.promp import phase_from_time

#: Smallest useful number of trajectory samples (start and end).
MIN_STEPS = 2


def check_demos(demos: object, what: str, allow_empty: bool = False) -> list[Demonstration]:
    """Return ``demos`` as a list after checking it holds :class:`Demonstration` objects."""
    if isinstance(demos, Demonstration) or not isinstance(demos, Sequence):
        raise InputError(f"{what}: expected a list of Demonstration, got {type(demos).__name__}")
    out = list(demos)
    if not out and not allow_empty:
        raise InputError(f"{what}: expected at least one demonstration, got an empty list")
    for i, d in enumerate(out):
        if not isinstance(d, Demonstration):
            raise InputError(f"{what}[{i}]: expected a Demonstration, got {type(d).__name__}")
    return out


def check_n_steps(n_steps: object) -> int:
    """``n_steps`` as an int >= 2."""
    if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer):
        raise InputError(f"n_steps: expected an integer >= {MIN_STEPS}, got {n_steps!r}")
    if n_steps < MIN_STEPS:
        raise InputError(f"n_steps: expected an integer >= {MIN_STEPS}, got {n_steps}")
    return int(n_steps)


def phases(n_steps: int) -> np.ndarray:
    """The evaluation phases ``linspace(0, 1, n_steps)``, shape (n_steps,)."""
    return np.linspace(0.0, 1.0, n_steps)


def flat_features(demos: Sequence[Demonstration], what: str) -> np.ndarray:
    """The 21 numbers of Eq. 1 per demonstration, shape (N, 21); landmarks are validated."""
    try:
        feats = compute_features(stack_landmarks(demos))
    except InputError as exc:
        raise InputError(f"{what}: {exc}") from None
    return feats.reshape(len(demos), -1)


def grasp_points(demos: Sequence[Demonstration]) -> np.ndarray:
    """``p_grasp`` of each demonstration, shape (N, 3); landmarks are validated."""
    return validate_landmarks(stack_landmarks(demos), what="demos landmarks")[:, GRASP]


def trajectory_lists(
    demos: Sequence[Demonstration],
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Copies of the positions (T_i, 3) and times (T_i,) of each demonstration, for the ProMP."""
    return (
        [np.array(d.positions, dtype=float) for d in demos],
        [np.array(d.time, dtype=float) for d in demos],
    )


def check_times(demos: Sequence[Demonstration], what: str) -> None:
    """Raise :class:`InputError` naming the demonstration if its time axis is unusable."""
    for i, d in enumerate(demos):
        try:
            phase_from_time(d.time)
        except InputError as exc:
            raise InputError(f"{what}[{i}].{exc}") from None
        if np.shape(d.positions) != (np.size(d.time), 3):
            raise InputError(
                f"{what}[{i}].positions: expected shape ({np.size(d.time)}, 3) like its time, "
                f"got {np.shape(d.positions)}"
            )


def check_fit_data(train: object, val: object) -> tuple[list[Demonstration], list[Demonstration]]:
    """The ``train`` and ``val`` demonstrations of a method's ``fit``, checked: at least two for
    training (a ProMP needs two), at least one for validation, each with usable times."""
    train_demos = check_demos(train, "train")
    val_demos = check_demos(val, "val")
    if len(train_demos) < 2:
        raise InputError(f"train: expected at least 2 demonstrations, got {len(train_demos)}")
    check_times(train_demos, "train")
    check_times(val_demos, "val")
    return train_demos, val_demos
