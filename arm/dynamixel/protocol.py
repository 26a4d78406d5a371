"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, encode and decode. Pure functions.

Packet layout (both directions)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | [ERR] PARAMS... | CRC_L CRC_H

``LEN`` counts the instruction byte, the (stuffed) parameters and the two CRC bytes. Status
packets have ``INST = 0x55`` and their first parameter is the error byte. Byte stuffing: inside
instruction + parameters, every ``FF FF FD`` is followed by an extra ``FD``; length and CRC are
computed over the stuffed packet. CRC-16: polynomial 0x8005, initial value 0, not reflected,
over every byte from the header to the last parameter.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from continuum_payload.errors import PayloadOperationError

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 252
MAX_PACKET_LENGTH = 1024  # the SDK's RXPACKET_MAX_LEN; longer LEN fields are corrupt

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93

INSTRUCTION_NAMES = {
    INST_PING: "PING", INST_READ: "READ", INST_WRITE: "WRITE", INST_REG_WRITE: "REG_WRITE",
    INST_ACTION: "ACTION", INST_FACTORY_RESET: "FACTORY_RESET", INST_REBOOT: "REBOOT",
    INST_CLEAR: "CLEAR", INST_STATUS: "STATUS", INST_SYNC_READ: "SYNC_READ",
    INST_SYNC_WRITE: "SYNC_WRITE", INST_FAST_SYNC_READ: "FAST_SYNC_READ",
    INST_BULK_READ: "BULK_READ", INST_BULK_WRITE: "BULK_WRITE",
}

# Status packet error byte: bit 7 = alert (see Hardware Error Status), bits 0..6 = error number.
ERROR_ALERT = 0x80
ERROR_RESULT_FAIL = 1
ERROR_INSTRUCTION = 2
ERROR_CRC = 3
ERROR_DATA_RANGE = 4
ERROR_DATA_LENGTH = 5
ERROR_DATA_LIMIT = 6
ERROR_ACCESS = 7
ERROR_NAMES = {
    ERROR_RESULT_FAIL: "result fail (instruction could not be processed)",
    ERROR_INSTRUCTION: "instruction error (undefined instruction, or ACTION without REG_WRITE)",
    ERROR_CRC: "CRC error in the instruction packet",
    ERROR_DATA_RANGE: "data range error (value out of the item's range)",
    ERROR_DATA_LENGTH: "data length error",
    ERROR_DATA_LIMIT: "data limit error (value beyond a configured limit)",
    ERROR_ACCESS: "access error (read-only item, EEPROM with torque on, or bad address)",
}


class ProtocolError(PayloadOperationError, ValueError):
    """A packet (or bytes claimed to be one) that is not valid Protocol 2.0."""


def describe_error_byte(error: int) -> str:
    """Human text for a status packet's error byte."""
    parts = []
    number = error & 0x7F
    if number:
        parts.append(ERROR_NAMES.get(number, f"unknown error number {number}"))
    if error & ERROR_ALERT:
        parts.append("alert: hardware error (read Hardware Error Status, address 70)")
    return "; ".join(parts) if parts else "no error"


# CRC-16 (poly 0x8005, MSB first, init 0): table built once.
def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, not reflected), as Protocol 2.0 uses it."""
    table = _CRC_TABLE
    for byte in bytes(data):
        crc = ((crc << 8) ^ table[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes | bytearray) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in instruction + parameters.

    The three bytes before ``body`` in a packet are ``ID LEN_L LEN_H``, which never complete
    an ``FF FF FD`` run inside ``body`` by the definition Protocol 2.0 uses (the check looks at
    the body's own bytes), matching the SDK's ``addStuffing``.
    """
    out = bytearray()
    for index, byte in enumerate(body):
        out.append(byte)
        if byte == 0xFD and index >= 2 and body[index - 1] == 0xFF and body[index - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes | bytearray) -> bytes:
    """Remove the ``FD`` that follows every ``FF FF FD`` (inverse of :func:`stuff`)."""
    out = bytearray()
    index = 0
    n = len(body)
    while index < n:
        byte = body[index]
        out.append(byte)
        if (byte == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF
                and index + 1 < n and body[index + 1] == 0xFD):
            index += 1  # skip the stuffing byte
        index += 1
    return bytes(out)


