"""Fuzzing of the other byte streams we parse: BNO08x RVC and SH-2 (UART-SHTP) IMU streams,
Dynamixel Protocol 2.0 status packets (our stream decoder, and the real SDK through
:class:`arm.servo_bus.DynamixelBus` on an emulated bus whose replies are mutated, with the
controller holding), and TOML config files.

Invariants: nothing raises except the documented error types; every IMU sample is a finite
unit quaternion; the servo goal positions do not move while hostile status packets arrive.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from arm.dynamixel import protocol as proto
from estimation.imu import shtp_parser as shtp
from estimation.imu.rvc_parser import RvcParser, encode_rvc_frame
from estimation.imu.sample import ImuSample
from sitl_tests.reliability.mutate import mutate, random_bytes

REPO = Path(__file__).resolve().parents[2]


@dataclass
class ParserFuzzResult:
    name: str
    inputs: int = 0
    crashes: int = 0
    bad_outputs: int = 0  # e.g. a non-unit or non-finite quaternion
    outputs: int = 0
    seconds: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def sample_ok(s: ImuSample) -> bool:
    q = s.q_imuworld_imu_wxyz
    if len(q) != 4 or not all(math.isfinite(c) for c in q):
        return False
    return abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-6 and math.isfinite(s.t_host_s)


def rvc_corpus(rng: random.Random, n: int = 32) -> list[bytes]:
    return [encode_rvc_frame(i, rng.uniform(-180, 180), rng.uniform(-90, 90),
                             rng.uniform(-180, 180),
                             (rng.randrange(-2000, 2000), rng.randrange(-2000, 2000),
                              rng.randrange(-2000, 2000))) for i in range(n)]


def shtp_corpus(rng: random.Random, n: int = 32) -> list[bytes]:
    out = []
    for i in range(n):
        q = [rng.uniform(-1, 1) for _ in range(4)]
        norm = math.sqrt(sum(c * c for c in q)) or 1.0
        cargo = shtp.base_timestamp_record(rng.randrange(100)) + shtp.rotation_report(
            rng.choice((shtp.REPORT_ROTATION_VECTOR, shtp.REPORT_GAME_ROTATION_VECTOR)),
            i & 0xFF, tuple(c / norm for c in q), accuracy_status=rng.randrange(4))
        out.append(shtp.shtp_message(shtp.CHANNEL_REPORTS, i & 0xFF, cargo))
    out.append(shtp.set_feature_packet(0, shtp.REPORT_ROTATION_VECTOR, 10000))
    out.append(shtp.shtp_message(shtp.CHANNEL_EXECUTABLE, 0, b"\x01"))
    return out


def _stream_inputs(rng: random.Random, corpus: list[bytes]) -> bytes:
    r = rng.random()
    if r < 0.25:
        return random_bytes(rng, 400)
    frames = [rng.choice(corpus) for _ in range(rng.randint(1, 6))]
    if r < 0.85:
        frames = [mutate(rng, f, corpus) if rng.random() < 0.6 else f for f in frames]
    else:
        frames.insert(rng.randrange(len(frames) + 1), random_bytes(rng, 40))
    return b"".join(frames)


def _fuzz_stream(name: str, make: Callable[[], Any], corpus: list[bytes], n: int,
                 rng: random.Random) -> ParserFuzzResult:
    res = ParserFuzzResult(name)
    t0 = time.monotonic()
    parser = make()
    for i in range(n):
        data = _stream_inputs(rng, corpus)
        if i % 50 == 0:
            parser = make()  # also start from a fresh parser now and then
        try:
            # feed in random chunk sizes: a frame split anywhere must not matter
            pos = 0
            while pos < len(data):
                step = rng.randint(1, 64)
                for s in parser.feed(data[pos:pos + step], 1.0):
                    res.outputs += 1
                    if not sample_ok(s):
                        res.bad_outputs += 1
                pos += step
        except Exception as exc:  # a crash: the parser raised on bytes
            res.crashes += 1
            if len(res.notes) < 5:
                res.notes.append(f"{type(exc).__name__}: {exc} on {data[:40].hex()}")
            parser = make()
        res.inputs += 1
    res.seconds = time.monotonic() - t0
    return res


def run_rvc_fuzz(n: int, seed: int = 2) -> ParserFuzzResult:
    rng = random.Random(seed)
    return _fuzz_stream("BNO08x RVC stream", RvcParser, rvc_corpus(rng), n, rng)


def run_shtp_fuzz(n: int, seed: int = 3) -> ParserFuzzResult:
    rng = random.Random(seed)
    return _fuzz_stream("BNO08x SH-2 (UART-SHTP) stream", shtp.ShtpParser, shtp_corpus(rng), n,
                        rng)


def status_corpus(rng: random.Random, n: int = 32) -> list[bytes]:
    out = []
    for _ in range(n):
        out.append(proto.encode_status(rng.randrange(1, 253), rng.choice((0, 0, 0x80, 0x01)),
                                       rng.randbytes(rng.choice((0, 3, 4, 11)))))
    return out


def run_dynamixel_stream_fuzz(n: int, seed: int = 4) -> ParserFuzzResult:
    """Our Protocol 2.0 stream decoder (the emulator's and any tool's input side)."""
    rng = random.Random(seed)
    corpus = status_corpus(rng)
    res = ParserFuzzResult("Dynamixel status packets (Protocol 2.0 decoder)")
    t0 = time.monotonic()
    stream = proto.PacketStream()
    for i in range(n):
        if i % 50 == 0:
            stream = proto.PacketStream()
        data = _stream_inputs(rng, corpus)
        try:
            for packet in stream.feed(data):
                res.outputs += 1
                raw = proto.encode_packet(packet.servo_id, packet.instruction, packet.params) \
                    if not packet.is_status else proto.encode_status(
                        packet.servo_id, packet.error, packet.data)
                if proto.decode_packet(raw) != packet:
                    res.bad_outputs += 1
        except Exception as exc:
            res.crashes += 1
            if len(res.notes) < 5:
                res.notes.append(f"{type(exc).__name__}: {exc} on {data[:40].hex()}")
            stream = proto.PacketStream()
        res.inputs += 1
    res.seconds = time.monotonic() - t0
    return res


def run_dynamixel_sdk_fuzz(n_ticks: int, seed: int = 5) -> ParserFuzzResult:
    """The real SDK on an emulated bus whose status packets are mutated on the way out, while
    the controller holds: only ServoBusError-typed faults, and the goals never move."""
    from arm.controller import ArmController
    from arm.servo_bus import BusConfig, DynamixelBus
    from arm.servo_emulator import ServoEmulator
    from arm.tendon_mapping import TendonMapping

    rng = random.Random(seed)
    res = ParserFuzzResult("Dynamixel status packets (real SDK, controller holding)")
    t0 = time.monotonic()
    ids = (1, 2, 3, 4)
    emu = ServoEmulator(ids, 1_000_000)
    port = emu.start()
    # the product's USB latency allowance (16 ms): with 4 ms the bus bring-up timed out
    # under a CPU hog, before any hostile packet was sent
    bus = DynamixelBus(BusConfig(port=port, ids=ids, reping_period_s=0.05))
    mapping = TendonMapping(ids=ids)
    ctrl = ArmController(bus, mapping, rate_hz=100.0)
    hostile = {"on": False}
    original_send = emu._send

    def hostile_send(replies: list[tuple[Any, bytes]], *args: Any, **kwargs: Any) -> None:
        if hostile["on"]:
            replies = [(s, mutate(rng, raw, [raw]) if rng.random() < 0.3 else raw)
                       for s, raw in replies]
            if rng.random() < 0.1:
                replies.append((replies[0][0] if replies else None, rng.randbytes(12)))
        original_send([(s, raw) for s, raw in replies if s is not None] if replies else [],
                      *args, **kwargs)

    emu._send = hostile_send  # type: ignore[method-assign]
    faults: dict[str, int] = {}
    try:
        ctrl.open()
        before = {i: emu.register(i, _goal_item()) for i in ids}
        hostile["on"] = True
        for _ in range(n_ticks):
            try:
                snap = ctrl.tick()
                for f in snap.faults[-4:]:
                    faults[f.kind.value] = faults.get(f.kind.value, 0) + 1
            except Exception as exc:
                res.crashes += 1
                if len(res.notes) < 5:
                    res.notes.append(f"{type(exc).__name__}: {exc}")
            res.inputs += 1
        hostile["on"] = False
        time.sleep(0.05)
        after = {i: emu.register(i, _goal_item()) for i in ids}
        # Allowed goals: the ticks held since start-up, or — once a lost servo has recovered
        # and the controller re-enabled it (it then holds the commanded configuration) — the
        # ticks of the commanded configuration with the controller's pretension (1 N).
        from arm.params import ArmParams
        from arm.tendon_mapping import actuator_displacements

        snap = ctrl.snapshot()
        commanded = mapping.ticks(actuator_displacements(
            snap.commanded_psi, ArmParams(), pretension_n=1.0, compensate_stretch=True))
        res.bad_outputs = sum(1 for i in ids if min(abs(after[i] - before[i]),
                                                    abs(after[i] - commanded[i])) > 1)
        res.extra["goal_ticks_commanded"] = commanded
        res.extra["goal_ticks_before"] = before
        res.extra["goal_ticks_after"] = after
        res.extra["fault_events_seen"] = faults
    finally:
        hostile["on"] = False
        ctrl.stop()
        bus.close()
        emu.stop()
    res.seconds = time.monotonic() - t0
    return res


def _goal_item() -> Any:
    from arm.dynamixel import control_table as ct

    return ct.GOAL_POSITION


# --- config files -------------------------------------------------------------------------
def config_corpus() -> list[bytes]:
    return [p.read_bytes() for p in sorted((REPO / "configs").glob("*.toml"))]


HOSTILE_TOML_VALUES = ("nan", "inf", "-inf", "1e309", "-1", "0", "1e300", "true", '""',
                       '"x"', "[]", "[1, 2]", "{}", "{a = 1}", "9999999999999999999999",
                       '"/dev/null"', '"auto"', "2026-01-01T00:00:00Z", '"\\u0000"')


def _config_input(rng: random.Random, corpus: list[bytes]) -> bytes:
    base = rng.choice(corpus)
    r = rng.random()
    if r < 0.4:  # replace one value with a hostile one
        lines = base.decode("utf-8", errors="replace").splitlines()
        idx = [i for i, line in enumerate(lines) if "=" in line and not line.startswith("#")]
        if idx:
            i = rng.choice(idx)
            key = lines[i].split("=", 1)[0]
            lines[i] = f"{key}= {rng.choice(HOSTILE_TOML_VALUES)}"
        return "\n".join(lines).encode()
    if r < 0.55:  # an unknown key or section
        return base + rng.choice((b"\n[bogus]\nx = 1\n", b"\n[arm]\nlength_mm = 3\n",
                                  b"\nstray = 1\n", b"\n[servos]\nids = [1, 1]\n"))
    return mutate(rng, base, corpus, max_ops=6)


def run_config_fuzz(n: int, seed: int = 6, tmp_dir: Path | None = None) -> ParserFuzzResult:
    """``load_config`` on mutated config files: a ConfigError (naming a key) or a Config."""
    import tempfile

    from payload_app.config import ConfigError, load_config

    rng = random.Random(seed)
    corpus = config_corpus()
    res = ParserFuzzResult("config files (TOML)")
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="rel-cfg-", dir=tmp_dir) as tmp:
        path = Path(tmp) / "fuzz.toml"
        accepted = rejected = 0
        for _ in range(n):
            path.write_bytes(_config_input(rng, corpus))
            try:
                load_config(path)
                accepted += 1
            except ConfigError as exc:
                rejected += 1
                if not str(exc).strip():
                    res.bad_outputs += 1  # an error must say what to fix
            except Exception as exc:
                res.crashes += 1
                if len(res.notes) < 5:
                    res.notes.append(f"{type(exc).__name__}: {exc}")
            res.inputs += 1
        res.extra = {"accepted": accepted, "rejected_with_config_error": rejected}
    res.seconds = time.monotonic() - t0
    return res
