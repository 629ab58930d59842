"""An ATI Net F/T (or Axia) force-torque sensor over UDP: the box's Raw Data Transfer protocol.

RDT, as ATI publishes it: requests go to UDP port 49152 as 8 bytes, big-endian (uint16 header
``0x1234``, uint16 command, uint32 sample count; 0 = stream until told to stop); the box answers
each with records of 36 bytes, big-endian (uint32 RDT sequence, uint32 F/T sequence, uint32
status, six int32 counts Fx Fy Fz Tx Ty Tz).  Counts become newtons and newton-metres by the
box's calibration (``counts_per_force``, ``counts_per_torque``: its web page, or
``netftapi2.xml``'s ``cfgcpf`` / ``cfgcpt``; 1 000 000 is the Net F/T's factory value).

Only the standard library is needed.  Tested against a UDP server in the test that speaks the
protocol (``tests/hardware/rdt_server.py``); it has not run against a real box.
"""

from __future__ import annotations

import socket
import struct
import time

import numpy as np

from dkmp.errors import InputError
from dkmp.hardware.force import SensorError, SensorReading

#: The box's RDT port.
RDT_PORT = 49152
RDT_HEADER = 0x1234
#: Commands of an RDT request.
CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_SET_SOFTWARE_BIAS = 0x0042
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")
#: The largest UDP datagram: a buffered stream packs up to 40 records into one, and a short
#: buffer would cut the newest off silently.
MAX_DATAGRAM = 65535
#: The factory calibration of a Net F/T: counts per N and per N m.
FACTORY_COUNTS = 1_000_000.0


def request(command: int, samples: int = 0) -> bytes:
    """An RDT request of ``command`` for ``samples`` records (0: until stopped)."""
    return REQUEST.pack(RDT_HEADER, command, samples)


def parse_record(data: bytes) -> tuple[int, int, int, tuple[int, ...]]:
    """``(rdt_sequence, ft_sequence, status, counts)`` of one 36-byte record."""
    if len(data) != RECORD.size:
        raise ValueError(f"an RDT record is {RECORD.size} bytes, got {len(data)}")
    fields = RECORD.unpack(data)
    return fields[0], fields[1], fields[2], fields[3:]


class NetFTSensor:
    """The latest reading of a Net F/T box, streamed over UDP.

    Parameters
    ----------
    host : str
        The box's address.
    port : int
        Its RDT port (49152).
    counts_per_force, counts_per_torque : float
        The box's calibration (counts per N, per N m).
    connect_timeout : float
        Seconds :meth:`connect` waits for the first record.

    Notes
    -----
    :meth:`read` drains every record that has arrived and keeps the newest (by RDT sequence,
    which wraps at 2³²); its stamp is the monotonic time it was drained.  When nothing new has
    arrived it returns the last reading with its old stamp, so a stream that stops shows as a
    stamp that does not advance (the executor's ``stale_force``).  A record whose status word is
    not zero (a saturated gauge, a broken cable: ATI's status bits) is a :class:`SensorError`.
    """

    clock = "monotonic"

    def __init__(
        self,
        host: str,
        port: int = RDT_PORT,
        counts_per_force: float = FACTORY_COUNTS,
        counts_per_torque: float = FACTORY_COUNTS,
        connect_timeout: float = 0.5,
    ) -> None:
        if not isinstance(host, str) or not host:
            raise InputError(f"ft host: expected an address, got {host!r}")
        if not isinstance(port, int) or not 0 < port < 65536:
            raise InputError(f"ft port: expected 1..65535, got {port!r}")
        for name, value in (
            ("counts_per_force", counts_per_force),
            ("counts_per_torque", counts_per_torque),
            ("connect_timeout", connect_timeout),
        ):
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a positive number, got {value!r}")
        self.host, self.port = host, port
        self.name = f"Net F/T at {host}:{port}"
        self.counts_per_force = float(counts_per_force)
        self.counts_per_torque = float(counts_per_torque)
        self.connect_timeout = float(connect_timeout)
        self._socket: socket.socket | None = None
        self._last: SensorReading | None = None
        self._rdt_sequence: int | None = None
        #: Records the box sent that never arrived (gaps in the RDT sequence), for the record.
        self.lost = 0

    # -- the connection --------------------------------------------------------------------

    def connect(self) -> None:
        """Open the socket, start the stream, and wait for the first record."""
        if self._socket is not None:
            return
        # A new stream: the box numbers its records from 1 again after a start request.
        self._last, self._rdt_sequence = None, None
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect((self.host, self.port))
            sock.send(request(CMD_START_REALTIME))
        except OSError as exc:
            raise SensorError(
                f"{self.name}: cannot start the stream ({exc.strerror or exc})"
            ) from None
        self._socket = sock
        deadline = time.monotonic() + self.connect_timeout
        try:
            while self._last is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SensorError(
                        f"{self.name}: no data within {self.connect_timeout} s (is the box on, "
                        "its address right, and RDT enabled on its web page?)"
                    )
                sock.settimeout(left)
                try:
                    self._take(sock.recv(MAX_DATAGRAM))
                except TimeoutError:
                    continue
                except OSError as exc:  # e.g. ICMP port unreachable from a host without the box
                    raise SensorError(f"{self.name}: {exc.strerror or exc}") from None
            sock.setblocking(False)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Stop the stream and close the socket (safe to call twice)."""
        sock, self._socket = self._socket, None
        if sock is None:
            return
        try:
            sock.send(request(CMD_STOP))
        except OSError:
            pass  # the box may already be gone; the socket is closed either way
        sock.close()

    def set_software_bias(self) -> None:
        """Ask the box to zero itself (its own tare; dkmp's executor tares in software too)."""
        self._require().send(request(CMD_SET_SOFTWARE_BIAS))

    # -- reading ---------------------------------------------------------------------------

    def read(self) -> SensorReading:
        """The newest reading (see the class notes)."""
        sock = self._require()
        while True:
            try:
                data = sock.recv(MAX_DATAGRAM)
            except BlockingIOError:
                break
            except OSError as exc:
                raise SensorError(
                    f"{self.name}: the stream failed ({exc.strerror or exc})"
                ) from None
            self._take(data)
        if self._last is None:  # pragma: no cover - connect() waits for one
            raise SensorError(f"{self.name}: no reading yet")
        return self._last

    def _require(self) -> socket.socket:
        if self._socket is None:
            raise SensorError(f"{self.name}: not connected (call connect() first)")
        return self._socket

    def _take(self, data: bytes) -> None:
        """Parse one datagram (one or more records) and keep its newest record."""
        if not data or len(data) % RECORD.size:
            raise SensorError(
                f"{self.name}: a datagram of {len(data)} bytes is not whole RDT records "
                f"({RECORD.size} bytes each): is this a Net F/T?"
            )
        now = time.monotonic()
        for k in range(0, len(data), RECORD.size):
            rdt, ft, status, counts = parse_record(data[k : k + RECORD.size])
            if status != 0:
                raise SensorError(
                    f"{self.name}: the box reports status 0x{status:08x} (a fault: see its "
                    "status bits in ATI's manual; a saturated gauge, a broken cable)"
                )
            if self._rdt_sequence is not None:
                ahead = (rdt - self._rdt_sequence) % 2**32
                if ahead == 0 or ahead >= 2**31:  # a repeat or an old record: not newer
                    continue
                self.lost += ahead - 1
            self._rdt_sequence = rdt
            force = np.array(counts[:3], dtype=float) / self.counts_per_force
            torque = np.array(counts[3:], dtype=float) / self.counts_per_torque
            self._last = SensorReading(force, torque, now, ft)
