"""How the companion speaks to each kind of autopilot, recognised from its HEARTBEAT. Pure: no I/O, wall time in.

- PX4 (any autopilot that is not ArduPilot; docs/mavlink.md): stream setpoints first, then
  DO_SET_MODE OFFBOARD (main mode 6 in param2), then arm; OFFBOARD is custom_mode main 6 (<< 16); normalized
  thrust as sent. While streaming it reads MPC_THR_HOVER (PARAM_REQUEST_READ, at once, then every retry_s, at
  most 3 times, never waited for: a vehicle without it, like our simulator's ideal loop, never answers); the
  thrust model is the mission's, or, once MPC_THR_HOVER is known, linear through it: max thrust = m g /
  MPC_THR_HOVER (PX4's position controller's own thrust model, linear in the command, THR_MDL_FAC aside).
- ArduCopter (HEARTBEAT autopilot ARDUPILOTMEGA; docs/ardupilot.md): before the mode switch,
  in order, each retried until answered: SET_MESSAGE_INTERVAL of LOCAL_POSITION_NED and ATTITUDE at the control
  rate (ArduCopter's stream groups default to 0 Hz), read GUID_OPTIONS and set bit 3 (thrust is a throttle, not
  a climb rate) confirmed from PARAM_VALUE, read MOT_THST_HOVER and ATC_ANGLE_BOOST; then DO_SET_MODE
  GUIDED_NOGPS (param2 = 20), which needs no setpoint stream first, then arm. The hover throttle gives the thrust
  model: with thrust linear in the throttle, max thrust = m g / MOT_THST_HOVER (the mission's mass and g). With
  ATC_ANGLE_BOOST 1 (ArduCopter's default) GUIDED_NOGPS puts the thrust through AC_AttitudeControl's angle boost
  (mode_guided.cpp: set_throttle_out(thrust, true)), which divides it by the cosine of the vehicle's tilt; the
  companion's thrust is already the collective along the tilted body axis, so in flight it sends it times
  cos(roll) cos(pitch) (`throttle_sent`): the boost gives back the collective meant instead of tilting it twice.
PARAM_VALUEs are taken whenever they come (a fact, asked for or not), so replaying the logs (`verify`) learns
the same values in the same order whatever the replay's wall clock. Either hover parameter is the prior of the
companion's hover thrust estimator (companion/control/hover.py), which learns the rest in flight.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

from companion.control.arrays import SCALAR
from companion.control.flight import VehicleState
from companion.control.translation import AttitudeThrust, VehicleModel
from companion.link.codec import MAV, MAVLinkMessage

PX4_MAIN_OFFBOARD = 6
COPTER_GUIDED_NOGPS = 20
GUID_OPTIONS_THRUST = 8  # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET thrust is a throttle
SETUP_STREAMS = (MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED, MAV.MAVLINK_MSG_ID_ATTITUDE)


def param_name(raw: Any) -> str:
    """A PARAM_VALUE's param_id as text."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00").strip()


def boost_compensated(thrust_norm: Any, cos_tilt: Any, xp: Any = SCALAR) -> Any:
    """The throttle that ArduCopter's angle boost (x 1 / max(cos tilt, 0.1) up to 84 deg of tilt) turns back into
    `thrust_norm`, cos_tilt = cos(roll) cos(pitch) of the vehicle (one vehicle or a fleet: `xp`)."""
    return thrust_norm * xp.maximum(cos_tilt, 0.1)


