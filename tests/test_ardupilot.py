"""The ArduCopter personality (simlink/autopilot/ardupilot.py) driven in memory, and the companion's dialects against
it."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav
from test_sim_protocol import ack, heartbeat, out_msgs, send

from companion.control.translation import VehicleModel
from companion.core import Companion, CompanionConfig
from companion.link.codec import Codec
from companion.vehicle import dialect
from mission.engines.batch import Batch
from mission.spec.schema import Mission, load
from simlink.autopilot import ardupilot as ap
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore

if TYPE_CHECKING:
    from conftest import Gcs

G = 9.81
ACCEPTED, FAILED, DENIED = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_FAILED, mav.MAV_RESULT_DENIED
ARM, SET_MODE, NAV_LAND = mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_NAV_LAND
CUSTOM = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
THRUST = ap.GUID_OPTIONS_THRUST


def copter(*, spawn_up_m: float = 0.0, **ardu: Any) -> VehicleCore:
    """An ArduCopter-personality vehicle (spawned in the air it hangs from the crane until armed)."""
    return VehicleCore(VehicleConfig(autopilot="ardupilot", spawn_pos_nwu_m=(0.0, 0.0, spawn_up_m),
                                     ardupilot=ap.ArduParams(**ardu)))


def set_mode(v: VehicleCore, gcs: Gcs, number: int) -> int:
    return ack(v, gcs, gcs.command(SET_MODE, CUSTOM, number, 0)).result


def fly(v: VehicleCore, gcs: Gcs, seconds: float, **setpoint: Any) -> None:
    """`seconds` of SET_ATTITUDE_TARGET every 20 ms (no setpoint at all when `setpoint` is empty)."""
    for _ in range(round(seconds / 0.02)):
        if setpoint:
            send(v, gcs.setpoint(time_ms=v.time_boot_ms, **setpoint))
        v.advance(0.02)


def param(v: VehicleCore, gcs: Gcs, name: str, value: float | None = None) -> Any:
    """PARAM_SET (value given) or PARAM_REQUEST_READ of `name`: the one PARAM_VALUE it answers with."""
    if value is None:
        send(v, gcs.frame(gcs.mav.param_request_read_encode(1, 1, name.encode(), -1)))
    else:
        send(v, gcs.frame(gcs.mav.param_set_encode(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32)))
    (pv,) = out_msgs(v, gcs, "PARAM_VALUE")
    return pv


# ------------------------------------------------------------------------------------- HEARTBEAT, modes
def test_heartbeat_names_every_mode_as_pymavlink_does(gcs: Gcs) -> None:
    """ARDUPILOTMEGA quadrotor; custom_mode = the ArduCopter number, named by pymavlink's mode_string_v10 (what
    MAVProxy shows) as ours; base_mode = 1|16|64, +8 in the position-controlled modes (not GUIDED_NOGPS),
    +128 armed."""
    v = copter()
    hb = heartbeat(v, gcs)
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert hb.base_mode == 1 | 16 | 64 and hb.system_status == mav.MAV_STATE_STANDBY
    assert mavutil.mode_string_v10(hb) == "STABILIZE"
    acm = mavutil.mode_mapping_acm
    for number in ap.FLOWN:
        if number in ap.NOT_ARMABLE:
            assert ack(v, gcs, gcs.command(ARM, 0, 0)).result == ACCEPTED
        assert set_mode(v, gcs, number) == ACCEPTED
        hb = heartbeat(v, gcs)
        assert hb.custom_mode == number
        assert mavutil.mode_string_v10(hb) == acm[number] == ap.NAMES[number] == v.mode_name
        guided_flag = 8 if number in (ap.GUIDED, ap.LOITER, ap.RTL, ap.POSHOLD, ap.BRAKE) else 0
        assert hb.base_mode & ~128 == 1 | 16 | 64 | guided_flag, ap.NAMES[number]
        if number not in ap.NOT_ARMABLE:
            assert ack(v, gcs, gcs.command(ARM, 1, 0)).result == ACCEPTED
            assert heartbeat(v, gcs).base_mode & 128


def test_set_mode_message_and_refusals(gcs: Gcs) -> None:
    """SET_MODE (MAVProxy, pymavlink set_mode) switches as DO_SET_MODE does; a mode the simulator does not fly
    (AUTO) is FAILED, a base_mode without CUSTOM_MODE_ENABLED DENIED; NAV_LAND is LAND; nothing changes on a
    refusal. The PX4 personality still ignores SET_MODE."""
    v = copter()
    send(v, gcs.frame(gcs.mav.set_mode_encode(1, CUSTOM, ap.GUIDED_NOGPS)))
    assert heartbeat(v, gcs).custom_mode == ap.GUIDED_NOGPS
    assert set_mode(v, gcs, ap.AUTO) == FAILED
    assert ack(v, gcs, gcs.command(SET_MODE, 0, ap.LOITER, 0)).result == DENIED
    assert heartbeat(v, gcs).custom_mode == ap.GUIDED_NOGPS
    assert ack(v, gcs, gcs.command(NAV_LAND)).result == ACCEPTED
    assert v.mode_name == "LAND"
    px4 = VehicleCore(VehicleConfig())
    send(px4, gcs.frame(gcs.mav.set_mode_encode(1, CUSTOM, ap.GUIDED_NOGPS)))
    assert px4.mode_name == "HOLD" and px4.dropped["unhandled_message"] == 1


def test_arming_as_arducopter(gcs: Gcs) -> None:
    """Arming is refused in LAND/RTL (not armable) and idempotent; a disarm in the air needs 21196; LAND disarms
    1 s after touchdown."""
    v = copter(spawn_up_m=2.0)
    assert set_mode(v, gcs, ap.LAND) == ACCEPTED
    assert ack(v, gcs, gcs.command(ARM, 1, 0)).result == FAILED and not v.armed
    assert set_mode(v, gcs, ap.GUIDED_NOGPS) == ACCEPTED
    assert ack(v, gcs, gcs.command(ARM, 1, 0)).result == ACCEPTED
    assert ack(v, gcs, gcs.command(ARM, 1, 0)).result == ACCEPTED  # MAVSDK's retry
    fly(v, gcs, 0.2)
    assert not v.landed and heartbeat(v, gcs).system_status == mav.MAV_STATE_ACTIVE
    assert ack(v, gcs, gcs.command(ARM, 0, 0)).result == FAILED and v.armed
    assert set_mode(v, gcs, ap.LAND) == ACCEPTED
    fly(v, gcs, 6.0)  # 2 m at 0.7 m/s: on the ground after ~3 s, disarmed 1 s later
    assert v.landed and not v.armed
    assert heartbeat(v, gcs).system_status == mav.MAV_STATE_STANDBY


# --------------------------------------------------------------------------------------------- params
def test_parameters_over_the_param_protocol(gcs: Gcs) -> None:
    """PARAM_REQUEST_LIST lists ArduCopter's parameters (GUID_OPTIONS as INT32); PARAM_SET takes GUID_OPTIONS and
    GUID_TIMEOUT in range and answers with the value kept; MOT_THST_HOVER is the airframe's hover thrust."""
    v = copter()
    send(v, gcs.frame(gcs.mav.param_request_list_encode(1, 1)))
    listed = {p.param_id: p for p in out_msgs(v, gcs, "PARAM_VALUE")}
    assert set(listed) == {"GUID_OPTIONS", "GUID_TIMEOUT", "MOT_THST_HOVER", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN",
                           "SIM_MASS", "SIM_THRUST_MAX", "ATC_ANGLE_BOOST"}
    boost = listed["ATC_ANGLE_BOOST"]
    assert (boost.param_value, boost.param_type) == (0.0, mav.MAV_PARAM_TYPE_INT8)
    assert param(v, gcs, "ATC_ANGLE_BOOST", 1).param_value == 0.0  # the ideal loop boosts nothing: read only
    assert listed["GUID_OPTIONS"].param_type == mav.MAV_PARAM_TYPE_INT32
    assert (listed["GUID_OPTIONS"].param_value, listed["GUID_TIMEOUT"].param_value) == (0.0, 3.0)
    assert listed["MOT_THST_HOVER"].param_value == 0.5  # paper airframe: max thrust 2 m g
    assert param(v, gcs, "GUID_OPTIONS", 8).param_value == 8 and v.cfg.ardupilot.thrust_mode
    assert param(v, gcs, "GUID_OPTIONS", 2.5).param_value == 8  # not an integer: refused, value kept
    assert param(v, gcs, "GUID_TIMEOUT", 7.0).param_value == 3.0  # outside 0.1..5
    assert param(v, gcs, "GUID_TIMEOUT", 1.5).param_value == 1.5
    assert param(v, gcs, "MOT_THST_HOVER", 0.3).param_value == 0.5  # derived from the airframe
    assert param(v, gcs, "SIM_THRUST_MAX", 4 * 0.65 * G).param_value == pytest.approx(4 * 0.65 * G)
    assert param(v, gcs, "MOT_THST_HOVER").param_value == pytest.approx(0.25)
    assert v.dropped["bad_param_set"] == 4  # GUID_OPTIONS 2.5, GUID_TIMEOUT 7, MOT_THST_HOVER, ATC_ANGLE_BOOST


