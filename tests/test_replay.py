"""Logs alone: `report`, `replay`, `verify`, the tolerant tlog reader/writer, and third-party readers of our tlogs."""

from __future__ import annotations

import json
import os
import random
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import LOGN
from harness import kill_if_running, rewrite_one_record, write_tlog
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink2

from companion.clock import SIM_EPOCH_UTC_MS, wire_ms
from companion.link.codec import MAV, Codec
from companion.link.tlog import TlogWriter, scan_bytes, scan_tlog
from mission.analysis.report import metrics_from_logs, read_logs, sources_in
from mission.replay.stream import InputError, choose_pace, frame_header, sim_schedule, time_boot_ms, wall_schedule
from mission.stack.rundir import COMPANION_LINKS, SITL_PROCESS, RunDir, TlogName, classify, companion_process

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
_STAMP = struct.Struct(">Q")


def cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """Run `rendezvous ARGS` (bounded) and capture its output."""
    return subprocess.run([sys.executable, "-m", "mission.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def no_traceback(proc: subprocess.CompletedProcess) -> None:
    """The command failed politely: no Python traceback anywhere."""
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stdout + proc.stderr


def error_line(proc: subprocess.CompletedProcess) -> str:
    """The single `error:` line of a failed command."""
    no_traceback(proc)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, proc.stderr
    return lines[0]


CUT_INTO_FRAME = 5  # bytes of the cut record's frame that `_cut_inside_record` keeps


def _cut_inside_record(path: Path, fraction: float) -> list[tuple[int, bytes]]:
    """Truncate a tlog CUT_INTO_FRAME bytes into the frame of the record at `fraction` of the log (a killed
    writer); returns the records that remain whole."""
    records = scan_tlog(path).records
    k = int(len(records) * fraction)
    offset = sum(8 + len(f) for _, f in records[:k])
    path.write_bytes(path.read_bytes()[: offset + 8 + CUT_INTO_FRAME])
    return records[:k]


def _setpoints_of(records: list[tuple[int, bytes]], vid: int) -> int:
    """How many SET_ATTITUDE_TARGET frames companion `vid` (component 191) sent among `records`."""
    want = (vid, MAV.MAV_COMP_ID_ONBOARD_COMPUTER, MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET)
    return sum(frame_header(f) == want for _, f in records)


def fields_except(metrics: dict, *skip: str) -> dict:
    return {k: v for k, v in metrics.items() if k not in skip}


@pytest.fixture(scope="module")
def run_dir(flight) -> Path:
    """One lockstep paper-scenario run (protocol on, the default law), recorded by `rendezvous run`: the session's
    shared flight (tests/conftest.py), so a test that alters its files works on a `copy_run`."""
    return flight(*LOGN).expect(0).out


def copy_run(src: Path, dst: Path) -> Path:
    """A copy of a run directory's mission, metrics and tlogs."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in list(src.glob("*.tlog")) + [src / "mission.toml", src / "metrics.json"]:
        shutil.copy(f, dst / f.name)
    return dst


# -------------------------------------------------------------------------------------------- report
def test_report_on_a_lockstep_run_equals_run(run_dir: Path, tmp_path: Path) -> None:
    recorded = json.loads((run_dir / "metrics.json").read_text())
    proc = cli("report", str(run_dir), "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    again = json.loads((tmp_path / "metrics.json").read_text())
    assert again["arrival_s"] == recorded["arrival_s"] and again["arrival_s"]["0.1"]["1"] is not None
    assert again["spread_s"] == recorded["spread_s"]
    assert fields_except(again, "wall_time_s", "failures") == fields_except(recorded, "wall_time_s", "failures")
    assert (tmp_path / "trajectories.png").stat().st_size > 1000 and (tmp_path / "distance.png").exists()
    assert "t(rho<0.1 m)" in proc.stdout


def test_report_from_named_tlogs_with_mission(run_dir: Path, tmp_path: Path) -> None:
    recorded = json.loads((run_dir / "metrics.json").read_text())
    logs = tmp_path / "logs"
    logs.mkdir()
    for name in ("sitl_v1.tlog", "sitl_v2.tlog", "companion_v1_monitor.tlog", "companion_v2_monitor.tlog"):
        shutil.copy(run_dir / name, logs / name)
    out = tmp_path / "out"
    proc = cli("report", *(str(p) for p in sorted(logs.iterdir())), "--mission", str(run_dir / "mission.toml"),
               "--out", str(out), "--no-plots", "--protocol", "on")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    again = json.loads((out / "metrics.json").read_text())
    assert again["arrival_s"] == recorded["arrival_s"] and again["spread_s"] == recorded["spread_s"]


def test_report_from_companion_logs_only(run_dir: Path, tmp_path: Path) -> None:
    """Without the simulator's logs the companion end of the link gives the same samples."""
    d = copy_run(run_dir, tmp_path / "run")
    for f in d.glob("sitl_v*.tlog"):
        f.unlink()
    proc = cli("report", str(d), "--no-plots")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    again = json.loads((d / "metrics.json").read_text())
    recorded = json.loads((run_dir / "metrics.json").read_text())
    assert again["arrival_s"] == recorded["arrival_s"]


def test_run_and_report_share_one_metrics_from_logs(run_dir: Path, tmp_path: Path) -> None:
    """`run` writes its metrics with report's read_logs + metrics_from_logs: called on the run's own directory
    (RunDir names) with the run's failures, they give back metrics.json but for the wall time."""
    recorded = json.loads((run_dir / "metrics.json").read_text())
    d = RunDir(run_dir)
    m = d.load_mission()
    logs = read_logs(m, sources_in(d.tlogs(), d))
    assert sorted(logs.traces) == m.ids and not logs.missing and not logs.warnings
    assert logs.skipped_bytes == 0 and logs.wall_span_s is not None and logs.wall_span_s > 0
    again = metrics_from_logs(RunDir(tmp_path), m, logs, protocol=d.recorded_protocol(m), wall_time_s=None,
                              failures=recorded["failures"], plots=False)
    assert fields_except(again, "wall_time_s") == fields_except(recorded, "wall_time_s")
    assert json.loads(RunDir(tmp_path).metrics_json.read_text()) == again


def test_rundir_knows_the_names_of_a_run(tmp_path: Path) -> None:
    """RunDir names every file of a run; classify reads the tlog names back (anything else is not standard)."""
    d = RunDir(tmp_path)
    assert d.sitl_tlog(3) == tmp_path / "sitl_v3.tlog"
    assert [d.companion_tlog(2, link).name for link in COMPANION_LINKS] == [
        "companion_v2_vehicle.tlog", "companion_v2_peers.tlog", "companion_v2_monitor.tlog"]
    assert (d.mission_toml.name, d.metrics_json.name, d.pids_json.name, d.ports_json.name) == (
        "mission.toml", "metrics.json", "pids.json", "ports.json")
    assert (d.trajectories_png.name, d.distance_png.name) == ("trajectories.png", "distance.png")
    assert d.process_log(companion_process(2)).name == "companion_v2.log"
    assert d.process_log(SITL_PROCESS).name == "sitl.log"
    assert classify(d.sitl_tlog(12)) == TlogName("sitl", 12)
    assert all(classify(d.companion_tlog(7, k)) == TlogName(k, 7) for k in COMPANION_LINKS)
    assert classify(tmp_path / "flight.tlog") is None and classify(tmp_path / "companion_v1_other.tlog") is None
    with pytest.raises(ValueError):
        d.companion_tlog(1, "gcs")
    src = sources_in([d.companion_tlog(1, "vehicle"), d.sitl_tlog(1), d.companion_tlog(2, "vehicle"),
                      d.companion_tlog(1, "monitor"), tmp_path / "x.tlog"], d)
    assert src.positions == {1: d.sitl_tlog(1), 2: d.companion_tlog(2, "vehicle")}  # the simulator's end first
    assert src.gains == {1: d.companion_tlog(1, "monitor")} and src.other == [tmp_path / "x.tlog"]


# -------------------------------------------------------------------------------------------- verify
def test_verify_passes_on_a_fresh_lockstep_run(run_dir: Path) -> None:
    """Lockstep: every recorded setpoint of each companion is regenerated bitwise."""
    proc = cli("verify", str(run_dir))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "exact (lockstep)" in proc.stdout and "verify: OK" in proc.stdout
    for vid in (1, 2):
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith(f"v{vid}:"))
        # every setpoint the companion recorded sending is regenerated, not just "many"
        sent = _setpoints_of(scan_tlog(run_dir / f"companion_v{vid}_vehicle.tlog").records, vid)
        assert "bitwise equal" in line and int(line.split()[1]) == sent > 1000, (line, sent)


def _alter_peer_distance(path: Path, sender: int, stamp_ms: int, delta_m: float) -> None:
    """Rewrite one received distance (valid CRC, same sequence number) in a peer tlog."""
    rewrite_one_record(
        path, f"distance of {sender} at {stamp_ms} ms",
        lambda m: (m.get_msgId() == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT and m.get_srcSystem() == sender
                   and m.time_boot_ms == stamp_ms),
        lambda m, enc: enc.named_value_float_encode(stamp_ms, b"rho", m.value + delta_m))


def test_verify_names_the_time_of_an_altered_peer_distance(run_dir: Path, tmp_path: Path) -> None:
    d = copy_run(run_dir, tmp_path / "run")
    # distances are stamped in UTC (32-bit): vehicle time 12 s of a lockstep run is the epoch + 12 s
    _alter_peer_distance(d / "companion_v1_peers.tlog", sender=2, stamp_ms=wire_ms(SIM_EPOCH_UTC_MS + 12000),
                         delta_m=0.5)
    proc = cli("verify", str(d))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    line1 = next(ln for ln in proc.stdout.splitlines() if ln.startswith("v1:"))
    assert "DIVERGED" in line1 and "vehicle time 12.000 s" in line1 and "SET_ATTITUDE_TARGET" in line1, line1
    line2 = next(ln for ln in proc.stdout.splitlines() if ln.startswith("v2:"))
    assert "bitwise equal" in line2  # the other companion's logs are untouched
    assert "verify: FAILED" in proc.stdout


def test_verify_follows_a_companion_restart(tmp_path: Path) -> None:
    """A companion killed and restarted appends a second session to its logs; each is checked from a fresh core."""
    out = tmp_path / "restart"
    proc = cli("run", "--quiet", "--out", str(out), "--kill", "companion_v2@6", "--restart-companions", "1",
               "--time-limit", "12", timeout=120)
    assert "companion_v2 restarted" in proc.stdout, proc.stdout + proc.stderr
    v = cli("verify", str(out))
    assert v.returncode == 0, v.stdout + v.stderr
    assert "companion restarted" in v.stdout and "v1:" in v.stdout and "v2:" in v.stdout


def test_verify_on_a_log_cut_mid_frame_checks_the_recorded_part(run_dir: Path, tmp_path: Path) -> None:
    """A log cut by a kill: verify checks every setpoint recorded before the cut and names the cut."""
    d = copy_run(run_dir, tmp_path / "run")
    log = d / "companion_v1_vehicle.tlog"
    kept = _cut_inside_record(log, 0.5)
    proc = cli("verify", str(d), "--vehicle", "1")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"cut mid-record: last {8 + CUT_INTO_FRAME} bytes incomplete" in proc.stderr
    n = int(next(ln for ln in proc.stdout.splitlines() if ln.startswith("v1:")).split()[1])
    # exactly the setpoints recorded before the cut are checked (the cut record's frame is lost)
    assert n == _setpoints_of(kept, 1) > 0


# ------------------------------------------------------------------------------ reader and writer
def test_reader_reads_a_truncated_log_up_to_the_cut(run_dir: Path) -> None:
    data = (run_dir / "sitl_v1.tlog").read_bytes()
    full = scan_bytes(data)
    assert full.skipped == 0 and full.problem() is None and len(full.records) > 5000
    # cut inside the 1001st record's frame
    offset = sum(8 + len(f) for _, f in full.records[:1000])
    cut = scan_bytes(data[: offset + 8 + 5])
    assert cut.records == full.records[:1000]
    assert cut.skipped == cut.tail == 13 and "cut mid-record" in (cut.problem() or "")
    # cut inside the stamp: the 3 stamp bytes are all that is skipped
    in_stamp = scan_bytes(data[: offset + 3])
    assert in_stamp.records == full.records[:1000] and in_stamp.skipped == 3


def test_reader_resyncs_after_garbage_and_rejects_corrupt_frames(run_dir: Path) -> None:
    data = (run_dir / "sitl_v1.tlog").read_bytes()
    full = scan_bytes(data)
    offset = sum(8 + len(f) for _, f in full.records[:500])
    junk = bytes(random.Random(3).randbytes(333))
    mixed = scan_bytes(data[:offset] + junk + data[offset:])
    assert mixed.records == full.records and mixed.skipped == 333 and mixed.first_bad_offset == offset
    # one flipped payload bit: that record fails its CRC and is skipped, the rest is kept
    flipped = bytearray(data)
    flipped[offset + 8 + 12] ^= 0x10
    bad = scan_bytes(bytes(flipped))
    assert len(bad.records) == len(full.records) - 1 and bad.skipped == 8 + len(full.records[500][1])


def test_reader_on_empty_random_mavlink1_and_other_dialect_logs() -> None:
    assert scan_bytes(b"").problem() == "empty log (0 bytes)"
    rnd = scan_bytes(random.Random(7).randbytes(50_000))
    assert rnd.records == [] and rnd.skipped == 50_000 and "no MAVLink records" in (rnd.problem() or "")
    enc1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)
    v1 = b"".join(_STAMP.pack(1_700_000_000_000_000 + i) + bytes(enc1.heartbeat_encode(2, 12, 0, 0, 4, 3)
                                                                  .pack(enc1)) for i in range(5))
    s1 = scan_bytes(v1)
    assert len(s1.records) == 5 and s1.mavlink1 == 5 and s1.records[0][1][0] == 0xFE
    enc = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    other = b"".join(_STAMP.pack(1_700_000_000_000_000 + i) + bytes(enc.ahrs_encode(0, 0, 0, 0, 0, 0, 0).pack(enc))
                     for i in range(4))
    so = scan_bytes(other)
    assert len(so.records) == 4 and so.unknown == 4 and "unknown to the common dialect" in (so.problem() or "")


