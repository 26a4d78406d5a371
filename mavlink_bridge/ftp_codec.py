"""The MAVLink FTP payload: the bytes inside FILE_TRANSFER_PROTOCOL.payload, and MAVLink's CRC32.

Wire format (https://mavlink.io/en/services/ftp.html, little-endian)::

    0-1 seq_number  2 session  3 opcode  4 size  5 req_opcode  6 burst_complete  7 padding
    8-11 offset     12.. data (up to 239 bytes; ``size`` of them are meaningful)

Opcodes and error codes are the upstream MAV_FTP_OPCODE / MAV_FTP_ERR enums of common.xml
(the common.xml bundled with pymavlink lacks them). Pure functions: no sockets, no files.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

from continuum_payload.errors import PayloadOperationError

HEADER = struct.Struct("<HBBBBBxI")
HEADER_LEN = HEADER.size  # 12
PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL.payload is uint8_t[251]
MAX_DATA = PAYLOAD_LEN - HEADER_LEN  # 239


class FtpOpcode(IntEnum):
    """MAV_FTP_OPCODE."""

    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    LIST_DIRECTORY_WITH_TIME = 16
    ACK = 128
    NAK = 129


#: Requests that would change the file system: a read-only server refuses them.
WRITE_OPCODES = frozenset({
    FtpOpcode.CREATE_FILE, FtpOpcode.WRITE_FILE, FtpOpcode.REMOVE_FILE,
    FtpOpcode.CREATE_DIRECTORY, FtpOpcode.REMOVE_DIRECTORY, FtpOpcode.OPEN_FILE_WO,
    FtpOpcode.TRUNCATE_FILE, FtpOpcode.RENAME,
})


class FtpError(IntEnum):
    """MAV_FTP_ERR: data[0] of a NAK (data[1] is an errno after FAIL_ERRNO)."""

    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


class FtpDecodeError(PayloadOperationError, ValueError):
    """A payload too short to hold the FTP header."""


class FtpEncodeError(PayloadOperationError, ValueError):
    """A packet whose data does not fit one FTP payload."""


@dataclass(frozen=True, slots=True)
class FtpPacket:
    """One FTP request or reply. ``data`` holds exactly the meaningful bytes."""

    seq: int
    session: int
    opcode: int
    req_opcode: int = 0
    burst_complete: bool = False
    offset: int = 0
    data: bytes = b""
    size: int | None = None  # the size field as sent; None = len(data)

    @property
    def data_size(self) -> int:
        return len(self.data) if self.size is None else self.size


def decode_ftp(payload: bytes) -> FtpPacket:
    """Split a FILE_TRANSFER_PROTOCOL payload. ``size`` is kept as sent; ``data`` is what the
    payload holds of it (a ``size`` beyond the payload is the receiver's error to report)."""
    if len(payload) < HEADER_LEN:
        raise FtpDecodeError(f"FTP payload of {len(payload)} bytes is shorter than its "
                             f"{HEADER_LEN}-byte header")
    seq, session, opcode, size, req_opcode, burst, offset = HEADER.unpack_from(payload)
    data = bytes(payload[HEADER_LEN:HEADER_LEN + size])
    return FtpPacket(seq, session, opcode, req_opcode, bool(burst), offset, data, size)


def encode_ftp(packet: FtpPacket) -> bytes:
    """Header + data (not padded: the message encoder pads to 251, MAVLink 2 trims zeros)."""
    if len(packet.data) > MAX_DATA:
        raise FtpEncodeError(f"FTP data of {len(packet.data)} bytes exceeds {MAX_DATA}")
    return HEADER.pack(packet.seq & 0xFFFF, packet.session, packet.opcode,
                       packet.data_size, packet.req_opcode, int(packet.burst_complete),
                       packet.offset & 0xFFFFFFFF) + packet.data


def mavlink_crc32(data: bytes, crc: int = 0) -> int:
    """MAVLink's CRC32 (FTP CalcFileCRC32, component metadata file CRCs): the reflected
    0xEDB88320 CRC-32 from a zero seed with no final inversion, as ArduPilot's crc_crc32() and
    PX4 compute it. zlib's CRC-32 inverts at both ends, which these two XORs cancel."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF
