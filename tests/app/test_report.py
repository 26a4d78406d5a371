"""`continuum-payload report`: a flight's logs as one HTML page; a cut log is read up to its
last good record; every bad file is one clear message and exit 2, never a traceback."""

from __future__ import annotations

import base64
import html
import random
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from payload_app.cli import main
from payload_app.flight_figure import decimate
from payload_app.flight_log import FlightLogError, Track, load_flight
from payload_app.flight_report import intervals, summary_rows
from tests.app.test_cli_estimate_files import _mutate
from testsupport.flight_logs import write_flight

REPO = Path(__file__).resolve().parents[2]


def summary(page: str) -> dict[str, str]:
    return {html.unescape(k): html.unescape(v)
            for k, v in re.findall(r"<tr><th>(.*?)</th><td>(.*?)</td></tr>", page)}


def report(tmp_path: Path, *inputs: Path, capsys: pytest.CaptureFixture[str]) -> tuple[
        int, str, str]:
    out = tmp_path / "report.html"
    code = main(["report", *map(str, inputs), "--out", str(out)])
    err = capsys.readouterr().err
    return code, out.read_text(encoding="utf-8") if out.exists() else "", err


def test_the_report_of_a_flight_summarises_contacts_force_perch_failsafes_and_loops(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    logs = tmp_path / "logs"
    write_flight(logs)
    code, page, err = report(tmp_path, logs, capsys=capsys)
    assert code == 0, err
    rows = summary(page)
    assert rows["Contacts"].startswith("1: first at 4.2 s")
    assert rows["Peak force"].startswith("0.82 N at 4.5 s")
    assert rows["Contact threshold"] == "0.3 N (from the run record's config)"
    assert rows["Perch outcome"].startswith("perched, held 2.0 s, released, stowed, ended in "
                                            "IDLE")
    assert rows["Failsafes"] == "imu_stale at 8.0 s for 0.5 s"
    assert rows["Deadline misses"] == "imu 2 (1 since ready)"
    assert rows["Link: autopilot 1/1"].startswith("126 messages")
    assert "Incomplete logs" not in page
    # the figure is in the page itself
    b64 = re.search(r"src='data:image/png;base64,([A-Za-z0-9+/=]+)'", page)
    assert b64 and base64.b64decode(b64.group(1))[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Failsafe imu_stale: hold" in page  # the events table
    assert re.search(r"<td>255/190</td><td>ARM_PERCH</td><td>1, 0.4, 30, 0</td>"
                     r"<td>IN_PROGRESS → ACCEPTED</td>", page)


def test_a_cut_sample_log_and_a_garbled_tlog_tail_are_read_up_to_their_last_good_record(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = write_flight(tmp_path / "logs", summary=False)
    csv = files["samples"].read_bytes()
    lines = csv.count(b"\n")
    files["samples"].write_bytes(csv[: len(csv) - 40])  # a power loss mid-row
    tlog = files["tlog"].read_bytes()
    files["tlog"].write_bytes(tlog[: len(tlog) - 7] + b"\x00" * 4096)
    code, page, err = report(tmp_path, tmp_path / "logs", capsys=capsys)
    assert code == 0, err
    assert f"stopped at line {lines}: the last line is cut" in err
    assert "the last 4" in err and "bytes are not a whole MAVLink record" in err
    assert "Incomplete logs" in page
    rows = summary(page)
    assert rows["Deadline misses"].startswith("not recorded (the run record has no summary")
    assert rows["Perch outcome"].startswith("perched")
    assert re.fullmatch(r"tlog \S+ ends at 9\.9 s; sample log \S+ ends at 10\.0 s \(what "
                        r"follows it is not known\)", rows["Logs cut"]), rows["Logs cut"]
    assert rows["Failsafes"].endswith(", where the tlog ends)")


def test_a_bad_row_in_the_middle_ends_the_sample_log_there(tmp_path: Path) -> None:
    files = write_flight(tmp_path)
    lines = files["samples"].read_text().splitlines(keepends=True)
    lines[300] = "1.0,not-a-number" + lines[300][lines[300].index(",", 4):]
    files["samples"].write_text("".join(lines))
    flight = load_flight([files["samples"]])
    note = flight.files[0]
    assert note.records == 299 and note.stopped.startswith("stopped at line 301: ")
    assert flight.force is not None and len(flight.force) == 299


def test_a_folder_reports_its_newest_run_only(tmp_path: Path) -> None:
    old = write_flight(tmp_path)
    newer = {k: p.rename(p.with_name(p.name.replace("T141320Z", "T151320Z")))
             for k, p in write_flight(tmp_path / "second").items()}
    for p in newer.values():
        p.rename(tmp_path / p.name)
    flight = load_flight([tmp_path])
    assert {n.path.name for n in flight.files} == {p.name for p in newer.values()}
    assert not {n.path.name for n in flight.files} & {p.name for p in old.values()}


def test_a_rotated_run_is_read_whole_in_time_order(tmp_path: Path) -> None:
    write_flight(tmp_path, max_file_bytes=20_000)
    parts = sorted(tmp_path.glob("continuum-samples-*.csv"))
    assert len(parts) >= 3 and len(list(tmp_path.glob("continuum-mavlink-*.tlog"))) >= 2
    flight = load_flight([tmp_path])
    assert sum(n.records for n in flight.files if n.kind == "sample log") == 500
    assert flight.force is not None and len(flight.force) == 500
    assert (np.diff(flight.force.t_s) > 0).all()
    assert summary_rows(flight, (0.3, "test"))[1] == ("Contacts", "1: first at 4.2 s, "
                                                                  "longest 2.8 s")


def test_decimation_keeps_every_peak_and_bounds_the_points() -> None:
    t = np.arange(100_000) * 0.01
    y = np.zeros_like(t)
    y[[123, 45_678, 99_990]] = [5.0, -3.0, 7.0]
    td, yd = decimate(t, y, n_max=2000)
    assert len(td) <= 2100 and (np.diff(td) > 0).all()
    assert {5.0, -3.0, 7.0} <= set(yd.tolist())


def test_intervals_are_the_runs_of_a_track() -> None:
    tr = Track(np.arange(6.0), np.array([0, 1, 1, 0, 1, 1]))
    assert [(i.t0_s, i.t1_s) for i in intervals(tr)] == [(1.0, 3.0), (4.0, 5.0)]


def test_an_estimates_csv_adds_the_replayed_force_and_its_band(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = write_flight(tmp_path / "logs")
    est = tmp_path / "observer.csv"
    assert main(["estimate", str(files["samples"]), "--estimator", "observer",
                 "--out", str(est)]) == 0
    code, page, err = report(tmp_path, files["samples"], est, capsys=capsys)
    assert code == 0, err
    flight = load_flight([files["samples"], est])
    assert flight.replayed is not None and len(flight.replayed.t_s) == 500
    # the replay is on the sample log's clock
    assert flight.replayed.t_s[0] == pytest.approx(flight.force.t_s[0])  # type: ignore[union-attr]
    assert "observer.csv" in page


@pytest.mark.parametrize(("make", "expected"), [
    (lambda d: d / "nope.csv", "no such file or folder"),
    (lambda d: d, "no continuum-payload logs in this folder"),
    (lambda d: _write(d / "random.tlog", random.Random(3).randbytes(3000)),
     "no MAVLink messages in it"),
    (lambda d: _write(d / "header.csv", b"t_s,theta_ref_rad\n"), "no 'delta_ref_rad' column"),
    (lambda d: _write(d / "run.json", b"[1, 2"), "not a run record"),
])
def test_a_file_it_cannot_use_is_one_message_and_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], make: object,
        expected: str) -> None:
    path = make(tmp_path)  # type: ignore[operator]
    code, _page, err = report(tmp_path, path, capsys=capsys)
    assert code == 2
    assert err.startswith(f"report: {path}: ") and expected in err, err
    assert err.count("\n") == 1 and not (tmp_path / "report.html").exists()


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_without_matplotlib_it_says_which_extra_to_install(tmp_path: Path) -> None:
    write_flight(tmp_path)
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from payload_app.cli import main\n"
            f"sys.exit(main(['report', {str(tmp_path)!r}, '--out', 'x.html']))")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60, env={"PYTHONPATH": str(REPO)})
    assert done.returncode == 2
    assert done.stderr.strip() == ("report: needs matplotlib: pip install "
                                   "'continuum-payload[plot]'")


