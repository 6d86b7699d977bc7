"""Hostile input against running processes, and an impaired vehicle link."""

from __future__ import annotations

import json
import math
import os
import random
import socket
import subprocess
import sys
import time

from conftest import wait_json
from harness import kill_if_running
from pymavlink.dialects.v20 import common as mavlink2

from companion.clock import wire_ms
from companion.link.codec import Codec

PY = [sys.executable, "-m", "mission.cli"]


def _hostile(rng: random.Random) -> bytes:
    """Random bytes, truncated frames, bad CRC, NaN/negative/huge distances, plausible distances stamped far in
    the future (the far-future stamp lockout), distances from strangers, a forced disarm."""
    peer = mavlink2.MAVLink(None, srcSystem=2, srcComponent=191)
    stranger = mavlink2.MAVLink(None, srcSystem=9, srcComponent=191)
    kind = rng.randrange(7)
    if kind == 6:  # stamps are UTC (the realtime simulator's is the wall's): 1000 s + ahead is always beyond the
        # companion's 0.5 s admission window
        ahead_ms = round(time.time() * 1000) + 1_000_000 + rng.randrange(10**6)
        return bytes(peer.named_value_float_encode(wire_ms(ahead_ms), b"rho", 0.5).pack(peer))
    if kind == 0:
        return rng.randbytes(rng.randrange(1, 280))
    good = bytes(peer.named_value_float_encode(rng.randrange(10**6), b"rho",
                                               rng.choice([float("nan"), float("inf"), -1.0, 1e30])).pack(peer))
    if kind == 1:
        return good
    if kind == 2:
        return good[: rng.randrange(1, len(good))]
    if kind == 3:
        bad = bytearray(good)
        bad[-1] ^= 0xFF
        return bytes(bad)
    if kind == 4:
        return bytes(stranger.named_value_float_encode(rng.randrange(10**6), b"rho", 0.5).pack(stranger))
    cmd = bytes(peer.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(peer))  # forced disarm
    return cmd


def test_running_companion_survives_fuzz_and_keeps_flying(tmp_path):
    """A bounded fuzz at a flying companion's vehicle and peer sockets: it keeps streaming setpoints at the
    control rate, its vehicle stays in OFFBOARD, nothing hostile is accepted, and the drops are counted."""
    mission = tmp_path / "m.toml"
    # the paper law: with every peer absent K_r is exactly 1, so any accepted forgery would show in K_r
    mission.write_text('[mission]\nstart_s = 1.0\n[clock]\nmode = "realtime"\n[rendezvous]\nlaw = "paper"\n'
                       '[[vehicles]]\nid = 1\nstart_m = [15.0, 0.0, 1.0]\naltitude_m = 1.0\n'
                       '[[vehicles]]\nid = 2\nstart_m = [0.0, 15.0, 1.0]\naltitude_m = 1.5\n')
    procs = []
    mon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mon.bind(("127.0.0.1", 0))
    mon.settimeout(0.1)
    fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fuzz.bind(("127.0.0.1", 0))
    try:
        sim = subprocess.Popen(PY + ["sitl", "--mission", str(mission), "--ports-file", str(tmp_path / "s.json")],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        procs.append(sim)
        vport = wait_json(tmp_path / "s.json", sim)["vehicles"][0]["port"]
        comp = subprocess.Popen(PY + ["companion", "--mission", str(mission), "--id", "1", "--vehicle",
                                      f"udpout://127.0.0.1:{vport}", "--listen", "127.0.0.1:0", "--ports-file",
                                      str(tmp_path / "c.json"), "--monitor", f"127.0.0.1:{mon.getsockname()[1]}"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(comp)
        cports = wait_json(tmp_path / "c.json", comp)
        codec = Codec(255, 0)

        kr_values: list[float] = []

        def rho_rate(seconds: float) -> tuple[int, list[str]]:
            n, texts = 0, []
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                try:
                    data = mon.recv(65535)
                except TimeoutError:
                    continue
                for m in codec.parse(data):
                    if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "kr":
                        n += 1
                        kr_values.append(m.value)
                    elif m.get_type() == "STATUSTEXT":
                        texts.append(m.text)
            return n, texts

        deadline = time.monotonic() + 20
        while "v1 FLYING" not in rho_rate(0.5)[1]:
            assert time.monotonic() < deadline
        rng = random.Random(5)
        sent = 0
        t_end = time.monotonic() + 3.0
        kr_ticks = 0
        texts: list[str] = []
        while time.monotonic() < t_end:
            for port in (cports["vehicle"], cports["peers"]):
                fuzz.sendto(_hostile(rng), ("127.0.0.1", port))
                sent += 1
            if sent % 40 == 0:
                n, tx = rho_rate(0.01)
                kr_ticks += n
                texts += tx
            time.sleep(0.0005)
        n, tx = rho_rate(1.0)
        kr_ticks += n
        texts += tx
        assert sent > 2000
        assert kr_ticks >= 0.8 * 50 * 4.0  # the control loop kept its 50 Hz through the fuzz
        assert not any(t in texts for t in ("v1 INTERRUPTED", "v1 LINK_LOST", "v1 STREAMING"))
        comp.terminate()
        _, err = comp.communicate(timeout=10)
        summary = err.strip().splitlines()[-1]
        assert "phase FLYING" in summary or "phase ARRIVED" in summary
        for reason in ("bad_distance", "unknown_sender", "implausible_distance", "future_stamp"):
            assert reason in summary, summary
        # peer 2 never flew: whatever claimed to be it was refused, so the table stayed empty and K_r stayed at
        # exactly 1 (every peer absent) on every tick before, during and after the fuzz
        assert summary.endswith("peers held none"), summary
        assert kr_values and set(kr_values) == {1.0}, sorted(set(kr_values))[:5]
    finally:
        kill_if_running(*procs)
        mon.close()
        fuzz.close()


def test_impaired_vehicle_link_still_arrives(realtime_flights):
    """Loss, delay, jitter and duplication on both directions of every vehicle link (real time x2, flown by
    tests/realtime.py beside the other real-time flights): the relay really impaired the traffic (its counters
    match the seeded rates) and the UAVs still arrive together.

    Measured here: ~5800 datagrams through the relay, 5.6 % lost, 2.6 % duplicated; spread at 0.1 m 246 and
    268 ms in two runs (0.0 ms without impairment: the 10 ms + 3 ms jitter delay costs it, loss and dup alone
    cost < 2 ms), so the bound is 0.5 s; rates within 4 binomial sigmas of the settings."""
    proc, out = realtime_flights.get("impaired_vehicle_link")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["arrived_all"]
    assert os.path.getsize(out / "sitl_v1.tlog") > 0
    c = m["impairment"]["vehicle"]
    n = c["submitted"]
    assert n > 2000  # both directions of both links, ~28 s at 50 Hz, flowed through the relay
    assert abs(c["dropped"] / n - 0.05) <= 4 * math.sqrt(0.05 * 0.95 / n), c
    kept = n - c["dropped"]
    assert abs(c["duplicated"] / kept - 0.02) <= 4 * math.sqrt(0.02 * 0.98 / kept), c
    assert m["spread_s"]["0.1"] <= 0.5, m["spread_s"]
