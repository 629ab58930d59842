"""The surgeon's confirm (the paper's foot pedal): nothing moves without it.

One abstraction, :class:`Trigger`, with a three-valued state: ``WAITING`` after it is armed,
``CONFIRMED`` once the surgeon confirms, ``STOPPED`` when they take it back.  The executor waits
for ``CONFIRMED`` before the first motion and stops the instant the state becomes ``STOPPED``.
What "taking it back" means depends on the device:

* a foot pedal (:class:`PedalTrigger`) is held: pressing confirms, **releasing** stops (a
  dead-man switch; most USB foot pedals present themselves as a keyboard, read here as a Linux
  input device by its name);
* a keyboard key (:class:`KeyTrigger`: Enter or space), an HTTP endpoint on loopback
  (:class:`HttpTrigger`) and a GUI button (:class:`ManualTrigger`) toggle: the first press
  confirms, **a second press** stops (a terminal cannot see a key being released);
* held, with a heartbeat: :class:`HttpTrigger` with ``hold=True`` (and the GUI's hold) runs
  only while its client keeps beating — a lapse of ``heartbeat`` seconds stops it, like a
  released pedal;
* :class:`AutoTrigger` confirms by itself, for simulated runs only (the executor refuses it on a
  real robot).

A real arm runs only under a hold-to-run confirm (:attr:`Trigger.dead_man`): the pedal, or a
hold with its heartbeat; the toggles would let an operator who looks away leave the arm
pulling.
"""

from __future__ import annotations

import enum
import hmac
import json
import os
import secrets
import select
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from dkmp.errors import InputError
from dkmp.robot.control.input_events import (
    EV_KEY,
    EV_SYN,
    SYN_DROPPED,
    EventReader,
    find_input_device,
)

#: The bytes of the keys that confirm a :class:`KeyTrigger`: Enter (LF, CR) and space.
CONFIRM_KEYS = frozenset(b"\n\r ")


class TriggerState(enum.Enum):
    WAITING = "waiting"
    CONFIRMED = "confirmed"
    STOPPED = "stopped"


#: Why a confirm was taken back (:attr:`Trigger.stop_cause`): each stop says which of these
#: it was, in the outcome record and the log.
STOP_CAUSES: dict[str, str] = {
    "second_press": "the confirm was pressed a second time",
    "pedal_released": "the foot pedal was released",
    "device_lost": "the confirm device stopped answering (unplugged, end of input, lost events)",
    "stop_request": "a stop was requested (POST /stop)",
    "stop_button": "the Stop button was pressed",
    "stop_key": "a stop key (Space or Esc) was pressed on the surgeon's screen",
    "tab_closed": "the controlling tab was closed",
    "tab_reloaded": "the controlling tab was reloaded",
    "control_passed": "control passed to another tab",
    "withdrawn": "the plan was withdrawn before it was confirmed (something it depends on changed)",
    "interrupted": "the program was interrupted (Ctrl-C or a stop signal)",
    "heartbeat_lost": "the held confirm's heartbeat lapsed (the client stopped holding, or hung)",
    "stopped": "stopped by the program that drives the trigger",
}


