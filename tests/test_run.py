"""End to end: `rendezvous run` (simulator + one companion process per UAV over UDP) against the mathematics."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import LOGN, PAPER_COMPARE, Flight, assert_clean_lockstep, mission_ms, wait_for_frames
from harness import interrupt, kill_if_running

from companion.link.codec import MAV, Codec
from companion.link.tlog import read_tlog
from mission.analysis import metrics as mx
from mission.spec.schema import load, random_mission
from mission.stack.rundir import COMPANION_LINKS, SITL_PROCESS, RunDir, companion_process

sys.path.insert(0, str(Path(__file__).parent))
import reference as ref  # noqa: E402

# Stack vs reference (tests/reference.py), measured 2026-12-15 over the five scenarios below (worst of all UAVs,
# radii and samples): arrival 0.21 us, spread 0.25 us, rho 1.09 um, altitude 0.24 um. What is left is float32:
# LOCAL_POSITION_NED carries x, y, z as float32, rounded by <= half an ulp per axis: 0.95 um at 16-32 m (<= 1.35 um
# in rho), 0.12 um at 2-4 m (one ulp 0.24 um), 0.06 um at 1-2 m. A distance error d at radius R moves that
# crossing by d / |rho'| with rho' ~ -k1 R = -0.2 R /s: <= 0.4 us at R = 1 m, 0.3 us at 0.1 m. Tolerances 2.5-5x
# those figures (the required ceilings, 0.2 ms / 0.1 ms / 1 mm, hold a fortiori):
ARRIVAL_TOL_S = 1e-6  # measured 0.21 us; float32 bound ~0.4 us
SPREAD_TOL_S = 1e-6  # measured 0.25 us (a difference of two arrivals)
RHO_TOL_M = 3e-6  # measured 1.09 um; float32 bound 1.35 um
Z_TOL_M = 7e-7  # measured 0.24 um (N = 5, altitudes 2-3 m: one float32 ulp), 0.12 um for the paper pair

# name -> `rendezvous run` arguments; "paper/protocol" and "paper/no_protocol" are the two halves of one --compare run
# (the session's shared flights, tests/conftest.py)
SCENARIOS: dict[str, tuple[str, ...]] = {
    "paper/protocol": PAPER_COMPARE,
    "paper/no_protocol": PAPER_COMPARE,
    "paper-logn": LOGN,
    "n5-paper": ("--uavs", "5", "--seed", "3", "--law", "paper", "--quiet"),
    "n5-logn": ("--uavs", "5", "--seed", "3", "--law", "logn", "--quiet"),
}


def run_cli(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """`rendezvous ...` as a subprocess, output captured."""
    return subprocess.run([sys.executable, "-m", "mission.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def stack(flight: Callable[..., Flight]) -> Callable[[str], tuple[Path, str]]:
    """Factory: the lockstep run directory and stdout of a scenario, each `rendezvous run` flown once per session."""

    def get(name: str) -> tuple[Path, str]:
        f = flight(*SCENARIOS[name]).expect(0)
        return (f.out / name.split("/")[1] if "/" in name else f.out), f.stdout

    return get


@pytest.fixture(scope="module")
def paper_runs(stack: Callable[[str], tuple[Path, str]]) -> tuple[Path, str]:
    """The paper scenario in lockstep, with and without the protocol (one `--compare` run): its dir and stdout."""
    d, stdout = stack("paper/protocol")
    return d.parent, stdout


def _metrics(d: Path) -> dict:
    return json.loads((d / "metrics.json").read_text())


def _geometry(d: Path) -> tuple[list[int], list[tuple[float, float, float]], list[float], list[float | None],
                               tuple[float, float]]:
    """(ids, starts, altitudes, headings [rad or None], goal) from the mission.toml `run` wrote (what it flew)."""
    mission = tomllib.loads((d / "mission.toml").read_text())
    vs = mission["vehicles"]
    headings = [None if v["heading_deg"] == "goal" else math.radians(v["heading_deg"]) for v in vs]
    return ([v["id"] for v in vs], [tuple(v["start_m"]) for v in vs], [v["altitude_m"] for v in vs], headings,
            tuple(mission["mission"]["goal_xy_m"]))


def _reference_for(d: Path, m: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference of a run: same geometry, law and protocol, up to 0.3-0.4 s after the run's last arrival (the
    run records until 0.5 s after it)."""
    _, starts, alts, headings, goal = _geometry(d)
    last = max(m["arrival_s"][mx.radius_key(min(m["radii_m"]))].values())
    t_end = math.floor((last + 0.4) * 10) / 10
    return ref.simulate_cached(tuple(starts), tuple(alts), m["protocol"], m["law"], t_end, goal, tuple(headings))


