"""Splits of a user's own recordings: proportional stratification, the recorded method, split
defects, and the ``dkmp split`` command."""

from __future__ import annotations

import argparse
import collections
import hashlib

import numpy as np
import pytest

from dkmp.cli.data import register
from dkmp.data import (
    CLASSES,
    PAPER_SPLIT_FRACTIONS,
    DemonstrationSet,
    make_splits,
    paper_split_sizes,
    read_dataset,
    split_method,
    split_sizes,
    write_dataset,
)
from dkmp.data.splits import METHOD_GIVEN, METHOD_STRATIFIED
from dkmp.data.synthetic import toy_dataset
from dkmp.errors import DatasetError, InputError, OutputExistsError

SPLIT_NAMES = ("train", "val", "test")


@pytest.fixture(scope="module")
def ex_vivo_269():
    """The paper-sized ex vivo set with one 'left' demonstration missing (89/90/90)."""
    demos = toy_dataset("ex-vivo", 270, seed=5).demos
    return DemonstrationSet(demos[1:], metadata={"who": "a new user"})


def test_unbalanced_classes_are_stratified_proportionally(ex_vivo_269):
    classes = [d.next_class for d in ex_vivo_269.demos]
    specimens = [d.specimen for d in ex_vivo_269.demos]
    assert [classes.count(c) for c in CLASSES] == [89, 90, 90]
    ds = ex_vivo_269.with_paper_split(seed=0)
    sizes = tuple(len(ds.splits[k]) for k in SPLIT_NAMES)
    assert sizes == paper_split_sizes(269, "ex-vivo") == (197, 36, 36)
    # As close to the paper's fractions as whole numbers allow.
    exact = np.array(PAPER_SPLIT_FRACTIONS["ex-vivo"]) * 269
    assert np.abs(np.array(sizes) - exact).max() < 1
    counts = np.array([classes.count(c) for c in CLASSES])
    for k, size in zip(SPLIT_NAMES, sizes):
        got = collections.Counter(classes[i] for i in ds.splits[k])
        share = size * counts / counts.sum()
        for c, want in zip(CLASSES, share):
            assert np.floor(want) <= got[c] <= np.ceil(want), (k, c, got)
        # Specimens spread: within each class, the two livers differ by at most one.
        for c in CLASSES:
            per = collections.Counter(specimens[i] for i in ds.splits[k] if classes[i] == c)
            assert max(per.values()) - min(per.values()) <= 1, (k, c, per)
    assert [collections.Counter(classes[i] for i in ds.splits[k])["left"] for k in SPLIT_NAMES] == [
        65,
        12,
        12,
    ]
    assert ds.split_method == (
        "stratified by next_class proportionally to the unbalanced class counts "
        "(left 89, middle 90, right 90), spread over specimens"
    )
    again = ex_vivo_269.with_paper_split(seed=0)
    assert all(np.array_equal(ds.splits[k], again.splits[k]) for k in SPLIT_NAMES)


@pytest.mark.parametrize(
    "scenario, n, digest",
    [("ex-vivo", 270, "93f315518dfcbf53"), ("phantom", 252, "9427c37cd89c44af")],
)
def test_balanced_split_is_unchanged(scenario, n, digest):
    """The project's published splits: balanced data gives the split of dkmp before
    proportional stratification (digests of its indices), byte for byte."""
    ds = toy_dataset(scenario, n, seed=0)
    assert ds.split_method == METHOD_STRATIFIED
    data = b"".join(ds.splits[k].astype("<i8").tobytes() for k in SPLIT_NAMES)
    assert hashlib.sha256(data).hexdigest()[:16] == digest


def test_split_method_round_trip(tmp_path, ex_vivo_269):
    demos = ex_vivo_269.demos[:12]
    cases = [
        (DemonstrationSet(demos).with_split((6, 3, 3), seed=2), None),
        (DemonstrationSet(demos, {"train": list(range(8)), "val": [8, 9], "test": [10, 11]}),
         METHOD_GIVEN),
        (DemonstrationSet(demos, {"train": range(10), "val": [10], "test": [11]}, 4,
                          split_method="random, by hand"), "random, by hand"),
    ]  # fmt: skip
    for i, (ds, want) in enumerate(cases):
        path = tmp_path / f"{i}.h5"
        write_dataset(path, ds)
        back = read_dataset(path)
        assert back.split_method == (want or ds.split_method)
        assert all(np.array_equal(back.splits[k], np.asarray(ds.splits[k])) for k in SPLIT_NAMES)
    assert read_dataset(tmp_path / "2.h5").split_seed == 4


