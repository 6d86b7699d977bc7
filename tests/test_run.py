"""End to end: `rendezvous run` (simulator + one companion process per UAV over UDP) against the mathematics."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.link.codec import MAV, Codec
from companion.link.tlog import read_tlog
from mission import metrics as mx

sys.path.insert(0, str(Path(__file__).parent))
import reference as ref  # noqa: E402

PAPER_STARTS = [(4.0, -20.0, 0.1), (8.0, 20.0, 3.0)]
PAPER_ALTS = [1.0, 1.5]
RADII = (1.0, 0.5, 0.1)


def run_cli(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mission.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    """The paper scenario in lockstep, with and without the protocol (one `--compare` run)."""
    out = tmp_path_factory.mktemp("paper")
    proc = run_cli("run", "--compare", "--law", "paper", "--quiet", "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc.stdout


@pytest.fixture(scope="module")
def reference_runs():
    """The independent scipy reference of the same closed loop, with and without the protocol."""
    res = {}
    for protocol in (True, False):
        ts, rho, z = ref.simulate(PAPER_STARTS, PAPER_ALTS, protocol=protocol, t_end=29.5)
        res[protocol] = (ts, rho, z)
    return res


def _metrics(d: Path) -> dict:
    return json.loads((d / "metrics.json").read_text())


def test_paper_scenario_with_protocol_arrives_together(paper_runs):
    out, stdout = paper_runs
    m = _metrics(out / "protocol")
    assert m["protocol"] is True and m["clock"] == "lockstep" and m["uavs"] == [1, 2]
    assert all(m["arrival_s"]["0.1"][k] is not None for k in ("1", "2"))
    assert m["spread_s"]["0.1"] <= 0.020
    # altitudes settle at the assigned 1.0 m and 1.5 m (altitude loop poles 2, 3 rad/s: settled after 25 s)
    assert m["final_altitude_m"]["1"] == pytest.approx(1.0, abs=0.005)
    assert m["final_altitude_m"]["2"] == pytest.approx(1.5, abs=0.005)
    assert "spread at 0.1 m: protocol" in stdout and "UAV" in stdout
    for name in ("trajectories.png", "distance.png", "sitl_v1.tlog", "companion_v2_peers.tlog"):
        assert (out / "protocol" / name).stat().st_size > 1000


def test_paper_scenario_without_protocol_spreads(paper_runs):
    out, _ = paper_runs
    m = _metrics(out / "no_protocol")
    assert m["protocol"] is False
    assert m["spread_s"]["0.1"] >= 0.4


def _stack_rho(run_dir: Path, vid: int, start_s: float) -> tuple[list[float], list[float]]:
    tr = mx.Trace()
    mx.read_positions(run_dir / f"sitl_v{vid}.tlog", vid, (0.0, 0.0), tr)
    pairs = [(t - start_s, r) for t, r in zip(tr.t_s, tr.rho_m) if t >= start_s - 1e-9]
    return [p[0] for p in pairs], [p[1] for p in pairs]


@pytest.mark.parametrize("protocol", [True, False])
def test_stack_agrees_with_independent_reference(paper_runs, reference_runs, protocol):
    """Arrival times within 5 ms and distance traces within 1 cm of the in-process scipy reference."""
    out, _ = paper_runs
    d = out / ("protocol" if protocol else "no_protocol")
    m = _metrics(d)
    ts, rho, _ = reference_runs[protocol]
    for r in RADII:
        for i, vid in enumerate((1, 2)):
            t_ref = ref.crossing(ts, rho[i], r)
            t_stack = m["arrival_s"][mx.radius_key(r)][str(vid)]
            assert t_ref is not None and t_stack is not None
            assert abs(t_stack - t_ref) <= 0.005, (r, vid, t_stack, t_ref)
    for i, vid in enumerate((1, 2)):
        t_s, rho_s = _stack_rho(d, vid, m["start_s"])
        n = min(len(t_s), len(ts))
        assert n > 1000
        assert max(abs(a - b) for a, b in zip(t_s[:n], ts[:n])) < 1e-6  # same sample instants
        worst = max(abs(a - b) for a, b in zip(rho_s[:n], rho[i][:n]))
        assert worst <= 0.01, worst


def test_peer_link_carries_only_distances(paper_runs):
    """Every frame on the peer link (both directions, both companions) is a 'rho' NAMED_VALUE_FLOAT whose value
    is the sender's own horizontal distance at that stamp: no position, velocity or other state crosses it."""
    out, _ = paper_runs
    d = out / "protocol"
    truth = {}
    for vid in (1, 2):
        tr = mx.Trace()
        mx.read_positions(d / f"sitl_v{vid}.tlog", vid, (0.0, 0.0), tr)
        truth[vid] = {round(t * 1000): r for t, r in zip(tr.t_s, tr.rho_m)}
    codec = Codec(255, 0)
    checked = 0
    for vid in (1, 2):
        records, skipped = read_tlog(d / f"companion_v{vid}_peers.tlog")
        assert skipped == 0 and records
        for _, frame in records:
            msgs = codec.parse(frame)
            assert len(msgs) == 1
            msg = msgs[0]
            assert msg.get_msgId() == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
            assert mx._name(msg) == "rho"
            sender = msg.get_srcSystem()
            assert sender in (1, 2)
            expected = truth[sender].get(msg.time_boot_ms)
            if expected is not None:
                assert msg.value == pytest.approx(expected, abs=1e-5)
                checked += 1
    assert checked > 2000


