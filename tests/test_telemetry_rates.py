"""Telemetry at the rates a real autopilot streams: every message on its own simulation-time grid, faster than the
control period down to the physics step (simlink/endpoint/telemetry.py), in lockstep and real time, in memory and
over loopback (pymavlink frames on a raw socket; MAVSDK's `set_rate_attitude_euler`)."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pytest
from conftest import Gcs
from harness import (
    ACCEPTED,
    GET_INTERVAL,
    LPN,
    SET_INTERVAL,
    mavsdk_autopilot,
    run_mavsdk_on_probed_port,
    stamps_by_type,
)
from pymavlink.dialects.v20 import common as mav

from companion.link.codec import Codec
from simlink.endpoint.telemetry import NEVER
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore
from simlink.environment.weather import Gust, WindSpec
from simlink.physics.drag import Drag
from simlink.world import MAX_DATAGRAM, ClockConfig, World

if TYPE_CHECKING:
    from conftest import SitlProcess

ATT = mav.MAVLINK_MSG_ID_ATTITUDE
GPI = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ATQ = mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
ME = ("127.0.0.1", 5000)


def command(v: VehicleCore, gcs: Gcs, cmd: int, *params: float) -> list[Any]:
    """One COMMAND_LONG to the vehicle now; the messages it queued in reply (the ACK last)."""
    v.receive(gcs.command(cmd, *params), ME, v.time_s)
    return [m for data, _ in v.take_outbox() for m in gcs.parse(data)]


def set_interval(v: VehicleCore, gcs: Gcs, msg_id: int, interval_us: float) -> Any:
    """SET_MESSAGE_INTERVAL; its COMMAND_ACK."""
    (ack,) = command(v, gcs, SET_INTERVAL, msg_id, interval_us)
    assert ack.get_type() == "COMMAND_ACK" and ack.command == SET_INTERVAL
    return ack


def get_interval(v: VehicleCore, gcs: Gcs, msg_id: int) -> int:
    """GET_MESSAGE_INTERVAL: the MESSAGE_INTERVAL's interval_us (ACCEPTED)."""
    reply, ack = command(v, gcs, GET_INTERVAL, msg_id)
    assert reply.get_type() == "MESSAGE_INTERVAL" and reply.message_id == msg_id and ack.result == ACCEPTED
    return reply.interval_us


def stream(v: VehicleCore, gcs: Gcs, periods: int, period_s: float = 0.02) -> list[list[Any]]:
    """The sample at the vehicle's time, then `periods` times: advance a period, sample (as the World does); the
    decoded messages of each sample's frames."""
    out = []
    for k in range(periods + 1):
        if k:
            v.advance(period_s)
        out.append([m for f in v.telemetry_frames() for m in gcs.parse(f)])
    return out


def stamps(samples: list[list[Any]], kind: str) -> list[int]:
    return [m.time_boot_ms for s in samples for m in s if m.get_type() == kind]


def in_window(ts: list[int], start_ms: int, span_ms: int = 2000) -> list[int]:
    return [t for t in ts if start_ms <= t < start_ms + span_ms]


def on_grid(ts: list[int], interval_us: int, step_ms: int = 1) -> bool:
    """Every stamp is the first physics tick (1 ms) at or after anchor + k * interval, anchor the first stamp."""
    a = ts[0]
    return all(t == a + step_ms * math.ceil(round((t - a) * 1000 / interval_us) * interval_us / (1000 * step_ms)
                                             - 1e-9) for t in ts)


# ------------------------------------------------------------------------------------------- in memory
def test_attitude_at_4000_us_arrives_at_250_hz(gcs: Gcs) -> None:
    """ATTITUDE at 4000 us: 500 in 2 s of simulation time by time_boot_ms, 4 ms apart, each carrying the state at
    its own instant; GET_MESSAGE_INTERVAL reports 4000; the sample keeps LOCAL_POSITION_NED last, once."""
    v = VehicleCore(VehicleConfig())
    ack = set_interval(v, gcs, ATT, 4000)
    assert (ack.result, ack.result_param2) == (ACCEPTED, 0)
    assert get_interval(v, gcs, ATT) == 4000
    samples = stream(v, gcs, 110)
    att = stamps(samples, "ATTITUDE")
    assert len(in_window(att, 0)) == 500 and len(in_window(att, 123)) == 500
    assert {b - a for a, b in zip(att, att[1:], strict=False)} == {4}
    for s in samples:
        assert s[-1].get_type() == "LOCAL_POSITION_NED"
        assert [m.get_type() for m in s].count("LOCAL_POSITION_NED") == 1
    assert stamps(samples, "LOCAL_POSITION_NED") == list(range(0, 2201, 20))  # the control rate untouched


