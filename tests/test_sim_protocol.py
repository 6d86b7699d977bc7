"""The sans-IO vehicle and world driven in memory with pymavlink frames and a manual clock."""

from __future__ import annotations

import math
import random
from typing import TYPE_CHECKING, Any

import pytest
from harness import ACCEPTED, GET_INTERVAL, HOLD_WORD, LPN, OFFBOARD_WORD, REQUEST, SET_INTERVAL
from pymavlink.dialects.v20 import common as mav

from simlink.endpoint.vehicle import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, VehicleConfig, VehicleCore
from simlink.world import ClockConfig, World

if TYPE_CHECKING:
    from conftest import Gcs

TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mav.MAV_CMD_DO_SET_MODE
LAND_WORD = (4 << 16) | (6 << 24)


def out_msgs(v: VehicleCore, gcs: Gcs, kind: str | None = None) -> list[Any]:
    """Decode (and empty) the vehicle's reply outbox, optionally only messages of one type."""
    msgs = [m for data, _ in v.take_outbox() for m in gcs.parse(data)]
    return [m for m in msgs if kind is None or m.get_type() == kind]


def send(v: VehicleCore, data: bytes, addr: Any = ("127.0.0.1", 5000)) -> None:
    """Deliver one datagram at the vehicle's current simulation time."""
    v.receive(data, addr, v.time_s)


def ack(v: VehicleCore, gcs: Gcs, data: bytes) -> Any:
    """Send a command and return the single COMMAND_ACK it produced."""
    send(v, data)
    acks = out_msgs(v, gcs, "COMMAND_ACK")
    assert len(acks) == 1, acks
    return acks[0]


def heartbeat(v: VehicleCore, gcs: Gcs) -> Any:
    """The vehicle's current HEARTBEAT."""
    return next(m for f in v.heartbeat_frames() for m in gcs.parse(f) if m.get_type() == "HEARTBEAT")


def fly_offboard(v: VehicleCore, gcs: Gcs, thrust: float = 0.6, seconds: float = 1.0) -> None:
    """Stream setpoints, arm, OFFBOARD, and fly `seconds` with setpoints every 20 ms."""
    send(v, gcs.setpoint(thrust=thrust))
    assert ack(v, gcs, gcs.command(ARM, 1, 0)).result == ACCEPTED
    assert ack(v, gcs, gcs.command(SET_MODE, 129, 6, 0)).result == ACCEPTED
    for _ in range(round(seconds / 0.02)):
        send(v, gcs.setpoint(thrust=thrust, time_ms=v.time_boot_ms))
        v.advance(0.02)


