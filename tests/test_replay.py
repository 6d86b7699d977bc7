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
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mavlink2

from companion.link.codec import MAV, Codec
from companion.link.tlog import TlogWriter, read_tlog, scan_bytes, scan_tlog
from mission.replay import frame_header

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


def write_tlog(path: Path, records: list[tuple[int, bytes]]) -> None:
    """Write records as a tlog without the writer (exact stamps)."""
    path.write_bytes(b"".join(_STAMP.pack(s) + f for s, f in records))


def _cut_inside_record(path: Path, fraction: float) -> None:
    """Truncate a tlog 5 bytes into the frame of the record at `fraction` of the log (a killed writer)."""
    records = scan_tlog(path).records
    k = int(len(records) * fraction)
    offset = sum(8 + len(f) for _, f in records[:k])
    path.write_bytes(path.read_bytes()[: offset + 8 + 5])


def fields_except(metrics: dict, *skip: str) -> dict:
    return {k: v for k, v in metrics.items() if k not in skip}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """One fresh lockstep paper-scenario run (protocol on), recorded by `rendezvous run`."""
    out = tmp_path_factory.mktemp("logrun")
    proc = cli("run", "--quiet", "--out", str(out), timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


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


# -------------------------------------------------------------------------------------------- verify
def test_verify_passes_on_a_fresh_lockstep_run(run_dir: Path) -> None:
    proc = cli("verify", str(run_dir))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "exact (lockstep)" in proc.stdout and "verify: OK" in proc.stdout
    for vid in (1, 2):
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith(f"v{vid}:"))
        assert "bitwise equal" in line and int(line.split()[1]) > 1000, line


def _alter_peer_distance(path: Path, sender: int, stamp_ms: int, delta_m: float) -> None:
    """Rewrite one received distance (valid CRC, same sequence number) in a peer tlog."""
    records, skipped = read_tlog(path)
    assert skipped == 0
    codec = Codec(255, 0)
    for k, (us, frame) in enumerate(records):
        msgs = codec.parse(frame)
        if not msgs:
            continue
        m = msgs[0]
        if (m.get_msgId() == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT and m.get_srcSystem() == sender
                and m.time_boot_ms == stamp_ms):
            enc = mavlink2.MAVLink(None, srcSystem=sender, srcComponent=m.get_srcComponent())
            enc.seq = m.get_seq()
            new = bytes(enc.named_value_float_encode(stamp_ms, b"rho", m.value + delta_m).pack(enc))
            records[k] = (us, new)
            write_tlog(path, records)
            return
    raise AssertionError(f"no distance of {sender} at {stamp_ms} ms in {path}")


def test_verify_names_the_time_of_an_altered_peer_distance(run_dir: Path, tmp_path: Path) -> None:
    d = copy_run(run_dir, tmp_path / "run")
    _alter_peer_distance(d / "companion_v1_peers.tlog", sender=2, stamp_ms=12000, delta_m=0.5)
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
    d = copy_run(run_dir, tmp_path / "run")
    log = d / "companion_v1_vehicle.tlog"
    _cut_inside_record(log, 0.5)
    proc = cli("verify", str(d), "--vehicle", "1")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "cut mid-record" in proc.stderr
    n = int(next(ln for ln in proc.stdout.splitlines() if ln.startswith("v1:")).split()[1])
    assert 300 < n < 1200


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
    # cut inside the stamp
    assert scan_bytes(data[: offset + 3]).records == full.records[:1000]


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


def test_writer_flushes_an_idle_log_within_100_ms(tmp_path: Path) -> None:
    w = TlogWriter(tmp_path / "idle.tlog")
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = bytes(enc.heartbeat_encode(2, 12, 0, 0, 4, 3).pack(enc))
    w.write(frame)  # right after opening: the write path itself does not flush yet
    deadline = time.monotonic() + 0.15
    size = 0
    while time.monotonic() < deadline and size == 0:
        time.sleep(0.01)
        size = (tmp_path / "idle.tlog").stat().st_size
    assert size == 8 + len(frame), "an idle writer kept its record buffered for more than 150 ms"
    w.close()
    w.write(frame)  # after close: ignored, no exception
    assert scan_tlog(tmp_path / "idle.tlog").records[0][1] == frame


