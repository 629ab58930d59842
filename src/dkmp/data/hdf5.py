"""Reading and writing the HDF5 dataset file (format ``dkmp-demonstrations``, see
``docs/data-format.md``).

Reading trusts nothing in the file: every link, attribute type and declared size is checked from
the file's metadata before any data is read (so a tiny file declaring 1e10 samples is refused
without allocating them), then the values are checked like a demonstration in memory. On Linux
the structure is walked first in a forked child, so a file that crashes the HDF5 library is
reported, not fatal. Writing validates everything first, builds the file in memory and writes
its bytes atomically, so a full disk is one ``OSError`` and leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import faulthandler
import io
import json
import math
import os
import select
import signal
import stat
import sys
import warnings
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dkmp._io import atomic_path, check_writable
from dkmp.data.record import (
    Demonstration,
    DemonstrationSet,
    check_dtype,
    check_outliers,
    check_shape,
    validated_arrays,
)
from dkmp.data.schema import (
    DEFAULT_DATA_LIMITS,
    DEMO_ATTRIBUTES,
    FIELDS,
    FORMAT_NAME,
    FORMAT_VERSION,
    SPLITS,
    DataLimits,
    Field,
)
from dkmp.data.splits import METHOD_GIVEN, validate_splits
from dkmp.errors import (
    DatasetError,
    DemonstrationIndexError,
    DkmpError,
    InputError,
    OutputWriteError,
    about,
)

#: What h5py raises for a file it cannot read (besides our own DatasetError, a ValueError).
_H5_ERRORS = (OSError, RuntimeError, KeyError, TypeError, ValueError, AttributeError)
#: Default of ``read_dataset(isolate=...)``: walk the file in a forked child first (see
#: _probe_in_child). Linux only: elsewhere fork is missing or unsafe with system libraries.
ISOLATE = sys.platform.startswith("linux") and hasattr(os, "fork")
#: How long the child may take to walk a file's structure before the file is called corrupt
#: (a valid file of 100 000 demonstrations takes well under a minute).
PROBE_SECONDS = 600.0
#: Fields the child reads in full: the small ones every read loads.
_LIGHT_FIELDS = frozenset(f.name for f in FIELDS if f.heavy is None)
#: ``split_method`` of a stored split that does not say how it was made.
METHOD_UNKNOWN = "not recorded"
_FILE_KINDS = {
    stat.S_IFDIR: "a directory",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFSOCK: "a socket",
}


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


@contextlib.contextmanager
def _reading(where: str) -> Iterator[None]:
    """Turn whatever h5py raises on a malformed file into one DatasetError naming ``where``."""
    try:
        yield
    except DatasetError:
        raise
    except MemoryError:
        raise DatasetError(f"{where}: not enough memory to read it") from None
    except RecursionError:
        raise DatasetError(f"{where}: nested too deeply to read") from None
    except _H5_ERRORS as exc:
        raise DatasetError(f"{where}: unreadable ({_one_line(exc)})") from None


def _describe(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape} and dtype {value.dtype}"
    if isinstance(value, str | bytes | np.bytes_):
        return f"text {value[:40]!r}"
    if isinstance(value, bool | np.bool_):
        return f"a boolean {value!r}"
    if isinstance(value, float | np.floating):
        return f"the number {float(value)!r}"
    if isinstance(value, int | np.integer):
        return f"the integer {int(value)}"
    return type(value).__name__


def _scalar(value: object) -> object:
    return value[()] if isinstance(value, np.ndarray) and value.shape == () else value


def _as_text(value: object, where: str) -> str:
    value = _scalar(value)
    if isinstance(value, bytes | np.bytes_):
        try:
            return bytes(value).decode("utf-8")
        except UnicodeDecodeError:
            raise DatasetError(f"{where}: expected UTF-8 text, got undecodable bytes") from None
    if isinstance(value, str):
        return str(value)
    raise DatasetError(f"{where}: expected text, got {_describe(value)}")


def _as_int(value: object, where: str) -> int:
    value = _scalar(value)
    if isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_):
        return int(value)
    raise DatasetError(f"{where}: expected an integer, got {_describe(value)}")


def _as_json_object(value: object, where: str) -> dict[str, Any]:
    text = _as_text(value, where)
    try:
        obj = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise DatasetError(f"{where}: not valid JSON") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"{where}: expected a JSON object, got {type(obj).__name__}")
    return obj


_MISSING = object()


def _attr(obj: h5py.HLObject, name: str, where: str) -> object:
    """The attribute's value, or _MISSING; reading a foreign type is an error naming it."""
    with _reading(where):
        if name not in obj.attrs:
            return _MISSING
        return obj.attrs[name]


