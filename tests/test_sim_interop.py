"""Real clients over loopback against `rendezvous sitl --clock realtime`: MAVSDK, MAVProxy, a fuzzer."""

from __future__ import annotations

import asyncio
import math
import random
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
from conftest import free_udp_port
from harness import (
    HOLD_WORD,
    mavproxy_on_gcs_port,
    mavsdk_autopilot,
    need_mavsdk,
    run_mavsdk_on_probed_port,
    stamps_by_type,
    until,
)

from companion.link.codec import Codec
from companion.link.texts import LOCKSTEP_TIMEOUT_TEXT
from companion.link.tlog import read_tlog

if TYPE_CHECKING:
    from conftest import Gcs, SitlProcess

G = 9.81


# ------------------------------------------------------------------------------------ MAVSDK
async def mavsdk_flight(port: int, report: dict[str, float]) -> None:
    """Discover, read telemetry, arm, OFFBOARD attitude climb, stop, land, disarm."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    async with mavsdk_autopilot(f"udpin://127.0.0.1:{port}") as system:
        assert await system.get_system_id() == 1
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        # spawn (3, -4, 0) in the paper frame (north, west, up) is north 3, east 4, down 0 on the wire
        pv = await until(
            tel.position_velocity_ned,
            lambda p: abs(p.position.north_m - 3.0) < 1e-3,
            5.0,
            "position_velocity_ned",
        )
        assert pv.position.east_m == pytest.approx(4.0, abs=1e-3)
        assert pv.position.down_m == pytest.approx(0.0, abs=1e-3)
        att = await until(tel.attitude_euler, lambda a: a.timestamp_us > 0, 5.0, "attitude_euler")
        assert abs(att.roll_deg) < 1e-3 and abs(att.pitch_deg) < 1e-3
        assert abs(att.yaw_deg) < 1e-3
        assert await tel.armed() is False
        await until(tel.flight_mode, lambda m: m == FlightMode.HOLD, 5.0, "flight_mode HOLD")
        await until(tel.health_all_ok, lambda ok: ok is True, 5.0, "health_all_ok")

        await act.arm()
        await until(tel.armed, lambda a: a is True, 3.0, "armed")

        await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.7))
        await off.start()
        await until(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 3.0, "flight_mode OFFBOARD")
        pv = await until(tel.position_velocity_ned, lambda p: p.position.down_m < -1.5, 5.0, "climb to 1.5 m")
        climb = -pv.position.down_m
        v_up = -pv.velocity.down_m_s
        # constant acceleration from rest: v^2 = 2 a h with a = (2 * 0.7 - 1) g = 0.4 g
        accel = v_up * v_up / (2.0 * climb)
        report.update(climb_m=climb, v_up_mps=v_up, accel_mps2=accel)
        assert accel == pytest.approx(0.4 * G, rel=0.03), (climb, v_up)
        att = await tel.attitude_euler()
        assert abs(att.roll_deg) < 0.5 and abs(att.pitch_deg) < 0.5 and abs(att.yaw_deg) < 0.5
        assert abs(pv.position.north_m - 3.0) < 0.05 and abs(pv.position.east_m - 4.0) < 0.05

        await off.stop()
        await until(tel.flight_mode, lambda m: m == FlightMode.HOLD, 3.0, "flight_mode HOLD after stop")
        top = await until(tel.position_velocity_ned, lambda p: abs(p.velocity.down_m_s) < 0.3, 5.0, "braked")
        report["hold_alt_m"] = -top.position.down_m

        await act.land()
        await until(tel.flight_mode, lambda m: m == FlightMode.LAND, 3.0, "flight_mode LAND")
        await until(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 20.0, "landed_state ON_GROUND")
        await act.disarm()
        await until(tel.armed, lambda a: a is False, 3.0, "disarmed")
        pv = await tel.position_velocity_ned()
        assert pv.position.down_m == pytest.approx(0.0, abs=1e-3)


def test_mavsdk_discovers_and_flies_offboard_attitude(sitl: Callable[..., SitlProcess]) -> None:
    """MAVSDK-Python discovers the vehicle, reads telemetry, arms, climbs in OFFBOARD, lands, disarms."""
    need_mavsdk()
    report: dict[str, float] = {}
    run_mavsdk_on_probed_port(sitl, lambda port: mavsdk_flight(port, report), "--clock", "realtime",
                              "--spawn", "3,-4,0")
    print(f"MAVSDK flight: {report}")


async def mavsdk_discover_udpout(port: int) -> None:
    """udpout: MAVSDK sends first (its heartbeat) to the vehicle's port; the vehicle answers the sender."""
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with mavsdk_autopilot(f"udpout://127.0.0.1:{port}") as system:
        tel = TelemetryAsync(system)
        await until(tel.health_all_ok, lambda ok: ok is True, 5.0, "health_all_ok over udpout")


