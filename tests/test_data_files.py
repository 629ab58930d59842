"""Hostile or careless dataset files: every case is one DatasetError line naming the file (and
the demonstration and field where there is one), with nothing read that the file only declares,
no traceback and nothing printed by HDF5."""

from __future__ import annotations

import hashlib
import os
import signal
import time
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest

import dkmp.data.hdf5 as hdf5
from dkmp.cli.main import main as cli_main
from dkmp.data import read_dataset, write_dataset
from dkmp.data.synthetic import toy_dataset
from dkmp.errors import DatasetError

HUGE = 10**10  # samples declared by the gzip bomb (80 GB of float64 if it were read)


@pytest.fixture(scope="module")
def good_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("good") / "d.h5"
    write_dataset(path, toy_dataset("phantom", 9, seed=0))
    return path


def _edit(change):
    def build(path: Path, tmp: Path) -> Path:
        with h5py.File(path, "r+") as f:
            change(f)
        return path

    return build


def _replace(name: str, **create):
    def change(f: h5py.File) -> None:
        if name in f:
            del f[name]
        f.create_dataset(name, **create)

    return change


def _scaled(name: str, factor: float):
    def change(f: h5py.File) -> None:
        f[name][...] = f[name][()] * factor

    return change


def _shifted(name: str, offset: float):
    def change(f: h5py.File) -> None:
        f[name][...] = f[name][()] + offset

    return change


def _set(name: str, index, value):
    return lambda f: f[name].__setitem__(index, value)


def _bomb(f: h5py.File) -> None:
    """``time``, ``positions`` and ``forces`` of demonstration 1 declared with 1e10 samples:
    chunked and compressed, never written, so the file stays tiny."""
    g = f["demos/000001"]
    for name, tail in (("time", ()), ("positions", (3,)), ("forces", (3,))):
        del g[name]
        g.create_dataset(
            name, shape=(HUGE, *tail), dtype="f8", chunks=(2**15, *tail), compression="gzip"
        )


def _huge_image(f: h5py.File) -> None:
    g = f["demos/000002"]
    del g["image"]
    g.create_dataset(
        "image", shape=(100_000, 100_000, 3), dtype="u1", chunks=(64, 64, 3), compression="gzip"
    )


def _huge_chunk(f: h5py.File) -> None:
    g = f["demos/000003"]
    n = g["time"].shape[0]
    del g["time"]
    g.create_dataset("time", shape=(n,), maxshape=(None,), chunks=(2**27,), dtype="f8")


def _external_storage(f: h5py.File) -> None:
    g = f["demos/000004"]
    forces = g["forces"][()]
    raw = Path(f.filename).with_name("forces.bin")
    raw.write_bytes(forces.tobytes())
    del g["forces"]
    g.create_dataset(
        "forces", shape=forces.shape, dtype="f8", external=[(str(raw), 0, forces.nbytes)]
    )


def _virtual(f: h5py.File) -> None:
    g = f["demos/000005"]
    n = g["time"].shape[0]
    layout = h5py.VirtualLayout(shape=(n,), dtype="f8")
    layout[:] = h5py.VirtualSource("elsewhere.h5", "t", shape=(n,))
    del g["time"]
    g.create_virtual_dataset("time", layout)


def _corrupt_chunk(path: Path, tmp: Path) -> Path:
    with h5py.File(path, "r") as f:
        info = f["demos/000000/image"].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + 8)
        fh.write(b"\xff" * min(64, info.size - 8))
    return path


def _truncated(path: Path, tmp: Path) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _fifo(path: Path, tmp: Path) -> Path:
    pipe = tmp / "pipe.h5"
    os.mkfifo(pipe)
    return pipe


def _directory(path: Path, tmp: Path) -> Path:
    (tmp / "dir.h5").mkdir()
    return tmp / "dir.h5"


def _self_loop(name: str):
    def change(f: h5py.File) -> None:
        del f[name]
        f[name] = h5py.SoftLink("/" + name)

    return change


def _loop_pair(f: h5py.File) -> None:
    del f["demos/000004/positions"]
    f["demos/000004/positions"] = h5py.SoftLink("/demos/000004/other")
    f["demos/000004/other"] = h5py.SoftLink("/demos/000004/positions")


def _repeat_index(f: h5py.File) -> None:
    train = f["splits/train"][()]
    train[1] = train[0]
    _replace("splits/train", data=train)(f)


def _shared_index(f: h5py.File) -> None:
    test = f["splits/test"][()]
    test[0] = f["splits/train"][0]
    _replace("splits/test", data=np.sort(test))(f)


