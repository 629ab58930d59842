"""dkmp._io: atomic outputs, the refusal rules for outputs, stale temporaries, full disks."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from safetensors import SafetensorError

from dkmp import _io
from dkmp._io import (
    MANIFEST,
    Output,
    atomic_directory,
    atomic_files,
    atomic_path,
    check_outputs,
    remove_stale_temporaries,
    write_json,
    write_text,
)
from dkmp.errors import OutputExistsError, OutputRefusedError, OutputWriteError
from dkmp.model.persist import save_model_dir

FULL = os.strerror(errno.ENOSPC)


def temporaries(root: Path) -> list[Path]:
    """Every dkmp temporary (and mkstemp-style one) under ``root``."""
    return [
        p
        for p in root.rglob(".*")
        if p.name.endswith((".dkmp-tmp", ".dkmp-old")) or p.name.endswith(".tmp")
    ]


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def stale_name(directory: Path, target: str, pid: int, kind: str = "tmp", host=None) -> Path:
    host = host or _io._host_tag()
    return directory / f".{target}.{host}-{pid}.0123abcd.dkmp-{kind}"


# -- atomic writes ----------------------------------------------------------------------------


@pytest.mark.parametrize("exc", [ValueError("bad"), KeyboardInterrupt()])
def test_atomic_path_removes_its_temporary_on_any_exception(tmp_path, exc):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(type(exc)):
        with atomic_path(target, force=True) as tmp:
            tmp.write_text("new, half")
            raise exc
    assert target.read_text() == "old"
    assert temporaries(tmp_path) == []


def test_full_disk_in_a_file_write_is_one_line_naming_the_target(tmp_path, monkeypatch):
    target = tmp_path / "m.json"
    target.write_text("old")

    def full(path, data):
        raise OSError(errno.ENOSPC, FULL, str(path))

    monkeypatch.setattr(_io, "_write_bytes", full)
    with pytest.raises(OutputWriteError) as info:
        write_json(target, {"a": 1}, force=True)
    message = str(info.value)
    assert message == f"{target}: cannot write it: {FULL}"
    assert info.value.errno == errno.ENOSPC and isinstance(info.value, OSError)
    assert target.read_text() == "old" and temporaries(tmp_path) == []


def test_full_disk_in_safetensors_is_one_line_naming_the_model(tmp_path, monkeypatch):
    def full(arrays, path):
        Path(path).write_bytes(b"half")
        raise SafetensorError(
            'Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "No '
            'space left on device" })'
        )

    monkeypatch.setattr("dkmp.model.persist.save_file", full)
    model = tmp_path / "model"
    with pytest.raises(OutputWriteError) as info:
        save_model_dir(model, "k", 1, {}, {"w": np.zeros(3)})
    assert str(info.value) == f"{model}: cannot write it: {FULL}"
    assert not model.exists() and temporaries(tmp_path) == []


def test_files_of_one_group_appear_together_or_not_at_all(tmp_path, monkeypatch):
    a, b = tmp_path / "a.json", tmp_path / "b.png"
    with pytest.raises(RuntimeError):
        with atomic_files([a, b]) as (ta, tb):
            ta.write_text("a")
            raise RuntimeError("the figure failed")
    assert not a.exists() and not b.exists() and temporaries(tmp_path) == []

    a.write_text("old a")
    b.write_text("old b")
    real_replace = os.replace
    calls = []

    def second_fails(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(errno.EIO, "I/O error", str(src))
        real_replace(src, dst)

    monkeypatch.setattr(_io.os, "replace", second_fails)
    with pytest.raises(OutputWriteError, match="b.png: cannot write it: I/O error"):
        with atomic_files([a, b], force=True) as (ta, tb):
            ta.write_text("new a")
            tb.write_text("new b")
    monkeypatch.setattr(_io.os, "replace", real_replace)
    assert a.read_text() == "old a" and b.read_text() == "old b"
    assert temporaries(tmp_path) == []


def test_existing_file_needs_force_and_the_api_says_force_true(tmp_path):
    target = tmp_path / "t.txt"
    write_text(target, "one")
    with pytest.raises(OutputExistsError) as info:
        write_text(target, "two")
    assert "force=True" in str(info.value) and "--force" not in str(info.value)
    assert "--force" in info.value.cli_message() and "force=True" not in info.value.cli_message()
    write_text(target, "two", force=True)
    assert target.read_text() == "two"
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputRefusedError, match="is a directory"):
        write_text(tmp_path / "d", "x", force=True)


# -- directories ------------------------------------------------------------------------------


def _write_dir(path: Path, force: bool = False, files=("a.txt", "sub/b.txt")) -> None:
    with atomic_directory(path, force=force) as tmp:
        for name in files:
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_text(name)


def test_directory_gets_a_manifest_and_force_replaces_only_what_dkmp_wrote(tmp_path):
    out = tmp_path / "run"
    _write_dir(out)
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["entries"] == ["a.txt", "sub/", "sub/b.txt"]
    with pytest.raises(OutputExistsError):
        _write_dir(out)
    _write_dir(out, force=True, files=("c.txt",))
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "c.txt"]

    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputRefusedError, match=r"run: holds notes.txt \(not listed"):
        _write_dir(out, force=True)
    assert (out / "notes.txt").read_text() == "mine" and (out / "c.txt").exists()

    plain = tmp_path / "plain"
    plain.mkdir()
    (plain / "x").write_text("x")
    with pytest.raises(OutputRefusedError, match="has no .dkmp-manifest.json"):
        _write_dir(plain, force=True)
    (tmp_path / "file").write_text("f")
    with pytest.raises(OutputRefusedError, match="is a file"):
        _write_dir(tmp_path / "file", force=True)
    assert (tmp_path / "file").read_text() == "f" and temporaries(tmp_path) == []


def test_directory_checks_again_before_replacing(tmp_path):
    out = tmp_path / "run"
    _write_dir(out)
    with pytest.raises(OutputRefusedError, match="late.txt"):
        with atomic_directory(out, force=True) as tmp:
            (tmp / "new.txt").write_text("new")
            (out / "late.txt").write_text("written while we worked")
    assert (out / "late.txt").exists() and not (out / "new.txt").exists()
    assert temporaries(tmp_path) == []


def test_files_added_to_a_dkmp_directory_are_known_as_dkmp_s(tmp_path):
    model = tmp_path / "model"
    save_model_dir(model, "k", 1, {}, {"w": np.zeros(3)})
    write_json(model / "metrics-test.json", {"n": 1})  # what `dkmp evaluate` does by default
    assert (model / ".dkmp-manifest.metrics-test.json.json").is_file()
    save_model_dir(model, "k", 1, {}, {"w": np.ones(3)}, force=True)
    assert not (model / "metrics-test.json").exists()


def test_a_model_saved_before_manifests_can_be_replaced(tmp_path):
    model = tmp_path / "model"
    save_model_dir(model, "k", 1, {}, {"w": np.zeros(3)})
    (model / MANIFEST).unlink()
    save_model_dir(model, "k", 1, {}, {"w": np.ones(3)}, force=True)
    (model / MANIFEST).unlink()
    (model / "mine.txt").write_text("x")
    with pytest.raises(OutputRefusedError, match="mine.txt"):
        save_model_dir(model, "k", 1, {}, {"w": np.ones(3)}, force=True)


def test_directory_replace_without_an_atomic_swap(tmp_path, monkeypatch):
    monkeypatch.setattr(_io, "_exchange", lambda a, b: False)
    out = tmp_path / "run"
    _write_dir(out)
    _write_dir(out, force=True, files=("z.txt",))
    assert (out / "z.txt").exists() and not (out / "a.txt").exists()
    assert temporaries(tmp_path) == []


# -- stale temporaries ------------------------------------------------------------------------


def test_temporaries_of_dead_writers_are_removed_and_live_ones_kept(tmp_path):
    dead = dead_pid()
    stale_file = stale_name(tmp_path, "x.h5", dead)
    stale_file.write_bytes(b"half a dataset")
    stale_dir = stale_name(tmp_path, "run", dead)
    (stale_dir / "sub").mkdir(parents=True)
    (stale_dir / "sub" / "f").write_text("f")
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        time.sleep(0.1)
        live_file = stale_name(tmp_path, "y.h5", live.pid)
        live_file.write_bytes(b"being written")
        reused = stale_name(tmp_path, "z.h5", live.pid)
        reused.write_bytes(b"older than the process that now has its id")
        os.utime(reused, (time.time() - 3600, time.time() - 3600))
        other_host = stale_name(tmp_path, "w.h5", dead, host="ffffffff")
        other_host.write_bytes(b"")
        legacy = tmp_path / ".v.h5.abcd1234.tmp"
        legacy.write_bytes(b"")
        user_file = tmp_path / "notes.txt"
        user_file.write_text("mine")
        sweep = remove_stale_temporaries(tmp_path)
    finally:
        live.kill()
        live.wait()
    assert sorted(sweep.removed) == sorted([stale_file, stale_dir, reused])
    assert sorted(sweep.kept) == sorted([other_host, legacy])
    assert live_file.exists() and user_file.exists() and not stale_dir.exists()


def test_this_process_keeps_its_own_live_temporaries(tmp_path):
    own_stale = stale_name(tmp_path, "a", os.getpid())
    own_stale.write_text("left by an earlier run that had our process id")
    with atomic_path(tmp_path / "b.txt") as tmp:
        assert not own_stale.exists()  # removed when the temporary was made
        assert tmp not in remove_stale_temporaries(tmp_path).removed
        assert tmp.exists()
        tmp.write_text("b")
    assert (tmp_path / "b.txt").read_text() == "b"


def test_a_moved_aside_directory_of_a_dead_writer_is_reported_not_removed(tmp_path):
    old = stale_name(tmp_path, "run", dead_pid(), kind="old")
    old.mkdir()
    sweep = remove_stale_temporaries(tmp_path)
    assert sweep.orphaned == [(old, tmp_path / "run")] and old.exists()
    (tmp_path / "run").mkdir()  # the new output made it: the old one is just stale
    assert remove_stale_temporaries(tmp_path).removed == [old]


# -- refusal rules ----------------------------------------------------------------------------


@pytest.fixture()
def tree(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "data.h5").write_bytes(b"data")
    (tmp_path / "d" / "other.txt").write_text("other")
    save_model_dir(tmp_path / "model", "k", 1, {}, {"w": np.zeros(3)})
    (tmp_path / "link").symlink_to(tmp_path / "d")
    return tmp_path


CASES = [
    # (output, is a directory, inputs, force, error, words in the message)
    ("d", True, {"--data": "d/data.h5"}, True, OutputRefusedError, "contains the input --data"),
    ("link", True, {"--data": "d/data.h5"}, True, OutputRefusedError, "contains the input"),
    ("d/data.h5", True, {"--data": "d/data.h5"}, True, OutputRefusedError, "that is the input"),
    ("link/data.h5", False, {"--data": "d/data.h5"}, True, OutputRefusedError, "is the input"),
    ("model/model.json", False, {"--model": "model"}, True, OutputRefusedError, "part of"),
    ("model/weights.safetensors", False, {"--model": "model"}, True, OutputRefusedError, "part"),
    ("model/training_curve.json", False, {"--model": "model"}, True, OutputRefusedError, "part"),
    ("model", False, {"--model": "model"}, True, OutputRefusedError, "that is the input"),
    ("d/other.txt", False, {"BAG": "d"}, True, OutputRefusedError, "part of the input BAG"),
    ("d/other.txt", False, {}, False, OutputExistsError, "already exists"),
    ("d", True, {}, True, OutputRefusedError, "has no .dkmp-manifest.json"),
    ("d/data.h5/x", False, {}, False, OutputRefusedError, "is not a directory"),
    ("d", False, {}, True, OutputRefusedError, "is a directory"),
    ("model/metrics-test.json", False, {"--model": "model"}, True, None, ""),
    ("d/new.h5", False, {"BAG": "d"}, False, None, ""),
    ("model", True, {"--data": "d/data.h5"}, True, None, ""),
]


@pytest.mark.parametrize("output, directory, inputs, force, error, words", CASES)
def test_check_outputs(tree, output, directory, inputs, force, error, words):
    outputs = [Output("--out", tree / output, directory)]
    ins = {k: tree / v for k, v in inputs.items()}
    if error is None:
        check_outputs(outputs, ins, force)
        return
    with pytest.raises(error) as info:
        check_outputs(outputs, ins, force)
    assert f"--out {tree / output}" in str(info.value) and words in str(info.value)


def test_two_outputs_may_not_share_a_path(tree):
    with pytest.raises(OutputRefusedError, match="the same path as --out-json"):
        check_outputs(
            [Output("--out-json", tree / "x"), Output("--figure", tree / "d" / ".." / "x")],
            {},
            True,
        )


def test_an_unwritable_directory_is_refused_before_work(tree, monkeypatch):
    monkeypatch.setattr(_io.os, "access", lambda path, mode: False)  # tests may run as root
    with pytest.raises(OutputRefusedError, match=f"cannot write in {tree} .permission denied"):
        check_outputs([Output("--out", tree / "new" / "x")], {}, False)