def test_mavsdk_udpout_to_the_vehicle_port(sitl: Callable[..., SitlProcess]) -> None:
    """With no companion port configured, a client that talks first gets the telemetry (reply to sender)."""
    need_mavsdk()
    sim = sitl("--clock", "realtime")
    asyncio.run(asyncio.wait_for(mavsdk_discover_udpout(sim.ports[0]), timeout=30.0))


def _rate_hz(stamps_ms: list[int]) -> tuple[float, int]:
    """(messages per second of simulation time, smallest gap in ms) of a stream's time_boot_ms stamps."""
    gaps = [b - a for a, b in zip(stamps_ms, stamps_ms[1:], strict=False)]
    return 1000.0 * len(gaps) / (stamps_ms[-1] - stamps_ms[0]), min(gaps)


async def mavsdk_set_rates(port: int, listener: socket.socket, report: dict[str, Any]) -> None:
    """MAVSDK sets position and position_velocity_ned to 5 Hz; the listener on the GCS port sees the streams
    before and after, judged by their simulation-time stamps."""
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with mavsdk_autopilot(f"udpin://127.0.0.1:{port}") as system:
        tel = TelemetryAsync(system)
        await until(tel.position_velocity_ned, lambda p: True, 5.0, "position_velocity_ned")
        report["before"] = await asyncio.to_thread(stamps_by_type, listener, 1.0)
        await tel.set_rate_position_velocity_ned(5.0)  # raises unless the vehicle ACKs ACCEPTED
        await tel.set_rate_position(5.0)
        after = await asyncio.to_thread(stamps_by_type, listener, 3.0)
        # what was queued or in flight before the vehicle took the new intervals (a loaded machine: tens of ms)
        # is not the new stream: judged from 300 ms of simulation time after the first stamp on
        t0 = min(t for stamps in after.values() for t in stamps)
        report["after"] = {k: [t for t in stamps if t >= t0 + 300] for k, stamps in after.items()}
        pv = await until(tel.position_velocity_ned, lambda p: True, 2.0, "position_velocity_ned at 5 Hz")
        report["down_m"] = pv.position.down_m


