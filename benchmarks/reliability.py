"""Run the reliability and security campaign and write ``docs/reliability.md``.

    python benchmarks/reliability.py            # report form (a few minutes)
    python benchmarks/reliability.py --long     # long form (≥ 100,000 parser inputs, ...)

Prints the figures as JSON on stdout as well. The pytest suite (``sitl_tests/reliability``)
runs the same campaigns in a bounded form and asserts their invariants.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any, TypeVar

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from payload_app.assembly import StartupError  # noqa: E402
from sitl_tests.reliability import (  # noqa: E402
    app_faults,
    attacks,
    faults,
    fuzz_mavlink,
    fuzz_parsers,
    load,
    persistence,
)
from sitl_tests.reliability.rig import RigOptions  # noqa: E402

T = TypeVar("T")

SIZES = {
    "report": {"mavlink": 20_000, "stream": 20_000, "sdk_ticks": 400, "config": 3_000,
               "persistence": 500, "load_s": 10.0, "attack_rounds": 50, "fault_runs": 1,
               "corruption_s": 3.0, "app_kills": 5},
    "long": {"mavlink": 60_000, "stream": 60_000, "sdk_ticks": 2_000, "config": 10_000,
             "persistence": 2_000, "load_s": 30.0, "attack_rounds": 200, "fault_runs": 3,
             "corruption_s": 10.0, "app_kills": 20},
}


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run(form: str) -> dict[str, Any]:
    size = SIZES[form]
    out: dict[str, Any] = {"form": form, "started_utc": time.strftime("%Y-%m-%d %H:%M:%S",
                                                                      time.gmtime()),
                           "commit": _git_commit(), "python": platform.python_version(),
                           "cpus": os.cpu_count(), "load_average_before": os.getloadavg()}
    t0 = time.monotonic()
    print(f"[reliability] {form} form: fuzzing", file=sys.stderr)
    fm = fuzz_mavlink.run_mavlink_fuzz(size["mavlink"], seed=101)
    parsers = [fuzz_parsers.run_rvc_fuzz(size["stream"], seed=102),
               fuzz_parsers.run_shtp_fuzz(size["stream"], seed=103),
               fuzz_parsers.run_dynamixel_stream_fuzz(size["stream"], seed=104),
               fuzz_parsers.run_dynamixel_sdk_fuzz(size["sdk_ticks"], seed=105),
               fuzz_parsers.run_config_fuzz(size["config"], seed=106)]
    out["fuzz_mavlink"] = {k: v for k, v in asdict(fm).items() if k != "by_kind"} | {
        "by_kind": dict(fm.by_kind)}
    out["fuzz_parsers"] = [asdict(p) for p in parsers]
    print("[reliability] security", file=sys.stderr)
    sec = attacks.run_security_campaign(size["attack_rounds"], seed=107)
    out["security"] = asdict(sec)
    print("[reliability] persistence", file=sys.stderr)
    per = persistence.run_persistence_campaign(size["persistence"], seed=108)
    out["persistence"] = asdict(per)
    print("[reliability] faults", file=sys.stderr)
    records: list[Any] = []
    out["campaign_errors"] = errors = []
    for _ in range(size["fault_runs"]):
        records.extend(_or_none(errors, "faults", faults.run_fault_campaign) or [])
    out["faults"] = [asdict(r) for r in records]
    corr = _or_none(errors, "IMU corruption", lambda: faults.run_imu_corruption(
        (0.01, 0.02, 0.05, 0.10), seconds=size["corruption_s"])) or []
    out["imu_corruption"] = [asdict(c) for c in corr]
    print("[reliability] faults on the app process", file=sys.stderr)
    app_records, kill = _or_none(errors, "faults on the app process", lambda: (
        app_faults.run_app_campaign(full=True, kill_trials=size["app_kills"]))) or (
        [], app_faults.AppKillResult(notes=["not run"]))
    out["app_faults"] = [asdict(x) for x in app_records]
    out["app_kill9"] = asdict(kill)
    print("[reliability] load", file=sys.stderr)
    ld = _or_none(errors, "load", lambda: load.run_load(duration_s=size["load_s"]))
    out["load"] = asdict(ld if ld is not None else load.LoadResult(notes=["not run"]))
    out["seconds"] = time.monotonic() - t0
    out["load_average_after"] = os.getloadavg()
    return out


def _or_none(errors: list[str], what: str, campaign: Callable[[], T]) -> T | None:
    """Run a campaign on the service (in-process or the app process); when it cannot start (a
    starved machine: its emulated servos miss the bring-up), say so in the report instead of
    ending the run."""
    try:
        return campaign()
    except (AssertionError, StartupError) as exc:
        errors.append(f"{what}: {exc}")
        print(f"[reliability] {what} not run: {exc}", file=sys.stderr)
        return None


def _ms(x: float | None) -> str:
    return "—" if x is None else f"{x * 1000:.0f}"


def render(r: dict[str, Any], command: str) -> str:
    opts = RigOptions()
    fm = r["fuzz_mavlink"]
    parsers = r["fuzz_parsers"]
    sec = r["security"]
    per = r["persistence"]
    recs = r["faults"]
    ld = r["load"]
    inputs = fm["datagrams"] + sum(p["inputs"] for p in parsers)
    crashes = fm["crashes"] + sum(p["crashes"] for p in parsers)
    unintended = fm["unintended_motions"] + ld["malformed_moved"] + sum(
        p["bad_outputs"] for p in parsers if "controller" in p["name"])
    bad_outputs = sum(p["bad_outputs"] for p in parsers)
    # a freeze may legitimately raise nothing (the IMU thread woke first): see section 2
    real = [x for x in recs if x["cause"] != "none"
            and not (x["name"].startswith("clock jump: process frozen") and not x["raised"])]
    to_safe = [x["to_safe_s"] for x in real if x["to_safe_s"] is not None]
    safe_missing = [x["name"] for x in real if x["to_safe_s"] is None]
    attacks_total = sum(sec["attacks_sent"].values())
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(fm["by_kind"].items()))
    held = ld["deadline_miss_fraction"] < 0.01 and ld["unanswered"] == 0 \
        and not ld["failsafes_raised"]
    lines = [
        "# Reliability and security campaign",
        "",
        f"Generated by `{command}` ({r['form']} form) on {r['started_utc']} UTC, commit "
        f"`{r['commit']}`, Python {r['python']}, {r['cpus']} CPUs, load average before "
        f"{r['load_average_before'][0]:.2f} / after {r['load_average_after'][0]:.2f} "
        f"(timing figures depend on it), {r['seconds']:.0f} s. "
        "Regenerate with `python benchmarks/reliability.py` (long form: `--long`). "
        "The pytest suite `sitl_tests/reliability/` runs the same campaigns in a bounded "
        "form and asserts the invariants; the timings below are reported, not asserted.",
        *(["", f"**Campaigns that could not run:** {'; '.join(r['campaign_errors'])}."]
          if r.get("campaign_errors") else []),
        "",
        "## Summary",
        "",
        "| figure | value | wanted |",
        "| --- | --- | --- |",
        f"| inputs tried, all parsers | {inputs:,} | ≥ 100,000 in the long form |",
        f"| crashes (exceptions escaping a parser, bridge loop errors) | {crashes} | 0 |",
        f"| unintended motions (commands reaching the arm against the spec; goal ticks "
        f"moved under hostile servo replies; malformed commands moving the real service's "
        f"arm) | {unintended} | 0 |",
        f"| bad parser outputs (non-unit quaternions, non-CRC-valid packets, silent config "
        f"errors) | {bad_outputs} | 0 |",
        f"| malformed commands not DENIED / commands received without ACK (bridge fuzz; "
        f"real service) | {fm['malformed_not_denied']} / {fm['acks_missing']}; "
        f"{ld['malformed_not_denied']} / "
        f"{ld['malformed_unanswered'] + ld['app_received'] - ld['app_answered']} | 0 / 0 |",
        f"| faults injected (kinds × runs) | {len(recs)} | every kind in the issue |",
        f"| worst time failsafe raised → safe state confirmed | "
        f"{_ms(max(to_safe) if to_safe else None)} ms | ≤ 100 ms |",
        f"| faults whose safe state was not confirmed | {len(safe_missing)} "
        f"{'(' + '; '.join(sorted(set(safe_missing))) + ')' if safe_missing else ''} | 0 |",
        f"| faults recovered without restart (service in-process; app process) | "
        f"{sum(1 for x in recs if x['recovered'])}/{len(recs)}; "
        f"{sum(1 for x in r['app_faults'] if x['recovered'])}/{len(r['app_faults'])} | all |",
        f"| app-process faults whose safe state was not seen | "
        f"{'; '.join(x['name'] for x in r['app_faults'] if not x['safe_seen']) or 'none'} | "
        f"none |",
        f"| load: {ld['commands_per_s']:,.0f} COMMAND_LONG/s for {ld['duration_s']:.0f} s + "
        f"param storm — held | {'yes' if held else 'no'} (deadline misses "
        f"{ld['deadline_miss_fraction'] * 100:.2f} %, unanswered {ld['unanswered']}, "
        f"{ld['app_kernel_drops']} dropped by the kernel before the service read them) | "
        f"misses < 1 %, all answered |",
        f"| persistence trials (kill -9 during writes) / corruptions / lost acknowledged "
        f"writes | {per['trials']} / {per['corruptions']} / {per['lost_acknowledged_writes']} "
        f"| ≥ 500 / 0 / 0 |",
        f"| signed-link attacks sent / accepted | {attacks_total} / {sec['attacks_accepted']} "
        f"| — / 0 |",
        f"| signing key found in logs, STATUSTEXT, tlog, reprs | {len(sec['key_leaks'])} | 0 |",
        "",
        "## 1. Bad input (fuzzing)",
        "",
        "Seeded mutation engine (`sitl_tests/reliability/mutate.py`); hypothesis runs the same "
        "parsers in pytest. MAVLink goes to the real bridge over UDP loopback with a recording "
        "handler; a reference parser and an independent reading of INTERFACES.md "
        "(`oracle.py`) say which commands may move the arm.",
        "",
        "| stream | inputs | outputs | crashes | bad outputs | s | notes |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        f"| MAVLink datagrams → running bridge ({kinds}) "
        f"| {fm['datagrams']:,} | {fm['frames_on_wire']:,} frames, {fm['commands_addressed']:,} "
        f"commands to us, {fm['motions_executed']} valid motions executed | {fm['crashes']} | "
        f"{fm['unintended_motions']} unintended motions, {fm['params_out_of_range']} params "
        f"out of range | {fm['seconds']:.1f} | {'; '.join(fm['notes'][:3])} |",
    ]
    for p in parsers:
        extra = ", ".join(f"{k} {v}" for k, v in p["extra"].items()
                          if not k.startswith("goal_ticks"))
        lines.append(f"| {p['name']} | {p['inputs']:,} | {p['outputs']:,} | {p['crashes']} | "
                     f"{p['bad_outputs']} | {p['seconds']:.1f} | {extra} "
                     f"{'; '.join(p['notes'][:2])} |")
    lines += [
        "",
        "## 2. Faults",
        "",
        "The real service (`payload_app.runtime.PayloadService`, `sitl_tests/reliability/"
        "rig.py`) in the campaign's process, on its emulated hardware (`servos.driver = "
        "\"emulated\"`, `imu.driver = \"emulated\"`: the servo emulator with the arm plant "
        "and the RVC IMU emulator on ptys, through the real SDK and serial source), against "
        "the mocked ArduPilot on UDP or TCP, a GCS on the mock's GCS link. Faults act on the "
        "service's hardware edges and links only; the failsafe, the safe action and the "
        f"ACKs are the service's. Its settings: link timeout {opts.link_timeout_s:g} s, IMU "
        f"stale {opts.imu_stale_s:g} s, recovery {opts.recovery_s:g} s, servo fault after "
        f"{opts.servo_fault_after_failures} missed replies (the product defaults), the demo "
        "config otherwise. *detect* = injection → failsafe raised in the service's log "
        "(includes the timeout); *to safe* = raised → safe state confirmed on the hardware "
        "side (torque off in every reachable emulated servo for limp; controller holding and "
        "goals still for hold); *recovery* = fault removed → failsafe cleared; *recovered* = "
        "a GCS command moves the arm again with no restart; *logged* = raise and clear in the "
        "service's log and as STATUSTEXT at the GCS. The service has no servo reboot command: "
        "a servo that shut itself down is recovered by a power cycle, as on the vehicle.",
        "",
        "| fault | cause | safe action | detect ms | to safe ms | recovery ms | recovered | "
        "logged | notes |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for x in recs:
        lines.append(f"| {x['name']} | {x['cause']} | {x['expected_action']} | "
                     f"{_ms(x['detect_s'])} | {_ms(x['to_safe_s'])} | {_ms(x['recovery_s'])} | "
                     f"{'yes' if x['recovered'] else 'NO'} | {'yes' if x['logged'] else 'NO'} | "
                     f"{'; '.join(x['notes'])} |")
    lines += [
        "",
        "The same kinds of fault on the real app process (`continuum-payload run` against the "
        "mocked autopilot, through `testsupport/harness.py`), observed from outside only: "
        "*detect* = fault → the app's `Failsafe …` STATUSTEXT at the GCS (the harness config: "
        "link timeout 2 s, autopilot timeout 3 s); *safe seen* = EMERGENCY heartbeat and "
        "ARM_THETA no longer changing (hold) / EMERGENCY (limp); *recovery* = fault removed → "
        "`… cleared`; *recovered* = a GCS command moves the arm again. For the link cut, what "
        "the app said while cut is read back from its own tlog.",
        "",
        "| fault (app process) | cause | safe action | detect ms | safe seen | recovery ms | "
        "recovered | logged | notes |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for x in r["app_faults"]:
        lines.append(f"| {x['name']} | {x['cause']} | {x['expected_action']} | "
                     f"{_ms(x['detect_s'])} | {'yes' if x['safe_seen'] else 'NO'} | "
                     f"{_ms(x['recovery_s'])} | {'yes' if x['recovered'] else 'NO'} | "
                     f"{'yes' if x['logged'] else 'NO'} | {'; '.join(x['notes'])} |")
    k = r["app_kill9"]
    lines += [
        "",
        f"kill -9 of the app while a GCS sets EST_CONT_THR as fast as it can, then a restart on "
        f"the same parameter file: {k['trials']} trials, {k['corruptions']} corrupt or "
        f"never-set values, restarted app reports a value that was set: "
        f"{'yes' if k['restarts_ok'] else 'NO'}.",
    ]
    lines += [
        "",
        "IMU bytes corrupted on the wire (RVC at 100 Hz; a frame is 19 bytes, so a fraction p "
        "of corrupted bytes leaves about (1 − p)^19 of the frames intact):",
        "",
        "| corrupted bytes | bytes hit | samples/s kept | bad samples | wrong samples passing "
        "the 8-bit checksum | failsafes |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for c in r["imu_corruption"]:
        lines.append(f"| {c['fraction'] * 100:.0f} % | {c['bytes_corrupted']} | "
                     f"{c['samples_per_s']:.1f} | {c['bad_samples']} | {c['wrong_samples']} | "
                     f"{', '.join(c['failsafes']) or 'none'} |")
    lines += [
        "",
        "## 3. Persistence",
        "",
        "A single-threaded zygote forks one writer per trial; the writer writes versions "
        "1, 2, 3, … through OUR functions (`ParamStore.set`, `estimation.calibration."
        "save_calibration`, `arm.tendon_mapping.save_calibration`, `mavlink_bridge.security."
        "write_timestamp`) and reports each write that returned; SIGKILL at a random moment "
        "(0–20 ms); the file is then loaded with our loaders and must hold the last "
        "acknowledged version or the one in flight, complete and unmixed.",
        "",
        "| trials | per target | kills inside a write (temp file left) | writes completed | "
        "corruptions | lost acknowledged writes | s |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        f"| {per['trials']} | {', '.join(f'{k} {v}' for k, v in per['by_target'].items())} | "
        f"{per['kills_during_write']} | {per['writes_completed']} | {per['corruptions']} | "
        f"{per['lost_acknowledged_writes']} | {per['seconds']:.1f} |",
        "",
        "## 4. Load",
        "",
        "On the real service, from the GCS through the mocked autopilot (its Python router "
        "in the same process) while the arm moves: 35 % valid ARM_SET_CONFIGURATION, 15 % "
        "valid REQUEST_MESSAGE, 50 % invalid (NaN/out-of-range θ, unknown commands, bad "
        "ARM_MODE), plus PARAM_REQUEST_LIST at 10/s and PARAM_REQUEST_READ at 200/s; then "
        f"{ld['malformed_sent']} malformed commands one by one. Kernel drops are counted "
        "on every UDP socket on the way (GCS → mock → service and back).",
        "",
        "| figure | value |",
        "| --- | --- |",
        f"| duration | {ld['duration_s']:.1f} s |",
        f"| COMMAND_LONG sent (valid) | {ld['commands_sent']:,} ({ld['valid_sent']:,}), "
        f"{ld['commands_per_s']:,.0f}/s |",
        f"| COMMAND_ACK received / unanswered (valid unanswered) | {ld['acks_received']:,} / "
        f"{ld['unanswered']} ({ld['valid_unanswered']}) |",
        f"| arm commands executed | {ld['arm_commands_executed']:,} |",
        f"| PARAM_VALUE wanted / received | {ld['param_requests']:,} / {ld['param_values']:,} |",
        f"| control ticks / deadline misses | {ld['control_ticks']:,} / {ld['deadline_misses']} "
        f"({ld['deadline_miss_fraction'] * 100:.2f} %) |",
        f"| HEARTBEAT max gap | {ld['heartbeat_max_gap_s'] * 1000:.0f} ms (1 Hz nominal) |",
        f"| DEBUG_VECT ARM_FORCE messages / max gap | {ld['force_msgs']:,} / "
        f"{ld['force_max_gap_s'] * 1000:.0f} ms |",
        f"| failsafes raised by the load / still active after it | "
        f"{', '.join(ld['failsafes_raised']) or 'none'} / {ld['failsafe_after'] or 'none'} |",
        f"| kernel drops to the service / back | {ld['app_kernel_drops']} / "
        f"{ld['peer_kernel_drops']} |",
        f"| malformed commands one by one: sent / unanswered / not refused / moved the arm | "
        f"{ld['malformed_sent']} / {ld['malformed_unanswered']} / "
        f"{ld['malformed_not_denied']} / {ld['malformed_moved']} |",
        "",
        "## 5. Security (signing on, one allowed commander)",
        "",
        "| attack | sent |",
        "| --- | --- |",
    ]
    for k, v in sec["attacks_sent"].items():
        lines.append(f"| {k} | {v} |")
    lines += [
        "",
        f"Accepted: **{sec['attacks_accepted']}**; attacking commands not answered DENIED "
        f"NOT_AUTHORIZED: {sec['attacks_unanswered_or_not_denied']}; the signed commander's "
        f"commands obeyed: {sec['legit_accepted']}/{sec['legit_sent']}; after a forged packet "
        f"with a far-future timestamp on the commander's stream the commander still works: "
        f"{'yes' if sec['legit_after_forged_timestamp'] else 'NO'}; key leaks: "
        f"{len(sec['key_leaks'])} (searched: every log record at DEBUG, STATUSTEXT, all bytes "
        "the bridge sent, the tlog, reprs of the bridge status/security/config, the error of a "
        "malformed key file; raw, hex, base64).",
        "",
        "## Issues found by the campaign (fixed; regression tests in the suite)",
        "",
        "- A forged signed packet with a far-future timestamp locked the real commander out "
        "(the stream timestamp was recorded before the signature was checked).",
        "- A servo going silent during a failsafe limp deadlocked the service (fault listeners "
        "ran under the bus lock).",
        "- `ArmController.hold()` after a process stall kept slewing towards the motion's "
        "sample at *now*; it now holds the goals last sent "
        "(`test_after_a_stall_hold_keeps_the_goals_where_they_were`).",
        "- The app had no safe action when the commanding GCS was lost; it now holds the arm "
        "and ends the command CANCELLED (row *GCS heartbeat loss while in control*).",
        "- A servo recovering while the arm held moved every tendon by the pretension offset "
        "(found by the SDK status-packet fuzzing).",
        "",
        "## 6. ArduPilot SITL",
        "",
        "`sitl_tests/test_ardupilot_sitl.py` runs the app against ArduCopter SITL when "
        "`ARDUPILOT_SITL_BIN` names the binary; it skips otherwise (no SITL on this machine).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", action="store_true", help="the long form")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "reliability.md")
    ap.add_argument("--json", type=Path, default=None, help="also write the raw figures here")
    ap.add_argument("--render", type=Path, default=None, metavar="JSON",
                    help="no run: write the report from the raw figures of an earlier run")
    args = ap.parse_args(argv)
    if args.render is not None:
        result = json.loads(args.render.read_text(encoding="utf-8"))
    else:
        result = run("long" if args.long else "report")
    command = "python benchmarks/reliability.py" + (" --long" if result["form"] == "long"
                                                    else "")
    text = json.dumps(result, indent=1, default=str)
    if args.json is not None:  # first: a report that fails to render keeps its figures
        args.json.write_text(text + "\n", encoding="utf-8")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render(result, command) + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