def _stack_samples(run_dir: Path, vid: int, start_s: float, goal: tuple[float, float]
                   ) -> dict[int, tuple[float, float]]:
    """{ms since the mission start: (rho, z)} of one UAV from its simulator tlog (LOCAL_POSITION_NED, 50 Hz)."""
    tr = mx.Trace()
    mx.read_positions(run_dir / f"sitl_v{vid}.tlog", vid, goal, tr)
    return {round((t - start_s) * 1000): (r, p[2]) for t, r, p in zip(tr.t_s, tr.rho_m, tr.pos_m)
            if t >= start_s - 1e-9}


def test_paper_scenario_with_protocol_arrives_together(paper_runs: tuple[Path, str]) -> None:
    """The README's paper-law figures: spread 10.1 ms at 0.1 m (table: 10.13 ms), altitudes settle exactly."""
    out, stdout = paper_runs
    m = _metrics(out / "protocol")
    assert_clean_lockstep(m)
    assert m["protocol"] is True and m["clock"] == "lockstep" and m["uavs"] == [1, 2] and m["law"] == "paper"
    assert all(m["arrival_s"]["0.1"][k] is not None for k in ("1", "2"))
    # measured 10.1337 ms (README: 10.13 ms); the reference comparison holds it to 1 us, this is the README's figure
    assert m["spread_s"]["0.1"] == pytest.approx(0.01013, abs=5e-6)
    # altitude poles 2, 3 rad/s: the error is e^-50 after 25 s; measured 1.0 and 1.5 exactly (float32 on the wire,
    # ulp 1.2e-7 m); 1 um allows for any float32 rounding
    assert m["final_altitude_m"]["1"] == pytest.approx(1.0, abs=1e-6)
    assert m["final_altitude_m"]["2"] == pytest.approx(1.5, abs=1e-6)
    assert "spread at 0.1 m: protocol" in stdout and "UAV" in stdout
    for name in ("trajectories.png", "distance.png", "sitl_v1.tlog", "companion_v2_peers.tlog"):
        assert (out / "protocol" / name).stat().st_size > 1000


def test_paper_scenario_without_protocol_spreads(paper_runs: tuple[Path, str]) -> None:
    """The no-protocol baseline of the README: spread 560.9 ms at 0.1 m."""
    out, _ = paper_runs
    m = _metrics(out / "no_protocol")
    assert_clean_lockstep(m)
    assert m["protocol"] is False
    assert m["spread_s"]["0.1"] == pytest.approx(0.5609, abs=5e-5)  # measured 560.895 ms


def test_compare_reports_55x(paper_runs: tuple[Path, str]) -> None:
    """README: "spread at 0.1 m: protocol 10.1 ms vs no protocol 560.9 ms (55x smaller)", and metrics agree."""
    out, stdout = paper_runs
    line = re.search(r"spread at 0\.1 m: protocol ([\d.]+) ms vs no protocol ([\d.]+) ms \((\d+)x smaller\)", stdout)
    assert line, stdout
    with_p, without_p = (_metrics(out / k)["spread_s"]["0.1"] for k in ("protocol", "no_protocol"))
    for m in (_metrics(out / "protocol"), _metrics(out / "no_protocol")):
        assert_clean_lockstep(m)
    assert float(line.group(1)) == pytest.approx(with_p * 1e3, abs=0.05)
    assert float(line.group(2)) == pytest.approx(without_p * 1e3, abs=0.05)
    assert int(line.group(3)) == round(without_p / with_p) == 55
    assert 50.0 <= without_p / with_p <= 60.0  # measured 55.35 (560.895 ms / 10.134 ms)
    comparison = json.loads((out / "comparison.json").read_text())
    assert comparison["protocol"]["0.1"] == with_p and comparison["no_protocol"]["0.1"] == without_p