class Trigger:
    """A confirm device (see the module docstring).  Thread-safe: devices are read in a thread
    of their own, the executor polls :meth:`state` every control step."""

    #: Only a simulated robot may be driven by this trigger.
    requires_simulation = False
    #: Hold-to-run: the motion goes on only while the confirm is held (a pedal, a heartbeat);
    #: only such a trigger may drive a real arm.
    dead_man = False
    #: What the surgeon does to confirm, for prompts.
    how_to_confirm = "confirm"

    def __init__(self) -> None:
        self._state = TriggerState.WAITING
        self._changed = threading.Condition()
        self._cause: str | None = None
        self._detail = ""

    def arm(self) -> None:
        """Reset to ``WAITING`` for the next retraction (a confirm given before does not count)."""
        with self._changed:
            self._state = TriggerState.WAITING
            self._cause, self._detail = None, ""
            self._changed.notify_all()

    def state(self) -> TriggerState:
        with self._changed:
            return self._state

    @property
    def stop_cause(self) -> str | None:
        """Why it stopped (a key of :data:`STOP_CAUSES`), None while not stopped."""
        with self._changed:
            return self._cause

    @property
    def stop_detail(self) -> str:
        """The stop in words: the cause's text, and what the device added (which tab...)."""
        with self._changed:
            if self._cause is None:
                return ""
            text = STOP_CAUSES[self._cause]
            return f"{text} ({self._detail})" if self._detail else text

    def _stop(self, cause: str, detail: str = "") -> None:
        """Stop for ``cause`` (:data:`STOP_CAUSES`); the first cause of a stop is kept."""
        if cause not in STOP_CAUSES:
            raise InputError(f"stop cause: expected one of {', '.join(STOP_CAUSES)}, got {cause!r}")
        with self._changed:
            if self._state is not TriggerState.STOPPED and self._cause is None:
                self._cause, self._detail = cause, str(detail)
        self._set(TriggerState.STOPPED)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until confirmed or stopped (or ``timeout`` seconds); True when confirmed."""
        with self._changed:
            self._changed.wait_for(lambda: self._state is not TriggerState.WAITING, timeout)
            return self._state is TriggerState.CONFIRMED

    def _set(self, state: TriggerState) -> None:
        with self._changed:
            # A stop is final until the next arm(): a late confirm cannot restart the motion.
            if self._state is TriggerState.STOPPED:
                return
            self._state = state
            self._changed.notify_all()

    def _press(self) -> None:
        """A toggle press: confirm when waiting, stop when confirmed."""
        with self._changed:
            current = self._state
        if current is TriggerState.WAITING:
            self._set(TriggerState.CONFIRMED)
        else:
            self._stop("second_press")

    def close(self) -> None:
        """Release the device (idempotent)."""

    def __enter__(self) -> Trigger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Heartbeat:
    """The dead-man part of a held confirm: while confirmed, :meth:`beat` must come at least
    every ``timeout`` seconds, or ``trigger`` stops (``heartbeat_lost``).  A thread of its own
    watches, so a hung client stops the arm as surely as a released pedal."""

    def __init__(self, trigger: Trigger, timeout: float) -> None:
        if not 0.01 <= timeout <= 5.0:
            raise InputError(f"heartbeat: expected 0.01..5 s, got {timeout!r}")
        self.trigger, self.timeout = trigger, float(timeout)
        self._last = time.monotonic()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True, name="dkmp-heartbeat")
        self._thread.start()

    def beat(self) -> None:
        self._last = time.monotonic()

    def _watch(self) -> None:
        # While confirmed it sleeps until the beat is due (not in fixed steps: the stop comes
        # at the lapse, not up to a step after it); otherwise it looks now and then.
        while True:
            if self.trigger.state() is TriggerState.CONFIRMED:
                left = self._last + self.timeout - time.monotonic()
                if left < 0:
                    self.trigger._stop("heartbeat_lost", f"none for {self.timeout - left:.3f} s")
                    left = self.timeout
            else:
                left = self.timeout / 5
            if self._closing.wait(max(left, 1e-3)):
                return

    def close(self) -> None:
        self._closing.set()
        self._thread.join(timeout=1)


class ManualTrigger(Trigger):
    """Confirmed and stopped by calls: the GUI's confirm and stop buttons, and tests."""

    how_to_confirm = "press Confirm"

    def confirm(self) -> None:
        self._set(TriggerState.CONFIRMED)

    def stop(self, cause: str = "stopped", detail: str = "") -> None:
        """Stop, for ``cause`` (:data:`STOP_CAUSES`)."""
        self._stop(cause, detail)

    def press(self) -> None:
        """A toggle press (confirm, then stop)."""
        self._press()


class AutoTrigger(ManualTrigger):
    """Confirms as soon as it is armed.  Simulation only."""

    requires_simulation = True
    how_to_confirm = "nothing (auto-confirm, simulation only)"

    def arm(self) -> None:
        super().arm()
        self.confirm()


