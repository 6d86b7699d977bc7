"""ArduCopter's personality for one simulated vehicle: its modes, arming, GUIDED attitude semantics, stream groups.

A `Personality` (simlink/autopilot/personality.py), as PX4's `Commander` is, so `VehicleCore` keeps one per vehicle
(`VehicleConfig.autopilot`) and stays the router; the arming and mode bookkeeping both share is `ModeMachine`.
ArduCopter's semantics (docs/ardupilot.md; ArduPilot/ardupilot ArduCopter/GCS_Mavlink.cpp,
mode_guided.cpp; where this file and a real ArduCopter disagree, ArduCopter wins):
- HEARTBEAT autopilot ARDUPILOTMEGA, custom_mode = the mode number; base_mode = CUSTOM_MODE_ENABLED |
  STABILIZE_ENABLED | MANUAL_INPUT_ENABLED, + GUIDED_ENABLED in the position-controlled modes (the mode list
  of GCS_MAVLINK_Copter::base_mode), + SAFETY_ARMED; system_status STANDBY while disarmed or landed, else ACTIVE.
- Modes by MAV_CMD_DO_SET_MODE (param1 with CUSTOM_MODE_ENABLED, param2 = number) and SET_MODE; an unknown or
  unflown number is FAILED, as ArduPilot's set_mode failing. No RC in the simulator: the pilot modes (STABILIZE,
  ALT_HOLD, LOITER, POSHOLD, BRAKE) hold position as LOITER does, RTL lands where it is (no return leg).
- SET_ATTITUDE_TARGET is flown only in GUIDED / GUIDED_NOGPS, and only setpoints received since the mode was
  entered. Thrust is a climb rate (0.5 holds altitude; 1 climbs at WPNAV_SPEED_UP, 0 sinks at WPNAV_SPEED_DN)
  unless GUID_OPTIONS bit 3 makes it a throttle, which here is the normalized thrust PX4 flies (hover =
  MOT_THST_HOVER). Without a setpoint for GUID_TIMEOUT (and before the first one) the vehicle levels, keeps
  its yaw and holds its climb rate at zero; the mode does not change (no failsafe, as mode_guided.cpp).
- Arming by MAV_CMD_COMPONENT_ARM_DISARM, refused in LAND/RTL (not armable modes); disarming in the air only
  with param2 = 21196; LAND/RTL disarm 1 s after touchdown.
- Inner loop (`VehicleConfig.inner_loop`): "ideal", the plant's attitude feedback linearization on the thrust in
  newtons; "ardupilot", ArduCopter's own (simlink/physics/rotorcraft.py `ApRotorcraft`): the setpoint quaternion
  through input shaping, the angle and rate controllers, the thrust as a throttle in thrust space with ArduCopter's
  angle boost (mode_guided's set_throttle_out(thrust, true)), the mixer, MOT_THST_EXPO and the SITL motors; the
  vehicle's own loops (climb rate, hold, land) give a thrust already divided by the tilt, scaled to a throttle by
  MOT_THST_HOVER (the plant's true hover throttle, as ArduCopter learns it) without the boost. Generic path only.
Pure: time and the vehicle's facts are arguments.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, NamedTuple

from companion.link.codec import MAV
from simlink.autopilot import px4
from simlink.autopilot.personality import ModeMachine
from simlink.config import GUID_OPTIONS_THRUST as GUID_OPTIONS_THRUST  # its values live with the config (re-exported)
from simlink.config import ArduParams
from simlink.physics.dynamics import euler_rad, velocity_mps
from simlink.physics.plant import NO_INPUTS
from simlink.physics.rotorcraft import ApRotorcraft, attitude_of, level_attitude_ned

if TYPE_CHECKING:
    from companion.link.codec import MAVLinkMessage
    from simlink.autopilot.holdland import HoldLand
    from simlink.autopilot.personality import PlantView, StreamRates
    from simlink.autopilot.setpoint import Setpoint
    from simlink.config import Identity, VehicleConfig
    from simlink.physics.dynamics import Airframe
    from simlink.physics.plant import Inputs

# ArduCopter mode numbers (mode.h; pymavlink mode_mapping_acm has the names MAVProxy shows)
STABILIZE, ACRO, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, CIRCLE, LAND = 0, 1, 2, 3, 4, 5, 6, 7, 9
POSHOLD, BRAKE, GUIDED_NOGPS, SMART_RTL = 16, 17, 20, 21
NAMES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 7: "CIRCLE",
         9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW",
         19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL"}
FLOWN = (STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, POSHOLD, BRAKE, GUIDED_NOGPS)  # what the simulator flies
GUIDED_MODES = (GUIDED, GUIDED_NOGPS)  # SET_ATTITUDE_TARGET is accepted here only
LANDING_MODES = (LAND, RTL)
NOT_ARMABLE = (LAND, RTL)
POSITION_CONTROLLED = (AUTO, RTL, LOITER, 19, 23, GUIDED, CIRCLE, POSHOLD, BRAKE, SMART_RTL)  # base_mode |= 8
BASE_MODE = (MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
             | MAV.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
FORCE_ARM_MAGIC = 2989
FORCE_DISARM_MAGIC = 21196
VELZ_P = 5.0  # the vertical velocity loop's gain [1/s] (ArduCopter PSC_VELZ_P default)
VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 255  # flight_sw_version: ArduCopter 4.5.7, official
# AUTOPILOT_VERSION's values: PX4's with ArduCopter's flight_sw_version (until it passes its own)
IDENTITY = replace(px4.IDENTITY, flight_sw_version=VERSION, middleware_sw_version=VERSION)
# the ArduCopter personality's parameters, in PARAM index order (their values and ranges: simlink/endpoint/params.py)
PARAM_NAMES = ("GUID_OPTIONS", "GUID_TIMEOUT", "MOT_THST_HOVER", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "SIM_MASS",
               "SIM_THRUST_MAX")
IDEAL_PARAMS = ("ATC_ANGLE_BOOST",)
# REQUEST_DATA_STREAM groups -> the messages of ours that ArduCopter streams in them (GCS_Mavlink.cpp STREAM_*)
STREAM_GROUPS = {
    MAV.MAV_DATA_STREAM_EXTENDED_STATUS: (MAV.MAVLINK_MSG_ID_SYS_STATUS,),
    MAV.MAV_DATA_STREAM_POSITION: (MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    MAV.MAV_DATA_STREAM_EXTRA1: (MAV.MAVLINK_MSG_ID_ATTITUDE,),
    MAV.MAV_DATA_STREAM_EXTRA3: (MAV.MAVLINK_MSG_ID_SYSTEM_TIME,),  # SYSTEM_TIME, the time base (docs/clock.md)
}


class CopterMode(NamedTuple):
    """An ArduCopter mode: its number is HEARTBEAT.custom_mode."""

    number: int

    @property
    def custom_mode(self) -> int:
        return self.number

    @property
    def name(self) -> str:  # type: ignore[override]
        return NAMES.get(self.number, str(self.number))


def climb_rate_mps(thrust: float, p: ArduParams) -> float:
    """The climb rate [m/s, up] a SET_ATTITUDE_TARGET thrust asks for in climb-rate mode (GCS_Mavlink.cpp)."""
    thrust = min(1.0, max(0.0, thrust))
    if thrust >= 0.5:
        return (thrust - 0.5) * 2.0 * p.wpnav_speed_up_cms / 100.0
    return -(0.5 - thrust) * 2.0 * abs(p.wpnav_speed_dn_cms) / 100.0


def climb_thrust_n(climb_mps: float, vz_up_mps: float, phi_rad: float, theta_rad: float, mass_kg: float,
                   g_mps2: float, max_thrust_n: float) -> float:
    """Total thrust [N] of the vertical velocity loop: m (g + VELZ_P (climb - vz)) / (cos phi cos theta)."""
    tilt = max(math.cos(phi_rad) * math.cos(theta_rad), 0.1)
    return min(max_thrust_n, max(0.0, mass_kg * (g_mps2 + VELZ_P * (climb_mps - vz_up_mps)) / tilt))


class ArduCopter(ModeMachine[CopterMode]):
    """Arming state, mode and GUIDED setpoint validity of one vehicle flying ArduCopter's semantics."""

    autopilot = MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    flight_sw_version = VERSION
    force_disarm_magic = FORCE_DISARM_MAGIC
    air_disarm_refusal = MAV.MAV_RESULT_FAILED  # Copter refuses a GCS disarm while flying unless forced
    failsafe = False  # no failsafe is modelled (GUID_TIMEOUT levels the vehicle without changing the mode)

    def __init__(self, params: ArduParams, disarm_after_landing_s: float = 1.0,
                 rotorcraft: ApRotorcraft | None = None) -> None:
        super().__init__(CopterMode(STABILIZE), disarm_after_landing_s)
        self.params = params
        self.guided_since_s = math.inf  # when GUIDED/GUIDED_NOGPS was entered (setpoints before are not flown)
        self.landed = True  # as the last supervised step saw it (HEARTBEAT system_status)
        self.stream_group_us: dict[int, int] = {}  # the intervals REQUEST_DATA_STREAM set, per message
        self.rotorcraft = rotorcraft  # ArduCopter's own inner loops and the rotors (inner_loop "ardupilot")
        self._inner_params: tuple[str, ...] = ()

    @classmethod
    def from_config(cls, cfg: VehicleConfig) -> ArduCopter:
        rc = None
        if cfg.inner_loop == "ardupilot":
            rc = ApRotorcraft(cfg.ap_params, cfg.rotors, cfg.airframe, cfg.physics_rate_hz)
        c = cls(cfg.ardupilot, rotorcraft=rc)
        c._inner_params = cfg.inner_param_names
        return c

    @property
    def default_identity(self) -> Identity:
        return IDENTITY

    @property
    def param_names(self) -> tuple[str, ...]:
        # the inner loop's by ArduPilot's names (inner_loop "ardupilot"; ATC_ANGLE_BOOST among them), else the ideal
        # loop's ATC_ANGLE_BOOST 0: it boosts nothing (the companion reads it: companion/vehicle/dialect.py)
        return PARAM_NAMES + (self._inner_params or IDEAL_PARAMS)

    def configure(self, cfg: VehicleConfig) -> None:
        self.params = cfg.ardupilot
        if self.rotorcraft is not None:
            self.rotorcraft.configure(cfg.ap_params, cfg.rotors, cfg.airframe)

    @property
    def motor_record(self) -> tuple[int, int, float] | None:
        """(loop steps with a motor thrust at 0 or 1, loop steps, MOT_THST_HOVER) of ArduCopter's own inner loop,
        None with the ideal one."""
        rc = self.rotorcraft
        return None if rc is None else (rc.saturated_steps, rc.rate_steps, rc.hover)

    def _disarmed(self) -> None:
        if self.rotorcraft is not None:
            self.rotorcraft.active = False  # motors stop; arming resets the loops

    @property
    def offboard_loss_timeout_s(self) -> float:  # type: ignore[override]
        """GUID_TIMEOUT: the fused setpoint path stops there (`fly`)."""
        return self.params.guid_timeout_s

    # ------------------------------------------------------------------ commands
    def command(self, command: int, p: tuple[float, ...], now_s: float, last_setpoint_s: float,
                landed: bool) -> int | None:
        """MAV_RESULT of ARM_DISARM, DO_SET_MODE or NAV_LAND (LAND mode, as Copter), None for any other command."""
        if command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_command(p, now_s, landed)
        if command == MAV.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(v) for v in p[:2]):
                return MAV.MAV_RESULT_DENIED
            return self.set_mode(int(p[0]), int(p[1]), now_s)
        if command == MAV.MAV_CMD_NAV_LAND:
            return self.set_mode(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND, now_s)
        return None

    def set_mode(self, base_mode: int, number: int, now_s: float) -> int:
        """DO_SET_MODE / SET_MODE: ArduPilot's _set_mode_common (custom modes only; FAILED if not flyable)."""
        if not base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV.MAV_RESULT_DENIED
        if number not in FLOWN:
            return MAV.MAV_RESULT_FAILED
        self._enter(CopterMode(number), now_s)
        return MAV.MAV_RESULT_ACCEPTED

    def _arming_refused(self) -> int | None:
        return MAV.MAV_RESULT_FAILED if self.mode.number in NOT_ARMABLE else None  # "Mode not armable"

    def _entering(self, mode: CopterMode, changed: bool, now_s: float) -> None:
        if changed and mode.number in GUIDED_MODES:
            self.guided_since_s = now_s

    def _holds(self, mode: CopterMode) -> bool:
        return mode.number not in GUIDED_MODES and mode.number not in LANDING_MODES

    # -------------------------------------------------------------- supervision
    def supervise(self, now_s: float, last_setpoint_s: float, landed: bool, landed_since_s: float) -> None:
        """Every generic physics step: LAND and RTL disarm after touchdown."""
        self.landed = landed
        self._disarm_after_touchdown(now_s, landed, landed_since_s)

    def setpoint_live(self, now_s: float, last_setpoint_s: float) -> bool:
        """In a GUIDED mode with a setpoint received there, not older than GUID_TIMEOUT."""
        return (self.mode.number in GUIDED_MODES and last_setpoint_s >= self.guided_since_s
                and now_s - last_setpoint_s <= self.params.guid_timeout_s)

    def offboard_flying(self, pinned: bool, landed: bool, now_s: float = 0.0,
                        last_setpoint_s: float = -math.inf) -> bool:
        """Flying a live GUIDED setpoint as a throttle (the fused hot path, exactly PX4's OFFBOARD physics)."""
        return (self.armed and not pinned and not landed and self.params.thrust_mode and self.rotorcraft is None
                and self.setpoint_live(now_s, last_setpoint_s))

    @property
    def is_landing(self) -> bool:
        return self.armed and self.mode.number in LANDING_MODES

    @property
    def system_status(self) -> int:
        """STANDBY while landed or disarmed (ArduCopter's land_complete), else ACTIVE."""
        return MAV.MAV_STATE_ACTIVE if self.armed and not self.landed else MAV.MAV_STATE_STANDBY

    @property
    def base_mode(self) -> int:
        flags = BASE_MODE | (MAV.MAV_MODE_FLAG_GUIDED_ENABLED if self.mode.number in POSITION_CONTROLLED else 0)
        return flags | self._armed_flag()

    # ------------------------------------------------------------ messages
    def on_message(self, msg: MAVLinkMessage, system_id: int, streams: StreamRates, now_s: float) -> bool:
        """What only ArduCopter handles: SET_MODE, and REQUEST_DATA_STREAM (a group's rate in Hz; 0 or
        start_stop 0 = off). One schedule per vehicle here (ArduPilot keeps one per link), so a message's explicit
        SET_MESSAGE_INTERVAL wins over a group rate: a ground station's REQUEST_DATA_STREAM (MAVProxy asks 4 Hz)
        cannot slow the stream the companion asked for. False: not one of these (or not for us)."""
        mid = msg.get_msgId()
        if mid == MAV.MAVLINK_MSG_ID_SET_MODE:
            if msg.target_system != system_id:
                return False
            self.set_mode(msg.base_mode, msg.custom_mode, now_s)
            return True
        if mid != MAV.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            return False
        rate_hz = msg.req_message_rate if msg.start_stop else 0
        interval_us = round(1e6 / rate_hz) if rate_hz > 0 else -1
        for m in stream_messages(msg.req_stream_id):
            explicit = m in streams.intervals_us and streams.intervals_us[m] != self.stream_group_us.get(m)
            if not explicit and streams.set_interval(m, interval_us) == MAV.MAV_RESULT_ACCEPTED:
                self.stream_group_us[m] = streams.intervals_us[m]
        return True

    # ---------------------------------------------------------------- control
    def control(self, plant: PlantView, sp: Setpoint, last_setpoint_s: float, holdland: HoldLand,
                airframe: Airframe) -> Inputs:
        """U1..U4 of the generic path: the live GUIDED setpoint (throttle or climb rate), else level with the
        yaw kept and zero climb (GUID_TIMEOUT, or no setpoint yet), LAND/RTL descend, the rest hold."""
        if not self.armed or plant.pinned:
            return NO_INPUTS
        if self.rotorcraft is not None:
            return self._control_rotors(self.rotorcraft, plant, sp, last_setpoint_s, holdland, airframe)
        s = plant.state
        n = self.mode.number
        if n in GUIDED_MODES:
            phi, theta, psi = euler_rad(s)
            if self.setpoint_live(plant.time_s, last_setpoint_s):
                phi, theta, psi = sp.phi_rad, sp.theta_rad, sp.psi_rad
                if self.params.thrust_mode:
                    return plant.attitude_inputs(sp.thrust_norm * airframe.max_thrust_n, phi, theta, psi)
                climb = climb_rate_mps(sp.thrust_norm, self.params)
            else:
                phi, theta, climb = 0.0, 0.0, 0.0
            if plant.landed and climb <= 0.0:
                return NO_INPUTS  # idle on the ground
            u1 = climb_thrust_n(climb, velocity_mps(s)[2], *euler_rad(s)[:2], airframe.mass_kg, airframe.g_mps2,
                                airframe.max_thrust_n)
            return plant.attitude_inputs(u1, phi, theta, psi)
        if plant.landed:
            return NO_INPUTS
        cmd = holdland.land(s) if n in LANDING_MODES else holdland.hold(s)
        return plant.attitude_inputs(cmd.thrust_norm * airframe.max_thrust_n, cmd.phi_rad, cmd.theta_rad,
                                     cmd.psi_rad)

    def _control_rotors(self, rc: ApRotorcraft, plant: PlantView, sp: Setpoint, last_setpoint_s: float,
                        holdland: HoldLand, airframe: Airframe) -> Inputs:
        """`control` with ArduCopter's own loops: one tick of the rotorcraft, for the same modes as the ideal
        loop's (a thrust in newtons from the vehicle's own loops becomes a throttle: hover = MOT_THST_HOVER)."""
        s = plant.state
        n = self.mode.number
        to_throttle = rc.hover / (airframe.mass_kg * airframe.g_mps2)
        if n in GUIDED_MODES:
            phi, theta, psi = euler_rad(s)
            if self.setpoint_live(plant.time_s, last_setpoint_s):
                if self.params.thrust_mode:
                    if not rc.active:
                        rc.arm(plant)  # type: ignore[arg-type]
                    return rc.step(plant, sp.q_wxyz, sp.thrust_norm, True)  # type: ignore[arg-type]
                q, climb = sp.q_wxyz, climb_rate_mps(sp.thrust_norm, self.params)
            else:
                q, climb = level_attitude_ned(psi), 0.0
            if plant.landed and climb <= 0.0:
                rc.active = False
                return NO_INPUTS  # idle on the ground
            u1 = climb_thrust_n(climb, velocity_mps(s)[2], phi, theta, airframe.mass_kg, airframe.g_mps2,
                                airframe.max_thrust_n)
            if not rc.active:
                rc.arm(plant)  # type: ignore[arg-type]
            return rc.step(plant, q, u1 * to_throttle, False)  # type: ignore[arg-type]
        if plant.landed:
            rc.active = False
            return NO_INPUTS
        cmd = holdland.land(s) if n in LANDING_MODES else holdland.hold(s)
        if not rc.active:
            rc.arm(plant)  # type: ignore[arg-type]
        return rc.step(plant, attitude_of(cmd.phi_rad, cmd.theta_rad, cmd.psi_rad),  # type: ignore[arg-type]
                       cmd.thrust_norm * airframe.max_thrust_n * to_throttle, False)


def stream_messages(stream_id: int) -> tuple[int, ...]:
    """The messages a REQUEST_DATA_STREAM group sets (MAV_DATA_STREAM_ALL: every group)."""
    if stream_id == MAV.MAV_DATA_STREAM_ALL:
        return tuple(m for ids in STREAM_GROUPS.values() for m in ids)
    return STREAM_GROUPS.get(stream_id, ())