def _member(group: h5py.Group, name: str, where: str, want: type, optional: bool = False):
    """The hard-linked member ``name`` of ``group``, of type ``want`` (Group or Dataset), or
    None if it is absent and ``optional``. Soft and external links are refused without being
    followed (a loop, a dangling or a foreign file)."""
    with _reading(where):
        link = group.get(name, getlink=True)
        if link is None:
            if optional:
                return None
            raise DatasetError(f"{where}: missing")
        if isinstance(link, h5py.SoftLink):
            raise DatasetError(
                f"{where}: is a soft link to '{link.path}'; only plain (hard-linked) members are "
                "read"
            )
        if isinstance(link, h5py.ExternalLink):
            raise DatasetError(
                f"{where}: is an external link to '{link.filename}:{link.path}'; only plain "
                "(hard-linked) members are read"
            )
        if not isinstance(link, h5py.HardLink):
            raise DatasetError(
                f"{where}: is a link of an unknown kind; only plain members are read"
            )
        obj = group[name]
    if not isinstance(obj, want):
        got = {h5py.Group: "a group", h5py.Dataset: "a dataset"}.get(type(obj), "a named type")
        expected = "a group" if want is h5py.Group else "a dataset"
        raise DatasetError(f"{where}: expected {expected}, got {got}")
    return obj


def _declared_shape(ds: h5py.Dataset, where: str, limits: DataLimits) -> tuple[int, ...]:
    """The dataset's shape from its metadata, after checking that reading it stays inside the
    file and within ``max_chunk_bytes``."""
    with _reading(where):
        shape = ds.shape
        if shape is None:
            raise DatasetError(f"{where}: holds no data (an empty dataspace)")
        if ds.is_virtual:
            raise DatasetError(f"{where}: is a virtual dataset (data in other files); refused")
        if ds.external:
            raise DatasetError(f"{where}: stores its data in external files; refused")
        chunks = ds.chunks
        itemsize = ds.dtype.itemsize
    if chunks is not None:
        chunk_bytes = math.prod(chunks) * itemsize
        if chunk_bytes > limits.max_chunk_bytes:
            raise DatasetError(
                f"{where}: declares HDF5 chunks of {chunk_bytes} bytes; expected at most "
                f"{limits.max_chunk_bytes} (limit max_chunk_bytes)"
            )
    return tuple(int(s) for s in shape)


@dataclass
class _Planned:
    """One demonstration as declared by the file, checked but not yet read."""

    where: str
    attrs: dict[str, Any]
    datasets: dict[str, tuple[h5py.Dataset, tuple[int, ...], bool]]  # (dataset, shape, load)


def _plan_demo(
    g: h5py.Group, where: str, images: bool, point_clouds: bool, limits: DataLimits
) -> tuple[_Planned, int]:
    attrs: dict[str, Any] = {}
    for name in DEMO_ATTRIBUTES:
        value = _attr(g, name, f"{where}: field '{name}'")
        if value is _MISSING:
            raise DatasetError(f"{where}: field '{name}': missing attribute")
        attrs[name] = _as_text(value, f"{where}: field '{name}'")
    extra = _attr(g, "extra", f"{where}: field 'extra'")
    attrs["extra"] = {} if extra is _MISSING else _as_json_object(extra, f"{where}: field 'extra'")
    datasets: dict[str, tuple[h5py.Dataset, tuple[int, ...], bool]] = {}
    symbols: dict[str, tuple[int, str]] = {}
    n_bytes = 0
    for f in FIELDS:
        here = f"{where}: field '{f.name}'"
        ds = _member(g, f.name, here, h5py.Dataset, optional=f.optional)
        if ds is None:
            continue
        shape = _declared_shape(ds, here, limits)
        with _reading(here):
            dtype = ds.dtype
        check_dtype(where, f, dtype)
        check_shape(where, f, shape, symbols, limits)
        load = _loads(f, images, point_clouds)
        if load:
            n_bytes += math.prod(shape) * dtype.itemsize
        datasets[f.name] = (ds, shape, load)
    return _Planned(where, attrs, datasets), n_bytes