# ------------------------------------------------------------------------------ commands
def test_arm_disarm_ack_addressed_to_the_requester(gcs: Gcs) -> None:
    """COMMAND_ACK carries the command and targets the requester's system and component ids."""
    gcs = type(gcs)(system_id=7, component_id=42)
    v = VehicleCore(VehicleConfig())
    a = ack(v, gcs, gcs.command(ARM, 1, 0))
    assert (a.command, a.result, a.target_system, a.target_component) == (ARM, ACCEPTED, 7, 42)
    assert a.get_srcSystem() == 1 and a.get_srcComponent() == 1
    assert v.armed
    hb = heartbeat(v, gcs)
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    a = ack(v, gcs, gcs.command(ARM, 0, 0))
    assert (a.result, a.target_system, a.target_component) == (ACCEPTED, 7, 42)
    assert not v.armed
    assert not heartbeat(v, gcs).base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_heartbeat_identifies_a_px4_quadrotor(gcs: Gcs) -> None:
    """HEARTBEAT from (sysid, 1): quadrotor, PX4, custom mode, HOLD word; SYS_STATUS healthy + prearm."""
    v = VehicleCore(VehicleConfig(instance=2))
    msgs = {m.get_type(): m for f in v.heartbeat_frames() for m in gcs.parse(f)}
    hb = msgs["HEARTBEAT"]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (3, 1)
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == HOLD_WORD
    ss = msgs["SYS_STATUS"]
    for bits in (0x1 | 0x2 | 0x4 | 0x20, 0x10000000):
        assert ss.onboard_control_sensors_present & bits == bits
        assert ss.onboard_control_sensors_health & bits == bits
    assert msgs["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_ON_GROUND


def test_offboard_refused_without_setpoint_stream_and_accepted_with_one(gcs: Gcs) -> None:
    """DO_SET_MODE OFFBOARD: TEMPORARILY_REJECTED with no (or a stale) setpoint, ACCEPTED with a fresh one."""
    v = VehicleCore(VehicleConfig())
    ack(v, gcs, gcs.command(ARM, 1, 0))
    assert ack(v, gcs, gcs.command(SET_MODE, 129, 6, 0)).result == TEMP_REJECTED
    assert v.mode == MODE_HOLD
    send(v, gcs.setpoint(thrust=0.3))
    v.advance(1.02)  # the only setpoint is now older than the 1 s offboard-loss timeout
    assert ack(v, gcs, gcs.command(SET_MODE, 129, 6, 0)).result == TEMP_REJECTED
    send(v, gcs.setpoint(thrust=0.3))
    assert ack(v, gcs, gcs.command(SET_MODE, 129, 6, 0)).result == ACCEPTED
    assert v.mode == MODE_OFFBOARD and heartbeat(v, gcs).custom_mode == OFFBOARD_WORD


def test_offboard_loss_failsafe_hold_then_land_then_disarm(gcs: Gcs) -> None:
    """Over 1 s of simulation time without setpoints: HOLD (level, altitude kept), LAND, disarmed."""
    v = VehicleCore(VehicleConfig())
    fly_offboard(v, gcs, thrust=0.6, seconds=1.0)
    assert v.state[6] > 0.5 and v.mode == MODE_OFFBOARD
    last_sp = v.last_setpoint_s
    v.advance(0.96)  # 0.98 s since the last setpoint: still OFFBOARD
    assert v.mode == MODE_OFFBOARD
    assert heartbeat(v, gcs).custom_mode == OFFBOARD_WORD
    v.advance(0.04)
    assert v.mode == MODE_HOLD and v.failsafe
    hb = heartbeat(v, gcs)
    assert hb.custom_mode == HOLD_WORD and hb.system_status == mav.MAV_STATE_CRITICAL
    t_fs = next(t for t, e in v.events if e.startswith("failsafe"))
    assert 1.0 < t_fs - last_sp <= 1.0 + 2e-3
    z_hold = v.state[6]
    v.advance(1.5)  # hold: brakes, levels, keeps altitude
    assert v.mode == MODE_HOLD
    assert abs(v.state[0]) < 0.05 and abs(v.state[2]) < 0.05 and abs(v.state[7]) < 0.5
    v.advance(0.6)
    assert v.mode == MODE_LAND and heartbeat(v, gcs).custom_mode == LAND_WORD
    for _ in range(200):
        if not v.armed:
            break
        v.advance(0.1)
    assert v.landed and not v.armed and v.state[6] == 0.0
    names = [e for _, e in v.events]
    assert names.index("mode HOLD") < names.index("mode LAND") < names.index("disarmed")
    assert z_hold > 0.5
    hb = heartbeat(v, gcs)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_land_command_descends_at_land_speed_and_disarms(gcs: Gcs) -> None:
    """NAV_LAND (21): LAND mode, descent near 0.7 m/s, auto-disarm on the ground."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 5.0)))
    ack(v, gcs, gcs.command(ARM, 1, 0))
    assert ack(v, gcs, gcs.command(mav.MAV_CMD_NAV_LAND)).result == ACCEPTED
    assert v.mode == MODE_LAND
    v.advance(3.0)
    assert v.state[7] == pytest.approx(-0.7, abs=0.05)
    for _ in range(200):
        if not v.armed:
            break
        v.advance(0.1)
    assert not v.armed and v.landed and v.state[6] == 0.0


def test_duplicate_commands_are_idempotent(gcs: Gcs) -> None:
    """Retries (MAVSDK resends with confirmation 0) give the same ACK and no second state change."""
    v = VehicleCore(VehicleConfig())
    arm = gcs.command(ARM, 1, 0)
    assert [ack(v, gcs, arm).result for _ in range(3)] == [ACCEPTED] * 3
    assert [e for _, e in v.events].count("armed") == 1
    send(v, gcs.setpoint(thrust=0.5))
    offboard = gcs.command(SET_MODE, 129, 6, 0)
    assert [ack(v, gcs, offboard).result for _ in range(3)] == [ACCEPTED] * 3
    assert [e for _, e in v.events].count("mode OFFBOARD") == 1
    hold = gcs.command(SET_MODE, 129, 4, 3)
    assert [ack(v, gcs, hold).result for _ in range(2)] == [ACCEPTED] * 2
    assert v.mode == MODE_HOLD
    disarm = gcs.command(ARM, 0, 0)
    assert [ack(v, gcs, disarm).result for _ in range(2)] == [ACCEPTED] * 2
    assert [e for _, e in v.events].count("disarmed") == 1


def test_arm_with_a_non_boolean_param_is_denied(gcs: Gcs) -> None:
    """ARM with param1 NaN or 0.5 is DENIED: a malformed arm must neither arm nor disarm (in the air)."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 5.0)))
    assert ack(v, gcs, gcs.command(ARM, math.nan, 0)).result == mav.MAV_RESULT_DENIED and not v.armed
    ack(v, gcs, gcs.command(ARM, 1, 0))
    for junk in (math.nan, 0.5, math.inf):
        assert ack(v, gcs, gcs.command(ARM, junk, 21196)).result == mav.MAV_RESULT_DENIED
        assert v.armed


def test_unknown_command_is_unsupported(gcs: Gcs) -> None:
    """An unknown command gets UNSUPPORTED (and is counted), the vehicle state unchanged."""
    v = VehicleCore(VehicleConfig())
    a = ack(v, gcs, gcs.command(31999, 1, 2, 3))
    assert (a.command, a.result) == (31999, UNSUPPORTED)
    assert v.dropped["unsupported_command"] == 1 and not v.armed and v.mode == MODE_HOLD


def test_request_message_home_position_and_autopilot_version(gcs: Gcs) -> None:
    """REQUEST_MESSAGE 242 and 148 are answered (message + ACK); unique uid; capabilities."""
    uids = set()
    for instance in (0, 1, 2):
        v = VehicleCore(
            VehicleConfig(instance=instance, home_lat_deg=47.0, home_lon_deg=8.5, home_alt_m=500.0)
        )
        send(v, gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, 242, target=instance + 1))
        msgs = out_msgs(v, gcs)
        home = next(m for m in msgs if m.get_type() == "HOME_POSITION")
        assert (home.latitude, home.longitude, home.altitude) == (470000000, 85000000, 500000)
        a = next(m for m in msgs if m.get_type() == "COMMAND_ACK")
        assert (a.command, a.result) == (mav.MAV_CMD_REQUEST_MESSAGE, ACCEPTED)
        send(v, gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, 148, target=instance + 1))
        ver = next(m for m in out_msgs(v, gcs) if m.get_type() == "AUTOPILOT_VERSION")
        assert ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        assert ver.uid != 0
        uids.add(ver.uid)
    assert len(uids) == 3
    v = VehicleCore(VehicleConfig())
    assert ack(v, gcs, gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, 9999)).result == UNSUPPORTED


def test_set_message_interval_accepted(gcs: Gcs) -> None:
    """SET_MESSAGE_INTERVAL (as MAVSDK sends for EXTENDED_SYS_STATE) is ACCEPTED."""
    v = VehicleCore(VehicleConfig())
    assert ack(v, gcs, gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 1e6)).result == ACCEPTED