# ------------------------------------------------------------------------------- GUIDED attitude control
def _armed_guided(v: VehicleCore, gcs: Gcs) -> None:
    assert set_mode(v, gcs, ap.GUIDED_NOGPS) == ACCEPTED
    assert ack(v, gcs, gcs.command(ARM, 1, 0)).result == ACCEPTED


def test_thrust_is_a_climb_rate_by_default(gcs: Gcs) -> None:
    """GUID_OPTIONS 0: 0.5 holds the altitude, 0.75 climbs at 0.5 * WPNAV_SPEED_UP = 1.25 m/s, 0.25 sinks at
    0.5 * WPNAV_SPEED_DN = 0.75 m/s. From rest the vertical loop (gain 5 /s) reaches the rate as 1 - e^(-5 t):
    after 2 s the error is e^-10 = 4.5e-5 of it, so 1e-4 m/s bounds it; hold from rest keeps vz = 0 exactly
    but for rounding (1e-9 m)."""
    v = copter(spawn_up_m=5.0)
    _armed_guided(v, gcs)
    fly(v, gcs, 2.0, thrust=0.5)
    assert v.state[6] == pytest.approx(5.0, abs=1e-9)
    fly(v, gcs, 2.0, thrust=0.75)
    assert v.state[7] == pytest.approx(1.25, abs=1e-4)
    fly(v, gcs, 2.0, thrust=0.25)
    assert v.state[7] == pytest.approx(-0.75, abs=1e-4)


