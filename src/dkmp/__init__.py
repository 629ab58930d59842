"""dkmp: domain knowledge-informed movement primitives for robotic gallbladder retraction.

The package follows the data flow of the paper (``shared/paper``):
landmarks → features (Eq. 1) → endpoint network (Eq. 2) → ProMP conditioning → trajectory,
and the evaluation of Eq. 3, Eq. 4 and the direction rating.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

#: What ``import dkmp`` offers, and from where: imported when first asked for, so that
#: ``import dkmp`` (every ``dkmp.x`` import starts with it) loads nothing heavy.
_EXPORTS = {
    "DatasetError": "dkmp.errors",
    "DkmpError": "dkmp.errors",
    "InputError": "dkmp.errors",
    "ModelFileError": "dkmp.errors",
    "FEATURE_NAMES": "dkmp.landmarks",
    "LANDMARK_NAMES": "dkmp.landmarks",
    "Landmarks": "dkmp.landmarks",
    "compute_features": "dkmp.landmarks",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'dkmp' has no attribute {name!r}")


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