def test_mavsdk_set_rate_changes_the_stream_rates(sitl: Callable[..., SitlProcess]) -> None:
    """MAVSDK `set_rate_position_velocity_ned(5)` / `set_rate_position(5)` (SET_MESSAGE_INTERVAL of
    LOCAL_POSITION_NED / GLOBAL_POSITION_INT, 200000 us) give 5 Hz streams in simulation time, from 50 Hz;
    ATTITUDE keeps 50 Hz. Rates are judged by the messages' time_boot_ms, not by when they arrived."""
    need_mavsdk()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    report: dict[str, Any] = {}
    try:
        run_mavsdk_on_probed_port(sitl, lambda port: mavsdk_set_rates(port, listener, report), "--clock", "realtime",
                                  "--gcs-port", str(listener.getsockname()[1]))
    finally:
        listener.close()
    before, after = report["before"], report["after"]
    rates = {when: {k: _rate_hz(report[when][k]) for k in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE")}
             for when in ("before", "after")}
    print(f"MAVSDK set_rate: {rates}")
    assert len(before["LOCAL_POSITION_NED"]) > 20 and len(after["LOCAL_POSITION_NED"]) >= 10
    for kind in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        hz, min_gap = rates["before"][kind]
        assert 45.0 <= hz <= 50.5 and min_gap == 20, (kind, rates["before"])
        hz, min_gap = rates["after"][kind]
        assert 4.5 <= hz <= 5.05 and min_gap == 200, (kind, rates["after"])  # a lost datagram only lowers it
    hz, min_gap = rates["after"]["ATTITUDE"]
    assert 45.0 <= hz <= 50.5 and min_gap == 20
    assert report["down_m"] == pytest.approx(0.0, abs=1e-3)


# ---------------------------------------------------------------------------------- MAVProxy
def test_mavproxy_connects_and_shows_the_mode(
    sitl: Callable[..., SitlProcess], tmp_path: Path, gcs: Gcs
) -> None:
    """MAVProxy connects on the GCS port, loads parameters, arms, and shows HOLD (as LOITER) then OFFBOARD."""
    with (mavproxy_on_gcs_port(sitl, tmp_path, "--clock", "realtime") as (sim, proc, out),
          socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock):
        out.wait_for("Mode LOITER", 5.0)  # pymavlink names PX4's AUTO/LOITER (Hold) "LOITER"
        out.wait_for("Received 3 parameters", 10.0)  # FTP NAKed, PARAM_REQUEST_LIST fallback
        assert proc.stdin is not None
        proc.stdin.write(b"arm throttle\n")
        proc.stdin.flush()
        out.wait_for("COMPONENT_ARM_DISARM: ACCEPTED", 5.0)
        out.wait_for("ARMED", 5.0)
        # a companion streams setpoints on the vehicle port and switches to OFFBOARD; MAVProxy sees the mode
        sock.bind(("127.0.0.1", 0))
        gcs = type(gcs)(system_id=1, component_id=191)
        vehicle = ("127.0.0.1", sim.ports[0])
        for _ in range(10):
            sock.sendto(gcs.setpoint(thrust=0.3), vehicle)
            time.sleep(0.02)
        sock.sendto(gcs.command(176, 129, 6, 0), vehicle)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any("Mode OFFBOARD" in ln for ln in out.lines):
            sock.sendto(gcs.setpoint(thrust=0.3), vehicle)
            time.sleep(0.05)
        out.wait_for("Mode OFFBOARD", 0.1)


# ------------------------------------------------------------------------------------ fuzzing
def fuzz_datagrams(rng: random.Random, gcs: Gcs) -> list[bytes]:
    """One round of malformed input: junk, truncated frames, bad CRC, other systems, empty, oversized."""
    good = gcs.command(400, 1, 0)
    setpoint = gcs.setpoint(thrust=1.0)
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x5A
    corrupt = bytearray(setpoint)
    corrupt[12] ^= 0x01
    return [
        bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))),
        b"\xfd" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 60))),
        b"\xfe" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 60))),
        good[: rng.randrange(1, len(good))],
        setpoint[: rng.randrange(1, len(setpoint))],
        bytes(bad_crc),
        bytes(corrupt),
        gcs.command(400, 1, 0, target=2),  # valid frames for another system
        gcs.setpoint(thrust=1.0, target=2),
        gcs.command(176, 129, 6, 0, target=7),
        gcs.setpoint(q=(math.nan, 0.0, 0.0, 0.0), thrust=0.6),  # NaN / inf / huge setpoints: rejected
        gcs.setpoint(thrust=math.inf),
        gcs.setpoint(q=(1e30, 1e30, 0.0, 0.0), thrust=0.6),
        b"",
        bytes(rng.randrange(256) for _ in range(8000)),
    ]