def test_local_position_at_33333_us_is_30_hz_on_its_own_grid(gcs: Gcs) -> None:
    """LOCAL_POSITION_NED at 33333 us: 60 in 2 s, at anchor + ceil(k * 33.333 ms) (between the 20 ms samples),
    GET_MESSAGE_INTERVAL 33333; an interval above the sample period but off its grid is met exactly too."""
    v = VehicleCore(VehicleConfig())
    assert set_interval(v, gcs, LPN, 33333).result == ACCEPTED
    assert set_interval(v, gcs, ATT, 30000).result == ACCEPTED
    samples = stream(v, gcs, 150)
    lpn = stamps(samples, "LOCAL_POSITION_NED")
    assert lpn[:7] == [0, 34, 67, 100, 134, 167, 200]
    assert len(in_window(lpn, 0)) == 60 and len(in_window(lpn, 517)) in (59, 60, 61)
    assert on_grid(lpn, 33333) and {b - a for a, b in zip(lpn, lpn[1:], strict=False)} == {33, 34}
    att = stamps(samples, "ATTITUDE")
    assert att == list(range(0, 3001, 30))  # every 30 ms, not "at most one per 20 ms sample"
    assert get_interval(v, gcs, LPN) == 33333 and get_interval(v, gcs, ATT) == 30000


