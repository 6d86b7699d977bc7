"""The simulator keeps time as PX4 does (simlink/endpoint/telemetry.py): each vehicle its own boot clock, SYSTEM_TIME
with
UTC at 1 Hz of simulation time (or as SET_MESSAGE_INTERVAL asks), TIMESYNC v2 answered with the requester's ids."""

from __future__ import annotations

from typing import Any

from conftest import Gcs
from harness import GET_INTERVAL, SET_INTERVAL

from companion.link.codec import MAV, Codec, TimesyncV2
from simlink.config import LOCKSTEP_EPOCH_UTC_US
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore
from simlink.world import ClockConfig, World

SYSTEM_TIME = MAV.MAVLINK_MSG_ID_SYSTEM_TIME


def _samples(v: VehicleCore, gcs: Gcs, ticks: int) -> list[tuple[int, int, list[Any]]]:
    """(tick, simulation ms, messages) of `ticks` 50 Hz samples, advancing first as the World does."""
    out = []
    for k in range(ticks):
        v.advance(0.02)
        out.append((k, round(v.time_s * 1000), [m for f in v.telemetry_frames() for m in gcs.parse(f)]))
    return out


def test_system_time_at_1_hz_carries_utc_and_the_boot_clock(gcs: Gcs) -> None:
    """A vehicle booted 7.3 s before simulation time 0: SYSTEM_TIME in the first sample and every 50th after
    (1 s of simulation time), time_unix_usec = the lockstep epoch + simulation time, time_boot_ms = simulation
    time + 7300 ms, the same stamp as every other message of its sample."""
    v = VehicleCore(VehicleConfig(boot_offset_s=7.3))
    seen = []
    for k, sim_ms, msgs in _samples(v, gcs, 120):
        st = [m for m in msgs if m.get_type() == "SYSTEM_TIME"]
        if not st:
            continue
        seen.append(k)
        assert st[0].time_unix_usec == LOCKSTEP_EPOCH_UTC_US + sim_ms * 1000
        assert st[0].time_boot_ms == sim_ms + 7300
        assert {m.time_boot_ms for m in msgs if hasattr(m, "time_boot_ms")} == {sim_ms + 7300}
    assert seen == [0, 50, 100]


def test_system_time_rate_follows_set_message_interval(gcs: Gcs) -> None:
    """SET_MESSAGE_INTERVAL 200 ms: every 10th sample; GET_MESSAGE_INTERVAL reports 1 s by default, then 200 ms."""
    v = VehicleCore(VehicleConfig())

    def interval() -> int:
        v.receive(gcs.command(GET_INTERVAL, SYSTEM_TIME), ("gcs", 1), v.time_s)
        return next(m for f, _ in v.take_outbox() for m in gcs.parse(f)
                    if m.get_type() == "MESSAGE_INTERVAL").interval_us

    assert interval() == 1_000_000
    v.receive(gcs.command(SET_INTERVAL, SYSTEM_TIME, 200_000), ("gcs", 1), v.time_s)
    assert interval() == 200_000
    ticks = [k for k, _, msgs in _samples(v, gcs, 50) if any(m.get_type() == "SYSTEM_TIME" for m in msgs)]
    assert ticks == list(range(0, 50, 10))


def _timesync(v: VehicleCore, frame: bytes, clock_s: float | None = None) -> list[Any]:
    v.receive(frame, ("companion", 7), v.time_s, clock_s=clock_s)
    return [m for f, addr in v.take_outbox() for m in Gcs.parse(f) if m.get_type() == "TIMESYNC"
            and addr == ("companion", 7)]


def test_timesync_request_is_answered_as_px4_does() -> None:
    """A request (tc1 = 0) from system 7, component 191: tc1 = the vehicle's boot clock in ns (simulation time +
    its 123.4 s boot offset), ts1 echoed, target_system/target_component = 7/191, to the requester only; an
    answer (tc1 != 0) is not a request and gets none."""
    v = VehicleCore(VehicleConfig(boot_offset_s=123.4))
    for _ in range(75):
        v.advance(0.02)
    me = Codec(7, 191)
    (ans,) = _timesync(v, me.pack(TimesyncV2(0, 42_000_000_007)))
    assert ans.tc1 == round(v.time_s * 1e9) + 123_400_000_000 == (1_500 + 123_400) * 1_000_000
    assert (ans.ts1, ans.target_system, ans.target_component) == (42_000_000_007, 7, 191)
    assert ans.get_srcSystem() == 1 and ans.get_srcComponent() == 1
    assert _timesync(v, me.pack(TimesyncV2(5, 42, 1, 1))) == []
    # a v1 requester (pymavlink's own TIMESYNC, no target fields) is answered too, targets from its header
    (ans,) = _timesync(v, me.pack(MAV.MAVLink_timesync_message(0, 9)))
    assert (ans.ts1, ans.target_system, ans.target_component) == (9, 7, 191)


def test_realtime_timesync_reads_the_paced_clock_between_steps() -> None:
    """In real time the World steps in 20 ms periods, but a TIMESYNC answer reads simulation time at reception
    (World.clock_s): 13 ms of wall after a step at x1 is 13 ms later, not the step's time (a 20 ms error)."""
    v = VehicleCore(VehicleConfig())
    w = World([v], ClockConfig(mode="realtime"))
    w.service(100.0)
    w.service(100.02)
    assert w.time_s == 0.02
    w.on_datagram(0, Codec(7, 191).pack(TimesyncV2(0, 1)), ("companion", 7), 100.033)
    (ans,) = [m for f, _ in v.take_outbox() for m in Gcs.parse(f) if m.get_type() == "TIMESYNC"]
    assert abs(ans.tc1 - 33_000_000) <= 1_000  # float wall arithmetic: well under 1 us
    lock = World([VehicleCore(VehicleConfig())], ClockConfig(mode="lockstep"))
    assert lock.clock_s(123.0) == lock.time_s == 0.0  # lockstep: the tick, whatever the wall clock says


def test_lockstep_barrier_reads_setpoint_stamps_on_each_vehicles_boot_clock(gcs: Gcs) -> None:
    """The companion stamps setpoints with its vehicle's time_boot_ms: with a 40 s boot offset the previous tick's
    stamp does not release the tick, this tick's does."""
    v = VehicleCore(VehicleConfig(boot_offset_s=40.0))
    v.advance(0.02)
    tick_ms = 20
    v.receive(gcs.setpoint(time_ms=40_000 + tick_ms - 20), ("gcs", 1), v.time_s)
    assert not v.has_setpoint_for(tick_ms)
    v.receive(gcs.setpoint(time_ms=40_000 + tick_ms), ("gcs", 1), v.time_s)
    assert v.has_setpoint_for(tick_ms)
