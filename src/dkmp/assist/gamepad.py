"""A gamepad for ``dkmp teleop`` (the paper's demonstrations were recorded with one).

:class:`GamepadInput` is a command source of :class:`dkmp.assist.teleop.TeleopSession`, like
the keyboard and the script: it reads a Linux gamepad's event node (``/dev/input/eventN``, found
by name in ``/proc/bus/input/devices`` or given as a path) and turns

* the sticks and the analog triggers (``EV_ABS``) into a continuous velocity command
  (:data:`dkmp.assist.teleop.VELOCITY`): the left stick moves the grasper laterally (x) and
  cranially/caudally (y), the right stick's up/down and the triggers move it ventrally/dorsally
  (z).  Each deflection is measured from the axis's centre (a trigger's from its rest) as a
  fraction of its range, a dead zone around rest gives zero (radially for the left stick) and
  the rest is scaled back to 0..1, so the speed is proportional to the deflection beyond the
  dead zone; the vector is shortened to length 1 and the teleoperation guide multiplies it by
  its speed limit (95 % of the executor's), so no deflection goes faster than the executor
  allows, and the guide's acceleration limit smooths it.
* the buttons and the D-pad (``EV_KEY``, ``ABS_HAT0X/Y``) into actions, on the press only
  (a release and the kernel's auto-repeat do nothing).

The mapping is :data:`BUTTONS` / :data:`HAT` / :func:`mapping_rows` (the kernel's codes follow
its gamepad API, ``Documentation/input/gamepad.rst``: the Xbox driver ``xpad`` and the
PlayStation driver ``hid-playstation`` report these codes).

Why not python-evdev: it is a compiled extension (a C compiler and the kernel headers at install
time, or a wheel per platform), for what is a fixed 24-byte record and two read-only ioctls.
The foot pedal (:class:`dkmp.robot.control.trigger.PedalTrigger`) already reads the same interface,
so both share one small reader, :mod:`dkmp.robot.control.input_events` (standard library only).
"""

from __future__ import annotations

import math
import os
from collections import deque
from pathlib import Path
from typing import Any

from dkmp.assist.teleop import SESSION_ACTIONS, VELOCITY, Command
from dkmp.errors import InputError
from dkmp.robot.control.input_events import (
    EV_ABS,
    EV_KEY,
    EV_SYN,
    SYN_DROPPED,
    SYN_REPORT,
    EventReader,
    InputDevice,
    find_input_device,
    list_input_devices,
    seen,
)

# Axes and buttons of the kernel's gamepad API (include/uapi/linux/input-event-codes.h).
ABS_X, ABS_Y, ABS_Z, ABS_RX, ABS_RY, ABS_RZ = 0x00, 0x01, 0x02, 0x03, 0x04, 0x05
ABS_HAT0X, ABS_HAT0Y = 0x10, 0x11
BTN_SOUTH, BTN_EAST, BTN_NORTH, BTN_WEST = 0x130, 0x131, 0x133, 0x134
BTN_TL, BTN_TR, BTN_TL2, BTN_TR2 = 0x136, 0x137, 0x138, 0x139
BTN_SELECT, BTN_START, BTN_MODE = 0x13A, 0x13B, 0x13C
BTN_DPAD_UP, BTN_DPAD_DOWN, BTN_DPAD_LEFT, BTN_DPAD_RIGHT = 0x220, 0x221, 0x222, 0x223
#: ``xpad``'s D-pad as buttons on wireless pads (``dpad_to_buttons``): left, right, up, down.
BTN_TRIGGER_HAPPY1, BTN_TRIGGER_HAPPY2, BTN_TRIGGER_HAPPY3 = 0x2C0, 0x2C1, 0x2C2

