"""The transport wrapper: URLs, counters, tlog, TCP reconnect, serial on a pty."""

from __future__ import annotations

import os
import pty
import select
import socket
import threading
import time
import tty
from pathlib import Path

import pytest
from pymavlink import mavutil

from mavlink_bridge.link import LinkUrlError, MavLink, split_url
from testsupport.peer import m
from testsupport.wait import wait_until


def packet(seq: int, sysid: int = 1, compid: int = 1) -> bytes:
    mav = m.MAVLink(None, sysid, compid)
    mav.seq = seq
    return bytes(m.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav))


def lost(link: MavLink, send: bool = False) -> bool:
    """One receive (and a send) on ``link``; True once it has noticed it is lost."""
    link.receive()
    if send:
        link.send(m.MAVLink_named_value_float_message(1, b"ARM_CONT", 1.0))
    return not link.connected


@pytest.mark.parametrize("url", ["", "udpin:0.0.0.0", "tcp:host:notaport", "udpout::14550",
                                 "/dev/ttyS0,fast", "tcpin:0.0.0.0:5760", "udpout:127.0.0.1",
                                 "bogus:://", "tcp:127.0.0.1:0", "udpin:0.0.0.0:70000",
                                 "ttyUSB0", "udpout:127.0.0.1:14550/x"])
def test_bad_connection_strings_are_refused_with_the_expected_form(url: str) -> None:
    with pytest.raises(LinkUrlError, match=r"connection|empty"):
        split_url(url, 57600)


def test_serial_device_with_baud_is_split() -> None:
    assert split_url("/dev/ttyAMA0,921600", 57600) == ("/dev/ttyAMA0", 921600)
    assert split_url("/dev/ttyUSB0", 115200) == ("/dev/ttyUSB0", 115200)


def test_counts_messages_parse_errors_and_sequence_gaps() -> None:
    link = MavLink("udpout:127.0.0.1:9")
    msgs = link.feed(packet(0) + b"\x00garbage\x01" + packet(1) + packet(5))
    assert [x.get_type() for x in msgs] == ["HEARTBEAT", "HEARTBEAT", "HEARTBEAT"]
    c = link.counters
    assert c.messages_in == 3
    assert c.parse_errors >= 1
    assert c.drops == 3  # seq 2, 3, 4 lost


def test_sequence_wraps_without_counting_drops() -> None:
    link = MavLink("udpout:127.0.0.1:9")
    link.feed(packet(254) + packet(255) + packet(0) + packet(1))
    assert link.counters.drops == 0


