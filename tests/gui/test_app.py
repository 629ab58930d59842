"""The surgeon's screen on the server side, clicked by fake events: bad input never crashes it
(clicks before the cloud, a broken model, watchers, malformed events), a recorded scene is
picked and predicted but never executed, the log is written, and ``dkmp gui``'s options."""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace

import float_bounds as fb
import numpy as np
import pytest

from dkmp.errors import InputError, ModelFileError
from dkmp.gui.app import Phase, check_host
from dkmp.gui.browser import wait_for
from dkmp.gui.log import read_log
from dkmp.gui.picking import ViewCamera, quaternion_matrix
from dkmp.gui.sources import RecordedSource
from dkmp.landmarks import GRASP, LANDMARK_NAMES


class _Camera:
    """What viser reports of a tab's camera: a view from above the recorded scene."""

    def __init__(self, position, target, width=1280, height=800, fov=0.87):
        z = np.asarray(target, float) - np.asarray(position, float)
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.stack([x, y, z], axis=1)
        w = math.sqrt(max(1.0 + np.trace(r), 1e-12)) / 2.0
        self.wxyz = np.array(
            [
                w,
                (r[2, 1] - r[1, 2]) / (4 * w),
                (r[0, 2] - r[2, 0]) / (4 * w),
                (r[1, 0] - r[0, 1]) / (4 * w),
            ]
        )
        assert np.allclose(quaternion_matrix(self.wxyz), r)
        self.position = np.asarray(position, float)
        self.fov, self.image_width, self.image_height = fov, width, height


class _Client:
    def __init__(self, camera) -> None:
        self.camera = camera
        self.notes: list[str] = []

    def add_notification(self, title, body, **kw) -> None:
        self.notes.append(f"{title}: {body}")


def _click_at(app, client_id, client, point):
    """A fake click event whose ray passes through scene point (3,)."""
    cam = ViewCamera.of_client(client.camera)
    origin, direction = cam.ray(cam.project(np.asarray(point, float))[0])
    app._on_scene_click(
        SimpleNamespace(
            client_id=client_id, client=client, ray_origin=origin, ray_direction=direction
        )
    )


@pytest.fixture()
def recorded(gui_scene_file):
    return RecordedSource(gui_scene_file, demo=2)


def _viewer(app):
    position, target = app.view_pose
    return _Client(_Camera(position, target))


def _pick_all_five(app, recorded, client_id=0):
    """Tab ``client_id`` takes control and clicks the recorded scene's five landmarks; returns
    its client."""
    app.controller = client_id
    client = _viewer(app)
    for k in range(5):
        _click_at(app, client_id, client, recorded.demo.landmarks[k])
    return client


def test_a_recorded_scene_is_picked_and_predicted_but_never_executed(
    make_app, recorded, gui_policy, gui_data
):
    app = make_app(recorded, lambda: gui_policy)
    assert app.wait_ready(60)
    app.controller = 7
    client = _viewer(app)
    demo = gui_data.demos[2]
    for k, name in enumerate(LANDMARK_NAMES):
        _click_at(app, 7, client, demo.landmarks[k])
        assert app.landmarks.get(name) is not None, app.message
    plan = wait_for(lambda: app.phase is Phase.PLANNED and app.plan, 30, "the plan")
    # The mean as the browser gets it: float32 (within u₃₂ of each coordinate) of the app's
    # prediction of these landmarks, the same call as here (two float32 evaluations of the
    # network are at most their bounds apart, tests/float_bounds.py).
    points = app.landmarks.as_array()
    pred = gui_policy.predict(points)
    _, end_error = fb.endpoint_bound(gui_policy, points[None])
    u = np.r_[pred.endpoint - pred.origin, points[GRASP], 1.0][None]
    tol = fb.affine_mean_error(gui_policy, 2 * end_error, u).reshape(-1, 3)
    tol += fb.U32 * np.abs(pred.mean) * (1 + fb.U32)
    fb.assert_within(app.drawer.trajectory_points(), pred.mean, tol, "the drawn mean")
    np.testing.assert_array_equal(app.drawer.drawn["demonstrated"], demo.positions)  # a copy
    assert plan.robot_path is None and app.trigger is None and app.h_confirm.disabled
    assert "no robot" in app.h_robot.content
    # Clicking on the recorded landmarks' pixels (cloud points) lands on them, or on the
    # visible surface a few mm in front where this view hides them.
    errors = np.linalg.norm(app.landmarks.as_array() - demo.landmarks, axis=1)
    assert np.median(errors) == 0.0 and errors.max() < 0.006, errors
    entry = wait_for(lambda: read_log(app.log.path)["retractions"], 10, "the logged plan")[-1]
    assert entry["outcome"] is None and entry["prediction"]["predict_ms"] > 0
    assert set(entry["landmarks"]) == set(LANDMARK_NAMES)


