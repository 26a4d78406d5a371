"""Kernel socket buffers: the app asks for a large receive buffer and can say what the kernel
dropped on its UDP socket."""

from __future__ import annotations

import socket
import sys

import pytest

from mavlink_bridge.link import MavLink
from mavlink_bridge.socket_buffers import (
    RCVBUF_BYTES,
    parse_proc_net_udp_drops,
    raise_receive_buffer,
    rmem_max_bytes,
    udp_kernel_drops,
)

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="/proc/net/udp is Linux's")

PROC_NET_UDP = [
    "  972: 0100007F:B9F4 0100007F:3A98 01 00000000:00000000 00 00000000 0 0 4242 2 "
    "0000000000000000 17",
    "  973: 00000000:14E9 00000000:0000 07 00000000:00000000 00 00000000 0 0 99 2 "
    "0000000000000000 0",
]


def test_the_drops_column_of_the_socket_s_row_is_read() -> None:
    assert parse_proc_net_udp_drops(PROC_NET_UDP, 4242) == 17
    assert parse_proc_net_udp_drops(PROC_NET_UDP, 99) == 0
    assert parse_proc_net_udp_drops(PROC_NET_UDP, 5) is None


@linux_only
def test_the_receive_buffer_grows_up_to_the_kernel_cap() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        before = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        granted = raise_receive_buffer(s)
        cap = rmem_max_bytes()
        assert granted == s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert granted >= before
        if cap is not None:  # Linux doubles what it accepts, up to 2 × rmem_max
            assert granted >= min(2 * RCVBUF_BYTES, 2 * cap) - 1


@linux_only
def test_datagrams_dropped_on_a_full_socket_are_counted() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        rx.bind(("127.0.0.1", 0))
        assert udp_kernel_drops(rx) == 0
        for _ in range(200):  # never read: the buffer fills, the rest is dropped
            tx.sendto(b"x" * 512, rx.getsockname())
        drops = udp_kernel_drops(rx)
        assert drops is not None and 0 < drops < 200
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp:
        assert udp_kernel_drops(tcp) is None


@linux_only
def test_a_udp_link_has_the_larger_buffer_and_reports_its_drops() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        tx.bind(("127.0.0.1", 0))
        link = MavLink(f"udpout:127.0.0.1:{tx.getsockname()[1]}")
        assert link.open()
        try:
            assert link.rcvbuf_bytes > 212_992 or (rmem_max_bytes() or 0) <= 212_992
            assert link.kernel_drops(max_age_s=0.0) == 0
        finally:
            link.close()