def test_run_directory_holds_exactly_the_rundir_names(paper_runs: tuple[Path, str]) -> None:
    """What the launcher, the simulator and the companions write under --out are RunDir's names (the shells may
    not import it, so this keeps them in step): nothing missing, nothing else."""
    out, _ = paper_runs
    assert RunDir(out).comparison_json.exists()
    for variant in ("protocol", "no_protocol"):
        d = RunDir(out / variant)
        m = d.load_mission()
        expected = {d.mission_toml, d.metrics_json, d.pids_json, d.ports_json, d.trajectories_png, d.distance_png,
                    d.separation_png, d.process_log(SITL_PROCESS)}
        for vid in m.ids:
            expected |= {d.sitl_tlog(vid), d.process_log(companion_process(vid))}
            expected |= {d.companion_tlog(vid, link) for link in COMPANION_LINKS}
        assert set(d.path.iterdir()) == expected, variant
        assert set(json.loads(d.pids_json.read_text())) == {SITL_PROCESS, *(companion_process(v) for v in m.ids)}


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_stack_agrees_with_independent_reference(stack: Callable[[str], tuple[Path, str]], scenario: str) -> None:
    """Every UAV's arrival at every radius within 1 us, each spread within 1 us, rho within 3 um and altitude within
    0.7 um at every 50 Hz sample of the in-process scipy reference (figures and derivation at ARRIVAL_TOL_S)."""
    d, _ = stack(scenario)
    m = _metrics(d)
    assert_clean_lockstep(m)
    ids, _, _, _, goal = _geometry(d)
    assert m["uavs"] == ids and m["arrived_all"]
    ts, rho, z = _reference_for(d, m)
    arrival_err, spread_err = ref.arrival_errors(m, ts, rho, ids)
    assert arrival_err <= ARRIVAL_TOL_S, arrival_err
    assert spread_err <= SPREAD_TOL_S, spread_err
    for i, vid in enumerate(ids):
        samples = _stack_samples(d, vid, m["start_s"], goal)
        pairs = [(samples[round(t * 1000)], rho[i][k], z[i][k]) for k, t in enumerate(ts)
                 if round(t * 1000) in samples]
        assert len(pairs) == len(ts), f"UAV {vid}: {len(ts) - len(pairs)} of {len(ts)} samples missing"
        worst_rho = max(abs(s[0] - r) for s, r, _ in pairs)
        worst_z = max(abs(s[1] - zr) for s, _, zr in pairs)
        assert worst_rho <= RHO_TOL_M, (vid, worst_rho)
        assert worst_z <= Z_TOL_M, (vid, worst_z)


def test_random_mission_geometry_and_completion(stack: Callable[[str], tuple[Path, str]]) -> None:
    """`--uavs 5 --seed 3` flies random_mission's vehicles (what the reference is given) and all arrive."""
    expected = random_mission(load(), 5, 3).vehicles
    for name in ("n5-paper", "n5-logn"):
        d, _ = stack(name)
        m = _metrics(d)
        ids, starts, alts, headings, _ = _geometry(d)
        assert ids == [v.id for v in expected] == m["uavs"] == [1, 2, 3, 4, 5]
        assert starts == [pytest.approx(v.start_m, abs=1e-12) for v in expected]
        assert alts == [1.0, 1.5, 2.0, 2.5, 3.0] and headings == [None] * 5
        assert m["arrived_all"] and m["spread_s"]["0.1"] is not None


def test_peer_link_carries_only_distances(paper_runs: tuple[Path, str]) -> None:
    """Every frame on the peer link (both directions, both companions) is a 'rho' NAMED_VALUE_FLOAT whose value
    is the sender's own horizontal distance at that stamp, or the sender's HEARTBEAT (an onboard controller, no
    state: 1 Hz of vehicle time): no position, velocity or other state crosses it.

    Measured: all 6307 frames carry exactly float32(rho) of the simulator's LOCAL_POSITION_NED at their stamp, and
    every flight tick's distance is there in both directions."""
    out, _ = paper_runs
    d = out / "protocol"
    m = _metrics(d)
    truth = {}
    for vid in (1, 2):
        tr = mx.Trace()
        mx.read_positions(d / f"sitl_v{vid}.tlog", vid, (0.0, 0.0), tr)
        truth[vid] = {round(t * 1000): r for t, r in zip(tr.t_s, tr.rho_m)}
    codec = Codec(255, 0)
    start_ms = round(m["start_s"] * 1000)
    for vid in (1, 2):
        records, skipped = read_tlog(d / f"companion_v{vid}_peers.tlog")
        assert skipped == 0 and records
        stamps: dict[int, set[int]] = {1: set(), 2: set()}
        heartbeats = {1: 0, 2: 0}
        for _, frame in records:
            msgs = codec.parse(frame)
            assert len(msgs) == 1
            msg = msgs[0]
            if msg.get_msgId() == MAV.MAVLINK_MSG_ID_HEARTBEAT:
                assert (msg.type, msg.autopilot, msg.base_mode, msg.get_srcComponent()) == (
                    MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0, MAV.MAV_COMP_ID_ONBOARD_COMPUTER)
                heartbeats[msg.get_srcSystem()] += 1
                continue
            assert msg.get_msgId() == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
            assert mx._name(msg) == "rho"
            sender = msg.get_srcSystem()
            assert sender in (1, 2)
            t_ms = mission_ms(msg.time_boot_ms)  # stamped in UTC: simulation time + the lockstep epoch
            expected = truth[sender].get(t_ms)
            assert expected is not None, (sender, t_ms)
            assert msg.value == float(np.float32(expected)), (sender, t_ms, msg.value, expected)
            stamps[sender].add(t_ms)
        # what it sent and what it received: a distance for every tick of the flight, both ways (but the last
        # 0.1 s: the run is stopping; measured: only the last tick's distance from the peer is missing)
        end_ms = max(truth[vid]) - 100
        flight = {t for t in truth[vid] if start_ms <= t <= end_ms}
        assert flight <= stamps[1] and flight <= stamps[2], (vid, len(flight - stamps[1]), len(flight - stamps[2]))
        # one heartbeat per whole second of vehicle time each sender's distances covered (0 s included), plus
        # at most a few on the wall clock before its first telemetry
        for sender in (1, 2):
            seconds = max(stamps[sender]) // 1000 + 1
            assert seconds <= heartbeats[sender] <= seconds + 3, (vid, sender, heartbeats, seconds)


