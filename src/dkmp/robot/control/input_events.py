"""Linux input devices read directly: ``/proc/bus/input/devices`` and ``/dev/input/eventN``.

The foot pedal (:class:`dkmp.robot.control.trigger.PedalTrigger`) and the gamepad
(:class:`dkmp.assist.gamepad.GamepadInput`) both read the kernel's evdev interface with this
module: the device list to find a device by name, the ``struct input_event`` records of its
event node, and two read-only ioctls (the device's name and an axis's range).  Only the standard
library is used (``os``, ``struct``, ``fcntl``), so nothing needs compiling; off Linux there
are no such devices and the lookups say so.
"""

from __future__ import annotations

import fcntl
import os
import select
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

from dkmp.errors import InputError

#: ``struct input_event`` of the Linux input subsystem (native layout; on 64-bit systems
#: 24 bytes): ``struct timeval`` (two longs), type and code (unsigned short), value (int).
INPUT_EVENT = struct.Struct("llHHi")
EV_SYN, EV_KEY, EV_ABS = 0x00, 0x01, 0x03
SYN_REPORT, SYN_DROPPED = 0, 3
#: The kernel's device list (a module attribute so that tests can point it at a fake listing).
DEVICES = "/proc/bus/input/devices"

_WORD_BITS = 8 * struct.calcsize("l")  # the bitmasks of the listing are printed in longs
_ABSINFO = struct.Struct("6i")  # struct input_absinfo: value, minimum, maximum, fuzz, flat, res


class InputEvent(NamedTuple):
    """One event: its type (``EV_KEY``, ``EV_ABS``, ...), code and value."""

    kind: int
    code: int
    value: int


class AbsInfo(NamedTuple):
    """An absolute axis as the kernel describes it (``EVIOCGABS``)."""

    value: int
    minimum: int
    maximum: int
    fuzz: int
    flat: int
    resolution: int


def encode(kind: int, code: int, value: int, seconds: int = 0, micros: int = 0) -> bytes:
    """One event in the kernel's layout (for fakes and tests)."""
    return INPUT_EVENT.pack(seconds, micros, kind, code, value)


def decode(buffer: bytes) -> tuple[list[InputEvent], bytes]:
    """The whole events at the start of ``buffer``, and the bytes of a partial one left over."""
    size = INPUT_EVENT.size
    whole = len(buffer) - len(buffer) % size
    events = [
        InputEvent(kind, code, value)
        for _, _, kind, code, value in INPUT_EVENT.iter_unpack(buffer[:whole])
    ]
    return events, buffer[whole:]


@dataclass(frozen=True)
class InputDevice:
    """One block of the device list."""

    name: str
    handlers: tuple[str, ...]
    #: The ``B:`` bitmasks (``EV``, ``KEY``, ``ABS``, ...) as integers.
    bits: dict[str, int] = field(default_factory=dict)

    @property
    def path(self) -> Path | None:
        """Its ``/dev/input/eventN`` (None if it has no event handler)."""
        events = [h for h in self.handlers if h.startswith("event")]
        return Path("/dev/input") / events[0] if events else None

    def has(self, mask: str, bit: int) -> bool:
        return bool(self.bits.get(mask, 0) >> bit & 1)

    def __str__(self) -> str:
        where = self.path.name if self.path is not None else "no event node"
        return f"{self.name!r} ({where})"


def _bitmask(text: str) -> int:
    value = 0
    for word in text.split():
        value = (value << _WORD_BITS) | int(word, 16)
    return value


def list_input_devices(devices: str | os.PathLike | None = None, what: str = "input") -> list:
    """The input devices of the kernel's listing (``/proc/bus/input/devices``).

    Raises
    ------
    InputError
        The listing cannot be read (the message starts with ``what``).
    """
    source = Path(devices if devices is not None else DEVICES)
    try:
        text = source.read_text(errors="replace")
    except OSError as exc:
        raise InputError(
            f"{what}: cannot list the input devices ({source}: {exc.strerror or exc})"
        ) from None
    found = []
    for block in text.split("\n\n"):
        name, handlers, bits = "", (), {}
        for line in block.splitlines():
            if line.startswith("N: Name="):
                name = line.split("=", 1)[1].strip().strip('"')
            elif line.startswith("H: Handlers="):
                handlers = tuple(line.split("=", 1)[1].split())
            elif line.startswith("B: ") and "=" in line:
                key, _, mask = line[3:].partition("=")
                try:
                    bits[key.strip()] = _bitmask(mask)
                except ValueError:
                    continue
        if name or handlers:
            found.append(InputDevice(name, handlers, bits))
    return found


