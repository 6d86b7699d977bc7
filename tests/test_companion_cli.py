"""`rendezvous companion` started by hand: its one-line event log (vehicle time) and `--quiet`."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
from pathlib import Path

from conftest import wait_json
from harness import kill_if_running

from companion.clock import SIM_EPOCH_UTC_MS, unwrap_ms
from companion.link.codec import Codec
from companion.peers import encode_distance

PY = [sys.executable, "-m", "mission.cli"]
MISSION = ('[mission]\nstart_s = 1.0\nland_after_s = 0.5\n[clock]\nmode = "lockstep"\n'
           '[rendezvous]\nlaw = "paper"\n'
           '[[vehicles]]\nid = 1\nstart_m = [3.0, 0.0, 1.0]\naltitude_m = 1.0\n'
           '[[vehicles]]\nid = 2\nstart_m = [0.0, 3.0, 1.0]\naltitude_m = 1.5\n')


def _fly(tmp_path: Path, *extra: str) -> list[str]:
    """Simulator (lockstep, time held at 0 until the companion streams) + companion 1 by hand; the test plays
    peer 2 (echoes companion 1's stamps with a distance, falls silent from 3 s to 5 s of vehicle time, comes
    back) and kills the simulator once the companion lands. Returns the companion's stdout lines."""
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    mon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mon.bind(("127.0.0.1", 0))
    mon.settimeout(0.05)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    procs: list[subprocess.Popen] = []
    try:
        sim = subprocess.Popen(PY + ["sitl", "--mission", str(mission), "--expect", "1",
                                     "--ports-file", str(tmp_path / "s.json")],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sim)
        vport = wait_json(tmp_path / "s.json", sim)["vehicles"][0]["port"]
        comp = subprocess.Popen(PY + ["companion", "--mission", str(mission), "--id", "1", "--vehicle",
                                      f"udpout://127.0.0.1:{vport}", "--listen", "127.0.0.1:0",
                                      "--ports-file", str(tmp_path / "c.json"),
                                      "--monitor", f"127.0.0.1:{mon.getsockname()[1]}", *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        procs.append(comp)
        peer_port = wait_json(tmp_path / "c.json", comp)["peers"]
        codec, me = Codec(255, 0), Codec(2, 191)
        done = False
        deadline = time.monotonic() + 40.0
        while not done and time.monotonic() < deadline:
            try:
                data = mon.recv(65535)
            except TimeoutError:
                continue
            for m in codec.parse(data):
                if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "rho":
                    # stamped in UTC (32-bit): mission time = UTC - the lockstep epoch = vehicle time here
                    t_s = (unwrap_ms(m.time_boot_ms, SIM_EPOCH_UTC_MS) - SIM_EPOCH_UTC_MS) / 1000.0
                    if not 3.0 <= t_s < 5.0:  # peer 2 silent between 3 s and 5 s of vehicle time
                        peer.sendto(encode_distance(me, m.time_boot_ms, m.value), ("127.0.0.1", peer_port))
                elif m.get_type() == "STATUSTEXT" and m.text == "v1 LANDING":
                    done = True
        assert done, "the companion never started landing"
        sim.kill()  # mid-landing: the companion reports the vehicle link lost (3 s without anything)
        sim.wait(timeout=5)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                data = mon.recv(65535)
            except TimeoutError:
                continue
            if any(m.get_type() == "STATUSTEXT" and m.text == "v1 LINK_LOST" for m in codec.parse(data)):
                break
        comp.terminate()
        out, _ = comp.communicate(timeout=10)
        assert comp.returncode == 0
        return out.splitlines()
    finally:
        kill_if_running(*procs)
        mon.close()
        peer.close()


def test_companion_by_hand_logs_each_event_with_vehicle_time(tmp_path: Path) -> None:
    lines = _fly(tmp_path)
    pattern = re.compile(r"^t=\s*(\d+\.\d{3}) s  v1 (.+)$")
    events = []
    for line in lines:
        m = pattern.match(line)
        assert m, f"not an event line: {line!r}"
        events.append((float(m.group(1)), m.group(2)))
    texts = [e for _, e in events]
    expected = ["connected: streaming hold setpoints", "requesting OFFBOARD", "in OFFBOARD: arming",
                "armed: holding until the mission start", "started: flying the rendezvous", "peer 2 lost",
                "peer 2 back", "within 1 m", "within 0.5 m", "within 0.1 m", "arrived: holding at the goal",
                "landing", "vehicle link lost"]
    positions = [next((k for k, t in enumerate(texts) if t.startswith(e)), None) for e in expected]
    assert None not in positions and positions == sorted(positions), texts
    times = [t for t, _ in events]
    assert times == sorted(times)  # stamped with vehicle time, in order
    started = next(t for t, e in events if e.startswith("started"))
    assert started == 1.0  # start_s, exactly on the tick
    lost = next(t for t, e in events if e.startswith("peer 2 lost"))
    back = next(t for t, e in events if e.startswith("peer 2 back"))
    # silent from 3.0 s: stale once its newest value (2.98 s) is more than peer_timeout_s = 1 s old (while the
    # peer is heard the lockstep companion waits for it every tick, so this instant is exact). Back: not before
    # its first value after the gap (5.0 s); how much later is the test's own echo latency, because a companion
    # does not wait for a lost peer and the flight runs free meanwhile (5.16 s in a CI run under load), so the
    # bound is the peer timeout: later than that the echo would not have been a recovery at all
    assert 3.98 <= lost <= 4.02 and 5.0 <= back < 6.0, (lost, back)
    assert "no distance for 1 s" in texts[positions[5]]


def test_companion_quiet_prints_nothing(tmp_path: Path) -> None:
    assert _fly(tmp_path, "--quiet") == []
