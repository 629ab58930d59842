"""Armed means one plan, looked at; every stop names its cause; a reload keeps control — the
surgeon's screen on the server side, on a live simulated surgery, driven by fake events (the
browser tests drive the same through Chromium)."""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from types import SimpleNamespace

import numpy as np
import pytest

from dkmp.gui.app import Phase
from dkmp.gui.browser import wait_for
from dkmp.gui.sources import LiveSource
from dkmp.gui.stopline import PageMessage, StopLine
from dkmp.gui.tour import _intended
from dkmp.landmarks import LANDMARK_NAMES

WAIT = 60.0


class _Button:
    def __init__(self, label: str) -> None:
        self.label, self.callbacks = label, []

    def on_click(self, func):
        self.callbacks.append(func)
        return func


class _Modal:
    def __init__(self, title: str) -> None:
        self.title, self.closed, self.text, self.buttons = title, False, "", {}

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def close(self) -> None:
        self.closed = True


class _Gui:
    """What the app asks of a tab's ``client.gui`` for its dialogs."""

    def __init__(self) -> None:
        self.modals: list[_Modal] = []

    def add_modal(self, title: str) -> _Modal:
        self.modals.append(_Modal(title))
        return self.modals[-1]

    def add_markdown(self, text: str, **kw) -> None:
        self.modals[-1].text += text

    def add_button(self, label: str, **kw) -> _Button:
        button = _Button(label)
        self.modals[-1].buttons[label] = button
        return button


class _Tab:
    def __init__(self, client_id: int) -> None:
        self.client_id, self.gui, self.notes = client_id, _Gui(), []

    def add_notification(self, title, body, **kw) -> None:
        self.notes.append(f"{title}: {body}")

    def event(self, value: str | None = None):
        target = SimpleNamespace(value=value)
        return SimpleNamespace(client_id=self.client_id, client=self, target=target)

    def press(self, label: str) -> None:
        """A button of the newest dialog."""
        button = self.gui.modals[-1].buttons[label]
        for callback in button.callbacks:
            callback(self.event())


def _place(app, tab: _Tab, name: str, point: np.ndarray) -> None:
    """The surgeon's click on ``point`` for landmark ``name`` (as the page's pick would give)."""
    with app._lock:
        app.landmarks.select(name)
        app.landmarks.place(point)
    app._landmarks_changed(f"Set {name}.")


def _pick(app, tab: _Tab, points: dict[str, np.ndarray]) -> None:
    for name in LANDMARK_NAMES:
        _place(app, tab, name, points[name])


def _stop_after(app, monkeypatch, periods: int, stop) -> None:
    """Make ``stop()`` happen ``periods`` control periods into the next retraction (call it
    before the robot is armed: the armed job makes its watch then)."""
    original = app._make_watch

    def make(trigger):
        watch, seen = original(trigger), [0]

        def counted() -> None:
            watch()
            seen[0] += 1
            if seen[0] == periods:
                stop()

        return counted

    monkeypatch.setattr(app, "_make_watch", make)


@pytest.fixture()
def live(make_app, gui_policy):
    app = make_app(LiveSource("phantom", seed=0, steps=3), lambda: gui_policy, realtime=False)
    assert app.wait_ready(120), app.message
    app.controller = 0
    return app


def test_pick_again_and_a_grabbed_handle_withdraw_the_plan_before_anything_lands(live):
    app, tab = live, _Tab(0)
    aim = _intended(app)
    _pick(app, tab, aim)
    wait_for(lambda: app.armed, WAIT, "the robot to be armed")
    assert not app.h_confirm.disabled
    trigger, clicks = app.trigger, app.landmarks.clicks
    app._on_repick(tab.event("Left"))
    # At once, before any click: no plan, no armed trigger, Confirm disabled.
    assert not app.armed and app.plan is None and app.h_confirm.disabled
    assert trigger.stop_cause == "withdrawn" and app.landmarks.clicks == clicks
    assert app.landmarks.active == "left" and "gizmo" not in app.drawer.handles
    _place(app, tab, "left", aim["left"])
    wait_for(lambda: app.armed, WAIT, "the robot armed again")
    # Showing a handle changes nothing; grabbing it withdraws the plan.
    app._on_drag(tab.event("Grasping"))
    assert app.armed and "gizmo" in app.drawer.handles
    trigger = app.trigger
    app._on_handle_grabbed(0, "grasp")
    assert not app.armed and trigger.stop_cause == "withdrawn" and app.plan is None
    app._on_handle_released(0, aim["grasp"], "grasp")
    wait_for(lambda: app.armed, WAIT, "the robot armed after the drag")


