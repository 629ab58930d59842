"""The oracle reference: a regression on hidden scene parameters, checked on constructed data
whose endpoint is a known function of those parameters."""

import numpy as np
import pytest

from dkmp.data import CLASSES, Demonstration
from dkmp.experiments.baselines.oracle import ORACLE_PARAMETERS, OracleBaseline
from dkmp.experiments.methods import make_method


def scene(rng, stiff_name=None):
    """One demonstration whose endpoint displacement is a fixed function of the hidden
    parameters (next point, progress, material) and whose ``extra`` also holds the answer
    under keys the oracle must not read."""
    progress, next_s = rng.uniform(0, 1), rng.uniform(0, 1)
    cls = CLASSES[min(int(next_s * 3), 2)]
    stiff = rng.random() < 0.5 if stiff_name is None else stiff_name == "stiff"
    material = {"name": "stiff" if stiff else "soft", "young": 3e5 if stiff else 1e5}
    sign = {"left": 1.0, "middle": 0.0, "right": -1.0}[cls]
    disp = np.array(
        [
            sign * (0.02 + 0.03 * abs(next_s - 0.5)),
            0.03 + 0.02 * progress**2,
            0.04 - (0.015 if stiff else 0.0),
        ]
    )
    start = rng.normal(0.0, 0.01, 3)
    t = np.linspace(0.0, 2.0, 40)
    s = 3 * (t / 2) ** 2 - 2 * (t / 2) ** 3
    positions = start + s[:, None] * disp
    landmarks = np.stack([start + rng.normal(0, 0.02, 3) for _ in range(4)] + [start])
    return Demonstration(
        time=t,
        positions=positions,
        forces=np.zeros_like(positions),
        landmarks=landmarks,
        next_class=cls,
        scenario="phantom",
        specimen="phantom-1",
        image=np.zeros((8, 8, 3), np.uint8),
        point_cloud=np.zeros((0, 6), np.float32),
        extra={
            "progress": progress,
            "next_s": next_s,
            "material": material,
            "operator": {"name": "steady", "lateral": [0.4, 0.7]},
            # The answer, where a careless oracle could find it: it must not look here.
            "retraction": {"displacement": disp.tolist()},
            "target_force": float(disp[2] * 100),
            "lighting": {"key": float(rng.uniform())},
        },
    )


@pytest.fixture(scope="module")
def demos():
    rng = np.random.default_rng(11)
    return [scene(rng) for _ in range(170)]


def test_recovers_a_known_endpoint_function(demos):
    train, val, test = demos[:120], demos[120:150], demos[150:]
    oracle = OracleBaseline().fit(train, val)
    assert oracle.parameters_ == ("progress", "next_s", "material", "operator")
    assert not any("retraction" in n or "target_force" in n for n in oracle.feature_names_)
    assert "material.name=stiff" in oracle.feature_names_ and "next_class=left" in (
        oracle.feature_names_
    )
    end = oracle.predict_endpoints(test)
    true = np.stack([d.positions[-1] for d in test])
    err = np.linalg.norm(end - true, axis=1)
    spread = np.linalg.norm(true - true.mean(axis=0), axis=1).mean()
    assert spread > 0.02 and err.mean() < 0.002, (err.mean(), spread)
    traj = oracle.predict_trajectories(test, 50)
    assert traj.shape == (len(test), 50, 3)
    starts = np.stack([d.positions[0] for d in test])
    # Conditioned with the oracle's start and end spreads, which the means miss by
    # conditioning's own pull (physics, not rounding: ~1e-5 m and ~6e-4 m here).
    np.testing.assert_allclose(traj[:, 0], starts, atol=5e-4)  # conditioned on the grasp point
    np.testing.assert_allclose(traj[:, -1], end, atol=3e-3)  # ... and on the endpoint
    d = oracle.describe()
    assert d["kernel"] in ("linear", "rbf", "linear+rbf") and d["val_endpoint_mm"] < 2.0


def test_what_it_sees_matters(demos):
    """Told only the progress, the oracle cannot know the lateral pull: a much larger error."""
    train, val, test = demos[:120], demos[120:150], demos[150:]
    full = OracleBaseline().fit(train, val)
    blind = OracleBaseline(parameters=["progress"]).fit(train, val)
    true = np.stack([d.positions[-1] for d in test])

    def error(m):
        return np.linalg.norm(m.predict_endpoints(test) - true, axis=1).mean()

    # The class (always seen) gives the lateral sign, but not the material's ventral change.
    assert error(blind) > 2 * error(full) and error(blind) > 0.004


def test_same_data_same_model_and_the_registry(demos):
    a = make_method("oracle", 0).fit(demos[:60], demos[60:80])
    b = OracleBaseline().fit(demos[:60], demos[60:80])
    np.testing.assert_array_equal(
        a.predict_trajectories(demos[80:90]), b.predict_trajectories(demos[80:90])
    )
    assert a.name == "oracle" and "progress" in ORACLE_PARAMETERS


def test_unseen_category_is_all_zeros_not_an_error(demos):
    rng = np.random.default_rng(3)
    oracle = OracleBaseline().fit(demos[:60], demos[60:80])
    odd = scene(rng)
    odd.extra["material"]["name"] = "never seen"
    assert np.isfinite(oracle.predict_endpoints([odd])).all()


def test_bad_inputs_are_named(demos):
    rng = np.random.default_rng(5)
    missing = scene(rng)
    del missing.extra["next_s"]
    oracle = OracleBaseline().fit(demos[:60], demos[60:80])
    with pytest.raises(ValueError, match=r"demos\[1\]\.extra: the hidden parameter 'next_s'"):
        oracle.predict_endpoints([demos[0], missing])
    wrong = scene(rng)
    wrong.extra["progress"] = "early"
    with pytest.raises(ValueError, match="'progress' is a number in some"):
        OracleBaseline().fit([*demos[:20], wrong], demos[60:70])
    weird = scene(rng)
    weird.extra["progress"] = {1, 2}
    with pytest.raises(ValueError, match=r"train\[0\]: hidden parameter 'progress'.*type set"):
        OracleBaseline().fit([weird, *demos[:20]], demos[60:70])
    bare = scene(rng)
    bare.extra = {}
    with pytest.raises(ValueError, match="holds none of the hidden scene parameters"):
        OracleBaseline().fit([bare, *demos[:5]], demos[60:70])
    with pytest.raises(ValueError, match="parameters"):
        OracleBaseline(parameters="progress")
    with pytest.raises(ValueError, match="not fitted"):
        OracleBaseline().predict_endpoints(demos[:1])
    with pytest.raises(ValueError, match="at least 2"):
        OracleBaseline().fit(demos[:1], demos[1:2])
