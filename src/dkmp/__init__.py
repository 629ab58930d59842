"""dkmp: domain knowledge-informed movement primitives for robotic gallbladder retraction.

The package follows the data flow of the paper (``shared/paper``):
landmarks → features (Eq. 1) → endpoint network (Eq. 2) → ProMP conditioning → trajectory,
and the evaluation of Eq. 3, Eq. 4 and the direction rating.
"""

from dkmp.errors import DatasetError, DkmpError, InputError, ModelFileError
from dkmp.landmarks import FEATURE_NAMES, LANDMARK_NAMES, Landmarks, compute_features

__version__ = "0.1.0"

__all__ = [
    "FEATURE_NAMES",
    "LANDMARK_NAMES",
    "DatasetError",
    "DkmpError",
    "InputError",
    "Landmarks",
    "ModelFileError",
    "compute_features",
    "__version__",
]
