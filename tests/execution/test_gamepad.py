"""The gamepad of dkmp teleop: kernel event records through a FIFO → actions and velocities
(dead zone, proportional speed, the speed limit, presses only), the device lookup in a fake
/proc/bus/input/devices, the command line's errors, and a session driven by a fake gamepad that
records a demonstration."""

from __future__ import annotations

import os
import struct
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from dkmp.assist.gamepad import (
    ABS_HAT0X,
    ABS_HAT0Y,
    ABS_RY,
    ABS_RZ,
    ABS_X,
    ABS_Y,
    ABS_Z,
    BTN_DPAD_LEFT,
    BTN_EAST,
    BTN_NORTH,
    BTN_SELECT,
    BTN_SOUTH,
    BTN_TR2,
    GamepadInput,
    find_gamepad,
    looks_like_gamepad,
    mapping_rows,
)
from dkmp.assist.teleop import VELOCITY, Command, ScriptInput, TeleopGuide
from dkmp.errors import InputError
from dkmp.robot.control import input_events
from dkmp.robot.control.input_events import (
    EV_ABS,
    EV_KEY,
    EV_SYN,
    SYN_DROPPED,
    SYN_REPORT,
    EventReader,
    decode,
    encode,
    list_input_devices,
)

SYN = encode(EV_SYN, SYN_REPORT, 0)


def axis(code: int, value: int) -> bytes:
    return encode(EV_ABS, code, value) + SYN


def key(code: int, value: int) -> bytes:
    return encode(EV_KEY, code, value) + SYN


def press(code: int) -> bytes:
    return key(code, 1) + key(code, 0)


