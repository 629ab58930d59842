"""The rating of an assisted retraction, part by part, on constructed cases; the trial's
Wilson interval, seeds, surgeon choices and command-line models."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from dkmp.assist.rating import (
    DEMONSTRATOR_TENSION_N,
    PARTS,
    RatingRule,
)
from dkmp.assist.trial import (
    Surgeon,
    SurgeonConfig,
    surgery_seed,
    wilson_interval,
)
from dkmp.cli.trial import parse_models
from dkmp.errors import InputError
from dkmp.model.metrics import DirectionRule
from dkmp.robot.control.executor import Executor
from dkmp.robot.control.trigger import AutoTrigger
from dkmp.robot.watched import WatchedRobot
from dkmp.scenario import safety_config

from .fake_robot import FakeTissueRobot

RULE = RatingRule()
#: A retraction every part of the rule accepts, for a next point on the left (phantom).
GOOD = {
    "scenario": "phantom",
    "next_class": "left",
    "displacement": np.array([0.02, 0.03, 0.02]),
    "tension": 0.3,
    "force_limit": 4.0,
    "peak_force": 4.0,
    "penetration": 0.0002,
    "stop_reason": "force_limit",
}


def rate(**changes):
    return RULE.rate(**{**GOOD, **changes})


def test_good_retraction_passes_every_part():
    r = rate()
    assert r.success and r.failed_parts() == []
    assert list(r.parts) == list(PARTS)
    d = r.to_dict()
    assert d["success"] and set(d["parts"]) == set(PARTS)
    assert all({"ok", "value", "threshold"} <= set(p) for p in d["parts"].values())


@pytest.mark.parametrize(
    ("changes", "part"),
    [
        ({"displacement": np.array([0.02, 0.004, 0.02])}, "cranial"),
        ({"displacement": np.array([0.02, -0.01, 0.02])}, "cranial"),
        ({"displacement": np.array([0.02, 0.03, 0.004])}, "ventral"),
        ({"displacement": np.array([0.005, 0.03, 0.02])}, "lateral"),  # left: not far enough
        ({"displacement": np.array([-0.02, 0.03, 0.02])}, "lateral"),  # left: the wrong way
        ({"next_class": "right"}, "lateral"),  # +x for a right point
        ({"next_class": "middle"}, "lateral"),  # 20 mm aside for a middle point
        ({"tension": 0.1}, "tension"),  # below half the phantom demonstrators' 0.31 N
        ({"peak_force": 4.3}, "force_limit"),  # more than 5 % over the limit
        ({"penetration": 0.0015}, "penetration"),
        ({"stop_reason": "fault"}, "completed"),
        ({"stop_reason": "refused"}, "completed"),
        ({"stop_reason": "operator_stop"}, "completed"),
    ],
)
def test_each_part_fails_alone(changes, part):
    r = rate(**changes)
    assert not r.success
    assert r.failed_parts() == [part]
    assert r.parts[part].ok is False


@pytest.mark.parametrize(
    ("next_class", "dx"),
    [("left", 0.011), ("right", -0.011), ("middle", 0.009), ("middle", -0.009)],
)
def test_lateral_as_the_class_asks(next_class, dx):
    assert rate(next_class=next_class, displacement=np.array([dx, 0.03, 0.02])).success


def test_thresholds_at_their_edges():
    assert rate(peak_force=4.2).parts["force_limit"].ok  # exactly limit + 5 %
    assert rate(penetration=0.001).parts["penetration"].ok
    assert rate(stop_reason="extension_end").parts["completed"].ok
    edge = RULE.min_tension("phantom")
    assert edge == pytest.approx(0.5 * DEMONSTRATOR_TENSION_N["phantom"])
    assert rate(tension=edge).parts["tension"].ok
    assert not rate(tension=edge * 0.99).parts["tension"].ok
    # Ex vivo tissue carries less at the next point: its own reference.
    assert RULE.min_tension("ex-vivo") < RULE.min_tension("phantom")
    assert rate(scenario="ex-vivo", tension=0.05, force_limit=2.5, peak_force=2.5).success


def test_direction_parts_agree_with_the_direction_rule():
    rng = np.random.default_rng(0)
    rule = DirectionRule()
    for _ in range(300):
        d = rng.uniform(-0.03, 0.03, 3)
        cls = str(rng.choice(["left", "middle", "right"]))
        r = rate(displacement=d, next_class=cls)
        expected = rule.rate(np.zeros((1, 3)), d[None], [cls])[0]
        assert r.direction_ok == bool(expected)


def test_bad_inputs_are_named():
    with pytest.raises(InputError, match="displacement"):
        rate(displacement=np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(InputError, match="next_class"):
        rate(next_class="up")
    with pytest.raises(InputError, match="tension"):
        rate(tension=-1.0)
    with pytest.raises(InputError, match="scenario"):
        rate(scenario="pig")
    with pytest.raises(InputError, match="max_penetration"):
        RatingRule(max_penetration=-1.0)


def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest

    for k, n in [(32, 35), (48, 52), (0, 5), (5, 5), (3, 7)]:
        ci = binomtest(k, n).proportion_ci(method="wilson")
        # Two evaluations of one closed form (~1e-16 apart); abs=1e-6 leaves room.
        assert wilson_interval(k, n) == pytest.approx((ci.low, ci.high), abs=1e-6)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(InputError):
        wilson_interval(6, 5)


def test_surgery_seeds_differ_and_repeat():
    seeds = {surgery_seed(0, s, k) for s in ("phantom", "ex-vivo") for k in range(5)}
    assert len(seeds) == 10
    assert surgery_seed(3, "phantom", 2) == surgery_seed(3, "phantom", 2)
    assert all(0 <= s < 2**32 for s in seeds)


class _Line:
    """A scene stand-in: a straight line of 7 columns, some dissected to the end."""

    def __init__(self, boundary, tension):
        from dkmp.sim.dissection import Attachment

        self.attachment = Attachment(17, 7, np.array(boundary), 14)
        self._tension = np.asarray(tension, float)

    def dissection_line(self):
        return np.stack([np.linspace(-0.02, 0.02, 7), np.zeros(7), np.zeros(7)], axis=1)

    def attachment_forces(self):
        out = np.zeros((17 * 7, 3))
        out[self.attachment.line_vertices(), 2] = self._tension
        return out


def test_surgeon_chooses_where_attachment_is_left_and_cuts_while_taut():
    scene = _Line([14, 14, 9, 8, 14, 10, 14], [0, 0, 0.3, 0.3, 0, 0.3, 0.05])
    surgeon = Surgeon(SurgeonConfig(), np.random.default_rng(1))
    chosen = [surgeon.choose_next(scene) for _ in range(400)]
    columns = np.rint(np.array(chosen) * 6).astype(int)
    assert set(columns) <= {2, 3, 5}  # never a column dissected to the end
    counts = np.bincount(columns, minlength=7)
    assert counts[3] > counts[5]  # the column lagging most is chosen most
    assert 0.0 <= min(chosen) and max(chosen) <= 1.0
    # From the point at column 3: column 2 is taut, then column 1 is done; column 4 is done.
    taut = lambda s: float(np.interp(s, np.linspace(0, 1, 7), scene._tension)) >= 0.2  # noqa: E731
    assert surgeon.further_cuts(scene, 0.5, taut) == [pytest.approx(2 / 6)]
    done = _Line([14] * 7, [0] * 7)
    with pytest.raises(InputError, match="nothing is left"):
        surgeon.choose_next(done)


def test_watched_robot_calls_the_monitor_every_control_period():
    robot = FakeTissueRobot()
    calls = []
    watched = WatchedRobot(robot, lambda: calls.append(robot.time()))
    traj = robot.start + np.outer(np.linspace(0, 1, 20), [0.0, 0.01, 0.005])
    out = Executor(watched, safety_config("phantom"), AutoTrigger()).execute(traj)
    assert out.ok
    assert len(calls) == robot.steps > 10


def test_models_from_the_command_line():
    both = ("phantom", "ex-vivo")
    assert parse_models(None, both) == {"phantom": None, "ex-vivo": None}
    assert parse_models(["m"], both) == {"phantom": Path("m"), "ex-vivo": Path("m")}
    assert parse_models(["ex-vivo=e"], both)["phantom"] is None
    assert str(parse_models(["ex-vivo=e"], both)["ex-vivo"]) == "e"
    with pytest.raises(InputError, match="twice"):
        parse_models(["phantom=a", "phantom=b"], both)
    with pytest.raises(InputError, match="does not run"):
        parse_models(["ex-vivo=e"], ("phantom",))
    with pytest.raises(InputError, match="bare"):
        parse_models(["a", "b"], both)
    with pytest.raises(InputError, match="not both"):
        parse_models(["a", "phantom=b"], both)


def test_command_line_errors_are_one_line(tmp_path, capsys):
    from dkmp.cli.main import main

    assert main(["trial", "--model", str(tmp_path / "none"), "--out", str(tmp_path / "t")]) == 1
    assert "--model" in capsys.readouterr().err
    (tmp_path / "m").mkdir()
    assert main(["trial", "--model", str(tmp_path / "m"), "--out", str(tmp_path / "t")]) == 1
    assert "model.json" in capsys.readouterr().err
    assert main(["teleop", "--out", str(tmp_path / "r.h5")]) == 1
    assert "--scenario: required" in capsys.readouterr().err
    script = tmp_path / "s.txt"
    script.write_text("start\nfly\n")
    args = ["teleop", "--scenario", "phantom", "--out", str(tmp_path / "r.h5")]
    assert main([*args, "--script", str(script)]) == 1
    assert "line 2: unknown action 'fly'" in capsys.readouterr().err
    assert not (tmp_path / "r.h5").exists()
    assert main(["teleop", "--keys"]) == 0
    assert "Enter: end" in capsys.readouterr().out


def test_trial_command_default_matches_the_surgeon_config():
    from dkmp.cli.trial import DEFAULT_MAX_RETRACTIONS

    assert DEFAULT_MAX_RETRACTIONS == SurgeonConfig().max_retractions


def test_trial_and_teleop_choose_the_headless_gl_backend_as_dkmp_sim_does(monkeypatch):
    # Parsing `dkmp trial` does not import dkmp.sim, whose import chooses the backend: the
    # commands choose it themselves, with OSMesa where EGL is missing.
    import dkmp.sim._mujoco as gl
    from dkmp.cli.trial import _choose_gl_backend

    monkeypatch.setattr(gl, "_backend_library_present", lambda backend: backend == "osmesa")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    _choose_gl_backend()
    assert os.environ["MUJOCO_GL"] == "osmesa"
    monkeypatch.setenv("MUJOCO_GL", "glfw")  # the user's choice stays
    _choose_gl_backend()
    assert os.environ["MUJOCO_GL"] == "glfw"
