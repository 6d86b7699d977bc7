"""README policies checked on the sans-IO cores wired in memory (Companion, VehicleCore, World, Batch): a pilot's
mode change, reordered heartbeats, re-acquisition after a simulator restart with and without a reboot, the lockstep
gate of a lagging peer, the lockstep barrier, and `heading_deg`.

Time in these tests is vehicle (simulation) time, read from the cores; the synthetic wall clock of the helpers only
drives heartbeats, command retries and the bounded waits, exactly as in `mission.batch`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from conftest import Gcs, utc_ms
from pymavlink.dialects.v20 import common as mavlink2
from test_control import _exchange, _pair

from companion.core import Companion
from companion.link import frame as wire
from companion.link.codec import MAV, Codec
from companion.peers import PeerTable, encode_distance
from companion.vehicle.dialect import PX4_MAIN_OFFBOARD
from mission.engines.batch import Batch
from mission.spec.schema import load
from simlink.endpoint.vehicle import MODE_HOLD, VehicleConfig, VehicleCore
from simlink.world import ClockConfig, World

SET_ATTITUDE_TARGET = MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET

TICK_S = 0.02  # control period of every core here (50 Hz)
PX4_HOLD_CUSTOM_MODE = (MODE_HOLD[0] << 16) | (MODE_HOLD[1] << 24)  # AUTO.LOITER as the HEARTBEAT carries it


def _vehicle_frames(sent: list[tuple[str, bytes]]) -> list[mavlink2.MAVLink_message]:
    """Every message a companion sent to its vehicle, in order."""
    codec = Codec(255, 0)
    return [m for dest, frame in sent if dest == "vehicle" for m in codec.parse(frame)]


def _pilot_sets_hold(v: VehicleCore) -> None:
    """A ground station (sysid 245) switches the vehicle to HOLD (PX4 AUTO.LOITER) with DO_SET_MODE."""
    msgs = v.receive(Gcs().command(MAV.MAV_CMD_DO_SET_MODE, float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                   float(MODE_HOLD[0]), float(MODE_HOLD[1])), ("gcs", 14550), v.time_s)
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG"]
    assert v.mode_name == "HOLD" and not v.failsafe  # a pilot's choice, not the offboard-loss failsafe


def _fly_until(v: VehicleCore, c: Companion, wall: list[float], phase: str, max_s: float,
               peer_rho: float | None = 5.0) -> list[tuple[str, bytes]]:
    """Lockstep ticks until the companion is in `phase` (gives up after `max_s` of vehicle time)."""
    sent: list[tuple[str, bytes]] = []
    for _ in range(round(max_s / TICK_S)):
        sent += _exchange(v, c, wall, ticks=1, peer_rho=peer_rho)
        if c.phase == phase:
            return sent
    raise AssertionError(f"phase {c.phase} after {max_s} s of vehicle time, expected {phase}; events {c.events[-6:]}")


def _event_time(c: Companion, text: str, after: int = 0) -> float:
    """Vehicle time [s] of the first companion event `text` at index >= `after`."""
    return next(t for t, e in c.events[after:] if e == text)


# ------------------------------------------------------------------------------------ a pilot changes the mode
def test_pilot_mode_change_interrupts_keeps_streaming_and_does_not_fight():
    """README: a vehicle that leaves OFFBOARD without a failsafe -> INTERRUPTED; the companion keeps streaming
    (one setpoint per tick, proof of life) and never sends DO_SET_MODE (nor any command) again."""
    v, c = _pair()
    wall = [0.0]
    _exchange(v, c, wall, ticks=80, peer_rho=5.0)  # 1.6 s: FLYING since start_s = 1.0, 0.6 s after a heartbeat
    assert c.phase == "FLYING" and v.mode_name == "OFFBOARD"
    t_change = v.time_s
    _pilot_sets_hold(v)
    _fly_until(v, c, wall, "INTERRUPTED", max_s=2.0)
    # the next 1 Hz heartbeat shows HOLD: noticed within one heartbeat period plus the tick that reads it
    assert _event_time(c, "INTERRUPTED") - t_change <= 1.0 + TICK_S
    ticks = 250  # 5 s of being interrupted
    sent = _exchange(v, c, wall, ticks=ticks, peer_rho=5.0)
    msgs = _vehicle_frames(sent)
    assert [m.get_type() for m in msgs].count("SET_ATTITUDE_TARGET") == ticks  # still streaming, every tick
    assert not [m for m in msgs if m.get_type() == "COMMAND_LONG"]  # no DO_SET_MODE, no re-arm: no fight
    assert c.phase == "INTERRUPTED" and v.mode_name == "HOLD" and v.armed


def test_pilot_mode_change_is_noticed_within_one_heartbeat_at_any_time_of_the_flight():
    """The same policy at an ordinary moment of a flight (5.3 s, after several 1 Hz heartbeats): INTERRUPTED within
    one heartbeat period (1 s) plus one tick of vehicle time."""
    v, c = _pair()
    wall = [0.0]
    _exchange(v, c, wall, ticks=265, peer_rho=5.0)
    assert c.phase == "FLYING" and v.mode_name == "OFFBOARD"
    t_change = v.time_s
    _pilot_sets_hold(v)
    _exchange(v, c, wall, ticks=round((1.0 + 2 * TICK_S) / TICK_S), peer_rho=5.0)
    assert c.phase == "INTERRUPTED", (t_change, c.events[-3:])


def test_vehicle_announces_a_mode_change_with_a_heartbeat_showing_the_new_mode():
    """README: HEARTBEAT + STATUSTEXT announce each change at once; the HEARTBEAT must carry the new mode."""
    v, c = _pair()
    _exchange(v, c, [0.0], ticks=80, peer_rho=5.0)
    _pilot_sets_hold(v)
    codec = Codec(255, 0)
    msgs = [m for frame, _ in v.take_outbox() for m in codec.parse(frame)]
    assert [m.text for m in msgs if m.get_type() == "STATUSTEXT"] == ["mode HOLD"]
    assert [m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT"] == [PX4_HOLD_CUSTOM_MODE]


def test_in_order_heartbeat_after_a_second_of_telemetry_updates_the_mode():
    """Two heartbeats with the telemetry streamed between them, all in order: the second one's mode is taken.
    1 Hz heartbeats (wall clock) see ~50 samples in between at 1x and ~650 in lockstep at ~13x, 5 frames each."""
    missed = []
    for samples in (30, 40, 50, 100, 650):
        v, c = _pair()
        wall = [0.0]
        _exchange(v, c, wall, ticks=80, peer_rho=5.0)
        c.on_vehicle_datagram(b"".join(v.heartbeat_frames()), wall[0])
        assert c.tel.main_mode == PX4_MAIN_OFFBOARD
        for _ in range(samples):
            c.on_vehicle_datagram(b"".join(v.telemetry_frames()), wall[0])
            v.advance(TICK_S)
        v.personality.mode = MODE_HOLD  # the mode changed silently in between (e.g. its announcement was lost)
        c.on_vehicle_datagram(b"".join(v.heartbeat_frames()), wall[0])
        if c.tel.main_mode != MODE_HOLD[0]:
            missed.append(samples)
    assert not missed, f"in-order HOLD heartbeat ignored after {missed} telemetry samples"


def test_out_of_order_heartbeat_showing_another_mode_is_ignored():
    """README: heartbeats that arrive out of order (older seq than known mode information) are ignored; the same
    content with a newer seq is taken (so it is the seq, not the content, that decided)."""
    v, c = _pair()
    wall = [0.0]
    _exchange(v, c, wall, ticks=80, peer_rho=5.0)
    assert c.phase == "FLYING"
    genuine = b"".join(v.heartbeat_frames())
    seq = Codec(255, 0).parse(genuine)[0].get_seq()
    c.on_vehicle_datagram(genuine, wall[0])
    assert c.tel.main_mode == PX4_MAIN_OFFBOARD

    def hold_heartbeat(s: int) -> bytes:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        mav.seq = s % 256
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_SAFETY_ARMED
        return bytes(mav.heartbeat_encode(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, base, PX4_HOLD_CUSTOM_MODE,
                                          MAV.MAV_STATE_ACTIVE, 3).pack(mav))

    for older in (1, 5, 100):  # sent before the genuine heartbeat, delivered after it
        c.on_vehicle_datagram(hold_heartbeat(seq - older), wall[0])
        assert c.tel.main_mode == PX4_MAIN_OFFBOARD and c.tel.armed
    _exchange(v, c, wall, ticks=3, peer_rho=5.0)  # no heartbeat in these ticks (wall 1.6-1.66 s)
    assert c.phase == "FLYING" and v.mode_name == "OFFBOARD"
    c.on_vehicle_datagram(hold_heartbeat(v.codec.mav.seq), wall[0])  # newer than anything the vehicle sent
    assert c.tel.main_mode == MODE_HOLD[0]
    _exchange(v, c, wall, ticks=1, peer_rho=5.0)
    assert c.phase == "INTERRUPTED"


# ------------------------------------------------------------------------ the simulator goes away and comes back
def _silence(c: Companion, wall: list[float], seconds: float) -> list[tuple[str, bytes]]:
    """Nothing from the vehicle for `seconds` of wall time: the companion is polled, the vehicle is not."""
    sent: list[tuple[str, bytes]] = []
    for _ in range(round(seconds / TICK_S)):
        sent += c.poll(wall[0])
        wall[0] += TICK_S
    return sent


def test_link_lost_then_telemetry_resumes_with_continuing_time_is_reacquired_and_flown_on():
    """README: nothing from the vehicle for 3 s -> LINK_LOST (no setpoints); it comes back without a restart (its
    clock continues) -> re-acquired and flown on from where the UAV is, the mission is not restarted."""
    v, c = _pair()
    wall = [0.0]
    _exchange(v, c, wall, ticks=100, peer_rho=None)  # FLYING since 1.0 s; no peer heard: K = 1, plain regulation
    assert c.phase == "FLYING"
    t_lost, rho_lost = v.time_s, c.rho_m
    assert rho_lost < 5.0 - 0.5  # it had flown part of the way
    sent = _silence(c, wall, 3.2)
    assert c.phase == "LINK_LOST"
    assert "SET_ATTITUDE_TARGET" not in [m.get_type() for m in _vehicle_frames(sent)]  # the autopilot's failsafe acts
    n = len(c.events)
    _fly_until(v, c, wall, "FLYING", max_s=1.0, peer_rho=None)
    phases = [e for _, e in c.events[n:] if e.isupper()]
    assert phases == ["STREAMING", "OFFBOARD", "ARMING", "READY", "FLYING"]
    assert not any("went back" in e for _, e in c.events[n:])
    # flown on: the reference restarts at once from where the UAV is (same vehicle clock, 5 streamed setpoints +
    # the mode and arm handshakes: well under 0.5 s), not from the mission's start position or start_s
    t_fly = _event_time(c, "FLYING", after=n)
    assert t_lost <= t_fly <= t_lost + 0.5
    assert c.start_ms == round(t_fly * 1000) and c.polar is not None
    assert c.polar.rho_m == pytest.approx(c.rho_m, abs=0.1) and c.polar.rho_m < rho_lost + 0.05
    _fly_until(v, c, wall, "ARRIVED", max_s=30.0, peer_rho=None)  # rho = 4.2 exp(-0.2 t): 0.1 m after ~19 s
    assert v.time_s > t_fly  # one continuing clock, never reset


def test_vehicle_restarted_with_its_clock_reset_restarts_the_mission_from_start_s():
    """README: the simulator comes back with its clock restarted -> the companion starts over: the mission re-runs
    from start_s (FLYING exactly at the first tick with vehicle time >= start_s) from the vehicle's spawn pose."""
    v, c = _pair()
    wall = [0.0]
    _exchange(v, c, wall, ticks=200, peer_rho=5.0)  # vehicle time 4 s: well past start_s = 1 s
    assert c.phase == "FLYING" and c.rho_m < 4.0
    _silence(c, wall, 3.2)
    assert c.phase == "LINK_LOST"
    rebooted = VehicleCore(v.cfg)  # same spawn (5, 0, 2), clock from 0
    n = len(c.events)
    _fly_until(rebooted, c, wall, "FLYING", max_s=3.0)
    texts = [e for _, e in c.events[n:]]
    assert "vehicle time went back: the vehicle restarted" in texts
    assert [e for e in texts if e.isupper()] == ["STREAMING", "OFFBOARD", "ARMING", "READY", "FLYING"]
    assert _event_time(c, "FLYING", after=n) == pytest.approx(c.cfg.start_s, abs=1e-9)  # 1.0 s is a tick
    assert c.start_ms == round(c.cfg.start_s * 1000)
    assert c.polar is not None and c.polar.rho_m == pytest.approx(5.0, abs=1e-3)  # from the spawn pose again


