"""`dkmp reproduce`: the paper's evaluation (Table I, direction success, Fig. 4) in one run.

The phantom and ex vivo datasets are built once; for each of ``seeds`` repetitions both are
split anew as the paper splits them, DKMP, DeepMP, the reference baselines and the oracle are
trained on each scenario, and phantom → phantom, phantom → ex vivo and ex vivo → ex vivo are
evaluated on that repetition's test splits (:mod:`.run`, which also says how the seeds are
drawn).

The report (:mod:`.report`) gives, for every number, the mean over the repetitions and its 95 %
confidence interval (Student's t over the repetitions), the paper's own numbers (:mod:`.config`)
beside ours, where they agree, the region coverage of DKMP's calibrated endpoint region and one
attribution example.  Every method that sees landmarks sees the clicked ones
(``Demonstration.landmarks``), as in the paper; the row "DKMP (exact landmarks)" feeds the same
DKMP models the simulator's exact landmarks, so the cost of the click noise shows.

Modules
-------
* :mod:`.config`: the paper's numbers, the defaults and :class:`ReproduceConfig`.
* :mod:`.run`: the datasets, the repetitions, the methods and the summary (``metrics.json``).
* :mod:`.report`: the markdown report, its tables and its readings of the numbers.
"""

from dkmp.experiments.reproduce.config import (
    CONFIDENCE,
    DEFAULT_DEEPMP_SEEDS,
    DEFAULT_SEEDS,
    EXACT_ROW,
    METHODS,
    PAPER_IMAGE_SIZE,
    PAPER_INFERENCE_MS,
    PAPER_SIZES,
    PAPER_SUCCESS,
    PAPER_TABLE,
    PAPER_TEST_SIZES,
    SCENARIOS,
    SETTINGS,
    DatasetSource,
    ReproduceConfig,
)
from dkmp.experiments.reproduce.report import (
    BORDERLINE,
    DEGRADATION_SEEN,
    MAX_CROSS_CORRELATION,
    SOURCE_DESCRIPTIONS,
    WHY_WE_DIFFER,
    latency_table,
    render_report,
    success_table,
    table_i,
)
from dkmp.experiments.reproduce.run import (
    CI_FIELDS,
    endpoint_correlation,
    repetition_seeds,
    repetition_splits,
    run_reproduction,
    scenario_salt,
    simulated_source,
    with_exact_landmarks,
)

__all__ = [
    "BORDERLINE",
    "CI_FIELDS",
    "CONFIDENCE",
    "DEFAULT_DEEPMP_SEEDS",
    "DEFAULT_SEEDS",
    "DEGRADATION_SEEN",
    "EXACT_ROW",
    "MAX_CROSS_CORRELATION",
    "METHODS",
    "PAPER_IMAGE_SIZE",
    "PAPER_INFERENCE_MS",
    "PAPER_SIZES",
    "PAPER_SUCCESS",
    "PAPER_TABLE",
    "PAPER_TEST_SIZES",
    "SCENARIOS",
    "SETTINGS",
    "SOURCE_DESCRIPTIONS",
    "WHY_WE_DIFFER",
    "DatasetSource",
    "ReproduceConfig",
    "endpoint_correlation",
    "latency_table",
    "render_report",
    "repetition_seeds",
    "repetition_splits",
    "run_reproduction",
    "scenario_salt",
    "simulated_source",
    "success_table",
    "table_i",
    "with_exact_landmarks",
]