def test_an_override_needs_its_dialog_and_belongs_to_one_plan(live):
    app, tab = live, _Tab(0)
    aim = _intended(app)
    _pick(app, tab, {**aim, "left": aim["right"], "right": aim["left"]})
    wait_for(lambda: app.plan_settled and app.plan, WAIT, "the plan")
    assert not app.plan.verdict.in_distribution and app.trigger is None
    assert "override" in app._arm_block() and "not armed" in app.h_warning.content
    app.h_override.value = True
    app._on_override(tab.event())
    dialog = tab.gui.modals[-1]
    assert "the ends of the dissection line look swapped" in dialog.text
    assert not app.armed and app.trigger is None  # the box alone arms nothing
    tab.press("Arm despite the warning")
    wait_for(lambda: app.armed, WAIT, "the robot armed despite the warning")
    assert dialog.closed and "Override confirmed" in app.h_warning.content
    trigger = app.trigger
    app._on_undo(tab.event())  # any change: the plan, and its override, are gone
    assert not app.armed and trigger.stop_cause == "withdrawn"
    assert app.h_override.value is False and app._override_generation == -1
    # A dialog confirmed after the plan changed arms nothing.
    _place(app, tab, "grasp", aim["grasp"])
    wait_for(lambda: app.plan_settled and app.plan, WAIT, "the new plan")
    app.h_override.value = True
    app._on_override(tab.event())
    _place(app, tab, "grasp", aim["grasp"])  # a change while the dialog is open
    wait_for(lambda: app.plan_settled and app.plan, WAIT, "the plan after the change")
    tab.press("Arm despite the warning")
    assert not app.armed and app.trigger is None


def test_a_prefilled_plan_is_armed_only_once_the_landmarks_are_accepted(make_app, gui_policy):
    app = make_app(
        LiveSource("phantom", seed=0, steps=3), lambda: gui_policy, realtime=False, propose=True
    )
    assert app.wait_ready(120)
    app.controller = 0
    tab = _Tab(0)
    wait_for(lambda: app.plan_settled and app.plan, WAIT, "the pre-filled plan")
    assert app.landmarks.clicks == 0 and app.landmarks.needs_acceptance
    assert app.trigger is None and not app.armed and app.h_accept.visible
    assert "not accepted" in app._arm_block()
    app._on_accept(tab.event())
    wait_for(lambda: app.armed, WAIT, "the robot armed after the acceptance")
    assert not app.h_accept.visible and app.landmarks.picking_seconds is not None


