"""Saved-model directories of the baselines: the layout of :mod:`dkmp.persist`.

Every baseline is saved as ``model.json`` (with its format name as the model *kind*, its
version, and the SHA-256 of the weights) plus ``weights.safetensors``; see :mod:`dkmp.persist`
for the checks made on load.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from dkmp.errors import ModelFileError
from dkmp.persist import DESCRIPTION_FILE as MODEL_JSON
from dkmp.persist import WEIGHTS_FILE, load_model_dir, save_model_dir
from dkmp.persist import require_arrays as _require_arrays

__all__ = [
    "MODEL_JSON",
    "WEIGHTS_FILE",
    "read_model",
    "require_arrays",
    "require_keys",
    "write_model",
]


def write_model(
    directory: str | os.PathLike,
    format_name: str,
    format_version: int,
    description: dict[str, Any],
    arrays: dict[str, np.ndarray],
    force: bool = False,
) -> None:
    """Write a baseline's model directory atomically (:func:`dkmp.persist.save_model_dir`)."""
    save_model_dir(directory, format_name, format_version, description, arrays, force=force)


def read_model(
    directory: str | os.PathLike, format_name: str, format_version: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and check a directory written by :func:`write_model`."""
    return load_model_dir(directory, format_name, format_version)


def require_arrays(
    arrays: dict[str, np.ndarray], shapes: dict[str, tuple[int, ...]], what: str
) -> None:
    """Raise :class:`ModelFileError` unless ``arrays`` holds exactly ``shapes``."""
    _require_arrays(arrays, shapes, what, exact=True)


def require_keys(meta: dict[str, Any], keys: tuple[str, ...], what: str) -> None:
    """Raise :class:`ModelFileError` if the JSON description lacks one of ``keys``."""
    missing = [k for k in keys if k not in meta]
    if missing:
        raise ModelFileError(f"{what}: '{MODEL_JSON}' lacks the entries {missing}")
