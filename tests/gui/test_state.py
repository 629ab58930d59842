"""The guided landmark sequence (re-pick, move, undo, reset, time) and the page's trigger."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from execution.fake_robot import FakeTissueRobot, straight_trajectory

from dkmp.errors import InputError
from dkmp.gui.state import LANDMARK_HINTS, LANDMARK_TITLES, LandmarkSet
from dkmp.gui.trigger import GuiTrigger
from dkmp.landmarks import LANDMARK_DESCRIPTIONS, LANDMARK_NAMES
from dkmp.robot.control.executor import Executor
from dkmp.robot.control.trigger import STOP_CAUSES, TriggerState
from dkmp.robot.watched import WatchedRobot
from dkmp.scenario import safety_config


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1.5
        return self.t


def _points(k: int) -> np.ndarray:
    return np.array([0.01 * k, 0.02, 0.0])


def test_the_sequence_is_guided_in_order_and_timed():
    marks = LandmarkSet(clock=Clock())
    assert marks.active == "start" and marks.picking_seconds is None and not marks.can_undo
    for k, name in enumerate(LANDMARK_NAMES):
        assert marks.active == name
        assert marks.place(_points(k)) == name
    assert marks.complete and marks.active is None and marks.clicks == 5
    assert np.allclose(marks.as_array(), np.stack([_points(k) for k in range(5)]))
    assert marks.picking_seconds == pytest.approx(4 * 1.5)  # first to last of five clicks
    with pytest.raises(InputError, match="all five are set"):
        marks.place(_points(9))


def test_repick_move_undo_and_reset():
    marks = LandmarkSet(clock=Clock())
    for k in range(5):
        marks.place(_points(k))
    marks.select("right")
    marks.place(_points(7))
    assert np.allclose(marks.get("right"), _points(7)) and marks.active is None
    marks.move("next", [0.5, 0.5, 0.5])
    assert np.allclose(marks.get("next"), [0.5, 0.5, 0.5])
    assert marks.undo() == "next" and np.allclose(marks.get("next"), _points(3))
    assert marks.undo() == "right" and np.allclose(marks.get("right"), _points(2))
    # Undo the grasp's first placement: it is unset and the next click sets it again.
    assert marks.undo() == "grasp" and marks.get("grasp") is None and marks.active == "grasp"
    assert marks.missing == ["grasp"]
    with pytest.raises(InputError, match="not set yet: grasp"):
        marks.as_array()
    marks.reset()
    assert marks.missing == list(LANDMARK_NAMES) and marks.first_click is None
    assert marks.undo() is None


def test_the_surgeons_reset_keeps_the_effort_a_new_scene_does_not():
    """*Reset* within a scene clears the landmarks but the clicks and the picking time so
    far still count; a new scene (``reset``) starts them from zero."""
    marks = LandmarkSet(clock=Clock())
    for k in range(3):
        marks.place(_points(k))
    marks.clear()
    assert marks.missing == list(LANDMARK_NAMES) and marks.active == "start"
    assert marks.clicks == 3 and not marks.can_undo
    for k in range(5):
        marks.place(_points(k))
    assert marks.clicks == 8 and marks.picking_seconds == pytest.approx(7 * 1.5)
    marks.reset()
    assert marks.clicks == 0 and marks.picking_seconds is None
    marks.place(_points(0))
    marks.prefill(_proposal({}), keep_effort=True)  # the reset back to a proposal
    assert marks.clicks == 1 and marks.complete
    marks.prefill(_proposal({}))  # a new scene's proposal
    assert marks.clicks == 0 and marks.first_click is None


def test_a_landmark_set_out_of_order_keeps_the_guide_on_the_first_missing_one():
    marks = LandmarkSet()
    marks.place(_points(0))  # start
    marks.move("grasp", _points(4))  # dragged before its turn
    assert marks.active == "left"
    marks.select("next")
    marks.place(_points(3))
    assert marks.active == "left"  # back to the first one still missing


def test_bad_points_and_names_are_named():
    marks = LandmarkSet()
    with pytest.raises(InputError, match="start"):
        marks.place([0.0, np.nan, 0.0])
    with pytest.raises(InputError, match="start"):
        marks.place([1.0, 2.0])
    with pytest.raises(InputError, match="landmark"):
        marks.select("liver")
    assert marks.clicks == 0


def test_every_landmark_has_a_plain_title_and_a_hint():
    for name in LANDMARK_NAMES:
        assert LANDMARK_TITLES[name] and LANDMARK_HINTS[name]
        assert LANDMARK_TITLES[name].lower() == LANDMARK_TITLES[name].lower().strip()
    assert "liver bed" in LANDMARK_DESCRIPTIONS["start"] and "liver bed" in LANDMARK_HINTS["start"]
    # The paper's terms (Sec. II.A): the lowest point of the liver bed, where separation began.
    assert "lowest point of the liver bed" in LANDMARK_HINTS["start"]
    assert "separation" in LANDMARK_HINTS["start"] and "neck" not in LANDMARK_HINTS["start"]


def test_the_selection_time_runs_from_the_ready_scene_and_per_landmark():
    clock = Clock()  # every reading 1.5 s after the one before
    marks = LandmarkSet(clock=clock)
    marks.start_timer()  # the scene is ready at 101.5
    marks.start_timer()  # a second call keeps the first moment (and reads no clock)
    for k in range(5):
        marks.place(_points(k))
    # ready at 101.5, clicks at 103.0, 104.5, ..., 109.0: the time from the ready scene.
    assert marks.picking_seconds == 109.0 - 101.5
    assert marks.times == dict.fromkeys(LANDMARK_NAMES, 1.5)
    marks.accept()  # accepting is the last action
    assert marks.picking_seconds == 110.5 - 101.5


def test_carried_over_landmarks_are_kept_until_touched_and_need_accepting():
    marks = LandmarkSet(clock=Clock())
    marks.carry_over({n: _points(k) for k, n in enumerate(LANDMARK_NAMES[:4])})
    assert marks.carried == list(LANDMARK_NAMES[:4]) and marks.active == "grasp"
    assert marks.needs_acceptance and marks.clicks == 0
    marks.place(_points(9))
    assert marks.complete and marks.needs_acceptance  # four still as carried over
    for name in LANDMARK_NAMES[:4]:
        marks.move(name, _points(1))
    assert marks.carried == [] and not marks.needs_acceptance


# -- the trigger ------------------------------------------------------------------------------


def test_only_the_owner_confirms_and_only_once_armed():
    seen = []
    trigger = GuiTrigger(owner=3, on_change=seen.append)
    with pytest.raises(InputError, match="not armed"):
        trigger.confirm(3)  # before the executor armed it: would not count
    trigger.arm()
    assert trigger.armed and seen[-1] is TriggerState.WAITING
    with pytest.raises(InputError, match="tab 4 is watching"):
        trigger.confirm(4)
    trigger.confirm(3)
    assert trigger.state() is TriggerState.CONFIRMED and not trigger.armed
    assert seen[-1] is TriggerState.CONFIRMED


def test_the_owner_going_away_stops_and_a_stopped_trigger_stays_stopped():
    trigger = GuiTrigger(owner=1)
    assert not trigger.client_gone(2)  # a watcher leaving changes nothing
    assert trigger.client_gone(1) and trigger.state() is TriggerState.STOPPED
    assert trigger.stop_cause == "tab_closed"
    assert trigger.stop_detail == "the controlling tab was closed"
    trigger.stop("stop_button")  # a later stop does not rewrite the first cause
    assert trigger.stop_cause == "tab_closed"
    assert trigger.reloaded() and trigger.stop_cause == "tab_reloaded"  # the tab came back
    assert not trigger.reloaded()
    trigger.arm()  # a plan withdrawn before the executor got to it never waits for a confirm
    assert trigger.state() is TriggerState.STOPPED and not trigger.armed
    assert trigger.wait(0.01) is False


def test_closing_the_controlling_tab_mid_retraction_stops_the_executor_safely():
    """The executor with the page's trigger on a fake tissue: the owner disconnects while the
    robot moves; the retraction ends with operator_stop in a safe hold."""
    robot = FakeTissueRobot(a=300.0, b=5.0)
    trigger = GuiTrigger(owner=0)
    steps = []

    def watch() -> None:
        steps.append(robot.t)
        if len(steps) == 40:
            trigger.client_gone(0)

    executor = Executor(WatchedRobot(robot, watch), safety_config("ex-vivo"), trigger, 5.0)
    confirmer = threading.Thread(target=lambda: (_wait_armed(trigger), trigger.confirm(0)))
    confirmer.start()
    outcome = executor.execute(straight_trajectory(robot.start))
    confirmer.join()
    assert outcome.stop_reason == "operator_stop" and outcome.moved
    assert outcome.stop_cause == "tab_closed" and "controlling tab was closed" in outcome.message
    assert outcome.to_dict()["stop_cause"] == "tab_closed"
    assert robot.holds == 1 and len(steps) == 40


@pytest.mark.parametrize(
    "cause",
    ["stop_button", "stop_key", "tab_closed", "tab_reloaded", "control_passed", "interrupted"],
)
def test_each_stop_of_a_moving_robot_is_recorded_with_its_own_cause(cause):
    robot = FakeTissueRobot(a=300.0, b=5.0)
    trigger = GuiTrigger(owner=0)
    steps = []

    def watch() -> None:
        steps.append(robot.t)
        if len(steps) == 30:
            if cause == "tab_reloaded":
                trigger.client_gone(0)
                trigger.reloaded()
            else:
                trigger.stop(cause)

    executor = Executor(WatchedRobot(robot, watch), safety_config("ex-vivo"), trigger, 5.0)
    confirmer = threading.Thread(target=lambda: (_wait_armed(trigger), trigger.confirm(0)))
    confirmer.start()
    outcome = executor.execute(straight_trajectory(robot.start))
    confirmer.join()
    assert outcome.stop_reason == "operator_stop" and outcome.stop_cause == cause
    assert STOP_CAUSES[cause] in outcome.message and robot.holds == 1
    assert not outcome.reached_end  # stopped 30 periods in, far before the endpoint


def test_a_withdrawn_plan_is_not_confirmed_and_says_why():
    robot = FakeTissueRobot(a=300.0, b=5.0)
    trigger = GuiTrigger(owner=0)
    trigger.stop("withdrawn", "pick again: left")
    outcome = Executor(robot, safety_config("ex-vivo"), trigger, 5.0).execute(
        straight_trajectory(robot.start)
    )
    assert outcome.stop_reason == "not_confirmed" and not outcome.moved
    assert outcome.stop_cause == "withdrawn" and "pick again: left" in outcome.message


def _wait_armed(trigger: GuiTrigger) -> None:
    for _ in range(500):
        if trigger.armed:
            return
        threading.Event().wait(0.01)
    raise AssertionError("never armed")


def test_a_failing_watcher_never_stops_a_retraction():
    robot = FakeTissueRobot(a=300.0, b=5.0)

    def broken() -> None:
        raise RuntimeError("the view went away")

    from dkmp.robot.control.trigger import AutoTrigger

    watched = WatchedRobot(robot, broken)
    with pytest.warns(RuntimeWarning, match="the live view failed") as warned:
        out = Executor(watched, safety_config("ex-vivo"), AutoTrigger()).execute(
            straight_trajectory(robot.start)
        )
    assert out.ok and watched.watch_errors == len(out.times) - 1
    assert len(warned) == 1  # said once, not per control period


# -- pre-filled from a proposal ---------------------------------------------------------------


def _proposal(confidences: dict[str, float], missing: tuple[str, ...] = ()):
    from dkmp.perception.proposal import LandmarkProposal, Proposal

    return Proposal(
        tuple(
            LandmarkProposal(
                name,
                None if name in missing else _points(k) + 0.001,
                0.0 if name in missing else confidences.get(name, 0.9),
                f"test proposal of {name}",
                "none" if name in missing else "tip",
            )
            for k, name in enumerate(LANDMARK_NAMES)
        ),
        threshold=0.5,
    )


def test_prefill_sets_the_confident_landmarks_and_leaves_the_others_to_pick():
    marks = LandmarkSet(clock=Clock())
    filled = marks.prefill(_proposal({"right": 0.4}, missing=("grasp",)))
    assert filled == ["start", "left", "next"] == marks.prefilled == marks.proposed
    assert marks.left_open == ["right", "grasp"] and marks.missing == ["right", "grasp"]
    # The guided sequence goes on at the first landmark left open; pre-filling is no click.
    assert marks.active == "right" and marks.clicks == 0 and marks.picking_seconds is None
    assert not marks.can_undo and marks.corrections == 0
    assert np.allclose(marks.get("left"), _points(1) + 0.001)
    assert marks.place(_points(2)) == "right" and marks.active == "grasp"
    assert marks.place(_points(4)) == "grasp" and marks.complete and marks.active is None
    # Clicking the landmarks left open corrects nothing.
    assert marks.corrections == 0 and marks.corrected == [] and marks.clicks == 2
    summary = marks.proposal_summary()
    assert summary["prefilled"] == ["start", "left", "next"]
    assert summary["left_open"] == ["right", "grasp"] and summary["corrections"] == 0
    assert summary["landmarks"]["right"]["confidence"] == 0.4
    assert summary["landmarks"]["grasp"]["position"] is None
    assert marks.to_dict()["proposal"] == summary


def test_all_confident_leaves_nothing_to_pick():
    marks = LandmarkSet()
    assert marks.prefill(_proposal({})) == list(LANDMARK_NAMES)
    assert marks.complete and marks.active is None and marks.left_open == []
    assert marks.as_array().shape == (5, 3)
    with pytest.raises(InputError, match="all five are set"):
        marks.place(_points(0))  # a re-pick needs its button first


def test_a_repick_or_move_of_a_proposed_landmark_is_a_correction_and_undo_takes_it_back():
    marks = LandmarkSet(clock=Clock())
    marks.prefill(_proposal({"start": 0.2}))
    assert marks.active == "start"
    marks.place(_points(0))  # the low-confidence start: a click, not a correction
    assert marks.corrections == 0 and marks.complete
    marks.select("left")
    marks.place([0.5, 0.0, 0.0])
    assert marks.corrections == 1 and marks.corrected == ["left"]
    assert "left" not in marks.proposed and not marks.is_proposed("left")
    marks.select("left")
    marks.place([0.6, 0.0, 0.0])  # the same landmark again: still one correction
    assert marks.corrections == 1
    marks.move("grasp", [0.1, 0.1, 0.1])  # a dragged marker
    assert marks.corrections == 2 and marks.corrected == ["left", "grasp"]
    assert marks.undo() == "grasp" and marks.corrections == 1 and marks.is_proposed("grasp")
    assert marks.undo() == "left" and marks.corrections == 1  # back to the first correction
    assert marks.undo() == "left" and marks.corrections == 0 and marks.is_proposed("left")
    assert marks.proposed == ["left", "right", "next", "grasp"]
    assert marks.undo() == "start" and marks.get("start") is None and marks.active == "start"
    assert marks.undo() is None  # the pre-fill itself is not undone
    marks.reset()
    assert marks.proposal == {} and marks.proposal_summary() is None and marks.corrections == 0


def test_a_malformed_proposal_is_refused():
    from types import SimpleNamespace

    bad = SimpleNamespace(
        threshold=0.5,
        landmarks=[SimpleNamespace(name="liver", position=[0, 0, 0], confidence=1.0, reason="")],
    )
    with pytest.raises(InputError, match="landmark"):
        LandmarkSet().prefill(bad)
