import collections
import re

import h5py
import numpy as np
import pytest

from dkmp.data import (
    DemonstrationSet,
    make_splits,
    paper_split_sizes,
    read_dataset,
    write_dataset,
)
from dkmp.data.synthetic import toy_dataset
from dkmp.errors import DatasetError, DemonstrationIndexError, InputError, OutputExistsError


def test_roundtrip_is_exact(tmp_path):
    ds = toy_dataset("ex-vivo", 12, seed=0)
    path = tmp_path / "d.h5"
    write_dataset(path, ds)
    again = read_dataset(path)
    assert len(again) == 12 and again.split_seed == 0
    for a, b in zip(ds.demos, again.demos):
        for name in ("time", "positions", "forces", "landmarks", "image", "point_cloud"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.next_class, a.scenario, a.specimen, a.extra) == (
            b.next_class,
            b.scenario,
            b.specimen,
            b.extra,
        )
    for k in ("train", "val", "test"):
        np.testing.assert_array_equal(ds.splits[k], again.splits[k])
    light = read_dataset(path, images=False, point_clouds=False)
    assert light.demos[0].image.shape == (0, 0, 3) and light.demos[0].point_cloud.shape == (0, 6)


@pytest.mark.parametrize("isolate", [False, True])
def test_heavy_fields_of_chosen_demonstrations_only(tmp_path, monkeypatch, isolate):
    """``demos`` reads the images and clouds of those demonstrations only (the rest get the
    empty arrays, their light fields all read), counts only those against max_total_bytes, and
    names an index the file does not hold."""
    from dkmp.data import DataLimits

    ds = toy_dataset("ex-vivo", 12, seed=0)
    path = tmp_path / "d.h5"
    write_dataset(path, ds)
    one = read_dataset(path, demos=[7], isolate=isolate)
    assert len(one) == 12
    for i, (a, b) in enumerate(zip(ds.demos, one.demos)):
        np.testing.assert_array_equal(a.positions, b.positions)
        if i == 7:
            np.testing.assert_array_equal(a.point_cloud, b.point_cloud)
            np.testing.assert_array_equal(a.image, b.image)
        else:
            assert b.point_cloud.shape == (0, 6) and b.image.shape == (0, 0, 3)

    def declared(**kw) -> int:  # the bytes a read would load, from its refusal under 1 byte
        with pytest.raises(DatasetError, match="max_total_bytes") as info:
            read_dataset(path, limits=DataLimits(max_total_bytes=1), **kw)
        return int(re.search(r"declare (\d+) bytes", str(info.value)).group(1))

    every, two = declared(), declared(demos=[0, 11])
    assert two < every
    tight = DataLimits(max_total_bytes=(two + every) // 2)
    with pytest.raises(DatasetError, match="max_total_bytes"):
        read_dataset(path, limits=tight)
    assert read_dataset(path, demos=[0, 11], limits=tight).demos[11].point_cloud.size
    with pytest.raises(
        DemonstrationIndexError,
        match=r"holds 12 demonstrations \(indices 0..11\); asked for demonstration 12",
    ) as info:
        read_dataset(path, demos=[3, 12])
    assert (info.value.n_demos, info.value.index) == (12, 12)
    for bad in ([-1], [1.5], "3", 3):
        with pytest.raises(InputError, match="demos: expected"):
            read_dataset(path, demos=bad)


def test_no_overwrite_without_force_and_no_partial_file(tmp_path):
    ds = toy_dataset("phantom", 9, seed=0)
    path = tmp_path / "d.h5"
    write_dataset(path, ds)
    with pytest.raises(OutputExistsError, match="force=True"):
        write_dataset(path, ds)
    write_dataset(path, ds, force=True)
    bad = toy_dataset("phantom", 9, seed=1)
    bad.demos[5].forces = bad.demos[5].forces[:-1]
    with pytest.raises(DatasetError, match="demonstration 5: field 'forces'"):
        write_dataset(tmp_path / "bad.h5", bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda f: f["demos/000002/positions"].__setitem__((3, 1), np.nan),
            "demonstration 2: field 'positions': contains NaN",
        ),
        (
            lambda f: f["demos/000001"].attrs.__setitem__("next_class", "up"),
            "demonstration 1: field 'next_class': expected one of left, middle, right",
        ),
        (
            lambda f: f["demos/000004/time"].__setitem__(2, 0.0),
            "demonstration 4: field 'time': expected strictly increasing",
        ),
        (lambda f: f.attrs.__setitem__("format_version", 99), "format version 99"),
        (lambda f: f.attrs.__setitem__("format", "other"), "not a dkmp dataset"),
        (lambda f: f["demos"].__delitem__("000008"), "truncated or edited"),
        (lambda f: f["demos/000003"].__delitem__("image"), "demonstration 3: field 'image'"),
    ],
)
def test_reader_names_demo_and_field(tmp_path, edit, message):
    path = tmp_path / "d.h5"
    write_dataset(path, toy_dataset("phantom", 9, seed=0))
    with h5py.File(path, "r+") as f:
        edit(f)
    with pytest.raises(DatasetError, match=message):
        read_dataset(path)


