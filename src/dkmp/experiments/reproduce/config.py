"""What a reproduction runs, and the paper's numbers it is compared with.

The paper's values (Table I, the direction success rates, DKMP's inference time, the dataset and
test-set sizes) are kept here, in one place: the run (:mod:`.run`) writes Table I and the
success rates into ``metrics.json`` beside ours, and the report (:mod:`.report`) compares ours
with them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from dkmp.data import DemonstrationSet
from dkmp.errors import InputError
from dkmp.experiments.methods import EVALUATED
from dkmp.model.policy import DKMPConfig

METHODS = EVALUATED  # what reproduce compares by default (every method and the oracle)

#: (evaluated on, trained on), in the order of Table I.
SETTINGS: tuple[tuple[str, str], ...] = (
    ("phantom", "phantom"),
    ("ex-vivo", "phantom"),
    ("ex-vivo", "ex-vivo"),
)
SCENARIOS = ("phantom", "ex-vivo")

#: Table I of the paper: (p, σ_p, τ, σ_τ) in mm, by (evaluated on, trained on, method).
PAPER_TABLE: dict[tuple[str, str, str], tuple[float, float, float, float]] = {
    ("phantom", "phantom", "DKMP"): (17.7, 11.8, 12.0, 6.3),
    ("phantom", "phantom", "DeepMP"): (19.3, 13.9, 12.2, 7.3),
    ("ex-vivo", "phantom", "DKMP"): (44.7, 33.6, 27.0, 18.7),
    ("ex-vivo", "phantom", "DeepMP"): (58.4, 23.6, 35.9, 12.6),
    ("ex-vivo", "ex-vivo", "DKMP"): (12.2, 10.8, 8.4, 5.6),
    ("ex-vivo", "ex-vivo", "DeepMP"): (10.5, 9.0, 8.3, 4.0),
}
#: Direction success rates of DKMP reported in Sec. IV.A.
PAPER_SUCCESS: dict[tuple[str, str], float] = {
    ("phantom", "phantom"): 1.00,
    ("ex-vivo", "phantom"): 0.78,
    ("ex-vivo", "ex-vivo"): 0.94,
}
#: DKMP's prediction time on CPU reported in Sec. IV.B (ms).
PAPER_INFERENCE_MS = {"phantom": 3.4, "ex-vivo": 5.3}
#: Demonstrations per scenario in the paper (Sec. IV.A): the default dataset sizes.
PAPER_SIZES = {"phantom": 252, "ex-vivo": 270}
#: Test-set sizes of the paper (Sec. IV.A), used for the standard errors of its Table I.
PAPER_TEST_SIZES = {"phantom": 27, "ex-vivo": 36}
#: Side of DeepMP's input image in the paper (pixels); ours is smaller (CPU time).
PAPER_IMAGE_SIZE = 256

#: The row of the DKMP models evaluated on the exact (not clicked) landmarks.
EXACT_ROW = "DKMP (exact landmarks)"
#: Repetitions of split and training by default, and how many of them train DeepMP (far the
#: slowest method; the whole default run has to fit in 10 minutes on two cores).
DEFAULT_SEEDS = 5
DEFAULT_DEEPMP_SEEDS = 2
#: Level of the confidence intervals over repetitions.
CONFIDENCE = 0.95

DatasetSource = Callable[[str, int, int], DemonstrationSet]
"""``source(scenario, n_demos, seed)`` → a dataset (its stored split is not used)."""


@dataclass(frozen=True)
class ReproduceConfig:
    """What one reproduction runs.

    Parameters
    ----------
    n_demos : dict
        Demonstrations per scenario (default: the paper's, :data:`PAPER_SIZES`).
    seeds : int
        Repetitions of split, training and evaluation on the same data (named by the seeds
        ``seed, seed+1, ...``; :func:`~dkmp.experiments.reproduce.run.repetition_seeds` draws
        the split and training seeds from them).
    deepmp_seeds : int
        DeepMP is trained in the first ``min(deepmp_seeds, seeds)`` repetitions only (time).
    seed : int
        Data seed, and the first repetition's seed.
    methods : tuple of str
        Some of :data:`METHODS` (:data:`dkmp.experiments.methods.EVALUATED`).
    n_steps : int
        Trajectory points compared in Eq. 4.
    dkmp : DKMPConfig
    deepmp : object or None
        A ``dkmp.experiments.baselines.DeepMPConfig``; None takes :func:`default_deepmp_config`.
        Without
        a crop of its own, DeepMP crops to the square that holds the gallbladder, the dissection
        line and both tool tips in the *training* images
        (:func:`dkmp.experiments.methods.deepmp_crop`).
    confidence : float
        Level of the confidence intervals over the repetitions.
    workers : int
        Processes that run the repetitions' jobs (one job: the methods trained on one scenario
        in one repetition); the results are the same for any number.  With more than one, the
        torch threads are shared out among them.
    progress : bool
    """

    n_demos: dict[str, int] = field(default_factory=lambda: dict(PAPER_SIZES))
    seeds: int = DEFAULT_SEEDS
    deepmp_seeds: int = DEFAULT_DEEPMP_SEEDS
    seed: int = 0
    methods: tuple[str, ...] = METHODS
    n_steps: int = 100
    dkmp: DKMPConfig = field(default_factory=DKMPConfig)
    deepmp: Any = None
    confidence: float = CONFIDENCE
    workers: int = 1
    progress: bool = True

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise InputError(f"methods: unknown {unknown}; expected some of {', '.join(METHODS)}")
        for name in ("seeds", "deepmp_seeds", "workers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed: expected an integer >= 0, got {self.seed!r}")
        if set(self.n_demos) != set(SCENARIOS):
            raise InputError(f"n_demos: expected sizes for {', '.join(SCENARIOS)}")
        if not (isinstance(self.confidence, float) and 0.5 <= self.confidence < 1):
            raise InputError(f"confidence: expected a level in [0.5, 1), got {self.confidence!r}")

    @property
    def repetition_seeds(self) -> list[int]:
        """The seeds naming the repetitions, ``seed, seed+1, ...``."""
        return [self.seed + k for k in range(self.seeds)]

    @property
    def n_deepmp(self) -> int:
        """Repetitions that train DeepMP (0 when it is not among the methods)."""
        return min(self.deepmp_seeds, self.seeds) if "DeepMP" in self.methods else 0