def test_guid_options_bit_3_makes_thrust_a_throttle(gcs: Gcs) -> None:
    """GUID_OPTIONS 8: thrust 0.7 of max thrust 2 m g accelerates level flight at (1.4 - 1) g from rest (the
    same physics as PX4 OFFBOARD): v = (2 T - 1) g t with T the thrust as sent (float32 0.7 = 0.69999999, 2.3e-7
    m/s below 0.4 g after 1 s: the check resolves that); RK4 is exact for a constant acceleration, 1e-9 for
    rounding."""
    v = copter(spawn_up_m=5.0, guid_options=THRUST)
    _armed_guided(v, gcs)
    fly(v, gcs, 1.0, thrust=0.7)
    assert v.state[7] == pytest.approx((2.0 * float(np.float32(0.7)) - 1.0) * G * 1.0, abs=1e-9)


def test_guid_timeout_levels_and_holds_the_climb_rate(gcs: Gcs) -> None:
    """Without setpoints for GUID_TIMEOUT (set to 1 s here) the vehicle levels, keeps its yaw and holds zero
    climb, in the same mode; just before it, it still flies the last setpoint (roll 10 deg)."""
    v = copter(spawn_up_m=5.0, guid_options=THRUST)
    _armed_guided(v, gcs)
    assert param(v, gcs, "GUID_TIMEOUT", 1.0).param_value == 1.0
    roll = math.radians(10.0)
    fly(v, gcs, 1.0, roll=roll, yaw=0.3, thrust=0.5 / math.cos(roll))
    fly(v, gcs, 0.9)  # no setpoints, not yet timed out
    assert v.state[0] == pytest.approx(roll, abs=math.radians(0.5))  # paper frame roll (x axis kept)
    fly(v, gcs, 3.0)
    assert abs(v.state[0]) < math.radians(0.1) and abs(v.state[2]) < math.radians(0.1)
    assert abs(v.state[7]) < 1e-3  # climb rate held at zero (e^-10 of the dip left after the 2 s)
    assert v.state[4] == pytest.approx(-0.3, abs=math.radians(0.5))  # yaw kept (NED 0.3 = paper -0.3)
    assert v.mode_name == "GUIDED_NOGPS"


