"""Forged frames against a flying stack, as any local process could send them (UDP to every loopback port of
every process of a run, the launcher's monitor port included):

- signed (`--key`, lockstep, the paper law): unsigned frames, frames signed with another key and the recorded
  signed frames of an earlier run, with system ids 1, 2 and 255 and HEARTBEAT, NAMED_VALUE_FLOAT "rho",
  SET_ATTITUDE_TARGET and COMMAND_LONG (disarm), from the moment the processes exist until the run ends: the
  run exits 0 and flies the clean run bit for bit (arrivals, spreads, every setpoint the simulator recorded);
  each process's summary counts what it dropped, by reason;
- unsigned: bursts of 5 forged HEARTBEATs with a member's id before and during the flight change nothing (the
  clean run bit for bit); a second live system with a member's id during the flight is logged and the flight
  goes on.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from conftest import PAPER_COMPARE, Flight, assert_clean_lockstep, wait_for_frames
from harness import kill_if_running
from pymavlink.dialects.v20 import common as mavlink2

from companion.link.codec import MAV, Codec
from companion.link.keys import keygen
from companion.link.tlog import read_tlog
from companion.peers import encode_distance

PY = [sys.executable, "-m", "mission.cli"]
CHILDREN = ("sitl", "companion_v1", "companion_v2")


def udp_ports(pid: int) -> set[int]:
    """The local UDP ports of the sockets process `pid` holds (its fd table against /proc/net/udp)."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    except OSError:
        return set()
    ports = set()
    with open("/proc/net/udp") as f:
        for line in f.readlines()[1:]:
            parts = line.split()
            if parts[9] in inodes:
                ports.add(int(parts[1].split(":")[1], 16))
    return ports


def run_ports(launcher: subprocess.Popen, out: Path) -> set[int]:
    """Every UDP port of every process of the run in `out` (the launcher and the children in its pids.json)."""
    pids = [launcher.pid]
    try:
        pids += [int(p) for name, p in json.loads((out / "pids.json").read_text()).items() if name in CHILDREN]
    except (OSError, ValueError):
        pass
    return set().union(*(udp_ports(p) for p in pids))


class Attacker:
    """A thread that sends `frames()` to every port of a run every `period_s` until stopped (bounded)."""

    def __init__(self, launcher: subprocess.Popen, out: Path, frames: Callable[[], list[bytes]],
                 period_s: float = 0.05) -> None:
        self.launcher, self.out, self.frames, self.period_s = launcher, out, frames, period_s
        self.sent = 0
        self.ports: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Attacker:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            deadline = time.monotonic() + 120
            while not self._stop.is_set() and self.launcher.poll() is None and time.monotonic() < deadline:
                self.ports |= run_ports(self.launcher, self.out)
                for port in sorted(self.ports):
                    for f in self.frames():
                        try:
                            s.sendto(f, ("127.0.0.1", port))
                            self.sent += 1
                        except OSError:
                            pass
                self._stop.wait(self.period_s)