def test_random_bytes_never_raise() -> None:
    link = MavLink("udpout:127.0.0.1:9")
    rng = __import__("random").Random(5)
    for _ in range(200):
        link.feed(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
    link.feed(packet(0))
    assert link.counters.parse_errors > 0


def test_tlog_records_both_directions_and_opens_in_mavutil(tmp_path: Path) -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tlog = tmp_path / "flight.tlog"
    link = MavLink(f"udpout:127.0.0.1:{rx.getsockname()[1]}", tlog_path=tlog)
    assert link.open()
    link.send(m.MAVLink_named_value_float_message(1, b"ARM_THETA", 12.0))
    link.feed(packet(0))
    link.close()
    rx.close()
    log = mavutil.mavlink_connection(str(tlog))
    got = []
    while (msg := log.recv_match()) is not None:
        got.append(msg.get_type())
    assert got == ["NAMED_VALUE_FLOAT", "HEARTBEAT"]


def test_lost_tcp_link_reconnects_with_backoff() -> None:
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(2)
    server.settimeout(3)
    port = server.getsockname()[1]
    link = MavLink(f"tcp:127.0.0.1:{port}", reconnect_min_s=0.05)
    try:
        assert link.open()
        first, _ = server.accept()
        first.sendall(packet(0))
        wait_until(link.receive, 3.0, "the first HEARTBEAT")
        first.close()  # the autopilot goes away
        wait_until(lambda: lost(link), 3.0, "the link lost")
        assert not link.connected and "lost" in link.last_error
        wait_until(link.maintain, 3.0, "the link reconnected")
        second, _ = server.accept()
        second.sendall(packet(1))
        got = wait_until(link.receive, 3.0, "a HEARTBEAT on the new connection")
        assert [x.get_type() for x in got] == ["HEARTBEAT"]
        assert link.counters.reconnects == 1
        second.close()
    finally:
        link.close()
        server.close()


def test_tcp_connect_failure_schedules_a_retry_instead_of_blocking() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there
    link = MavLink(f"tcp:127.0.0.1:{port}", reconnect_min_s=0.2)
    t0 = time.monotonic()
    assert not link.open()
    assert not link.maintain()  # inside the back-off: no new attempt
    assert time.monotonic() - t0 < 1.0
    assert "cannot open" in link.last_error


def test_serial_link_on_a_pty_receives_and_sends() -> None:
    master, slave = pty.openpty()
    tty.setraw(master)
    link = MavLink(f"{os.ttyname(slave)},115200")
    try:
        assert link.open()
        os.write(master, packet(0))
        got = wait_until(link.receive, 3.0, "a HEARTBEAT from the pty")
        assert [x.get_type() for x in got] == ["HEARTBEAT"]
        link.send(m.MAVLink_named_value_float_message(1, b"ARM_CONT", 1.0))
        parser = m.MAVLink(None, 255, 190)
        parsed = wait_until(lambda: select.select([master], [], [], 0.1)[0]
                            and parser.parse_buffer(os.read(master, 64)), 3.0,
                            "ARM_CONT on the pty")
        assert parsed is not None and parsed[0].name == "ARM_CONT"
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_vanished_serial_device_is_detected_and_retried_with_backoff() -> None:
    master, slave = pty.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    link = MavLink(f"{path},115200", reconnect_min_s=0.05, reconnect_max_s=0.2)
    try:
        assert link.open()
        os.close(slave)
        os.close(master)  # the USB adapter is unplugged
        wait_until(lambda: lost(link, send=True), 3.0, "the link lost")
        assert not link.connected and "lost" in link.last_error
        assert link.send(m.MAVLink_named_value_float_message(1, b"ARM_CONT", 1.0)) is False
        time.sleep(0.1)
        link.maintain()  # the retry fails (the device is gone) and backs off again
        assert not link.connected
    finally:
        link.close()


def test_serial_link_comes_back_when_the_device_reappears(tmp_path: Path) -> None:
    device = tmp_path / "ttyARM"  # a stable name (like /dev/serial/by-id/...) to a pty
    master, slave = pty.openpty()
    device.symlink_to(os.ttyname(slave))
    link = MavLink(f"{device},115200", reconnect_min_s=0.05, reconnect_max_s=0.1)
    new_master = new_slave = -1
    try:
        assert link.open()
        os.close(slave)
        os.close(master)  # unplugged
        wait_until(lambda: lost(link), 3.0, "the link lost")
        assert not link.connected
        new_master, new_slave = pty.openpty()  # plugged in again
        tty.setraw(new_master)
        device.unlink()
        device.symlink_to(os.ttyname(new_slave))
        wait_until(link.maintain, 3.0, "the link reconnected")
        assert link.connected and link.counters.reconnects == 1
        os.write(new_master, packet(3))
        got = wait_until(link.receive, 3.0, "a HEARTBEAT from the new device")
        assert [x.get_type() for x in got] == ["HEARTBEAT"]
    finally:
        link.close()
        for fd in (new_master, new_slave):
            if fd >= 0:
                os.close(fd)


def test_reconnect_attempts_do_not_block_the_caller(monkeypatch) -> None:
    link = MavLink("tcp:127.0.0.1:9", reconnect_min_s=0.0)
    released = threading.Event()

    def slow_connect():  # like a TCP connect to a host that does not answer
        released.wait(5)
        raise OSError("timed out")
    monkeypatch.setattr(link, "_connect", slow_connect)
    t0 = time.monotonic()
    assert link.maintain() is False
    assert link.maintain() is False  # the attempt is still running: no second one
    assert time.monotonic() - t0 < 0.5
    released.set()
    wait_until(lambda: not link.maintain() and "timed out" in link.last_error, 3.0,
               "the slow connect's failure")
    assert "cannot open" in link.last_error
    link.close()


def test_an_app_tlog_writer_receives_every_packet_in_and_out() -> None:
    class Sink:
        def __init__(self) -> None:
            self.packets: list[bytes] = []
            self.closed = False

        def write(self, packet: bytes, t_unix_s: float | None = None) -> None:
            self.packets.append(bytes(packet))

        def close(self) -> None:
            self.closed = True
    sink = Sink()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    link = MavLink(f"udpout:127.0.0.1:{rx.getsockname()[1]}", tlog=sink)
    assert link.open()
    link.send(m.MAVLink_named_value_float_message(1, b"ARM_THETA", 12.0))
    link.feed(packet(0))
    link.close()
    rx.close()
    assert [p[7] for p in sink.packets] == [251, 0]  # MAVLink 2 msgid low byte
    assert sink.closed