# ----------------------------------------------------------------------------- a lagging peer in lockstep
def test_peer_table_gates_a_lagging_peer_again_once_it_catches_up():
    """give_up(tick) stops waiting for a late peer; a value stamped before that tick keeps it un-waited-for, a
    value at/after the tick makes it a peer that keeps up again: the next tick waits for it."""
    slack = 60  # 3 ticks, as Companion uses
    t = PeerTable((2, 3), timeout_s=1.0)
    for now in (1000, 1020):
        assert t.update(2, now, 5.0, now_ms=now)
    assert t.update(3, 1000, 6.0, now_ms=1000)
    assert t.behind(1020, slack) == [3] and not t.synced(1020, slack)
    t.give_up(1020, slack)
    assert t.synced(1020, slack)
    assert t.update(2, 1040, 5.0, now_ms=1040)
    assert t.synced(1040, slack)  # 3 still at 1000: not waited for
    assert t.update(3, 1010, 6.0, now_ms=1040)  # newer, but before the tick it missed
    assert t.synced(1040, slack)
    assert t.update(3, 1020, 6.0, now_ms=1040)  # it has reached the tick it missed: keeps up again
    assert t.behind(1040, slack) == [3] and not t.synced(1040, slack)  # ... so it is waited for again
    assert t.update(3, 1040, 6.0, now_ms=1040)
    assert t.synced(1040, slack)