def _loads(f: Field, images: bool, point_clouds: bool) -> bool:
    return {None: True, "images": images, "point_clouds": point_clouds}[f.heavy]


def _read_demo(plan: _Planned, limits: DataLimits) -> Demonstration:
    arrays: dict[str, np.ndarray | None] = {}
    for f in FIELDS:
        if f.name not in plan.datasets:
            arrays[f.name] = None
            continue
        ds, shape, load = plan.datasets[f.name]
        if not load:  # an empty array of the right rank: enough for DKMP training
            empty = tuple(s if isinstance(s, int) else 0 for s in f.shape)
            arrays[f.name] = np.zeros(empty, dtype=f.dtype)
            continue
        with _reading(f"{plan.where}: field '{f.name}'"):
            arrays[f.name] = np.asarray(ds[()])
    pc = arrays["point_cloud"]
    demo = Demonstration(
        time=arrays["time"],
        positions=arrays["positions"],
        forces=arrays["forces"],
        landmarks=arrays["landmarks"],
        next_class=plan.attrs["next_class"],
        scenario=plan.attrs["scenario"],
        specimen=plan.attrs["specimen"],
        image=arrays["image"],
        point_cloud=pc.astype(np.float32, copy=False) if pc.dtype.kind == "f" else pc,
        segmentation=arrays["segmentation"],
        extra=plan.attrs["extra"],
        landmarks_exact=arrays["landmarks_exact"],
        scene_model=arrays["scene_model"],
    )
    demo.validate(plan.where, limits)
    return demo


def _check_regular_file(path: Path) -> None:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such dataset file") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read the dataset file ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = _FILE_KINDS.get(stat.S_IFMT(st.st_mode), "not a file")
        raise DatasetError(f"{path}: not a regular file ({kind}); expected a dataset file (.h5)")


def read_dataset(
    path: str | os.PathLike,
    *,
    images: bool = True,
    point_clouds: bool = True,
    demos: Collection[int] | None = None,
    limits: DataLimits = DEFAULT_DATA_LIMITS,
    isolate: bool | None = None,
) -> DemonstrationSet:
    """Read and validate a dataset file.

    Everything the file declares is checked before any data is read: the root and
    demonstration attributes (type and value), that ``/demos``, the demonstrations, their
    fields and ``/splits`` are plain (hard-linked) groups and datasets, not soft or external
    links, and every field's dtype and declared shape against ``limits`` (samples, image
    pixels, cloud points, HDF5 chunk size, the total to be loaded). Then the data are read and
    every demonstration is validated as on write (values finite and within ``limits``, the
    trajectory starting at the grasp landmark), the set is checked for outlying
    displacements, and the split for integer, unrepeated, in-range indices.

    Parameters
    ----------
    path : path-like
    images, point_clouds : bool
        Load the heavy fields (``image``, ``segmentation`` and ``scene_model``; ``point_cloud``).
        When false they are still checked from the file's metadata (present, dtype, declared
        shape, chunk size) but not read, and returned as empty arrays of the right rank
        (``(0, 0, 3)``, ``(0, 0)``, ``(0,)`` and ``(0, 6)``), which is enough for DKMP training.
    demos : collection of int, optional
        Read the heavy fields that ``images`` and ``point_clouds`` select only for these
        demonstrations (indices into the file); the others get the empty arrays.  Every
        demonstration's light fields are still read and checked.  One recorded scene of a
        large file (``dkmp gui --scene``, ``dkmp predict --propose``) then costs its own
        cloud, not all of them, and stays within ``max_total_bytes``.  None (default): all.
    limits : DataLimits
        Plausibility and size limits (see :class:`~dkmp.data.DataLimits`).
    isolate : bool or None
        First walk the file's structure and read its light arrays in a forked child process,
        so that a file corrupt enough to crash the HDF5 library (it is not memory-safe on
        malformed input) is reported instead of killing this process. Costs about as much
        again as a read with ``images=False``. None (default): on Linux.

    Returns
    -------
    DemonstrationSet
        With ``source`` set to ``path``.

    Raises
    ------
    DatasetError
        One line naming the file and, where it applies, the demonstration, the field and the
        limit: missing file, not a regular file, not HDF5, wrong format or version, a wrong
        attribute type, a link, a size beyond the limits, an invalid demonstration or split;
        :class:`~dkmp.errors.DemonstrationIndexError` for an index of ``demos`` beyond the
        file's demonstrations.
    InputError
        ``demos`` is not a collection of non-negative integers.
    """
    path = Path(path)
    heavy = _heavy_selection(demos)
    _check_regular_file(path)
    if (ISOLATE if isolate is None else isolate) and hasattr(os, "fork"):
        _probe_in_child(path, images, point_clouds, limits, heavy)
    try:
        f = h5py.File(path, "r")
    except _H5_ERRORS as exc:
        raise DatasetError(f"{path}: not a readable HDF5 file ({_one_line(exc)})") from None
    with f, _reading(str(path)):
        return _read(path, f, images, point_clouds, limits, heavy)


