"""Log rotation, the disk bound, and the tlog format (read back with pymavlink)."""

from __future__ import annotations

from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from mavlink_bridge.link import TlogWriter
from payload_app.log_files import (
    LogFileInfo,
    RotatingLog,
    RunRecord,
    files_to_delete,
    managed_files,
)


def test_the_oldest_files_go_first_until_the_total_fits() -> None:
    files = [LogFileInfo(Path(f"f{i}"), 100, float(i)) for i in range(5)]
    assert files_to_delete(files, 250) == [Path("f0"), Path("f1"), Path("f2")]


def test_files_being_written_are_never_deleted() -> None:
    files = [LogFileInfo(Path("old"), 100, 0.0), LogFileInfo(Path("cur"), 100, 1.0)]
    assert files_to_delete(files, 50, frozenset({Path("old")})) == [Path("cur")]


def test_a_full_file_rotates_and_each_file_starts_with_the_header(tmp_path: Path) -> None:
    log = RotatingLog(tmp_path, "samples", "csv", max_file_bytes=100, max_total_bytes=10_000,
                      header=b"t,f\n")
    for _ in range(30):
        log.write(b"0.000,1.00\n")
    log.close()
    assert len(log.files_written) >= 3
    for p in log.files_written:
        text = p.read_bytes()
        assert text.startswith(b"t,f\n") and len(text) <= 100


def test_the_directory_stays_within_the_total_bound(tmp_path: Path) -> None:
    log = RotatingLog(tmp_path, "mavlink", "tlog", max_file_bytes=1000, max_total_bytes=3000)
    for _ in range(200):
        log.write(b"x" * 100)
    log.close()
    assert sum(f.size_bytes for f in managed_files(tmp_path)) <= 3000
    assert log.path is not None and log.path.exists()


def test_the_runs_record_outlives_the_rotation_of_its_own_logs(tmp_path: Path) -> None:
    record = RunRecord(tmp_path)
    record.write({"started_unix_s": 1.0})
    log = RotatingLog(tmp_path, "samples", "csv", max_file_bytes=500, max_total_bytes=1000)
    for _ in range(50):  # 5 kB through a 1 kB bound: the run's oldest files go
        log.write(b"x" * 100)
    assert record.path.exists()
    assert len([p for p in log.files_written if p.exists()]) < len(log.files_written)
    record.close()  # the run is over: the next run's rotation may take it
    log.close()
    nxt = RotatingLog(tmp_path, "samples", "csv", max_file_bytes=500, max_total_bytes=600)
    for _ in range(20):
        nxt.write(b"x" * 100)
    nxt.close()
    assert not record.path.exists()


def test_other_files_in_the_directory_are_left_alone(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_bytes(b"y" * 5000)
    log = RotatingLog(tmp_path, "mavlink", "tlog", max_file_bytes=500, max_total_bytes=1000)
    for _ in range(50):
        log.write(b"x" * 100)
    log.close()
    assert (tmp_path / "notes.txt").exists()


def test_a_tlog_reads_back_in_pymavlink_with_its_timestamps(tmp_path: Path) -> None:
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    rotating = RotatingLog(tmp_path, "mavlink", "tlog", max_file_bytes=1 << 20,
                           max_total_bytes=1 << 22)
    tlog = TlogWriter(rotating)
    for i in range(5):
        pkt = mav.MAVLink_named_value_float_message(i, b"ARM_FMAG", 0.1 * i).pack(enc)
        tlog.write(pkt, t_unix_s=1_700_000_000.0 + i)
    tlog.close()
    assert rotating.path is not None
    reader = mavutil.mavlink_connection(str(rotating.path), dialect="ardupilotmega")
    msgs = []
    while (m := reader.recv_match(type="NAMED_VALUE_FLOAT")) is not None:
        msgs.append(m)
    assert [round(m.value, 3) for m in msgs] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert msgs[2]._timestamp == 1_700_000_002.0