def _lockstep_tick(v: VehicleCore, c: Companion, wall: list[float], peer: Codec | None,
                   wait_s: float) -> tuple[bool, bool]:
    """One lockstep tick; the peer (if any) publishes this tick's distance. Returns (setpoint at once, setpoint
    after waiting `wait_s` of wall time)."""
    c.on_vehicle_datagram(b"".join(v.telemetry_frames()), wall[0])
    if peer is not None:
        c.on_peer_datagram(encode_distance(peer, utc_ms(v), 4.0))
    out = c.poll(wall[0])
    at_once = any(d == "vehicle" and wire.msg_id(f) == SET_ATTITUDE_TARGET for d, f in out)  # not a TIMESYNC
    late = False
    if not at_once:
        out = c.poll(wall[0] + wait_s)
        late = any(d == "vehicle" and wire.msg_id(f) == SET_ATTITUDE_TARGET for d, f in out)
    for d, frame in out:
        if d == "vehicle":
            v.receive(frame, ("c", 1), v.time_s)
    for frame, _ in v.take_outbox():
        c.on_vehicle_datagram(frame, wall[0])
    v.advance(TICK_S)
    wall[0] += TICK_S + (wait_s if not at_once else 0.0)
    return at_once, late


def test_lagging_peer_is_waited_for_again_once_it_catches_up():
    """README: in lockstep a peer that misses a tick costs one bounded wait; it is then not waited for again until
    it catches up, and from then on it is waited for (gated) again."""
    v, c = _pair(lockstep=True, peer_wait_s=0.25)
    wall = [0.0]
    _exchange(v, c, wall, ticks=80, peer_rho=4.0)
    assert c.phase == "FLYING"
    peer = Codec(2, 191)
    assert _lockstep_tick(v, c, wall, peer, 0.3) == (True, False)  # synced: no wait at all
    assert _lockstep_tick(v, c, wall, None, 0.3) == (False, True)  # missed: one bounded wait
    assert c.peer_wait_timeouts == 1
    for _ in range(5):  # still lagging: not waited for
        assert _lockstep_tick(v, c, wall, None, 0.3) == (True, False)
    assert _lockstep_tick(v, c, wall, peer, 0.3) == (True, False)  # caught up with this tick's value
    assert _lockstep_tick(v, c, wall, None, 0.3) == (False, True)  # gated again: the next miss is waited for
    assert c.peer_wait_timeouts == 2