def test_parameter_protocol(gcs: Gcs) -> None:
    """PARAM_REQUEST_LIST lists all, READ by name/index, SET changes behaviour, bad SET refused."""
    v = VehicleCore(VehicleConfig())
    send(v, gcs.frame(gcs.mav.param_request_list_encode(1, 1)))
    values = out_msgs(v, gcs, "PARAM_VALUE")
    names = {p.param_id: p.param_value for p in values}
    assert set(names) == {"COM_OF_LOSS_T", "SIM_MASS", "SIM_THRUST_MAX"}
    assert all(p.param_count == 3 for p in values)
    assert names["SIM_MASS"] == pytest.approx(0.65)
    assert names["SIM_THRUST_MAX"] == pytest.approx(2 * 0.65 * 9.81, rel=1e-6)
    send(v, gcs.frame(gcs.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1)))
    (p,) = out_msgs(v, gcs, "PARAM_VALUE")
    assert (p.param_id, p.param_value) == ("COM_OF_LOSS_T", pytest.approx(1.0))
    send(v, gcs.frame(gcs.mav.param_request_read_encode(1, 1, b"", 1)))
    (p,) = out_msgs(v, gcs, "PARAM_VALUE")
    assert p.param_id == "SIM_MASS" and p.param_index == 1
    send(v, gcs.frame(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 3.0, mav.MAV_PARAM_TYPE_REAL32)))
    (p,) = out_msgs(v, gcs, "PARAM_VALUE")
    assert p.param_value == pytest.approx(3.0)
    send(v, gcs.frame(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", math.nan, mav.MAV_PARAM_TYPE_REAL32)))
    (p,) = out_msgs(v, gcs, "PARAM_VALUE")
    assert p.param_value == pytest.approx(3.0) and v.dropped["bad_param_set"] == 1
    # the new timeout is what the failsafe uses: 2 s without setpoints is no longer a loss
    fly_offboard(v, gcs, thrust=0.55, seconds=0.5)
    v.advance(2.0)
    assert v.mode == MODE_OFFBOARD
    v.advance(1.1)
    assert v.mode == MODE_HOLD and v.failsafe


def test_mavproxy_ftp_is_nakked(gcs: Gcs) -> None:
    """MAVLink FTP gets a NAK so MAVProxy falls back to the PARAM_* protocol."""
    v = VehicleCore(VehicleConfig())
    payload = bytes([1, 0, 0, 4] + [0] * 247)  # seq 1, session 0, OpenFileRO
    send(v, gcs.frame(gcs.mav.file_transfer_protocol_encode(0, 1, 1, payload)))
    (r,) = out_msgs(v, gcs, "FILE_TRANSFER_PROTOCOL")
    assert r.payload[3] == 129 and r.payload[5] == 4  # NAK of OpenFileRO
    assert (r.target_system, r.target_component) == (245, 190)


# ------------------------------------------------------------------------------ setpoints
def test_setpoint_validation_and_thrust_clamp(gcs: Gcs) -> None:
    """NaN / non-unit quaternions and NaN thrust are rejected and counted; thrust is clamped to [0, 1]."""
    v = VehicleCore(VehicleConfig())
    send(v, gcs.setpoint(q=(math.nan, 0.0, 0.0, 0.0), thrust=0.5))
    send(v, gcs.setpoint(q=(0.9, 0.0, 0.0, 0.0), thrust=0.5))
    send(v, gcs.setpoint(q=(1.0, 0.1, 0.0, 0.0), thrust=0.5))
    assert v.dropped["setpoint_bad_quaternion"] == 3
    send(v, gcs.setpoint(thrust=math.nan))
    send(v, gcs.setpoint(thrust=math.inf))
    assert v.dropped["setpoint_bad_thrust"] == 2
    assert v.last_setpoint_s == -math.inf  # nothing accepted: still no stream for OFFBOARD
    send(v, gcs.setpoint(thrust=1.5))
    assert v.setpoint.thrust_norm == 1.0
    send(v, gcs.setpoint(thrust=-0.5))
    assert v.setpoint.thrust_norm == 0.0
    send(v, gcs.setpoint(roll=0.2, thrust=0.3))
    assert v.setpoint.thrust_norm == pytest.approx(0.3) and v.setpoint.phi_rad == pytest.approx(0.2)
    # echoed in ATTITUDE_TARGET
    at = next(m for f in v.telemetry_frames() for m in gcs.parse(f) if m.get_type() == "ATTITUDE_TARGET")
    assert at.thrust == pytest.approx(0.3)


def test_rejected_setpoint_keeps_offboard_loss_clock_running(gcs: Gcs) -> None:
    """Only valid setpoints are proof of life: a stream of NaN thrust still triggers the failsafe."""
    v = VehicleCore(VehicleConfig())
    fly_offboard(v, gcs, thrust=0.6, seconds=0.4)
    for _ in range(60):
        send(v, gcs.setpoint(thrust=math.nan))
        v.advance(0.02)
    assert v.mode == MODE_HOLD and v.failsafe


def test_messages_for_another_system_are_dropped_and_counted(gcs: Gcs) -> None:
    """Commands and setpoints addressed to system 2 are ignored by system 1 (no ACK) and counted."""
    v = VehicleCore(VehicleConfig())
    send(v, gcs.command(ARM, 1, 0, target=2))
    send(v, gcs.setpoint(thrust=0.9, target=2))
    send(v, gcs.command(ARM, 1, 0, component=5))
    assert out_msgs(v, gcs) == []
    assert v.dropped["other_target"] == 3
    assert not v.armed and v.last_setpoint_s == -math.inf


def test_garbage_is_dropped_and_counted(gcs: Gcs) -> None:
    """Random bytes, truncated frames and bad CRCs never raise, never change state, and are counted."""
    v = VehicleCore(VehicleConfig())
    rng = random.Random(5)
    good = gcs.command(ARM, 1, 0)
    for _ in range(300):
        send(v, bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
    for n in range(1, len(good)):
        send(v, good[:n])
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    send(v, bytes(bad))
    assert not v.armed and out_msgs(v, gcs) == []
    d = v.codec.dropped
    assert d["truncated"] >= len(good) - 1 and d["bad_crc"] >= 1
    assert sum(d.values()) > 300
    send(v, b"")
    assert v.dropped["no_frame"] == 1
    # every datagram above was counted at least once, and the count is published in SYS_STATUS.errors_comm
    assert v.drop_count >= 300 + len(good) + 1
    ss = next(m for f in v.heartbeat_frames() for m in gcs.parse(f) if m.get_type() == "SYS_STATUS")
    assert ss.errors_comm == v.drop_count
    # a valid frame after the garbage still works
    assert ack(v, gcs, good).result == ACCEPTED


# ------------------------------------------------------------------------------ telemetry
def test_telemetry_is_stamped_with_simulation_time_and_consistent(gcs: Gcs) -> None:
    """LOCAL_POSITION_NED comes last, stamps equal simulation time, GLOBAL_POSITION_INT agrees with it."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(10.0, 20.0, 0.0)))
    v.advance(0.5)
    msgs = [m for f in v.telemetry_frames() for m in gcs.parse(f)]
    assert msgs[-1].get_type() == "LOCAL_POSITION_NED"
    lp = msgs[-1]
    assert (lp.x, lp.y, lp.z) == (pytest.approx(10.0), pytest.approx(-20.0), pytest.approx(0.0))
    assert all(m.time_boot_ms == 500 for m in msgs if hasattr(m, "time_boot_ms"))
    gp = next(m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT")
    lat0, lon0 = 47.397742, 8.545594
    n = math.radians(gp.lat / 1e7 - lat0) * 6378137.0
    e = math.radians(gp.lon / 1e7 - lon0) * 6378137.0 * math.cos(math.radians(lat0))
    assert n == pytest.approx(10.0, abs=0.02) and e == pytest.approx(-20.0, abs=0.02)
    assert gp.relative_alt == 0 and gp.alt == 488000


# ------------------------------------------------------------------------------ world clock
def make_world(n: int = 1, timeout_s: float = 0.5) -> World:
    """A lockstep world of n vehicles at 50 Hz."""
    return World(
        [VehicleCore(VehicleConfig(instance=i)) for i in range(n)],
        ClockConfig(mode="lockstep", period_s=0.02, lockstep_timeout_s=timeout_s),
    )


def test_lockstep_waits_for_the_gating_vehicle_then_times_out(gcs: Gcs) -> None:
    """One tick per setpoint for the tick; without one it waits, then steps after a bounded wait."""
    w = make_world()
    w.service(0.0)
    w.on_datagram(0, gcs.setpoint(thrust=0.5, time_ms=0), "gcs", 0.001)
    assert w.gating(0.001) == [0]
    w.service(0.002)
    assert w.ticks == 1
    for k in range(1, 10):  # a companion answering every tick
        w.on_datagram(0, gcs.setpoint(thrust=0.5, time_ms=w.tick_ms), "gcs", 0.002 + 0.001 * k)
        w.service(0.002 + 0.001 * k)
        assert w.ticks == k + 1
    # stale setpoint (stamped with an old tick) does not count
    w.on_datagram(0, gcs.setpoint(thrust=0.5, time_ms=w.tick_ms - 20), "gcs", 0.02)
    _, wake = w.service(0.02)
    assert w.ticks == 10
    assert wake == pytest.approx(0.02 + 0.5)
    for t in (0.1, 0.3, 0.519):
        w.service(t)
        assert w.ticks == 10  # time does not advance while the gating vehicle is silent
    w.service(0.521)
    assert w.ticks == 11 and w.lockstep_timeouts == 1
    assert w.gating(0.521) == []  # timed out: no longer gating, time follows the wall clock
    w.service(0.521 + 0.2)
    assert w.ticks == 21
    w.on_datagram(0, gcs.setpoint(thrust=0.5, time_ms=w.tick_ms), "gcs", 0.75)
    assert w.gating(0.75) == [0]  # gating again once it streams


def test_lockstep_waits_for_every_gating_vehicle(gcs: Gcs) -> None:
    """With two streaming vehicles, a tick needs both setpoints."""
    w = make_world(2)
    w.service(0.0)
    g2 = type(gcs)(system_id=246)
    w.on_datagram(0, gcs.setpoint(time_ms=0, target=1), "a", 0.001)
    w.on_datagram(1, g2.setpoint(time_ms=0, target=2), "b", 0.001)
    w.service(0.002)
    assert w.ticks == 1
    w.on_datagram(0, gcs.setpoint(time_ms=20, target=1), "a", 0.003)
    w.service(0.004)
    assert w.ticks == 1
    w.on_datagram(1, g2.setpoint(time_ms=20, target=2), "b", 0.005)
    w.service(0.006)
    assert w.ticks == 2


def test_before_the_start_a_vehicle_gates_while_its_link_is_alive_not_while_it_repeats_setpoints(gcs: Gcs) -> None:
    """A companion answers tick 0 once (tests/test_weather_arming.py); the world frozen at t = 0 keeps it in
    the barrier while anything of it is heard within gate_silence_s (its 1 Hz HEARTBEAT suffices), so a second
    companion arriving seconds later still starts the world with both; a companion gone silent drops out."""
    w = World([VehicleCore(VehicleConfig(instance=i)) for i in range(2)],
              ClockConfig(mode="lockstep", expect=2, gate_silence_s=3.0))
    g2 = type(gcs)(system_id=246)
    hb = gcs.frame(gcs.mav.heartbeat_encode(18, 8, 0, 0, 4, 3))
    w.service(0.0)
    w.on_datagram(0, gcs.setpoint(time_ms=0, target=1), "a", 0.01)  # once
    assert w.gating(0.01) == [0]
    for t in (1.0, 2.0, 3.0, 4.0, 5.0):  # its heartbeat alone, for seconds
        w.on_datagram(0, hb, "a", t)
        w.service(t)
        assert w.gating(t + 0.5) == [0] and w.ticks == 0
    w.on_datagram(1, g2.setpoint(time_ms=0, target=2), "b", 5.2)
    w.service(5.2)
    assert w.started and w.ticks == 1  # both answered tick 0: the world starts
    # a companion that answered once and then fell silent stops gating after gate_silence_s
    w = World([VehicleCore(VehicleConfig(instance=i)) for i in range(2)],
              ClockConfig(mode="lockstep", expect=2, gate_silence_s=3.0))
    w.service(0.0)
    w.on_datagram(0, gcs.setpoint(time_ms=0, target=1), "a", 0.01)
    assert w.gating(2.9) == [0] and w.gating(3.02) == []
    w.on_datagram(1, g2.setpoint(time_ms=0, target=2), "b", 3.1)
    w.service(3.1)
    assert not w.started and w.ticks == 0


def run_scripted_world(gcs_cls: type) -> tuple[list[tuple[float, ...]], list[bytes]]:
    """A fixed input script through a lockstep world: arm, offboard, varying setpoints, a gap."""
    gcs = gcs_cls()
    w = make_world(timeout_s=0.1)
    wall = 0.0
    sent: list[bytes] = []
    states: list[tuple[float, ...]] = []
    out, _ = w.service(wall)
    w.on_datagram(0, gcs.setpoint(thrust=0.5, time_ms=0), "gcs", wall)
    w.on_datagram(0, gcs.command(ARM, 1, 0), "gcs", wall)
    w.on_datagram(0, gcs.command(SET_MODE, 129, 6, 0), "gcs", wall)
    for k in range(300):
        wall += 0.003
        if not 120 <= k < 140:  # a gap: the bounded wait kicks in
            roll = 0.2 * math.sin(0.05 * k)
            w.on_datagram(0, gcs.setpoint(roll=roll, pitch=-0.1, thrust=0.62, time_ms=w.tick_ms), "gcs", wall)
        out, _ = w.service(wall)
        sent += [d for _, d, _ in out]
        states.append(w.vehicles[0].state)
    return states, sent


def test_lockstep_is_deterministic(gcs: Gcs) -> None:
    """The same inputs give bit-identical trajectories and telemetry."""
    s1, o1 = run_scripted_world(type(gcs))
    s2, o2 = run_scripted_world(type(gcs))
    assert s1 == s2 and o1 == o2
    assert s1[-1][6] > 0.1  # it really flew


def test_world_heartbeat_follows_the_wall_clock_without_drift(gcs: Gcs) -> None:
    """Serviced at irregular wall times, the world emits HEARTBEATs at 1 Hz (30 +- 1 in 30 s)."""
    w = World([VehicleCore(VehicleConfig())], ClockConfig(mode="realtime"))
    rng = random.Random(1)
    wall, beats = 0.0, 0
    while wall < 30.0:
        out, wake = w.service(wall)
        beats += sum(1 for _, d, _ in out for m in gcs.parse(d) if m.get_type() == "HEARTBEAT")
        wall = max(wake, wall) + rng.uniform(0.0, 0.3)
    assert 29 <= beats <= 31, beats
    assert w.time_s == pytest.approx(wall, abs=0.5)


def test_realtime_speedup(gcs: Gcs) -> None:
    """Realtime x2: simulation time is twice the wall time."""
    w = World([VehicleCore(VehicleConfig())], ClockConfig(mode="realtime", speedup=2.0))
    wall = 0.0
    while wall < 3.0:
        _, wake = w.service(wall)
        wall = max(wake, wall + 0.001)
    assert w.time_s == pytest.approx(2 * wall, abs=0.05)


def test_disarm_in_the_air_is_denied_unless_forced(gcs: Gcs) -> None:
    """PX4 semantics: disarm while flying is DENIED; with the force magic 21196 it is accepted."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 5.0)))
    ack(v, gcs, gcs.command(ARM, 1, 0))
    assert ack(v, gcs, gcs.command(ARM, 0, 0)).result == mav.MAV_RESULT_DENIED and v.armed
    assert ack(v, gcs, gcs.command(ARM, 0, 21196)).result == ACCEPTED and not v.armed


def test_hold_after_arming_in_the_air_keeps_altitude(gcs: Gcs) -> None:
    """Armed at 5 m in HOLD the internal controller holds altitude and position."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(1.0, -1.0, 5.0)))
    ack(v, gcs, gcs.command(ARM, 1, 0))
    v.advance(3.0)
    assert v.mode == MODE_HOLD and v.state[6] == pytest.approx(5.0, abs=0.05)
    assert abs(v.state[8] - 1.0) < 0.05 and abs(v.state[10] + 1.0) < 0.05


def test_mode_land_via_do_set_mode(gcs: Gcs) -> None:
    """DO_SET_MODE (129, 4, 6) selects LAND; an unknown main mode is UNSUPPORTED."""
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 2.0)))
    ack(v, gcs, gcs.command(ARM, 1, 0))
    assert ack(v, gcs, gcs.command(SET_MODE, 129, 4, 6)).result == ACCEPTED
    assert v.mode == MODE_LAND and heartbeat(v, gcs).custom_mode == LAND_WORD
    assert ack(v, gcs, gcs.command(SET_MODE, 129, 9, 0)).result == UNSUPPORTED
    assert v.mode == MODE_LAND


# ------------------------------------------------------------------ message intervals and requests
ESS = mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
DEFAULT_SAMPLE = ["ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "ATTITUDE_TARGET", "LOCAL_POSITION_NED"]


def sample_kinds(v: VehicleCore, gcs: Gcs) -> list[str]:
    """The message types of one telemetry sample, in order."""
    return [m.get_type() for f in v.telemetry_frames() for m in gcs.parse(f)]


def ticks_with(v: VehicleCore, gcs: Gcs, kind: str, ticks: int) -> list[int]:
    """Over `ticks` 50 Hz control periods (advance, then sample, as the World does): the ticks whose sample holds
    `kind`."""
    out = []
    for k in range(ticks):
        v.advance(0.02)
        if kind in sample_kinds(v, gcs):
            out.append(k)
    return out


def test_default_telemetry_sample_is_unchanged(gcs: Gcs) -> None:
    """Without any interval set: the five streamed messages in every sample, in this order, LOCAL_POSITION_NED
    last; ATTITUDE_TARGET only once a setpoint arrived; EXTENDED_SYS_STATE joins when the landed state changes
    (and in the first sample, which reports it for the first time), as SYSTEM_TIME does (1 Hz of simulation
    time from the first sample on: tests/test_clock_sim.py)."""
    v = VehicleCore(VehicleConfig())
    first = ["ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "EXTENDED_SYS_STATE",
             "LOCAL_POSITION_NED"]
    assert sample_kinds(v, gcs) == first
    assert sample_kinds(v, gcs) == [k for k in DEFAULT_SAMPLE if k != "ATTITUDE_TARGET"]
    send(v, gcs.setpoint(thrust=0.6))
    ack(v, gcs, gcs.command(ARM, 1, 0))
    ack(v, gcs, gcs.command(SET_MODE, 129, 6, 0))
    assert sample_kinds(v, gcs) == DEFAULT_SAMPLE
    for _ in range(10):  # lift-off: the landed state changes once
        send(v, gcs.setpoint(thrust=0.6, time_ms=v.time_boot_ms))
        v.advance(0.02)
        kinds = sample_kinds(v, gcs)
        if "EXTENDED_SYS_STATE" in kinds:
            assert kinds == DEFAULT_SAMPLE[:4] + ["EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"]
            break
    else:
        raise AssertionError("no EXTENDED_SYS_STATE when the vehicle lifted off")
    assert sample_kinds(v, gcs) == DEFAULT_SAMPLE


def test_set_message_interval_paces_local_position_in_simulation_time(gcs: Gcs) -> None:
    """LOCAL_POSITION_NED at 200000 us appears in every 10th 50 Hz sample (the others keep every sample);
    -1 stops it; 0 restores every sample. Each change is ACCEPTED."""
    v = VehicleCore(VehicleConfig())
    assert ack(v, gcs, gcs.command(SET_INTERVAL, LPN, 200000)).result == ACCEPTED
    ticks = ticks_with(v, gcs, "LOCAL_POSITION_NED", 100)
    assert ticks == list(range(0, 100, 10)), ticks
    assert ticks_with(v, gcs, "ATTITUDE", 20) == list(range(20))
    assert sample_kinds(v, gcs)[-1] == "GLOBAL_POSITION_INT"  # LOCAL_POSITION_NED was not due at this sample
    assert ack(v, gcs, gcs.command(SET_INTERVAL, LPN, -1)).result == ACCEPTED
    assert ticks_with(v, gcs, "LOCAL_POSITION_NED", 100) == []
    assert ack(v, gcs, gcs.command(SET_INTERVAL, LPN, 0)).result == ACCEPTED
    assert ticks_with(v, gcs, "LOCAL_POSITION_NED", 20) == list(range(20))
    assert sample_kinds(v, gcs) == [k for k in DEFAULT_SAMPLE if k != "ATTITUDE_TARGET"]


def test_message_interval_keeps_its_grid_at_any_ratio(gcs: Gcs) -> None:
    """An interval that is not a multiple of the sample period is met on average (30 ms at 20 ms samples:
    100 in 3 s, never two in a row closer than one sample); faster than the samples means every sample."""
    v = VehicleCore(VehicleConfig())
    ack(v, gcs, gcs.command(SET_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 30000))
    ticks = ticks_with(v, gcs, "ATTITUDE", 150)
    assert len(ticks) == 100 and set(b - a for a, b in zip(ticks, ticks[1:], strict=False)) == {1, 2}
    ack(v, gcs, gcs.command(SET_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 1000))
    assert ticks_with(v, gcs, "ATTITUDE", 10) == list(range(10))


def test_message_intervals_are_per_vehicle(gcs: Gcs) -> None:
    """An interval set on system 1 changes nothing on system 2 of the same world."""
    w = World([VehicleCore(VehicleConfig(instance=i)) for i in range(2)], ClockConfig(mode="realtime"))
    w.on_datagram(0, gcs.command(SET_INTERVAL, LPN, -1, target=1), "gcs", 0.0)
    assert [m.result for d, _ in w.vehicles[0].take_outbox() for m in gcs.parse(d)] == [ACCEPTED]
    wall, counts = 0.0, {1: 0, 2: 0}
    while wall < 1.0:
        out, wake = w.service(wall)
        for _, data, _ in out:
            for m in gcs.parse(data):
                if m.get_type() == "LOCAL_POSITION_NED":
                    counts[m.get_srcSystem()] += 1
        wall = max(wake, wall + 0.001)
    assert counts[1] == 0 and counts[2] >= 45, counts


def test_message_interval_runs_on_simulation_time_not_on_calls(gcs: Gcs) -> None:
    """While lockstep time is frozen at 0 (waiting for companions), the World keeps sampling by wall time: the
    default streams come every sample, an interval message once (its next one is due in simulation time)."""
    v = VehicleCore(VehicleConfig())
    w = World([v], ClockConfig(mode="lockstep", expect=1))
    w.on_datagram(0, gcs.command(SET_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 100000), "gcs", 0.0)
    kinds = []
    for k in range(50):
        out, _ = w.service(0.02 * k + 1e-6)
        kinds += [m.get_type() for _, data, _ in out for m in gcs.parse(data)]
    assert w.time_s == 0.0
    assert kinds.count("LOCAL_POSITION_NED") >= 30 and kinds.count("ATTITUDE") == 1


def test_interval_streams_a_requested_message_and_moves_a_heartbeat_one(gcs: Gcs) -> None:
    """HOME_POSITION (by default only on request) at 1 s streams in every 50th sample, before LOCAL_POSITION_NED;
    EXTENDED_SYS_STATE at 1 s (what MAVSDK asks for) leaves the wall-clock heartbeat group for simulation time;
    -1 silences it entirely, even on a landed-state change; 0 puts it back with the heartbeat."""
    v = VehicleCore(VehicleConfig())
    ack(v, gcs, gcs.command(SET_INTERVAL, mav.MAVLINK_MSG_ID_HOME_POSITION, 1e6))
    assert ticks_with(v, gcs, "HOME_POSITION", 120) == [0, 50, 100]  # t = 0.02, 1.02, 2.02 s; now 2.40 s
    v.advance(0.62)
    kinds = sample_kinds(v, gcs)
    # SYSTEM_TIME (1 Hz by default, on the same 1 s grid here) sits between them
    assert kinds[-3:] == ["HOME_POSITION", "SYSTEM_TIME", "LOCAL_POSITION_NED"], kinds

    def group() -> list[str]:
        return [m.get_type() for f in v.heartbeat_frames() for m in gcs.parse(f)]

    assert group() == ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE"]
    ack(v, gcs, gcs.command(SET_INTERVAL, ESS, 1e6))
    assert group() == ["HEARTBEAT", "SYS_STATUS"]
    assert ticks_with(v, gcs, "EXTENDED_SYS_STATE", 100) == [0, 50]
    ack(v, gcs, gcs.command(SET_INTERVAL, ESS, -1))
    v.landed = False  # a landed-state change: no frame for it either
    assert group() == ["HEARTBEAT", "SYS_STATUS"] and ticks_with(v, gcs, "EXTENDED_SYS_STATE", 60) == []
    ack(v, gcs, gcs.command(SET_INTERVAL, ESS, 0))
    assert group() == ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE"]


def test_set_message_interval_refusals(gcs: Gcs) -> None:
    """NaN or negative (other than -1) intervals and HEARTBEAT (the link's liveness, the shell's wall clock) are
    DENIED; a message the vehicle cannot send is UNSUPPORTED; nothing changes."""
    v = VehicleCore(VehicleConfig())
    for params, result in (((LPN, math.nan), mav.MAV_RESULT_DENIED), ((math.nan, 1e5), mav.MAV_RESULT_DENIED),
                           ((LPN, -5), mav.MAV_RESULT_DENIED), ((0, 2e6), mav.MAV_RESULT_DENIED),
                           ((9999, 1e5), UNSUPPORTED)):
        assert ack(v, gcs, gcs.command(SET_INTERVAL, *params)).result == result, params
    assert ticks_with(v, gcs, "LOCAL_POSITION_NED", 5) == list(range(5))


def test_get_message_interval_reports_the_schedule(gcs: Gcs) -> None:
    """MESSAGE_INTERVAL answers GET_MESSAGE_INTERVAL: the sample period by default, what was set, -1 for a
    disabled or request-only message, 1 s for the heartbeat group; UNSUPPORTED for an unknown message."""
    v = VehicleCore(VehicleConfig())

    def interval(msg_id: int) -> int:
        send(v, gcs.command(GET_INTERVAL, msg_id))
        msgs = out_msgs(v, gcs)
        assert [m.get_type() for m in msgs] == ["MESSAGE_INTERVAL", "COMMAND_ACK"] and msgs[1].result == ACCEPTED
        assert msgs[0].message_id == msg_id
        return msgs[0].interval_us

    assert interval(LPN) == 20000
    assert interval(mav.MAVLINK_MSG_ID_HOME_POSITION) == -1
    assert interval(ESS) == 1000000
    ack(v, gcs, gcs.command(SET_INTERVAL, LPN, 200000))
    assert interval(LPN) == 200000
    ack(v, gcs, gcs.command(SET_INTERVAL, LPN, -1))
    assert interval(LPN) == -1
    assert ack(v, gcs, gcs.command(GET_INTERVAL, 9999)).result == UNSUPPORTED


def test_request_message_sends_exactly_one_reply_to_the_requester(gcs: Gcs) -> None:
    """REQUEST_MESSAGE: AUTOPILOT_VERSION and HOME_POSITION once each, to the requester's address, before the
    ACCEPTED ACK; a streamed message once now even when its stream is off; an unknown id UNSUPPORTED and no
    reply; ATTITUDE_TARGET before any setpoint FAILED (nothing to report yet)."""
    v = VehicleCore(VehicleConfig())
    me = ("127.0.0.1", 5000)  # the address `send` and `ack` use: one ground station
    for msg_id, kind in ((mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION"),
                         (mav.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION")):
        send(v, gcs.command(REQUEST, msg_id), me)
        out = v.take_outbox()
        assert [addr for _, addr in out] == [me, me]
        msgs = [m for data, _ in out for m in gcs.parse(data)]
        assert [m.get_type() for m in msgs] == [kind, "COMMAND_ACK"]
        assert (msgs[1].command, msgs[1].result) == (REQUEST, ACCEPTED)
        assert v.telemetry_frames() and out_msgs(v, gcs) == []  # nothing more queued: it is not a stream
    ack(v, gcs, gcs.command(SET_INTERVAL, LPN, -1))
    send(v, gcs.command(REQUEST, LPN))
    assert [m.get_type() for m in out_msgs(v, gcs)] == ["LOCAL_POSITION_NED", "COMMAND_ACK"]
    assert ack(v, gcs, gcs.command(REQUEST, 9999)).result == UNSUPPORTED
    assert ack(v, gcs, gcs.command(REQUEST, mav.MAVLINK_MSG_ID_ATTITUDE_TARGET)).result == mav.MAV_RESULT_FAILED
    assert ack(v, gcs, gcs.command(REQUEST, math.nan)).result == mav.MAV_RESULT_DENIED


def test_every_message_frames_the_same_through_simlink_wire_and_pymavlink(gcs: Gcs) -> None:
    """One encoder per message: its wire-order fields framed by simlink.wire are pymavlink's bytes, and the
    message rebuilt from them for signed links decodes to the same fields."""
    from simlink.endpoint import telemetry
    from simlink.endpoint.telemetry import MESSAGES, PACKERS, ned_of

    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(3.0, -4.0, 2.0)))
    fly_offboard(v, gcs, thrust=0.55, seconds=0.2)
    k = ned_of(v.state, v.time_s)
    for msg_id, m in MESSAGES.items():
        fields = m.encode(v, k)
        assert fields is not None
        mav_ = v.codec.mav
        seq = mav_.seq
        fast = PACKERS[msg_id].frame(mav_, *fields)
        mav_.seq = seq
        ref = v.codec.pack(m.message(fields))
        assert fast == ref, m.cls.msgname
    assert telemetry.SAMPLE_ORDER[-1] is telemetry.LOCAL_POSITION_NED


def test_telemetry_values_follow_companion_frames(gcs: Gcs) -> None:
    """ATTITUDE and LOCAL_POSITION_NED carry the state through companion.frames (NWU -> NED), stamped with the
    simulation time: the inlined conversion of the sample is the frames module's."""
    from companion.frames import euler_nwu_to_ned, nwu_to_ned

    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(3.0, -4.0, 2.0), spawn_yaw_rad=0.4))
    fly_offboard(v, gcs, thrust=0.58, seconds=0.3)
    send(v, gcs.setpoint(roll=0.1, pitch=-0.2, yaw=0.3, thrust=0.6, time_ms=v.time_boot_ms))
    v.advance(0.1)
    msgs = {m.get_type(): m for f in v.telemetry_frames() for m in gcs.parse(f)}
    phi, p, th, q, psi, r, z, vz, x, vx, y, vy = v.state
    att, lp = msgs["ATTITUDE"], msgs["LOCAL_POSITION_NED"]
    assert (att.roll, att.pitch, att.yaw) == pytest.approx(euler_nwu_to_ned(phi, th, psi), abs=1e-6)
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx(nwu_to_ned(p, q, r), abs=1e-6)
    assert (lp.x, lp.y, lp.z) == pytest.approx(nwu_to_ned(x, y, z), abs=1e-5)
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx(nwu_to_ned(vx, vy, vz), abs=1e-5)
    assert att.time_boot_ms == lp.time_boot_ms == v.time_boot_ms == 400


def test_announcing_heartbeat_shows_the_new_state(gcs: Gcs) -> None:
    """The HEARTBEAT queued with a state change's STATUSTEXT (ahead of the ACK) already shows the change; both
    announcements of the offboard-loss failsafe show HOLD with system_status CRITICAL."""
    v = VehicleCore(VehicleConfig())
    send(v, gcs.setpoint(thrust=0.6))
    ack(v, gcs, gcs.command(ARM, 1, 0))
    send(v, gcs.command(SET_MODE, 129, 6, 0))
    msgs = out_msgs(v, gcs)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "STATUSTEXT", "COMMAND_ACK"]
    assert msgs[0].custom_mode == OFFBOARD_WORD and msgs[1].text == "mode OFFBOARD"
    fly_offboard(v, gcs, thrust=0.6, seconds=0.4)
    out_msgs(v, gcs)
    v.advance(1.1)
    msgs = out_msgs(v, gcs)
    beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts == ["mode HOLD", "failsafe: offboard setpoints lost"]
    assert [(b.custom_mode, b.system_status) for b in beats] == [(HOLD_WORD, mav.MAV_STATE_CRITICAL)] * 2