#: Buttons → actions (on the press).
BUTTONS: dict[int, str] = {
    BTN_SOUTH: "start",
    BTN_EAST: "end",
    BTN_NORTH: "discard",
    BTN_WEST: "cut",
    BTN_START: "regrasp",
    BTN_TL: "point-prev",
    BTN_TR: "point-next",
    BTN_DPAD_LEFT: "point-left",
    BTN_DPAD_UP: "point-middle",
    BTN_DPAD_RIGHT: "point-right",
    BTN_TRIGGER_HAPPY1: "point-left",
    BTN_TRIGGER_HAPPY3: "point-middle",
    BTN_TRIGGER_HAPPY2: "point-right",
    BTN_SELECT: "quit",
    BTN_MODE: "quit",
}
#: The D-pad as a hat (``xpad``, ``hid-playstation``): (axis, direction) → action, when the hat
#: moves into that direction.
HAT: dict[tuple[int, int], str] = {
    (ABS_HAT0X, -1): "point-left",
    (ABS_HAT0Y, -1): "point-middle",  # up
    (ABS_HAT0X, 1): "point-right",
}
#: Centred axes (sticks) and triggers (at rest at their minimum).
STICKS = (ABS_X, ABS_Y, ABS_RY)
TRIGGERS = (ABS_Z, ABS_RZ)
#: Ranges assumed when the device does not report them (a pipe or a file; a real event node
#: does): the Xbox 360 pad's.
DEFAULT_RANGES: dict[int, tuple[int, int]] = {
    ABS_X: (-32768, 32767),
    ABS_Y: (-32768, 32767),
    ABS_RY: (-32768, 32767),
    ABS_Z: (0, 255),
    ABS_RZ: (0, 255),
}
DEFAULT_DEAD_ZONE = 0.15

#: Labels of the buttons for the help and the docs: (Xbox, PlayStation, kernel code name).
_LABELS: dict[int, str] = {
    BTN_SOUTH: "A / cross (BTN_SOUTH)",
    BTN_EAST: "B / circle (BTN_EAST)",
    BTN_NORTH: "X / triangle (BTN_NORTH)",
    BTN_WEST: "Y / square (BTN_WEST)",
    BTN_START: "Start / Options (BTN_START)",
    BTN_TL: "LB / L1 (BTN_TL)",
    BTN_TR: "RB / R1 (BTN_TR)",
    BTN_SELECT: "Back / Share (BTN_SELECT)",
    BTN_MODE: "Xbox / PS (BTN_MODE)",
}


def mapping_rows() -> list[tuple[str, str]]:
    """The gamepad's mapping as (control, what it does) rows: the table of ``--help`` and
    ``docs/teleop.md``."""
    rows = [
        ("left stick left/right", "lateral velocity (-x/+x: the patient's left/right)"),
        ("left stick up/down", "cranial/caudal velocity (+y/-y)"),
        ("right stick up/down", "ventral/dorsal velocity (+z lifts/-z)"),
        (
            "right/left trigger",
            "ventral/dorsal velocity (+z/-z), added to the right stick's (analog ABS_RZ/ABS_Z; "
            "a digital BTN_TR2/BTN_TL2 counts as full)",
        ),
        (
            "speed",
            f"proportional to the deflection beyond a {100 * DEFAULT_DEAD_ZONE:.0f} % dead "
            "zone; full deflection = the speed limit (95 % of the executor's)",
        ),
    ]
    rows += [(_LABELS[code], BUTTONS[code]) for code in _LABELS]
    rows.append(("D-pad left / up / right", "point-left / point-middle / point-right"))
    return rows


def mapping_help() -> str:
    """The mapping on one line."""
    return "; ".join(f"{control}: {action}" for control, action in mapping_rows())


def looks_like_gamepad(device: InputDevice) -> bool:
    """A device of the listing with a stick (``ABS_X``) and joystick or gamepad buttons
    (``BTN_JOYSTICK``..``BTN_THUMBR``), or a joystick handler (``jsN``)."""
    if device.path is None:
        return False
    if any(h.startswith("js") for h in device.handlers):
        return True
    return (
        device.has("EV", EV_ABS)
        and device.has("ABS", ABS_X)
        and any(device.has("KEY", code) for code in range(0x120, 0x13F))
    )


def _shaped(deflection: float, dead_zone: float) -> float:
    """0 inside the dead zone, then rising linearly to 1 at full deflection (capped)."""
    magnitude = min(abs(deflection), 1.0)
    if magnitude <= dead_zone:
        return 0.0
    return math.copysign((magnitude - dead_zone) / (1.0 - dead_zone), deflection)


