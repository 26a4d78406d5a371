"""The config's rules between keys, and what is valid but will not work now.

:func:`check_cross_keys` is what :func:`payload_app.config_parse.parse_config` runs on every
config after each section parsed on its own: one servo id per tendon, a port and a calibration
file for real servos, thresholds in order, a link URL and a signing key the link can use. A
new rule that ties two keys (or a key to a file) goes here; a key's own range goes to its
section (:mod:`payload_app.config_sections`). :func:`config_warnings` says what ``check-config``
and ``run`` warn about but accept.
"""

from __future__ import annotations

from pathlib import Path

from continuum_payload.schema import ConfigError
from mavlink_bridge.link import LinkUrlError, serial_device_missing, split_url
from mavlink_bridge.security import Commander, SigningKeyError
from payload_app.config_sections import Config


def check_cross_keys(cfg: Config) -> None:
    """Raise :class:`ConfigError` naming the key of the first rule between keys ``cfg``
    breaks."""
    n = cfg.arm.n_tendons
    s = cfg.servos
    if len(s.ids) != n:
        raise ConfigError(
            "servos.ids", f"needs one servo id per tendon: {n} (arm.n_tendons), got {len(s.ids)}"
        )
    if len(set(s.ids)) != len(s.ids):
        raise ConfigError("servos.ids", f"ids must be distinct, got {list(s.ids)}")
    if len(s.directions) != n:
        raise ConfigError(
            "servos.directions", f"needs one direction per tendon: {n}, got {len(s.directions)}"
        )
    for i, d in enumerate(s.directions):
        if d not in (1, -1):
            raise ConfigError(f"servos.directions[{i}]", f"must be 1 or -1, got {d}")
    if s.driver == "dynamixel" and not s.port:
        raise ConfigError("servos.port", 'is required with driver = "dynamixel" (e.g. '
                          '"/dev/ttyUSB0" or "/dev/serial/by-id/usb-FTDI_...")')
    if s.driver == "dynamixel":
        from arm.dynamixel.control_table import BAUD_VALUE_BY_RATE
        from arm.servo_bus import SDK_BAUD_RATES  # the bus's own rule: run refuses the rest

        usable = [r for r in SDK_BAUD_RATES if r in BAUD_VALUE_BY_RATE]
        if s.baud not in usable:
            raise ConfigError("servos.baud", f"{s.baud} is not a rate both the XL430 and the "
                              f"Dynamixel SDK support; use one of {', '.join(map(str, usable))} "
                              "(the servos' Baud Rate register must match)")
    if s.driver == "dynamixel" and not s.calibration_file:
        raise ConfigError(
            "servos.calibration_file",
            'is required with driver = "dynamixel": the tendon zero offsets of this arm; set '
            'it (e.g. "tendons.json") and run `continuum-payload calibrate-tendons --config '
            'FILE` once to write it')
    imu = cfg.imu
    imu.check()  # the [imu] section's own cross-checks (driver, port, baud, rate, mounting)
    if imu.driver == "replay" and not Path(imu.replay_file).is_file():
        raise ConfigError("imu.replay_file", f"no such file: {imu.replay_file}")
    p = cfg.perch
    for key in ("approach_theta_deg", "grip_theta_deg"):
        if getattr(p, key) > cfg.arm.theta_max_deg:
            raise ConfigError(f"perch.{key}",
                              f"must not exceed arm.theta_max_deg ({cfg.arm.theta_max_deg:g})")
    e = cfg.estimator
    if e.release_threshold_n >= e.contact_threshold_n:
        raise ConfigError(
            "estimator.release_threshold_n",
            f"must be below estimator.contact_threshold_n ({e.contact_threshold_n:g} N)")
    if cfg.failsafe.force_limit_n <= p.contact_threshold_n:
        raise ConfigError(
            "failsafe.force_limit_n",
            f"must be above perch.contact_threshold_n ({p.contact_threshold_n:g} N)")
    if e.release_threshold_n >= p.contact_threshold_n:
        raise ConfigError(
            "estimator.release_threshold_n",
            f"must be below perch.contact_threshold_n ({p.contact_threshold_n:g} N)")
    if imu.calibration_file and not Path(imu.calibration_file).is_file():
        raise ConfigError("imu.calibration_file", f"no such file: {imu.calibration_file}")
    m = cfg.mavlink
    if not m.connection.strip():
        raise ConfigError("mavlink.connection", "must not be empty (e.g. "
                          '"/dev/ttyAMA0,921600" or "udpout:127.0.0.1:14550")')
    try:
        split_url(m.connection, m.baud)  # the link's own parser: run refuses exactly this
    except LinkUrlError as exc:
        raise ConfigError("mavlink.connection", str(exc)) from None
    for i, c in enumerate(m.allowed_commanders):
        Commander.parse(c, where=f"mavlink.allowed_commanders[{i}]")  # what run will use
    if m.signing_key_file:
        kp = Path(m.signing_key_file)
        if not kp.is_file():
            raise ConfigError("mavlink.signing_key_file", f"no such file: {kp}")
        try:
            read_signing_key(kp)
        except ValueError as exc:
            raise ConfigError("mavlink.signing_key_file", str(exc)) from None


def config_warnings(cfg: Config) -> list[str]:
    """What is valid but will not work as things stand now (said by ``check-config`` and
    logged by ``run``): a serial device for the autopilot link that does not exist yet. Not
    refused, since a USB autopilot or a udev name can appear after the service starts; the
    link keeps trying to open it."""
    out: list[str] = []
    device, _ = split_url(cfg.mavlink.connection, cfg.mavlink.baud)
    if serial_device_missing(device):
        out.append(f"mavlink.connection: serial device {device} does not exist (now); the "
                   "service will keep trying to open it, check the wiring or the device name")
    return out


def read_signing_key(path: Path) -> bytes:
    """A MAVLink 2 signing key file: 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    raw = path.read_bytes()
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if len(raw) == 32:
        return raw
    raise SigningKeyError(
        f"a signing key must be 32 raw bytes or 64 hex characters; {path} has {len(raw)} bytes"
    )
