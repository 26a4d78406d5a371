"""`continuum-payload estimate`: every bad file is one clear message and exit 2, never a
traceback; the directional estimator without a prior says how to give one."""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estimation import ForceSample
from estimation.replay import SampleLogWriter, log_columns
from payload_app.cli import main

REPO = Path(__file__).resolve().parents[2]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "payload_app", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def write_sample_log(path: Path, n: int = 20) -> Path:
    with SampleLogWriter(path) as w:
        for i in range(n):
            w.write(ForceSample.make(0.01 * i, np.eye(3), [0.0, 0.0]))
    return path


def write_tlog(path: Path) -> Path:
    from mavlink_bridge import dialect

    m = dialect.load()
    mav = m.MAVLink(None, 1, 191)
    out = bytearray()
    for i in range(20):
        for name, value in (("ARM_THETA", 10.0 + 0.1 * i), ("ARM_DELTA", 0.0)):
            msg = m.MAVLink_named_value_float_message(i * 10, name.encode(), value)
            out += (1_700_000_000_000_000 + i * 10_000).to_bytes(8, "big") + msg.pack(mav)
    path.write_bytes(bytes(out))
    return path


def test_a_random_binary_file_is_a_message_and_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "random.bin"
    path.write_bytes(random.Random(11).randbytes(4000))
    done = cli("estimate", str(path))
    assert done.returncode == 2
    assert "Traceback" not in done.stderr and done.stdout == ""
    assert done.stderr.count(str(path)) == 1  # the path once, not "X: X: ..."


def test_a_folder_as_the_log_is_exit_2(tmp_path: Path) -> None:
    done = cli("estimate", str(tmp_path))
    assert done.returncode == 2
    assert done.stderr.strip() == f"estimate: {tmp_path}: is a folder; give a log file (a CSV " \
                                  "sample log or a .tlog) in it"


def test_a_header_only_csv_says_so_without_a_numpy_warning(tmp_path: Path) -> None:
    path = tmp_path / "header.csv"
    path.write_text(",".join(log_columns()) + "\n")
    done = cli("estimate", str(path))
    assert done.returncode == 2
    assert done.stderr.strip() == f"estimate: {path}: the log has a header but no samples"


def test_directional_without_a_prior_says_how_to_give_one_and_exits_2(tmp_path: Path) -> None:
    log = write_sample_log(tmp_path / "samples.csv")
    done = cli("estimate", str(log), "--estimator", "directional", "--out",
               str(tmp_path / "f.csv"))
    assert done.returncode == 2
    assert "needs the force's direction, and none was given" in done.stderr
    assert "--prior gravity" in done.stderr
    assert not (tmp_path / "f.csv").exists()
    ok = cli("estimate", str(log), "--estimator", "directional", "--prior", "gravity",
             "--out", str(tmp_path / "f.csv"))
    assert ok.returncode == 0, ok.stderr


def _mutate(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 12)):
        op = rng.randrange(4)
        pos = rng.randrange(len(b) + 1)
        if op == 0 and b:
            b[min(pos, len(b) - 1)] = rng.randrange(256)
        elif op == 1:
            b[pos:pos] = rng.randbytes(rng.randint(1, 16))
        elif op == 2:
            del b[pos:pos + rng.randint(1, 64)]
        else:
            b = b[:pos]
    return bytes(b)


@pytest.mark.parametrize("kind", ["csv", "tlog", "random"])
def test_fuzzed_logs_never_raise(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 kind: str) -> None:
    """Seeded, bounded: 40 mutated or random files per reader; each is exit 0 or a message and
    exit 2 (in-process, so any uncaught exception fails the test with its traceback)."""
    rng = random.Random(f"estimate-{kind}")
    seed = {"csv": lambda: write_sample_log(tmp_path / "seed.csv").read_bytes(),
            "tlog": lambda: write_tlog(tmp_path / "seed.tlog").read_bytes(),
            "random": lambda: b""}[kind]()
    suffix = ".tlog" if kind == "tlog" else ".csv" if kind == "csv" else ".bin"
    for i in range(40):
        data = _mutate(rng, seed) if seed else rng.randbytes(rng.randint(0, 3000))
        path = tmp_path / f"fuzz{i}{suffix}"
        path.write_bytes(data)
        code = main(["estimate", str(path), "--out", str(tmp_path / "out.csv")])
        err = capsys.readouterr().err
        assert code in (0, 2), (i, err)
        if code == 2:
            assert err.startswith(f"estimate: {path}: ") and err.count(str(path)) == 1, err


# --- the arm it replays with (issue 12: estimate ignored the tip mass) --------------------------
def _forces(out: Path) -> np.ndarray:
    data = np.genfromtxt(out, delimiter=",", names=True, dtype=None, encoding="utf-8")
    return np.stack([data["force_x_n"], data["force_y_n"], data["force_z_n"]], axis=-1)


def test_the_tip_mass_of_the_flown_arm_is_removed_from_the_replay(tmp_path: Path) -> None:
    """The synthetic flight of flight_logs (level base, θ 30°, the tip as if unloaded): with a
    40 g tip mass given, by the flag, by a config or by the flight's run record, its weight is
    removed, and all three give the same estimates; without one nothing changes."""
    import json

    from testsupport.flight_logs import write_flight

    logs = write_flight(tmp_path / "logs")
    sample_log = logs["samples"]

    def estimate(name: str, *extra: str) -> tuple[np.ndarray, str]:
        out = tmp_path / f"{name}.csv"
        r = cli("estimate", str(sample_log), "--out", str(out), *extra)
        assert r.returncode == 0, r.stderr
        return _forces(out), r.stderr

    plain, said = estimate("plain")
    assert "as flown" not in said  # the run record's arm has no tip mass
    flag, _ = estimate("flag", "--tip-mass-g", "40")
    moved = np.abs(flag - plain).max(axis=1)
    assert np.median(moved) > 0.05, np.median(moved)  # N: the weight's seen part (≈ 0.39 N · ...)
    cfg = tmp_path / "app.toml"
    cfg.write_text("[arm]\ntip_mass_kg = 0.04\n")
    by_config, said = estimate("config", "--config", str(cfg))
    assert "tip mass 40 g" in said
    np.testing.assert_allclose(by_config, flag, atol=1e-6)
    record = json.loads(logs["run"].read_text())
    record["config"]["arm"]["tip_mass_kg"] = 0.04
    logs["run"].write_text(json.dumps(record))
    by_record, said = estimate("record")
    assert f"from {logs['run']}" in said and "tip mass 40 g" in said, said
    np.testing.assert_allclose(by_record, flag, atol=1e-6)
    kept, _ = estimate("kept", "--tip-mass-g", "0")
    np.testing.assert_allclose(kept, plain, atol=1e-6)


@pytest.mark.parametrize("args, says", [
    (["--tip-mass-g", "-5"], "--tip-mass-g must be ≥ 0 g"),
    (["--config", "/nonexistent/app.toml"], "cannot read the config file"),
])
def test_a_bad_arm_source_is_one_message_and_exit_2(tmp_path: Path, args: list[str],
                                                   says: str) -> None:
    r = cli("estimate", str(write_sample_log(tmp_path / "s.csv")), *args)
    assert r.returncode == 2, r.stderr
    assert says in r.stderr and "Traceback" not in r.stderr
