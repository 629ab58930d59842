"""Test helper: a UDP server on loopback that speaks ATI's Raw Data Transfer as a Net F/T box
does (see :mod:`dkmp.hardware.netft` for the protocol), in a thread.

It answers a start request (command 0x0002) by streaming one record per ``period`` to the
requester until a stop request (0x0000); ``counts()`` gives each record's six counts.  A test
can pause the stream, set a status word, send a datagram that is not a record, or replay an
old record.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable

REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")


class RdtServer:
    def __init__(self, counts: Callable[[], tuple[int, ...]], period: float | None = 0.001) -> None:
        """``period`` None: no stream of its own; the test sends with :meth:`send_record`."""
        self.counts, self.period = counts, period
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.01)
        self.port = self.sock.getsockname()[1]
        self.commands: list[int] = []
        self.client = None
        self.streaming = False
        self.paused = False
        self.status = 0
        self.rdt = 0
        self.sent: list[bytes] = []
        #: Set by the server's loop once it has seen ``paused`` (nothing more is in flight:
        #: a datagram sent on loopback is in the receiver's buffer when sendto returns).
        self.quiet = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def record(self) -> bytes:
        self.rdt = (self.rdt + 1) % 2**32
        return RECORD.pack(self.rdt, self.rdt * 4, self.status, *self.counts())

    def pause(self) -> None:
        """Stop streaming, and return once the loop has (no record sent after this)."""
        self.quiet.clear()
        self.paused = True
        if not self.quiet.wait(5):
            raise AssertionError("the RDT server did not pause")

    def send_record(self) -> None:
        """One record now, from the caller's thread (in the receiver's buffer on return)."""
        if self.streaming and not self.paused:
            data = self.record()
            self.sent.append(data)
            self.sock.sendto(data, self.client)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.client)

    def _run(self) -> None:
        next_send = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(64)
                header, command, _ = REQUEST.unpack(data)
                if header == 0x1234:
                    self.commands.append(command)
                    self.client = addr
                    if command == 0x0002:
                        self.rdt = 0  # a box numbers its records from 1 on every start
                        if self.period is None:  # the first record at once, the rest by hand
                            self.streaming = True
                            self.send_record()
                    self.streaming = command == 0x0002 or (self.streaming and command == 0x0042)
            except (TimeoutError, BlockingIOError):
                pass
            now = time.monotonic()
            if self.paused:
                self.quiet.set()
            else:
                self.quiet.clear()
            auto = self.period is not None
            if auto and self.streaming and not self.paused and now >= next_send:
                data = self.record()
                self.sent.append(data)
                self.sock.sendto(data, self.client)
                next_send = now + self.period
            wait = next_send - time.monotonic() if auto else 0.01
            self.sock.settimeout(max(1e-4, min(0.01, wait)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()