def test_setpoints_count_only_in_guided_since_entering_it(gcs: Gcs) -> None:
    """A setpoint received in LOITER is not flown, nor is it after the switch to GUIDED_NOGPS: the vehicle holds
    level until a setpoint arrives there."""
    v = copter(spawn_up_m=5.0, guid_options=THRUST)
    assert set_mode(v, gcs, ap.LOITER) == ACCEPTED
    assert ack(v, gcs, gcs.command(ARM, 1, 0)).result == ACCEPTED
    send(v, gcs.setpoint(roll=math.radians(20.0), thrust=0.9, time_ms=v.time_boot_ms))
    fly(v, gcs, 0.5)
    assert abs(v.state[0]) < 1e-6 and abs(v.state[7]) < 1e-3
    assert set_mode(v, gcs, ap.GUIDED_NOGPS) == ACCEPTED
    fly(v, gcs, 0.5)
    assert abs(v.state[0]) < 1e-6 and abs(v.state[7]) < 1e-3
    fly(v, gcs, 0.5, roll=math.radians(20.0), thrust=0.6)
    assert v.state[0] == pytest.approx(math.radians(20.0), abs=math.radians(0.5))


# ------------------------------------------------------------------------------------------- streams
def test_request_data_stream_sets_groups_explicit_intervals_win(gcs: Gcs) -> None:
    """REQUEST_DATA_STREAM POSITION at 10 Hz: GLOBAL_POSITION_INT and LOCAL_POSITION_NED every 100 ms; start_stop
    0 stops the group; ALL covers EXTRA1 (ATTITUDE); a SET_MESSAGE_INTERVAL set before is kept against a group
    rate (MAVProxy's 4 Hz must not slow the companion's stream)."""
    v = copter()
    lpn, gpi, att = 32, 33, 30

    def interval(msg_id: int) -> int:
        return v.telemetry.interval_us(msg_id)  # type: ignore[return-value]

    rds = gcs.mav.request_data_stream_encode
    send(v, gcs.frame(rds(1, 1, mav.MAV_DATA_STREAM_POSITION, 10, 1)))
    assert (interval(lpn), interval(gpi), interval(att)) == (100_000, 100_000, 20_000)
    send(v, gcs.frame(rds(1, 1, mav.MAV_DATA_STREAM_POSITION, 10, 0)))
    assert (interval(lpn), interval(gpi)) == (-1, -1)
    assert ack(v, gcs, gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 20_000)).result == ACCEPTED
    send(v, gcs.frame(rds(1, 1, mav.MAV_DATA_STREAM_ALL, 4, 1)))
    assert (interval(lpn), interval(gpi), interval(att)) == (20_000, 250_000, 250_000)
    names = [m.get_type() for f in v.telemetry_frames() for m in gcs.parse(f)]
    assert "LOCAL_POSITION_NED" in names
    v.advance(0.02)
    names = [m.get_type() for f in v.telemetry_frames() for m in gcs.parse(f)]
    assert "LOCAL_POSITION_NED" in names and "ATTITUDE" not in names  # 20 ms vs 250 ms