FLUSH_PERIOD_S = 0.05  # README: "Writers are flushed every 50 ms by a background thread ... (a SIGKILL loses at
# most that)"
FLUSH_WAKE_S = 0.015  # the flusher thread's wake-up after its period: GIL switch interval (5 ms) + OS scheduling on
# a busy 2-core machine (measured: records wait 49.2-50.0 ms at most, quiet or with both cores busy)

# A writer that journals every record it hands to TlogWriter in an unbuffered side file (each write a syscall, so
# the journal survives the kill), then SIGKILLs itself, journaling the kill's wall stamp last.
_KILLED_WRITER = """
import os, signal, struct, sys, time
from companion.link.tlog import TlogWriter
from pymavlink.dialects.v20 import common as mavlink2
path, journal_path, pattern = sys.argv[1:4]
writer = TlogWriter(path)
enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
journal = open(journal_path, "wb", buffering=0)
last = 0
def stamp():
    global last
    last = max(int(time.time() * 1e6), last + 1)
    return last
def record(i):
    us, frame = stamp(), bytes(enc.heartbeat_encode(2, 12, 0, i, 4, 3).pack(enc))
    writer.write(frame, stamp_us=us)
    journal.write(struct.pack(">Q", us) + frame)
if pattern == "busy":  # a record every ~0.5 ms for 0.4 s (8 flush periods), watching what has landed
    end = time.monotonic() + 0.4
    stamps, oldest_unflushed_age, base = [], 0, os.stat(path).st_size
    while time.monotonic() < end:
        record(len(stamps))
        stamps.append(last)
        landed = (os.stat(path).st_size - base) // (8 + 21)  # 21-byte HEARTBEAT frames: this many reached the OS
        if landed < len(stamps):
            oldest_unflushed_age = max(oldest_unflushed_age, int(time.time() * 1e6) - stamps[landed])
        time.sleep(0.0005)
    print(oldest_unflushed_age, flush=True)
else:  # one record, then idle for `pattern` seconds: only the background flusher can save it
    record(0)
    time.sleep(float(pattern))
journal.write(struct.pack(">Q", stamp()))
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.parametrize("pattern", ["busy", str(FLUSH_PERIOD_S + FLUSH_WAKE_S)])
def test_sigkill_of_a_writer_loses_at_most_the_flush_period(tmp_path: Path, pattern: str) -> None:
    """By the records' own stamps: every record written more than one flush period before the kill is on disk,
    what is on disk is a whole-record prefix of what was written, and (busy) no record ever waited longer."""
    log, journal = tmp_path / "w.tlog", tmp_path / "w.journal"
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(log), str(journal), pattern], cwd=REPO,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    if pattern == "busy":  # the flush interval itself, by the stamps of what landed: watched for 8 periods
        age_s = int(proc.stdout) / 1e6
        assert age_s <= FLUSH_PERIOD_S + FLUSH_WAKE_S, f"a record waited {age_s * 1e3:.1f} ms for its flush"
    raw = journal.read_bytes()
    kill_us = _STAMP.unpack(raw[-8:])[0]
    written = scan_bytes(raw[:-8]).records
    on_disk = scan_bytes(log.read_bytes())
    assert on_disk.skipped == 0 and on_disk.records == written[: len(on_disk.records)]
    must_survive = [r for r in written if r[0] <= kill_us - (FLUSH_PERIOD_S + FLUSH_WAKE_S) * 1e6]
    assert must_survive, "the pattern wrote nothing old enough to test"
    lost = written[len(on_disk.records):]
    assert len(on_disk.records) >= len(must_survive), (
        f"lost a record written {(kill_us - lost[0][0]) / 1e3:.1f} ms before the kill")


def test_writer_close_flushes_and_ignores_later_writes(tmp_path: Path) -> None:
    """close() puts every record on disk; writes after it are dropped without an exception (shutdown races)."""
    w = TlogWriter(tmp_path / "c.tlog")
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = bytes(enc.heartbeat_encode(2, 12, 0, 0, 4, 3).pack(enc))
    w.write(frame, stamp_us=1_700_000_000_000_000)
    w.close()
    w.write(frame)  # after close: ignored, no exception
    w.close()  # twice: fine
    assert scan_tlog(tmp_path / "c.tlog").records == [(1_700_000_000_000_000, frame)]


def test_sigkill_of_a_companion_loses_at_most_the_flush_period(tmp_path: Path) -> None:
    """Known-written frames: the companion records each telemetry frame before it sends that tick's setpoint,
    so a setpoint the simulator logged at stamp s proves the tick's LOCAL_POSITION_NED was written before s. Every
    such frame older than one flush period at the kill must be in the companion's log."""
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "run", "--quiet", "--out", str(out)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log = out / "companion_v1_vehicle.tlog"
        deadline = time.monotonic() + 30  # gives up; when the kill happens does not matter
        pid = None
        while time.monotonic() < deadline:
            pids = out / "pids.json"
            if pids.exists() and log.exists() and log.stat().st_size > 150_000:
                pid = json.loads(pids.read_text()).get("companion_v1")
                break
            time.sleep(0.01)
        assert pid is not None, "the run did not get going"
        t_kill = time.time()
        os.kill(pid, signal.SIGKILL)
        t_after = time.time()
        proc.communicate(timeout=60)
    finally:
        kill_if_running(proc, timeout_s=10)
    scan = scan_tlog(log)
    assert scan.tail == 0 and scan.skipped == 0  # writes are whole records: no partial record either
    lpn = (1, 1, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    recorded = {time_boot_ms(f) for _, f in scan.records if frame_header(f) == lpn}
    sp = (1, MAV.MAV_COMP_ID_ONBOARD_COMPUTER, MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET)
    old_enough = [(us, time_boot_ms(f)) for us, f in scan_tlog(out / "sitl_v1.tlog").records
                  if frame_header(f) == sp and us <= (t_kill - FLUSH_PERIOD_S - FLUSH_WAKE_S) * 1e6]
    assert old_enough and old_enough[-1][0] > (t_kill - 1.0) * 1e6, "no setpoint shortly before the kill"
    missing = [(us, t) for us, t in old_enough if t not in recorded]
    assert not missing, (f"{len(missing)} ticks lost; the first one's setpoint reached the simulator "
                         f"{t_kill - missing[0][0] / 1e6:.3f} s before the kill")
    assert scan.records[-1][0] <= (t_after + 0.001) * 1e6  # wall stamps; nothing written after the kill


# -------------------------------------------------------------------------------------------- replay
def _recv_all(sock: socket.socket, n: int, timeout_s: float) -> list[tuple[float, bytes]]:
    """Up to n datagrams with their arrival times (bounded)."""
    got: list[tuple[float, bytes]] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        r, _, _ = select.select([sock], [], [], 0.05)
        if r:
            data, _ = sock.recvfrom(65535)
            got.append((time.monotonic(), data))
    return got


def _udp_sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    s.bind(("127.0.0.1", 0))
    return s


def _short_log(run_dir: Path, path: Path, n: int) -> list[tuple[int, bytes]]:
    records = scan_tlog(run_dir / "sitl_v1.tlog").records[:n]
    write_tlog(path, records)
    return records


def _frame(mav: mavlink2.MAVLink, msg: object) -> bytes:
    """One packed frame."""
    return bytes(msg.pack(mav))  # type: ignore[attr-defined]


def test_time_boot_ms_is_read_from_the_raw_frame_as_pymavlink_decodes_it(run_dir: Path) -> None:
    """Every frame of a run's logs: the replay's raw-field reader agrees with pymavlink (None where it has none)."""
    codec = Codec(255, 0)
    n = 0
    for name in ("sitl_v1.tlog", "companion_v2_peers.tlog", "companion_v1_monitor.tlog"):
        for _, f in scan_tlog(run_dir / name).records:
            m = codec.parse(f)[0]
            assert time_boot_ms(f) == getattr(m, "time_boot_ms", None), m
            n += 1
    enc1 = mavlink1.MAVLink(None, srcSystem=1, srcComponent=1)  # MAVLink 1, and a payload with trailing zeros
    assert time_boot_ms(_frame(enc1, enc1.attitude_encode(123456, 0, 0, 0, 0, 0, 0))) == 123456
    enc2 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    assert time_boot_ms(_frame(enc2, enc2.system_time_encode(2**40, 77))) == 77  # after a uint64 field
    assert time_boot_ms(_frame(enc2, enc2.attitude_encode(0, 0, 0, 0, 0, 0, 0))) == 0  # payload cut to 1 byte
    assert n > 10_000


def test_sim_schedule_follows_time_boot_ms_and_carries_unstamped_frames() -> None:
    """The rule, exactly: running max of time_boot_ms; unstamped frames go with the latest stamped one before
    them; a lagging frame holds nothing back; an unconfirmed jump is an outlier; a confirmed one is a gap (forward)
    or a clock restart (backward: the schedule goes on from where it was)."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    peer = mavlink2.MAVLink(None, srcSystem=2, srcComponent=191)

    def lpn(t: int) -> bytes:
        return _frame(enc, enc.local_position_ned_encode(t, 0, 0, 0, 0, 0, 0))

    hb = _frame(enc, enc.heartbeat_encode(2, 12, 0, 0, 4, 3))
    frames_and_ms = [
        (hb, 0), (lpn(5000), 0), (hb, 0), (lpn(5020), 20),
        (_frame(peer, peer.named_value_float_encode(4990, b"rho", 3.0)), 20),  # a lagging peer value
        (lpn(5040), 40),
        (_frame(peer, peer.named_value_float_encode(999_999, b"rho", 3.0)), 40),  # forged far-future stamp
        (lpn(5060), 60),
        (lpn(0), 60), (hb, 60), (lpn(20), 80),  # the vehicle restarted: its clock begins again at 0
        (lpn(3020), 3080), (lpn(3040), 3100),  # 3 s of flight without a record (the link was down)
    ]
    records = [(1_700_000_000_000_000 + 2000 * k, f) for k, (f, _) in enumerate(frames_and_ms)]
    assert sim_schedule(records) == [ms / 1e3 for _, ms in frames_and_ms]
    assert wall_schedule(records) == [2000 * k / 1e6 for k in range(len(records))]
    assert sim_schedule([(1, hb), (2, hb)]) is None


def test_auto_pace_is_sim_exactly_for_lockstep_runs(run_dir: Path, tmp_path: Path) -> None:
    """--pace auto: sim for a lockstep run (mission.toml, else the time ratio), wall for real time or no stamps."""
    records = scan_tlog(run_dir / "sitl_v1.tlog").records
    sim, wall = sim_schedule(records), wall_schedule(records)
    assert sim is not None and wall is not None  # (how fast this run went depends on the machine's load)
    lock = copy_run(run_dir, tmp_path / "lockstep")
    assert choose_pace("auto", records, lock / "sitl_v1.tlog")[:2] == ("sim", sim)
    real = copy_run(run_dir, tmp_path / "realtime")
    toml = (real / "mission.toml").read_text()
    assert 'mode = "lockstep"' in toml
    (real / "mission.toml").write_text(toml.replace('mode = "lockstep"', 'mode = "realtime"'))
    assert choose_pace("auto", records, real / "sitl_v1.tlog")[:2] == ("wall", wall)
    # no mission.toml: simulation time against the stamps. The stamps restamped at 13x, a quiet machine's lockstep
    # pace (> LOCKSTEP_RATIO; a real-time run is ~1x), so the check does not depend on how loaded this one was
    lockstep_like = [(records[0][0] + int(1e6 * t / 13), f) for t, (_, f) in zip(sim, records, strict=True)]
    assert choose_pace("auto", lockstep_like, tmp_path / "alone.tlog")[:2] == ("sim", sim)
    realtime_like = [(records[0][0] + int(1e6 * t), f) for t, (_, f) in zip(sim, records, strict=True)]
    assert choose_pace("auto", realtime_like, tmp_path / "alone.tlog")[0] == "wall"
    assert choose_pace("wall", records, lock / "sitl_v1.tlog")[:2] == ("wall", wall)
    assert choose_pace("sim", records, real / "sitl_v1.tlog")[:2] == ("sim", sim)
    enc = apm.MAVLink(None, srcSystem=1, srcComponent=1)  # no time_boot_ms anywhere: wall, or an error for sim
    ahrs = [(1_700_000_000_000_000 + i, _frame(enc, enc.ahrs_encode(0, 0, 0, 0, 0, 0, 0))) for i in range(3)]
    assert choose_pace("auto", ahrs, lock / "sitl_v1.tlog")[0] == "wall"
    with pytest.raises(InputError, match="time_boot_ms"):
        choose_pace("sim", ahrs, lock / "sitl_v1.tlog")


REPLAY_LATE_S = 0.25  # per frame: how late a datagram may be read, sender's + receiver's scheduling on a busy
# 2-core machine (wall clock, unavoidable for a pace; measured quiet: 4-10 ms). Not cumulative: a late frame is sent
# at once and the next is due on the schedule, so the bound holds for a log of any length. Replay never sends
# early (its clock starts after it heard us): no lower slack.


def _replay_udpin(tlog: Path, *args: str, n: int, give_up_s: float) -> tuple[float, list[tuple[float, bytes]], str]:
    """Run `replay TLOG --to udpin://...` and talk to it first; returns (monotonic time just before we talked,
    the datagrams with their arrival times, stdout). The replay's clock starts after it heard us."""
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(tlog), "--to", "udpin://127.0.0.1:0",
                             "--wait", "10", *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # "replay: N frames, listening on udp 127.0.0.1:PORT, speed xS, P pace: why"
        port = int(line.split("listening on udp 127.0.0.1:")[1].split(",")[0])
        with _udp_sink() as gcs:
            hb = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            t_hello = time.monotonic()
            gcs.sendto(_frame(hb, hb.heartbeat_encode(6, 8, 0, 0, 4, 3)), ("127.0.0.1", port))
            got = _recv_all(gcs, n, timeout_s=give_up_s)
        out, err = proc.communicate(timeout=10)
    finally:
        kill_if_running(proc)
    assert proc.returncode == 0, line + err
    return t_hello, got, line + out


def _check_pace(t_hello: float, got: list[tuple[float, bytes]], due_s: list[float], out: str) -> None:
    """Each frame arrives no earlier than its due time (strict) and at most REPLAY_LATE_S after it."""
    early = [(k, t - t_hello - d) for k, ((t, _), d) in enumerate(zip(got, due_s, strict=True))
             if t - t_hello < d - 1e-6]
    assert not early, f"{len(early)} frames sent before their time, first: {early[0]}"
    late = max(t - t_hello - d for (t, _), d in zip(got, due_s, strict=True))
    assert late <= REPLAY_LATE_S, f"a frame arrived {late:.3f} s after its time"
    reported = float(out.split("at most ")[1].split(" ms late")[0]) / 1e3  # the sender's own view
    assert reported <= REPLAY_LATE_S


def test_replay_of_a_lockstep_run_goes_at_simulation_pace(run_dir: Path) -> None:
    """The receiver's sim-time stamps against its wall clock: the flight plays in (its sim duration) / speed,
    not in the lockstep run's wall time / speed (the bug was 27 s of flight replayed in 2.3 s at --speed 1)."""
    records = scan_tlog(run_dir / "sitl_v1.tlog").records
    speed = 10.0
    sim_span = sim_schedule(records)[-1]  # type: ignore[index]
    wall_span = wall_schedule(records)[-1]
    assert sim_span / speed > wall_span / speed + REPLAY_LATE_S  # the bound tells the two paces apart
    t_hello, got, out = _replay_udpin(run_dir / "sitl_v1.tlog", "--speed", str(speed), n=len(records),
                                      give_up_s=sim_span / speed + 10)
    assert "sim pace: lockstep run (mission.toml)" in out
    assert [d for _, d in got] == [f for _, f in records]
    # the receiver's own reading of simulation time: the running max of the time_boot_ms it received
    first = next(t for _, d in got if (t := time_boot_ms(d)) is not None)
    sim_now, due = first, []
    for _, d in got:
        t = time_boot_ms(d)
        sim_now = max(sim_now, t if t is not None else sim_now)
        due.append((sim_now - first) / 1e3 / speed)
    assert due[-1] == pytest.approx(sim_span / speed, abs=1e-9)
    _check_pace(t_hello, got, due, out)
    played = got[-1][0] - t_hello
    assert sim_span / speed <= played <= sim_span / speed + REPLAY_LATE_S, played
    assert f"({sim_span:.2f} s of simulation time)" in out


def test_replay_wall_pace_follows_the_tlog_stamps(run_dir: Path) -> None:
    """--pace wall: each frame at its recorded tlog stamp / speed, never early."""
    records = scan_tlog(run_dir / "sitl_v1.tlog").records
    speed = 2.0  # ~8.5k frames/s (a lockstep log holds ~4.2k per recorded second): well below what one replay
    # process sends (~20k/s; at x5 the sender itself falls ~100 ms behind, a throughput limit, not a pace error)
    due = [t / speed for t in wall_schedule(records)]
    t_hello, got, out = _replay_udpin(run_dir / "sitl_v1.tlog", "--speed", str(speed), "--pace", "wall",
                                      n=len(records), give_up_s=due[-1] + 10)
    assert "wall pace: --pace wall" in out and "s of recorded wall time" in out
    assert [d for _, d in got] == [f for _, f in records]
    _check_pace(t_hello, got, due, out)


def test_replay_udpout_sends_every_frame_in_order(run_dir: Path) -> None:
    """udpout: every frame, in order, one per datagram; the default pace of a lockstep run dir is sim."""
    records = scan_tlog(run_dir / "sitl_v1.tlog").records
    with _udp_sink() as sink:
        port = sink.getsockname()[1]
        proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(run_dir / "sitl_v1.tlog"),
                                 "--to", f"udpout://127.0.0.1:{port}", "--speed", "100"],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            got = _recv_all(sink, len(records), timeout_s=30)
            out, err = proc.communicate(timeout=10)
        finally:
            kill_if_running(proc)
    assert proc.returncode == 0, err
    assert [d for _, d in got] == [f for _, f in records]
    assert f"replayed {len(records)} of {len(records)} frames" in out
    assert f"sending to udp 127.0.0.1:{port}, speed x100, sim pace" in err