def _wait_for_pids(path: Path, count: int, deadline_s: float) -> dict[str, int]:
    """The launcher's pids.json once it lists `count` processes; fails the test at the deadline (a half-written
    file is read again)."""
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        try:
            pids = json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            pids = {}
        if len(pids) == count:
            return pids
        time.sleep(0.1)
    pytest.fail(f"{path} did not list {count} processes within {deadline_s} s")


def test_ctrl_c_stops_everything_keeps_logs(tmp_path: Path) -> None:
    """SIGINT mid-run: exit code 130 (README), every child gone, tlogs readable, metrics written."""
    out = tmp_path / "int"
    p = subprocess.Popen([sys.executable, "-m", "mission.cli", "run", "--quiet", "--clock", "realtime",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for_pids(out / "pids.json", 3, 30.0)  # simulator + two companions
        # mid-flight, not merely launched: the launcher lists its children at once, before they are up
        wait_for_frames(p, out / "sitl_v1.tlog", 200)
        # real time keeps the default policy (SCHED_BATCH would add latency; mission/spawn.batch_policy)
        pids = json.loads((out / "pids.json").read_text())
        assert {n: os.sched_getscheduler(pid) for n, pid in pids.items()} == dict.fromkeys(pids, os.SCHED_OTHER)
        text = interrupt(p)
    finally:
        kill_if_running(p, timeout_s=10)
    assert p.returncode == 130, text
    pids = json.loads((out / "pids.json").read_text())
    assert len(pids) == 3, pids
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


@pytest.mark.parametrize("clock, sched_batch", [("lockstep", True), ("realtime", False)])
def test_the_launcher_asks_for_sched_batch_in_lockstep_only(tmp_path: Path, monkeypatch, clock: str,
                                                             sched_batch: bool) -> None:
    import dataclasses

    from mission.stack import launch

    asked = []
    monkeypatch.setattr(launch, "spawn", lambda argv, log, fds, **kw: asked.append(kw) or _Exited())
    m = dataclasses.replace(load(None), clock=clock)
    (tmp_path / "o").mkdir()
    launch.Launcher(m, tmp_path / "o", protocol=True, quiet=True)._spawn(SITL_PROCESS, ["sitl", "--help"])
    assert asked == [{"sched_batch": sched_batch}]


class _Exited:
    pid = 0


def test_bad_mission_file_exits_2_naming_the_field(tmp_path: Path) -> None:
    """A bad mission file: exit 2, one stderr line naming the field, nothing started."""
    bad = tmp_path / "bad.toml"
    bad.write_text('[[vehicles]]\nid = 1\nstart_m = [0, 0, 0]\naltitude_m = "high"\n')
    proc = run_cli("run", str(bad), "--out", str(tmp_path / "o"), timeout=30)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and "vehicles[0].altitude_m" in lines[0]
    assert not (tmp_path / "o").exists()  # nothing started


def test_realtime_1x_arrives_together(realtime_flights) -> None:
    """Real time at 1x (about 31 s of wall time; flown by tests/realtime.py beside the other real-time flights):
    spread at 0.1 m <= 50 ms."""
    proc, out = realtime_flights.get("realtime_run")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = _metrics(out)
    assert m["clock"] == "realtime"
    assert m["spread_s"]["0.1"] <= 0.050
    assert m["wall_time_s"] >= 28.0  # it really ran at the wall clock's pace