# ------------------------------------------------------------------------------------- the lockstep barrier
def test_lockstep_world_never_steps_without_setpoints_uncounted():
    """README: World steps when every gating vehicle has its setpoint for the tick, or after 2 s of wall time. Two
    streaming vehicles whose companions both stall for 1.5 s: no step yet; after 2.5 s: stepped, and counted."""
    vehicles = [VehicleCore(VehicleConfig(instance=i, spawn_pos_nwu_m=(0.0, 2.0 * i, 1.0))) for i in range(2)]
    w = World(vehicles, ClockConfig(mode="lockstep", expect=2))
    codecs = [Codec(i + 1, 191) for i in range(2)]
    wall = 0.0
    for _ in range(50):
        w.service(wall)
        for i, cd in enumerate(codecs):
            w.on_datagram(i, cd.pack(cd.mav.set_attitude_target_encode(w.tick_ms, i + 1, 1, 0x07, (1, 0, 0, 0),
                                                                        0, 0, 0, 0.5)), ("c", i), wall)
        w.service(wall)
        wall += 0.001
    assert w.ticks == 50 and w.lockstep_timeouts == 0
    stalled_at, ticks = wall, w.ticks
    while wall < stalled_at + 1.5:
        w.service(wall)
        wall += 0.01
    assert w.ticks == ticks, f"{w.ticks - ticks} ticks without any setpoint, {w.lockstep_timeouts} counted"
    while wall < stalled_at + 2.5:
        w.service(wall)
        wall += 0.01
    assert w.ticks > ticks and w.lockstep_timeouts >= 1