def test_a_model_that_fails_to_load_is_shown_and_picking_still_works(make_app, recorded):
    def broken():
        raise ModelFileError("--model /nowhere: cannot read it (No such file or directory)")

    app = make_app(recorded, broken)
    assert not app.wait_ready(60)  # the scene loaded, the model did not
    assert app.phase is Phase.PICKING
    assert "could not be loaded" in app.h_title.content and "/nowhere" in app.h_title.content
    _pick_all_five(app, recorded, client_id=1)
    assert app.landmarks.complete and app.plan is None
    assert "No prediction" in app.h_prediction.content
    assert read_log(app.log.path)["model"]["error"].startswith("--model /nowhere")


def test_clicks_before_the_cloud_and_from_watchers_are_refused(make_app, gui_scene_file):
    gate = threading.Event()

    class Slow(RecordedSource):
        def observe(self):
            gate.wait(30)
            return super().observe()

    app = make_app(Slow(gui_scene_file, 0), lambda: None)
    app.controller = 0
    client = _Client(_Camera([0, -0.2, 0.3], [0, 0, 0]))
    _click_at(app, 0, client, [0.0, 0.0, 0.0])
    assert "still loading" in app.message and app.landmarks.clicks == 0
    gate.set()
    wait_for(lambda: app.phase is Phase.PICKING, 60, "the scene")
    watcher = _Client(client.camera)
    _click_at(app, 5, watcher, app.cloud[0, :3])
    assert app.landmarks.clicks == 0 and "watching" in watcher.notes[-1]


def test_malformed_events_and_empty_space_never_raise(make_app, recorded, gui_policy):
    app = make_app(recorded, lambda: gui_policy)
    assert app.wait_ready(60)
    app.controller = 0
    broken = _Client(_Camera([0, -0.2, 0.3], [0, 0, 0]))
    broken.camera.image_height = 0  # a tab that has not reported its canvas yet
    app._on_scene_click(
        SimpleNamespace(client_id=0, client=broken, ray_origin=(0, 0, 1), ray_direction=(0, 0, -1))
    )
    assert "width, height" in app.message  # shown, not raised
    client = _viewer(app)
    app._on_scene_click(
        SimpleNamespace(
            client_id=0, client=client, ray_origin=(5.0, 5.0, 5.0), ray_direction=(1.0, 0.0, 0.0)
        )
    )
    assert "Nothing under the cursor" in app.message
    app._on_scene_click(
        SimpleNamespace(client_id=0, client=client, ray_origin=(0, 0, 1), ray_direction="up")
    )
    assert "direction" in app.message and app.landmarks.clicks == 0
    assert any("_on_scene_click" in e for e in app._errors)


def test_landmarks_that_fail_validation_are_shown_with_the_message(make_app, recorded, gui_policy):
    app = make_app(recorded, lambda: gui_policy)
    assert app.wait_ready(60)
    app.controller = 0
    client = _viewer(app)
    marks = recorded.demo.landmarks
    for k in (0, 1, 1, 3, 4):  # "right" clicked on the left end
        _click_at(app, 0, client, marks[k])
    message = wait_for(lambda: app.validation_error, 30, "the validation message")
    assert "'left' and 'right'" in message and "not valid" in app.h_prediction.content
    assert app.plan is None
    app.landmarks.select("right")
    _click_at(app, 0, client, marks[2])
    wait_for(lambda: app.plan, 30, "the plan once corrected")
    assert app.validation_error is None