def _sent_heartbeat_stamps_s(tlog: Path) -> list[float]:
    """When the simulator sent vehicle 1's HEARTBEATs, by its own tlog stamps (not by when we received them)."""
    codec = Codec(255, 0)
    return [us / 1e6 for us, frame in read_tlog(tlog)[0] for m in codec.parse(frame)
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]


def test_fuzz_keeps_heartbeat_rate_and_state(sitl: Callable[..., SitlProcess], gcs: Gcs, tmp_path: Path) -> None:
    """A bounded stream of malformed datagrams: 1 Hz heartbeat (+-20 %, judged by the simulator's own send stamps
    in its tlog, so our receiving thread's scheduling cannot decide it) and state unchanged, drops counted."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(0.05)
    try:
        sim = sitl("--clock", "realtime", "--base-port", str(listener.getsockname()[1]), "--log-dir", str(tmp_path))
        vehicle = ("127.0.0.1", sim.ports[0])
        stop = threading.Event()
        sent = [0]

        accepted_acks = [0]

        def fuzz() -> None:
            rng = random.Random(11)
            ack_codec = Codec(255, 0)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.setblocking(False)
                while not stop.is_set() and sent[0] < 40000:
                    for d in fuzz_datagrams(rng, gcs):
                        s.sendto(d, vehicle)
                        sent[0] += 1
                    time.sleep(0.002)
                    while True:  # whatever the vehicle answers the fuzzer: no command may be accepted
                        try:
                            reply = s.recv(65535)
                        except BlockingIOError:
                            break
                        accepted_acks[0] += sum(m.get_type() == "COMMAND_ACK" and m.result == 0
                                                for m in ack_codec.parse(reply))

        beats: list[float] = []
        status: list[Any] = []
        positions: list[Any] = []
        rx = gcs
        baseline_errors = None
        t_start = time.monotonic()
        fuzzer = threading.Thread(target=fuzz, daemon=True)
        fuzz_window = (1.5, 7.5)  # fuzz from 1.5 s to 7.5 s after the first heartbeat
        t0: float | None = None
        while time.monotonic() - t_start < 15.0:
            try:
                data, _ = listener.recvfrom(65535)
            except TimeoutError:
                data = b""
            now = time.monotonic()
            for m in rx.parse(data):
                if m.get_srcSystem() != 1:
                    continue
                kind = m.get_type()
                if kind == "HEARTBEAT":
                    beats.append(now)
                    status.append((m.base_mode, m.custom_mode))
                    if t0 is None:
                        t0 = now
                elif kind == "SYS_STATUS" and t0 is not None:
                    if baseline_errors is None:
                        baseline_errors = m.errors_comm
                    status.append(("errors", m.errors_comm))
                elif kind == "LOCAL_POSITION_NED" and t0 is not None:
                    positions.append((now - t0, m.x, m.y, m.z))
            if t0 is not None:
                el = now - t0
                if el >= fuzz_window[0] and not fuzzer.is_alive() and not stop.is_set():
                    fuzzer.start()
                if el >= fuzz_window[1] and not stop.is_set():
                    stop.set()
                    fuzzer.join(timeout=5.0)
                if el >= fuzz_window[1] + 1.5:
                    break
        assert t0 is not None, "no heartbeat from the simulator"
        assert stop.is_set(), "the fuzz window never closed"
        n_sent = sent[0]
        assert n_sent > 5000, n_sent
        during = [b - t0 for b in beats if fuzz_window[0] <= b - t0 <= fuzz_window[1] + 1.0]
        assert sim.proc.poll() is None
        sim.proc.terminate()
        assert sim.proc.wait(timeout=10.0) == 0  # its tlog is flushed and closed
        sent_beats = _sent_heartbeat_stamps_s(tmp_path / "sitl_v1.tlog")
        gaps = [b - a for a, b in zip(sent_beats, sent_beats[1:], strict=False)]
        rate = (len(sent_beats) - 1) / (sent_beats[-1] - sent_beats[0])
        print(
            f"fuzz: {n_sent} datagrams in {fuzz_window[1] - fuzz_window[0]:.1f} s; "
            f"heartbeat rate {rate:.3f} Hz, "
            f"gaps {min(gaps):.3f}..{max(gaps):.3f} s; beats during fuzz {len(during)}"
        )
        assert accepted_acks[0] == 0
        assert 0.8 <= rate <= 1.2
        assert all(0.8 <= g <= 1.2 for g in gaps), gaps
        assert len(during) >= 6
        modes = {s for s in status if s[0] != "errors"}
        assert all(not (bm & 0x80) and cm == HOLD_WORD for bm, cm in modes), modes  # never armed, still HOLD
        errors = [e for k, e in status if k == "errors"]
        assert errors and baseline_errors is not None
        # every malformed datagram counted (a few may be lost in the kernel); errors_comm saturates at 65535
        assert errors[-1] - baseline_errors >= min(0.9 * n_sent, 65535 - baseline_errors), (
            errors[-1],
            n_sent,
        )
        # telemetry kept flowing at ~50 Hz through the fuzz and the vehicle never moved
        in_fuzz = [p for p in positions if fuzz_window[0] <= p[0] <= fuzz_window[1]]
        assert len(in_fuzz) >= 0.8 * 50 * (fuzz_window[1] - fuzz_window[0])
        assert all(p[1] == 0.0 and p[2] == 0.0 and p[3] == 0.0 for p in positions)
    finally:
        listener.close()


# ------------------------------------------------------------------------------ lockstep over UDP
def test_lockstep_over_udp_runs_as_fast_as_the_companion(sitl: Callable[..., SitlProcess], gcs: Gcs) -> None:
    """Lockstep: one 20 ms tick per stamped setpoint (faster than real time), a bounded freeze when silent."""
    lis = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lis.bind(("127.0.0.1", 0))
    lis.settimeout(0.01)
    try:
        base = lis.getsockname()[1]
        sim = sitl("--clock", "lockstep", "--vehicles", "2", "--base-port", str(base), "--lockstep-timeout", "0.5")
        assert [v["system_id"] for v in sim.info["vehicles"]] == [1, 2]
        vehicle = ("127.0.0.1", sim.ports[0])
        t0 = time.monotonic()
        samples: list[tuple[float, int]] = []
        timeouts: list[float] = []  # sim time of each "lockstep timeout" STATUSTEXT
        answer_until = 1.0
        while time.monotonic() - t0 < answer_until + 1.2:
            try:
                data, _ = lis.recvfrom(65535)
            except TimeoutError:
                continue
            for m in gcs.parse(data):
                if m.get_type() == "STATUSTEXT" and m.text.startswith(LOCKSTEP_TIMEOUT_TEXT):
                    timeouts.append(float(m.text.split("t=")[1]))
                if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1:
                    now = time.monotonic() - t0
                    samples.append((now, m.time_boot_ms))
                    if now < answer_until:
                        lis.sendto(gcs.setpoint(thrust=0.5, time_ms=m.time_boot_ms), vehicle)
        answered = [ms for t, ms in samples if t < answer_until]
        steps = [b - a for a, b in zip(answered, answered[1:], strict=False)]
        assert len(answered) > 100 and steps.count(20) >= 0.95 * len(steps), steps[:50]
        sim_at_stop = answered[-1] / 1000.0
        assert sim_at_stop > 2.0 * answer_until  # faster than real time
        # after the companion falls silent: frozen for the 0.5 s bounded wait (a wait can only get longer under
        # load, so "not before 0.4 s" cannot flake), announced once as a lockstep timeout at the frozen tick,
        # then wall-clock pacing
        after = [(t, ms / 1000.0) for t, ms in samples if t >= answer_until]
        frozen = [s for t, s in after if t < answer_until + 0.4]
        assert frozen and max(frozen) - sim_at_stop <= 0.04
        assert len(timeouts) == 1 and abs(timeouts[0] - sim_at_stop) <= 0.04, (timeouts, sim_at_stop)
        resumed = [s for t, s in after if t > answer_until + 0.9]
        assert resumed and max(resumed) > max(frozen)
        # SIGTERM stops the simulator cleanly
        sim.proc.terminate()
        assert sim.proc.wait(timeout=5.0) == 0
    finally:
        lis.close()


# ------------------------------------------------------------------------------ `rendezvous sitl` flags
def _mission_file(tmp_path: Path, **changes: Any) -> Path:
    """The embedded paper mission (2 vehicles) with some fields changed, written as TOML."""
    from dataclasses import replace

    from mission.spec.schema import load, to_toml

    p = tmp_path / "mission.toml"
    p.write_text(to_toml(replace(load(None), **changes)))
    return p


def _sitl_fails(*args: str) -> tuple[int, list[str]]:
    """Run `rendezvous sitl` expecting it to refuse at once: (exit code, stderr lines)."""
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sitl", "--local-port", "0", *args],
                          capture_output=True, text=True, timeout=30.0, cwd=Path(__file__).resolve().parent.parent)
    return proc.returncode, proc.stderr.strip().splitlines()


def _signed_key(tmp_path: Path, mode: int = 0o600) -> tuple[Path, bytes]:
    """A fresh signing key file with permissions `mode`, and its secret."""
    from companion.link.keys import keygen, load_key

    p = keygen(tmp_path / "fleet.key")
    secret = load_key(p)
    p.chmod(mode)
    return p, secret


def test_sitl_with_a_mission_takes_explicit_ports_clock_and_speedup(
    sitl: Callable[..., SitlProcess], tmp_path: Path, gcs: Gcs
) -> None:
    """`sitl --mission M` (a lockstep mission) with --base-port, --gcs-port, --clock realtime and --speedup 2: the
    flags win. Both vehicles send to companion ports base+i and to the GCS port; simulation time runs at twice the
    simulator's own wall clock (its tlog stamps) even while a companion answers every tick (lockstep would race)."""
    mission = _mission_file(tmp_path, clock="lockstep", speedup=1.0)
    lis = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lis.bind(("127.0.0.1", 0))
    lis.settimeout(0.05)
    base = free_udp_port()
    try:
        gcs_port = lis.getsockname()[1]
        sim = sitl("--mission", str(mission), "--base-port", str(base), "--gcs-port", str(gcs_port),
                   "--clock", "realtime", "--speedup", "2", "--log-dir", str(tmp_path))
        targets = [sorted(tuple(t) for t in v["targets"]) for v in sim.info["vehicles"]]
        assert targets == [sorted([("127.0.0.1", base + i), ("127.0.0.1", gcs_port)]) for i in range(2)]
        seen: set[int] = set()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            try:
                data, _ = lis.recvfrom(65535)
            except TimeoutError:
                continue
            for m in gcs.parse(data):
                seen.add(m.get_srcSystem())
                if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 1:
                    lis.sendto(gcs.setpoint(thrust=0.5, time_ms=m.time_boot_ms), ("127.0.0.1", sim.ports[0]))
        assert seen == {1, 2}
    finally:
        lis.close()
    sim.proc.terminate()
    assert sim.proc.wait(timeout=10.0) == 0
    codec = Codec(255, 0)
    samples = [(us / 1e6, m.time_boot_ms / 1e3) for us, f in read_tlog(tmp_path / "sitl_v1.tlog")[0]
               for m in codec.parse(f) if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > 0]
    (w0, s0), (w1, s1) = samples[0], samples[-1]
    assert w1 - w0 > 1.0 and (s1 - s0) / (w1 - w0) == pytest.approx(2.0, rel=0.2), samples[::25]