def test_a_message_between_samples_carries_the_state_and_stamp_of_its_instant(gcs: Gcs) -> None:
    """The values of a message due between two samples are the state at its own physics tick: a twin vehicle
    integrated 1 ms at a time, sampled at that tick, gives the same LOCAL_POSITION_NED bit for bit."""
    cfg = VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 3.0))
    v, twin = VehicleCore(cfg), VehicleCore(cfg)
    for u in (v, twin):
        u.receive(gcs.setpoint(roll=0.3, pitch=-0.2, thrust=0.7), ME, 0.0)
        command(u, gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
        command(u, gcs, mav.MAV_CMD_DO_SET_MODE, 129, 6, 0)
    set_interval(v, gcs, LPN, 33333)
    msgs = [m for s in stream(v, gcs, 15) for m in s if m.get_type() == "LOCAL_POSITION_NED"]
    want = {}
    for tick in range(301):
        if tick:
            twin.advance(0.001)
        want[twin.time_boot_ms] = [m for f in twin.telemetry_frames() for m in gcs.parse(f)
                                   if m.get_type() == "LOCAL_POSITION_NED"][0]
    assert len(msgs) == 10 and msgs[1].time_boot_ms == 34
    for m in msgs:
        w = want[m.time_boot_ms]
        assert (m.x, m.y, m.z, m.vx, m.vy, m.vz) == (w.x, w.y, w.z, w.vx, w.vy, w.vz)
    assert msgs[-1].vx != msgs[-2].vx  # it is moving: the instants matter


def test_an_interval_below_the_physics_step_is_capped_and_reported(gcs: Gcs) -> None:
    """Below the 1 ms physics step (nothing changes between two ticks) the interval is capped to it: ACCEPTED
    with the capped interval in the ACK's result_param2, GET_MESSAGE_INTERVAL reports it, and it is what is sent;
    an interval taken as asked leaves result_param2 0 (the ACK's bytes unchanged)."""
    v = VehicleCore(VehicleConfig())
    for asked in (300, 1, 999.4, 0.2):
        ack = set_interval(v, gcs, GPI, asked)
        assert (ack.result, ack.result_param2) == (ACCEPTED, 1000), asked
        assert get_interval(v, gcs, GPI) == 1000
    ack = set_interval(v, gcs, GPI, 1000)
    assert (ack.result, ack.result_param2) == (ACCEPTED, 0)
    gpi = stamps(stream(v, gcs, 10), "GLOBAL_POSITION_INT")
    assert gpi == list(range(0, 201))
    # on a 250 Hz physics clock the floor is 4000 us
    slow = VehicleCore(VehicleConfig(physics_rate_hz=250.0, attitude_rate_hz=250.0))
    assert set_interval(slow, gcs, ATT, 1000).result_param2 == 4000 and get_interval(slow, gcs, ATT) == 4000
    assert stamps(stream(slow, gcs, 10), "ATTITUDE") == list(range(0, 201, 4))


def test_refusals_and_defaults_keep_their_acks(gcs: Gcs) -> None:
    """-1, 0 and refusals carry no result_param2; 0 restores the default, and GET reports the sample period."""
    v = VehicleCore(VehicleConfig())
    for params, result in (((ATT, -1), ACCEPTED), ((ATT, 0), ACCEPTED), ((ATT, -5), mav.MAV_RESULT_DENIED),
                           ((mav.MAVLINK_MSG_ID_HEARTBEAT, 100), mav.MAV_RESULT_DENIED),
                           ((9999, 100), mav.MAV_RESULT_UNSUPPORTED)):
        ack = set_interval(v, gcs, *params)
        assert (ack.result, ack.result_param2) == (result, 0), params
    assert get_interval(v, gcs, ATT) == 20000 and v.telemetry.next_due_us == NEVER


def fly(v: VehicleCore, gcs: Gcs, ticks: int) -> list[tuple[float, ...]]:
    """Arm, OFFBOARD (GUIDED_NOGPS for ArduCopter), varying setpoints with a gap (the failsafe), a descent; the
    state after every period."""
    ardu = v.cfg.autopilot == "ardupilot"
    if ardu:
        v.receive(gcs.frame(gcs.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, 9)), ME, v.time_s)
    v.receive(gcs.setpoint(thrust=0.5), ME, v.time_s)
    command(v, gcs, mav.MAV_CMD_DO_SET_MODE, 1, 20 if ardu else 6, 0)
    command(v, gcs, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    command(v, gcs, mav.MAV_CMD_DO_SET_MODE, 129, 20 if ardu else 6, 0)
    states = []
    for k in range(ticks):
        if not 150 <= k < 230:
            v.receive(gcs.setpoint(roll=0.2 * math.sin(0.05 * k), pitch=-0.1, thrust=0.62 if k < 300 else 0.2,
                                   time_ms=v.time_boot_ms), ME, v.time_s)
        v.advance(0.02)
        v.telemetry_frames()
        v.take_outbox()
        states.append(v.state)
    return states


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_messages_between_samples_leave_the_physics_bit_for_bit(gcs: Gcs, autopilot: str) -> None:
    """Stopping the physics at every instant a message is due (1 kHz, 250 Hz, off-grid 33.333 ms) integrates the
    same flight bit for bit as the default schedule: fused and generic paths, failsafe, weather, touchdown."""
    wind = WindSpec(5.0, 30.0, 0.0, "severe", (Gust(0.3, 1.0, 4.0, 120.0),))
    cfg = VehicleConfig(autopilot=autopilot, drag=Drag(), weather_seed=7, wind=wind)
    plain, busy = VehicleCore(cfg), VehicleCore(cfg)
    for mid, us in ((ATT, 4000), (LPN, 33333), (GPI, 1000), (ATQ, 7000)):
        set_interval(busy, gcs, mid, us)
    ref = fly(plain, gcs, 400)
    assert fly(busy, gcs, 400) == ref
    assert max(s[6] for s in ref) > 0.5  # it flew


# ---------------------------------------------------------------------------------------------- World
def test_lockstep_sends_them_in_the_steps_datagram_before_the_companions_tick(gcs: Gcs) -> None:
    """Lockstep, a companion answering every LOCAL_POSITION_NED: ATTITUDE at 250 Hz and ATTITUDE_QUATERNION at
    30 Hz ride in each step's datagram, before the sample, in time order; LOCAL_POSITION_NED (the tick) stays
    one per step and last; 2 s of simulation time hold 500 ATTITUDE and 60 ATTITUDE_QUATERNION."""
    w = World([VehicleCore(VehicleConfig())], ClockConfig(mode="lockstep", period_s=0.02, lockstep_timeout_s=5.0))
    wall = 0.0
    w.service(wall)
    w.on_datagram(0, gcs.command(SET_INTERVAL, ATT, 4000), "c", wall)
    w.on_datagram(0, gcs.command(SET_INTERVAL, ATQ, 33333), "c", wall)
    w.on_datagram(0, gcs.setpoint(time_ms=0), "c", wall)
    seen: list[Any] = []
    for _ in range(400):
        wall += 0.001
        out, _ = w.service(wall)
        tel = [d for _, d, addr in out if addr is None]
        msgs = [m for d in tel for m in gcs.parse(d)]
        if not any(m.get_type() == "LOCAL_POSITION_NED" for m in msgs):
            continue
        lpn = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
        assert len(lpn) == 1 and gcs.parse(tel[-1])[-1].get_type() == "LOCAL_POSITION_NED"
        stamped = [m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")]
        assert stamped == sorted(stamped) and stamped[-1] == lpn[0].time_boot_ms
        seen += msgs
        w.on_datagram(0, gcs.setpoint(time_ms=lpn[0].time_boot_ms), "c", wall)
        if w.time_s >= 2.1:
            break
    assert w.lockstep_timeouts == 0
    att = [m.time_boot_ms for m in seen if m.get_type() == "ATTITUDE"]
    atq = [m.time_boot_ms for m in seen if m.get_type() == "ATTITUDE_QUATERNION"]
    assert att[0] == atq[0] == 20  # asked after the t = 0 sample went out: anchored at the next one
    assert len(in_window(att, 20)) == 500 and {b - a for a, b in zip(att, att[1:], strict=False)} == {4}
    assert len(in_window(atq, 20)) == 60 and on_grid(atq, 33333)


def test_realtime_sends_each_at_its_paced_wall_time(gcs: Gcs) -> None:
    """Real time (x2): each ATTITUDE (250 Hz) and LOCAL_POSITION_NED (30 Hz) leaves when the paced clock reaches
    its instant, not with the next step; the sample still goes at the step."""
    speedup = 2.0
    w = World([VehicleCore(VehicleConfig())], ClockConfig(mode="realtime", speedup=speedup))
    w.on_datagram(0, gcs.command(SET_INTERVAL, ATT, 4000), "c", 0.0)
    w.on_datagram(0, gcs.command(SET_INTERVAL, LPN, 33333), "c", 0.0)
    wall, sent = 0.0, []
    for _ in range(10000):
        out, wake = w.service(wall)
        sent += [(wall, m) for _, d, _ in out for m in gcs.parse(d) if m.get_type() in ("ATTITUDE",
                                                                                          "LOCAL_POSITION_NED")]
        if wall > 2.0 / speedup + 0.05:
            break
        wall = max(wake, wall + 1e-4)
    for kind, n, interval_us in (("ATTITUDE", 500, 4000), ("LOCAL_POSITION_NED", 60, 33333)):
        ts = [m.time_boot_ms for _, m in sent if m.get_type() == kind]
        assert len(in_window(ts, 0)) == n and on_grid(ts, interval_us), kind
    lags = [at - m.time_boot_ms / 1000 / speedup for at, m in sent]
    assert max(abs(x) for x in lags) < 1e-6, max(lags)


def test_realtime_without_fast_messages_wakes_only_per_step(gcs: Gcs) -> None:
    """The default schedule in real time: one wake-up per step (and the heartbeat), no partial integration."""
    w = World([VehicleCore(VehicleConfig())], ClockConfig(mode="realtime"))
    wall, calls = 0.0, 0
    while wall < 1.0:
        _, wake = w.service(wall)
        calls += 1
        wall = max(wake, wall + 1e-4)
    assert calls <= 52 and w.vehicles[0]._period_end_tick == -1


def test_a_signed_link_stamps_them_in_the_order_it_sends_them() -> None:
    """Signed: sub-sample frames are framed when sent, so through arming (its HEARTBEAT and STATUSTEXT queued
    mid-step) every frame verifies, none is refused for a stamp going backwards."""
    key = bytes(range(32))
    clock = [1_800_000_000.0]

    def utc() -> float:
        clock[0] += 1e-5
        return clock[0]

    w = World([VehicleCore(VehicleConfig(signing_key=key), clock_utc=utc)],
              ClockConfig(mode="lockstep", period_s=0.02, lockstep_timeout_s=5.0))
    gs = Codec(245, 190, key, clock=utc)
    rx = Codec(255, 0, key, clock=utc)
    wall = 0.0
    w.service(wall)
    for mid, us in ((ATT, 4000), (LPN, 20000)):
        w.on_datagram(0, gs.pack(gs.mav.command_long_encode(1, 1, SET_INTERVAL, 0, mid, us, 0, 0, 0, 0, 0)), "c",
                      wall)
    got: list[Any] = []
    for k in range(60):
        wall += 0.001
        w.on_datagram(0, gs.pack(gs.mav.set_attitude_target_encode(w.tick_ms, 1, 1, 0x07, [1, 0, 0, 0], 0, 0, 0,
                                                                    0.7)), "c", wall)
        if k == 20:
            for cmd, p in ((mav.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0)), (mav.MAV_CMD_DO_SET_MODE, (129, 6, 0))):
                w.on_datagram(0, gs.pack(gs.mav.command_long_encode(1, 1, cmd, 0, *p, *[0] * (7 - len(p)))),
                              "c", wall)
        out, _ = w.service(wall)
        for _, d, _ in out:
            got += rx.parse(d)
    kinds = [m.get_type() for m in got]
    assert not rx.dropped, dict(rx.dropped)
    assert "STATUSTEXT" in kinds and kinds.count("ATTITUDE") >= 5 * 55


def test_datagrams_stay_under_the_mtu(gcs: Gcs) -> None:
    """Every streamed message at 1 kHz: a step's telemetry splits at frame boundaries into datagrams of at most
    MAX_DATAGRAM bytes, in order, LOCAL_POSITION_NED last; nothing is lost."""
    w = World([VehicleCore(VehicleConfig())], ClockConfig(mode="realtime"))
    for mid in (ATT, ATQ, GPI, mav.MAVLINK_MSG_ID_SYSTEM_TIME, mav.MAVLINK_MSG_ID_SYS_STATUS):
        w.on_datagram(0, gcs.command(SET_INTERVAL, mid, 1000), "c", 0.0)
    w.service(0.0)
    w.vehicles[0].advance(0.02)  # as the lockstep step does: the whole period at once
    tel = w._telemetry()
    data = [d for _, d, addr in tel if addr is None]
    assert len(data) >= 2 and max(map(len, data)) <= MAX_DATAGRAM
    msgs = [m for d in data for m in gcs.parse(d)]
    assert msgs[-1].get_type() == "LOCAL_POSITION_NED"
    assert [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"] == list(range(1, 21))


# ------------------------------------------------------------------------------------- over loopback
def _ask(sock: socket.socket, port: int, gcs: Gcs, frame: bytes, kinds: tuple[str, ...],
         timeout_s: float = 3.0) -> list[Any]:
    """Send `frame` to the vehicle and return the first reply of each of `kinds`, in order (bounded wait)."""
    sock.sendto(frame, ("127.0.0.1", port))
    found: dict[str, Any] = {}
    deadline = time.monotonic() + timeout_s
    sock.settimeout(0.05)
    while time.monotonic() < deadline and len(found) < len(kinds):
        try:
            data, _ = sock.recvfrom(65535)
        except TimeoutError:
            continue
        for m in gcs.parse(data):
            if m.get_type() in kinds and m.get_type() not in found:
                found[m.get_type()] = m
    assert len(found) == len(kinds), (kinds, found)
    return [found[k] for k in kinds]


def test_pymavlink_over_loopback_gets_the_rates_it_asked_for(sitl: Callable[..., SitlProcess], gcs: Gcs) -> None:
    """`rendezvous sitl --clock realtime` and a pymavlink ground station on 127.0.0.1: ATTITUDE at 4000 us is
    500 in 2000 ms of time_boot_ms, LOCAL_POSITION_NED at 33333 us 60 on its own grid, GLOBAL_POSITION_INT asked at
    200 us capped to the 1 ms physics step (ACK result_param2 and MESSAGE_INTERVAL 1000) and sent at 1 kHz."""
    sim = sitl("--clock", "realtime")
    port = sim.ports[0]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        _ask(sock, port, gcs, gcs.frame(gcs.mav.heartbeat_encode(6, 8, 0, 0, 4, 3)), ("HEARTBEAT",))
        for mid, us, param2 in ((ATT, 4000, 0), (LPN, 33333, 0), (GPI, 200, 1000)):
            (ack,) = _ask(sock, port, gcs, gcs.command(SET_INTERVAL, mid, us), ("COMMAND_ACK",))
            assert (ack.command, ack.result, ack.result_param2) == (SET_INTERVAL, ACCEPTED, param2), mid
        for mid, us in ((ATT, 4000), (LPN, 33333), (GPI, 1000)):
            reply, ack = _ask(sock, port, gcs, gcs.command(GET_INTERVAL, mid), ("MESSAGE_INTERVAL", "COMMAND_ACK"))
            assert (reply.message_id, reply.interval_us, ack.result) == (mid, us, ACCEPTED)
        got = stamps_by_type(sock, 2.8, gcs.parse)
    finally:
        sock.close()
    att, lpn, gpi = got["ATTITUDE"], got["LOCAL_POSITION_NED"], got["GLOBAL_POSITION_INT"]
    start = started(att, {4}) + 100  # the streams are settled (the socket may still hold frames from before)
    lpn = in_window(lpn, started(lpn, {33, 34}), 10_000)
    print(f"loopback: ATTITUDE {len(in_window(att, start))}, LOCAL_POSITION_NED {len(in_window(lpn, start))}, "
          f"GLOBAL_POSITION_INT {len(in_window(gpi, start, 1000))} /s")
    assert len(in_window(att, start)) in (499, 500, 501)  # a lost datagram only lowers it
    assert {b - a for a, b in zip(att, att[1:], strict=False) if a >= start} <= {4, 8}
    assert len(in_window(lpn, start)) in (59, 60, 61) and on_grid(lpn, 33333)
    assert 990 <= len(in_window(gpi, start, 1000)) <= 1001
    assert {b - a for a, b in zip(gpi, gpi[1:], strict=False) if a >= start} <= {1, 2}


def started(ts: list[int], gaps: set[int]) -> int:
    """The first stamp from which a stream runs at its new interval (the next gap is one of `gaps`)."""
    return next(a for a, b in zip(ts, ts[1:], strict=False) if b - a in gaps)


async def _mavsdk_attitude_at_250_hz(port: int, listener: socket.socket, report: dict[str, Any]) -> None:
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with mavsdk_autopilot(f"udpin://127.0.0.1:{port}") as system:
        tel = TelemetryAsync(system)
        await tel.set_rate_attitude_euler(250.0)  # SET_MESSAGE_INTERVAL(ATTITUDE, 4000 us): raises unless ACCEPTED
        report["after"] = await asyncio.to_thread(stamps_by_type, listener, 2.6, Gcs().parse)
        report["euler"] = await tel.attitude_euler()


def test_mavsdk_set_rate_attitude_gives_250_hz(sitl: Callable[..., SitlProcess]) -> None:
    """MAVSDK `telemetry.set_rate_attitude_euler(250)` (ATTITUDE, 4000 us; the 4.x binding's name for
    set_rate_attitude): the ATTITUDE stream the ground-station port sees is 250 Hz by time_boot_ms, and
    GET_MESSAGE_INTERVAL then reports 4000."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    report: dict[str, Any] = {}
    try:
        sim = run_mavsdk_on_probed_port(sitl, lambda port: _mavsdk_attitude_at_250_hz(port, listener, report),
                                        "--clock", "realtime", "--gcs-port", str(listener.getsockname()[1]))
        other = Gcs(system_id=200)  # not MAVSDK's 245: a second address claiming it would be refused
        reply, ack = _ask(listener, sim.ports[0], other, other.command(GET_INTERVAL, ATT),
                          ("MESSAGE_INTERVAL", "COMMAND_ACK"))
    finally:
        listener.close()
    att = report["after"]["ATTITUDE"]  # (the listener held the 50 Hz stream from before too)
    start = started(att, {4})  # where the 250 Hz stream began
    print(f"MAVSDK set_rate_attitude_euler(250): {len(in_window(att, start))} ATTITUDE in 2000 ms")
    assert len(in_window(att, start)) in (499, 500, 501)
    assert {b - a for a, b in zip(att, att[1:], strict=False) if a >= start} <= {4, 8}  # 8: a lost datagram
    assert (reply.interval_us, ack.result) == (4000, ACCEPTED)
    assert math.isfinite(report["euler"].roll_deg)