def test_undo_and_reset_withdraw_the_plan(make_app, recorded, gui_policy):
    app = make_app(recorded, lambda: gui_policy)
    assert app.wait_ready(60)
    client = _pick_all_five(app, recorded)
    wait_for(lambda: app.plan, 30, "the plan")
    event = SimpleNamespace(client_id=0, client=client)
    app._on_undo(event)
    assert app.plan is None and app.landmarks.active == "grasp"
    assert "prediction/mean" not in app.drawer.drawn
    app.move_landmark("grasp", recorded.demo.landmarks[4] + 0.0001)
    wait_for(lambda: app.plan, 30, "the plan after the move")
    app._on_reset(event)
    assert app.landmarks.missing == list(LANDMARK_NAMES) and app.plan is None


def test_a_confirmed_plan_cannot_be_changed_and_a_queued_trigger_is_withdrawn(
    make_app, recorded, gui_policy
):
    from dkmp.gui.trigger import GuiTrigger
    from dkmp.robot.control.trigger import TriggerState

    app = make_app(recorded, lambda: gui_policy)
    assert app.wait_ready(60)
    client = _pick_all_five(app, recorded)
    wait_for(lambda: app.plan, 30, "the plan")
    # Confirmed and moving: a drag, a re-pick, undo and reset change nothing.
    grasp = app.landmarks.get("grasp").copy()
    app.phase = Phase.MOVING
    app.move_landmark("grasp", grasp + 0.01)
    event = SimpleNamespace(client_id=0, client=client, target=SimpleNamespace(value="Grasping"))
    app._on_repick(event)
    app._on_undo(event)
    app._on_reset(event)
    np.testing.assert_array_equal(app.landmarks.get("grasp"), grasp)
    assert app.plan is not None and app.landmarks.complete
    # A trigger made for the plan but not armed yet (its job still queued) is stopped when the
    # plan is withdrawn: arming it later cannot make it confirmable.
    app.phase = Phase.PLANNED
    queued = GuiTrigger(0)
    app.trigger = queued
    app.move_landmark("grasp", grasp + 0.0005)
    assert app.trigger is not queued and queued.state() is TriggerState.STOPPED
    queued.arm()
    assert not queued.armed
    # A drag moves the landmark whose handle it is, not the one the sequence has active.
    wait_for(lambda: app.plan, 30, "the plan after the move")
    app._on_repick(
        SimpleNamespace(client_id=0, client=client, target=SimpleNamespace(value="Left"))
    )
    app.landmarks.select("grasp")
    grasp = app.landmarks.get("grasp").copy()
    app._on_handle_released(0, recorded.demo.landmarks[1] + 0.0004, "left")
    assert np.linalg.norm(app.landmarks.get("left") - recorded.demo.landmarks[1]) < 0.003
    np.testing.assert_array_equal(app.landmarks.get("grasp"), grasp)


def test_an_override_never_carries_over_to_the_next_scene(make_app, recorded, gui_policy):
    app = make_app(recorded, lambda: gui_policy)
    assert app.wait_ready(60)
    app.override = True
    app.h_override.value = app.h_override.visible = app.h_warning.visible = True
    app._show_view(app.source.observe(), new_step=True)
    assert app.override is False and app.h_override.value is False
    assert not app.h_override.visible and not app.h_warning.visible


def test_a_non_loopback_host_needs_the_explicit_flag():
    assert check_host("127.0.0.1", False) == "127.0.0.1"
    assert check_host("0.0.0.0", True) == "0.0.0.0"
    with pytest.raises(Exception, match="--allow-remote"):
        check_host("0.0.0.0", False)