def test_sitl_flags_that_contradict_the_mission_are_refused(sitl: Callable[..., SitlProcess], tmp_path: Path) -> None:
    """--vehicles equal to the mission's count is accepted; any other is one line of error and exit 2, as are a
    --spawn count that does not match and a --lockstep-timeout not longer than the mission's peer wait."""
    mission = _mission_file(tmp_path)
    code, err = _sitl_fails("--mission", str(mission), "--vehicles", "3")
    assert (code, err) == (2, ["error: --vehicles 3 contradicts the mission's 2 vehicles"])
    code, err = _sitl_fails("--mission", str(mission), "--spawn", "1,2,3")
    assert code == 2 and len(err) == 1 and err[0].startswith("error: --spawn given 1 times"), err
    code, err = _sitl_fails("--mission", str(mission), "--lockstep-timeout", "0.5")  # the mission's peer wait: 1 s
    assert code == 2 and len(err) == 1 and err[0].startswith("error: --lockstep-timeout 0.5 contradicts"), err
    sim = sitl("--mission", str(mission), "--vehicles", "2", "--spawn", "1,2,0", "--spawn", "3,4,0")
    assert [v["system_id"] for v in sim.info["vehicles"]] == [1, 2]


def _signed_exchange(sim: SitlProcess, secret: bytes, lis: socket.socket,
                     unsigned: Gcs) -> tuple[list[bool], list[int]]:
    """Listen to vehicle 1 for 1.5 s while an unsigned and then a signed client ask it to arm: (whether each frame
    it sent was signed and verifies, the ARM results it sent back)."""
    from companion.link import frame
    from companion.link.signing import Verifier

    signed_gcs = Codec(245, 190, secret, clock=time.time)
    vehicle = ("127.0.0.1", sim.ports[0])
    ok: list[bool] = []
    results: list[int] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as client:
        client.bind(("127.0.0.1", 0))
        socks = {lis: Verifier(secret, time.time), client: Verifier(secret, time.time)}  # each sees every frame
        for sock in socks:
            sock.settimeout(0.02)
        client.sendto(unsigned.command(400, 1, 0), vehicle)
        deadline, asked = time.monotonic() + 1.5, False
        while time.monotonic() < deadline:
            if not asked and time.monotonic() > deadline - 1.0:
                client.sendto(signed_gcs.pack(signed_gcs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)),
                              vehicle)
                asked = True
            for sock, verifier in socks.items():
                try:
                    data, _ = sock.recvfrom(65535)
                except TimeoutError:
                    continue
                for f in frame.split(data):
                    ok.append(frame.header(f).signed and verifier.check(f) is None)
                if sock is client:
                    results += [m.result for m in signed_gcs.parse(data) if m.get_type() == "COMMAND_ACK"]
    return ok, results