def _launch(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(PY + ["run", "--law", "paper", "--quiet", "--out", str(out), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=180)
    finally:
        kill_if_running(proc, timeout_s=10)
    return proc.returncode, out, err


def setpoints(run: Path) -> dict[int, list[tuple]]:
    """Every SET_ATTITUDE_TARGET each vehicle's simulator recorded, as field tuples (signatures aside)."""
    out = {}
    for vid in (1, 2):
        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        records, _ = read_tlog(run / f"sitl_v{vid}.tlog")
        rows = []
        for rec in records:
            frame = rec[-1] if isinstance(rec, tuple) else rec
            for m in mav.parse_buffer(bytes(frame)) or []:
                if m.get_type() == "SET_ATTITUDE_TARGET":
                    rows.append((m.get_srcSystem(), m.time_boot_ms, m.target_system, m.type_mask, tuple(m.q),
                                 m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust))
        out[vid] = rows
    return out


def _same_flight(clean: Path, attacked: Path) -> None:
    a, b = (json.loads((r / "metrics.json").read_text()) for r in (clean, attacked))
    assert_clean_lockstep(a)
    assert_clean_lockstep(b)
    assert b["arrived_all"] and not b["failures"], b["failures"]
    assert (b["arrival_s"], b["spread_s"], b["mean_arrival_s"]) == (a["arrival_s"], a["spread_s"],
                                                                    a["mean_arrival_s"])
    sa, sb = setpoints(clean), setpoints(attacked)
    assert len(sa[1]) > 1000 and len(sa[2]) > 1000
    n = min(len(sa[1]), len(sb[1])), min(len(sa[2]), len(sb[2]))  # the runs stop at a race by design
    assert sb[1][:n[0]] == sa[1][:n[0]] and sb[2][:n[1]] == sa[2][:n[1]]
    assert abs(len(sa[1]) - len(sb[1])) < 100 and abs(len(sa[2]) - len(sb[2])) < 100


def _dropped(log: Path) -> dict[str, int]:
    """The summary's counters of drops (`name: n` pairs in the lines naming drops)."""
    counts: dict[str, int] = {}
    for line in log.read_text().splitlines():
        if "dropped" in line:
            for k, n in re.findall(r"'([a-z_:0-9]+)': (\d+)", line):
                counts[k] = counts.get(k, 0) + int(n)
    return counts


@pytest.fixture(scope="module")
def signed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path]]:
    """(the key, a clean signed lockstep run of the paper law)."""
    d = tmp_path_factory.mktemp("signed")
    key = keygen(d / "key")
    proc = _launch(d / "clean", "--key", str(key))
    code, _, err = _finish(proc)
    assert code == 0, err
    yield key, d / "clean"


def _forgeries(other_key: Path, replay: list[bytes]) -> Callable[[], list[bytes]]:
    """The attack: each message kind with ids 1, 2, 255, unsigned and signed with another key, and the earlier
    run's recorded frames; both one frame per datagram and all of them in one datagram."""
    from companion.link.keys import load_key

    wrong = load_key(other_key)
    codecs = []
    for sid, comp in ((1, 1), (1, 191), (2, 1), (2, 191), (255, 190)):
        codecs += [Codec(sid, comp), Codec(sid, comp, wrong, clock=time.time)]
    k = [0]

    def frames() -> list[bytes]:
        out = []
        for c in codecs:
            mav = c.mav
            out += [c.pack(mav.heartbeat_encode(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, 129, 0,
                                                  MAV.MAV_STATE_CRITICAL, 3)),
                    encode_distance(c, int(time.time() * 1000) & 0xFFFFFFFF, 0.001),
                    c.pack(mav.set_attitude_target_encode(0, 1 + k[0] % 2, 1, 0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0,
                                                          0.0)),
                    c.pack(mav.command_long_encode(1 + k[0] % 2, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0,
                                                   21196, 0, 0, 0, 0, 0))]
        chunk = replay[(k[0] * 40) % max(1, len(replay)):][:40]
        k[0] += 1
        return out + chunk + [b"".join(out[:8])]

    return frames