# ---------------------------------------------------------------------------------------- the companion
def test_dialect_recognised_from_the_heartbeat() -> None:
    """ARDUPILOTMEGA gets ArduCopter's dialect; PX4 and anything else PX4's (as before)."""
    for autopilot, kind in ((mav.MAV_AUTOPILOT_ARDUPILOTMEGA, dialect.ArduCopter), (mav.MAV_AUTOPILOT_PX4,
                                                                                    dialect.Px4),
                            (mav.MAV_AUTOPILOT_GENERIC, dialect.Px4)):
        c = Companion(CompanionConfig(vehicle_id=1))
        vehicle = Codec(1, 1)
        hb = vehicle.mav.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, autopilot, 0, 0, mav.MAV_STATE_STANDBY, 3)
        c.on_vehicle_datagram(vehicle.pack(hb), 0.0)
        assert isinstance(c.dialect, kind)


def test_arducopter_setup_sequence_and_hover_model() -> None:
    """Streams at the control rate, GUID_OPTIONS read then set with bit 3 kept with the bits already set,
    MOT_THST_HOVER and ATC_ANGLE_BOOST read, each retried every retry_s until answered and not before; then
    GUIDED_NOGPS; the thrust model's max thrust is m g / hover; with the angle boost on, the throttle sent is the
    collective times the cosine of the tilt (ArduCopter divides by it), floored at 0.1 as ArduCopter's."""
    d = dialect.ArduCopter(control_rate_hz=50.0, retry_s=0.5)
    mav_ = Codec(1, 191).mav
    vehicle = Codec(1, 1).mav

    def sent(now: float) -> list[Any]:
        return d.poll(now, mav_, 1)

    (m,) = sent(0.0)
    assert (m.command, m.param1, m.param2) == (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20_000)
    assert sent(0.4) == [] and len(sent(0.5)) == 1  # retried after retry_s
    d.on_message(vehicle.command_ack_encode(mav.MAV_CMD_SET_MESSAGE_INTERVAL, ACCEPTED, 0, 0, 1, 191))
    (m,) = sent(0.6)
    assert m.param1 == 30
    d.on_message(vehicle.command_ack_encode(mav.MAV_CMD_SET_MESSAGE_INTERVAL, ACCEPTED, 0, 0, 1, 191))
    (m,) = sent(0.7)
    assert m.get_type() == "PARAM_REQUEST_READ" and m.param_id == "GUID_OPTIONS"
    assert not d.ready_for_mode(100, 5)
    d.on_message(vehicle.param_value_encode(b"GUID_OPTIONS", 1.0, mav.MAV_PARAM_TYPE_INT32, 7, 0))
    (m,) = sent(0.8)
    assert m.get_type() == "PARAM_SET" and (m.param_id, m.param_value) == ("GUID_OPTIONS", 9.0)
    d.on_message(vehicle.param_value_encode(b"GUID_OPTIONS", 9.0, mav.MAV_PARAM_TYPE_INT32, 7, 0))
    (m,) = sent(0.9)
    assert m.param_id == "MOT_THST_HOVER"
    model = VehicleModel(mass_kg=0.65, g_mps2=G, max_thrust_n=2 * 0.65 * G)
    assert d.model(model) == model
    assert d.on_message(vehicle.param_value_encode(b"MOT_THST_HOVER", 0.4, mav.MAV_PARAM_TYPE_REAL32, 7, 2))
    (m,) = sent(1.0)
    assert m.param_id == "ATC_ANGLE_BOOST" and not d.ready_for_mode(0, 5)
    assert sent(1.4) == [] and [x.param_id for x in sent(1.5)] == ["ATC_ANGLE_BOOST"]  # retried after retry_s
    d.on_message(vehicle.param_value_encode(b"ATC_ANGLE_BOOST", 1.0, mav.MAV_PARAM_TYPE_INT8, 8, 7))
    assert d.ready_for_mode(0, 5) and sent(5.0) == [] and d.next_wake() == math.inf and d.angle_boost is True
    # ArduCopter divides the throttle by max(cos tilt, 0.1): the companion sends the collective times it
    assert d.throttle_sent(0.6, 0.9) == 0.6 * 0.9 and d.throttle_sent(0.6, 0.05) == 0.6 * 0.1
    d.on_message(vehicle.param_value_encode(b"ATC_ANGLE_BOOST", 0.0, mav.MAV_PARAM_TYPE_INT8, 7, 3))
    assert d.throttle_sent(0.6, 0.9) == 0.6
    assert d.model(model).max_thrust_n == pytest.approx(0.65 * G / np.float32(0.4), rel=1e-15)
    assert d.mode_params(armed=False) == (CUSTOM, 20.0, 0.0)
    assert d.controlling(20) and not d.controlling(4)


