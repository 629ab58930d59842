"""The surgeon's screen driven in headless Chromium (Debian's ``chromium`` through
Playwright): the whole flow of one retraction on the live simulated surgery, the same with the
landmarks pre-filled from the proposal, and two tabs with the controlling one closed while the
robot moves.

``DKMP_GUI_SCREENSHOTS=DIR`` keeps the screenshots there (the README's come from
``python -m dkmp.gui.tour``, the same flow on the default model).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from dkmp.execution.outcome import STOP_REASONS
from dkmp.gui.app import Phase
from dkmp.gui.browser import wait_for
from dkmp.gui.sources import LiveSource
from dkmp.gui.tour import _click, _intended, prefill_tour, tour
from dkmp.landmarks import LANDMARK_NAMES

pytestmark = pytest.mark.browser


def test_one_retraction_end_to_end_in_the_browser(make_app, browser, gui_policy, tmp_path):
    started = time.perf_counter()
    app = make_app(LiveSource("phantom", seed=0, steps=3), lambda: gui_policy, realtime=False)
    assert app.wait_ready(120), app.message
    shots = Path(os.environ.get("DKMP_GUI_SCREENSHOTS") or tmp_path)
    report = tour(app, browser.open(app), shots=shots)
    seconds = time.perf_counter() - started

    assert "Nothing under the cursor" in report["empty_click"]
    # left and right exchanged: outside the envelope, warned, the robot not armed.
    ood = report["ood"]
    assert not ood["in_distribution"] and "left_right_swapped" in ood["failed_checks"]
    assert ood["warning_shown"] and not ood["confirm_enabled"] and not ood["armed"]
    assert "'left' and 'right'" in report["validation"]
    # Each click landed within a few mm of the cloud point it aimed at.
    assert max(report["pick_error_mm"].values()) < 4.0, report["pick_error_mm"]
    assert max(report["click_error_mm"].values()) < 8.0, report["click_error_mm"]
    # What is drawn is what the policy predicts (and the robot's path starts at its grasper).
    assert report["in_distribution"] and report["confirm_enabled"]
    assert report["trajectory_error_m"] < 1e-6 and report["robot_path_error_m"] < 1e-6
    assert len(report["arrows_drawn"]) == 7
    # The outcome record: on the page, in the log, consistent.
    outcome = report["outcome"]
    assert outcome["moved"] and outcome["stop_reason"] in STOP_REASONS
    assert outcome["stop_reason"] != "operator_stop" and report["outcome_on_page"]
    assert report["logged_outcome"]["stop_reason"] == outcome["stop_reason"]
    assert np.allclose(report["logged_outcome"]["forces"], outcome["forces"])
    assert outcome["peak_force_N"] <= 1.1 * outcome["force_limit_N"]
    # The cut, and the next step of the same surgery.
    assert report["cut"]["force_after_cut_N"] < report["cut"]["force_before_cut_N"]
    assert report["next_step"] == {"step": 1, "landmarks_cleared": True}
    for name in ("gui-ood.png", "gui-landmarks.png", "gui-force.png"):
        assert (shots / name).stat().st_size > 10_000
    logged = app.log.retractions[0]
    assert logged["picking_seconds"] > 0 and logged["cut"]["cut_vertices"]
    assert not app._errors, app._errors
    picks = report["pick_error_mm"]
    print(f"\nend-to-end: {seconds:.1f} s; stages {report['seconds']}; picks (mm) {picks}")


def test_one_retraction_with_prefilled_landmarks_in_the_browser(
    make_app, browser, gui_policy, tmp_path
):
    """Seed 0's first scene: the proposer is confident of all five landmarks, so the prediction
    shows before any click; the surgeon corrects the grasp, confirms, and the outcome appears;
    the next step is pre-filled again with the confirmed start carried over."""
    started = time.perf_counter()
    app = make_app(
        LiveSource("phantom", seed=0, steps=3), lambda: gui_policy, realtime=False, propose=True
    )
    assert app.wait_ready(120), app.message
    shots = Path(os.environ.get("DKMP_GUI_SCREENSHOTS") or tmp_path)
    report = prefill_tour(app, browser.open(app), shots=shots, correct="grasp")
    seconds = time.perf_counter() - started

    assert report["prefilled"] == list(LANDMARK_NAMES) and report["left_open"] == []
    assert report["marked_on_page"] and report["clicks_before_plan"] == 0
    assert max(report["proposal_error_mm"].values()) < 3.0, report["proposal_error_mm"]
    assert report["in_distribution"] and report["confirm_enabled"]
    assert report["trajectory_error_m"] < 1e-6 and report["robot_path_error_m"] < 1e-6
    # The grasp re-picked: one correction, on the page and in the log.
    assert report["corrections"] == 1 and report["corrections_on_page"]
    logged = report["logged"]
    assert logged["corrections"] == 1 and logged["clicks"] == 1
    assert logged["proposal"]["corrected"] == ["grasp"]
    assert logged["proposal"]["prefilled"] == list(LANDMARK_NAMES)
    assert logged["proposal"]["landmarks"]["left"]["confidence"] >= 0.5
    events = [e["kind"] for e in app.log.data["events"]]
    assert "proposal" in events and "correction" in events
    outcome = report["outcome"]
    assert outcome["moved"] and outcome["stop_reason"] in STOP_REASONS
    assert outcome["stop_reason"] != "operator_stop" and report["outcome_on_page"]
    assert report["logged_outcome"]["stop_reason"] == outcome["stop_reason"]
    # The next step: proposed again, the start confirmed at the first one carried over.
    nxt = report["next_step"]
    assert nxt["step"] == 1 and nxt["start_source"] == "known" and nxt["corrections"] == 0
    assert "start" in nxt["prefilled"]
    for name in ("gui-prefill.png", "gui-prefill-force.png"):
        assert (shots / name).stat().st_size > 10_000
    assert not app._errors, app._errors
    print(f"\npre-filled end-to-end: {seconds:.1f} s; stages {report['seconds']}")


def test_two_tabs_one_controls_and_closing_it_mid_retraction_holds_the_robot(
    make_app, browser, gui_policy
):
    app = make_app(LiveSource("phantom", seed=0, steps=3), lambda: gui_policy, realtime=True)
    assert app.wait_ready(120), app.message
    first = browser.open(app)
    second = browser.open(app)
    assert app.controller == first.client_id
    wait_for(lambda: "watching" in second.text(), 30, "the second tab to say it watches")
    aim = _intended(app)
    # The watching tab's click changes nothing.
    second.camera()
    second.dismiss_notices(wait=3.0)
    second.click_point(aim["start"])
    time.sleep(1.0)
    assert app.landmarks.clicks == 0
    first.camera()
    first.dismiss_notices(wait=3.0)
    for name in LANDMARK_NAMES:
        _click(first, name, aim[name])
    wait_for(lambda: app.trigger is not None and app.trigger.armed, 60, "the robot to be armed")
    first.press("Confirm")
    wait_for(lambda: app.phase is Phase.MOVING, 60, "the robot to move")
    first.close()  # the controlling tab goes away mid-retraction
    wait_for(lambda: app.phase is Phase.EXECUTED, 60, "the retraction to end")
    assert app.outcome.stop_reason == "operator_stop" and app.outcome.moved
    assert app.controller == second.client_id  # the watcher now controls
    events = [e["message"] for e in app.log.data["events"]]
    assert any("disconnected: trigger stopped" in m for m in events), events
    wait_for(lambda: "This tab controls" in second.text(), 30, "the second tab to take over")
