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

from dkmp.gui.app import Phase
from dkmp.gui.browser import wait_for
from dkmp.gui.sources import LiveSource
from dkmp.gui.tour import _click, _intended, prefill_tour, tour
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.robot.control.outcome import STOP_REASONS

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
    # The override needs its dialog, which says why in words; then it arms this plan.
    override = report["override"]
    assert not override["armed_after_tick"]
    assert "the ends of the dissection line look swapped" in override["dialog"]
    assert override["armed_after_confirm"] and override["confirm_enabled"]
    # Pick again disarms before the new click, and takes the override with the plan.
    repick = report["repick"]
    assert not repick["armed"] and repick["trigger_cause"] == "withdrawn"
    assert not repick["override_ticked"] and not repick["plan"] and repick["clicks"] == 0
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
    print(
        f"last click to the drawn prediction: {report['click_to_drawn_s']:.2f} s "
        f"(server's part {report['plan_shown_s']:.2f} s)"
    )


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
    # Nothing looked at yet: the plan is shown, the robot not armed until Accept.
    assert not report["armed_before_accept"] and not report["confirm_enabled_before_accept"]
    assert report["accept_shown"]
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
    wait_for(
        lambda: any(e["kind"] == "watching" for e in app.log.data["events"]),
        60,
        "the watching tab's click to be ignored",
    )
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


def test_a_stop_key_stops_at_once_and_a_reloaded_tab_keeps_control(make_app, browser, gui_policy):
    """Space during a retraction stops it (the key's own line to the server, timed: press to
    server, server to hold); Retry plans again from where the tissue is; a reload of the
    controlling tab mid-retraction stops it as a reload, and the tab keeps control."""
    app = make_app(LiveSource("phantom", seed=0, steps=3), lambda: gui_policy, realtime=True)
    assert app.wait_ready(120), app.message
    page = browser.open(app)
    page.camera()
    page.dismiss_notices(wait=3.0)
    aim = _intended(app)
    for name in LANDMARK_NAMES:
        _click(page, name, aim[name])
    wait_for(lambda: app.armed, 60, "the robot to be armed")
    page.press("Confirm")
    wait_for(lambda: app.phase is Phase.MOVING and app._motion, 60, "the robot to move")
    page.page.keyboard.press("Space")
    wait_for(lambda: app.phase is Phase.EXECUTED, 60, "the retraction to stop")
    outcome = app.outcome
    assert outcome.stop_reason == "operator_stop" and outcome.stop_cause == "stop_key"
    assert outcome.moved and not outcome.reached_end
    stops = [e["message"] for e in app.log.data["events"] if e["kind"] == "stop"]
    pressed = [m for m in stops if "after the press" in m]
    assert pressed, stops
    held = app.stop_latencies[-1]["server_to_hold_ms"]
    assert held < 1000, held  # a control period or a few in practice (see the printout)
    print(f"\nstop key: {pressed[-1]}; held {held:.0f} ms after it reached the server")
    # Retry from here: the liver's landmarks carried over, the grasp picked again, accepted.
    page.press("Retry from here")
    wait_for(lambda: app.phase is Phase.PICKING and app.landmarks.active == "grasp", 60, "retry")
    page.camera()
    _click(page, "grasp", _intended(app)["grasp"])
    wait_for(lambda: app.plan_settled and app.plan, 60, "the retry's plan")
    assert not app.armed
    page.press("Accept the landmarks")
    wait_for(lambda: app.armed, 60, "the robot armed for the retry")
    page.press("Confirm")
    wait_for(lambda: app.phase is Phase.MOVING and app._motion, 60, "the robot to move again")
    page.page.reload()
    wait_for(lambda: app.phase is Phase.EXECUTED, 60, "the retraction to stop")
    wait_for(lambda: app.outcome.stop_cause == "tab_reloaded", 30, "the reload to be recorded")
    assert app.controller is not None and app.controller != page.client_id
    wait_for(lambda: "This tab controls" in page.text(), 30, "the reloaded tab to control")
    assert app.log.retractions[-1]["outcome"]["stop_cause"] == "tab_reloaded"
    assert not app._errors, app._errors


def test_ctrl_c_of_the_server_mid_retraction_holds_the_arm_and_exits_130(
    browser, gui_policy, tmp_path
):
    """``dkmp gui`` as a process: the pre-filled landmarks accepted, Confirm, and Ctrl-C while
    the robot moves: the arm holds (the outcome says ``interrupted``), the log has the
    interruption, the process ends with one line and 130."""
    import json
    import re
    import signal
    import subprocess
    import sys

    model, log = tmp_path / "model", tmp_path / "surgery.json"
    gui_policy.save(model)
    src = str(Path(__file__).resolve().parents[2] / "src")
    env = {**os.environ, "PYTHONPATH": src, "OMP_NUM_THREADS": "1"}
    script = "import sys; from dkmp.cli import main; sys.exit(main())"
    argv = ["gui", "--model", str(model), "--seed", "0", "--steps", "3", "--port", "0"]
    argv += ["--propose", "--log", str(log)]
    proc = subprocess.Popen(
        [sys.executable, "-c", script, *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for line in proc.stdout:  # viser's banner first, then dkmp's line with the address
            url = re.search(r"the surgeon's screen: (http://\S+) ", line)
            if url:
                break
        assert url, proc.poll()
        page = browser.context.new_page()
        page.goto(url[1])
        from playwright.sync_api import expect

        accept = page.get_by_role("button", name="Accept the landmarks", exact=True).first
        expect(accept).to_be_visible(timeout=120_000)
        accept.click(force=True)
        confirm = page.get_by_role("button", name="Confirm", exact=True).first
        expect(confirm).to_be_enabled(timeout=60_000)
        confirm.click(force=True)
        expect(page.get_by_text("The robot is retracting").first).to_be_visible(timeout=60_000)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "dkmp gui: interrupted", err
    record = json.loads(log.read_text())
    assert [e for e in record["events"] if e["kind"] == "interrupted"]
    outcome = record["retractions"][-1]["outcome"]
    assert outcome["stop_reason"] == "operator_stop" and outcome["stop_cause"] == "interrupted"
    assert outcome["moved"]