def test_replay_udpin_answers_whoever_talks(run_dir: Path, tmp_path: Path) -> None:
    """udpin: waits for a ground station to talk, then streams everything to it."""
    records = _short_log(run_dir, tmp_path / "short.tlog", 300)
    _, got, _ = _replay_udpin(tmp_path / "short.tlog", "--speed", "10", n=len(records), give_up_s=10)
    assert [d for _, d in got] == [f for _, f in records]


def test_replay_stops_on_ctrl_c(run_dir: Path, tmp_path: Path) -> None:
    """SIGINT stops between frames: exit 130, and the count it prints is exactly what reached the receiver."""
    _short_log(run_dir, tmp_path / "short.tlog", 2000)
    with _udp_sink() as sink:
        proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(tmp_path / "short.tlog"),
                                 "--to", f"udpout://127.0.0.1:{sink.getsockname()[1]}", "--speed", "0.01",
                                 "--pace", "wall"],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            got = _recv_all(sink, 1, timeout_s=10)
            assert got, "nothing replayed"
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=5)  # gives up: at x0.01 the log would take minutes
        finally:
            kill_if_running(proc)
        got += _recv_all(sink, 2000, timeout_s=0.2)  # the process is gone: only what it already sent
    assert proc.returncode == 130 and "Traceback" not in err
    sent = int(out.split("interrupted after ")[1].split(" of 2000 frames")[0])
    assert sent == len(got) < 2000


