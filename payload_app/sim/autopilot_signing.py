"""MAVLink 2 signing as ArduPilot does it, for the mocked autopilot.

From ArduPilot's ``GCS_Signing.cpp`` and the MAVLink C library it runs, each point checked
against ArduCopter SITL (V4.7.0-dev; ``sitl_tests/test_signing_compare_sitl.py`` runs the same
script against the mock and SITL and compares):

- SETUP_SIGNING is taken on any link whose packet passes the signing check: every link while
  the autopilot has no key, the secure channel (SERIAL0, channel 0) always, another link only
  when it is signed with the current key. The key and the initial timestamp are stored, then
  loaded at once on every link.
- Loaded, ArduPilot's signing clock starts **one minute past** the stored timestamp (so a
  reboot never reuses a timestamp); the clock is one for all links and moves on with each
  signed packet, sent or accepted.
- With a GPS fix, every GPS time update (``AP_RTC::set_utc_usec`` →
  ``update_signing_timestamp``) moves the clock up to UTC if it is behind and writes it back
  to the storage if it is past the stored one (a forced save). The mock has its fix from the
  start and does this every :data:`GPS_TIME_INTERVAL_S`.
- It signs everything it sends, each link with its channel number as the link id (0, 1, 2 for
  SERIAL0, 1, 2).
- It accepts a packet with a good signature (right key; the hash checked first, then the
  (link id, sysid, compid) stream's timestamp: newer than the stream's last, a new stream at
  most a minute behind the clock; one stream table for all links). An unsigned or badly signed
  packet is accepted only on channel 0 or when it is RADIO_STATUS / RADIO: anything else is
  dropped before routing (neither handled, forwarded nor learnt from).
- What it forwards it forwards byte for byte: an unsigned packet from SERIAL0 reaches the
  companion unsigned, a packet signed by the GCS keeps the GCS's signature.
- An all-zero key with timestamp 0 turns signing off (nothing signed, everything accepted).
- Armed, SETUP_SIGNING is refused with a STATUSTEXT (:data:`SIGNING_REFUSED_ARMED`, WARNING).
- The key survives a restart (``storage``; ArduPilot keeps it in its storage, SITL's
  ``eeprom.bin``).
"""

from __future__ import annotations

import struct
import time
import types
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from continuum_payload.atomic_file import atomic_write_bytes
from mavlink_bridge.security import KEY_LEN, check_signature_hash_first, now_signing_timestamp

__all__ = ["GPS_TIME_INTERVAL_S", "RESTART_STEP", "SIGNING_REFUSED_ARMED", "UNSIGNED_ACCEPTED",
           "ArduPilotSigning"]

#: how far past the stored timestamp the clock starts when the key is loaded (10 µs units)
RESTART_STEP = 60 * 100_000
#: how often the mock's GPS time reaches the signing clock (SITL's GPS sends 5 Hz; a save
#: each time the clock moved on, so 1 s keeps the storage writes few)
GPS_TIME_INTERVAL_S = 1.0
#: what ArduPilot accepts unsigned on any link (its ``accept_list``)
UNSIGNED_ACCEPTED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})
SECURE_CHANNEL = 0
#: ArduPilot's STATUSTEXT (severity WARNING) for a SETUP_SIGNING while armed
SIGNING_REFUSED_ARMED = "ERROR: Won't setup signing when armed"
_MAGIC = 0x3852FCD1  # ArduPilot's SIGNING_KEY_MAGIC
_RECORD = struct.Struct(f"<IQ{KEY_LEN}s")  # ArduPilot's SigningKey: magic, timestamp, key


class ArduPilotSigning:
    """One autopilot's signing state, shared by every link's parser and sender (one clock,
    one stream table, as ArduPilot's). Not thread-safe: the mock calls it under its lock."""

    def __init__(self, storage: Path | None = None) -> None:
        self.state = mav.MAVLinkSigning()
        self.storage = storage
        self._secure: set[int] = set()  # id() of the parsers on channel 0
        self._saved_timestamp = 0
        self._next_save_s = 0.0
        stored = self._read()
        if stored is not None:
            self._load(*stored)

    @property
    def active(self) -> bool:
        return self.state.sign_outgoing

    def attach(self, parser: Any, sender: Any, *, channel: int) -> None:
        """Give a link's parser and sender (pymavlink ``MAVLink`` objects) this state."""
        parser.signing = self.state
        sender.signing = self.state
        parser.check_signature = types.MethodType(check_signature_hash_first, parser)
        if channel == SECURE_CHANNEL:
            self._secure.add(id(parser))

    def pack(self, msg: Any, sender: Any, channel: int) -> bytes:
        """``msg`` packed by ``sender`` for a link: signed with the channel as link id."""
        self.state.link_id = channel
        return bytes(msg.pack(sender))

    def setup(self, key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING that passed the link's check: store it, then load it."""
        self._write(initial_timestamp, key)
        self._load(initial_timestamp, key)

    def tick(self, now_s: float | None = None, utc_timestamp: int | None = None) -> None:
        """A GPS time update every :data:`GPS_TIME_INTERVAL_S` (ArduPilot's
        ``update_signing_timestamp``): the clock moved up to UTC (``utc_timestamp``, 10 µs
        units since 2015; now by default), then written back if it is past the stored one."""
        now_s = time.monotonic() if now_s is None else now_s
        if now_s < self._next_save_s:
            return
        self._next_save_s = now_s + GPS_TIME_INTERVAL_S
        key = self.state.secret_key
        if not self.active or key is None:
            return
        utc = now_signing_timestamp() if utc_timestamp is None else utc_timestamp
        if self.state.timestamp < utc:
            self.state.timestamp = utc
        if self.state.timestamp > self._saved_timestamp:
            self._write(int(self.state.timestamp), key)

    # ------------------------------------------------------------------ internals
    def _accept_unsigned(self, parser: Any, msg_id: int) -> bool:
        return id(parser) in self._secure or msg_id in UNSIGNED_ACCEPTED

    def _load(self, timestamp: int, key: bytes) -> None:
        s = self.state
        if timestamp == 0 and not any(key):  # ArduPilot's "all zero": signing off
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            return
        s.secret_key = bytes(key)
        s.timestamp = timestamp + RESTART_STEP
        s.sign_outgoing = True
        s.allow_unsigned_callback = self._accept_unsigned

    def _read(self) -> tuple[int, bytes] | None:
        if self.storage is None:
            return None
        try:
            magic, timestamp, key = _RECORD.unpack(self.storage.read_bytes())
        except (OSError, struct.error):
            return None
        if magic != _MAGIC:
            return None
        self._saved_timestamp = timestamp
        return timestamp, key

    def _write(self, timestamp: int, key: bytes) -> None:
        self._saved_timestamp = timestamp
        if self.storage is not None:
            atomic_write_bytes(self.storage, _RECORD.pack(_MAGIC, timestamp, bytes(key)))
