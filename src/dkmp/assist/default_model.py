"""The default model of the robotic assistance: DKMP trained on the simulated dataset.

``dkmp execute``, ``dkmp trial`` and ``dkmp gui`` without ``--model`` use the model this module
makes once per scenario and keeps in a cache: the paper-size simulated dataset of the scenario
(252 phantom or 270 ex vivo demonstrations, seed 0, the paper's split), DKMP trained on it with
seed 0.  The first call simulates and trains (a few minutes on two cores); later calls load.

The cache directory is ``$DKMP_CACHE`` if set, else ``$XDG_CACHE_HOME/dkmp`` (``~/.cache/dkmp``);
each model is named by the scenario, the simulator's generator version, the dkmp version and
the revision of the training recipe, so an upgrade never loads a stale model.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from dkmp.scenario import check_scenario

if TYPE_CHECKING:
    from dkmp.model.policy import DKMPPolicy

#: Demonstrations of the default datasets (the paper's numbers).
DEFAULT_DEMOS = {"phantom": 252, "ex-vivo": 270}
#: Seed of the default dataset and training.
DEFAULT_SEED = 0
#: Revision of what training makes of the same data, in the cache name: raised when a change
#: would give a cached model different behaviour (2: the envelope's grasp-side limit is
#: calibrated on the training scenes).
RECIPE_REVISION = 2


def cache_dir(environ: os._Environ | dict | None = None) -> Path:
    """Where default models are kept (see the module docstring)."""
    env = os.environ if environ is None else environ
    if env.get("DKMP_CACHE"):
        return Path(env["DKMP_CACHE"])
    base = env.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dkmp"


def default_model_path(scenario: str, cache: Path | None = None) -> Path:
    """Directory of the default model of ``scenario`` in the cache."""
    from dkmp import __version__
    from dkmp.sim.generate import GENERATOR_VERSION

    check_scenario(scenario)
    root = cache or cache_dir()
    name = f"{scenario}-sim{GENERATOR_VERSION}-dkmp{__version__}-r{RECIPE_REVISION}"
    return root / "models" / name


def default_model(
    scenario: str,
    cache: Path | None = None,
    n_workers: int = 2,
    say: Callable[[str], None] = lambda text: None,
) -> DKMPPolicy:
    """The default model of ``scenario``: loaded from the cache, or simulated, trained and
    cached (atomically: a killed run leaves no half model).

    Parameters
    ----------
    scenario : str
    cache : Path, optional
        Cache directory (default :func:`cache_dir`).
    n_workers : int
        Simulation processes for the first call.
    say : callable
        Receives one line per stage (for the command line's progress).
    """
    from dkmp.model.policy import DKMPPolicy

    path = default_model_path(scenario, cache)
    if (path / "model.json").is_file():
        say(f"default model: {path}")
        return DKMPPolicy.load(path)
    from dkmp.sim.generate import generate_dataset

    n = DEFAULT_DEMOS[scenario]
    say(f"default model: simulating {n} {scenario} demonstrations (once; cached in {path})")
    data = generate_dataset(scenario, n, DEFAULT_SEED, n_workers=n_workers, progress=False)
    say("default model: training DKMP")
    policy = DKMPPolicy()
    policy.fit(data.subset("train"), data.subset("val"))
    policy.training_summary["scenario"] = scenario
    policy.training_summary["data"] = f"simulated, {n} demonstrations, seed {DEFAULT_SEED}"
    path.parent.mkdir(parents=True, exist_ok=True)
    policy.save(path, force=True)
    return policy
