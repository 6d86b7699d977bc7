"""Several companions in one process (`run --companions-per-process K`, `rendezvous companion-host`): the same
run as one process per companion, bitwise; stopped cleanly; a refusal keeps its meaning; `--kill` refused.

No timing assertions: bench/run.py measures what hosting buys.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest
from conftest import N4, TAIL_DEPENDENT, assert_clean_lockstep, free_udp_port, wait_for_frames, wait_json
from harness import interrupt, kill_if_running
from test_perf import _streamed_payloads

from companion.link.codec import MAV, Codec
from companion.link.tlog import read_tlog
from companion.peers import encode_distance

PY = [sys.executable, "-m", "mission.cli"]
UAVS = 4
SETPOINT = MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET


@pytest.fixture(scope="module")
def hosted_runs(flight):
    """The same N = 4 lockstep mission with one process per companion (the session's shared flight) and with K = 3
    (hosts of 3 and 1): each exits 1, the time limit (3 s after the start: no arrival), a fixed outcome in
    lockstep."""
    runs = {}
    for k in (1, 3):
        f = flight(*N4, *(() if k == 1 else ("--companions-per-process", str(k)))).expect(1)
        runs[k] = (f.out, f.metrics())
        assert_clean_lockstep(runs[k][1])  # a starved run is a different run: say so instead of diffing it
    return runs


def test_hosted_run_gives_the_same_metrics(hosted_runs):
    (_, m1), (_, m3) = hosted_runs[1], hosted_runs[3]
    m1, m3 = dict(m1), dict(m3)
    assert m1["sim_time_s"] >= 2.5
    for m in (m1, m3):
        for key in TAIL_DEPENDENT:
            m.pop(key, None)
    assert m1 == m3, {k: (m1.get(k), m3.get(k)) for k in m1.keys() | m3.keys() if m1.get(k) != m3.get(k)}


def _in_order(payloads: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
    """Received and sent frames each in order (how the two interleave in one log is a race)."""
    return [x for x in payloads if x[0] != SETPOINT] + [x for x in payloads if x[0] == SETPOINT]


@pytest.mark.parametrize("log", ["sitl_v{}.tlog", "companion_v{}_vehicle.tlog"])
def test_hosted_run_streams_and_logs_the_same_payloads(hosted_runs, log):
    (a, _), (b, _) = hosted_runs[1], hosted_runs[3]
    for vid in range(1, UAVS + 1):
        pa = _in_order(_streamed_payloads(a / log.format(vid)))
        pb = _in_order(_streamed_payloads(b / log.format(vid)))
        assert sum(1 for k, _ in pa if k == SETPOINT) > 100  # the flight's setpoints are in there
        first = next((i for i, (x, y) in enumerate(zip(pa, pb)) if x != y), min(len(pa), len(pb)))
        assert pa == pb, f"{log.format(vid)}: first difference at frame {first} of {len(pa)}/{len(pb)}"


def test_hosted_run_names_each_companion_and_its_host(hosted_runs):
    out, _ = hosted_runs[3]
    pids = json.loads((out / "pids.json").read_text())
    assert set(pids) == {"sitl", "companion_host1", "companion_host2", *(f"companion_v{i}" for i in range(1, 5))}
    assert pids["companion_v1"] == pids["companion_v2"] == pids["companion_v3"] == pids["companion_host1"]
    assert pids["companion_v4"] == pids["companion_host2"] != pids["companion_host1"]
    log = (out / "companion_host1.log").read_text()
    assert all(f"companion v{i}: phase" in log for i in (1, 2, 3))  # each hosted app's summary line


def test_kill_of_a_hosted_companion_is_refused(tmp_path):
    proc = subprocess.run(PY + ["run", "--quiet", "--out", str(tmp_path / "o"), "--companions-per-process", "2",
                                "--kill", "companion_v2@8"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --kill 'companion_v2@8': with --companions-per-process 2 companion_v2 shares its process with "
        "other companions; kill it with --companions-per-process 1"]
    assert not (tmp_path / "o").exists()  # nothing started


def test_ctrl_c_of_a_hosted_run_leaves_every_companion_log_complete(tmp_path):
    """SIGINT mid-flight: the launcher SIGTERMs the hosts (then the simulator); every hosted companion's tlogs
    are closed uncut, and every setpoint the simulator received is in its companion's log (logged as sent)."""
    out = tmp_path / "int"
    p = subprocess.Popen(PY + ["run", "--quiet", "--uavs", "3", "--companions-per-process", "2", "--clock",
                               "realtime", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    try:
        wait_for_frames(p, out / "sitl_v3.tlog", 1500)  # mid-flight: setpoints streaming
        text = interrupt(p)
    finally:
        kill_if_running(p, timeout_s=10)
    assert p.returncode == 130, text
    pids = json.loads((out / "pids.json").read_text())
    for name, pid in pids.items():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # gone
            pytest.fail(f"{name} (pid {pid}) survived")
    for vid in (1, 2, 3):
        received = {f[10:] for _, f in read_tlog(out / f"sitl_v{vid}.tlog")[0] if _msgid(f) == SETPOINT}
        for kind in ("vehicle", "peers", "monitor"):
            records, skipped = read_tlog(out / f"companion_v{vid}_{kind}.tlog")
            assert records and skipped == 0, (vid, kind)
        sent = {f[10:] for _, f in read_tlog(out / f"companion_v{vid}_vehicle.tlog")[0] if _msgid(f) == SETPOINT}
        assert len(received) > 100 and received <= sent, (vid, len(received - sent))


def _msgid(frame: bytes) -> int:
    return frame[7] | frame[8] << 8 | frame[9] << 16


MISSION = ('[mission]\nstart_s = 1.0\n[clock]\nmode = "lockstep"\n'
           '[[vehicles]]\nid = 1\nstart_m = [3.0, 0.0, 1.0]\naltitude_m = 1.0\n'
           '[[vehicles]]\nid = 2\nstart_m = [0.0, 3.0, 1.0]\naltitude_m = 1.5\n')


def test_a_hosted_refusal_is_its_line_the_others_fly_on_and_the_host_exits_2(tmp_path):
    """Two systems with peer id 2 at companion 1 before the flight: companion 1's one-line error at once,
    companion 2 is still served (its ports answer, its logs close uncut at SIGTERM), and the host exits 2."""
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    members = []
    for vid in (1, 2):
        members += ["--companion", f"--mission {mission} --id {vid} --vehicle udpout://127.0.0.1:{free_udp_port()} "
                                   f"--listen 127.0.0.1:0 --ports-file {tmp_path / f'c{vid}.json'} --quiet "
                                   f"--log-dir {tmp_path}"]
    err_path = tmp_path / "err.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(PY + ["companion-host", *members], stdout=subprocess.DEVNULL, stderr=err)
    genuine, forged = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        ports1, _ = wait_json(tmp_path / "c1.json", proc), wait_json(tmp_path / "c2.json", proc)
        for s in (genuine, forged):
            s.bind(("127.0.0.1", 0))
        codec = Codec(2, 191)
        want = (f"error: peer link of companion 1: two systems with system id 2: 127.0.0.1:"
                f"{genuine.getsockname()[1]} and 127.0.0.1:{forged.getsockname()[1]}")
        deadline = time.monotonic() + 10.0
        while want not in err_path.read_text().splitlines() and time.monotonic() < deadline:
            for s in (genuine, forged, genuine):
                s.sendto(encode_distance(codec, 0, 5.0), ("127.0.0.1", ports1["peers"]))
            time.sleep(0.05)
        assert want in err_path.read_text().splitlines()
        assert proc.poll() is None  # companion 2 still flies in it
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 2
    finally:
        genuine.close()
        forged.close()
        kill_if_running(proc)
    lines = err_path.read_text().splitlines()
    assert lines.count(want) == 1 and any(ln.startswith("companion v2: phase") for ln in lines)
    assert not any(ln.startswith("companion v1: phase") for ln in lines)  # refused: no summary, as alone
    records, skipped = read_tlog(tmp_path / "companion_v2_peers.tlog")
    assert records and skipped == 0  # its heartbeats on the peer link, closed uncut


def test_a_bad_hosted_companion_line_is_one_error_and_nothing_flies(tmp_path):
    proc = subprocess.run(PY + ["companion-host", "--companion", "--id 1 --vehicle udpout://127.0.0.1:9",
                                "--companion", "--vehicle udpout://127.0.0.1:9"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --companion '--vehicle udpout://127.0.0.1:9': the following arguments are required: --id"]
    bad = subprocess.run(PY + ["run", "--companions-per-process", "0", "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip() == "error: --companions-per-process: must be >= 1, got 0"


def test_a_dead_host_is_reported_with_the_companions_it_ran(tmp_path):
    """SIGKILL of the host of companion 3 (K = 2, N = 3: hosts of v1+v2 and of v3) mid-flight: the failure names
    the host and its companion; the others fly on to the time limit (exit 1)."""
    out = tmp_path / "dead"
    p = subprocess.Popen(PY + ["run", "--quiet", "--uavs", "3", "--companions-per-process", "2", "--time-limit", "5",
                               "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60.0
        pids: dict = {}
        while time.monotonic() < deadline and p.poll() is None and "companion_host2" not in pids:
            try:
                pids = json.loads((out / "pids.json").read_text())
            except (OSError, ValueError):
                pass
            time.sleep(0.1)
        wait_for_frames(p, out / "sitl_v3.tlog", 600, max(0.0, deadline - time.monotonic()), 0.1)  # flying
        os.kill(pids["companion_host2"], signal.SIGKILL)
        text, _ = p.communicate(timeout=120)
    finally:
        kill_if_running(p, timeout_s=10)
    assert p.returncode == 1, text
    m = json.loads((out / "metrics.json").read_text())
    assert "companion_host2 (companion_v3) exited early with code -9" in m["failures"], m["failures"]
