"""Probabilistic movement primitives (ProMP): phase → basis → weight distribution.

A trajectory ``y(z)`` of ``D`` dimensions over the phase ``z ∈ [0, 1]`` is ``Ψ(z) w`` with
``Ψ(z) = I_D ⊗ φ(z)ᵀ`` and normalized Gaussian basis functions ``φ`` (Paraschos et al., 2013,
paper ref. [26]).  The weight distribution ``w ~ N(μ_w, Σ_w)`` and the observation noise ``σ²``
are learned by maximum a-posteriori Expectation-Maximization (Gomez-Gonzalez et al., 2016,
paper ref. [28]) from demonstrations of any length and sampling time.  Conditioning on start,
via and end points is Gaussian conditioning (Paraschos et al., 2013, Eq. 5).

The package, in the order a trajectory is built:

* :mod:`~dkmp.model.promp.basis`: time → phase, and the normalized Gaussian basis;
* :mod:`~dkmp.model.promp.demos`: demonstrations → the per-group sums EM needs;
* :mod:`~dkmp.model.promp.em`: the MAP-EM (plain and SQUAREM, grouped and whitened) and priors;
* :mod:`~dkmp.model.promp.model`: :class:`ProMP`, :class:`WeightDistribution` and
  :class:`ProMPConditioner` — the primitive, its fit and its conditioning.

It knows nothing of files, torch or the simulator, and imports scipy only to fit.
"""

from dkmp.model.promp.basis import NormalizedGaussianBasis, phase_from_time, resample
from dkmp.model.promp.demos import PHASE_TOLERANCE
from dkmp.model.promp.em import ACCELERATIONS
from dkmp.model.promp.model import ProMP, ProMPConditioner, WeightDistribution

__all__ = [
    "ACCELERATIONS",
    "PHASE_TOLERANCE",
    "NormalizedGaussianBasis",
    "ProMP",
    "ProMPConditioner",
    "WeightDistribution",
    "phase_from_time",
    "resample",
]