def _heavy_selection(demos: Collection[int] | None) -> frozenset[int] | None:
    """``read_dataset``'s ``demos`` as a set of indices (None: all), checked to be integers."""
    if demos is None:
        return None
    if isinstance(demos, str | bytes) or not isinstance(demos, Collection):
        raise InputError(f"demos: expected a collection of demonstration indices, got {demos!r}")
    for i in demos:
        if not isinstance(i, int | np.integer) or isinstance(i, bool) or i < 0:
            raise InputError(f"demos: expected demonstration indices >= 0, got {i!r}")
    return frozenset(int(i) for i in demos)


@dataclass
class _FilePlan:
    """The whole file as declared, checked but with no array read yet."""

    metadata: dict[str, Any]
    demos: list[_Planned]
    splits: _SplitPlan | None


@dataclass
class _SplitPlan:
    datasets: dict[str, h5py.Dataset]
    seed: int | None
    method: str


def _read(
    path: Path,
    f: h5py.File,
    images: bool,
    point_clouds: bool,
    limits: DataLimits,
    heavy: frozenset[int] | None = None,
) -> DemonstrationSet:
    plan = _plan(path, f, images, point_clouds, limits, heavy)
    demos = [_read_demo(p, limits) for p in plan.demos]
    check_outliers(
        np.array([d.positions[-1] - d.positions[0] for d in demos]).reshape(-1, 3),
        lambda i: f"{path}: demonstration {i}",
        limits,
    )
    splits, seed, method = None, None, None
    if plan.splits is not None:
        splits = _read_splits(plan.splits, path, len(demos))
        seed, method = plan.splits.seed, plan.splits.method
    return DemonstrationSet(demos, splits, seed, plan.metadata, split_method=method, source=path)


