"""MAVLink FTP server, read-only: the protocol state machine over a :class:`VirtualTree`.

``FtpServer.handle(request_payload, client)`` takes one FILE_TRANSFER_PROTOCOL payload and the
(system, component) that sent it, and returns the reply payloads (one, or a burst; none for a
payload it cannot answer). No transport here: the bridge sends the replies.

- Sessions (OpenFileRO, ReadFile, BurstReadFile, TerminateSession, ResetSessions): the client
  picks the session id (the request's ``session``, as ArduPilot's server does: MAVProxy picks
  a new one per transfer, pymavlink and MAVSDK use 0), so a session is (client, id) and every
  reply carries the request's id. A session holds the file's bytes as they were when it was
  opened. At most ``max_sessions`` are open in all; one idle for ``session_timeout_s`` is
  stale: it is closed and any request on it is refused (InvalidSession). Opening a session
  that is open fails (Fail) unless it has been idle for ``reopen_idle_s`` (its client lost the
  ACK and gave up): then it is opened anew.
- ListDirectory, CalcFileCRC32 (MAVLink's CRC32), None (always ACKed).
- Refused: requests that write (FileProtected), paths that leave the tree or are malformed
  (FailErrno EACCES / EINVAL), reads longer than 239 bytes and sizes the payload does not hold
  (InvalidDataSize), unknown opcodes incl. ListDirectoryWithTime (UnknownCommand).
- A request repeated with the same bytes within ``session_timeout_s`` (its reply was lost)
  gets the same reply again, as the spec asks; ResetSessions always runs.
Reply sequence numbers are the request's + 1 (+ 1 per further burst packet).
"""

from __future__ import annotations

import logging
import struct
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from mavlink_bridge.ftp_codec import (
    HEADER_LEN,
    MAX_DATA,
    WRITE_OPCODES,
    FtpDecodeError,
    FtpError,
    FtpOpcode,
    FtpPacket,
    decode_ftp,
    encode_ftp,
    mavlink_crc32,
)
from mavlink_bridge.ftp_files import FtpFileError, FtpSetupError, VirtualTree

log = logging.getLogger(__name__)

Client = tuple[int, int]

MAX_SESSIONS = 4
SESSION_TIMEOUT_S = 10.0
REOPEN_IDLE_S = 3.0
BURST_MAX_PACKETS = 16  # ≈ 4 KB a burst: telemetry still gets through on a slow radio
MAX_CLIENTS = 16  # repeat-detection memory, least recently heard dropped first
REFUSAL_TEXT_PERIOD_S = 5.0  # at most one refusal message this often: others are only logged


@dataclass(slots=True)
class _Session:
    path: str
    content: bytes
    last_used_s: float


@dataclass(slots=True)
class FtpStats:
    requests: int = 0
    naks: int = 0
    refused_paths: int = 0
    sessions_opened: int = 0
    stale_sessions: int = 0
    repeats: int = 0
    bytes_read: int = 0
    undecodable: int = 0


