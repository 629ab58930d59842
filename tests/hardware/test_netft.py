"""The Net F/T backend against a UDP server that speaks ATI's RDT (tests/hardware/rdt_server.py),
and the mounted sensor in the robot base frame."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from dkmp.errors import InputError
from dkmp.hardware.force import MountedSensor, SensorError
from dkmp.hardware.netft import NetFTSensor, parse_record, request

from .rdt_server import RECORD, RdtServer

COUNTS = (1_250_000, -2_500_000, 3_000_001, 10_000, -20_000, 30_000)


def _wait(condition, timeout=2.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.002)


@pytest.fixture
def server():
    s = RdtServer(lambda: COUNTS)
    yield s
    s.close()


def test_the_protocol_bytes_are_atis():
    assert request(0x0002) == bytes.fromhex("1234 0002 00000000")
    assert request(0x0000, 5) == bytes.fromhex("1234 0000 00000005")
    record = RECORD.pack(7, 28, 0, *COUNTS)
    assert len(record) == 36 and parse_record(record) == (7, 28, 0, COUNTS)
    with pytest.raises(ValueError, match="36 bytes"):
        parse_record(record[:-1])


def test_it_streams_counts_as_newtons_and_stops_on_close(server):
    sensor = NetFTSensor("127.0.0.1", server.port, counts_per_force=1e6, counts_per_torque=1e5)
    sensor.connect()
    try:
        assert server.commands == [0x0002]
        reading = sensor.read()
        # One IEEE division each: exactly what numpy's division of the same numbers gives.
        np.testing.assert_array_equal(reading.force, np.array(COUNTS[:3], float) / 1e6)
        np.testing.assert_array_equal(reading.torque, np.array(COUNTS[3:], float) / 1e5)
        first = reading.stamp
        _wait(lambda: sensor.read().stamp > first)  # new records: the stamp advances
        assert sensor.read().sequence > reading.sequence
    finally:
        sensor.close()
    _wait(lambda: server.commands[-1] == 0x0000)
    sensor.close()  # twice is fine


def test_a_second_connect_starts_a_new_stream(server):
    """The box numbers its records from 1 again after each start: a reconnect must neither
    hand back the old reading nor take the new records for old ones."""
    sensor = NetFTSensor("127.0.0.1", server.port)
    sensor.connect()
    _wait(lambda: sensor.read().sequence > 400)  # well past the new stream's first numbers
    sensor.close()
    with pytest.raises(SensorError, match="not connected"):
        sensor.read()
    sensor.connect()
    try:
        first = sensor.read()
        assert first.sequence < 400
        _wait(lambda: sensor.read().sequence > first.sequence)
    finally:
        sensor.close()


def test_a_stream_that_stops_keeps_its_last_stamp(server):
    sensor = NetFTSensor("127.0.0.1", server.port)
    sensor.connect()
    try:
        server.pause()
        last = sensor.read()  # drains what was sent
        time.sleep(0.02)
        again = sensor.read()
        assert again.stamp == last.stamp and again.sequence == last.sequence
    finally:
        sensor.close()


def test_lost_records_are_counted_and_an_old_one_is_ignored(server):
    sensor = NetFTSensor("127.0.0.1", server.port)
    sensor.connect()
    try:
        server.pause()
        newest = sensor.read()
        old = RECORD.pack(1, 4, 0, *(9_000_000,) * 6)  # an old record arriving late
        server.send_raw(old)
        server.rdt += 5  # five records lost on the way
        server.send_raw(server.record())
        lost_before = sensor.lost
        reading = sensor.read()
        assert reading.sequence == server.rdt * 4 and sensor.lost == lost_before + 5
        assert reading.sequence > newest.sequence and reading.force[0] == 1.25
    finally:
        sensor.close()


def test_a_status_word_is_a_one_line_sensor_error(server):
    sensor = NetFTSensor("127.0.0.1", server.port)
    sensor.connect()
    try:
        server.pause()
        server.status = 0x80010000
        server.send_raw(server.record())
        with pytest.raises(SensorError, match=r"Net F/T at 127\.0\.0\.1:\d+: the box reports "
                           r"status 0x80010000") as info:  # fmt: skip
            sensor.read()
        assert "\n" not in str(info.value)
    finally:
        sensor.close()


def test_a_datagram_that_is_not_records_is_refused(server):
    sensor = NetFTSensor("127.0.0.1", server.port)
    sensor.connect()
    try:
        server.pause()
        sensor.read()
        server.send_raw(b"hello")
        with pytest.raises(SensorError, match=r"a datagram of 5 bytes is not whole RDT records"):
            sensor.read()
    finally:
        sensor.close()


def test_no_box_is_one_line_naming_it():
    # A port with nobody behind it on loopback: refused (ICMP), or silent until the timeout.
    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    sensor = NetFTSensor("127.0.0.1", port, connect_timeout=0.2)
    with pytest.raises(SensorError, match=rf"^Net F/T at 127\.0\.0\.1:{port}: ") as info:
        sensor.connect()
    assert "\n" not in str(info.value)
    with pytest.raises(SensorError, match="not connected"):
        sensor.read()
    # A box that is there but silent (RDT off): the timeout, named.
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    try:
        sensor = NetFTSensor("127.0.0.1", silent.getsockname()[1], connect_timeout=0.1)
        with pytest.raises(SensorError, match=r"no data within 0\.1 s \(is the box on"):
            sensor.connect()
    finally:
        silent.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"host": ""}, "ft host: expected an address"),
        ({"port": 0}, "ft port: expected 1..65535"),
        ({"counts_per_force": 0}, "counts_per_force: expected a positive number"),
        ({"counts_per_torque": float("nan")}, "counts_per_torque: expected a positive"),
    ],
)
def test_bad_settings_are_named(kwargs, match):
    with pytest.raises(InputError, match=match):
        NetFTSensor(**{"host": "127.0.0.1", **kwargs})


class _Fixed:
    clock, name = "monotonic", "fixed sensor"

    def __init__(self, force, torque):
        from dkmp.hardware.force import SensorReading

        self.reading = SensorReading(np.asarray(force, float), np.asarray(torque, float), 1.5, 3)

    def connect(self):
        pass

    def close(self):
        pass

    def read(self):
        return self.reading


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_stuck_sensor_stays_stuck_in_the_base_frame_whatever_the_encoders_say():
    """The orientation jitters in its last bits (joint encoders); an unchanged sensor reading
    must come out bit-identical, so the executor's frozen-value check sees it."""
    sensor = _Fixed([0.3, -0.2, 1.1], [0.0, 0.0, 0.0])
    jitter = iter(range(100))

    def orientation():
        k = next(jitter)
        return _rot_z(np.pi / 3 + k * 1e-15)

    mounted = MountedSensor(sensor, _rot_z(0.1), orientation)
    first = mounted.read()[0]
    assert all(np.array_equal(mounted.read()[0], first) for _ in range(5))
    sensor.reading = type(sensor.reading)(np.array([0.3, -0.2, 1.2]), np.zeros(3), 1.6, 4)
    assert not np.array_equal(mounted.read()[0], first)  # a live reading goes through