class Px4:
    """PX4's terms: OFFBOARD after a short setpoint stream; MPC_THR_HOVER read, if the vehicle has it."""

    name = "PX4"
    autopilot = MAV.MAV_AUTOPILOT_PX4
    hover_requests = 3  # PARAM_REQUEST_READs of MPC_THR_HOVER before the vehicle is taken not to have it
    tick_aligned = True  # lockstep: its requests go out with a tick's setpoint only (companion/core.py poll)

    def __init__(self, retry_s: float = 0.5) -> None:
        self.retry_s = retry_s
        self.hover_thrust: float | None = None  # MPC_THR_HOVER, once the vehicle reported it
        self.asked = 0  # PARAM_REQUEST_READs of it sent
        self._next_wall = -math.inf

    def speaks(self, autopilot: int) -> bool:
        """Is this the dialect of a HEARTBEAT's autopilot field? (PX4's: every autopilot but ArduPilot)"""
        return autopilot != MAV.MAV_AUTOPILOT_ARDUPILOTMEGA

    def controlling(self, custom_mode: int) -> bool:
        """Does the HEARTBEAT custom_mode say the vehicle flies our setpoints (OFFBOARD)?"""
        return (custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD

    def ready_for_mode(self, setpoints_sent: int, setpoints_before_offboard: int) -> bool:
        """May the mode switch be asked for now? PX4 wants a setpoint stream first (MPC_THR_HOVER not awaited)."""
        return setpoints_sent >= setpoints_before_offboard

    def mode_params(self, armed: bool) -> tuple[float, float, float]:
        """DO_SET_MODE param1..3 of the mode the companion flies in."""
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        return float(base), float(PX4_MAIN_OFFBOARD), 0.0

    def throttle_sent(self, thrust_norm: float, cos_tilt: float) -> float:
        """What SET_ATTITUDE_TARGET carries for a collective `thrust_norm`: PX4 flies it as it is."""
        return thrust_norm

    def as_sent(self, att: AttitudeThrust, state: VehicleState) -> AttitudeThrust:
        """A flight setpoint as it goes on the wire: as it is."""
        return att

    def model(self, mission_model: VehicleModel) -> VehicleModel:
        """The thrust model the flight uses: the mission's, linear through MPC_THR_HOVER once known."""
        return hover_model(mission_model, self.hover_thrust)

    def on_message(self, msg: MAVLinkMessage) -> bool:
        """Take a vehicle message; True when the thrust model changed (MPC_THR_HOVER, new)."""
        if msg.get_msgId() != MAV.MAVLINK_MSG_ID_PARAM_VALUE:
            return False
        value = float(msg.param_value)
        if param_name(msg.param_id) == "MPC_THR_HOVER" and 0.0 < value < 1.0 and value != self.hover_thrust:
            self.hover_thrust = value
            return True
        return False

    def _due(self) -> bool:
        return self.hover_thrust is None and self.asked < self.hover_requests

    def poll(self, now_wall: float, mav: Any, vehicle_id: int) -> list[MAVLinkMessage]:
        """MPC_THR_HOVER's PARAM_REQUEST_READ when due."""
        if not self._due() or now_wall < self._next_wall:
            return []
        self.asked += 1
        self._next_wall = now_wall + self.retry_s
        return [mav.param_request_read_encode(vehicle_id, 1, b"MPC_THR_HOVER", -1)]

    def next_wake(self) -> float:
        return self._next_wall if self._due() else math.inf


def hover_model(mission_model: VehicleModel, hover_thrust: float | None) -> VehicleModel:
    """The mission's mass and g with the thrust at command 1 that a hover thrust implies (thrust linear in the
    command): max thrust = m g / hover; the mission's model itself without one."""
    if hover_thrust is None:
        return mission_model
    m = mission_model
    return replace(m, max_thrust_n=m.mass_kg * m.g_mps2 / hover_thrust)


class ArduCopter:
    """ArduCopter's terms: configure (streams, GUID_OPTIONS, MOT_THST_HOVER), then GUIDED_NOGPS, then arm."""

    name = "ArduCopter"
    autopilot = MAV.MAV_AUTOPILOT_ARDUPILOTMEGA

    def __init__(self, control_rate_hz: float, retry_s: float = 0.5) -> None:
        self.interval_us = round(1e6 / control_rate_hz)
        self.retry_s = retry_s
        self.streams_acked = 0  # SET_MESSAGE_INTERVAL commands answered, in SETUP_STREAMS order
        self.guid_options: int | None = None  # as the vehicle last reported it
        self.hover_thrust: float | None = None  # MOT_THST_HOVER
        self.angle_boost: bool | None = None  # ATC_ANGLE_BOOST as the vehicle reported it
        self._next_wall = -math.inf
        self._step: str | None = None  # what was last sent (a new step is sent at once)

    @property
    def configured(self) -> bool:
        return self._due_step() is None

    def speaks(self, autopilot: int) -> bool:
        return autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA

    def controlling(self, custom_mode: int) -> bool:
        return custom_mode == COPTER_GUIDED_NOGPS

    def ready_for_mode(self, setpoints_sent: int, setpoints_before_offboard: int) -> bool:
        return self.configured  # GUIDED_NOGPS holds level by itself: no setpoint stream needed first

    def mode_params(self, armed: bool) -> tuple[float, float, float]:
        return float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(COPTER_GUIDED_NOGPS), 0.0

    def model(self, mission_model: VehicleModel) -> VehicleModel:
        """The mission's mass and g with the thrust at throttle 1 that MOT_THST_HOVER implies."""
        return hover_model(mission_model, self.hover_thrust)

    def on_message(self, msg: MAVLinkMessage) -> bool:
        mid = msg.get_msgId()
        if mid == MAV.MAVLINK_MSG_ID_COMMAND_ACK and msg.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            if self.streams_acked < len(SETUP_STREAMS):
                self.streams_acked += 1  # refused or not: the vehicle answered; its stream is what it is
            return False
        if mid != MAV.MAVLINK_MSG_ID_PARAM_VALUE:
            return False
        name, value = param_name(msg.param_id), float(msg.param_value)
        if name == "GUID_OPTIONS" and math.isfinite(value):
            self.guid_options = int(value)  # INT32, C-cast to float by ArduPilot
        elif name == "MOT_THST_HOVER" and 0.0 < value < 1.0 and value != self.hover_thrust:
            self.hover_thrust = value
            return True
        elif name == "ATC_ANGLE_BOOST" and math.isfinite(value):
            self.angle_boost = value != 0.0
        return False

    def throttle_sent(self, thrust_norm: float, cos_tilt: float) -> float:
        """What SET_ATTITUDE_TARGET carries for a collective `thrust_norm` at tilt cos_tilt: compensated for the
        angle boost when the vehicle said it has it."""
        return boost_compensated(thrust_norm, cos_tilt) if self.angle_boost else thrust_norm

    def as_sent(self, att: AttitudeThrust, state: VehicleState) -> AttitudeThrust:
        """A flight setpoint as it goes on the wire, its throttle compensated for the boost at the vehicle's tilt
        (the predictor and the estimators keep the collective: core.py)."""
        sent = self.throttle_sent(att.thrust_norm, math.cos(state.phi_rad) * math.cos(state.theta_rad))
        return att if sent == att.thrust_norm else replace(att, thrust_norm=sent)

    def _due_step(self) -> str | None:
        if self.streams_acked < len(SETUP_STREAMS):
            return f"stream{self.streams_acked}"
        if self.guid_options is None:
            return "read GUID_OPTIONS"
        if not self.guid_options & GUID_OPTIONS_THRUST:
            return "set GUID_OPTIONS"
        if self.hover_thrust is None:
            return "read MOT_THST_HOVER"
        if self.angle_boost is None:
            return "read ATC_ANGLE_BOOST"
        return None

    def poll(self, now_wall: float, mav: Any, vehicle_id: int) -> list[MAVLinkMessage]:
        """The next set-up request: at once when the step is new, else every `retry_s` until answered."""
        step = self._due_step()
        if step is None or (step == self._step and now_wall < self._next_wall):
            return []
        self._step, self._next_wall = step, now_wall + self.retry_s
        if step.startswith("stream"):
            msg_id = SETUP_STREAMS[self.streams_acked]
            return [mav.command_long_encode(vehicle_id, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msg_id),
                                            float(self.interval_us), 0.0, 0.0, 0.0, 0.0, 0.0)]
        if step == "set GUID_OPTIONS":
            value = float((self.guid_options or 0) | GUID_OPTIONS_THRUST)
            return [mav.param_set_encode(vehicle_id, 1, b"GUID_OPTIONS", value, MAV.MAV_PARAM_TYPE_INT32)]
        name = step.split()[-1].encode()
        return [mav.param_request_read_encode(vehicle_id, 1, name, -1)]

    def next_wake(self) -> float:
        return self._next_wall if self._due_step() is not None else math.inf


Dialect = Px4 | ArduCopter


def for_autopilot(autopilot: int, control_rate_hz: float, retry_s: float) -> Dialect:
    """The dialect of a HEARTBEAT's autopilot field: ArduPilot's, or PX4's for everything else."""
    if autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduCopter(control_rate_hz, retry_s)
    return Px4(retry_s)