@pytest.mark.parametrize("kind", ["samples", "tlog", "run", "estimates"])
def test_fuzzed_logs_never_raise(tmp_path: Path, kind: str) -> None:
    """Seeded, bounded: 40 mutated files per reader; each reads (whatever it kept) or raises
    FlightLogError with a message naming the file, never anything else."""
    rng = random.Random(f"report-{kind}")
    files = write_flight(tmp_path / "seed")
    if kind == "estimates":
        files["estimates"] = tmp_path / "seed" / "est.csv"
        assert main(["estimate", str(files["samples"]), "--out", str(files["estimates"])]) == 0
    seed = files[kind].read_bytes()
    suffix = {"samples": ".csv", "tlog": ".tlog", "run": ".json", "estimates": ".csv"}[kind]
    for i in range(40):
        path = tmp_path / f"fuzz{i}{suffix}"
        path.write_bytes(_mutate(rng, seed))
        try:
            flight = load_flight([path])
        except FlightLogError as exc:
            assert str(exc).startswith(f"{path}: ") and str(path) in str(exc), exc
            continue
        assert flight.files and flight.files[0].path == path


@pytest.mark.parametrize("record", [
    '{"config": 5}', '{"summary": []}', '{"config": {"mavlink": {"component_id": "x"}}}',
    '{"summary": {"loops": {"imu": 3}, "link": 7}}', '{"started_unix_s": "noon"}', "{}",
])
def test_a_run_record_of_the_wrong_shape_is_read_as_far_as_it_goes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], record: str) -> None:
    files = write_flight(tmp_path / "logs")
    files["run"].write_text(record)
    code, page, err = report(tmp_path, tmp_path / "logs", capsys=capsys)
    assert code == 0, err
    assert summary(page)["Contacts"].startswith("1: first at 4.2 s")


def test_the_progress_bar_shows_when_asked_and_not_on_a_pipe_otherwise(tmp_path: Path) -> None:
    write_flight(tmp_path / "logs")
    runs = {}
    for extra in ((), ("--progress",)):
        runs[extra] = subprocess.run(
            [sys.executable, "-m", "payload_app", "report", str(tmp_path / "logs"), "--out",
             str(tmp_path / "r.html"), *extra], cwd=REPO, capture_output=True, text=True,
            timeout=120)
        assert runs[extra].returncode == 0, runs[extra].stderr
    assert "reading logs" in runs[("--progress",)].stderr
    assert runs[()].stderr == f"wrote {tmp_path / 'r.html'}\n"


def test_an_estimates_csv_alone_is_a_report_of_the_replay(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = write_flight(tmp_path / "logs")
    est = tmp_path / "paper.csv"
    assert main(["estimate", str(files["samples"]), "--out", str(est)]) == 0
    code, page, err = report(tmp_path, est, capsys=capsys)
    assert code == 0, err
    rows = summary(page)
    assert rows["Peak force"].endswith("(replayed; no on-line estimate)")
    assert rows["Contacts"] == "not in the logs"
    assert rows["Failsafes"] == "not in the logs (no tlog)"
