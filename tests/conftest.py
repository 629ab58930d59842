"""Shared fixtures: small toy datasets and one trained policy per session (fast)."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import pytest
import torch

from dkmp.data.synthetic import toy_dataset
from dkmp.model.endpoint import TrainingConfig
from dkmp.model.policy import DKMPConfig, DKMPPolicy
from dkmp.sim._mujoco import set_gl_default

# A headless GL backend before any test's importorskip("mujoco") imports MuJoCo (which reads
# MUJOCO_GL once, at import): the suite must not depend on the caller having set it.
set_gl_default()

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def toy_phantom():
    return toy_dataset("phantom", 90, seed=3)


@pytest.fixture(scope="session")
def fast_config() -> DKMPConfig:
    return DKMPConfig(
        training=TrainingConfig(
            max_epochs=250,
            patience=250,
            lr_step_epochs=150,
            learning_rate=1e-3,
            progress=False,
            seed=1,
        )
    )


@pytest.fixture(scope="session")
def trained_policy(toy_phantom, fast_config) -> DKMPPolicy:
    return DKMPPolicy(fast_config).fit(toy_phantom.subset("train"), toy_phantom.subset("val"))


@pytest.fixture()
def landmarks(toy_phantom) -> np.ndarray:
    """A plausible scene inside the toy training envelope (metres): start, left, right, next,
    grasp — a held-out scene of the toy phantom set."""
    return toy_phantom.subset("test")[0].landmarks.copy()


@pytest.fixture()
def hand_landmarks() -> np.ndarray:
    """A hand-made plausible scene (metres), near but outside the toy training envelope."""
    return np.array(
        [
            [0.0, 0.0, 0.0],
            [-0.02, 0.05, 0.01],
            [0.02, 0.05, 0.01],
            [-0.01, 0.05, 0.01],
            [0.0, 0.02, 0.015],
        ]
    )


@pytest.fixture(scope="session")
def sim_policy_dir(tmp_path_factory, fast_config):
    """A DKMP model trained on a small simulated phantom dataset (for the assistance tests)."""
    pytest.importorskip("mujoco")
    import dkmp.sim  # noqa: F401  (headless MuJoCo first)
    from dkmp.sim.generate import generate_dataset

    data = generate_dataset("phantom", 18, seed=11, n_workers=1, progress=False)
    policy = DKMPPolicy(fast_config).fit(data.subset("train"), data.subset("val"))
    path = tmp_path_factory.mktemp("sim-model") / "model"
    policy.save(path)
    return path