def test_ctrl_c_stops_everything_keeps_logs(tmp_path):
    """SIGINT mid-run: non-zero exit, every child gone, tlogs readable, metrics written."""
    out = tmp_path / "int"
    p = subprocess.Popen([sys.executable, "-m", "mission.cli", "run", "--quiet", "--clock", "realtime",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if (out / "pids.json").exists() and len(json.loads((out / "pids.json").read_text())) == 3:
                break
            time.sleep(0.1)
        time.sleep(3.0)
        p.send_signal(signal.SIGINT)
        text, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode not in (0, None), text
    pids = json.loads((out / "pids.json").read_text())
    for name, pid in pids.items():
        alive = True
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            alive = False
        assert not alive, f"{name} (pid {pid}) survived"
    m = _metrics(out)
    assert any("interrupted" in f for f in m["failures"])
    records, skipped = read_tlog(out / "sitl_v1.tlog")
    assert len(records) > 100 and skipped == 0


def test_bad_mission_file_exits_2_naming_the_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[vehicles]]\nid = 1\nstart_m = [0, 0, 0]\naltitude_m = "high"\n')
    proc = run_cli("run", str(bad), "--out", str(tmp_path / "o"), timeout=30)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and "vehicles[0].altitude_m" in lines[0]
    assert not (tmp_path / "o").exists()  # nothing started


@pytest.mark.parametrize("n", [5, 10])
def test_random_missions_complete(tmp_path, n):
    """N = 5 and N = 10 random missions arrive with the protocol; spreads are reported in metrics.json."""
    proc = run_cli("run", "--uavs", str(n), "--seed", "3", "--law", "paper", "--quiet", "--out", str(tmp_path / "r"),
                   timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = _metrics(tmp_path / "r")
    assert m["uavs"] == list(range(1, n + 1))
    assert m["arrived_all"] and m["spread_s"]["0.1"] is not None
    print(f"N={n}: spread at 0.1 m {m['spread_s']['0.1'] * 1000:.1f} ms")


def test_realtime_1x_arrives_together(tmp_path):
    """Real time at 1x (about 31 s of wall time): spread at 0.1 m <= 50 ms."""
    proc = run_cli("run", "--clock", "realtime", "--law", "paper", "--quiet", "--out", str(tmp_path / "rt"),
                   timeout=200)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = _metrics(tmp_path / "rt")
    assert m["clock"] == "realtime"
    assert m["spread_s"]["0.1"] <= 0.050
    assert m["wall_time_s"] >= 28.0  # it really ran at the wall clock's pace