@pytest.mark.parametrize(
    "splits, problem",
    [
        ({"train": [0, 1, 1], "val": [2], "test": [3]}, "repeats demonstrations [1]"),
        ({"train": [0.0, 1.0], "val": [2], "test": [3]}, "expected integer indices"),
        ({"train": [0, 1], "val": [2.7], "test": [3]}, "a float index would be truncated"),
        ({"train": [0, 1], "val": [True], "test": [3]}, "expected integer indices"),
        ({"train": [0, 1], "val": [1], "test": [3]}, "shares demonstrations [1]"),
        ({"train": [0, 1], "val": [2], "test": [12]}, "index 12 is out of range"),
        ({"train": [0, 1], "val": [2]}, "split 'test' is missing"),
        ({"train": [0], "val": [2], "test": [3], "extra": [4]}, "unknown split"),
        ({"train": [[0, 1]], "val": [2], "test": [3]}, "expected one index list"),
    ],
)
def test_split_defects_are_refused_on_write(tmp_path, ex_vivo_269, splits, problem):
    ds = DemonstrationSet(ex_vivo_269.demos[:12], splits)
    with pytest.raises(DatasetError) as info:
        write_dataset(tmp_path / "d.h5", ds)
    assert problem in str(info.value) and "d.h5" in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_split_sizes_and_methods():
    assert split_sizes(269, PAPER_SPLIT_FRACTIONS["ex-vivo"]) == (197, 36, 36)
    assert split_sizes(10, (0.5, 0.25, 0.25)) == (5, 3, 2)
    with pytest.raises(InputError, match="adding up to 1"):
        split_sizes(10, (0.5, 0.5, 0.5))
    with pytest.raises(InputError, match="sizes: expected three whole numbers"):
        make_splits(["left"] * 3, ["a"] * 3, (1.5, 1, 0.5), 0)
    classes = ["left", "middle", "right"] * 4
    assert split_method(classes, (6, 3, 3)) == METHOD_STRATIFIED
    assert split_method(classes[:-1], (5, 3, 3)) == METHOD_STRATIFIED  # as nearly as sizes allow
    assert "(left 6, middle 3, right 2)" in split_method(
        ["left"] * 6 + ["middle"] * 3 + ["right"] * 2, (5, 3, 3)
    )
    with pytest.raises(InputError, match="seed: expected a whole number >= 0"):
        make_splits(classes, ["a"] * 12, (6, 3, 3), -1)
    only_two = make_splits(["left", "right"] * 6, ["a"] * 12, (6, 3, 3), 0)
    assert sum(len(v) for v in only_two.values()) == 12


# -- dkmp split ---------------------------------------------------------------------------------


def _run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="dkmp")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(["split", *argv])
    return args.func(args)


@pytest.fixture()
def unsplit(tmp_path):
    """A user's 29 recordings (9/10/10), without a split."""
    path = tmp_path / "mine.h5"
    demos = toy_dataset("ex-vivo", 30, seed=6).demos[1:]
    write_dataset(path, DemonstrationSet(demos, metadata={"who": "me"}))
    return path


def test_train_without_a_split_points_to_dkmp_split(unsplit):
    ds = read_dataset(unsplit, images=False, point_clouds=False)
    with pytest.raises(DatasetError) as info:
        ds.subset("train")
    assert str(info.value) == (
        f"{unsplit}: the dataset stores no train/val/test split; make one with "
        f"'dkmp split {unsplit} --out SPLIT.h5' (or, in Python, "
        "DemonstrationSet.with_paper_split())"
    )


def test_dkmp_split_writes_the_paper_split_and_prints_it(unsplit, capsys):
    out = unsplit.with_name("split.h5")
    assert _run(str(unsplit), "--out", str(out)) == 0
    printed = capsys.readouterr().out
    assert "split 29 demonstrations" in printed and "proportionally" in printed
    table = {line.split()[0]: line.split()[1:] for line in printed.splitlines()[2:-1]}
    assert table["left"] == ["7", "1", "1"] and table["middle"] == ["8", "1", "1"]
    assert table["total"] == ["23", "3", "3"]
    assert {"liver-1", "liver-2"} <= set(table)
    assert printed.splitlines()[-1] == f"wrote {out}"
    ds = read_dataset(out)
    assert ds.split_seed == 0 and ds.metadata == {"who": "me"}
    assert read_dataset(unsplit).splits is None  # the input is untouched


def test_dkmp_split_sizes_fractions_seed(unsplit):
    out = unsplit.with_name("s.h5")
    _run(str(unsplit), "--sizes", "20", "5", "4", "--seed", "3", "--out", str(out))
    ds = read_dataset(out, images=False, point_clouds=False)
    assert [len(ds.splits[k]) for k in SPLIT_NAMES] == [20, 5, 4] and ds.split_seed == 3
    _run(str(unsplit), "--fractions", "0.8", "0.1", "0.1", "--out", str(out), "--force")
    ds = read_dataset(out, images=False, point_clouds=False)
    assert [len(ds.splits[k]) for k in SPLIT_NAMES] == [23, 3, 3]
    with pytest.raises(InputError, match="--sizes: expected three counts adding up to 29"):
        _run(str(unsplit), "--sizes", "1", "2", "3", "--out", str(out), "--force")
    with pytest.raises(SystemExit):
        _run(str(unsplit), "--sizes", "1", "2", "3", "--fractions", "1", "0", "0")


def test_dkmp_split_in_place_needs_force_and_is_atomic(unsplit, monkeypatch):
    before = unsplit.read_bytes()
    with pytest.raises(OutputExistsError, match="--force"):
        _run(str(unsplit))
    with pytest.raises(OutputExistsError, match="--force"):
        _run(str(unsplit), "--out", str(unsplit))
    other = unsplit.with_name("taken.h5")
    other.write_bytes(b"someone's file")
    with pytest.raises(OutputExistsError):
        _run(str(unsplit), "--out", str(other))
    assert other.read_bytes() == b"someone's file"

    # A write that fails half way leaves the input as it was.
    import dkmp.data.hdf5 as hdf5

    def full_disk(path, data):
        with open(path, "wb") as fh:
            fh.write(data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(hdf5, "_write_bytes", full_disk)
    with pytest.raises(OSError, match="No space left"):
        _run(str(unsplit), "--force")
    assert unsplit.read_bytes() == before
    assert sorted(p.name for p in unsplit.parent.iterdir()) == ["mine.h5", "taken.h5"]
    monkeypatch.undo()

    assert _run(str(unsplit), "--force") == 0
    assert read_dataset(unsplit).splits is not None
    with pytest.raises(DatasetError, match="no such dataset file"):
        _run(str(unsplit.with_name("absent.h5")))