def find_gamepad(spec: str | os.PathLike | None = None, devices: str | None = None) -> Path:
    """The event node ``spec`` names: None or ``""`` the first gamepad of the device list
    (:func:`looks_like_gamepad`), a path (with a ``/``) itself, else the device whose name
    contains ``spec`` (of several, the one named exactly so, else the only gamepad among them).

    Raises
    ------
    InputError
        No such device (the message names ``--gamepad`` and lists the input devices seen), or
        the device list cannot be read.
    """
    what = "--gamepad"
    text = os.fspath(spec) if spec is not None else ""
    if os.sep in text:
        return Path(text)
    if text:
        return find_input_device(text, devices, what, prefer=looks_like_gamepad)
    listing = list_input_devices(devices, what)
    pads = [d for d in listing if looks_like_gamepad(d)]
    if not pads:
        raise InputError(
            f"{what}: no gamepad found ({seen(listing)}); plug one in, or give --gamepad NAME "
            "or /dev/input/eventN"
        )
    return pads[0].path


class GamepadInput:
    """Commands from a gamepad (see the module docstring).

    Parameters
    ----------
    reader : EventReader or alike
        ``read()`` → the events that arrived (``[]`` if none, None when the device is gone);
        optionally ``absinfo(code)`` (an axis's range) and ``close()``.
    device_name : str
        For messages.
    dead_zone : float
        Fraction of full deflection around rest that counts as rest, 0..0.9.
    full_scale : float
        Velocity at full deflection as a fraction of the guide's speed limit, (0, 1].
    ranges : dict, optional
        Axis code → (minimum, maximum), overriding what the device reports.

    When the device is gone (unplugged) the velocity drops to zero and ``quit`` follows (a
    running retraction is discarded): :attr:`gone` says so afterwards.
    """

    interactive = True
    name = "gamepad"

    def __init__(
        self,
        reader: Any,
        *,
        device_name: str = "gamepad",
        dead_zone: float = DEFAULT_DEAD_ZONE,
        full_scale: float = 1.0,
        ranges: dict[int, tuple[int, int]] | None = None,
    ) -> None:
        if not 0.0 <= dead_zone <= 0.9:
            raise InputError(f"dead_zone: expected 0..0.9, got {dead_zone!r}")
        if not 0.0 < full_scale <= 1.0:
            raise InputError(f"full_scale: expected a fraction in (0, 1], got {full_scale!r}")
        self.reader, self.device_name = reader, device_name
        self.dead_zone, self.full_scale = float(dead_zone), float(full_scale)
        self._ranges = dict(DEFAULT_RANGES)
        self._values: dict[int, float] = {}
        #: Triggers whose axis is not at rest when opened (a second stick on ABS_Z/ABS_RZ, as on
        #: some generic pads, or a trigger held down) are left out: they would drive on their own.
        self.ignored_triggers: set[int] = set()
        absinfo = getattr(reader, "absinfo", None)
        for code in (*STICKS, *TRIGGERS):
            info = absinfo(code) if absinfo is not None else None
            if info is not None and info.maximum > info.minimum:
                self._ranges[code] = (info.minimum, info.maximum)
                self._values[code] = info.value
        for code, (lo, hi) in (ranges or {}).items():
            if not hi > lo:
                raise InputError(f"ranges: axis {code} needs minimum < maximum, got {lo}, {hi}")
            self._ranges[code] = (lo, hi)
        for code in TRIGGERS:
            if code in self._values and self._deflection(code) > self.dead_zone:
                self.ignored_triggers.add(code)
        self._hat = {ABS_HAT0X: 0, ABS_HAT0Y: 0}
        self._pressed: set[int] = set()
        self._pending: deque[Command] = deque()
        self._sent: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
        self._dropping = False
        self.gone = False

    # -- opening ------------------------------------------------------------------------------

    @classmethod
    def open(
        cls, spec: str | os.PathLike | None = None, devices: str | None = None, **options: Any
    ) -> GamepadInput:
        """The gamepad ``spec`` names (see :func:`find_gamepad`), opened.

        Raises
        ------
        InputError
            No such device, or it cannot be opened; the message names ``--gamepad`` and lists
            the input devices seen.
        """
        what = "--gamepad"
        path = find_gamepad(spec, devices)
        try:
            reader = EventReader(path, what)
        except InputError as exc:
            try:
                listing = seen(list_input_devices(devices, what))
            except InputError:
                listing = "the input devices cannot be listed"
            raise InputError(f"{exc}; {listing}") from None
        name = reader.device_name() or path.name
        try:
            return cls(reader, device_name=f"{name} ({path})", **options)
        except BaseException:
            reader.close()
            raise

    # -- the source protocol ------------------------------------------------------------------

    def poll(self, now: float) -> list[Command]:
        """The commands since the last poll: the velocity if it changed, then the button presses
        up to the first that the session acts on (the rest wait for the next poll)."""
        if not self.gone:
            events = self.reader.read()
            if events is None:
                self._lose()
            else:
                for event in events:
                    self._event(*event)
        out = []
        velocity = self.velocity()
        if velocity != self._sent:
            out.append(Command(VELOCITY, velocity=velocity))
            self._sent = velocity
        while self._pending:
            command = self._pending.popleft()
            out.append(command)
            if command.action in SESSION_ACTIONS:
                # Say the velocity again on the next poll: the retraction this starts (or the
                # next one) begins from the sticks as they are.
                self._sent = None if not self.gone else self._sent
                break
        return out

    @property
    def exhausted(self) -> bool:
        return self.gone and not self._pending

    def close(self) -> None:
        close = getattr(self.reader, "close", None)
        if close is not None:
            close()

    # -- state --------------------------------------------------------------------------------

    def velocity(self) -> tuple[float, float, float]:
        """The commanded velocity now, as a fraction of the speed limit (scene frame; length at
        most ``full_scale``)."""
        dz = self.dead_zone
        # The left stick: radial dead zone (a diagonal is not slower than an axis).
        sx, sy = self._deflection(ABS_X), -self._deflection(ABS_Y)  # stick up = cranial
        radius = math.hypot(sx, sy)
        scale = _shaped(radius, dz) / radius if radius > 0 else 0.0
        x, y = sx * scale, sy * scale
        up = max(self._trigger(ABS_RZ), 1.0 if BTN_TR2 in self._pressed else 0.0)
        down = max(self._trigger(ABS_Z), 1.0 if BTN_TL2 in self._pressed else 0.0)
        z = _shaped(-self._deflection(ABS_RY), dz) + _shaped(up, dz) - _shaped(down, dz)
        z = min(1.0, max(-1.0, z))
        norm = math.sqrt(x * x + y * y + z * z)
        k = self.full_scale / max(norm, 1.0)
        return (round(k * x, 6) + 0.0, round(k * y, 6) + 0.0, round(k * z, 6) + 0.0)

    def _deflection(self, code: int) -> float:
        """A stick's deflection from its centre in -1..1; a trigger's from rest in 0..1."""
        lo, hi = self._ranges[code]
        value = self._values.get(code)
        if code in TRIGGERS:
            return 0.0 if value is None else min(1.0, max(0.0, (value - lo) / (hi - lo)))
        if value is None:
            return 0.0
        return min(1.0, max(-1.0, (2.0 * (value - lo) / (hi - lo)) - 1.0))

    def _trigger(self, code: int) -> float:
        return 0.0 if code in self.ignored_triggers else self._deflection(code)

    def _event(self, kind: int, code: int, value: int) -> None:
        if kind == EV_SYN:
            if code == SYN_DROPPED:  # the kernel's buffer overflowed: the state is unknown
                self._dropping = True
            elif code == SYN_REPORT and self._dropping:
                self._dropping = False
                self._resync()
            return
        if self._dropping:  # until the next report, as the kernel's documentation says
            return
        if kind == EV_ABS:
            if code in self._hat:
                direction = (value > 0) - (value < 0)
                if direction != self._hat[code] and (code, direction) in HAT:
                    self._pending.append(Command(HAT[(code, direction)]))
                self._hat[code] = direction
            elif code in self._ranges:
                self._values[code] = value
        elif kind == EV_KEY:
            if value == 0:
                self._pressed.discard(code)
            elif value == 1 and code not in self._pressed:  # 2 is auto-repeat
                self._pressed.add(code)
                if code in BUTTONS:
                    self._pending.append(Command(BUTTONS[code]))

    def _resync(self) -> None:
        """After dropped events: the axes as the device reports them now (at rest if it does
        not say), no button held."""
        absinfo = getattr(self.reader, "absinfo", None)
        for code in (*STICKS, *TRIGGERS):
            info = absinfo(code) if absinfo is not None else None
            if info is not None:
                self._values[code] = info.value
            else:
                self._values.pop(code, None)
        self._pressed.clear()
        self._hat = {ABS_HAT0X: 0, ABS_HAT0Y: 0}

    def _lose(self) -> None:
        self.gone = True
        self._values.clear()
        self._pressed.clear()
        self._pending.append(Command("quit"))