def _float_index(f: h5py.File) -> None:
    _replace("splits/val", data=f["splits/val"][()].astype(float))(f)


def _outlier(f: h5py.File) -> None:
    """Demonstration 8 ends 15 cm further cranially: within the per-demo limits (0.25 m), but
    far outside the set's spread."""
    p = f["demos/000008/positions"][()]
    p[-1, 1] += 0.15
    f["demos/000008/positions"][...] = p


def _endpoint_5m(f: h5py.File) -> None:
    p = f["demos/000007/positions"][()]
    p[-1, 0] += 5.0
    f["demos/000007/positions"][...] = p


def _demos_as_dataset(f: h5py.File) -> None:
    del f["demos"]
    f["demos"] = np.arange(9)


def _demo_as_dataset(f: h5py.File) -> None:
    del f["demos/000006"]
    f["demos/000006"] = np.arange(9)


def _dangling_external(f: h5py.File) -> None:
    del f["demos/000003/time"]
    f["demos/000003/time"] = h5py.ExternalLink("missing.h5", "/time")


LIGHT = {"images": False, "point_clouds": False}

#: (id, how to make the bad file from a good one, read options, what the message must name).
CASES = [
    ("format_version text", _edit(lambda f: f.attrs.__setitem__("format_version", "abc")), {},
     ["attribute 'format_version'", "expected an integer", "'abc'"]),
    ("n_demos text", _edit(lambda f: f.attrs.__setitem__("n_demos", "9")), {},
     ["attribute 'n_demos'", "expected an integer"]),
    ("n_demos huge", _edit(lambda f: f.attrs.__setitem__("n_demos", 10**12)), {},
     ["attribute 'n_demos'", "limit max_demos"]),
    ("metadata int", _edit(lambda f: f.attrs.__setitem__("metadata", 5)), {},
     ["attribute 'metadata'", "expected text", "integer 5"]),
    ("metadata not an object", _edit(lambda f: f.attrs.__setitem__("metadata", "[1, 2]")), {},
     ["attribute 'metadata'", "expected a JSON object"]),
    ("format missing", _edit(lambda f: f.attrs.__delitem__("format")), {},
     ["not a dkmp dataset"]),
    ("format an array", _edit(lambda f: f.attrs.__setitem__("format", [1, 2])), {},
     ["not a dkmp dataset"]),
    ("demos a dataset", _edit(_demos_as_dataset), {}, ["/demos", "expected a group"]),
    ("demos missing", _edit(lambda f: f.__delitem__("demos")), {}, ["/demos", "missing"]),
    ("demo a dataset", _edit(_demo_as_dataset), {},
     ["demonstration 6", "expected a group, got a dataset"]),
    ("dangling external link", _edit(_dangling_external), {},
     ["demonstration 3", "field 'time'", "external link to 'missing.h5:/time'"]),
    ("soft-link self loop", _edit(_self_loop("demos/000002/forces")), {},
     ["demonstration 2", "field 'forces'", "soft link"]),
    ("soft-link loop pair", _edit(_loop_pair), {},
     ["demonstration 4", "field 'positions'", "soft link"]),
    ("soft-linked demo", _edit(_self_loop("demos/000005")), {},
     ["demonstration 5", "/demos/000005", "soft link"]),
    ("soft-linked heavy field, not loaded", _edit(_self_loop("demos/000001/image")), LIGHT,
     ["demonstration 1", "field 'image'", "soft link"]),
    ("gzip bomb", _edit(_bomb), {},
     ["demonstration 1", "field 'time'", f"{HUGE} samples", "limit max_samples"]),
    ("huge image, not loaded", _edit(_huge_image), LIGHT,
     ["demonstration 2", "field 'image'", "limit max_image_pixels"]),
    ("huge chunk", _edit(_huge_chunk), {},
     ["demonstration 3", "field 'time'", "limit max_chunk_bytes"]),
    ("external storage", _edit(_external_storage), {},
     ["demonstration 4", "field 'forces'", "external files"]),
    ("virtual dataset", _edit(_virtual), {},
     ["demonstration 5", "field 'time'", "virtual dataset"]),
    ("image float, not loaded",
     _edit(_replace("demos/000003/image", data=np.zeros((64, 64, 3)))), LIGHT,
     ["demonstration 3", "field 'image'", "expected dtype uint8, got float64"]),
    ("image missing, not loaded", _edit(lambda f: f.__delitem__("demos/000006/image")), LIGHT,
     ["demonstration 6", "field 'image'", "missing"]),
    ("cloud of wrong shape, not loaded",
     _edit(_replace("demos/000000/point_cloud", data=np.zeros((10, 4), "f4"))), LIGHT,
     ["demonstration 0", "field 'point_cloud'", "expected shape (P, 6)"]),
    ("segmentation unlike image, not loaded",
     _edit(_replace("demos/000000/segmentation", data=np.zeros((32, 64), "i4"))), LIGHT,
     ["demonstration 0", "field 'segmentation'", "H = 64 rows as in 'image'"]),
    ("positions text", _edit(_replace("demos/000002/positions", data=np.array([b"a"] * 3))), {},
     ["demonstration 2", "field 'positions'", "expected a float dtype"]),
    ("forces too short", _edit(_replace("demos/000005/forces", data=np.zeros((10, 3)))), {},
     ["demonstration 5", "field 'forces'", "T = "]),
    ("time scalar", _edit(_replace("demos/000007/time", data=1.0)), {},
     ["demonstration 7", "field 'time'", "expected shape (T)"]),
    ("next_class an int", _edit(lambda f: f["demos/000001"].attrs.__setitem__("next_class", 3)),
     {}, ["demonstration 1", "field 'next_class'", "expected text"]),
    ("specimen missing", _edit(lambda f: f["demos/000001"].attrs.__delitem__("specimen")), {},
     ["demonstration 1", "field 'specimen'", "missing"]),
    ("extra not JSON", _edit(lambda f: f["demos/000008"].attrs.__setitem__("extra", "{oops")),
     {}, ["demonstration 8", "field 'extra'", "not valid JSON"]),
    ("corrupt compressed chunk", _corrupt_chunk, {},
     ["demonstration 0", "field 'image'", "unreadable"]),
    ("truncated file", _truncated, {}, ["not a readable HDF5 file"]),
    ("/dev/null", lambda p, t: Path("/dev/null"), {}, ["not a regular file (a character device)"]),
    ("directory", _directory, {}, ["not a regular file (a directory)"]),
    ("FIFO", _fifo, {}, ["not a regular file (a FIFO"]),
    ("missing file", lambda p, t: t / "nope.h5", {}, ["no such dataset file"]),
    ("not HDF5", lambda p, t: (t / "j.h5").write_bytes(b"junk") and t / "j.h5", {},
     ["not a readable HDF5 file"]),
    ("NaN", _edit(_set("demos/000002/positions", (3, 1), np.nan)), {},
     ["demonstration 2", "field 'positions'", "NaN or inf"]),
    ("inf", _edit(_set("demos/000003/forces", (5, 2), np.inf)), {},
     ["demonstration 3", "field 'forces'", "NaN or inf"]),
    ("flipped sample -2e305", _edit(_set("demos/000005/positions", (40, 2), -2e305)), {},
     ["demonstration 5", "field 'positions'", "sample 40", "limit max_displacement"]),
    ("flipped time -2e305", _edit(_set("demos/000004/time", 30, -2e305)), {},
     ["demonstration 4", "field 'time'", "strictly increasing"]),
    ("flipped force 2e305", _edit(_set("demos/000006/forces", (10, 0), 2e305)), {},
     ["demonstration 6", "field 'forces'", "sample 10", "limit max_force"]),
    ("positions in mm", _edit(_scaled("demos/000006/positions", 1000.0)), {},
     ["demonstration 6", "field 'positions'", "'grasp' landmark", "look like millimetres"]),
    ("landmarks in mm", _edit(_scaled("demos/000002/landmarks", 1000.0)), {},
     ["demonstration 2", "field 'landmarks'", "limit max_position"]),
    ("forces in mN", _edit(_scaled("demos/000001/forces", 1000.0)), {},
     ["demonstration 1", "field 'forces'", "limit max_force"]),
    ("clock times", _edit(_shifted("demos/000003/time", 1.7e9)), {},
     ["demonstration 3", "field 'time'", "limit max_time"]),
    ("5 m endpoint", _edit(_endpoint_5m), {},
     ["demonstration 7", "field 'positions'", "5.004 m from the first sample",
      "limit max_displacement"]),
    ("set outlier", _edit(_outlier), {},
     ["demonstration 8", "field 'positions'", "outlier of the set", "limit outlier_z"]),
    ("split index repeated", _edit(_repeat_index), {},
     ["/splits", "split 'train'", "counted twice"]),
    ("split index float", _edit(_float_index), {},
     ["/splits", "split 'val'", "expected integer indices", "float64"]),
    ("split index out of range", _edit(_set("splits/test", 0, 99)), {},
     ["/splits", "split 'test'", "out of range"]),
    ("split index negative", _edit(_set("splits/test", 0, -1)), {},
     ["/splits", "split 'test'", "index -1 is out of range"]),
    ("split shared", _edit(_shared_index), {},
     ["/splits", "split 'test'", "shares demonstrations", "split 'train'"]),
    ("split a soft link", _edit(_self_loop("splits/val")), {}, ["/splits", "soft link"]),
    ("truncated or edited", _edit(lambda f: f["demos"].__delitem__("000008")), {},
     ["truncated or edited"]),
]  # fmt: skip