def seen(devices: list[InputDevice]) -> str:
    """The devices of a listing, for error messages."""
    if not devices:
        return "no input devices seen"
    return "input devices seen: " + ", ".join(str(d) for d in devices)


def find_input_device(
    name: str,
    devices: str | os.PathLike | None = None,
    what: str = "pedal",
    prefer: Callable[[InputDevice], bool] | None = None,
) -> Path:
    """The ``/dev/input/eventN`` of the input device whose name contains ``name``
    (case-insensitive).

    When several match, the one named exactly ``name`` is taken, else the only one that
    ``prefer`` accepts (a gamepad presents its motion sensors and touchpad as further devices).

    Raises
    ------
    InputError
        No device matches, or several do; the message starts with ``what`` and lists the
        devices seen.
    """
    listing = list_input_devices(devices, what)
    found = [d for d in listing if name.lower() in d.name.lower() and d.path is not None]
    if len(found) > 1:
        exact = [d for d in found if d.name.lower() == name.lower()]
        preferred = [d for d in found if prefer is not None and prefer(d)]
        found = exact if len(exact) == 1 else preferred if preferred else found
    if not found:
        source = devices if devices is not None else DEVICES
        raise InputError(
            f"{what}: no input device named like {name!r} ({seen(listing)}; from {source})"
        )
    if len(found) > 1:
        names = ", ".join(str(d) for d in found)
        raise InputError(f"{what}: {name!r} matches several devices ({names}); be more precise")
    return found[0].path


def _ioc_read(number: int, size: int) -> int:
    """``_IOR('E', number, size)`` of the generic ioctl encoding (x86, ARM, RISC-V)."""
    return (2 << 30) | (size << 16) | (ord("E") << 8) | number


class EventReader:
    """The event node of an input device, opened read-only and non-blocking.

    Raises
    ------
    InputError
        It cannot be opened (the message starts with ``what`` and names the path).
    """

    def __init__(self, path: str | os.PathLike, what: str = "input") -> None:
        self.path = Path(path)
        try:
            self._fd: int | None = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as exc:
            reason = exc.strerror or str(exc)
            if isinstance(exc, PermissionError):
                reason += "; reading /dev/input needs the 'input' group or a udev rule"
            raise InputError(f"{what}: cannot open {self.path} ({reason})") from None
        self._buffer = b""
        self._gone = False

    def fileno(self) -> int:
        if self._fd is None:
            raise ValueError("the event reader is closed")
        return self._fd

    def read(self, timeout: float = 0.0) -> list[InputEvent] | None:
        """The events that arrived (waiting up to ``timeout`` s for the first); ``[]`` if none,
        None once the device is gone (unplugged, or the end of a pipe or file)."""
        if self._fd is None or self._gone:
            return None
        if timeout > 0 and not select.select([self._fd], [], [], timeout)[0]:
            return []
        chunk_size = INPUT_EVENT.size * 64
        data = b""
        while True:
            try:
                chunk = os.read(self._fd, chunk_size)
            except BlockingIOError:
                break
            except OSError:  # ENODEV: unplugged
                self._gone = True
                break
            if not chunk:
                self._gone = True
                break
            data += chunk
            if len(chunk) < chunk_size:
                break
        events, self._buffer = decode(self._buffer + data)
        if not events and self._gone:
            return None
        return events

    def absinfo(self, code: int) -> AbsInfo | None:
        """The range of absolute axis ``code`` (None if the device does not say: a pipe or a
        file, or an axis it lacks)."""
        buf = bytearray(_ABSINFO.size)
        try:
            fcntl.ioctl(self.fileno(), _ioc_read(0x40 + code, _ABSINFO.size), buf)
        except (OSError, ValueError):
            return None
        return AbsInfo(*_ABSINFO.unpack(buf))

    def device_name(self) -> str | None:
        """The device's name (``EVIOCGNAME``), None if it does not say."""
        buf = bytearray(256)
        try:
            fcntl.ioctl(self.fileno(), _ioc_read(0x06, len(buf)), buf)
        except (OSError, ValueError):
            return None
        return bytes(buf).split(b"\0", 1)[0].decode(errors="replace") or None

    def close(self) -> None:
        """Close the node (idempotent)."""
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None
