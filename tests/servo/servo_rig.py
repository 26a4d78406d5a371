"""Helpers shared by the servo tests (a uniquely named module, importable from tests/servo)."""

from __future__ import annotations

from arm.servo_bus import BusConfig

IDS = (1, 2, 3, 4)
TEST_LATENCY_MS = 40.0


def make_config(port: str, **kwargs: object) -> BusConfig:
    """Packet timeouts of ≈82 ms: the emulator answers in about a millisecond, but it shares
    the test process (and its GIL) and the machine may be loaded by other suites."""
    kwargs.setdefault("latency_timer_ms", TEST_LATENCY_MS)
    kwargs.setdefault("ids", IDS)
    return BusConfig(port=port, **kwargs)  # type: ignore[arg-type]