def _plan(
    path: Path,
    f: h5py.File,
    images: bool,
    point_clouds: bool,
    limits: DataLimits,
    heavy: frozenset[int] | None = None,
) -> _FilePlan:
    fmt = _attr(f, "format", f"{path}: attribute 'format'")
    if fmt is _MISSING or not isinstance(_scalar(fmt), str | bytes | np.bytes_):
        raise DatasetError(f"{path}: not a dkmp dataset (no text attribute 'format')")
    fmt = _as_text(fmt, f"{path}: attribute 'format'")
    if fmt != FORMAT_NAME:
        raise DatasetError(f"{path}: not a dkmp dataset (format attribute is {fmt!r})")
    version = _attr(f, "format_version", f"{path}: attribute 'format_version'")
    if version is _MISSING:
        raise DatasetError(f"{path}: attribute 'format_version' is missing")
    version = _as_int(version, f"{path}: attribute 'format_version'")
    if version != FORMAT_VERSION:
        raise DatasetError(
            f"{path}: dataset format version {version}; this dkmp reads version {FORMAT_VERSION}"
        )
    n_declared = _attr(f, "n_demos", f"{path}: attribute 'n_demos'")
    if n_declared is _MISSING:
        raise DatasetError(f"{path}: attribute 'n_demos' is missing")
    n_declared = _as_int(n_declared, f"{path}: attribute 'n_demos'")
    if not 0 <= n_declared <= limits.max_demos:
        raise DatasetError(
            f"{path}: attribute 'n_demos': {n_declared} demonstrations; expected 0.."
            f"{limits.max_demos} (limit max_demos)"
        )
    metadata = _attr(f, "metadata", f"{path}: attribute 'metadata'")
    metadata = (
        {} if metadata is _MISSING else _as_json_object(metadata, f"{path}: attribute 'metadata'")
    )
    demos_group = _member(f, "demos", f"{path}: /demos", h5py.Group)
    with _reading(f"{path}: /demos"):
        n_groups = len(demos_group)
        names = sorted(demos_group.keys()) if n_groups == n_declared else []
    expected = [f"{i:06d}" for i in range(n_declared)]
    if names != expected:
        raise DatasetError(
            f"{path}: /demos holds {n_groups} members, expected the {n_declared} demonstrations "
            f"000000..{n_declared - 1:06d} of attribute 'n_demos' (truncated or edited file?)"
        )
    missing = sorted(i for i in heavy or () if i >= n_declared)
    if missing:
        raise DemonstrationIndexError(
            f"{path}: holds {n_declared} demonstrations (indices 0..{n_declared - 1}); asked "
            f"for demonstration {missing[0]}",
            n_declared,
            missing[0],
        )
    plans, total = [], 0
    for i, name in enumerate(names):
        where = f"{path}: demonstration {i}"
        group = _member(demos_group, name, f"{where} (/demos/{name})", h5py.Group)
        chosen = heavy is None or i in heavy
        plan, n_bytes = _plan_demo(group, where, images and chosen, point_clouds and chosen, limits)
        plans.append(plan)
        total += n_bytes
    split_plan = _plan_splits(f, path, n_declared, limits)
    if total > limits.max_total_bytes:
        raise DatasetError(
            f"{path}: the fields to load declare {total} bytes in all; expected at most "
            f"{limits.max_total_bytes} (limit max_total_bytes; read with images=False, "
            "point_clouds=False?)"
        )
    return _FilePlan(metadata, plans, split_plan)


def _probe_in_child(
    path: Path,
    images: bool,
    point_clouds: bool,
    limits: DataLimits,
    heavy: frozenset[int] | None = None,
) -> None:
    """Walk the file's structure and read its light arrays in a forked child process first.

    The HDF5 library is not memory-safe on malformed input: a corrupt global heap behind a
    text attribute, for one, crashes it with a segmentation fault (found by flipping bytes of
    a valid file). The child takes that risk; if it dies (or hangs for PROBE_SECONDS), the file
    is reported as corrupt and this process never parses it. If the child survives, this
    process repeats the same walk (deterministic) and reports any ordinary error itself.
    Decompressing the heavy fields is not covered (it would read them twice).
    """
    read_end, write_end = os.pipe()  # closed by the child's exit: wakes the parent at once
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # Python >= 3.12: fork + threads
        pid = os.fork()
    if pid == 0:  # the child: never return into the caller's code, never flush its buffers
        try:
            os.close(read_end)
            faulthandler.disable()  # a crash is possible here; no dump of the stack
            with h5py.File(path, "r") as f:
                plan = _plan(path, f, images, point_clouds, limits, heavy)
                for demo in plan.demos:
                    for name, (ds, _, load) in demo.datasets.items():
                        if load and name in _LIGHT_FIELDS:
                            ds[()]
                for ds in plan.splits.datasets.values() if plan.splits else ():
                    ds[()]
        except BaseException:
            pass  # an ordinary error: this process finds and reports it
        finally:
            os._exit(0)
    os.close(write_end)
    try:
        finished = bool(select.select([read_end], [], [], PROBE_SECONDS)[0])
        if not finished:
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
    except BaseException:  # interrupted: leave no child behind
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        raise
    finally:
        os.close(read_end)
    if not finished:
        raise DatasetError(
            f"{path}: corrupt file: reading its structure did not finish in "
            f"{PROBE_SECONDS:g} s; nothing was read"
        )
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        name = signal.Signals(sig).name if sig in set(signal.Signals) else str(sig)
        raise DatasetError(
            f"{path}: corrupt file: the HDF5 library crashed ({name}) reading its structure; "
            "nothing was read"
        )