def test_a_signed_mission_is_immune_to_forged_and_replayed_frames(signed: tuple[Path, Path],
                                                                  tmp_path: Path) -> None:
    key, clean = signed
    replay = []
    for tlog in sorted(clean.glob("*.tlog")):
        records, _ = read_tlog(tlog)
        replay += [bytes(r[-1] if isinstance(r, tuple) else r) for r in records[:: max(1, len(records) // 200)]]
    assert replay and all(f[2] & 1 for f in replay if f[0] == 0xFD)  # the earlier run's frames are signed
    out = tmp_path / "attacked"
    proc = _launch(out, "--key", str(key))
    with Attacker(proc, out, _forgeries(keygen(tmp_path / "other"), replay)) as attack:
        code, _, err = _finish(proc)
    assert code == 0, err
    assert attack.sent > 1000 and len(attack.ports) >= 6, (attack.sent, attack.ports)  # sim 2, companions 4, monitor
    _same_flight(clean, out)
    sim, c1, c2 = _dropped(out / "sitl.log"), _dropped(out / "companion_v1.log"), _dropped(out / "companion_v2.log")
    for counts in (sim, c1, c2):  # every process counted every kind of forgery
        assert {"unsigned", "bad_signature", "replayed"} <= {k.removeprefix("link:") for k in counts}, counts
    assert "launcher: monitor frames dropped" in err


@pytest.fixture(scope="module")
def unsigned_clean(flight: Callable[..., Flight]) -> Path:
    """A clean unsigned lockstep run of the paper law: the paper-law half of the session's shared
    `run --compare --law paper` (what `_launch` flies, `run --law paper`)."""
    return flight(*PAPER_COMPARE).expect(0).out / "protocol"


def _heartbeat_burst(ports: set[int], n: int = 5) -> None:
    """`n` forged HEARTBEATs with each member's id (as autopilot and as companion) to every port, within 50 ms."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        for _ in range(n):
            for sid, comp in ((1, 1), (1, 191), (2, 1), (2, 191)):
                c = Codec(sid, comp)
                hb = c.pack(c.mav.heartbeat_encode(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, 0, 0,
                                                   MAV.MAV_STATE_STANDBY, 3))
                for p in ports:
                    s.sendto(hb, ("127.0.0.1", p))
            time.sleep(0.008)


def test_bursts_of_forged_heartbeats_before_and_during_the_flight_change_nothing(unsigned_clean: Path,
                                                                                  tmp_path: Path) -> None:
    out = tmp_path / "burst"
    proc = _launch(out)
    try:
        deadline = time.monotonic() + 60
        while len(ports := run_ports(proc, out)) < 7 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        _heartbeat_burst(ports)  # before the flight: the processes exist, nobody armed yet
        wait_for_frames(proc, out / "sitl_v1.tlog", 500)
        _heartbeat_burst(ports)  # during the flight
    finally:
        code, _, err = _finish(proc)
    assert code == 0, err
    _same_flight(unsigned_clean, out)
    logs = "".join((out / f"{n}.log").read_text() for n in CHILDREN)
    assert "transient sender" in logs and "two systems" not in logs


def test_a_live_duplicate_during_the_flight_is_logged_and_the_flight_goes_on(tmp_path: Path) -> None:
    """Real time x4 (a ~7 s flight): from the first setpoints on, a second system sends 1 Hz HEARTBEATs as
    companion 2 to vehicle 2's port and to companion 1's peer port: both log the duplicate once; every UAV
    arrives; the run exits 0."""
    out = tmp_path / "live"
    proc = _launch(out, "--clock", "realtime", "--speedup", "4")
    try:
        wait_for_frames(proc, out / "sitl_v2.tlog", 200)
        ports = json.loads((out / "ports.json").read_text())
        targets = [("127.0.0.1", ports["vehicles"][1]["port"])]
        c = Codec(2, 191)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            for _ in range(4):
                peer_ports = udp_ports(int(json.loads((out / "pids.json").read_text())["companion_v1"]))
                hb = c.pack(c.mav.heartbeat_encode(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0,
                                                   0, MAV.MAV_STATE_ACTIVE, 3))
                for t in targets + [("127.0.0.1", p) for p in peer_ports]:
                    s.sendto(hb, t)
                time.sleep(1.0)
    finally:
        code, _, err = _finish(proc)
    assert code == 0, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["arrived_all"] and not m["failures"], m["failures"]
    sim = (out / "sitl.log").read_text()
    assert sim.count("simulator: vehicle 2: two systems with system id 2") == 1, sim
    assert "duplicate system id: peer link of companion 1: two systems with system id 2" in \
        (out / "companion_v1.log").read_text()
