"""Teleoperated recording: a scripted sequence of inputs drives the simulated Panda, records
demonstrations with their image and point cloud, appends them to a dataset file, and the file
splits and trains with the command line."""

from __future__ import annotations

import numpy as np
import pytest

import dkmp.sim  # noqa: F401

pytest.importorskip("mujoco")

from dkmp.cli.main import main  # noqa: E402
from dkmp.data import read_dataset  # noqa: E402
from dkmp.data.append import DatasetAppender  # noqa: E402
from dkmp.model.policy import DKMPPolicy  # noqa: E402

SCRIPT = """
# a left and a right next point on the phantom
point-left
start
up
up
cranial
cranial
right
right
wait 2.5
end
cut
regrasp
point-right
start
up
up
cranial
cranial
left
left
wait 2.5
end
cut
quit
"""


def test_scripted_teleoperation_records_demonstrations_that_train(phantom, tmp_path):
    data = tmp_path / "recorded.h5"
    # Earlier recordings in the file: the simulated phantom demonstrations.
    with DatasetAppender(data) as out:
        for demo in phantom.demos:
            out.append(demo)
    script = tmp_path / "session.txt"
    script.write_text(SCRIPT)
    args = ["teleop", "--scenario", "phantom", "--out", str(data), "--script", str(script)]
    assert main([*args, "--view", "text", "--seed", "3"]) == 0
    ds = read_dataset(data)
    assert len(ds) == len(phantom) + 2
    new = ds.demos[len(phantom) :]
    assert [d.next_class for d in new] == ["left", "right"]
    for d, sign in zip(new, (1.0, -1.0)):
        assert d.extra["teleoperated"] and d.extra["input"] == "script"
        assert d.image.shape == phantom.demos[0].image.shape
        assert len(d.point_cloud) > 1000 and d.segmentation is not None
        disp = d.positions[-1] - d.positions[0]
        assert sign * disp[0] > 0.01 and disp[1] > 0.01 and disp[2] > 0.01  # as steered
        assert np.linalg.norm(d.forces[-1]) > 0.5 * d.extra["force_limit"]
        assert np.all(np.diff(d.time) > 0) and d.time[0] == 0.0
        assert np.linalg.norm(d.positions[0] - d.landmarks_exact[4]) < 1e-3  # at the grasp
    # dkmp split, then dkmp train accept the recording.
    split = tmp_path / "split.h5"
    assert main(["split", str(data), "--out", str(split)]) == 0
    model = tmp_path / "model"
    assert (
        main(["train", "--data", str(split), "--out", str(model), "--epochs", "30", "--quiet"]) == 0
    )
    policy = DKMPPolicy.load(model)
    assert policy.predict(new[0].landmarks).mean.shape[1] == 3


def test_a_png_view_shows_the_camera(tmp_path):
    data = tmp_path / "rec.h5"
    script = tmp_path / "s.txt"
    script.write_text("point-middle\nstart\nup\ncranial\nwait 0.4\ndiscard\nquit\n")
    view = tmp_path / "view"
    args = ["teleop", "--scenario", "ex-vivo", "--out", str(data), "--script", str(script)]
    assert main([*args, "--view", "png", "--view-dir", str(view)]) == 0
    assert (view / "view.png").stat().st_size > 10_000
    assert len(read_dataset(data)) == 0  # discarded, nothing saved; the file is still valid


def test_pacing_drops_a_lag_instead_of_sprinting_to_catch_up(monkeypatch):
    """Real-time pacing sleeps while the scene is ahead of the wall clock; after a slow step
    that left it far behind it re-anchors, so the scene never runs faster than real time."""
    from types import SimpleNamespace

    import dkmp.assist.teleop as teleop

    wall = {"t": 0.0}
    slept = []
    monkeypatch.setattr(teleop.time, "perf_counter", lambda: wall["t"])
    monkeypatch.setattr(teleop.time, "sleep", lambda s: slept.append(s))
    session = object.__new__(teleop.TeleopSession)
    session.realtime, session._wall0, session._sim0 = True, None, 0.0
    session.surgery = SimpleNamespace(scene=SimpleNamespace(time=0.0))
    session._pace()  # anchors
    session.scene.time, wall["t"] = 0.02, 0.0
    session._pace()
    assert slept == [pytest.approx(0.02)]  # ahead: waits for the wall clock
    session.scene.time, wall["t"] = 0.04, 1.0  # a slow second: the scene is 0.96 s behind
    session._pace()
    assert len(slept) == 1  # no sleep, and the lag is dropped:
    session.scene.time = 0.06  # the next 20 ms of scene time wait for 20 ms of wall time
    session._pace()
    assert slept[1:] == [pytest.approx(0.02)]
    session.scene.time, wall["t"] = 0.08, 1.05  # behind by less than MAX_LAG: caught up
    session._pace()
    assert len(slept) == 2 and session._wall0 == 1.0