def test_reader_rejects_garbage(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset"):
        read_dataset(tmp_path / "missing.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="not a readable HDF5"):
        read_dataset(tmp_path / "junk.h5")


@pytest.mark.parametrize(
    "scenario, n, sizes", [("phantom", 252, (198, 27, 27)), ("ex-vivo", 270, (198, 36, 36))]
)
def test_paper_splits(scenario, n, sizes):
    assert paper_split_sizes(n, scenario) == sizes
    specimens = ["p1"] if scenario == "phantom" else ["l1", "l2"]
    classes = [("left", "middle", "right")[i % 3] for i in range(n)]
    specs = [specimens[(i // 3) % len(specimens)] for i in range(n)]
    splits = make_splits(classes, specs, sizes, seed=7)
    assert tuple(len(splits[k]) for k in ("train", "val", "test")) == sizes
    all_idx = np.concatenate(list(splits.values()))
    assert sorted(all_idx.tolist()) == list(range(n))
    for k, size in zip(("train", "val", "test"), sizes):
        cls = collections.Counter(classes[i] for i in splits[k])
        assert set(cls.values()) == {size // 3}
        per = collections.Counter((classes[i], specs[i]) for i in splits[k])
        assert max(per.values()) - min(per.values()) <= 1
    again = make_splits(classes, specs, sizes, seed=7)
    other = make_splits(classes, specs, sizes, seed=8)
    assert all(np.array_equal(splits[k], again[k]) for k in splits)
    assert not np.array_equal(splits["test"], other["test"])


def test_split_sizes_not_divisible_by_three():
    classes = [("left", "middle", "right")[i % 3] for i in range(12)]
    splits = make_splits(classes, ["a"] * 12, (8, 2, 2), seed=0)
    assert [len(splits[k]) for k in ("train", "val", "test")] == [8, 2, 2]
    for k in ("train", "val", "test"):
        counts = collections.Counter(classes[i] for i in splits[k])
        assert max(counts.values()) - min(counts.get(c, 0) for c in set(classes)) <= 1


def test_split_of_unbalanced_classes_is_proportional():
    classes = ["left"] * 4 + ["middle"] * 3 + ["right"] * 2
    splits = make_splits(classes, ["a"] * 9, (3, 3, 3), 0)
    for k in ("train", "val", "test"):
        counts = collections.Counter(classes[i] for i in splits[k])
        assert counts["left"] in (1, 2) and counts["middle"] == 1 and counts["right"] in (0, 1)


def test_subset_errors():
    ds = DemonstrationSet(toy_dataset("phantom", 9, 0).demos)
    with pytest.raises(DatasetError, match="stores no train/val/test split.*dkmp split"):
        ds.subset("train")