def test_the_mounted_sensor_reads_in_the_base_frame():
    # Sensor x along the EE's y (mounted 90° about z); the EE turned 90° about z in the base:
    # sensor x ends up along base -x.  With sign -1 (the sensor reports what the tool exerts).
    sensor = _Fixed([1.0, 0.0, 0.5], [0.0, 0.2, 0.0])
    mounted = MountedSensor(sensor, _rot_z(np.pi / 2), lambda: _rot_z(np.pi / 2), sign=-1)
    force, torque, stamp = mounted.read()
    # Two products of exact-ish rotations (cos(π/2) = 6e-17): a few ulps of 1.
    np.testing.assert_allclose(force, [1.0, 0.0, -0.5], rtol=0, atol=1e-15)
    np.testing.assert_allclose(torque, [0.0, 0.2, 0.0], rtol=0, atol=1e-15)
    assert stamp == 1.5 and mounted.clock == "monotonic"
    with pytest.raises(InputError, match="mount: not a rotation"):
        MountedSensor(sensor, np.diag([1.0, 1.0, -1.0]), lambda: np.eye(3))
    with pytest.raises(InputError, match="sign: expected 1 or -1"):
        MountedSensor(sensor, np.eye(3), lambda: np.eye(3), sign=2)
    broken = MountedSensor(sensor, np.eye(3), lambda: np.zeros((3, 3)))
    with pytest.raises(InputError, match="fixed sensor: the end effector's orientation: not a"):
        broken.read()