def test_a_stopped_retraction_records_its_cause_can_be_retried_and_cut_asks_once(live, monkeypatch):
    app, tab = live, _Tab(0)
    aim = _intended(app)

    def key() -> None:  # a stop key from the page, pressed 30 ms before it arrives
        now = time.time()
        app._on_page_message(
            PageMessage("stop", 0, now, now - 0.03, {"cause": "stop_key", "key": " "})
        )

    _stop_after(app, monkeypatch, 20, key)
    _pick(app, tab, aim)
    wait_for(lambda: app.armed, WAIT, "the robot to be armed")
    app._on_confirm(tab.event())
    wait_for(lambda: app.phase is Phase.EXECUTED, WAIT, "the retraction to end")
    out = app.outcome
    assert out.stop_reason == "operator_stop" and out.stop_cause == "stop_key" and out.moved
    assert not out.reached_end
    events = [e["message"] for e in app.log.data["events"] if e["kind"] == "stop"]
    assert any("reached the server 30 ms after the press" in m for m in events), events
    # Held within a few control periods of the stop reaching the server (2 ms each here).
    assert app.stop_latencies[-1]["server_to_hold_ms"] < 500
    logged = app.log.retractions[-1]
    assert logged["step"] == 1 and logged["attempt"] == 1
    assert logged["outcome"]["stop_cause"] == "stop_key"
    # After a stop: Retry from here, or Cut.
    wait_for(lambda: app.h_retry.visible, WAIT, "Retry to be offered")
    assert not app.h_cut.disabled
    app._on_retry(tab.event())
    wait_for(lambda: app.phase is Phase.PICKING, WAIT, "the retry's scene")
    assert app.landmarks.carried == ["start", "left", "right", "next"]
    assert app.landmarks.active == "grasp" and app.view.step == 0
    _stop_after(app, monkeypatch, 15, lambda: app._on_stop(tab.event()))
    _place(app, tab, "grasp", _intended(app)["grasp"])
    wait_for(lambda: app.plan_settled and app.plan, WAIT, "the retry's plan")
    assert not app.armed and "accept" in app._arm_block()  # carried over: looked at first
    app._on_accept(tab.event())
    wait_for(lambda: app.armed, WAIT, "the robot armed for the retry")
    app._on_confirm(tab.event())
    wait_for(lambda: app.phase is Phase.EXECUTED, WAIT, "the retry to end")
    assert app.outcome.stop_cause == "stop_button"
    assert app.log.retractions[-1]["attempt"] == 2
    # Cut after a stop asks once; its dialog's button cuts.
    app._on_cut(tab.event())
    assert app.phase is Phase.EXECUTED and "Cut after a stopped" in tab.gui.modals[-1].title
    tab.press("Cut anyway")
    wait_for(lambda: app.phase is Phase.PICKING and app.view.step == 1, WAIT, "the next step")
    assert app._attempt == 1


def test_a_fault_before_anything_moved_is_shown_and_not_rearmed(live, monkeypatch):
    """A fault at the first reading (here a force stamped on another clock) holds before any
    motion: the screen says so and does not arm the plan again by itself."""
    from dkmp.robot.control.executor import Executor
    from dkmp.scenario import safety_config
    from tests.execution.fake_robot import FakeTissueRobot, straight_trajectory

    app, tab = live, _Tab(0)

    def faulting(plan, trigger, allow_ood, watch):
        robot = FakeTissueRobot()
        robot.future_at_step = 0
        executor = Executor(robot, safety_config("phantom"), trigger, confirm_timeout=WAIT)
        return executor.execute(straight_trajectory(robot.start))

    monkeypatch.setattr(app.source, "execute", faulting)
    _pick(app, tab, _intended(app))
    wait_for(lambda: app.armed, WAIT, "the robot to be armed")
    app._on_confirm(tab.event())
    wait_for(lambda: app.refusal, WAIT, "the fault to be shown")
    assert "a bad_stamp fault before anything moved" in app.refusal
    assert app.phase is Phase.PLANNED and app.outcome is None
    time.sleep(0.5)
    assert not app.armed  # not re-armed by itself
    kinds = [e["kind"] for e in app.log.data["events"]]
    assert "fault" in kinds and "not_confirmed" not in kinds


def test_a_reload_of_the_controlling_tab_keeps_control_and_is_recorded_as_a_reload(
    live, monkeypatch
):
    app, tab = live, _Tab(0)

    class _Shown:
        content, visible = "", True

    def reload() -> None:
        app._on_disconnect(SimpleNamespace(client_id=0))
        app._role_handles[1] = (_Shown(), _Shown())  # the reloaded page connected as tab 1
        app._on_page_message(
            PageMessage("hello", 1, time.time(), None, {"previous": 0, "navigation": "reload"})
        )

    _stop_after(app, monkeypatch, 20, reload)
    _pick(app, tab, _intended(app))
    wait_for(lambda: app.armed, WAIT, "the robot to be armed")
    app._on_confirm(tab.event())
    wait_for(lambda: app.phase is Phase.EXECUTED, WAIT, "the retraction to end")
    assert app.outcome.stop_cause == "tab_reloaded" and app.controller == 1, app._errors
    assert app.log.retractions[-1]["outcome"]["stop_cause"] == "tab_reloaded"
    assert any("reloaded" in e["message"] for e in app.log.data["events"])