def test_dkmp_gui_refuses_a_remote_host_without_the_flag(capsys):
    from dkmp.cli.main import main

    with pytest.raises(SystemExit) as exit_info:
        main(["gui", "--host", "192.168.1.5", "--port", "0"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--allow-remote" in err and "192.168.1.5" in err


def test_dkmp_gui_refuses_to_replace_a_log_and_names_a_missing_scene(tmp_path, capsys):
    from dkmp.cli.main import main

    log = tmp_path / "old.json"
    log.write_text("{}")
    assert main(["gui", "--log", str(log), "--port", "0"]) == 1
    assert "--log" in capsys.readouterr().err
    assert main(["gui", "--scene", str(tmp_path / "none.h5"), "--port", "0"]) == 1
    assert "--scene" in capsys.readouterr().err


# -- pre-filled landmarks ---------------------------------------------------------------------


class _FixedProposer:
    """Proposes the recorded scene's exact landmarks, with the confidences given."""

    name = "fixed"
    threshold = 0.5

    def __init__(self, exact, confidences) -> None:
        self.exact, self.confidences = exact, confidences
        self.calls = 0

    def propose(self, cloud, segmentation_labels=None, camera=None, known=None):
        from dkmp.perception.proposal import LandmarkProposal, Proposal

        self.calls += 1
        return Proposal(
            tuple(
                LandmarkProposal(
                    n, self.exact[k], self.confidences.get(n, 0.9), f"fixed {n}", "tip"
                )
                for k, n in enumerate(LANDMARK_NAMES)
            ),
            self.threshold,
            "point labels",
            self.name,
        )


def test_prefilled_landmarks_leave_the_uncertain_one_to_click_and_corrections_are_logged(
    make_app, recorded, gui_policy
):
    recorded.open()
    demo = recorded.demo
    proposer = _FixedProposer(demo.landmarks, {"right": 0.3})
    app = make_app(recorded, lambda: gui_policy, proposer=proposer)
    assert app.wait_ready(60) and app.propose and proposer.calls == 1
    marks = app.landmarks
    assert marks.prefilled == ["start", "left", "next", "grasp"] and marks.active == "right"
    assert app.plan is None and app.phase is Phase.PICKING and marks.clicks == 0
    steps = app.h_steps.content
    assert steps.count("proposed (confidence 0.90)") == 4
    assert "proposal uncertain (confidence 0.30)" in steps
    assert "Left for you (uncertain): right end of the dissection line (0.30)" in (
        app.h_proposal.content
    )
    assert "right end" in app.message.lower()
    assert "(proposed)" not in str(app.drawer.drawn.get("landmark/right/point"))
    app.controller = 0
    client = _viewer(app)
    _click_at(app, 0, client, demo.landmarks[2])  # the one left open
    wait_for(lambda: app.plan, 30, "the plan")
    assert marks.corrections == 0 and marks.clicks == 1
    # The surgeon corrects the grasp (its button, then a click): one correction.
    app._on_repick(
        SimpleNamespace(client_id=0, client=client, target=SimpleNamespace(value="Grasping"))
    )
    _click_at(app, 0, client, demo.landmarks[4])
    wait_for(lambda: app.plan, 30, "the plan after the correction")
    assert marks.corrections == 1 and marks.corrected == ["grasp"]
    assert "Corrections: **1** (grasping point)" in app.h_proposal.content
    assert "corrected (proposed with confidence 0.90)" in app.h_steps.content

    def corrected_entry():
        # The plan is shown before it is logged: wait for the log to hold the corrected one.
        entries = read_log(app.log.path)["retractions"]
        return entries[-1] if entries and entries[-1]["corrections"] == 1 else None

    entry = wait_for(corrected_entry, 10, "the logged plan with its correction")
    assert entry["corrections"] == 1 and entry["proposal"]["corrected"] == ["grasp"]
    assert entry["proposal"]["left_open"] == ["right"] and entry["clicks"] == 2
    events = read_log(app.log.path)["events"]
    assert any(e["kind"] == "correction" and "grasp" in e["message"] for e in events)
    assert any(e["kind"] == "proposal" and "left open right" in e["message"] for e in events)
    # Reset goes back to the proposal (and its corrections to none).
    app._on_reset(SimpleNamespace(client_id=0, client=client))
    assert marks.prefilled == marks.proposed == ["start", "left", "next", "grasp"]
    assert marks.missing == ["right"] and marks.corrections == 0 and app.plan is None


def test_the_geometric_proposer_prefills_a_recorded_scene_and_the_plan_follows(
    make_app, recorded, gui_policy
):
    app = make_app(recorded, lambda: gui_policy, propose=True)
    assert app.wait_ready(60)
    proposal = wait_for(lambda: app.proposal, 30, "the proposal")
    assert proposal.labels_from == "segmentation image"  # mapped through the dataset's camera
    marks = app.landmarks
    assert marks.prefilled and set(marks.prefilled) | set(marks.left_open) == set(LANDMARK_NAMES)
    exact = recorded.demo.landmarks_exact
    for name in marks.prefilled:
        k = LANDMARK_NAMES.index(name)
        assert np.linalg.norm(marks.get(name) - exact[k]) < 0.004, name
    if marks.complete:
        wait_for(lambda: app.plan, 30, "the plan without a click")
        assert marks.clicks == 0
    else:
        assert marks.active == marks.left_open[0]
    print(f"\nrecorded demo 2: proposed {marks.prefilled}, left open {marks.left_open}")


def test_a_failing_proposer_is_shown_and_the_surgeon_picks(make_app, recorded, gui_policy):
    class Broken:
        name = "broken"

        def propose(self, cloud, segmentation_labels=None, camera=None, known=None):
            raise ValueError("no labels today")

    app = make_app(recorded, lambda: gui_policy, proposer=Broken())
    assert app.wait_ready(60)
    assert app.landmarks.missing == list(LANDMARK_NAMES) and app.landmarks.active == "start"
    assert "no labels today" in app.h_proposal.content
    assert "click the" in app.message.lower()
    _pick_all_five(app, recorded)
    wait_for(lambda: app.plan, 30, "the plan")
    assert any("failed" in e["message"] for e in app.log.data["events"] if e["kind"] == "proposal")


def test_dkmp_gui_takes_a_threshold_only_with_propose():
    import argparse

    from dkmp.cli.args import UsageError
    from dkmp.cli.gui import register, run_gui

    parser = argparse.ArgumentParser(prog="dkmp")
    register(parser.add_subparsers())
    args = parser.parse_args(["gui", "--confidence-threshold", "0.7", "--port", "0"])
    assert args.confidence_threshold == 0.7 and not args.propose
    with pytest.raises(UsageError, match="only with --propose"):
        run_gui(args)
    with pytest.raises(SystemExit):
        parser.parse_args(["gui", "--propose", "--confidence-threshold", "1.5"])
    assert parser.parse_args(["gui", "--propose"]).propose


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scene", "s.h5", "--scenario", "ex-vivo"], "argument --scenario: only for a live"),
        (["--scene", "s.h5", "--seed", "3"], "argument --seed: only for a live"),
        (["--scene", "s.h5", "--steps", "2"], "argument --steps: only for a live"),
        (["--scene", "s.h5", "--no-realtime"], "argument --no-realtime: only for a live"),
        (["--demo", "2"], "argument --demo: only with --scene"),
    ],
)
def test_dkmp_gui_refuses_options_of_the_other_source(argv, message):
    """A recorded scene is not simulated and a live surgery has no recorded demonstration:
    their options are refused before anything is opened, not silently ignored."""
    import argparse

    from dkmp.cli.args import UsageError
    from dkmp.cli.gui import register, run_gui

    parser = argparse.ArgumentParser(prog="dkmp")
    register(parser.add_subparsers())
    args = parser.parse_args(["gui", "--port", "0", *argv])
    with pytest.raises(UsageError, match=message):
        run_gui(args)


