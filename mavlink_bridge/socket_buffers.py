"""Kernel socket buffers of our MAVLink sockets: how big they are, and what the kernel dropped.

A UDP link that falls behind for a moment (a busy companion computer, a burst of commands or
parameter requests) loses datagrams in the kernel, before any code of ours sees them: Linux
keeps at most ``SO_RCVBUF`` bytes queued per socket (``net.core.rmem_default``, 212,992 bytes
on most distributions) and counts what it had to drop per socket (``/proc/net/udp``, last
column). We ask for :data:`RCVBUF_BYTES`; the kernel caps the request at
``net.core.rmem_max``. To let the app have it, the README says to set, e.g.::

    sudo sysctl -w net.core.rmem_max=4194304

(persist it in ``/etc/sysctl.d/``). :func:`raise_receive_buffer` reports what was granted.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

RCVBUF_BYTES = 4 << 20  # 4 MiB: ~30 s of a 1,000 commands/s flood if the app stalls


def raise_receive_buffer(sock: socket.socket, wanted_bytes: int = RCVBUF_BYTES) -> int:
    """Ask for a ``wanted_bytes`` receive buffer on ``sock``; returns the size the kernel
    granted in bytes (Linux reports twice the payload it accepts for bookkeeping, and caps the
    request at ``net.core.rmem_max``). Never raises: an OS that refuses keeps its default."""
    try:
        if sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) < wanted_bytes:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, wanted_bytes)
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return 0


def rmem_max_bytes(path: Path = Path("/proc/sys/net/core/rmem_max")) -> int | None:
    """The kernel's cap on ``SO_RCVBUF`` requests (bytes), or None where it cannot be read."""
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def udp_kernel_drops(sock: socket.socket, proc_net: Path = Path("/proc/net")) -> int | None:
    """Datagrams the kernel dropped for ``sock`` since it was opened (full receive buffer), from
    ``/proc/net/udp`` and ``udp6``; None if not a UDP socket or not on Linux."""
    try:
        if sock.type != socket.SOCK_DGRAM:
            return None
        inode = os.fstat(sock.fileno()).st_ino
    except (OSError, ValueError):  # closed socket: fileno() is -1
        return None
    for name in ("udp", "udp6"):
        try:
            lines = (proc_net / name).read_text().splitlines()[1:]
        except OSError:
            continue
        drops = parse_proc_net_udp_drops(lines, inode)
        if drops is not None:
            return drops
    return None


def parse_proc_net_udp_drops(lines: list[str], inode: int) -> int | None:
    """The ``drops`` column of the ``/proc/net/udp`` row whose inode is ``inode``."""
    for line in lines:
        fields = line.split()
        # sl local rem st tx:rx tr:tm retrnsmt uid timeout inode ref pointer drops
        if len(fields) >= 13 and fields[9] == str(inode):
            try:
                return int(fields[12])
            except ValueError:
                return None
    return None