# ------------------------------------------------------------------------------------- mixed missions
def _with(m: Mission, *kinds: str) -> Mission:
    return replace(m, vehicles=tuple(replace(v, autopilot=k) for v, k in zip(m.vehicles, kinds, strict=True)))


def _arrivals(r: dict) -> dict[tuple[str, str], float]:
    return {(rad, k): t for rad, per in r["arrival_s"].items() for k, t in per.items()}


@pytest.mark.parametrize("thrust_ratio", [2.0, 2.3])
def test_mixed_mission_arrives_as_the_all_px4_one(thrust_ratio: float) -> None:
    """Paper scenario in batch (lockstep), vehicle 2 ArduCopter or both: the same arrivals as all-PX4.

    The ArduCopter companion's thrust model is m g / MOT_THST_HOVER, the hover sent as float32. With max thrust
    2 m g the hover is 0.5, exact in float32: the same model bit for bit, and the runs are equal (measured: 0).
    With 2.3 m g it is 1/2.3, rounded by eps = |h32 - h| / h = 3.3e-8: every thrust the companion commands is
    off by that factor, a gain error that stretches the closed loop's time scale by at most (1 + eps), so an
    arrival at t moves by at most eps t (0.9 us at 27 s; measured <= 0.1 us)."""
    m = load(None)
    m = replace(m, airframe=replace(m.airframe, max_thrust_n=thrust_ratio * m.airframe.mass_kg * G))
    hover = m.airframe.mass_kg * G / m.airframe.max_thrust_n
    eps = abs(float(np.float32(hover)) - hover) / hover
    px4 = Batch(_with(m, "px4", "px4")).run()
    for kinds in (("px4", "ardupilot"), ("ardupilot", "ardupilot")):
        b = Batch(_with(m, *kinds))
        r = b.run()
        assert r["arrived_all"] and not r["failures"]
        assert [type(c.dialect).__name__ for c in b.companions] == ["Px4" if k == "px4" else "ArduCopter"
                                                                     for k in kinds]
        assert [v.mode_name for v in b.vehicles] == ["OFFBOARD" if k == "px4" else "GUIDED_NOGPS" for k in kinds]
        for key, t in _arrivals(px4).items():
            t_abs = t + m.start_s
            assert abs(_arrivals(r)[key] - t) <= eps * t_abs, (kinds, key)
        if eps == 0.0:
            assert _arrivals(r) == _arrivals(px4)


def test_arducopter_companion_uses_the_vehicles_hover_thrust() -> None:
    """The simulated vehicle 2 is 10 % stronger than the mission says (SIM_THRUST_MAX 2.2 m g, not 2 m g).

    A PX4 companion starts from the mission's model (our PX4 has no MPC_THR_HOVER), every thrust 10 % high: the
    loop alone (altitude poles 2, 3: K_p = 6) would balance 0.1 (g - K_p e) = K_p e, e = 0.1 g / (1.1 K_p) = 0.149
    m too high; its hover thrust estimator learns 1 / 2.2 in the hold (companion/control/hover.py), so it ends at
    the nominal altitude (measured 1.2e-5 m from it; tests/test_hover.py). An ArduCopter companion reads
    MOT_THST_HOVER = 1 / 2.2 and flies as the nominal run: its model is off only by the float32 rounding of the
    hover, eps = 3.0e-8, which moves an arrival at t by at most eps t and the altitude by eps g / K_p = 4.9e-8 m
    (measured 4.7e-8; bound doubled for the nominal run's own 1.2e-8 residual)."""
    m = load(None)
    nominal = Batch(_with(m, "px4", "px4")).run()
    results = {}
    for kind in ("px4", "ardupilot"):
        b = Batch(_with(m, "px4", kind))
        v2 = b.vehicles[1]
        v2._configure(replace(v2.cfg, airframe=replace(v2.cfg.airframe, max_thrust_n=2.2 * 0.65 * G)))
        results[kind] = b.run()
    hover = 1 / 2.2
    eps = abs(float(np.float32(hover)) - hover) / hover
    for key, t in _arrivals(nominal).items():
        assert abs(_arrivals(results["ardupilot"])[key] - t) <= eps * (t + m.start_s), key
    nominal_alt = nominal["final_altitude_m"]["2"]
    assert abs(results["ardupilot"]["final_altitude_m"]["2"] - nominal_alt) <= 2 * eps * G / 6.0
    assert abs(results["px4"]["final_altitude_m"]["2"] - nominal_alt) < 1e-3
    assert results["px4"]["hover_thrust"]["2"]["companion"] == pytest.approx(hover, rel=2e-3)


