"""Model directories: safetensors weights plus a versioned JSON description, never pickle.

A model directory holds::

    model.json          {"format": "dkmp-model", "kind": ..., "format_version": ...,
                         "weights": {"file": "weights.safetensors", "sha256": ...}, ...}
    weights.safetensors named float arrays

The checksums let :func:`load_model_dir` tell a truncated or swapped weights file from a good one
before anything is parsed, and an edited description from the one that was saved: changing
``frame`` or the ProMP's width in ``model.json`` would silently change every prediction, so
``description_sha256`` covers everything in it but itself (serialised canonically, with sorted
keys, so reformatting the file is harmless).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from dkmp._io import atomic_directory
from dkmp.errors import ModelFileError

FORMAT_NAME = "dkmp-model"
DESCRIPTION_FILE = "model.json"
WEIGHTS_FILE = "weights.safetensors"


def _description_sha256(desc: dict[str, Any]) -> str:
    """Checksum of a description without its own checksum entry, independent of formatting."""
    body = {k: v for k, v in desc.items() if k != "description_sha256"}
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(canonical.encode()).hexdigest()


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def save_model_dir(
    directory: str | os.PathLike,
    kind: str,
    version: int,
    description: dict[str, Any],
    arrays: dict[str, np.ndarray],
    extra_files: dict[str, str] | None = None,
    force: bool = False,
) -> None:
    """Write a model directory atomically.

    Parameters
    ----------
    directory : path-like
    kind : str
        What model this is (e.g. ``"dkmp-policy"``); checked on load.
    version : int
        Version of that kind's layout; checked on load.
    description : dict
        JSON-serialisable configuration and metadata.
    arrays : dict of str to ndarray
        Weights; stored as contiguous arrays in safetensors.
    extra_files : dict of str to str, optional
        Additional text files (e.g. a training curve as JSON).
    force : bool
        Replace an existing directory.
    """
    with atomic_directory(directory, force=force) as tmp:
        weights = tmp / WEIGHTS_FILE
        save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(weights))
        head = {
            "format": FORMAT_NAME,
            "kind": kind,
            "format_version": int(version),
            "weights": {"file": WEIGHTS_FILE, "sha256": _sha256(weights)},
        }
        full = {**head, **description}
        full["description_sha256"] = _description_sha256(full)
        (tmp / DESCRIPTION_FILE).write_text(json.dumps(full, indent=2) + "\n")
        for name, text in (extra_files or {}).items():
            (tmp / name).write_text(text)


def load_model_dir(
    directory: str | os.PathLike, kind: str, version: int
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a model directory written by :func:`save_model_dir`.

    Returns
    -------
    description : dict
    arrays : dict of str to ndarray

    Raises
    ------
    ModelFileError
        Missing directory or file, invalid JSON, another format, kind or version, a weights
        file whose checksum does not match (truncated or replaced), or unreadable weights.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ModelFileError(f"{directory}: no such directory (expected a saved model)")
    desc_path = directory / DESCRIPTION_FILE
    if not desc_path.is_file():
        raise ModelFileError(f"{directory}: {DESCRIPTION_FILE} is missing; not a dkmp model")
    try:
        desc = json.loads(desc_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{desc_path}: not valid JSON ({exc}); truncated?") from None
    if not isinstance(desc, dict) or desc.get("format") != FORMAT_NAME:
        raise ModelFileError(f"{desc_path}: not a dkmp model description")
    if desc.get("kind") != kind:
        raise ModelFileError(
            f"{directory}: holds a model of kind {desc.get('kind')!r}, expected {kind!r}"
        )
    if desc.get("format_version") != version:
        raise ModelFileError(
            f"{directory}: model format version {desc.get('format_version')!r}; this dkmp reads "
            f"version {version}"
        )
    if desc.get("description_sha256") != _description_sha256(desc):
        raise ModelFileError(
            f"{desc_path}: its content does not match the checksum it was saved with; the file "
            "was edited after saving (retrain, or restore the original)"
        )
    info = desc.get("weights")
    if not isinstance(info, dict) or not isinstance(info.get("file"), str):
        raise ModelFileError(f"{desc_path}: the 'weights' entry is missing or malformed")
    weights = directory / Path(info["file"]).name
    if not weights.is_file():
        raise ModelFileError(f"{directory}: '{weights.name}' is missing")
    if _sha256(weights) != info.get("sha256"):
        raise ModelFileError(
            f"{weights}: checksum does not match {DESCRIPTION_FILE}; the file is truncated or "
            "belongs to another model"
        )
    try:
        arrays = load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelFileError(f"{weights}: unreadable safetensors file ({exc})") from None
    return desc, arrays


def require_arrays(
    arrays: dict[str, np.ndarray],
    shapes: dict[str, tuple[int, ...]],
    where: str,
    exact: bool = False,
) -> None:
    """Raise :class:`ModelFileError` unless every named array exists with the given shape
    (and, with ``exact``, no other array does)."""
    extra = sorted(arrays.keys() - shapes.keys()) if exact else []
    if extra:
        raise ModelFileError(f"{where}: weights file holds unexpected arrays {extra}")
    for name, shape in shapes.items():
        if name not in arrays:
            raise ModelFileError(f"{where}: weight '{name}' is missing")
        if tuple(arrays[name].shape) != tuple(shape):
            raise ModelFileError(
                f"{where}: weight '{name}' has shape {tuple(arrays[name].shape)}, expected "
                f"{tuple(shape)}"
            )


def require_keys(description: dict[str, Any], keys: tuple[str, ...], where: str) -> None:
    """Raise :class:`ModelFileError` if the JSON description lacks one of ``keys``."""
    missing = [k for k in keys if k not in description]
    if missing:
        raise ModelFileError(f"{where}: '{DESCRIPTION_FILE}' lacks the entries {missing}")


PROMP_KIND = "dkmp-promp"
PROMP_VERSION = 1


def save_promp(promp: Any, directory: str | os.PathLike, force: bool = False) -> None:
    """Save a fitted :class:`dkmp.model.promp.ProMP` on its own (parameters as JSON, arrays as
    safetensors)."""
    save_model_dir(
        directory,
        PROMP_KIND,
        PROMP_VERSION,
        {"params": promp.get_params()},
        promp.get_state(),
        force=force,
    )


def load_promp(directory: str | os.PathLike) -> Any:
    """Load a ProMP written by :func:`save_promp`; :class:`ModelFileError` if invalid."""
    from dkmp.errors import InputError
    from dkmp.model.promp import ProMP

    desc, arrays = load_model_dir(directory, PROMP_KIND, PROMP_VERSION)
    if not isinstance(desc.get("params"), dict):
        raise ModelFileError(f"{directory}: model.json lacks the ProMP's 'params'")
    try:
        return ProMP.from_state(desc["params"], arrays)
    except (TypeError, KeyError, InputError) as exc:
        raise ModelFileError(f"{directory}: not a valid ProMP ({exc})") from None
