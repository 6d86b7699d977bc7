"""Faults: a companion killed or restarted mid-flight, the simulator killed or restarted under a companion.

Each test checks the README's exit code (1: a failure), the exact failures reported, the exact mode changes the
vehicle announced, and their timing in simulation time (tlog stamps and time_boot_ms), never the wall clock
(subprocess timeouts and bounded waits only decide when to give up).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from companion.link.codec import MAV, Codec
from companion.link.tlog import read_tlog

PY = [sys.executable, "-m", "mission.cli"]
TICK_MS = 20  # control period of the missions here
OFFBOARD_LOSS_MS = 1000  # simlink VehicleConfig.offboard_loss_timeout_s (PX4 COM_OF_LOSS_T)
FAILSAFE_HOLD_MS = 2000  # simlink VehicleConfig.failsafe_hold_s: HOLD this long, then LAND
FAILSAFE_TEXT = "failsafe: offboard setpoints lost"


def _run(out: Path, *args: str) -> tuple[subprocess.CompletedProcess, dict]:
    """`rendezvous run --quiet --out OUT ARGS` (bounded) and its metrics."""
    proc = subprocess.run(PY + ["run", "--quiet", "--out", str(out), *args], capture_output=True, text=True,
                          timeout=300)
    return proc, json.loads((out / "metrics.json").read_text())


def _statustexts(log: Path) -> list[str]:
    """Every STATUSTEXT in a tlog except DEBUG ones (the lockstep-timeout notes), in order."""
    c = Codec(255, 0)
    return [m.text for _, f in read_tlog(log)[0] for m in c.parse(f)
            if m.get_type() == "STATUSTEXT" and m.severity != MAV.MAV_SEVERITY_DEBUG]


def _timed_statustexts(log: Path, vid: int) -> tuple[list[tuple[int, str]], int]:
    """A simulator tlog's STATUSTEXTs of vehicle `vid` with the simulation time they were announced at (the
    newest LOCAL_POSITION_NED stamp before them: the event happened in the physics step right after it), and the
    time_boot_ms of the last setpoint the vehicle received."""
    c = Codec(255, 0)
    now_ms, last_sp, texts = -1, -1, []
    for _, f in read_tlog(log)[0]:
        for m in c.parse(f):
            kind = m.get_type()
            if kind == "LOCAL_POSITION_NED" and m.get_srcSystem() == vid:
                now_ms = m.time_boot_ms
            elif kind == "SET_ATTITUDE_TARGET" and m.get_srcSystem() == vid:
                last_sp = m.time_boot_ms
            elif kind == "STATUSTEXT" and m.get_srcSystem() == vid and m.severity != MAV.MAV_SEVERITY_DEBUG:
                texts.append((now_ms, m.text))
    return texts, last_sp


def _gone(pids: dict) -> bool:
    """Every process of a run has exited."""
    for pid in pids.values():
        try:
            os.kill(pid, 0)
            return False
        except ProcessLookupError:
            pass
    return True


def test_killed_companion_vehicle_fails_safe_and_the_other_arrives(tmp_path):
    """README: companion dies -> its vehicle's offboard-loss failsafe (1 s without setpoints) holds, then lands and
    disarms, announcing each change; the other UAV arrives; the run reports the failure and exits 1."""
    proc, m = _run(tmp_path / "k", "--kill", "companion_v2@8")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert m["failures"] == ["fault injected: companion_v2 killed (SIGKILL) at t=8.0 s",
                             "companion_v2 exited early with code -9"]
    assert m["arrival_s"]["0.1"]["1"] is not None and m["arrival_s"]["0.1"]["2"] is None
    timed, last_sp = _timed_statustexts(tmp_path / "k" / "sitl_v2.tlog", 2)
    assert [t for _, t in timed] == ["mode OFFBOARD", "armed", "mode HOLD", FAILSAFE_TEXT, "mode LAND", "disarmed"]
    at = {text: ms for ms, text in timed}
    # killed once the run reached t = 8 s (vehicle time 10 s): the barrier had its setpoint of the tick before
    assert last_sp >= 10000 - TICK_MS
    # the failsafe fires in the first physics step more than 1 s after the last setpoint, in simulation time
    assert at[FAILSAFE_TEXT] == at["mode HOLD"]
    assert 0 <= at["mode HOLD"] + TICK_MS - (last_sp + OFFBOARD_LOSS_MS) <= TICK_MS
    assert at["mode LAND"] - at["mode HOLD"] == FAILSAFE_HOLD_MS  # 2 s of HOLD, on the same step grid
    assert at["disarmed"] > at["mode LAND"]  # landed (from 1.5 m at 0.7 m/s), then disarmed
    assert "FAILURE: companion_v2 exited early with code -9" in proc.stdout
    # companion 1 reports peer 2 lost, never back: companion 2's last distance was stamped with its last
    # setpoint's tick or the next one (published before that tick's setpoint); it goes stale at the first tick
    # more than peer_timeout_s (1 s) after it, i.e. 1020 ms later; start_s = 2 s
    (lost,) = m["peers_lost"]
    assert (lost["peer"], lost["by"], lost["back_s"]) == (2, 1, None)
    assert round((lost["lost_s"] + 2.0) * 1000) in (last_sp + 1020, last_sp + 1040), (lost, last_sp)
    assert f"peer 2 lost at {lost['lost_s']:.1f} s, never back (seen by 1)" in proc.stdout
    records, skipped = read_tlog(tmp_path / "k" / "companion_v2_vehicle.tlog")  # what it recorded survived
    assert records and skipped == 0
    assert _gone(json.loads((tmp_path / "k" / "pids.json").read_text()))


# what the vehicle announces after the kill until the restarted companion has it back depends on how long the restart
# took (a process start: wall clock) against the lockstep barrier and the 1 s offboard-loss clock: nothing (back
# within 1 s of vehicle time), or the failsafe HOLD and then, later and later, LAND and a landing with re-arming
_HOLD = ["mode HOLD", FAILSAFE_TEXT]
_TAKEN_BACK = {(), (*_HOLD, "mode OFFBOARD"), (*_HOLD, "mode LAND", "mode OFFBOARD"),
               (*_HOLD, "mode LAND", "disarmed", "mode OFFBOARD", "armed")}


def test_restarted_companion_reacquires_and_rejoins(tmp_path):
    """README: a (re)started companion acquires its vehicle whatever its state and flies on; the run still reports
    the death and the restart (exit 1); with logn both UAVs still arrive together."""
    proc, m = _run(tmp_path / "r", "--kill", "companion_v2@8", "--restart-companions", "1")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert m["failures"] == ["fault injected: companion_v2 killed (SIGKILL) at t=8.0 s",
                             "companion_v2 exited early with code -9", "companion_v2 restarted (1)"]
    assert m["arrived_all"] and m["arrival_s"]["0.1"]["1"] is not None and m["arrival_s"]["0.1"]["2"] is not None
    # logn converges distance ratios at rate k1 c N/(N-1) = 2/s: a disturbance 16 s before arrival is gone
    # (measured 0.03 ms at 0.1 m)
    assert m["spread_s"]["0.1"] <= 1e-3
    texts = _statustexts(tmp_path / "r" / "sitl_v2.tlog")
    assert texts[:2] == ["mode OFFBOARD", "armed"] and tuple(texts[2:]) in _TAKEN_BACK, texts
    phases = _statustexts(tmp_path / "r" / "companion_v2_monitor.tlog")  # both sessions append to one log
    session = ["v2 STREAMING", "v2 OFFBOARD", "v2 ARMING", "v2 READY", "v2 FLYING"]
    assert phases == session + session + ["v2 ARRIVED"], phases  # flew, was killed, acquired again, flew, arrived


def test_killed_simulator_aborts_the_run_cleanly(tmp_path):
    """README: the launcher aborts a run whose simulator died (exit 1, logs and metrics kept, every child gone)."""
    proc, m = _run(tmp_path / "s", "--kill", "sitl@5")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert m["failures"] == ["fault injected: sitl killed (SIGKILL) at t=5.0 s", "sitl exited early with code -9",
                             "the simulator died: run aborted"]
    assert not m["arrived_all"]
    assert _gone(json.loads((tmp_path / "s" / "pids.json").read_text()))
    assert read_tlog(tmp_path / "s" / "sitl_v1.tlog")[0]  # its records up to the kill are there (SIGKILL: may be cut)
    c = Codec(255, 0)
    last = 0
    for vid in (1, 2):  # the companions were stopped with SIGTERM: their logs are closed, complete, uncut
        records, skipped = read_tlog(tmp_path / "s" / f"companion_v{vid}_vehicle.tlog")
        assert skipped == 0
        last = max([last] + [msg.time_boot_ms for _, f in records for msg in c.parse(f)
                             if msg.get_type() == "LOCAL_POSITION_NED"])
    assert last >= 7000  # the kill came once a companion had published vehicle time 7 s (t = 5 s)


def _wait_ports(path: Path, proc: subprocess.Popen) -> int | None:
    """The first vehicle port a `sitl --ports-file` wrote (gives up after 20 s); None if the simulator exited
    because its port was taken (the caller may retry)."""
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if path.exists():
            return json.loads(path.read_text())["vehicles"][0]["port"]
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            assert "already in use" in err, f"sitl exited with {proc.returncode}: {err}"
            return None
        time.sleep(0.05)
    raise AssertionError("no ports file")


def _name(m: Any) -> str:
    """The name of a NAMED_VALUE_FLOAT ("rho", "kr"), whichever type pymavlink gave it."""
    n = m.name
    return (n.decode("ascii", "replace") if isinstance(n, bytes) else str(n)).rstrip("\x00")


def _monitor_records(log: Path) -> list[tuple[int, Any]]:
    """(wall us, message) of every frame in a companion's monitor tlog."""
    c = Codec(255, 0)
    return [(us, m) for us, f in read_tlog(log)[0] for m in c.parse(f)]