class Fifo:
    """A named pipe standing in for /dev/input/eventN: the test writes kernel records into it,
    an EventReader reads them."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / "event9"
        os.mkfifo(self.path)
        self.writer: int | None = os.open(self.path, os.O_RDWR)  # keeps it open for the reader

    def send(self, *chunks: bytes) -> None:
        os.write(self.writer, b"".join(chunks))

    def unplug(self) -> None:
        os.close(self.writer)
        self.writer = None

    def close(self) -> None:
        if self.writer is not None:
            self.unplug()


@pytest.fixture
def fifo(tmp_path):
    f = Fifo(tmp_path)
    yield f
    f.close()


@pytest.fixture
def pad(fifo):
    """A gamepad on the FIFO with axes in round numbers (-1000..1000, triggers 0..1000)."""
    ranges = {ABS_X: (-1000, 1000), ABS_Y: (-1000, 1000), ABS_RY: (-1000, 1000)}
    ranges |= {ABS_Z: (0, 1000), ABS_RZ: (0, 1000)}
    gamepad = GamepadInput(EventReader(fifo.path), ranges=ranges)
    yield gamepad
    gamepad.close()


def velocities(commands: list[Command]) -> list[tuple[float, float, float]]:
    return [c.velocity for c in commands if c.action == VELOCITY]


def actions(commands: list[Command]) -> list[str]:
    return [c.action for c in commands if c.action != VELOCITY]


def test_kernel_records_are_read_whole_from_the_node(fifo):
    records = encode(EV_KEY, BTN_SOUTH, 1, 12, 345) + encode(EV_ABS, ABS_X, -7)
    assert input_events.INPUT_EVENT.size == 8 + 2 * struct.calcsize("l")  # 24 on 64 bits
    assert decode(records + b"\x01\x02") == (
        [(EV_KEY, BTN_SOUTH, 1), (EV_ABS, ABS_X, -7)],
        b"\x01\x02",
    )
    reader = EventReader(fifo.path)
    try:
        assert reader.read() == []  # nothing yet (non-blocking)
        fifo.send(records[:30])  # one record and a quarter of the next
        assert reader.read() == [(EV_KEY, BTN_SOUTH, 1)]
        fifo.send(records[30:])
        assert reader.read(timeout=0.5) == [(EV_ABS, ABS_X, -7)]
        assert reader.absinfo(ABS_X) is None and reader.device_name() is None  # not a device
        fifo.unplug()
        assert reader.read() is None  # gone
    finally:
        reader.close()
        reader.close()  # idempotent


def test_sticks_and_triggers_give_a_proportional_velocity_with_a_dead_zone(pad, fifo):
    assert pad.poll(0.0) == []  # at rest: nothing to say
    fifo.send(axis(ABS_X, 100))  # 10 % of full deflection: inside the 15 % dead zone
    assert pad.poll(0.0) == []
    fifo.send(axis(ABS_X, 575))  # (0.575 - 0.15) / 0.85 = 0.5
    assert pad.poll(0.0) == [Command(VELOCITY, velocity=(0.5, 0.0, 0.0))]
    assert pad.poll(0.0) == []  # said once
    fifo.send(axis(ABS_X, -1000), axis(ABS_X, 0), axis(ABS_Y, -1000))  # the last state counts
    assert velocities(pad.poll(0.0)) == [(0.0, 1.0, 0.0)]  # stick forward: cranial
    fifo.send(axis(ABS_X, 1000))  # the corner: |(1, -1)| = 1.41 counts as full deflection
    assert velocities(pad.poll(0.0)) == [(0.707107, 0.707107, 0.0)]
    fifo.send(axis(ABS_X, 120), axis(ABS_Y, -120))  # 0.12 each, 0.17 radially: just outside
    (v,) = velocities(pad.poll(0.0))
    r = np.hypot(0.12, 0.12)
    # Commands carry velocities rounded to 6 decimals (±5e-7).
    assert v == pytest.approx((0.12 / r * (r - 0.15) / 0.85,) * 2 + (0.0,), abs=1e-6)
    fifo.send(axis(ABS_X, 1000), axis(ABS_Y, -1000), axis(ABS_RZ, 1000))  # + right trigger
    assert velocities(pad.poll(0.0)) == [(0.5, 0.5, 0.707107)]  # shortened to length 1
    fifo.send(axis(ABS_X, 0), axis(ABS_Y, 0), axis(ABS_RZ, 0), axis(ABS_RY, -575))
    assert velocities(pad.poll(0.0)) == [(0.0, 0.0, 0.5)]  # right stick forward: ventral
    fifo.send(axis(ABS_Z, 1000))  # left trigger: dorsal, added
    assert velocities(pad.poll(0.0)) == [(0.0, 0.0, -0.5)]
    fifo.send(axis(ABS_RY, 1000))  # right stick back too: -1 - 1, clamped
    assert velocities(pad.poll(0.0)) == [(0.0, 0.0, -1.0)]
    fifo.send(axis(ABS_RY, 0), axis(ABS_Z, 0), key(BTN_TR2, 1))  # a digital trigger: full
    assert velocities(pad.poll(0.0)) == [(0.0, 0.0, 1.0)]
    fifo.send(key(BTN_TR2, 0))
    assert velocities(pad.poll(0.0)) == [(0.0, 0.0, 0.0)]


def test_the_kernels_ranges_are_assumed_without_absinfo(fifo):
    gamepad = GamepadInput(EventReader(fifo.path), dead_zone=0.0, full_scale=0.5)
    fifo.send(axis(ABS_X, 32767), axis(ABS_Y, -32768), axis(ABS_RZ, 255))  # Xbox 360 ranges
    (v,) = velocities(gamepad.poll(0.0))
    # Velocities rounded to 6 decimals (±5e-7 each): full_scale, half the limit.
    assert np.linalg.norm(v) == pytest.approx(0.5, abs=1e-6)
    assert np.allclose(v, (0.25, 0.25, 0.353553), atol=1e-5)  # the stick's corner is 1 long
    gamepad.close()
    with pytest.raises(InputError, match="dead_zone"):
        GamepadInput(None, dead_zone=1.0)
    with pytest.raises(InputError, match="full_scale"):
        GamepadInput(None, full_scale=0.0)
    with pytest.raises(InputError, match="ranges: axis 0 needs minimum < maximum"):
        GamepadInput(None, ranges={ABS_X: (5, 5)})


def test_a_trigger_not_at_rest_when_opened_is_left_out():
    class Reader:
        def absinfo(self, code):
            value = 128 if code == ABS_Z else 0  # ABS_Z at mid-range: a second stick
            return input_events.AbsInfo(value, 0, 255, 0, 0, 0) if code in (ABS_Z, ABS_RZ) else None

    gamepad = GamepadInput(Reader())
    assert gamepad.ignored_triggers == {ABS_Z}
    assert gamepad.velocity() == (0.0, 0.0, 0.0)


def test_buttons_act_on_the_press_only(pad, fifo):
    fifo.send(key(BTN_SOUTH, 1), key(BTN_SOUTH, 2), key(BTN_SOUTH, 2))  # held: auto-repeat
    assert pad.poll(0.0) == [Command("start")]
    # After an action the session acts on, the velocity is said again (the new retraction
    # starts from the sticks as they are).
    assert pad.poll(0.0) == [Command(VELOCITY, velocity=(0.0, 0.0, 0.0))]
    fifo.send(key(BTN_SOUTH, 0))  # released
    assert pad.poll(0.0) == []
    fifo.send(press(BTN_SOUTH))
    assert pad.poll(0.0) == [Command("start")]
    # Two session actions in one read: one per poll, in order.
    fifo.send(press(BTN_EAST), press(BTN_NORTH), axis(ABS_X, 1000))
    assert pad.poll(0.0) == [Command(VELOCITY, velocity=(1.0, 0.0, 0.0)), Command("end")]
    assert actions(pad.poll(0.0)) == ["discard"]
    fifo.send(axis(ABS_X, 0))
    # The D-pad as a hat: each move into a direction; as buttons; other buttons do nothing.
    fifo.send(axis(ABS_HAT0X, -1), axis(ABS_HAT0X, 0), axis(ABS_HAT0X, -1), axis(ABS_HAT0X, 1))
    fifo.send(axis(ABS_HAT0X, 0), axis(ABS_HAT0Y, -1), axis(ABS_HAT0Y, 1), axis(ABS_HAT0Y, 0))
    fifo.send(press(BTN_DPAD_LEFT), press(0x13D))  # and the left stick's click (unmapped)
    assert actions(pad.poll(0.0)) == [
        "point-left",
        "point-left",
        "point-right",
        "point-middle",
        "point-left",
    ]
    # Dropped events (the kernel's buffer overflowed): nothing until the next report, then
    # everything at rest.
    fifo.send(axis(ABS_X, 1000))
    assert velocities(pad.poll(0.0)) == [(1.0, 0.0, 0.0)]
    fifo.send(encode(EV_SYN, SYN_DROPPED, 0), encode(EV_KEY, BTN_SOUTH, 1), SYN)
    assert pad.poll(0.0) == [Command(VELOCITY, velocity=(0.0, 0.0, 0.0))]
    fifo.send(press(BTN_SELECT))
    assert pad.poll(0.0) == [Command("quit")]
    # Unplugged: the velocity drops to zero and the session is told to quit.
    fifo.send(axis(ABS_Y, -1000))
    assert velocities(pad.poll(0.0)) == [(0.0, 1.0, 0.0)]
    fifo.unplug()
    assert not pad.exhausted
    assert pad.poll(0.0) == [Command(VELOCITY, velocity=(0.0, 0.0, 0.0)), Command("quit")]
    assert pad.gone and pad.exhausted and pad.poll(0.0) == []


class _Session:
    """The session as the guide sees it."""

    def __init__(self, source):
        self.source = source

    def poll_during_retraction(self, force):
        return self.source.poll(0.0)

    class surgery:  # noqa: N801 (a stand-in)
        @staticmethod
        def held_position():
            return np.zeros(3)


def test_the_guide_follows_the_stick_within_the_speed_limit(pad, fifo):
    limit, dt = 0.025, 0.002
    guide = TeleopGuide(_Session(pad), np.eye(3), limit, max_acceleration=0.1, speed_step=0.005)
    guide.begin(np.zeros(3), dt)
    fifo.send(axis(ABS_X, 575))  # half speed to the right
    points = [guide.next_target(np.zeros(3), np.zeros(3)) for _ in range(300)]
    assert np.allclose(guide.wanted, (0.5 * 0.95 * limit, 0, 0))
    # Speeds from differences of points under 0.1 m: within ~1e-14 m/s of the guide's own,
    # far inside the defaults and the 1e-9 slack.
    speeds = np.linalg.norm(np.diff(points, axis=0), axis=1) / dt
    assert speeds[-1] == pytest.approx(0.5 * 0.95 * limit)  # reached after the ramp
    assert np.abs(np.diff(speeds)).max() <= 0.1 * dt + 1e-9  # within the acceleration limit
    fifo.send(axis(ABS_X, 1000), axis(ABS_Y, -1000), axis(ABS_RZ, 1000))  # everything at once
    points += [guide.next_target(np.zeros(3), np.zeros(3)) for _ in range(400)]
    speeds = np.linalg.norm(np.diff(points, axis=0), axis=1) / dt
    assert speeds.max() <= 0.95 * limit + 1e-9  # never above the limit
    assert speeds[-1] == pytest.approx(0.95 * limit)
    assert np.allclose(guide.wanted / np.linalg.norm(guide.wanted), (0.5, 0.5, 0.707107))
    # A velocity command longer than 1 (not from the gamepad) is shortened as well.
    guide.session = _Session(ScriptInput([Command(VELOCITY, velocity=(3.0, 0.0, 4.0))]))
    guide.next_target(np.zeros(3), np.zeros(3))
    assert np.allclose(guide.wanted, 0.95 * limit * np.array([0.6, 0, 0.8]))
    guide.session = _Session(pad)
    fifo.send(press(BTN_EAST))
    assert guide.next_target(np.zeros(3), np.zeros(3)) is None and guide.ending == "end"


DEVICES = """\
I: Bus=0011 Vendor=0001 Product=0001 Version=ab41
N: Name="AT Translated Set 2 keyboard"
H: Handlers=sysrq kbd event0 leds
B: EV=120013
B: KEY=402000000 3803078f800d001 feffffdfffefffff fffffffffffffffe

