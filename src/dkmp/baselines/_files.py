"""Saved-model directories of the baselines: ``model.json`` + ``weights.safetensors``.

Layout of every baseline directory::

    model.json            {"format": <name>, "format_version": <int>, "weights_sha256": <hex>,
                           ...method-specific description...}
    weights.safetensors   named float arrays (safetensors; never a pickle)

The JSON records the SHA-256 of the weights file, so a truncated, edited or swapped weights file
is reported as such instead of loading garbage.  Directories are written atomically
(:func:`dkmp._io.atomic_directory`).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import safetensors
import safetensors.numpy

from dkmp._io import atomic_directory
from dkmp.errors import InputError, ModelFileError

MODEL_JSON = "model.json"
WEIGHTS_FILE = "weights.safetensors"
_HASH_CHUNK = 1 << 20  # bytes read at a time when hashing the weights file


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(_HASH_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def write_model(
    directory: str | os.PathLike,
    format_name: str,
    format_version: int,
    description: dict[str, Any],
    arrays: dict[str, np.ndarray],
    force: bool = False,
) -> None:
    """Write a model directory atomically.

    Parameters
    ----------
    directory : path-like
        Output directory; must not exist unless ``force``.
    format_name, format_version : str, int
        Identify the kind of model; checked by :func:`read_model`.
    description : dict
        JSON-serialisable description (configuration, training history...).
    arrays : dict of str to ndarray
        Named arrays to store (copied to contiguous arrays; the caller's arrays are untouched).
    force : bool
        Replace an existing directory.

    Raises
    ------
    OutputExistsError
        ``directory`` exists and ``force`` is false.
    """
    reserved = {"format", "format_version", "weights_sha256"} & description.keys()
    if reserved:
        raise InputError(f"description: keys {sorted(reserved)} are reserved")
    with atomic_directory(directory, force=force) as tmp:
        weights = tmp / WEIGHTS_FILE
        safetensors.numpy.save_file(
            {k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(weights)
        )
        meta = {
            "format": format_name,
            "format_version": int(format_version),
            "weights_sha256": _sha256(weights),
            **description,
        }
        (tmp / MODEL_JSON).write_text(json.dumps(meta, indent=2) + "\n")


def read_model(
    directory: str | os.PathLike, format_name: str, format_version: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read and check a model directory written by :func:`write_model`.

    Returns
    -------
    description : dict
        The JSON description (including ``format`` and ``format_version``).
    arrays : dict of str to ndarray

    Raises
    ------
    ModelFileError
        Missing directory or file, invalid JSON, another format or version, or a weights file
        that is truncated or does not match its recorded checksum.
    """
    path = Path(directory)
    what = f"{format_name} model directory {path}"
    if not path.is_dir():
        raise ModelFileError(f"{what}: no such directory")
    meta_path, weights_path = path / MODEL_JSON, path / WEIGHTS_FILE
    for p in (meta_path, weights_path):
        if not p.is_file():
            raise ModelFileError(f"{what}: file '{p.name}' is missing (not a saved model?)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{what}: '{MODEL_JSON}' is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != format_name:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ModelFileError(
            f"{what}: '{MODEL_JSON}' describes format {found!r}, expected {format_name!r} "
            "(a different kind of model?)"
        )
    if meta.get("format_version") != format_version:
        raise ModelFileError(
            f"{what}: format version {meta.get('format_version')!r}; this dkmp reads version "
            f"{format_version}"
        )
    if _sha256(weights_path) != meta.get("weights_sha256"):
        raise ModelFileError(
            f"{what}: '{WEIGHTS_FILE}' does not match the checksum recorded in '{MODEL_JSON}' "
            "(truncated, edited or from another model)"
        )
    try:
        arrays = safetensors.numpy.load_file(str(weights_path))
    except (safetensors.SafetensorError, OSError, ValueError) as exc:
        raise ModelFileError(f"{what}: '{WEIGHTS_FILE}' is unreadable ({exc})") from None
    return meta, arrays


def require_arrays(
    arrays: dict[str, np.ndarray], shapes: dict[str, tuple[int, ...]], what: str
) -> None:
    """Raise :class:`ModelFileError` unless ``arrays`` holds exactly ``shapes``."""
    missing = sorted(shapes.keys() - arrays.keys())
    extra = sorted(arrays.keys() - shapes.keys())
    if missing or extra:
        raise ModelFileError(
            f"{what}: weights file holds the wrong arrays (missing {missing or 'none'}, "
            f"unexpected {extra or 'none'})"
        )
    for name, shape in shapes.items():
        if tuple(arrays[name].shape) != tuple(shape):
            raise ModelFileError(
                f"{what}: array '{name}' has shape {tuple(arrays[name].shape)}, expected "
                f"{tuple(shape)}"
            )


def require_keys(meta: dict[str, Any], keys: tuple[str, ...], what: str) -> None:
    """Raise :class:`ModelFileError` if the JSON description lacks one of ``keys``."""
    missing = [k for k in keys if k not in meta]
    if missing:
        raise ModelFileError(f"{what}: '{MODEL_JSON}' lacks the entries {missing}")