def test_companion_notices_simulator_loss_and_restart(tmp_path):
    """README: nothing from the simulator for 3 s -> LINK_LOST; it comes back with its clock restarted -> the
    companion starts over: acquired from scratch and the mission re-run from start_s. Nothing hangs.

    The 3 s is the companion's own (wall-clock) link timeout; it is measured on the companion's tlog stamps of the
    two events (its last vehicle frame, its LINK_LOST), so the test's own scheduling does not enter."""
    mission = tmp_path / "m.toml"
    mission.write_text('[mission]\nstart_s = 1.0\n[clock]\nmode = "realtime"\n[[vehicles]]\nid = 1\n'
                       'start_m = [3.0, 0.0, 1.0]\naltitude_m = 1.0\n')
    logs = tmp_path / "logs"
    logs.mkdir()
    mon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mon.bind(("127.0.0.1", 0))
    mon.settimeout(0.1)
    procs = []

    def sitl(port: int = 0) -> tuple[subprocess.Popen, int]:
        """Start the simulator (on `port`, e.g. the one a killed simulator had: the companion sends there); if
        another process took that port meanwhile, retry a few times before failing."""
        for _attempt in range(10):
            pf = tmp_path / f"ports{len(procs)}.json"
            p = subprocess.Popen(PY + ["sitl", "--mission", str(mission), "--ports-file", str(pf)]
                                 + (["--local-port", str(port)] if port else []),
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            procs.append(p)
            bound = _wait_ports(pf, p)
            if bound is not None:
                return p, bound
            time.sleep(0.2)
        raise AssertionError(f"UDP port {port} stayed taken: the simulator could not come back on it")

    def wait_for(text: str, timeout: float) -> None:
        c = Codec(255, 0)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            try:
                data = mon.recv(65535)
            except TimeoutError:
                continue
            for msg in c.parse(data):
                if msg.get_type() == "STATUSTEXT" and msg.text == text:
                    return
        raise AssertionError(f"no {text!r} within {timeout} s")

    try:
        sim, port = sitl()
        comp = subprocess.Popen(PY + ["companion", "--mission", str(mission), "--id", "1", "--vehicle",
                                      f"udpout://127.0.0.1:{port}", "--monitor",
                                      f"127.0.0.1:{mon.getsockname()[1]}", "--log-dir", str(logs)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(comp)
        wait_for("v1 FLYING", 20)
        sim.kill()
        sim.wait(timeout=5)
        wait_for("v1 LINK_LOST", 10)
        sim2, port2 = sitl(port)  # restarted on the same port: a new vehicle clock from 0
        assert port2 == port
        wait_for("v1 STREAMING", 10)
        wait_for("v1 FLYING", 20)
        assert comp.poll() is None
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
        mon.close()
    monitor = _monitor_records(logs / "companion_v1_monitor.tlog")
    phases = [(us, m.text) for us, m in monitor
              if m.get_type() == "STATUSTEXT" and m.severity != MAV.MAV_SEVERITY_DEBUG]
    session = ["v1 STREAMING", "v1 OFFBOARD", "v1 ARMING", "v1 READY", "v1 FLYING"]
    assert [t for _, t in phases] == session + ["v1 LINK_LOST"] + session, phases
    # LINK_LOST 3 s after the last frame from the vehicle (the companion polls at least every 50 ms; 0.5 s covers
    # a busy machine's scheduling), both stamped by the companion's tlog writers
    c = Codec(255, 0)
    t_lost = next(us for us, t in phases if t == "v1 LINK_LOST")
    rx = [us for us, f in read_tlog(logs / "companion_v1_vehicle.tlog")[0] for m in c.parse(f)
          if m.get_srcComponent() == 1 and us <= t_lost]
    assert 3.0 - 0.01 <= (t_lost - rx[-1]) / 1e6 <= 3.5, (t_lost - rx[-1]) / 1e6  # 10 ms: time.time vs monotonic
    # the mission re-ran from start_s: each session's first K_r (its first flying tick) is stamped at the first tick
    # >= start_s (1.0 s) at which the companion was READY, and its distance is the spawn's 3 m: vehicle time and
    # pose started over (in real time the acquisition can finish after start_s: session 1 measured 1.12 s)
    ready = [us for us, t in phases if t == "v1 READY"]
    flying = [us for us, t in phases if t == "v1 FLYING"]
    values = [(us, _name(m), m) for us, m in monitor if m.get_type() == "NAMED_VALUE_FLOAT"]
    for t_ready, t_fly in zip(ready, flying, strict=True):
        kr = next(m for us, name, m in values if us >= t_fly and name == "kr")
        tick_ready = [m.time_boot_ms for us, name, m in values if us <= t_ready and name == "rho"][-1]
        assert 1000 <= kr.time_boot_ms <= max(1000, tick_ready + TICK_MS), (kr.time_boot_ms, tick_ready)
        rho = [m for us, name, m in values if us <= t_fly and name == "rho"][-1]
        assert rho.time_boot_ms == kr.time_boot_ms  # the distance of that tick, published just before it ran
        assert abs(rho.value - 3.0) <= 0.01, rho.value  # at its spawn pose (pinned until armed, then held there)