@pytest.mark.parametrize("with_mission", [False, True])
def test_sitl_key_signs_every_link(sitl: Callable[..., SitlProcess], tmp_path: Path, gcs: Gcs,
                                  with_mission: bool) -> None:
    """`sitl --key K` (with or without a mission): every frame the vehicle sends, to the GCS port and in reply, is
    signed with K; an unsigned ARM is dropped (no ACK), a signed one is ACCEPTED."""
    key, secret = _signed_key(tmp_path)
    lis = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lis.bind(("127.0.0.1", 0))
    try:
        extra = ("--mission", str(_mission_file(tmp_path, clock="realtime"))) if with_mission else ()
        sim = sitl(*extra, "--key", str(key), "--clock", "realtime", "--gcs-port", str(lis.getsockname()[1]))
        ok, results = _signed_exchange(sim, secret, lis, gcs)
    finally:
        lis.close()
    assert len(ok) > 50 and all(ok), ok.count(False)
    assert results == [0]  # the signed ARM only (MAV_RESULT_ACCEPTED), answered signed


def test_sitl_refuses_a_key_others_can_read(tmp_path: Path) -> None:
    """A key file with lax permissions: one line of error and exit 2, with or without a mission."""
    key, _ = _signed_key(tmp_path, mode=0o644)
    for extra in ((), ("--mission", str(_mission_file(tmp_path)))):
        code, err = _sitl_fails(*extra, "--key", str(key))
        assert code == 2 and len(err) == 1 and "readable by others" in err[0] and err[0].startswith("error: "), err
