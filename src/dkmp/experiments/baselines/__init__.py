"""Baselines the paper compares DKMP against (Sec. III.D, Table I), and simple references.

Every method has the same interface, used by the evaluation::

    method.fit(train, val) -> method
    method.predict_trajectories(demos, n_steps=100) -> (N, n_steps, 3) positions in metres
    method.save(directory, force=False)
    Method.load(directory)            # ModelFileError if missing, truncated or foreign

* :class:`DeepMP` — deep movement primitives (paper ref. [21]): RGB image → convolutional
  autoencoder → CNN head → ProMP weights;
* :class:`NearestNeighbourBaseline`, :class:`RidgeBaseline`, :class:`ProMPMeanBaseline` —
  references on the 21 features of Eq. 1 that show how much a network adds.
"""

from dkmp.experiments.baselines.deepmp import DeepMP, DeepMPConfig
from dkmp.experiments.baselines.reference import (
    NearestNeighbourBaseline,
    ProMPMeanBaseline,
    ProMPMeanConfig,
    RidgeBaseline,
    RidgeConfig,
)

#: The baseline classes by their ``name``.
BASELINES = {
    cls.name: cls for cls in (DeepMP, NearestNeighbourBaseline, RidgeBaseline, ProMPMeanBaseline)
}

__all__ = [
    "BASELINES",
    "DeepMP",
    "DeepMPConfig",
    "NearestNeighbourBaseline",
    "ProMPMeanBaseline",
    "ProMPMeanConfig",
    "RidgeBaseline",
    "RidgeConfig",
]
