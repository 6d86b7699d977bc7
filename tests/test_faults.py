"""Faults: a companion killed or restarted mid-flight, the simulator killed or restarted under a companion."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from companion.link.codec import Codec
from companion.link.tlog import read_tlog

PY = [sys.executable, "-m", "mission.cli"]


def _run(out: Path, *args: str) -> tuple[subprocess.CompletedProcess, dict]:
    proc = subprocess.run(PY + ["run", "--quiet", "--out", str(out), *args], capture_output=True, text=True,
                          timeout=300)
    return proc, json.loads((out / "metrics.json").read_text())


def _statustexts(log: Path) -> list[str]:
    c = Codec(255, 0)
    return [m.text for _, f in read_tlog(log)[0] for m in c.parse(f) if m.get_type() == "STATUSTEXT"]


def _gone(pids: dict) -> bool:
    for pid in pids.values():
        try:
            os.kill(pid, 0)
            return False
        except ProcessLookupError:
            pass
    return True


def test_killed_companion_vehicle_fails_safe_and_the_other_arrives(tmp_path):
    proc, m = _run(tmp_path / "k", "--kill", "companion_v2@8")
    assert proc.returncode == 1
    assert any("companion_v2 killed" in f for f in m["failures"])
    assert m["arrival_s"]["0.1"]["1"] is not None and m["arrival_s"]["0.1"]["2"] is None
    texts = _statustexts(tmp_path / "k" / "sitl_v2.tlog")
    i = texts.index("failsafe: offboard setpoints lost")
    assert "mode HOLD" in texts[:i + 1] and "mode LAND" in texts[i:]  # hold, then land
    records, skipped = read_tlog(tmp_path / "k" / "companion_v2_vehicle.tlog")  # what it recorded survived
    assert records and skipped == 0
    assert _gone(json.loads((tmp_path / "k" / "pids.json").read_text()))


def test_restarted_companion_reacquires_and_rejoins(tmp_path):
    proc, m = _run(tmp_path / "r", "--kill", "companion_v2@8", "--restart-companions", "1")
    assert any("companion_v2 restarted" in f for f in m["failures"])
    assert m["arrival_s"]["0.1"]["1"] is not None and m["arrival_s"]["0.1"]["2"] is not None
    phases = _statustexts(tmp_path / "r" / "companion_v2_monitor.tlog")
    assert phases.count("v2 FLYING") == 2 and phases[-1] == "v2 ARRIVED"  # flew, was killed, flew again


def test_killed_simulator_aborts_the_run_cleanly(tmp_path):
    t0 = time.monotonic()
    proc, m = _run(tmp_path / "s", "--kill", "sitl@5")
    assert proc.returncode == 1 and time.monotonic() - t0 < 60
    assert any("simulator died" in f for f in m["failures"])
    assert _gone(json.loads((tmp_path / "s" / "pids.json").read_text()))
    assert read_tlog(tmp_path / "s" / "sitl_v1.tlog")[0]  # its records up to the kill are there


def _wait_ports(path: Path, proc: subprocess.Popen) -> int:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if path.exists():
            return json.loads(path.read_text())["vehicles"][0]["port"]
        assert proc.poll() is None
        time.sleep(0.05)
    raise AssertionError("no ports file")


def test_companion_notices_simulator_loss_and_restart(tmp_path):
    """Heartbeat/telemetry loss -> LINK_LOST within 3 s; a restarted simulator (its clock starts over) is
    re-acquired from scratch and flown again. Nothing hangs."""
    mission = tmp_path / "m.toml"
    mission.write_text('[mission]\nstart_s = 1.0\n[clock]\nmode = "realtime"\n[[vehicles]]\nid = 1\n'
                       'start_m = [3.0, 0.0, 1.0]\naltitude_m = 1.0\n')
    mon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mon.bind(("127.0.0.1", 0))
    mon.settimeout(0.1)
    procs = []

    def sitl(port: int = 0) -> tuple[subprocess.Popen, int]:
        pf = tmp_path / f"ports{len(procs)}.json"
        p = subprocess.Popen(PY + ["sitl", "--mission", str(mission), "--ports-file", str(pf)]
                             + (["--local-port", str(port)] if port else []),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(p)
        return p, _wait_ports(pf, p)

    def wait_for(text: str, timeout: float) -> float:
        c = Codec(255, 0)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            try:
                data = mon.recv(65535)
            except TimeoutError:
                continue
            for msg in c.parse(data):
                if msg.get_type() == "STATUSTEXT" and msg.text == text:
                    return time.monotonic()
        raise AssertionError(f"no {text!r} within {timeout} s")

    try:
        sim, port = sitl()
        comp = subprocess.Popen(PY + ["companion", "--mission", str(mission), "--id", "1", "--vehicle",
                                      f"udpout://127.0.0.1:{port}", "--monitor",
                                      f"127.0.0.1:{mon.getsockname()[1]}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(comp)
        wait_for("v1 FLYING", 20)
        sim.kill()
        sim.wait(timeout=5)
        t_kill = time.monotonic()
        t_lost = wait_for("v1 LINK_LOST", 6)
        assert t_lost - t_kill <= 3.5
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