I: Bus=0003 Vendor=054c Product=0ce6 Version=8111
N: Name="Sony Interactive Entertainment DualSense Wireless Controller Motion Sensors"
H: Handlers=event23
B: EV=19
B: ABS=3f

I: Bus=0003 Vendor=054c Product=0ce6 Version=8111
N: Name="Sony Interactive Entertainment DualSense Wireless Controller Touchpad"
H: Handlers=mouse3 event24
B: EV=b
B: KEY=2420 10000 0 0 0 0
B: ABS=260800000000003

I: Bus=0003 Vendor=054c Product=0ce6 Version=8111
N: Name="Sony Interactive Entertainment DualSense Wireless Controller"
H: Handlers=event22
B: EV=20000b
B: KEY=7fdb000000000000 0 0 0 0
B: ABS=3003f

I: Bus=0003 Vendor=045e Product=028e Version=0114
N: Name="Microsoft X-Box 360 pad"
H: Handlers=event20 js0
B: EV=20000b
B: KEY=7cdb000000000000 0 0 0 0
B: ABS=3003f
"""


def test_the_gamepad_is_found_in_the_device_list(tmp_path):
    listing = tmp_path / "devices"
    listing.write_text(DEVICES)
    devices = list_input_devices(listing)
    assert [looks_like_gamepad(d) for d in devices] == [False, False, False, True, True]
    assert devices[3].has("KEY", BTN_SOUTH) and not devices[2].has("KEY", BTN_SOUTH)
    # The first gamepad (the DualSense by its buttons: it has no joystick handler here).
    assert find_gamepad(None, listing) == Path("/dev/input/event22")
    # By name: the gamepad among the DualSense's three devices, an exact name, a path.
    assert find_gamepad("dualsense", listing) == Path("/dev/input/event22")
    assert find_gamepad("x-box", listing) == Path("/dev/input/event20")
    assert find_gamepad("/dev/input/event7", listing) == Path("/dev/input/event7")
    with pytest.raises(
        InputError,
        match=r"--gamepad: no input device named like 'nopad' "
        r"\(input devices seen: 'AT Translated Set 2 keyboard' \(event0\), ",
    ):
        find_gamepad("nopad", listing)
    with pytest.raises(InputError, match="matches several devices"):
        find_gamepad("o", listing)
    listing.write_text(DEVICES.split("\n\n")[0])
    with pytest.raises(InputError, match=r"no gamepad found \(input devices seen: 'AT Trans"):
        find_gamepad("", listing)
    with pytest.raises(InputError, match="--gamepad: cannot list the input devices"):
        find_gamepad("", tmp_path / "missing")


def test_the_command_line_names_the_missing_gamepad(tmp_path, monkeypatch, capsys):
    from dkmp.cli.main import main

    listing = tmp_path / "devices"
    listing.write_text(DEVICES.split("\n\n")[0])  # a keyboard only
    monkeypatch.setattr(input_events, "DEVICES", str(listing))
    out = tmp_path / "rec.h5"
    base = ["teleop", "--scenario", "phantom", "--out", str(out), "--view", "text"]
    for option, message in (
        (["--gamepad"], "--gamepad: no gamepad found (input devices seen: 'AT Translated"),
        (["--gamepad", "xbox"], "--gamepad: no input device named like 'xbox' (input devices"),
        (
            ["--gamepad", str(tmp_path / "event9")],
            f"--gamepad: cannot open {tmp_path / 'event9'} (No such file or directory); input "
            "devices seen: 'AT Translated Set 2 keyboard' (event0)",
        ),
    ):
        assert main(base + option) == 1
        err = capsys.readouterr().err
        assert err.startswith(f"dkmp teleop: error: {message}") and err.count("\n") == 1
    assert not out.exists()
    script = tmp_path / "s.txt"
    script.write_text("quit\n")
    with pytest.raises(SystemExit) as exit_:
        main([*base, "--script", str(script), "--gamepad"])
    assert exit_.value.code == 2
    assert "--gamepad: not allowed with argument --script" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["teleop", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--gamepad [NAME_OR_PATH]" in text
    for control, action in mapping_rows():
        assert f"{control} {action}" in text  # the table, row by row


class ScheduledFifo:
    """A fake gamepad in simulation time: each chunk of kernel records is written into the FIFO
    ``delay`` simulated seconds after the one before, then read back by an EventReader."""

    def __init__(self, fifo: Fifo, schedule: list[tuple[float, bytes]]) -> None:
        self.fifo, self.schedule = fifo, deque(schedule)
        self.reader = EventReader(fifo.path)
        self.clock = None
        self._last: float | None = None

    def read(self):
        now = self.clock()
        self._last = now if self._last is None else self._last
        while self.schedule and now >= self._last + self.schedule[0][0]:
            self.fifo.send(self.schedule.popleft()[1])
            self._last = now
        return self.reader.read()

    def close(self):
        self.reader.close()


def test_a_session_driven_by_the_gamepad_records_a_demonstration(fifo, tmp_path):
    pytest.importorskip("mujoco")
    import dkmp.sim  # noqa: F401
    from dkmp.assist.teleop import TeleopSession
    from dkmp.data import read_dataset

    stick = round(0.4 * 32767)  # 40 % forward and to the right, 50 % right trigger
    schedule = [
        (0.05, axis(ABS_HAT0X, -1) + axis(ABS_HAT0X, 0)),  # point-left
        (0.05, press(BTN_SOUTH)),  # start
        (0.1, axis(ABS_X, stick) + axis(ABS_Y, -stick) + axis(ABS_RZ, 128)),
        (2.0, axis(ABS_X, 0) + axis(ABS_Y, 0) + axis(ABS_RZ, 0)),  # let go of the sticks
        (0.3, press(BTN_EAST)),  # end
        (0.05, press(BTN_SELECT)),  # quit
    ]
    fake = ScheduledFifo(fifo, schedule)
    source = GamepadInput(fake, device_name="fake pad")
    out = tmp_path / "rec.h5"
    events = []
    session = TeleopSession(
        "phantom", out, source, seed=3, view=lambda s, e: events.append(e), realtime=False
    )
    fake.clock = lambda: session.scene.time
    assert session.run() == [0]
    assert not fake.schedule and session.quit
    (demo,) = read_dataset(out).demos
    assert demo.extra["input"] == "gamepad" and demo.extra["teleoperated"]
    assert demo.next_class == "left"
    assert demo.extra["stop_reason"] in ("goal_reached", "force_limit")  # B, or the limit
    disp = demo.positions[-1] - demo.positions[0]
    assert disp[0] > 0.005 and disp[1] > 0.005 and disp[2] > 0.005  # as steered
    # In the direction of the command (0.346, 0.346, 0.414), to a few per cent.
    assert disp / np.linalg.norm(disp) == pytest.approx((0.5397, 0.5397, 0.6462), abs=0.02)
    speeds = np.linalg.norm(np.diff(demo.positions, axis=0), axis=1) / np.diff(demo.time)
    # Commanded: the left stick 0.4 per axis → (0.566 - 0.15) / 0.85 = 0.489 radially, the
    # trigger (0.502 - 0.15) / 0.85 = 0.414; |v| = 0.641 of 95 % of 25 mm/s = 15.2 mm/s.
    assert speeds.max() == pytest.approx(0.641 * 0.95 * 0.025, rel=0.15)
    assert speeds.max() <= 0.025
    assert any(e.startswith("saved demonstration 0") for e in events)
