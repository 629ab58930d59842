"""Appending demonstrations to a dataset file, one atomic commit per demonstration.

A recording session (``dkmp teleop``) adds demonstrations one at a time to a file of the
ordinary dataset format (``docs/data-format.md``); a kill, a crash or a full disk at any moment
loses at most the demonstration being committed, never the file.

How a commit works: the file's bytes are read into memory, the new demonstration is added there
(HDF5 in memory, as :func:`dkmp.data.write_dataset` builds its files: the library never writes
to the disk itself), ``n_demos`` is raised by one, and the new bytes are written to a temporary
file beside the dataset, synced and renamed onto it (then the directory is synced).  A reader
sees the old file or the new one, never a mix; a killed commit leaves a temporary that the next
``dkmp`` command (or the next :class:`DatasetAppender`) removes.  The price is a copy of the
file per demonstration: about 0.1 s per 100 MB on a local disk, negligible beside the tens of
seconds of a teleoperated retraction, but a reason to record hundreds of demonstrations into
several files rather than one.

Format: nothing changes.  An appended file is an ordinary ``dkmp-demonstrations`` file of the
current ``format_version``; files written by :func:`~dkmp.data.write_dataset` can be appended
to, and appended files read everywhere.  What the writer checks so that the file stays
readable: every demonstration is validated as on write (and its displacement against the
file's others, as a read checks them), the file is validated whole when the appender opens it,
and before every commit it must still be the file the appender last wrote (one writer at a
time; a file changed by someone else is refused).  A file with a stored train/val/test split is
refused (new demonstrations would belong to no split) unless ``drop_split``: the split is then
removed with the first commit; make a new one with ``dkmp split`` before training.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dkmp._io import atomic_path, remove_stale_temporaries
from dkmp.data.hdf5 import _write_bytes, read_dataset, write_dataset, write_demo_group
from dkmp.data.record import Demonstration, DemonstrationSet, check_outliers, validated_arrays
from dkmp.data.schema import DEFAULT_DATA_LIMITS, FORMAT_NAME, FORMAT_VERSION, DataLimits
from dkmp.errors import DatasetError, InputError


def _identity(path: Path) -> tuple[int, int, int, int]:
    st = path.stat()
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def _sync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort where directories cannot be
    opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class DatasetAppender:
    """Adds demonstrations to the dataset file ``path``, each committed atomically.

    Parameters
    ----------
    path : path-like
        The dataset file; created (empty) if it does not exist.
    metadata : dict, optional
        The file's ``metadata`` attribute when it is created (JSON-serialisable); an existing
        file keeps its own.
    drop_split : bool
        Accept a file with a stored split and remove the split with the first commit.
    limits : DataLimits
        As for :func:`~dkmp.data.read_dataset`: what the file must stay within.

    Raises
    ------
    DatasetError
        The existing file is not a valid dataset, or stores a split and ``drop_split`` is
        false.

    Examples
    --------
    >>> with DatasetAppender("recording.h5") as out:  # doctest: +SKIP
    ...     out.append(demonstration)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        metadata: dict[str, Any] | None = None,
        drop_split: bool = False,
        limits: DataLimits = DEFAULT_DATA_LIMITS,
    ) -> None:
        self.path = Path(path)
        self.limits = limits
        self.drop_split = bool(drop_split)
        if self.path.parent.is_dir():
            remove_stale_temporaries(self.path.parent)  # what killed commits left
        if not self.path.exists():
            try:
                json.dumps(metadata or {}, allow_nan=False)
            except (TypeError, ValueError) as exc:
                raise InputError(f"metadata: must be JSON-serialisable: {exc}") from None
            write_dataset(self.path, DemonstrationSet([], metadata=dict(metadata or {})))
        existing = read_dataset(self.path, images=False, point_clouds=False, limits=limits)
        if existing.splits is not None and not self.drop_split:
            raise DatasetError(
                f"{self.path}: stores a train/val/test split; appended demonstrations would "
                "belong to none of it. Record into a new file, or drop the split (drop_split; "
                "dkmp teleop --drop-split) and make a new one with 'dkmp split' afterwards"
            )
        self._split_present = existing.splits is not None
        self._displacements = [d.positions[-1] - d.positions[0] for d in existing.demos]
        self._identity = _identity(self.path)

    def __len__(self) -> int:
        """Demonstrations in the file."""
        return len(self._displacements)

    def __enter__(self) -> DatasetAppender:
        return self

    def __exit__(self, *exc: object) -> None:
        pass  # every demonstration is committed by append(); nothing is pending

    def append(self, demo: Demonstration) -> int:
        """Validate ``demo`` and commit it to the file (see the module docstring).

        Returns
        -------
        int
            Its index in the file.

        Raises
        ------
        DatasetError
            The demonstration is invalid (the message names the field), would make the file
            unreadable (an outlying displacement, too many demonstrations), or the file was
            changed by someone else since this appender last wrote it.  The file is unchanged.
        OSError
            Writing failed (a full disk); the file is unchanged.
        """
        index = len(self)
        where = f"appending to {self.path}: demonstration {index}"
        if not isinstance(demo, Demonstration):
            raise DatasetError(f"{where}: expected a Demonstration, got {type(demo).__name__}")
        if index + 1 > self.limits.max_demos:
            raise DatasetError(
                f"{where}: the file would hold {index + 1} demonstrations; at most "
                f"{self.limits.max_demos} (limit max_demos)"
            )
        arrays = validated_arrays(demo, where, self.limits)
        displacement = arrays["positions"][-1] - arrays["positions"][0]
        check_outliers(
            np.array([*self._displacements, displacement]).reshape(-1, 3),
            lambda i: f"{where} (beside the file's others, as a read checks them; set {i})",
            self.limits,
        )
        if not self.path.exists() or _identity(self.path) != self._identity:
            raise DatasetError(
                f"{self.path}: changed since this recording last wrote it (another writer?); "
                "nothing was appended"
            )
        image = io.BytesIO(self.path.read_bytes())
        try:
            with h5py.File(image, "r+") as f:
                if (
                    f.attrs.get("format") != FORMAT_NAME
                    or int(f.attrs.get("format_version", -1)) != FORMAT_VERSION
                    or int(f.attrs.get("n_demos", -1)) != index
                ):
                    raise DatasetError(
                        f"{self.path}: no longer the dataset this recording opened; nothing "
                        "was appended"
                    )
                write_demo_group(f["demos"].create_group(f"{index:06d}"), demo, arrays)
                f.attrs["n_demos"] = index + 1
                if self._split_present and "splits" in f:
                    del f["splits"]
        except DatasetError:
            raise
        except (OSError, RuntimeError, TypeError, ValueError, KeyError) as exc:
            raise DatasetError(f"{where}: {' '.join(str(exc).split())}") from None
        with atomic_path(self.path, force=True) as tmp:
            _write_bytes(tmp, image.getbuffer())
        _sync_directory(self.path.parent)
        self._split_present = False
        self._displacements.append(displacement)
        self._identity = _identity(self.path)
        return index
