"""Every entry point on bad input: exit status, one short line on stderr naming the option or
the file, no traceback, no input changed and nothing left behind (issue #8).

Each case runs ``dkmp.cli.main.main`` in-process on a fresh copy of a small world (a toy dataset, a
trained model, landmark files good and bad, a directory dkmp did not write) and compares the
whole tree, file by file, before and after.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
from safetensors import SafetensorError

from dkmp import _io
from dkmp.cli.args import SEED_MAX
from dkmp.cli.main import main
from dkmp.data import write_dataset
from dkmp.data.synthetic import toy_dataset

LANDMARKS = {
    "start": [0, 0, 0],
    "left": [-0.02, 0.05, 0.01],
    "right": [0.02, 0.05, 0.01],
    "next": [-0.01, 0.05, 0.01],
    "grasp": [0, 0.02, 0.015],
}
FULL = os.strerror(errno.ENOSPC)


def _edit_model(model: Path, **config) -> None:
    desc = json.loads((model / "model.json").read_text())
    desc["config"].update(config)
    (model / "model.json").write_text(json.dumps(desc))


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    w = tmp_path_factory.mktemp("world")
    (w / "d").mkdir()
    write_dataset(w / "d" / "data.h5", toy_dataset("phantom", 18, seed=0))
    (w / "d" / "unrelated.txt").write_text("a file of the user's")
    argv = ["train", "--data", str(w / "d" / "data.h5"), "--out", str(w / "model")]
    assert main([*argv, "--epochs", "3", "--quiet", "--threads", "1"]) == 0
    (w / "lm.json").write_text(json.dumps(LANDMARKS))
    bad = {
        "deep.json": "[" * 100_000 + "]" * 100_000,
        "digits.json": "[" + "1" * 5001 + "]",
        "empty.json": "",
        "nan.json": json.dumps(LANDMARKS).replace("0.015", "NaN"),
        "inf.json": json.dumps(LANDMARKS).replace("0.015", "1e999"),
        "string.json": '"five landmarks"',
        "ragged.json": "[[1, 2], [3]]",
        "missing.json": json.dumps({"start": [0, 0, 0]}),
        "huge.json": "[" + "0," * (1 << 19) + "0]",
    }
    for name, text in bad.items():
        (w / name).write_text(text)
    (w / "binary.json").write_bytes(bytes(range(256)))
    for name, edit in {
        "model-null-basis": {"n_basis": None},
        "model-huge-steps": {"n_steps": 1e12},
    }.items():
        shutil.copytree(w / "model", w / name)
        _edit_model(w / name, **edit)
    shutil.copytree(w / "model", w / "model-truncated")
    (w / "model-truncated" / "model.json").write_text('{"format": "dkmp-mo')
    shutil.copytree(w / "model", w / "model-binary-curve")
    (w / "model-binary-curve" / "training_curve.json").write_bytes(bytes(range(256)) * 4)
    (w / "empty-dir").mkdir()
    (w / "foreign").mkdir()
    (w / "foreign" / "notes.txt").write_text("the user's notes")
    (w / "link-to-d").symlink_to(w / "d")
    (w / "bag").mkdir()
    (w / "bag" / "bag.db3").write_bytes(b"not really a bag")
    (w / "topics.toml").write_text("# a topic map\n")
    (w / "labels.toml").write_text("# labels\n")
    return w


@pytest.fixture()
def world(template, tmp_path):
    w = tmp_path / "w"
    shutil.copytree(template, w, symlinks=True)
    for path in w.rglob("*"):  # the copies point into the template; point them into the copy
        if path.is_symlink():
            target = Path(os.readlink(path))
            path.unlink()
            path.symlink_to(w / target.relative_to(template))
    return w


def snapshot(root: Path) -> dict[str, str]:
    """Every entry under ``root`` (hidden ones too) with its content hash."""
    out = {}
    for path in sorted(root.rglob("*")):
        key = path.relative_to(root).as_posix()
        if path.is_symlink():
            out[key] = "link " + os.readlink(path)
        elif path.is_dir():
            out[key] = "dir"
        else:
            out[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@dataclass(frozen=True)
class Case:
    """``dkmp ARGV`` ('{w}' is the world) must exit with ``code`` and name all of ``names``."""

    argv: tuple[str, ...]
    code: int
    names: tuple[str, ...]

    def __str__(self) -> str:
        return " ".join(self.argv)[:80]


def case(argv: str, code: int, *names: str) -> Case:
    return Case(tuple(argv.split()), code, names)


def check(c: Case, world: Path, capsys) -> str:
    argv = [a.replace("{w}", str(world)) for a in c.argv]
    before = snapshot(world)
    code, out, err = run(argv, capsys)
    assert code == c.code, err
    assert "Traceback" not in err and len(err.splitlines()) <= 3, err
    for name in c.names:
        assert name.replace("{w}", str(world)) in err, err
    if c.code != 0:
        assert snapshot(world) == before  # no input changed, nothing written, no temporary
    return out


TRAIN = [
    case("train --data {w}/d/data.h5 --out {w}/d --force", 1, "--out {w}/d", "--data"),
    case("train --data {w}/d/data.h5 --out {w}/link-to-d --force", 1, "--out", "contains"),
    case("train --data {w}/d/data.h5 --out {w}/d/data.h5 --force", 1, "that is the input --data"),
    case("train --data {w}/d/data.h5 --out {w}/model", 1, "--out {w}/model", "--force"),
    case("train --data {w}/d/data.h5 --out {w}/foreign --force", 1, "--out", "notes.txt"),
    case("train --data {w}/d/data.h5 --out {w}/d/unrelated.txt --force", 1, "is a file"),
    case("train --data {w}/d/data.h5 --out {w}/d/unrelated.txt/m", 1, "--out", "not a directory"),
    case("train --data {w}/nope.h5 --out {w}/m", 1, "--data {w}/nope.h5", "no such file"),
    case("train --data /dev/null --out {w}/m", 1, "--data /dev/null", "not a regular file"),
    case("train --data {w}/d --out {w}/m", 1, "--data {w}/d", "is a directory"),
    case("train --data {w}/d/unrelated.txt --out {w}/m", 1, "--data {w}/d/unrelated.txt"),
    case("train --data {w}/d/data.h5 --out {w}/m --seed -1", 2, "--seed", str(SEED_MAX)),
    case(f"train --data {{w}}/d/data.h5 --out {{w}}/m --seed {2**32}", 2, "--seed"),
    case("train --data {w}/d/data.h5 --out {w}/m --seed " + "9" * 5001, 2, "--seed"),
    case("train --data {w}/d/data.h5 --out {w}/m --threads 0", 2, "--threads"),
    case("train --data {w}/d/data.h5 --out {w}/m --threads 100000", 2, "--threads"),
    case("train --data {w}/d/data.h5 --out {w}/m --epochs 0", 2, "--epochs"),
    case(f"train --data {{w}}/d/data.h5 --out {{w}}/m --epochs {10**12}", 2, "--epochs"),
]

EV = "evaluate --model {w}/model --data {w}/d/data.h5"
EVALUATE = [
    case(f"{EV} --out-json {{w}}/model/model.json --force", 1, "--out-json", "part of the input"),
    case(f"{EV} --out-json {{w}}/model/weights.safetensors --force", 1, "--out-json", "--model"),
    case(f"{EV} --figure {{w}}/model/training_curve.png --force", 1, "--figure", "--model"),
    case(f"{EV} --out-json {{w}}/d/data.h5 --force", 1, "--out-json", "is the input --data"),
    case(f"{EV} --out-json {{w}}/x --figure {{w}}/x", 1, "--figure", "the same path as --out"),
    case(f"{EV} --out-json {{w}}/d/unrelated.txt", 1, "--out-json", "already exists", "--force"),
    case(f"{EV} --out-json {{w}}/foreign --force", 1, "--out-json {w}/foreign", "a directory"),
    case(f"{EV} --split nope", 2, "--split"),
    case("evaluate --model {w}/none --data {w}/d/data.h5", 1, "--model {w}/none", "no such"),
    case("evaluate --model {w}/lm.json --data {w}/d/data.h5", 1, "--model", "not a directory"),
    case("evaluate --model {w}/empty-dir --data {w}/d/data.h5", 1, "--model", "model.json"),
    case("evaluate --model {w}/model-truncated --data {w}/d/data.h5", 1, "--model", "JSON"),
    case("evaluate --model {w}/model-null-basis --data {w}/d/data.h5", 1, "--model"),
    case("evaluate --model {w}/model --data /dev/null", 1, "--data /dev/null"),
    case("evaluate --model {w}/model --data {w}/lm.json", 1, "--data {w}/lm.json"),
]

PR = "predict --model {w}/model --landmarks {w}/lm.json"
PREDICT = [
    case("predict --model {w}/model --landmarks {w}/nope.json", 1, "--landmarks", "no such"),
    case("predict --model {w}/model --landmarks {w}/d", 1, "--landmarks", "is a directory"),
    case("predict --model {w}/model --landmarks {w}/deep.json", 1, "--landmarks", "nested"),
    case("predict --model {w}/model --landmarks {w}/digits.json", 1, "--landmarks", "digits"),
    case("predict --model {w}/model --landmarks {w}/huge.json", 1, "--landmarks", "1 MiB"),
    case("predict --model {w}/model --landmarks /dev/zero", 1, "--landmarks /dev/zero", "MiB"),
    case("predict --model {w}/model --landmarks {w}/empty.json", 1, "--landmarks", "empty"),
    case("predict --model {w}/model --landmarks {w}/nan.json", 1, "--landmarks", "NaN"),
    case("predict --model {w}/model --landmarks {w}/inf.json", 1, "--landmarks", "grasp"),
    case("predict --model {w}/model --landmarks {w}/binary.json", 1, "--landmarks", "UTF-8"),
    case("predict --model {w}/model --landmarks {w}/string.json", 1, "--landmarks"),
    case("predict --model {w}/model --landmarks {w}/ragged.json", 1, "--landmarks"),
    case("predict --model {w}/model --landmarks {w}/missing.json", 1, "--landmarks", "left"),
    case(f"{PR} --n-steps 1", 2, "--n-steps"),
    case(f"{PR} --n-steps -5", 2, "--n-steps"),
    case(f"{PR} --n-steps {10**9}", 2, "--n-steps"),
    case(f"{PR} --out {{w}}/lm.json --force", 1, "--out", "that is the input --landmarks"),
    case(f"{PR} --out {{w}}/model/model.json --force", 1, "--out", "part of the input --model"),
    case(f"{PR} --out {{w}}/model --force", 1, "--out", "that is the input --model"),
    case("predict --model {w}/none --landmarks {w}/lm.json", 1, "--model {w}/none"),
    case("predict --model {w}/model-null-basis --landmarks {w}/lm.json", 1, "--model"),
    case("predict --model {w}/model-huge-steps --landmarks {w}/lm.json", 1, "--model"),
    case("predict --model {w}/model-truncated --landmarks {w}/lm.json", 1, "--model"),
    # The curve is only for plots: the model loads, and the file is named (one line).
    case(
        "predict --model {w}/model-binary-curve --landmarks {w}/lm.json", 0, "training_curve.json"
    ),
]

DEMO = [
    case("demo --out {w}/x --demos 9", 2, "--demos"),
    case("demo --out {w}/x --demos 13", 2, "--demos", "multiple of 6"),
    case("demo --out {w}/x --demos -6", 2, "--demos"),
    case(f"demo --out {{w}}/x --demos {10**6}", 2, "--demos"),
    case("demo --out {w}/x --demos many", 2, "--demos", "whole number"),
    case(f"demo --out {{w}}/x --seed {2**32}", 2, "--seed"),
    case("demo --out {w}/x --threads 0", 2, "--threads"),
    case("demo --out {w}/x --epochs -1", 2, "--epochs"),
    case("demo --out {w}/foreign --force", 1, "--out {w}/foreign", "notes.txt"),
    case("demo --out {w}/model", 1, "--out {w}/model", "already exists", "--force"),
    case("demo --out {w}/d/unrelated.txt --force", 1, "--out", "is a file"),
    case("demo --out {w}/d/unrelated.txt/x", 1, "--out", "not a directory"),
]

TOY = "reproduce --data-source toy --phantom-demos 9 --ex-vivo-demos 12"
REPRODUCE = [
    case(f"{TOY} --out {{w}}/foreign --force", 1, "--out {w}/foreign", "notes.txt"),
    case(f"{TOY} --out {{w}}/d --force", 1, "--out {w}/d", "unrelated.txt"),
    case(f"{TOY} --out {{w}}/model", 1, "--out", "already exists", "--force"),
    case(f"{TOY} --out {{w}}/d/unrelated.txt/r", 1, "--out", "not a directory"),
    case("reproduce --data-source toy --ex-vivo-demos 9 --out {w}/r", 2, "--ex-vivo-demos"),
    case("reproduce --data-source toy --phantom-demos 10 --out {w}/r", 2, "--phantom-demos"),
    case(f"reproduce --data-source toy --phantom-demos {10**6} --out {{w}}/r", 2, "--phantom"),
    case(f"{TOY} --out {{w}}/r --seeds 0", 2, "--seeds"),
    case(f"{TOY} --out {{w}}/r --seeds 101", 2, "--seeds"),
    case(f"{TOY} --out {{w}}/r --seed {SEED_MAX} --seeds 2", 2, "--seeds", str(SEED_MAX)),
    case(f"{TOY} --out {{w}}/r --workers 0", 2, "--workers"),
    case(f"{TOY} --out {{w}}/r --methods DKMP nope", 2, "--methods"),
]

SIM = "simulate --scenario phantom --demos 3"
SIMULATE = [
    case(f"{SIM} --seed -1 --out {{w}}/s.h5", 2, "--seed"),
    case(f"{SIM} --seed {2**32} --out {{w}}/s.h5", 2, "--seed"),
    case(f"{SIM} --out {{w}}/d/unrelated.txt", 1, "--out {w}/d/unrelated.txt", "exists", "--force"),
    case(f"{SIM} --out {{w}}/d --force", 1, "--out {w}/d", "is a directory"),
    case(f"{SIM} --out {{w}}/d/unrelated.txt/s.h5", 1, "--out", "not a directory"),
]

BAG = "import-bag {w}/bag --topics {w}/topics.toml --labels {w}/labels.toml"
IMPORT_BAG = [
    case(f"{BAG} --out {{w}}/topics.toml --force", 1, "--out", "that is the input --topics"),
    case(f"{BAG} --out {{w}}/labels.toml --force", 1, "--out", "that is the input --labels"),
    case(f"{BAG} --out {{w}}/bag --force", 1, "--out {w}/bag", "that is the input BAG"),
    case(f"{BAG} --out {{w}}/bag/bag.db3 --force", 1, "--out", "part of the input BAG"),
    case(f"{BAG} --out {{w}}/d/unrelated.txt", 1, "--out", "already exists", "--force"),
    case(f"{BAG} --out {{w}}/x.h5 --split-seed -1", 2, "--split-seed"),
]


@pytest.mark.parametrize("c", TRAIN, ids=str)
def test_train(c, world, capsys):
    check(c, world, capsys)


@pytest.mark.parametrize("c", EVALUATE, ids=str)
def test_evaluate(c, world, capsys):
    check(c, world, capsys)


@pytest.mark.parametrize("c", PREDICT, ids=str)
def test_predict(c, world, capsys):
    check(c, world, capsys)


@pytest.mark.parametrize("c", DEMO, ids=str)
def test_demo(c, world, capsys):
    check(c, world, capsys)


@pytest.mark.parametrize("c", REPRODUCE, ids=str)
def test_reproduce(c, world, capsys):
    check(c, world, capsys)


@pytest.mark.parametrize("c", SIMULATE, ids=str)
def test_simulate_generic_options(c, world, capsys):
    pytest.importorskip("dkmp.cli.simulate")
    check(c, world, capsys)


@pytest.mark.parametrize("c", IMPORT_BAG, ids=str)
def test_import_bag_generic_options(c, world, capsys):
    check(c, world, capsys)


# -- failures while running -------------------------------------------------------------------


def _full_disk(path, data):
    raise OSError(errno.ENOSPC, FULL, str(path))


def _safetensors_full_disk(arrays, path):
    Path(path).write_bytes(b"the first bytes")
    raise SafetensorError(
        'Error while serializing: IoError(Os { code: 28, kind: StorageFull, message: "No space '
        'left on device" })'
    )


FAST = ["--epochs", "2", "--quiet", "--threads", "1"]


@pytest.mark.parametrize(
    "argv, where, inject",
    [
        (["train", "--data", "{w}/d/data.h5", "--out", "{w}/m", *FAST], "{w}/m", "safetensors"),
        (["demo", "--out", "{w}/x", "--demos", "12", *FAST], "{w}/x", "safetensors"),
        (["demo", "--out", "{w}/x", "--demos", "12", *FAST], "{w}/x", "write"),
        (
            ["evaluate", "--model", "{w}/model", "--data", "{w}/d/data.h5"],
            "{w}/model/metrics-test.json",
            "write",
        ),
        (
            ["predict", "--model", "{w}/model", "--landmarks", "{w}/lm.json", "--out", "{w}/p"],
            "{w}/p",
            "write",
        ),
        (
            [*TOY.split(), "--out", "{w}/r", "--methods", "DKMP", "ridge", *FAST],
            "{w}/r",
            "safetensors",
        ),
    ],
    ids=lambda v: v if isinstance(v, str) else " ".join(v[:2]),
)
def test_full_disk_is_one_line_and_leaves_nothing(argv, where, inject, world, capsys, monkeypatch):
    if inject == "safetensors":
        monkeypatch.setattr("dkmp.model.persist.save_file", _safetensors_full_disk)
    else:
        monkeypatch.setattr(_io, "_write_bytes", _full_disk)
    if argv[0] == "reproduce":  # its report is written with Path.write_text
        monkeypatch.setattr(Path, "write_text", lambda self, *a, **k: _full_disk(self, None))
        monkeypatch.setattr("dkmp.model.persist.save_file", _safetensors_full_disk)
    before = snapshot(world)
    code, _, err = run([a.replace("{w}", str(world)) for a in argv], capsys)
    assert code == 1
    assert (
        err == f"dkmp {argv[0]}: error: {where.replace('{w}', str(world))}: cannot write it: "
        f"{FULL}\n"
    )
    assert snapshot(world) == before


def test_evaluate_writes_its_metrics_and_figure_together(world, capsys, monkeypatch):
    def broken_figure(*args, **kwargs):
        raise RuntimeError("matplotlib failed")

    monkeypatch.setattr("dkmp.experiments.plots.plot_top_view", broken_figure)
    before = snapshot(world)
    code, _, err = run(
        ["evaluate", "--model", str(world / "model"), "--data", str(world / "d" / "data.h5")],
        capsys,
    )
    assert code == 1 and "unexpected RuntimeError: matplotlib failed" in err and "--debug" in err
    assert snapshot(world) == before  # no metrics file without its figure


def test_debug_shows_the_traceback(world, capsys, monkeypatch):
    monkeypatch.setattr("dkmp.experiments.plots.plot_top_view", lambda *a, **k: 1 / 0)
    argv = ["evaluate", "--model", str(world / "model"), "--data", str(world / "d" / "data.h5")]
    for where in (["--debug", *argv], [*argv, "--debug"]):
        code, _, err = run(where, capsys)
        assert code == 1 and "Traceback" in err and "ZeroDivisionError" in err
        assert err.splitlines()[-1].startswith("dkmp evaluate: error: unexpected ZeroDivision")


def test_outputs_named_in_messages_say_force_not_force_true(world, capsys):
    code, _, err = run(["demo", "--out", str(world / "model")], capsys)
    assert code == 1 and "--force" in err and "force=True" not in err


def test_stale_temporaries_are_reported_on_one_line(world, capsys):
    dead = world / f".p.json.{_io._host_tag()}-{2**22 + 7}.0123abcd.dkmp-tmp"  # no such pid
    dead.write_text("half")
    legacy = world / ".q.json.abcd1234.tmp"
    legacy.write_text("an older dkmp's")
    argv = ["predict", "--model", str(world / "model"), "--landmarks", str(world / "lm.json")]
    code, _, err = run([*argv, "--out", str(world / "p.json")], capsys)
    assert code == 0 and not dead.exists() and legacy.exists()
    lines = err.splitlines()
    assert len(lines) == 2 and "removed a temporary of killed dkmp runs" in lines[0]
    assert str(legacy) in lines[1] and "remove it if no dkmp is writing there" in lines[1]


def test_help_states_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "exit status: 0 done; 1 bad input file or value" in text and "130 interrupted" in text
    with pytest.raises(SystemExit):
        main(["predict", "--help"])
    assert "--debug" in capsys.readouterr().out