def test_sigkill_of_a_companion_loses_at_most_100_ms(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "run", "--quiet", "--out", str(out)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        log = out / "companion_v1_vehicle.tlog"
        deadline = time.monotonic() + 30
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
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    scan = scan_tlog(log)
    last_s = scan.records[-1][0] / 1e6
    assert t_kill - 0.1 <= last_s <= t_kill + 0.01, f"last record {t_kill - last_s:.3f} s before the kill"
    # and the killed log is still readable: no partial record (writes are whole records)
    assert scan.tail == 0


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


def test_replay_udpout_sends_every_frame_in_order_at_the_recorded_pace(run_dir: Path) -> None:
    records = scan_tlog(run_dir / "sitl_v1.tlog").records
    speed = 5.0
    span = (records[-1][0] - records[0][0]) / 1e6 / speed
    with _udp_sink() as sink:
        proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(run_dir / "sitl_v1.tlog"),
                                 "--to", f"udpout://127.0.0.1:{sink.getsockname()[1]}", "--speed", str(speed)],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            got = _recv_all(sink, len(records), timeout_s=span + 10)
            out, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=5)
    assert proc.returncode == 0, err
    assert [d for _, d in got] == [f for _, f in records]
    t0, s0 = got[0][0], records[0][0]
    lag = [(t - t0) - (s - s0) / 1e6 / speed for (t, _), (s, _) in zip(got, records)]
    assert min(lag) > -0.005 and max(lag) < 0.1, (min(lag), max(lag))
    assert abs((got[-1][0] - t0) - span) < 0.1
    assert f"replayed {len(records)} of {len(records)} frames" in out


def test_replay_udpin_answers_whoever_talks(run_dir: Path, tmp_path: Path) -> None:
    records = _short_log(run_dir, tmp_path / "short.tlog", 300)
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(tmp_path / "short.tlog"),
                             "--to", "udpin://127.0.0.1:0", "--speed", "10", "--wait", "10"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # "replay: N frames, listening on udp 127.0.0.1:PORT, speed x10"
        port = int(line.split("listening on udp 127.0.0.1:")[1].split(",")[0])
        with _udp_sink() as gcs:
            hb = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            gcs.sendto(bytes(hb.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(hb)), ("127.0.0.1", port))
            got = _recv_all(gcs, len(records), timeout_s=10)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 0
    assert [d for _, d in got] == [f for _, f in records]


def test_replay_stops_on_ctrl_c(run_dir: Path, tmp_path: Path) -> None:
    _short_log(run_dir, tmp_path / "short.tlog", 2000)
    with _udp_sink() as sink:
        proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "replay", str(tmp_path / "short.tlog"),
                                 "--to", f"udpout://127.0.0.1:{sink.getsockname()[1]}", "--speed", "0.01"],
                                cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert _recv_all(sink, 1, timeout_s=10), "nothing replayed"
            t = time.monotonic()
            proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=5)
            assert time.monotonic() - t < 1.0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=5)
    assert proc.returncode == 130 and "interrupted after" in out and "Traceback" not in err


def test_mavproxy_sees_the_replayed_vehicle_and_its_mode_changes(run_dir: Path, tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out_path = tmp_path / "mavproxy.out"
    with open(out_path, "wb") as out_f:
        mp = subprocess.Popen([sys.executable, str(BIN / "mavproxy.py"), "--master", f"udpin:127.0.0.1:{port}",
                               "--non-interactive", "--state-basedir", str(tmp_path / "mp")],
                              cwd=tmp_path, stdin=subprocess.PIPE, stdout=out_f, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while b"Waiting for heartbeat" not in out_path.read_bytes():
            assert mp.poll() is None and time.monotonic() < deadline, out_path.read_text(errors="replace")
            time.sleep(0.05)
        # recorded pace: MAVProxy announces a mode change at most once per 2 s of its wall clock; only what the
        # vehicle sent (the companion's heartbeats in the same log would hide ARMED from MAVProxy)
        rp = cli("replay", str(run_dir / "sitl_v1.tlog"), "--to", f"udpout://127.0.0.1:{port}", "--speed", "0.5",
                 "--from", "1:1", timeout=30)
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
    assert int(lpn) == n_lpn and int(att) >= n_lpn - 1 and int(bad) == 0
    assert abs(float(first) - scan_tlog(path).records[0][0] / 1e6) < 1e-3  # wall-clock stamps, seconds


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
    d = copy_run(run_dir, tmp_path / "run")
    _cut_inside_record(d / "sitl_v1.tlog", 0.3)  # well before UAV 1 arrives
    proc = cli("report", str(d), "--no-plots")
    no_traceback(proc)
    assert proc.returncode == 1  # UAV 1 never arrives in what was recorded
    m = json.loads((d / "metrics.json").read_text())
    assert 0 < m["skipped_bytes"] < 100 and m["arrival_s"]["0.1"]["1"] is None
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
