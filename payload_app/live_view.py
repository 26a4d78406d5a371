"""The demo's terminal view: a rich live panel on a TTY, plain periodic lines otherwise."""

from __future__ import annotations

import contextlib
import sys
from typing import IO, Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from payload_app.telemetry import ServiceStatus

STRAIGHT_DEG = 0.5  # below this bend the bending plane δ means nothing: shown as "--"


def _delta_text(psi_deg: tuple[float, float], width: int) -> str:
    return f"{psi_deg[1]:{width}.1f}" if psi_deg[0] >= STRAIGHT_DEG else "--".rjust(width)


def status_line(st: ServiceStatus, extra: str = "") -> str:
    """One plain line (for logs and non-TTY output)."""
    meas = (f"{st.measured_psi_deg[0]:5.1f}/{_delta_text(st.measured_psi_deg, 6)}"
            if st.measured_psi_deg else "  n/a")
    true = f" true {st.true_force_n:.2f} N" if st.true_force_n is not None else ""
    return (f"t={st.t_s:6.1f}s {st.health.name:<9} perch={st.perch_state.name:<8} "
            f"theta/delta cmd {st.commanded_psi_deg[0]:5.1f}/{st.commanded_psi_deg[1]:6.1f} "
            f"meas {meas} deg  |F| {st.fmag_n:5.2f} N{true}  contact={int(st.contact)} "
            f"failsafe={st.failsafe} ap={'up' if st.autopilot_up else 'DOWN'}"
            f"{(' ' + extra) if extra else ''}")


def status_table(st: ServiceStatus, extra: dict[str, str] | None = None) -> Table:
    t = Table(title="continuum-payload demo", show_header=False, expand=False)
    t.add_column("what", style="bold")
    t.add_column("value")
    health_style = {"ACTIVE": "green", "CRITICAL": "yellow", "EMERGENCY": "red"}.get(
        st.health.name, "cyan")
    t.add_row("time", f"{st.t_s:.1f} s")
    t.add_row("health", f"[{health_style}]{st.health.name}[/]")
    t.add_row("perch state", f"{st.perch_state.name} ({int(st.perch_state)})")
    t.add_row("configuration θ/δ (cmd)",
              f"{st.commanded_psi_deg[0]:.1f}° / {st.commanded_psi_deg[1]:.1f}°")
    if st.measured_psi_deg is not None:
        t.add_row("configuration θ/δ (servos)",
                  f"{st.measured_psi_deg[0]:.1f}° / {_delta_text(st.measured_psi_deg, 0)}°")
    fx, fy, fz = st.force_base_n
    t.add_row("tip force (base frame)",
              f"[{fx:+.2f}, {fy:+.2f}, {fz:+.2f}] N  |F| = {st.fmag_n:.2f} N"
              + ("" if st.estimate_valid else "  [yellow](invalid)[/]"))
    if st.true_force_n is not None:
        t.add_row("plant's true |F|", f"{st.true_force_n:.2f} N")
    t.add_row("contact", "[bold green]YES[/]" if st.contact else "no")
    t.add_row("failsafe", st.failsafe if st.failsafe == "ok" else f"[red]{st.failsafe}[/]")
    t.add_row("autopilot link", "[green]up[/]" if st.autopilot_up else "[red]down[/]")
    t.add_row("GCS link", "up" if st.gcs_up else "no GCS")
    t.add_row("MAVLink in/out", f"{st.link.get('messages_in', 0)} / "
              f"{st.link.get('messages_out', 0)} msgs")
    t.add_row("IMU samples", str(st.imu_samples))
    t.add_row("deadline misses", ", ".join(f"{k} {v}" for k, v in st.deadline_misses.items()))
    t.add_row("last message", st.last_text)
    for k, v in (extra or {}).items():
        t.add_row(k, v)
    return t


class LiveView:
    """``update(status)`` redraws; on a non-TTY prints a line every ``plain_period_s``."""

    def __init__(self, out: IO[str] | None = None, *, plain_period_s: float = 1.0,
                 force_plain: bool = False) -> None:
        self.out = out or sys.stdout
        self.tty = self.out.isatty() and not force_plain
        self.plain_period_s = plain_period_s
        self._next_plain = 0.0
        self._live: Live | None = None
        self._console: Any = None

    def __enter__(self) -> LiveView:
        if self.tty:
            self._console = Console(file=self.out)
            self._live = Live(console=self._console, refresh_per_second=4, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.__exit__(None, None, None)
            self._live = None

    def update(self, st: ServiceStatus, extra: dict[str, str] | None = None) -> None:
        if self._live is not None:
            self._live.update(status_table(st, extra))
            return
        if st.t_s >= self._next_plain:
            self._next_plain = st.t_s + self.plain_period_s
            line = status_line(st, " ".join(f"{k}={v}" for k, v in (extra or {}).items()))
            print(line, file=self.out, flush=True)

    def message(self, text: str) -> None:
        if self._live is not None and self._console is not None:
            self._console.print(text)
        else:
            print(text, file=self.out, flush=True)


def demo_summary(service: Any, ap: Any, elapsed_s: float, ended: str | None = None) -> str:
    """The lines the demo prints when it ends (mocked autopilot or SITL as ``ap``);
    ``ended``: why it ended, if the caller knows."""
    lines = [f"--- demo summary ({elapsed_s:.1f} s) ---"]
    if ended:
        lines.append(f"ended: {ended}")
    if service.contact_events:
        t, f = service.contact_events[0]
        lines.append(f"contact detected at t={t:.1f} s, estimated {f:.2f} N")
    else:
        lines.append("no contact detected")
    lines.append(f"peak force (estimated, while in contact): {service.peak_force_n:.2f} N")
    states = " -> ".join(new for _t, _old, new in service.perch_log) or "none"
    lines.append(f"perch states: {states}")
    st = service.status()
    if service.perch_log and service.perch_log[-1][2] == "IDLE" and any(
            old == "STOW" for _t, old, _new in service.perch_log):
        # the residual of the estimate once the arm is stowed and unloaded again
        true = f"{st.true_force_n:.2f} N" if st.true_force_n is not None else "unknown"
        lines.append(f"force after stow: {st.fmag_n:.2f} N (true {true})")
    loops = service.run_summary()["loops"]
    misses = ", ".join(
        f"{k} {v}" + (f" ({loops[k]['deadline_misses_since_ready']} since ready)"
                      if "deadline_misses_since_ready" in loops.get(k, {}) else "")
        for k, v in st.deadline_misses.items())
    lines.append(f"deadline misses: {misses}")
    lines.append(f"IMU samples: {st.imu_samples}, estimates: {service.estimates}")
    lines.append(f"MAVLink messages sent by the payload: {st.link.get('messages_out', 0)}, "
                 f"received: {st.link.get('messages_in', 0)}")
    with contextlib.suppress(Exception):
        lines.append(f"mocked autopilot: {ap.messages_sent} messages sent, "
                     f"{len(ap.received)} received")
    return "\n".join(lines)