def test_survivor_flies_on_when_a_peer_companion_dies_in_lockstep():
    """README: companion dies -> its vehicle fails safe; the other companions carry on by the stale-peer policy
    (one bounded wait, then K_r without the peer) and arrive. Batch: the same cores, companion 2 silent at t = 8 s."""
    b = Batch(replace(load(), law="paper"), drop_peer=2, drop_after_s=10.0)
    res = b.run()
    assert not [e for _, e in b.vehicles[0].events if "failsafe" in e], b.vehicles[0].events
    assert b.companions[0].phase == "ARRIVED" and res["arrival_s"]["0.1"]["1"] is not None
    assert b.companions[0].peer_wait_timeouts == 1  # paid once, for the tick the dead peer never published


# ---------------------------------------------------------------------------------------------- heading_deg
def _paper_with_heading(heading_deg: float | None) -> tuple[Batch, dict]:
    """The paper mission, paper law, with vehicle 1's `heading_deg` replaced, flown in memory: (batch, metrics)."""
    m = replace(load(), law="paper")
    v1 = replace(m.vehicles[0], heading_deg=heading_deg)
    b = Batch(replace(m, vehicles=(v1,) + m.vehicles[1:]))
    return b, b.run()


def _first_displacement_deg(b: Batch, vid: int, after_s: float) -> float:
    """Direction (paper frame, degrees from x towards y) of vehicle `vid`'s displacement `after_s` past start."""
    tr = b.traces[vid]
    i0 = next(i for i, t in enumerate(tr.t_s) if t >= b.m.start_s)
    i1 = next(i for i, t in enumerate(tr.t_s) if t >= b.m.start_s + after_s)
    (x0, y0, _), (x1, y1, _) = tr.pos_m[i0], tr.pos_m[i1]
    return math.degrees(math.atan2(y1 - y0, x1 - x0))


def test_heading_deg_number_is_degrees_in_the_paper_frame_and_goal_means_the_bearing():
    """`heading_deg` = the bearing to the goal (degrees, paper frame: from x north towards y west) flies exactly
    as "goal"; a heading 90 deg either side sets the initial direction of motion and changes the flight."""
    m = load()
    x, y, _ = m.vehicles[0].start_m
    bearing = math.degrees(math.atan2(m.goal_xy_m[1] - y, m.goal_xy_m[0] - x))  # 101.3 deg for (4, -20)
    goal, res_goal = _paper_with_heading(None)
    _, res_same = _paper_with_heading(bearing)
    # degrees -> radians -> polar form gives the same initial state to ~1e-15 rad: the same flight to float noise
    for r, arrivals in res_goal["arrival_s"].items():
        assert res_same["arrival_s"][r] == pytest.approx(arrivals, abs=1e-9)
    # heading at the goal: both tilt axes saturate at once, the UAV leaves along the 45-deg diagonal (134.9 deg)
    toward = _first_displacement_deg(goal, 1, 0.1)
    for want in (bearing - 90.0, bearing + 90.0):
        turned, res = _paper_with_heading(want)
        got = _first_displacement_deg(turned, 1, 0.1)
        # measured 1.8 and 2.4 deg off the heading over the first 0.1 s (the reference starts along it)
        assert _angle_between(got, want) <= 10.0, (got, want)
        assert _angle_between(got, toward) >= 40.0  # measured 54 and 121 deg: not the saturated departure
        # a curved approach: measured 0.41 and 0.40 s later than the heading at the goal
        assert res["arrival_s"]["0.1"]["1"] - res_goal["arrival_s"]["0.1"]["1"] >= 0.2


def _angle_between(a_deg: float, b_deg: float) -> float:
    """Smallest absolute difference of two directions, degrees."""
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)