class HttpTrigger(Trigger):
    """An HTTP endpoint on loopback: ``POST /confirm`` confirms, ``POST /stop`` (or a second
    ``POST /confirm``) stops, ``GET /state`` returns ``{"state": ...}``; with ``hold=True`` the
    confirm is held: ``POST /beat`` at least every ``heartbeat`` seconds keeps it, a lapse
    stops it.

    Every request carries the token made at each start (:attr:`token`; header
    ``X-Dkmp-Token`` or ``?token=``), so no other program can confirm; a request with an
    ``Origin`` header (every request a web page makes) is refused, so no page open in a
    browser on the same machine can.  :attr:`url` includes the token.

    Parameters
    ----------
    port : int
        TCP port on 127.0.0.1 (0 picks a free one; see :attr:`port`).
    host : str
        Only loopback addresses are accepted: a confirm must come from the operator's machine.
    hold : bool
        A held confirm with a heartbeat (the only kind a real arm accepts).
    heartbeat : float
        Longest gap (s) between two beats of a held confirm.
    """

    how_to_confirm = "POST /confirm"

    def __init__(
        self, port: int = 0, host: str = "127.0.0.1", hold: bool = False, heartbeat: float = 0.2
    ) -> None:
        super().__init__()
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise InputError(f"host: the confirm endpoint serves on loopback only, got {host!r}")
        self.token = secrets.token_urlsafe(16)
        self.dead_man = bool(hold)
        self._heartbeat = Heartbeat(self, heartbeat) if hold else None
        if hold:
            self.how_to_confirm = (
                f"POST /confirm, then POST /beat at least every {heartbeat} s while it runs"
            )
        trigger = self

        class Handler(BaseHTTPRequestHandler):
            def _allowed(self) -> bool:
                if self.headers.get("Origin") is not None:
                    self._reply(403, {"error": "requests from a web page are refused"})
                    return False
                given = (
                    self.headers.get("X-Dkmp-Token")
                    or parse_qs(urlsplit(self.path).query).get("token", [""])[0]
                )
                if not hmac.compare_digest(given, trigger.token):
                    self._reply(403, {"error": "missing or wrong token"})
                    return False
                return True

            def do_POST(self) -> None:  # noqa: N802 (the stdlib's name)
                if not self._allowed():
                    return
                path = urlsplit(self.path).path
                if path == "/confirm":
                    if trigger._heartbeat is not None:
                        trigger._heartbeat.beat()
                    trigger._press()
                elif path == "/stop":
                    trigger._stop("stop_request")
                elif path == "/beat" and trigger._heartbeat is not None:
                    trigger._heartbeat.beat()
                else:
                    self._reply(404, {"error": f"unknown endpoint {path}"})
                    return
                self._reply(200, {"state": trigger.state().value})

            def do_GET(self) -> None:  # noqa: N802
                if not self._allowed():
                    return
                if urlsplit(self.path).path != "/state":
                    self._reply(404, {"error": f"unknown endpoint {self.path}"})
                    return
                self._reply(200, {"state": trigger.state().value})

            def _reply(self, code: int, body: dict) -> None:
                data = json.dumps(body).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args: object) -> None:  # keep the terminal quiet
                return

        try:
            self._server = ThreadingHTTPServer((host, port), Handler)
        except OSError as exc:
            raise InputError(
                f"port: cannot serve the confirm endpoint on {host}:{port} ({exc})"
            ) from None
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    @property
    def url(self) -> str:
        """The endpoint's base address; requests add ``?token=`` :attr:`token`."""
        return f"http://127.0.0.1:{self.port}"

    def close(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat.close()
        if self._thread.is_alive():
            self._server.shutdown()
            self._server.server_close()
            self._thread.join(timeout=2)


class KeyTrigger(Trigger):
    """A key of the terminal: Enter (or space) confirms, any key after that stops (other keys
    before the confirm are ignored: they do not confirm).

    Reads the terminal in a thread; works on a TTY (in non-canonical mode, so single keys count)
    and, for scripts, on a pipe (each line is a press).
    """

    how_to_confirm = "press Enter"

    def __init__(self, stream=None) -> None:
        super().__init__()
        self._stream = stream if stream is not None else sys.stdin
        self._closing = threading.Event()
        self._restore = None
        fd = self._stream.fileno()
        if os.isatty(fd):
            import termios
            import tty

            self._restore = (fd, termios.tcgetattr(fd))
            tty.setcbreak(fd)
        self._thread = threading.Thread(target=self._read, args=(fd,), daemon=True)
        self._thread.start()

    def _read(self, fd: int) -> None:
        while not self._closing.is_set():
            ready, _, _ = select.select([fd], [], [], 0.05)
            if not ready:
                continue
            data = os.read(fd, 64)
            if not data:  # end of input: nobody can confirm or stop any more
                self._stop("device_lost", "end of input")
                return
            # On a terminal a key is a byte; from a pipe, a line.
            keys = list(data) if self._restore is not None else [10] * data.count(b"\n")
            for key in keys:
                if self.state() is TriggerState.WAITING and key not in CONFIRM_KEYS:
                    continue  # only Enter and space confirm
                self._press()

    def close(self) -> None:
        self._closing.set()
        self._thread.join(timeout=1)
        if self._restore is not None:
            import termios

            fd, attrs = self._restore
            termios.tcsetattr(fd, termios.TCSADRAIN, attrs)
            self._restore = None


class PedalTrigger(Trigger):
    """A USB foot pedal read as a Linux input device: pressed confirms, released stops (a
    dead-man switch: the one confirm besides a heartbeat hold that may drive a real arm).

    Parameters
    ----------
    device : path-like or None
        The ``/dev/input/eventN`` to read; or give ``name``.
    name : str or None
        Part of the device's name (as in ``/proc/bus/input/devices``), e.g. ``"FootSwitch"``.
    key_code : int or None
        Only this key code counts (most pedals send one key); ``None``: any key.
    """

    how_to_confirm = "hold the pedal down (releasing it stops)"
    dead_man = True

    def __init__(
        self,
        device: str | os.PathLike | None = None,
        name: str | None = None,
        key_code: int | None = None,
    ) -> None:
        super().__init__()
        if (device is None) == (name is None):
            raise InputError("pedal: give either the input device or its name")
        path = Path(device) if device is not None else find_input_device(name)
        self._reader = EventReader(path, what="pedal")
        self.device = path
        self._key = key_code
        #: Why reading the device failed (``repr`` of the error), if it did.
        self.read_error: str | None = None
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            while not self._closing.is_set():
                events = self._reader.read(timeout=0.05)
                if events is None:  # unplugged: a pedal that is gone cannot be held
                    return
                for kind, code, value in events:
                    if kind == EV_SYN and code == SYN_DROPPED:
                        # The kernel's buffer overflowed: the release may be among the lost
                        # events, so the pedal no longer counts as held.
                        self._stop("device_lost", "input events were lost")
                        continue
                    if kind != EV_KEY or (self._key is not None and code != self._key):
                        continue
                    if value == 1:  # key down
                        self._set(TriggerState.CONFIRMED)
                    elif value == 0:  # key up
                        self._stop("pedal_released")
                    # value 2 is auto-repeat while held: nothing changes
        except Exception as exc:  # noqa: BLE001 (kept for the record; the pedal stops below)
            self.read_error = repr(exc)
        finally:
            # However the reading ends (unplugged, an error, closed), a pedal nobody reads
            # cannot be held.
            self._stop("device_lost", self.read_error or "the pedal is no longer read")

    def close(self) -> None:
        self._closing.set()
        self._thread.join(timeout=1)
        self._reader.close()


def make_trigger(kind: str, *, port: int = 0, pedal: str | None = None) -> Trigger:
    """A trigger by name: ``key``, ``http``, ``pedal`` (``pedal`` = device path or name) or
    ``auto``."""
    if kind == "key":
        return KeyTrigger()
    if kind == "http":
        return HttpTrigger(port)
    if kind == "pedal":
        if not pedal:
            raise InputError("--pedal: name or /dev/input/eventN of the foot pedal is needed")
        if pedal.startswith("/dev/"):
            return PedalTrigger(device=pedal)
        return PedalTrigger(name=pedal)
    if kind == "auto":
        return AutoTrigger()
    raise InputError(f"trigger: expected one of key, http, pedal, auto; got {kind!r}")