class FtpServer:
    def __init__(
        self,
        tree: VirtualTree,
        *,
        max_sessions: int = MAX_SESSIONS,
        session_timeout_s: float = SESSION_TIMEOUT_S,
        reopen_idle_s: float = REOPEN_IDLE_S,
        burst_max_packets: int = BURST_MAX_PACKETS,
        clock: Callable[[], float] = time.monotonic,
        on_refused: Callable[[str], None] | None = None,
    ) -> None:
        """``on_refused(text)`` hears of refused paths (the bridge sends a STATUSTEXT), at most
        once per REFUSAL_TEXT_PERIOD_S so a client looping on a bad path cannot crowd out the
        payload's own event texts."""
        if max_sessions < 1:
            raise FtpSetupError("max_sessions must be at least 1")
        self.tree = tree
        self.max_sessions = max_sessions
        self.session_timeout_s = session_timeout_s
        self.reopen_idle_s = reopen_idle_s
        self.burst_max_packets = max(1, burst_max_packets)
        self._clock = clock
        self._on_refused = on_refused
        self._last_refusal_text_s = -float("inf")
        self._sessions: dict[tuple[Client, int], _Session] = {}
        # per client: its last request, when it came, and the replies it got
        self._last: OrderedDict[Client, tuple[bytes, float, list[bytes]]] = OrderedDict()
        self.stats = FtpStats()

    @property
    def open_sessions(self) -> int:
        return len(self._sessions)

    def handle(self, request: bytes, client: Client) -> list[bytes]:
        try:
            req = decode_ftp(request)
        except FtpDecodeError:
            self.stats.undecodable += 1
            return []
        if req.opcode in (FtpOpcode.ACK, FtpOpcode.NAK):
            return []  # a reply, not a request (another server's, or our own echoed)
        self.stats.requests += 1
        # the request as it means something: header + its data (the padding is not part of it)
        key = bytes(request[:HEADER_LEN]) + req.data
        now = self._clock()
        last = self._last.get(client)
        if (last is not None and last[0] == key and req.opcode != FtpOpcode.RESET_SESSIONS
                and now - last[1] <= self.session_timeout_s):
            self.stats.repeats += 1
            return list(last[2])
        replies = [encode_ftp(p) for p in self._answer(req, client, now)]
        self._last[client] = (key, now, replies)
        self._last.move_to_end(client)
        while len(self._last) > MAX_CLIENTS:
            self._last.popitem(last=False)
        return replies

    # --- one request ----------------------------------------------------------------------
    def _answer(self, req: FtpPacket, client: Client, now: float) -> list[FtpPacket]:
        self._expire(now)
        try:
            if req.data_size > MAX_DATA:
                raise FtpFileError(FtpError.INVALID_DATA_SIZE,
                                   f"size {req.data_size} exceeds {MAX_DATA}")
            op = req.opcode
            if op == FtpOpcode.NONE:
                return [self._ack(req)]
            if op == FtpOpcode.TERMINATE_SESSION:
                self._session(req, client, now)
                del self._sessions[(client, req.session)]
                return [self._ack(req)]
            if op == FtpOpcode.RESET_SESSIONS:
                for key in [k for k in self._sessions if k[0] == client]:
                    del self._sessions[key]
                return [self._ack(req)]
            if op == FtpOpcode.LIST_DIRECTORY:
                return [self._list(req)]
            if op == FtpOpcode.OPEN_FILE_RO:
                return [self._open(req, client, now)]
            if op == FtpOpcode.READ_FILE:
                return [self._read(req, client, now)]
            if op == FtpOpcode.BURST_READ_FILE:
                return self._burst(req, client, now)
            if op == FtpOpcode.CALC_FILE_CRC32:
                _, content = self.tree.read(self._path(req))
                return [self._ack(req, data=struct.pack("<I", mavlink_crc32(content)))]
            if op in WRITE_OPCODES:
                raise FtpFileError(FtpError.FILE_PROTECTED, "the payload's FTP is read-only")
            raise FtpFileError(FtpError.UNKNOWN_COMMAND, f"unknown opcode {op}")
        except FtpFileError as exc:
            if exc.code is FtpError.FAIL_ERRNO:
                self.stats.refused_paths += 1
                log.warning("FTP request from %d:%d refused: %s", *client, exc)
                if (self._on_refused is not None
                        and now - self._last_refusal_text_s >= REFUSAL_TEXT_PERIOD_S):
                    self._last_refusal_text_s = now
                    self._on_refused(f"FTP from {client[0]}:{client[1]} refused: {exc}")
            return [self._nak(req, exc.code, exc.errno)]
        except Exception:
            log.exception("FTP: making the reply to opcode %d failed", req.opcode)
            return [self._nak(req, FtpError.FAIL)]

    def _path(self, req: FtpPacket) -> bytes:
        if len(req.data) < req.data_size:
            raise FtpFileError(FtpError.INVALID_DATA_SIZE,
                               f"size {req.data_size} but {len(req.data)} bytes of path")
        return req.data

    def _expire(self, now: float) -> None:
        for key in [k for k, v in self._sessions.items()
                    if now - v.last_used_s > self.session_timeout_s]:
            self.stats.stale_sessions += 1
            log.info("FTP session %d of %d:%d (%s) closed after %.0f s idle", key[1], *key[0],
                     self._sessions[key].path, self.session_timeout_s)
            del self._sessions[key]

    def _session(self, req: FtpPacket, client: Client, now: float) -> _Session:
        session = self._sessions.get((client, req.session))
        if session is None:
            raise FtpFileError(FtpError.INVALID_SESSION, f"no open session {req.session}")
        session.last_used_s = now
        return session

    def _open(self, req: FtpPacket, client: Client, now: float) -> FtpPacket:
        key = (client, req.session)
        current = self._sessions.get(key)
        if current is not None:
            if now - current.last_used_s < self.reopen_idle_s:
                raise FtpFileError(FtpError.FAIL, f"session {req.session} is open")
            del self._sessions[key]
        path, content = self.tree.read(self._path(req))
        if len(self._sessions) >= self.max_sessions:
            raise FtpFileError(FtpError.NO_SESSIONS_AVAILABLE,
                               f"all {self.max_sessions} sessions in use")
        self._sessions[key] = _Session(path, content, now)
        self.stats.sessions_opened += 1
        return self._ack(req, data=struct.pack("<I", len(content)))

    def _chunk(self, req: FtpPacket) -> int:
        return req.data_size or MAX_DATA  # size 0 = as much as fits

    def _read(self, req: FtpPacket, client: Client, now: float) -> FtpPacket:
        content = self._session(req, client, now).content
        if req.offset >= len(content):
            raise FtpFileError(FtpError.EOF, "read past the end")
        data = content[req.offset:req.offset + self._chunk(req)]
        self.stats.bytes_read += len(data)
        return self._ack(req, data=data, offset=req.offset)

    def _burst(self, req: FtpPacket, client: Client, now: float) -> list[FtpPacket]:
        content = self._session(req, client, now).content
        if req.offset >= len(content):
            return [self._nak(req, FtpError.EOF, burst_complete=True)]
        chunk = self._chunk(req)
        out: list[FtpPacket] = []
        offset = req.offset
        while offset < len(content) and len(out) < self.burst_max_packets:
            data = content[offset:offset + chunk]
            out.append(FtpPacket(req.seq + 1 + len(out), req.session, FtpOpcode.ACK,
                                 req.opcode, offset=offset, data=data))
            offset += len(data)
        self.stats.bytes_read += offset - req.offset
        if offset >= len(content) and len(out[-1].data) == chunk:
            # the file ended on a packet boundary: say EOF now rather than after another ask
            out.append(FtpPacket(req.seq + 1 + len(out), req.session, FtpOpcode.NAK,
                                 req.opcode, offset=offset, data=bytes([FtpError.EOF])))
        last = out[-1]
        out[-1] = FtpPacket(last.seq, last.session, last.opcode, last.req_opcode, True,
                            last.offset, last.data)
        return out

    def _list(self, req: FtpPacket) -> FtpPacket:
        entries = self.tree.list(self._path(req))
        if req.offset >= len(entries):
            raise FtpFileError(FtpError.EOF, "no more entries")
        data = b""
        for entry in entries[req.offset:]:
            text = f"D{entry.name}" if entry.is_dir else f"F{entry.name}\t{entry.size}"
            item = text.encode("ascii") + b"\x00"
            if len(data) + len(item) > MAX_DATA:
                break
            data += item
        return self._ack(req, data=data, offset=req.offset)

    # --- replies --------------------------------------------------------------------------
    def _ack(self, req: FtpPacket, data: bytes = b"", offset: int = 0) -> FtpPacket:
        return FtpPacket(req.seq + 1, req.session, FtpOpcode.ACK, req.opcode, offset=offset,
                         data=data)

    def _nak(self, req: FtpPacket, code: FtpError, err: int | None = None,
             burst_complete: bool = False) -> FtpPacket:
        self.stats.naks += 1
        data = bytes([code]) if code is not FtpError.FAIL_ERRNO else bytes([code, err or 0])
        return FtpPacket(req.seq + 1, req.session, FtpOpcode.NAK, req.opcode, burst_complete,
                         data=data)