def test_mavproxy_sees_the_replayed_vehicle_and_its_mode_changes(run_dir: Path, tmp_path: Path) -> None:
    out_path = tmp_path / "mavproxy.out"
    for _attempt in range(3):  # MAVProxy binds the port itself: one that was free a moment ago may be taken
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        with open(out_path, "wb") as out_f:
            mp = subprocess.Popen([sys.executable, str(BIN / "mavproxy.py"), "--master", f"udpin:127.0.0.1:{port}",
                                   "--non-interactive", "--state-basedir", str(tmp_path / "mp")],
                                  cwd=tmp_path, stdin=subprocess.PIPE, stdout=out_f, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 30
        while b"Waiting for heartbeat" not in out_path.read_bytes() and mp.poll() is None:
            assert time.monotonic() < deadline, out_path.read_text(errors="replace")
            time.sleep(0.05)
        if mp.poll() is None:
            break
    try:
        assert mp.poll() is None, out_path.read_text(errors="replace")
        # recorded wall pace: MAVProxy announces a mode change at most once per 2 s of its wall clock
        # (mavproxy_link.py), so the vehicle's first armed OFFBOARD HEARTBEAT must reach it > 2 s after its
        # first HEARTBEAT. In a lockstep flight (~40x real time) they are a few tens of ms of wall time apart and
        # the 1 Hz heartbeat (wall clock) may not come again before the end: the replay is slowed so that this
        # gap takes 3 s, and stopped 1.5 s later (what follows is not needed). Only what the vehicle sent (the
        # companion's heartbeats in the same log would hide ARMED)
        codec = Codec(255, 0)
        beats = [(us, m) for us, f in scan_tlog(run_dir / "sitl_v1.tlog").records
                 for m in codec.parse(f) if m.get_type() == "HEARTBEAT"]
        armed_us = next(us for us, m in beats if m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
        speed = max((armed_us - beats[0][0]) * 1e-6 / 3.0, 1e-3)
        rp = cli("replay", str(run_dir / "sitl_v1.tlog"), "--to", f"udpout://127.0.0.1:{port}", "--speed",
                 f"{speed:.6f}", "--pace", "wall", "--from", "1:1", "--max-duration", "4.5", timeout=90)
        assert rp.returncode == 0, rp.stderr
        deadline = time.monotonic() + 10
        while b"Mode OFFBOARD" not in out_path.read_bytes() and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        if mp.poll() is None:
            assert mp.stdin is not None
            mp.stdin.close()  # EOF: MAVProxy quits
            try:
                mp.wait(timeout=5)
            except subprocess.TimeoutExpired:
                mp.kill()
                mp.wait(timeout=5)
    text = out_path.read_text(errors="replace")
    assert "Detected vehicle 1:1" in text, text
    assert "ARMED" in text and "Mode OFFBOARD" in text, text


# --------------------------------------------------------------------------- third-party log readers
def test_mavlogdump_and_mavutil_read_a_paper_scenario_tlog(run_dir: Path) -> None:
    path = run_dir / "sitl_v1.tlog"
    n_lpn = sum(frame_header(f)[2] == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED for _, f in scan_tlog(path).records)
    dump = subprocess.run([sys.executable, str(BIN / "mavlogdump.py"), "--types",
                           "LOCAL_POSITION_NED,HEARTBEAT,SET_ATTITUDE_TARGET", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    lines = dump.stdout.splitlines()
    assert sum("LOCAL_POSITION_NED {" in ln for ln in lines) == n_lpn > 1000
    assert any("HEARTBEAT {" in ln for ln in lines) and any("SET_ATTITUDE_TARGET {" in ln for ln in lines)
    assert any("time_boot_ms : 28000" in ln for ln in lines)  # simulation time is in the messages
    code = (
        "import sys, collections\n"
        "from pymavlink import mavutil\n"
        "c = mavutil.mavlink_connection(sys.argv[1])\n"
        "n = collections.Counter(); first = None\n"
        "while (m := c.recv_match()) is not None:\n"
        "    n[m.get_type()] += 1; first = first or m._timestamp\n"
        "print(n['LOCAL_POSITION_NED'], n['ATTITUDE'], n['BAD_DATA'], first)\n"
    )
    res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    lpn, att, bad, first = res.stdout.split()
    n_att = sum(frame_header(f)[2] == MAV.MAVLINK_MSG_ID_ATTITUDE for _, f in scan_tlog(path).records)
    assert int(lpn) == n_lpn and int(att) == n_att and int(bad) == 0
    # wall-clock stamps in seconds: equal up to the float's resolution at 1.8e9 s (0.24 us), printed to 1 us
    assert abs(float(first) - scan_tlog(path).records[0][0] / 1e6) <= 2e-6


# ------------------------------------------------------------------------------------ corrupted logs
@pytest.mark.parametrize("kind", ["empty", "random", "other-dialect"])
def test_bad_logs_give_one_error_line(run_dir: Path, tmp_path: Path, kind: str) -> None:
    d = copy_run(run_dir, tmp_path / "run")
    for name in ("sitl_v1.tlog", "sitl_v2.tlog", "companion_v1_vehicle.tlog", "companion_v2_vehicle.tlog"):
        if kind == "empty":
            data = b""
        elif kind == "random":
            data = random.Random(name).randbytes(20_000)
        else:
            enc = apm.MAVLink(None, srcSystem=1, srcComponent=1)
            data = b"".join(_STAMP.pack(1_700_000_000_000_000 + i * 20_000)
                            + bytes(enc.ahrs_encode(0, 0, 0, 0, 0, 0, 0).pack(enc)) for i in range(50))
        (d / name).write_bytes(data)
    for args in (["report", str(d)], ["verify", str(d)], ["replay", str(d / "sitl_v1.tlog"), "--to",
                                                           "udpout://127.0.0.1:9", "--max-duration", "1"]):
        proc = cli(*args)
        if kind == "other-dialect" and args[0] == "replay":
            assert proc.returncode == 0  # frames of another dialect are still frames: re-streamed as recorded
            no_traceback(proc)
            continue
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        line = error_line(proc)
        expect = {"empty": "empty log", "random": "no MAVLink records",
                  "other-dialect": "unknown to the common dialect" if args[0] == "report" else "SET_ATTITUDE"}
        assert expect[kind] in line or expect[kind] in proc.stdout + proc.stderr, (args, line)


def test_report_on_a_truncated_log_is_partial_with_a_count(run_dir: Path, tmp_path: Path) -> None:
    """A cut sitl log: metrics from what was recorded, and the unreadable bytes counted exactly."""
    d = copy_run(run_dir, tmp_path / "run")
    _cut_inside_record(d / "sitl_v1.tlog", 0.3)  # well before UAV 1 arrives
    proc = cli("report", str(d), "--no-plots")
    no_traceback(proc)
    assert proc.returncode == 1  # UAV 1 never arrives in what was recorded
    m = json.loads((d / "metrics.json").read_text())
    assert json.loads((run_dir / "metrics.json").read_text())["skipped_bytes"] == 0  # the run's logs were clean
    # skipped = exactly the cut record: its 8-byte stamp and the CUT_INTO_FRAME bytes of its frame
    assert m["skipped_bytes"] == 8 + CUT_INTO_FRAME and m["arrival_s"]["0.1"]["1"] is None
    assert m["arrival_s"]["0.1"]["2"] == json.loads((run_dir / "metrics.json").read_text())["arrival_s"]["0.1"]["2"]
    assert "cut mid-record" in proc.stderr and any("cut mid-record" in f for f in m["failures"])


def test_report_on_a_mavlink1_copy_gives_the_same_arrivals(run_dir: Path, tmp_path: Path) -> None:
    """A log re-encoded as MAVLink 1 (same fields) is read; the warning says so."""
    d = copy_run(run_dir, tmp_path / "run")
    codec = Codec(255, 0)
    for vid in (1, 2):
        enc = mavlink1.MAVLink(None, srcSystem=vid, srcComponent=1)
        out = []
        for us, frame in scan_tlog(d / f"sitl_v{vid}.tlog").records:
            for m in codec.parse(frame):
                if m.get_msgId() == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED and m.get_srcSystem() == vid:
                    f1 = enc.local_position_ned_encode(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz).pack(enc)
                    out.append((us, bytes(f1)))
        write_tlog(d / f"sitl_v{vid}.tlog", out)
    proc = cli("report", str(d), "--no-plots")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "MAVLink 1 records" in proc.stderr
    m = json.loads((d / "metrics.json").read_text())
    assert m["arrival_s"] == json.loads((run_dir / "metrics.json").read_text())["arrival_s"]


def test_bad_arguments_give_one_error_line(tmp_path: Path) -> None:
    assert "no such file" in error_line(cli("report", str(tmp_path / "nope")))
    assert "not a run directory" in error_line(cli("verify", str(tmp_path / "nope")))
    (tmp_path / "a.tlog").write_bytes(b"")
    assert "--to" in error_line(cli("replay", str(tmp_path / "a.tlog"), "--to", "tcp://x"))
    assert cli("replay", str(tmp_path / "a.tlog"), "--to", "udpout://127.0.0.1:9", "--speed", "0").returncode == 2
