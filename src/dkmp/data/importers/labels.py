"""The labels sidecar: next-dissection-point class and the five landmarks of each demonstration.

A bag holds motions, forces and pictures; what a surgeon clicked (the five landmarks) and the
class of the next dissection point are labels, kept in a small TOML or JSON file beside the bag
and keyed by the demonstration's index in the bag (0, 1, ... in time order, as the topic map's
``[demos]`` cuts it, counting the ones that are skipped)::

    specimen = "liver-2"          # optional, overrides the topic map's
    frame = "zed2_left_camera"    # optional: frame of the coordinates (default: the base frame)

    [demos.0]
    next_class = "left"           # left | middle | right
    start = [0.412, -0.031, 0.102]   # metres
    left  = [0.385, 0.030, 0.113]
    right = [0.441, 0.029, 0.110]
    next  = [0.398, 0.031, 0.112]
    grasp = [0.413, 0.008, 0.117]

    [demos.1]
    skip = true                   # a botched demonstration: not imported (logged)

JSON has the same shape: ``{"frame": ..., "demos": {"0": {"next_class": ..., ...}}}``.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.data import CLASSES
from dkmp.data.importers import _schema as v
from dkmp.data.importers._schema import Table
from dkmp.errors import InputError
from dkmp.landmarks import LANDMARK_NAMES, validate_landmarks


@dataclass(frozen=True, eq=False)
class DemoLabel:
    """The labels of one demonstration.

    Attributes
    ----------
    index : int
        The demonstration's index in the bag.
    skip : bool
        Leave this demonstration out.
    next_class : str or None
        ``left``, ``middle`` or ``right`` (None only when skipped).
    landmarks : ndarray, shape (5, 3), or None
        ``start, left, right, next, grasp`` in metres, in :attr:`Labels.frame` (None only when
        skipped).
    specimen : str or None
        Overrides the file's and the topic map's specimen.
    """

    index: int
    skip: bool
    next_class: str | None
    landmarks: np.ndarray | None
    specimen: str | None


@dataclass(frozen=True)
class Labels:
    """A validated labels file.

    Attributes
    ----------
    path : Path
    content : dict
        As parsed, for the dataset's provenance.
    frame : str or None
        Frame of the landmark coordinates; None means the topic map's base frame.
    specimen : str or None
    demos : dict of int to DemoLabel
    """

    path: Path
    content: dict[str, Any]
    frame: str | None
    specimen: str | None
    demos: dict[int, DemoLabel]


_DEMO_KEYS = ("next_class", *LANDMARK_NAMES, "specimen", "skip")


def _demo(t: Table, index: int) -> DemoLabel:
    skip = t.get("skip", v.flag, False)
    specimen = t.get("specimen", v.text)
    get = t.get if skip else t.require
    next_class = get("next_class", v.choice(CLASSES))
    points = [get(name, v.vector3) for name in LANDMARK_NAMES]
    if skip:
        return DemoLabel(index, True, next_class, None, specimen)
    landmarks = np.array(points, dtype=float)
    try:
        validate_landmarks(landmarks, what="landmarks")
    except InputError as exc:
        raise InputError(f"{t.file}: key '{t.prefix}': {exc}") from None
    return DemoLabel(index, False, next_class, landmarks, specimen)


def _demo_index(file: Path, key: str) -> int:
    if not key.isdigit():
        raise InputError(
            f"{file}: key 'demos.{key}': expected a demonstration index 0, 1, 2, ... as the key"
        )
    return int(key)


def parse_labels(content: dict[str, Any], path: Path) -> Labels:
    """Validate parsed ``content`` (read from ``path``) into :class:`Labels`.

    Raises
    ------
    InputError
        Naming ``path`` and the key: unknown, missing, of the wrong kind, or implausible
        landmarks.
    """
    top = Table(path, content, "", ("frame", "specimen", "demos"))
    frame = top.get("frame", v.frame_name)
    specimen = top.get("specimen", v.text)
    table = top.table("demos", None, required=True)
    demos = {}
    for key in table.data:
        index = _demo_index(path, key)
        demos[index] = _demo(table.table(key, _DEMO_KEYS), index)
    if not demos:
        raise InputError(f"{path}: key 'demos': holds no demonstration")
    return Labels(path, content, frame, specimen, dict(sorted(demos.items())))


def load_labels(path: str | Path) -> Labels:
    """Read and validate a labels file (``.toml`` or ``.json``).

    Raises
    ------
    InputError
        Missing or unparsable file, or invalid content (naming the file and the key).
    """
    path = Path(path)
    if path.suffix.lower() not in (".toml", ".json"):
        raise InputError(f"{path}: labels file must end in .toml or .json")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such labels file") from None
    except (UnicodeDecodeError, IsADirectoryError) as exc:
        raise InputError(f"{path}: not a readable labels file ({exc})") from None
    try:
        content = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{path}: not valid {path.suffix[1:].upper()} ({exc})") from None
    return parse_labels(content, path)