# --------------------------------------------------------------------------------- mission key, sitl flag
def test_mission_key_autopilot_and_the_sitl_flag(tmp_path: Any) -> None:
    """`autopilot` per [[vehicles]] table: px4 by default, kept through to_toml, passed to the simulator's
    configs; a bad value names the field; `sitl --autopilot` sets every vehicle and wins over the mission."""
    from mission.cli.main import _sitl_from_mission, _sitl_standalone, build_parser
    from mission.spec.schema import MissionError, parse, to_toml
    from mission.spec.simbuild import vehicle_configs

    m = load(None)
    assert [v.autopilot for v in m.vehicles] == ["px4", "px4"]
    mixed = _with(m, "px4", "ardupilot")
    text = to_toml(mixed)
    assert text.count('autopilot = "ardupilot"') == 1 and "px4" not in text  # the default is not written
    assert parse(tomllib.loads(text)) == mixed
    assert [c.autopilot for c in vehicle_configs(mixed)] == ["px4", "ardupilot"]
    doc = tomllib.loads(text)
    doc["vehicles"][0]["autopilot"] = "apm"
    with pytest.raises(MissionError, match=r"^vehicles\[0\]\.autopilot: must be one of px4, ardupilot, got 'apm'$"):
        parse(doc)
    path = tmp_path / "mixed.toml"
    path.write_text(text)
    parser = build_parser()
    setup = _sitl_from_mission(parser.parse_args(["sitl", "--mission", str(path)]))
    assert [c.autopilot for c in setup.cfgs] == ["px4", "ardupilot"]
    setup = _sitl_from_mission(parser.parse_args(["sitl", "--mission", str(path), "--autopilot", "px4"]))
    assert [c.autopilot for c in setup.cfgs] == ["px4", "px4"]
    setup = _sitl_standalone(parser.parse_args(["sitl", "--vehicles", "3", "--autopilot", "ardupilot"]))
    assert [c.autopilot for c in setup.cfgs] == ["ardupilot"] * 3
    assert [c.autopilot for c in _sitl_standalone(parser.parse_args(["sitl"])).cfgs] == ["px4"]


def test_arducopter_whose_companion_dies_levels_and_holds_altitude() -> None:
    """Companion 2 (ArduCopter) falls silent at 8 s: GUID_TIMEOUT (3 s) later its vehicle levels and holds a zero
    climb rate, still armed in GUIDED_NOGPS (ArduCopter has no offboard-loss failsafe: PX4's HOLD -> LAND ->
    disarm does not happen); level without position control it coasts at the speed it had (still air, no drag);
    companion 1 (PX4) carries on and arrives."""
    m = replace(_with(load(None), "px4", "ardupilot"), time_limit_s=40.0)
    b = Batch(m, drop_peer=2, drop_after_s=8.0)
    r = b.run()
    v = b.vehicles[1]
    assert r["arrival_s"]["0.1"]["1"] is not None
    assert v.mode_name == "GUIDED_NOGPS" and v.armed and not [e for _, e in v.events if "failsafe" in e]
    assert v.time_s - v.last_setpoint_s > 3.0
    assert abs(v.state[0]) < 1e-6 and abs(v.state[2]) < 1e-6 and abs(v.state[7]) < 1e-6
    assert math.hypot(v.state[9], v.state[11]) > 0.05  # coasting: GUIDED_NOGPS has no position loop