def test_an_interrupted_server_holds_the_robot_and_says_so(make_app, gui_policy):
    app = make_app(LiveSource("phantom", seed=0, steps=3), lambda: gui_policy, realtime=True)
    assert app.wait_ready(120)
    app.controller = 0
    tab = _Tab(0)
    _pick(app, tab, _intended(app))
    wait_for(lambda: app.armed, WAIT, "the robot to be armed")
    app._on_confirm(tab.event())
    wait_for(lambda: app.phase is Phase.MOVING and app._motion, WAIT, "the robot to move")
    assert app.interrupt(timeout=30)
    assert app.phase is Phase.EXECUTED and app.outcome.stop_cause == "interrupted"
    assert app.outcome.moved
    assert [e for e in app.log.data["events"] if e["kind"] == "interrupted"]


# -- the line itself ------------------------------------------------------------------------


def _post(url: str, body: bytes, origin: str | None) -> int:
    headers = {"Content-Type": "text/plain;charset=UTF-8"}
    if origin is not None:
        headers["Origin"] = origin
    request = urllib.request.Request(url, data=body, headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=5) as reply:
            return reply.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_the_stop_line_takes_only_its_own_tabs_messages():
    got = []
    line = StopLine(got.append)
    try:
        line.page_origins = {"http://127.0.0.1:8080"}
        token = line.register(4)
        url = line.url("127.0.0.1")
        stop = json.dumps({"token": token, "cause": "stop_key", "key": " ", "at": 1e12})
        assert _post(url + "/stop", stop.encode(), "http://127.0.0.1:8080") == 204
        assert got[-1].kind == "stop" and got[-1].client_id == 4
        assert got[-1].fields["cause"] == "stop_key" and got[-1].event_time == 1e9
        # Another page in the same browser, no token or a made-up one, a cause not the page's,
        # junk, a body too large, an unknown path: refused, nothing reported.
        n = len(got)
        assert _post(url + "/stop", stop.encode(), "http://evil.example") == 403
        assert _post(url + "/stop", b'{"cause": "stop_key"}', None) == 403
        assert _post(url + "/stop", b'{"token": "x", "cause": "stop_key"}', None) == 403
        bad = json.dumps({"token": token, "cause": "interrupted"}).encode()
        assert _post(url + "/stop", bad, None) == 400
        assert _post(url + "/stop", b"not json", None) == 400
        assert _post(url + "/stop", b"x" * 5000, None) == 400
        assert _post(url + "/confirm", stop.encode(), None) == 404
        assert len(got) == n
        hello = json.dumps({"token": line.register(5), "previous": token, "navigation": "reload"})
        assert _post(url + "/hello", hello.encode(), None) == 204
        assert got[-1].fields == {"previous": 4, "navigation": "reload"}
        html = line.script_html(token, url)
        assert (
            html.startswith("<img") and token in html and '"' not in html.split('onerror="')[1][:-2]
        )
    finally:
        line.close()


def test_a_tab_zooms_only_within_limits_once_it_has_the_scenes_view(live):
    app = live
    position, target = app.view_pose
    start = float(np.linalg.norm(position - target))
    camera = SimpleNamespace(position=np.array([3.0, 3.0, 3.0]), look_at=np.zeros(3))
    tab = SimpleNamespace(client_id=5, camera=camera)
    app._limit_zoom(tab)  # the browser's default camera, before the app's aim: left alone
    np.testing.assert_array_equal(camera.position, [3.0, 3.0, 3.0])
    camera.position, camera.look_at = position.copy(), target.copy()
    app._limit_zoom(tab)  # the scene's view: now limited
    camera.position = target + 0.05 * (position - target)  # one wheel turn far in
    app._limit_zoom(tab)
    distance = np.linalg.norm(np.asarray(camera.position) - target)
    assert distance == pytest.approx(0.25 * start, rel=1e-9)
    camera.position = target + 10 * (position - target)  # far out
    app._limit_zoom(tab)
    distance = np.linalg.norm(np.asarray(camera.position) - target)
    assert distance == pytest.approx(4.0 * start, rel=1e-9)
