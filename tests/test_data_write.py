"""A failed write (a full disk) is one OSError line naming the file and leaves nothing behind."""

from __future__ import annotations

import errno
import io
import os

import pytest

import dkmp.data.hdf5 as hdf5
from dkmp.data import read_dataset, write_dataset
from dkmp.data.synthetic import toy_dataset


class _FullDisk(io.FileIO):
    """A file that takes half of what it is given, then reports a full disk (as write(2))."""

    def write(self, data) -> int:
        view = memoryview(data)
        super().write(view[: len(view) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.fixture(scope="module")
def dataset():
    return toy_dataset("phantom", 9, seed=0)


def _full_disk_open(path, mode="r", *args, **kwargs):
    assert mode == "wb"
    return _FullDisk(path, "w")


@pytest.mark.parametrize("existing", [False, True])
def test_full_disk_leaves_nothing_behind(tmp_path, monkeypatch, capfd, dataset, existing):
    path = tmp_path / "d.h5"
    if existing:
        write_dataset(path, dataset)
    before = path.read_bytes() if existing else None
    monkeypatch.setattr(hdf5, "open", _full_disk_open, raising=False)
    with pytest.raises(OSError) as info:
        write_dataset(path, dataset, force=True)
    assert info.value.errno == errno.ENOSPC
    message = str(info.value)
    assert "\n" not in message and f"{path}: cannot write it" in message
    assert "No space left on device" in message
    assert sorted(p.name for p in tmp_path.iterdir()) == (["d.h5"] if existing else [])
    if existing:
        assert path.read_bytes() == before  # the old file is untouched
    assert capfd.readouterr().err == ""  # and HDF5 printed nothing


def test_full_disk_at_sync(tmp_path, monkeypatch, dataset):
    """Some file systems report a full disk only when the data reach it."""

    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(hdf5.os, "fsync", fsync)
    with pytest.raises(OSError, match="d.h5: cannot write it: No space left on device"):
        write_dataset(tmp_path / "d.h5", dataset)
    assert list(tmp_path.iterdir()) == []


def test_written_file_is_deterministic(tmp_path, dataset):
    write_dataset(tmp_path / "a.h5", dataset)
    write_dataset(tmp_path / "b.h5", dataset)
    assert (tmp_path / "a.h5").read_bytes() == (tmp_path / "b.h5").read_bytes()
    assert len(read_dataset(tmp_path / "a.h5")) == 9
