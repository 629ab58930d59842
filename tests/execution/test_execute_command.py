"""``dkmp execute``: one assisted retraction on the simulated scene, end to end."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from dkmp.cli.execute import EXIT_FAULT, EXIT_NOT_EXECUTED  # noqa: E402
from dkmp.cli.main import main  # noqa: E402
from dkmp.frames import RigidTransform  # noqa: E402
from dkmp.robot.control.outcome import FAULT_KINDS  # noqa: E402


def test_execute_writes_the_outcome_record_and_figures(sim_policy_dir, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["execute", "--model", str(sim_policy_dir), "--scenario", "phantom", "--seed", "5"]
    status = main([*argv, "--trigger", "auto", "--out", str(out), "--quiet"])
    line = capsys.readouterr().out.strip()
    record = json.loads((out / "outcome.json").read_text())
    # A normal stop (exit 0); a fault of the contact model (see README) would exit 4 and is
    # recorded the same way.
    assert status in (0, EXIT_FAULT), line
    if status == 0:
        assert record["stop_reason"] in ("force_limit", "extension_end")
    else:
        assert record["stop_reason"] == "fault" and record["fault"] in FAULT_KINDS
    assert record["moved"] and record["distance_m"] > 0.01
    assert line.startswith(record["stop_reason"])  # the one-line outcome
    for key in ("final_force_N", "force_limit_N", "distance_m", "duration_s"):
        assert np.isfinite(record[key])
    assert record["force_limit_N"] == 4.0
    assert record["final_force_N"] <= 1.05 * record["force_limit_N"]
    assert record["frame"] == "base" and record["prediction"]["frame"] == "scene"
    # The executed path in both frames, one transform apart: there and back, 3-term float64
    # products of coordinates under 2 m (~1e-15 m); 1e-9 leaves room.
    base_from_scene = RigidTransform.from_dict(record["base_from_scene"])
    np.testing.assert_allclose(
        base_from_scene.apply(np.array(record["positions_scene"])),
        np.array(record["positions"]),
        atol=1e-9,
    )
    # The executor started on the prediction, shifted to start at the tool.
    planned = np.array(record["prediction"]["trajectory_base"])
    np.testing.assert_array_equal(planned, np.array(record["trajectory"]))  # kept as given
    assert np.linalg.norm(planned[0] - np.array(record["positions"][0])) < 1e-6
    assert record["prediction"]["predict_ms"] > 0
    assert (out / "outcome.png").stat().st_size > 10_000
    assert (out / "frame.png").stat().st_size > 10_000
    # An existing output is kept without --force (refused before anything runs).
    assert main([*argv, "--trigger", "auto", "--out", str(out), "--quiet"]) == 1
    assert "--force" in capsys.readouterr().err


def test_nothing_moves_without_the_confirm(sim_policy_dir, tmp_path, monkeypatch, capsys):
    # The key trigger reads stdin; an input that ends without a press can never confirm.
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(b"")))
    monkeypatch.setattr("sys.stdin.fileno", lambda: _closed_pipe(), raising=False)
    out = tmp_path / "run"
    status = main(
        ["execute", "--model", str(sim_policy_dir), "--scenario", "phantom", "--seed", "5"]
        + ["--trigger", "key", "--confirm-timeout", "5", "--out", str(out), "--quiet"]
    )
    record = json.loads((out / "outcome.json").read_text())
    assert status == EXIT_NOT_EXECUTED
    assert record["stop_reason"] == "not_confirmed" and not record["moved"]
    assert record["distance_m"] == 0.0
    assert capsys.readouterr().out.startswith("not_confirmed")


def _closed_pipe() -> int:
    import os

    read, write = os.pipe()
    os.close(write)
    return read


def test_a_calibration_for_the_wrong_frames_is_refused(sim_policy_dir, tmp_path, capsys):
    wrong = RigidTransform(np.eye(3), np.zeros(3), parent="scene", child="base")
    path = tmp_path / "calibration.json"
    wrong.save(path)
    status = main(
        ["execute", "--model", str(sim_policy_dir), "--scenario", "phantom", "--trigger"]
        + ["auto", "--calibration", str(path), "--out", str(tmp_path / "run"), "--quiet"]
    )
    assert status == 1
    err = capsys.readouterr().err
    assert "calibration" in err and "'scene' to 'base'" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("sig, status", [("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_stop_signal_ends_execute_with_its_own_status(sig, status, sim_policy_dir, tmp_path):
    """A service manager's stop or a closed terminal while the confirm is awaited: one line,
    128 + the signal's number, no output (in-process, the same signal mid-motion holds the arm
    first: tests/execution/test_executor.py)."""
    import signal
    import urllib.error
    import urllib.request

    from tests.test_cli_process import dkmp

    out = tmp_path / "run"
    proc = dkmp(
        "execute", "--model", str(sim_policy_dir), "--scenario", "phantom", "--seed", "5",
        "--trigger", "http", "--out", str(out),
    )  # fmt: skip
    url = None
    for line in iter(proc.stderr.readline, ""):
        if line.startswith("confirm: POST "):
            url = line.split()[2]  # .../confirm?token=...
            break
    assert url, proc.communicate()
    # Without the token the endpoint refuses, and nothing is confirmed.
    with pytest.raises(urllib.error.HTTPError, match="403"):
        urllib.request.urlopen(urllib.request.Request(url.split("?")[0], method="POST"))
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    assert (proc.returncode, err) == (status, f"dkmp execute: terminated by {sig}\n")
    assert not out.exists()


def test_a_prediction_far_from_the_held_tool_is_refused(sim_policy_dir):
    """The prediction is shifted to start at the tool; a shift beyond ``max_shift`` (a grasp
    landmark clicked off the grasper, a calibration that is off) refuses instead."""
    from dkmp.assist.assisted import AssistedSurgery
    from dkmp.cli.args import load_model
    from dkmp.robot.control.trigger import AutoTrigger

    policy = load_model("--model", sim_policy_dir)
    with AssistedSurgery("phantom", 5, steps=1) as surgery:
        observation = surgery.observe()
        near = surgery.predict(policy, observation.exact)
        assert near.shift_m < 0.005  # the exact grasp landmark is at the grasper
        off = observation.exact.copy()
        off[4] += [0.03, 0.0, 0.0]
        far = surgery.predict(policy, off)
        assert far.shift_m > surgery.safety.max_shift
        outcome = surgery.execute(far, AutoTrigger(), allow_ood=True)
        assert outcome.stop_reason == "refused" and not outcome.moved
        assert f"starts {far.shift_m * 1e3:.1f} mm from the tool" in outcome.message
        assert far.to_dict()["shift_m"] == far.shift_m


def test_a_lab_file_sets_the_limit_the_simulated_panda_stops_at(sim_policy_dir, tmp_path, capsys):
    """A new lab's file (no force limit: 1 N) over the simulated scene: the retraction that
    reaches 4 N without it stops at 1 N; a real arm in the file, or another scenario, is
    refused before anything runs."""
    lab = tmp_path / "lab.toml"
    lab.write_text('scenario = "phantom"\n[robot]\nkind = "sim"\n')
    out = tmp_path / "run"
    argv = ["execute", "--model", str(sim_policy_dir), "--scenario", "phantom", "--seed", "5"]
    status = main([*argv, "--trigger", "auto", "--setup", str(lab), "--out", str(out), "--quiet"])
    record = json.loads((out / "outcome.json").read_text())
    assert status == 0 and record["stop_reason"] == "force_limit", record["message"]
    assert record["force_limit_N"] == 1.0 and 1.0 <= record["final_force_N"] <= 1.05
    assert record["setup"] == str(lab)
    # A whole real lab file, valid as such: refused by execute, which drives the simulated arm.
    RigidTransform(np.eye(3), np.zeros(3), parent="base", child="camera").save(tmp_path / "c.json")
    real = tmp_path / "real.toml"
    real.write_text(
        'scenario = "phantom"\ncalibration = "c.json"\n'
        '[robot]\nkind = "franka"\nhost = "172.16.0.2"\n[camera]\nkind = "zed"\n'
        '[ft]\nkind = "robot"\n[safety]\nworkspace_min = [0.3, -0.2, 0.0]\n'
        "workspace_max = [0.7, 0.2, 0.4]\nmax_travel = 0.1\n"
    )
    run = [*argv, "--trigger", "auto", "--setup", str(real), "--out", str(tmp_path / "r")]
    assert main(run) == 1
    err = capsys.readouterr().err
    assert "robot.kind = 'franka': dkmp execute drives the simulated Panda" in err
    assert "\n" not in err.strip()
    other = tmp_path / "ex.toml"
    other.write_text('scenario = "ex-vivo"\n')
    assert (
        main([*argv, "--trigger", "auto", "--setup", str(other), "--out", str(tmp_path / "o")]) == 1
    )
    assert "its scenario is 'ex-vivo', --scenario is 'phantom'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists() and not (tmp_path / "o").exists()
