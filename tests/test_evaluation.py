import numpy as np
import pytest

from dkmp.data.synthetic import toy_dataset
from dkmp.errors import InputError, OutputExistsError
from dkmp.experiments.plots import TableRow, csv_table, markdown_table, plot_top_view
from dkmp.model.metrics import (
    DirectionRule,
    Metrics,
    endpoint_errors,
    evaluate_trajectories,
    trajectory_errors,
)


def test_eq3_eq4_numbers():
    pred = np.array([[0.0, 0, 0], [0.003, 0.004, 0]])
    true = np.zeros((2, 3))
    # Norms of 3-vectors: a few roundings (~1e-18 m); the default rtol=1e-7 is far above, and
    # the zero is exact.
    np.testing.assert_allclose(endpoint_errors(pred, true), [0.0, 0.005])
    p = np.zeros((1, 4, 3))
    t = np.zeros((1, 4, 3))
    t[0, :, 2] = [0.0, 0.001, 0.002, 0.003]
    np.testing.assert_allclose(trajectory_errors(p, t), [[0.0, 0.001, 0.002, 0.003]])
    with pytest.raises(InputError, match="same shape"):
        endpoint_errors(np.zeros((2, 3)), np.zeros((3, 3)))


def test_direction_rule():
    rule = DirectionRule()
    grasp = np.zeros((6, 3))
    end = np.array(
        [
            [0.03, 0.02, 0.02],  # left next point, pulled right: ok
            [-0.03, 0.02, 0.02],  # left next point, pulled left: wrong
            [0.0, 0.02, 0.02],  # middle, straight: ok
            [0.02, 0.02, 0.02],  # middle, pulled right: wrong
            [-0.03, 0.02, 0.02],  # right, pulled left: ok
            [-0.03, -0.02, 0.02],  # right, but caudal: wrong
        ]
    )
    ok = rule.rate(grasp, end, ["left", "left", "middle", "middle", "right", "right"])
    np.testing.assert_array_equal(ok, [True, False, True, False, True, False])
    with pytest.raises(InputError, match="next_classes"):
        rule.rate(grasp, end, ["up"] * 6)


def test_evaluate_perfect_prediction_and_tables(tmp_path):
    ds = toy_dataset("phantom", 9, seed=0)
    from dkmp.model.metrics import demonstrated_trajectories

    pred = demonstrated_trajectories(ds.demos, 50)
    m = evaluate_trajectories(pred, ds.demos)
    assert m.endpoint_mm == 0 and m.trajectory_mm == 0 and m.success_rate == m.demo_success_rate
    # 2 mm added and the distances taken: roundings of the positions (~1e-17 m) in each,
    # far within the default rel=1e-6.
    shifted = evaluate_trajectories(pred + np.array([0.0, 0.0, 0.002]), ds.demos)
    assert shifted.endpoint_mm == pytest.approx(2.0) and shifted.trajectory_mm == pytest.approx(2.0)
    rows = [TableRow("phantom", "phantom", "DKMP", Metrics(27, 17.7, 11.8, 12.0, 6.3, 1.0, 1.0))]
    md = markdown_table(rows)
    assert "17.7 ± 11.8 / 12.0 ± 6.3" in md and "100 % (27)" in md
    assert csv_table(rows).splitlines()[1].startswith("phantom,phantom,DKMP,27,17.7000")
    plot_top_view(ds.demos, pred, tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_attribution_writes_a_png_and_names_a_bad_input(tmp_path):
    from dkmp.experiments.plots import plot_attribution
    from dkmp.landmarks import FEATURE_NAMES

    contributions = np.arange(21, dtype=float).reshape(7, 3) * 1e-3
    plot_attribution(contributions, tmp_path / "a.png", "a sentence")
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
    as_dict = {name: contributions[k].tolist() for k, name in enumerate(FEATURE_NAMES)}
    plot_attribution(as_dict, tmp_path / "b.png")
    assert (tmp_path / "b.png").stat().st_size > 1000
    with pytest.raises(OutputExistsError):
        plot_attribution(contributions, tmp_path / "a.png")
    with pytest.raises(InputError, match="per_feature: expected 7 x 3"):
        plot_attribution(np.zeros((7, 2)), tmp_path / "c.png")
    bad = contributions.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InputError, match="finite"):
        plot_attribution(bad, tmp_path / "c.png")
    assert not (tmp_path / "c.png").exists()