# ------------------------------------------------------------------ the rooms behind the facade
def test_commander_is_a_pure_state_machine() -> None:
    """The commander alone, time passed in: OFFBOARD needs a fresh setpoint, arming and entering HOLD are reported
    as transitions, loss of setpoints fails safe to HOLD, LAND after the hold time, disarm a second after landing."""
    from simlink.autopilot.commander import FAILSAFE_TEXT, Commander

    c = Commander(offboard_loss_timeout_s=1.0, failsafe_hold_s=2.0)
    assert c.command(SET_MODE, (129, 6, 0, math.nan), 5.0, -math.inf, True) == TEMP_REJECTED
    assert c.command(ARM, (1, 0, math.nan, math.nan), 5.0, -math.inf, True) == ACCEPTED
    assert c.command(SET_MODE, (129, 6, 0, math.nan), 5.0, 4.5, True) == ACCEPTED
    assert [(t.text, t.armed, t.hold) for t in c.take_transitions()] == [("armed", True, False),
                                                                         ("mode OFFBOARD", False, False)]
    assert c.command(31999, (0, 0, 0, 0), 5.0, 4.5, True) is None  # not a commander command
    c.supervise(6.0, 5.0, landed=False, landed_since_s=0.0)
    assert c.mode == MODE_OFFBOARD and c.take_transitions() == []
    c.supervise(6.01, 5.0, landed=False, landed_since_s=0.0)
    assert c.mode == MODE_HOLD and c.failsafe and c.system_status == mav.MAV_STATE_CRITICAL
    assert [(t.t_s, t.text, t.hold) for t in c.take_transitions()] == [(6.01, "mode HOLD", True),
                                                                       (6.01, FAILSAFE_TEXT, False)]
    c.supervise(8.01, 5.0, landed=False, landed_since_s=0.0)
    assert c.mode == MODE_LAND
    c.supervise(9.0, 5.0, landed=True, landed_since_s=8.5)
    assert c.armed
    c.supervise(9.5, 5.0, landed=True, landed_since_s=8.5)
    assert not c.armed and c.mode == MODE_HOLD and not c.failsafe
    assert [t.text for t in c.take_transitions()] == ["mode LAND", "disarmed"]