def _plan_splits(f: h5py.File, path: Path, n: int, limits: DataLimits) -> _SplitPlan | None:
    group = _member(f, "splits", f"{path}: /splits", h5py.Group, optional=True)
    if group is None:
        return None
    datasets = {}
    for name in SPLITS:
        where = f"{path}: /splits: split '{name}'"
        ds = _member(group, name, where, h5py.Dataset)
        shape = _declared_shape(ds, where, limits)
        with _reading(where):
            dtype = ds.dtype
        if dtype.kind not in "iu":
            raise DatasetError(
                f"{where}: expected integer indices, got dtype {dtype} (a float index would be "
                "truncated)"
            )
        if len(shape) != 1 or shape[0] > n:
            raise DatasetError(
                f"{where}: expected at most {n} indices in one list, got shape {shape}"
            )
        datasets[name] = ds
    seed = _attr(group, "seed", f"{path}: /splits: attribute 'seed'")
    seed = None if seed is _MISSING else _as_int(seed, f"{path}: /splits: attribute 'seed'")
    method = _attr(group, "method", f"{path}: /splits: attribute 'method'")
    method = (
        METHOD_UNKNOWN
        if method is _MISSING
        else _as_text(method, f"{path}: /splits: attribute 'method'")
    )
    return _SplitPlan(datasets, None if seed is None or seed < 0 else seed, method)


def _read_splits(plan: _SplitPlan, path: Path, n: int) -> dict[str, np.ndarray]:
    raw = {}
    for name, ds in plan.datasets.items():
        with _reading(f"{path}: /splits: split '{name}'"):
            raw[name] = np.asarray(ds[()])
    return validate_splits(raw, n, f"{path}: /splits", declared=True)


# ---------------------------------------------------------------------------------------------
# Writing


def write_dataset(
    path: str | os.PathLike,
    dataset: DemonstrationSet,
    force: bool = False,
    *,
    limits: DataLimits = DEFAULT_DATA_LIMITS,
) -> None:
    """Validate ``dataset`` and write it to ``path`` atomically.

    Everything is validated before the output is touched (as :func:`read_dataset` would
    validate it). The file is then built in memory and its bytes written to a temporary file
    beside ``path``, synced and renamed onto it: a reader never sees half a dataset, and a
    failed write (a full disk) leaves neither the file nor a temporary behind.

    Parameters
    ----------
    path : path-like
    dataset : DemonstrationSet
        Its ``split_method`` is stored with the split ("given by the user" when None).
    force : bool
        Replace an existing ``path`` (only once the new file is complete).
    limits : DataLimits

    Raises
    ------
    DatasetError
        An invalid demonstration (the message names it and the field) or split.
    OutputExistsError
        ``path`` exists and ``force`` is false.
    OSError
        The file could not be written (one line naming ``path``); nothing was left behind.
    """
    path = Path(path)
    demos = dataset.demos
    if len(demos) > limits.max_demos:
        raise DatasetError(
            f"writing {path}: {len(demos)} demonstrations; expected at most {limits.max_demos} "
            "(limit max_demos)"
        )
    arrays = [
        validated_arrays(d, f"writing {path}: demonstration {i}", limits)
        for i, d in enumerate(demos)
    ]
    check_outliers(
        np.array([a["positions"][-1] - a["positions"][0] for a in arrays]).reshape(-1, 3),
        lambda i: f"writing {path}: demonstration {i}",
        limits,
    )
    splits, method = None, None
    if dataset.splits is not None:
        splits = validate_splits(dataset.splits, len(demos), f"writing {path}: dataset.splits")
        method = METHOD_GIVEN if dataset.split_method is None else dataset.split_method
        if not isinstance(method, str) or not method:
            raise DatasetError(f"writing {path}: split_method: expected a non-empty text")
    seed = dataset.split_seed
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
        raise DatasetError(f"writing {path}: split_seed: expected an integer or None, got {seed!r}")
    if not isinstance(dataset.metadata, dict):
        raise DatasetError(f"writing {path}: metadata: expected a dict")
    try:
        metadata = json.dumps(dataset.metadata, allow_nan=False)
    except (TypeError, ValueError, RecursionError) as exc:
        raise DatasetError(f"writing {path}: metadata: must be JSON-serialisable: {exc}") from None
    check_writable(path, force)
    image = _file_image(path, demos, arrays, metadata, splits, seed, method)
    try:
        with atomic_path(path, force=force) as tmp:
            _write_bytes(tmp, image.getbuffer())
    except OutputWriteError:
        raise  # the atomic write's own one-line error, naming the file
    except OSError as exc:
        reason = exc.strerror or _one_line(exc)
        raise OSError(exc.errno, f"cannot write {path}: {reason}; nothing was written") from None