def test_a_failing_live_view_is_reported_once_and_the_robot_goes_on(
    make_app, recorded, gui_policy, monkeypatch
):
    """The robot ignores a watcher that raises (dkmp.robot.watched); the page and the log
    say so, once, instead of the failure being counted silently."""
    app = make_app(recorded, lambda: gui_policy)
    assert app.wait_ready(60)

    def gone():
        raise RuntimeError("the view went away")

    monkeypatch.setattr(app.source, "robot_time", gone, raising=False)  # a live source's
    from dkmp.gui.trigger import GuiTrigger

    watch = app._make_watch(GuiTrigger(0))
    for _ in range(3):
        with pytest.raises(RuntimeError, match="went away"):
            watch()
    assert [e for e in app._errors if "live view" in e] == [
        "the live view (the retraction goes on): RuntimeError: the view went away"
    ]
    events = [e for e in read_log(app.log.path)["events"] if e["kind"] == "error"]
    assert [e["message"] for e in events] == [
        "the live view (the retraction goes on): RuntimeError: the view went away"
    ]


def test_a_recorded_scene_beyond_the_file_names_demo(gui_scene_file):
    with pytest.raises(InputError, match=r"--demo: .* holds 12 demonstrations \(0..11\), got 70"):
        RecordedSource(gui_scene_file, demo=70).open()