def encode_packet(servo_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """A complete packet (header, stuffed body, CRC) for ``instruction`` with ``params``."""
    if not 0 <= servo_id <= 0xFE:
        raise ProtocolError(f"servo id must be 0..254 (254 = broadcast), got {servo_id}")
    if not 0 <= instruction <= 0xFF:
        raise ProtocolError(f"instruction must be one byte, got {instruction}")
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    if length + 7 > MAX_PACKET_LENGTH:
        raise ProtocolError(f"packet of {length + 7} bytes exceeds {MAX_PACKET_LENGTH}")
    head = HEADER + bytes([servo_id, length & 0xFF, length >> 8]) + body
    crc = crc16(head)
    return head + bytes([crc & 0xFF, crc >> 8])


def encode_status(servo_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    """A status packet from ``servo_id`` with error byte ``error`` and ``params``."""
    if not 0 <= error <= 0xFF:
        raise ProtocolError(f"error byte must be 0..255, got {error}")
    return encode_packet(servo_id, INST_STATUS, bytes([error]) + bytes(params))


# Instruction builders (parameters little-endian, as Protocol 2.0 specifies).
def ping(servo_id: int) -> bytes:
    return encode_packet(servo_id, INST_PING)


def read(servo_id: int, address: int, length: int) -> bytes:
    return encode_packet(servo_id, INST_READ, _u16(address) + _u16(length))


def write(servo_id: int, address: int, data: bytes | bytearray) -> bytes:
    return encode_packet(servo_id, INST_WRITE, _u16(address) + bytes(data))


def reboot(servo_id: int) -> bytes:
    return encode_packet(servo_id, INST_REBOOT)


def sync_read(address: int, length: int, ids: Iterable[int]) -> bytes:
    return encode_packet(BROADCAST_ID, INST_SYNC_READ, _u16(address) + _u16(length) + bytes(ids))


def sync_write(address: int, length: int, data_by_id: dict[int, bytes]) -> bytes:
    params = bytearray(_u16(address) + _u16(length))
    for servo_id, data in data_by_id.items():
        if len(data) != length:
            raise ProtocolError(f"sync write data for id {servo_id} is {len(data)} bytes, "
                                f"expected {length}")
        params.append(servo_id)
        params.extend(data)
    return encode_packet(BROADCAST_ID, INST_SYNC_WRITE, bytes(params))


def _u16(value: int) -> bytes:
    return int(value).to_bytes(2, "little")


@dataclass(frozen=True, slots=True)
class Packet:
    """A decoded packet: ``params`` are unstuffed. For status packets use :attr:`error`."""

    servo_id: int
    instruction: int
    params: bytes

    @property
    def is_status(self) -> bool:
        return self.instruction == INST_STATUS

    @property
    def error(self) -> int:
        if not self.is_status or not self.params:
            raise ProtocolError("not a status packet with an error byte")
        return self.params[0]

    @property
    def data(self) -> bytes:
        """Status packet parameters after the error byte."""
        return self.params[1:] if self.is_status else self.params


def decode_packet(raw: bytes | bytearray) -> Packet:
    """Decode exactly one complete packet; raise :class:`ProtocolError` saying what is wrong."""
    raw = bytes(raw)
    if len(raw) < 10:
        raise ProtocolError(f"packet too short: {len(raw)} bytes, need at least 10")
    if raw[:4] != HEADER:
        raise ProtocolError(f"bad header {raw[:4].hex(' ')}, expected ff ff fd 00")
    length = raw[5] | (raw[6] << 8)
    if length < 3:
        raise ProtocolError(f"length field {length} < 3")
    if len(raw) != 7 + length:
        raise ProtocolError(f"length field says {7 + length} bytes, got {len(raw)}")
    crc_rx = raw[-2] | (raw[-1] << 8)
    crc = crc16(raw[:-2])
    if crc != crc_rx:
        raise ProtocolError(f"CRC mismatch: packet has 0x{crc_rx:04X}, computed 0x{crc:04X}")
    body = unstuff(raw[7:-2])
    packet = Packet(raw[4], body[0], body[1:])
    if packet.is_status and not packet.params:
        raise ProtocolError("status packet without an error byte")
    return packet


@dataclass(slots=True)
class PacketStream:
    """Incremental decoder: feed arbitrary byte chunks, get the complete valid packets.

    Garbage and corrupted packets are skipped (counted in ``crc_errors`` / ``dropped_bytes``),
    never raised: the stream resynchronises on the next header.
    """

    buffer: bytearray = field(default_factory=bytearray)
    crc_errors: int = 0
    dropped_bytes: int = 0

    def feed(self, chunk: bytes | bytearray) -> list[Packet]:
        self.buffer.extend(chunk)
        packets: list[Packet] = []
        buf = self.buffer
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                keep = 0
                for k in (3, 2, 1):
                    if len(buf) >= k and bytes(buf[-k:]) == HEADER[:k]:
                        keep = k
                        break
                self.dropped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return packets
            if start:
                self.dropped_bytes += start
                del buf[:start]
            if len(buf) < 7:
                return packets
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length + 7 > MAX_PACKET_LENGTH or buf[4] == 0xFD:
                self.dropped_bytes += 1
                del buf[:1]
                continue
            if len(buf) < 7 + length:
                return packets
            raw = bytes(buf[: 7 + length])
            try:
                packets.append(decode_packet(raw))
            except ProtocolError:
                self.crc_errors += 1
                self.dropped_bytes += 1
                del buf[:1]  # resynchronise: a real header may start inside
                continue
            del buf[: 7 + length]