def _write_bytes(path: Path, data: memoryview) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        # A full disk may only show at sync (delayed allocation, network file systems).
        os.fsync(fh.fileno())


def write_demo_group(
    g: h5py.Group, demo: Demonstration, arrays: dict[str, np.ndarray | None]
) -> None:
    """Store one demonstration in the (new, empty) group ``g``: its attributes and one dataset
    per field, from ``arrays`` as :func:`~dkmp.data.record.validated_arrays` returns them."""
    g.attrs["next_class"] = demo.next_class
    g.attrs["scenario"] = demo.scenario
    g.attrs["specimen"] = demo.specimen
    g.attrs["extra"] = json.dumps(demo.extra)
    for fld in FIELDS:
        arr = arrays[fld.name]
        if arr is None:
            continue
        options = {"compression": "gzip", "shuffle": True} if fld.compress else {}
        g.create_dataset(fld.name, data=arr.astype(fld.dtype, copy=False), **options)


def _file_image(
    path: Path,
    demos: list[Demonstration],
    arrays: list[dict[str, np.ndarray | None]],
    metadata: str,
    splits: dict[str, np.ndarray] | None,
    seed: int | None,
    method: str | None,
) -> io.BytesIO:
    """The whole HDF5 file, built in memory: HDF5 never writes to the disk itself (on a full
    disk it printed pages of error stacks and could crash the process)."""
    buffer = io.BytesIO()
    try:
        with h5py.File(buffer, "w") as f:
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["n_demos"] = len(demos)
            f.attrs["metadata"] = metadata
            group = f.create_group("demos")
            for i, (demo, arrs) in enumerate(zip(demos, arrays)):
                write_demo_group(group.create_group(f"{i:06d}"), demo, arrs)
            if splits is not None:
                s = f.create_group("splits")
                s.attrs["seed"] = -1 if seed is None else int(seed)
                s.attrs["method"] = method
                for name in SPLITS:
                    s.create_dataset(name, data=splits[name])
    except (OSError, RuntimeError, TypeError, ValueError) as exc:
        raise DatasetError(f"writing {path}: {_one_line(exc)}") from None
    return buffer


def read_input(
    option: str, path: str | os.PathLike, heavy: bool = False, demos: list[int] | None = None
) -> DemonstrationSet:
    """The dataset at ``path``, light (no images or point clouds) unless ``heavy`` (then for
    the demonstrations ``demos`` only, or all); errors name ``option``."""
    path = Path(path)
    try:
        with about(option, path):
            return read_dataset(path, images=heavy, point_clouds=heavy, demos=demos)
    except OSError as exc:
        raise DatasetError(f"{option} {path}: cannot read it ({exc.strerror or exc})") from exc
    except (ValueError, TypeError, KeyError, IndexError, OverflowError, RecursionError) as exc:
        if isinstance(exc, DkmpError):
            raise
        raise DatasetError(
            f"{option} {path}: not a readable dkmp dataset ({type(exc).__name__}: {exc})"
        ) from exc