@pytest.mark.parametrize("build, options, names", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_file_is_one_named_line(good_file, tmp_path, capfd, build, options, names):
    path = tmp_path / "d.h5"
    path.write_bytes(good_file.read_bytes())
    bad = build(path, tmp_path)
    with pytest.raises(DatasetError) as info:
        read_dataset(bad, **options)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{bad}:"), message
    for name in names:
        assert name in message, message
    assert info.value.__cause__ is None  # raised "from None": no chained traceback
    assert capfd.readouterr().err == ""  # HDF5 printed no error stack


def test_bomb_is_refused_without_allocating(good_file, tmp_path):
    path = tmp_path / "d.h5"
    path.write_bytes(good_file.read_bytes())
    _edit(_bomb)(path, tmp_path)
    assert path.stat().st_size < 1_000_000
    tracemalloc.start()
    try:
        with pytest.raises(DatasetError, match="limit max_samples"):
            read_dataset(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2**20


def test_light_read_checks_heavy_fields_without_reading_them(good_file, tmp_path, monkeypatch):
    read = []
    original = h5py.Dataset.__getitem__

    def spy(self, key):
        read.append(self.name.rsplit("/", 1)[-1])
        return original(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    ds = read_dataset(good_file, images=False, point_clouds=False)
    assert not {"image", "point_cloud", "segmentation", "scene_model"} & set(read)
    assert ds.demos[0].image.shape == (0, 0, 3) and ds.demos[0].point_cloud.shape == (0, 6)


@pytest.mark.parametrize(
    "case", ["gzip bomb", "/dev/null", "soft-link loop pair", "positions in mm"]
)
def test_train_on_a_bad_file_exits_1_with_one_line(good_file, tmp_path, capsys, case):
    build = next(c[1] for c in CASES if c[0] == case)
    path = tmp_path / "d.h5"
    path.write_bytes(good_file.read_bytes())
    bad = build(path, tmp_path)
    code = cli_main(["train", "--data", str(bad), "--out", str(tmp_path / "model"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    # One line naming the option and the file.
    assert err.count("\n") == 1 and err.startswith(f"dkmp train: error: --data {bad}:"), err
    assert not (tmp_path / "model").exists()


#: A file found by flipping bytes: the toy ex vivo set (12 demonstrations, seed 3) as written
#: here, with byte 7337 (in the global heap behind the text attributes) set to 126. HDF5 2.0
#: dies of a segmentation fault reading that attribute.
CRASHER = ("ex-vivo", 12, 3, "f4b3cea0e776cb04", 7337, 126)


@pytest.mark.skipif(not hdf5.ISOLATE, reason="isolated reads are for Linux")
def test_a_file_that_crashes_hdf5_is_reported(tmp_path):
    scenario, n, seed, digest, offset, value = CRASHER
    path = tmp_path / "d.h5"
    write_dataset(path, toy_dataset(scenario, n, seed))
    data = bytearray(path.read_bytes())
    if hashlib.sha256(data).hexdigest()[:16] != digest:
        pytest.skip("h5py writes this file differently here; the crashing byte is elsewhere")
    data[offset] = value
    path.write_bytes(data)
    with pytest.raises(DatasetError) as info:
        read_dataset(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


@pytest.mark.skipif(not hdf5.ISOLATE, reason="isolated reads are for Linux")
def test_a_crash_or_hang_of_the_isolated_walk_is_one_line(good_file, monkeypatch):
    monkeypatch.setattr(hdf5, "_plan", lambda *a: os.kill(os.getpid(), signal.SIGSEGV))
    with pytest.raises(DatasetError, match=r"corrupt file: the HDF5 library crashed \(SIGSEGV\)"):
        read_dataset(good_file)
    monkeypatch.setattr(hdf5, "_plan", lambda *a: time.sleep(60))
    monkeypatch.setattr(hdf5, "PROBE_SECONDS", 0.2)
    start = time.monotonic()
    with pytest.raises(DatasetError, match="did not finish in 0.2 s"):
        read_dataset(good_file)
    assert time.monotonic() - start < 10
