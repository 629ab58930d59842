"""Plausibility limits on write, array-like fields, and the data the project generates itself."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dkmp.data import (
    DEFAULT_DATA_LIMITS,
    DataLimits,
    Demonstration,
    DemonstrationSet,
    read_dataset,
    write_dataset,
)
from dkmp.data.record import check_outliers, validated_arrays
from dkmp.data.synthetic import toy_dataset
from dkmp.errors import DatasetError, InputError
from dkmp.landmarks import LandmarkLimits


@pytest.fixture()
def demos():
    return copy.deepcopy(toy_dataset("ex-vivo", 12, seed=1).demos)


@pytest.mark.parametrize("scenario", ["phantom", "ex-vivo"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_toy_data_is_plausible(scenario, seed):
    ds = toy_dataset(scenario, 270 if scenario == "ex-vivo" else 252, seed)
    arrays = [validated_arrays(d, f"demo {i}") for i, d in enumerate(ds.demos)]
    d = np.array([a["positions"][-1] - a["positions"][0] for a in arrays])
    check_outliers(d, str, DEFAULT_DATA_LIMITS)


@pytest.mark.parametrize(
    "change, field, limit",
    [
        (lambda d: d.positions.__setitem__((20, 0), -2e305), "positions", "max_displacement"),
        (lambda d: setattr(d, "positions", d.positions * 1000), "positions", "start_to_grasp"),
        (lambda d: setattr(d, "forces", d.forces * 1000), "forces", "max_force"),
        (lambda d: setattr(d, "time", d.time + 1.7e9), "time", "max_time"),
        (lambda d: setattr(d, "time", d.time - 1.0), "time", "seconds >= 0"),
        (lambda d: setattr(d, "landmarks", d.landmarks * 1000), "landmarks", "max_position"),
        (lambda d: d.positions.__setitem__((-1, 2), 4.0), "positions", "max_displacement"),
    ],
)
def test_write_refuses_absurd_values_naming_demo_field_and_limit(
    tmp_path, demos, change, field, limit
):
    change(demos[4])
    with pytest.raises(DatasetError) as info:
        write_dataset(tmp_path / "d.h5", DemonstrationSet(demos))
    message = str(info.value)
    assert f"d.h5: demonstration 4: field '{field}'" in message and limit in message
    assert "\n" not in message
    assert list(tmp_path.iterdir()) == []


def test_set_outlier_on_write_names_the_demo(tmp_path, demos):
    demos[10].positions = demos[10].positions + np.linspace(0, 0.15, len(demos[10].time))[
        :, None
    ] * np.array([0.0, 1.0, 0.0])
    with pytest.raises(DatasetError, match=r"demonstration 10: field 'positions'.*outlier_z"):
        write_dataset(tmp_path / "d.h5", DemonstrationSet(demos))
    # A lab whose retractions do vary this much says so.
    lenient = DataLimits(outlier_z=None)
    write_dataset(tmp_path / "d.h5", DemonstrationSet(demos), limits=lenient)
    with pytest.raises(DatasetError, match="outlier"):
        read_dataset(tmp_path / "d.h5")
    assert len(read_dataset(tmp_path / "d.h5", limits=lenient)) == 12


def test_limits_can_be_changed_and_are_checked(tmp_path, demos):
    demos[0].time = demos[0].time + 700.0
    ds = DemonstrationSet(demos)
    with pytest.raises(DatasetError, match="limit max_time"):
        write_dataset(tmp_path / "d.h5", ds)
    write_dataset(tmp_path / "d.h5", ds, limits=DataLimits(max_time=1800.0))
    assert (
        read_dataset(tmp_path / "d.h5", limits=DataLimits(max_time=1800.0)).demos[0].time[0] == 700
    )
    with pytest.raises(InputError, match="DataLimits.max_force"):
        DataLimits(max_force=-1.0)
    with pytest.raises(InputError, match="DataLimits.max_samples"):
        DataLimits(max_samples=2.5)
    with pytest.raises(InputError, match="DataLimits.landmarks"):
        DataLimits(landmarks=0.3)
    assert DataLimits(landmarks=LandmarkLimits(max_extent=0.5)).landmarks.max_extent == 0.5


def test_array_like_fields_are_converted_without_touching_the_callers_objects(tmp_path):
    ref = toy_dataset("phantom", 9, seed=0).demos[0]
    given = {
        "time": ref.time.tolist(),
        "positions": [tuple(p) for p in ref.positions.tolist()],
        "forces": ref.forces.tolist(),
        "landmarks": ref.landmarks.tolist(),
        "image": ref.image.tolist(),
        "point_cloud": ref.point_cloud.tolist(),
        "segmentation": np.zeros(ref.image.shape[:2], dtype=int).tolist(),
    }
    before = copy.deepcopy(given)
    demo = Demonstration(
        **given, next_class="left", scenario="phantom", specimen="p1", extra={"k": 1}
    )
    assert given == before  # the caller's lists are unchanged
    for name, dtype in [
        ("time", np.float64),
        ("positions", np.float64),
        ("landmarks", np.float64),
        ("image", np.uint8),
        ("point_cloud", np.float32),
        ("segmentation", np.int32),
    ]:
        assert isinstance(getattr(demo, name), np.ndarray)
        assert getattr(demo, name).dtype == dtype
    np.testing.assert_array_equal(demo.landmarks, ref.landmarks)
    demo.validate()
    # Numpy arrays are used as they are (no copy, never changed).
    same = Demonstration(
        ref.time, ref.positions, ref.forces, ref.landmarks, "left", "phantom", "p1",
        ref.image, ref.point_cloud,
    )  # fmt: skip
    assert same.positions is ref.positions


@pytest.mark.parametrize(
    "field, value, problem",
    [
        ("landmarks", [[0.0, 0.0, "x"]] * 5, "got a list of <U"),
        ("landmarks", [[0.0, 0.0], [1.0]], "not a regular array of numbers"),
        ("landmarks", "start left right", "got text"),
        ("landmarks", {"start": [0, 0, 0]}, "got dict"),
        ("time", [True, False], "got a list of bool"),
        ("image", [[[0.5, 0.5, 0.5]]], "expected a uint8 array"),
        ("image", [[[0, 300, 0]]], "expected a uint8 array"),
        ("positions", None, "got NoneType"),
    ],
)
def test_fields_that_are_not_numbers_are_refused(field, value, problem):
    demo = copy.deepcopy(toy_dataset("phantom", 9, seed=0).demos[3])
    setattr(demo, field, value)
    with pytest.raises(DatasetError) as info:
        demo.validate("demonstration 3")
    assert f"demonstration 3: field '{field}'" in str(info.value)
    assert problem in str(info.value)
    # And the same when given to the constructor.
    kwargs = {k: getattr(demo, k) for k in ("time", "positions", "forces", "landmarks")}
    made = Demonstration(
        **kwargs, next_class="left", scenario="phantom", specimen="p", image=demo.image,
        point_cloud=demo.point_cloud,
    )  # fmt: skip
    with pytest.raises(DatasetError, match=f"field '{field}'"):
        made.validate()


# Simulated data: tests/sim/test_sim.py writes and reads generated sets (ex vivo 12, phantom 9),
# which puts them through every check above; not repeated here (a simulation costs seconds).