def test_hold_and_land_are_the_translation_controller_with_the_vehicle_gains() -> None:
    """HOLD/LAND are companion.translation.control with HOLD_GAINS/LAND_GAINS: the same law as the vehicle's former
    bare gains (brake 1.5 1/s; altitude 2, 3; land speed error 2), to rounding, wherever the thrust is not zero."""
    from simlink.autopilot.holdland import HoldLand

    af = VehicleConfig().airframe
    ctl = HoldLand.for_airframe(af, math.radians(20.0), 0.7, target_altitude_m=5.0)
    rng = random.Random(3)
    for _ in range(300):
        s = (rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-0.3, 0.3), 0.0, rng.uniform(-3, 3), 0.0,
             rng.uniform(3.0, 7.0), rng.uniform(-1.0, 1.0), 1.0, rng.uniform(-2, 2), 2.0, rng.uniform(-2, 2))
        phi, _, th, _, psi, _, z, vz, _, vx, _, vy = s
        for mode, cmd in (("hold", ctl.hold(s)), ("land", ctl.land(s))):
            az = -2.0 * (vz + 0.7) if mode == "land" else -2.0 * (z - 5.0) - 3.0 * vz
            u1 = min(af.max_thrust_n, max(0.0, af.mass_kg * (af.g_mps2 + az) / max(0.5, math.cos(phi) * math.cos(th))))
            if u1 == 0.0:
                continue  # zero thrust: the translation controller levels, the former code tilted to the limit
            ux, uy = -1.5 * vx / (u1 / af.mass_kg), -1.5 * vy / (u1 / af.mass_kg)
            phi_d = math.asin(max(-1.0, min(1.0, ux * math.sin(psi) - uy * math.cos(psi))))
            th_d = math.asin(max(-1.0, min(1.0, (ux * math.cos(psi) + uy * math.sin(psi)) / math.cos(phi_d))))
            lim = math.radians(20.0)
            assert cmd.thrust_norm * af.max_thrust_n == pytest.approx(u1, rel=1e-12, abs=1e-12)
            assert cmd.phi_rad == pytest.approx(max(-lim, min(lim, phi_d)), abs=1e-12)
            assert cmd.theta_rad == pytest.approx(max(-lim, min(lim, th_d)), abs=1e-12)
            assert cmd.psi_rad == psi
