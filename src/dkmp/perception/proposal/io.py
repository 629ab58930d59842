"""The scene file of ``dkmp predict --propose --cloud``: one point cloud, optionally its labels
per point and the camera's position, as an uncompressed ``.npz`` (:func:`save_cloud_npz`,
:func:`load_cloud_npz`; the format is in ``docs/proposal.md``).

Reading checks every array's header before its data (no pickled objects, at most
:data:`MAX_NPZ_POINTS` points, the expected shapes), so a hostile or broken file is an
:class:`~dkmp.errors.InputError` naming it, never a large allocation or code run.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Sequence

import numpy as np

from dkmp.errors import InputError
from dkmp.perception.proposal.types import Viewpoint, check_cloud

#: Most points an ``.npz`` scene may hold (as :class:`dkmp.data.DataLimits` allows for a cloud).
MAX_NPZ_POINTS = 5_000_000
#: Arrays of a scene ``.npz`` (:func:`save_cloud_npz`), required first.
NPZ_KEYS = ("cloud", "labels", "camera_position")


def save_cloud_npz(
    path: str | os.PathLike,
    cloud: np.ndarray,
    labels: np.ndarray | None = None,
    camera_position: Sequence[float] | None = None,
    force: bool = False,
) -> None:
    """Write one scene for ``dkmp predict --propose --cloud``: an uncompressed ``.npz`` with
    ``cloud`` (P, 6) float32, optionally ``labels`` (P,) int32 (object ids per point) and
    ``camera_position`` (3,) float64; atomically (whole or not at all).

    Raises
    ------
    InputError
        A malformed cloud, labels or camera position.
    OutputExistsError
        ``path`` exists and ``force`` is false.
    """
    from dkmp._io import atomic_path

    arrays: dict[str, np.ndarray] = {"cloud": check_cloud(cloud).astype(np.float32)}
    if labels is not None:
        lab = np.asarray(labels)
        if lab.shape != (arrays["cloud"].shape[0],) or lab.dtype.kind not in "iu":
            raise InputError(
                f"labels: expected one integer label per point, shape "
                f"({arrays['cloud'].shape[0]},), got dtype {lab.dtype} and shape {lab.shape}"
            )
        arrays["labels"] = lab.astype(np.int32)
    if camera_position is not None:
        arrays["camera_position"] = np.asarray(Viewpoint(tuple(camera_position)).position)
    with atomic_path(path, force=force) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def _npz_shape(archive: zipfile.ZipFile, key: str, where: str) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of ``key`` from its .npy header, before reading its data."""
    with archive.open(f"{key}.npy") as member:
        version = np.lib.format.read_magic(member)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(member)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(member)
        else:
            raise InputError(f"{where}: array '{key}' has an unknown .npy version {version}")
    if dtype.hasobject:
        raise InputError(f"{where}: array '{key}' holds Python objects; expected numbers")
    return shape, dtype


def load_cloud_npz(
    path: str | os.PathLike, max_points: int = MAX_NPZ_POINTS
) -> tuple[np.ndarray, np.ndarray | None, Viewpoint | None]:
    """Read a scene written by :func:`save_cloud_npz` (or by hand with ``numpy.savez``).

    Every array's header is checked before its data are read (no pickled objects, at most
    ``max_points`` points, the shapes below).

    Parameters
    ----------
    path : path-like
    max_points : int

    Returns
    -------
    cloud : ndarray, shape (P, 6), float64
    labels : ndarray of int64, shape (P,), or None
    camera : Viewpoint or None

    Raises
    ------
    InputError
        Naming the file: not an ``.npz``, no ``cloud``, an unknown array, a wrong shape or
        dtype, too many points, or values that are not finite.
    """
    where = str(path)
    try:
        archive = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as exc:
        raise InputError(f"{where}: not a readable .npz file ({exc})") from None
    with archive:
        names = [n[:-4] for n in archive.namelist() if n.endswith(".npy")]
        unknown = sorted(set(archive.namelist()) - {f"{k}.npy" for k in NPZ_KEYS})
        if unknown:
            raise InputError(
                f"{where}: unknown array(s) {', '.join(unknown)}; expected {', '.join(NPZ_KEYS)}"
            )
        if "cloud" not in names:
            raise InputError(f"{where}: no array 'cloud' (P, 6) in it")
        try:
            shapes = {k: _npz_shape(archive, k, where) for k in names}
        except (ValueError, OSError, zipfile.BadZipFile) as exc:
            raise InputError(f"{where}: a corrupt .npy header ({exc})") from None
    shape, dtype = shapes["cloud"]
    if len(shape) != 2 or shape[1] != 6 or dtype.kind not in "iuf":
        raise InputError(f"{where}: 'cloud' must be numbers of shape (P, 6), got {dtype} {shape}")
    if not 1 <= shape[0] <= max_points:
        raise InputError(f"{where}: 'cloud' holds {shape[0]} points; expected 1..{max_points}")
    if "labels" in shapes:
        lshape, ldtype = shapes["labels"]
        if lshape != (shape[0],) or ldtype.kind not in "iu":
            raise InputError(
                f"{where}: 'labels' must be one integer per point, shape ({shape[0]},), got "
                f"{ldtype} {lshape}"
            )
    if "camera_position" in shapes:
        cshape, cdtype = shapes["camera_position"]
        if cshape != (3,) or cdtype.kind not in "iuf":
            raise InputError(f"{where}: 'camera_position' must be 3 numbers, got {cdtype} {cshape}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            raw_cloud = npz["cloud"]
            labels = npz["labels"].astype(np.int64) if "labels" in shapes else None
            position = npz["camera_position"] if "camera_position" in shapes else None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"{where}: cannot read it ({exc})") from None
    cloud = check_cloud(raw_cloud, f"{where}: 'cloud'")
    try:
        camera = None if position is None else Viewpoint(tuple(position))
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return cloud, labels, camera
