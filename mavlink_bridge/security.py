"""MAVLink 2 signing setup, commander authorisation and the control lock.

The key is 32 bytes read from a file (raw 32 bytes, or 64 hex characters); it never appears in
an exception message, log or STATUSTEXT. The signing timestamp (10 µs units since 2015-01-01)
is persisted to a side file so that after a restart it never goes backwards (peers would reject
our packets as replays otherwise).

Incoming unsigned (or badly signed, or replayed) packets are still parsed, so unsigned
autopilot telemetry is accepted; but COMMAND_* and PARAM_SET must carry a good signature and
come from an allowed commander, otherwise they have no effect (commands get DENIED with
reason NOT_AUTHORIZED, nothing more).
"""

from __future__ import annotations

import hashlib
import struct
import time
import types
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from continuum_payload.atomic_file import atomic_write_bytes
from continuum_payload.errors import PayloadInitError
from continuum_payload.schema import ConfigError

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z


class SigningKeyError(PayloadInitError, ValueError):
    """The signing key file is missing, unreadable or not 32 bytes / 64 hex characters."""


def load_key(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(
            f"mavlink.signing_key_file {path}: cannot read ({exc.strerror})"
        ) from None
    if len(data) == KEY_LEN:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(
        f"mavlink.signing_key_file {path}: expected 32 raw bytes or 64 hex characters, "
        f"got {len(data)} bytes"
    )


def now_signing_timestamp() -> int:
    return int(max(0.0, time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def read_timestamp(path: Path) -> int:
    try:
        return struct.unpack("<Q", path.read_bytes()[:8])[0]
    except (OSError, struct.error):
        return 0


def write_timestamp(path: Path, timestamp: int) -> None:
    atomic_write_bytes(path, struct.pack("<Q", timestamp))


@dataclass(frozen=True, slots=True)
class Commander:
    """An allowed commander; ``component_id`` 0 = any component of that system."""

    system_id: int
    component_id: int = 0

    def matches(self, sender: tuple[int, int]) -> bool:
        return self.system_id == sender[0] and self.component_id in (0, sender[1])

    @classmethod
    def parse(cls, text: str | Iterable[int],
              where: str = "mavlink.allowed_commanders") -> Commander:
        """"255", "255:190", "255:*" (any component, as "255") or [255, 190]; a bad entry is
        a :class:`ConfigError` naming ``where`` (the config key, or its list item)."""
        pieces: list[Any] = text.split(":") if isinstance(text, str) else list(text)
        if len(pieces) == 2 and isinstance(pieces[1], str) and pieces[1].strip() == "*":
            pieces = pieces[:1]
        try:
            parts = [int(p) for p in pieces]
        except (TypeError, ValueError):
            parts = []
        if not 1 <= len(parts) <= 2:
            raise ConfigError(where, f"entry {text!r}: expected 'SYSID', 'SYSID:COMPID' or "
                                     "'SYSID:*'")
        sysid, compid = parts[0], parts[1] if len(parts) == 2 else 0
        if not 1 <= sysid <= 255 or not 0 <= compid <= 255:
            raise ConfigError(where, f"entry {text!r}: sysid 1..255, compid 0..255")
        return cls(sysid, compid)


@dataclass(slots=True)
class Security:
    """Signing state on one pymavlink ``MAVLink`` object plus the authorisation policy."""

    key: bytes | None = None
    timestamp_path: Path | None = None
    allowed: tuple[Commander, ...] = ()
    link_id: int = 0
    _mav: Any = field(default=None, repr=False)

    @property
    def signing(self) -> bool:
        return self.key is not None

    def __repr__(self) -> str:  # never print the key
        return f"Security(signing={self.signing}, allowed={self.allowed!r})"

    def apply(self, mav: Any) -> None:
        """Configure signing on the MAVLink object: sign everything we send, accept unsigned
        packets at parse level (policy is applied per message by :meth:`authorized`)."""
        self._mav = mav
        if self.key is None:
            return
        stored = read_timestamp(self.timestamp_path) if self.timestamp_path else 0
        sig = mav.signing
        sig.secret_key = self.key
        sig.sign_outgoing = True
        sig.link_id = self.link_id
        sig.timestamp = max(now_signing_timestamp(), stored + 1)
        sig.allow_unsigned_callback = _accept_at_parse_level
        mav.check_signature = types.MethodType(check_signature_hash_first, mav)

    def persist_timestamp(self) -> None:
        if self.key is not None and self.timestamp_path is not None and self._mav is not None:
            write_timestamp(self.timestamp_path, int(self._mav.signing.timestamp))

    def authorized(self, msg: Any) -> bool:
        """May this COMMAND_* / PARAM_SET have an effect?"""
        if self.key is not None and not msg.get_signed():
            return False
        if self.allowed:
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            return any(c.matches(sender) for c in self.allowed)
        return True


def _accept_at_parse_level(_mav: Any, _msg_id: int) -> bool:
    return True


_SIGN_TIMESTAMP = struct.Struct("<IH")
_NEW_STREAM_WINDOW = 6000 * 1000  # one minute in 10 µs units, as pymavlink and the spec


def check_signature_hash_first(mav: Any, msgbuf: bytearray, src_system: int,
                               src_component: int) -> bool:
    """pymavlink's ``MAVLink.check_signature`` with the hash checked first, as the MAVLink C
    library (``mavlink_signature_check``, which ArduPilot runs) does: a pymavlink ``MAVLink``
    object's ``check_signature`` method (``types.MethodType``).

    pymavlink records a packet's timestamp for its (link id, sysid, compid) stream *before* it
    checks the hash, so one forged packet with a far-future timestamp makes every genuine
    packet of that stream look like a replay: the real commander is locked out. Here the
    timestamp is only recorded for a packet whose signature is genuine.
    """
    signing = mav.signing
    digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if digest != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = _SIGN_TIMESTAMP.unpack(bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream_key = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream_key)
    if last is not None:
        if timestamp <= last:
            return False  # a replay
    elif timestamp + _NEW_STREAM_WINDOW < signing.timestamp:
        return False  # a new stream more than a minute in the past
    signing.stream_timestamps[stream_key] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


class ControlLock:
    """One commander in control at a time (in the spirit of the gimbal manager's primary
    control). Taken explicitly (ARM_CONTROL 1) or implicitly by the first motion command while
    free; released explicitly (ARM_CONTROL 0) or when the holder has been silent (no heartbeat
    and no message) for ``timeout_s``."""

    def __init__(self, timeout_s: float = 3.0) -> None:
        self.timeout_s = timeout_s
        self.holder: tuple[int, int] | None = None
        self._last_heard_s = 0.0

    def heard(self, sender: tuple[int, int], now_s: float) -> None:
        if sender == self.holder:
            self._last_heard_s = now_s

    def try_take(self, sender: tuple[int, int], now_s: float) -> bool:
        self.expire(now_s)
        if self.holder is None or self.holder == sender:
            self.holder = sender
            self._last_heard_s = now_s
            return True
        return False

    def release(self, sender: tuple[int, int]) -> bool:
        if self.holder == sender:
            self.holder = None
            return True
        return False

    def expire(self, now_s: float) -> tuple[int, int] | None:
        """Release a silent holder; returns who lost the lock (or None)."""
        if self.holder is not None and now_s - self._last_heard_s > self.timeout_s:
            lost, self.holder = self.holder, None
            return lost
        return None
