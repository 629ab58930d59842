"""The confirm triggers: each device's confirm and stop, read as the executor reads them."""

from __future__ import annotations

import json
import os
import struct
import time
import urllib.error
import urllib.request

import pytest

from dkmp.errors import InputError
from dkmp.robot.control.trigger import (
    AutoTrigger,
    HttpTrigger,
    KeyTrigger,
    ManualTrigger,
    PedalTrigger,
    TriggerState,
    find_input_device,
    make_trigger,
)


def _eventually(check, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if check():
            return True
        time.sleep(0.01)
    return check()


def test_manual_toggle_and_final_stop():
    t = ManualTrigger()
    t.arm()
    assert t.state() is TriggerState.WAITING and not t.wait(0.01)
    t.press()
    assert t.state() is TriggerState.CONFIRMED and t.wait(0)
    t.press()
    assert t.state() is TriggerState.STOPPED
    t.confirm()  # a late confirm does not restart a stopped retraction
    assert t.state() is TriggerState.STOPPED
    t.arm()
    assert t.state() is TriggerState.WAITING
    auto = AutoTrigger()
    auto.arm()
    assert auto.state() is TriggerState.CONFIRMED and auto.requires_simulation


def _post(url: str, token: str | None = None, origin: str | None = None) -> dict:
    headers = {} if token is None else {"X-Dkmp-Token": token}
    if origin is not None:
        headers["Origin"] = origin
    req = urllib.request.Request(url, method="POST", data=b"", headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=2) as r:
            return json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return {"status": exc.code}


def test_http_trigger_on_loopback():
    with HttpTrigger(port=0) as t:
        t.arm()
        with urllib.request.urlopen(f"{t.url}/state?token={t.token}", timeout=2) as r:
            assert json.loads(r.read())["state"] == "waiting"
        assert _post(t.url + "/confirm", t.token)["state"] == "confirmed"
        assert t.wait(0) and not t.dead_man
        assert _post(t.url + "/stop", t.token)["state"] == "stopped"
        assert t.stop_cause == "stop_request"
        t.arm()
        _post(t.url + "/confirm", t.token)
        assert _post(t.url + "/confirm", t.token)["state"] == "stopped"  # a second press stops
        assert t.stop_cause == "second_press"
    with pytest.raises(InputError, match="loopback"):
        HttpTrigger(host="0.0.0.0")


def test_http_trigger_needs_its_token_and_refuses_web_pages():
    with HttpTrigger(port=0) as t, HttpTrigger(port=0) as other:
        t.arm()
        assert t.token != other.token  # a token per start
        assert _post(t.url + "/confirm")["status"] == 403  # no token
        assert _post(t.url + "/confirm", other.token)["status"] == 403  # another start's
        # A page in a browser on the same machine sends its Origin: refused, token or not.
        assert _post(t.url + "/confirm", t.token, origin="http://evil.example")["status"] == 403
        assert t.state() is TriggerState.WAITING
        assert _post(f"{t.url}/confirm?token={t.token}")["state"] == "confirmed"


def test_a_held_http_confirm_stops_when_its_heartbeat_lapses():
    with HttpTrigger(port=0, hold=True, heartbeat=0.1) as t:
        assert t.dead_man
        t.arm()
        _post(t.url + "/confirm", t.token)
        for _ in range(5):  # beating: it stays confirmed
            time.sleep(0.05)
            _post(t.url + "/beat", t.token)
            assert t.state() is TriggerState.CONFIRMED
        lapsed = time.monotonic()
        assert _eventually(lambda: t.state() is TriggerState.STOPPED, timeout=1.0)
        assert time.monotonic() - lapsed < 0.1 + 0.1  # within the heartbeat and its watch
        assert t.stop_cause == "heartbeat_lost"


def test_the_key_trigger_confirms_only_on_enter_or_space():
    """On a terminal (a pty here) every key is a byte: letters and Esc do not confirm, space
    does; after the confirm any key stops."""
    master, slave = os.openpty()
    try:
        with os.fdopen(slave, "rb", buffering=0) as stream, KeyTrigger(stream) as t:
            t.arm()
            os.write(master, b"xq\x1b")
            time.sleep(0.2)  # read (the trigger polls every 50 ms)
            assert t.state() is TriggerState.WAITING
            os.write(master, b" ")
            assert _eventually(lambda: t.state() is TriggerState.CONFIRMED)
            os.write(master, b"q")
            assert _eventually(lambda: t.state() is TriggerState.STOPPED)
            assert t.stop_cause == "second_press" and not t.dead_man
    finally:
        os.close(master)


def test_key_trigger_from_a_pipe():
    r, w = os.pipe()
    with os.fdopen(r, "rb", buffering=0) as stream, KeyTrigger(stream) as t:
        t.arm()
        os.write(w, b"\n")
        assert _eventually(lambda: t.state() is TriggerState.CONFIRMED)
        os.write(w, b"x\n")
        assert _eventually(lambda: t.state() is TriggerState.STOPPED)
        t.arm()
        os.close(w)  # end of input: nobody can stop it any more, so it stops
        assert _eventually(lambda: t.state() is TriggerState.STOPPED)


_EVENT = struct.Struct("llHHi")


def _key(code: int, value: int) -> bytes:
    return _EVENT.pack(0, 0, 0x01, code, value) + _EVENT.pack(0, 0, 0, 0, 0)  # + SYN_REPORT


def test_pedal_trigger_is_a_dead_man_switch(tmp_path):
    fifo = tmp_path / "event7"
    os.mkfifo(fifo)
    writer = os.open(fifo, os.O_RDWR)  # keeps the FIFO open for the reader
    try:
        with PedalTrigger(device=fifo, key_code=30) as t:
            t.arm()
            os.write(writer, _key(31, 1))  # another key: ignored
            time.sleep(0.1)
            assert t.state() is TriggerState.WAITING
            os.write(writer, _key(30, 1))  # pressed
            assert _eventually(lambda: t.state() is TriggerState.CONFIRMED)
            os.write(writer, _key(30, 2))  # auto-repeat while held
            time.sleep(0.05)
            assert t.state() is TriggerState.CONFIRMED
            os.write(writer, _key(30, 0))  # released
            assert _eventually(lambda: t.state() is TriggerState.STOPPED)
    finally:
        os.close(writer)


def _held_pedal(tmp_path):
    fifo = tmp_path / "event8"
    os.mkfifo(fifo)
    writer = os.open(fifo, os.O_RDWR)
    t = PedalTrigger(device=fifo, key_code=30)
    t.arm()
    os.write(writer, _key(30, 1))
    assert _eventually(lambda: t.state() is TriggerState.CONFIRMED)
    return t, writer


def test_a_pedal_whose_events_were_dropped_no_longer_counts_as_held(tmp_path):
    t, writer = _held_pedal(tmp_path)
    try:
        os.write(writer, _EVENT.pack(0, 0, 0x00, 3, 0))  # SYN_DROPPED: the release may be lost
        assert _eventually(lambda: t.state() is TriggerState.STOPPED)
        os.write(writer, _key(30, 1))  # a press after it does not restart the motion
        time.sleep(0.1)
        assert t.state() is TriggerState.STOPPED
    finally:
        t.close()
        os.close(writer)


def test_a_pedal_that_cannot_be_read_stops(tmp_path):
    t, writer = _held_pedal(tmp_path)
    try:

        def broken(timeout):
            raise OSError(5, "Input/output error")

        t._reader.read = broken
        assert _eventually(lambda: t.state() is TriggerState.STOPPED)
        assert "Input/output error" in t.read_error
    finally:
        t.close()
        os.close(writer)


def test_pedal_found_by_name(tmp_path):
    devices = tmp_path / "devices"
    devices.write_text(
        'I: Bus=0003 Vendor=0c45 Product=7403\nN: Name="PCsensor FootSwitch"\n'
        "H: Handlers=sysrq kbd leds event5\n\n"
        'I: Bus=0011\nN: Name="AT Translated Set 2 keyboard"\nH: Handlers=kbd event0\n'
    )
    assert str(find_input_device("footswitch", devices)) == "/dev/input/event5"
    with pytest.raises(InputError, match="no input device"):
        find_input_device("pedal-x", devices)
    with pytest.raises(InputError, match="several"):
        find_input_device("s", devices)


def test_make_trigger_names():
    assert isinstance(make_trigger("auto"), AutoTrigger)
    with pytest.raises(InputError, match="trigger"):
        make_trigger("telepathy")
    with pytest.raises(InputError, match="--pedal"):
        make_trigger("pedal")
