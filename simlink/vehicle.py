"""Sans-IO MAVLink vehicle: one simulated quadrotor, PX4 semantics (arming, modes, OFFBOARD, failsafe).

No sockets and no clocks: the shell feeds datagrams with `receive(data, addr, now_s)`, advances physics with
`advance(period_s)`, and collects `(frame_bytes, addr_or_None)` from `take_outbox()` (None = all peers).
Simulation time is the only time used for behaviour (offboard-loss, failsafe, telemetry stamps); the wall
clock only paces HEARTBEAT/SYS_STATUS, which the shell triggers with `heartbeat_frames()`.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from companion.frames import (
    euler_from_quat,
    euler_ned_to_nwu,
    euler_nwu_to_ned,
    nwu_to_ned,
    quat_from_euler,
    quat_norm,
)
from companion.link.codec import MAV, Codec, MAVLinkMessage

from . import wire
from .attitude import AttitudeGains, attitude_control, fly_attitude
from .dynamics import Airframe, Model, State

# PX4 custom modes: custom_mode = main << 16 | sub << 24
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_LOITER = 3  # "Hold"
PX4_SUB_AUTO_LAND = 6

MODE_HOLD = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
MODE_LAND = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
MODE_OFFBOARD = (PX4_MAIN_OFFBOARD, 0)
MODE_POSCTL = (PX4_MAIN_POSCTL, 0)
MODE_NAMES = {MODE_HOLD: "HOLD", MODE_LAND: "LAND", MODE_OFFBOARD: "OFFBOARD", MODE_POSCTL: "POSCTL"}

SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20  # gyro, accel, mag, baro, GPS
PREARM_CHECK = 0x10000000
FORCE_MAGIC = 21196
CAPABILITIES = (
    MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | MAV.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # 1.14.0 official
EARTH_RADIUS_M = 6378137.0
ATTITUDE_MODE_MASK = 0x07  # ignore body rates: attitude + thrust
IGNORE_THRUST = 0x40
IGNORE_ATTITUDE = 0x80


LOCKSTEP_TIMEOUT_TEXT = "lockstep timeout"  # prefix of the STATUSTEXT; mission.metrics counts it


@dataclass(frozen=True)
class VehicleConfig:
    """Everything that defines one simulated vehicle; all fields overridable."""

    instance: int = 0
    airframe: Airframe = field(default_factory=Airframe)
    attitude_gains: AttitudeGains = field(default_factory=AttitudeGains)
    spawn_pos_nwu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    spawn_yaw_rad: float = 0.0  # paper frame (z up)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    physics_rate_hz: float = 1000.0
    attitude_rate_hz: float = 500.0
    telemetry_rate_hz: float = 50.0
    offboard_loss_timeout_s: float = 1.0
    signing_key: bytes | None = None  # MAVLink 2 signing: sign everything, accept unsigned HEARTBEAT only
    signing_stamp_file: str | None = None
    failsafe_hold_s: float = 2.0
    land_speed_mps: float = 0.7
    max_tilt_internal_rad: float = math.radians(20.0)

    @property
    def system_id(self) -> int:
        return self.instance + 1


@dataclass
class Setpoint:
    """The latest accepted attitude setpoint, in the paper frame."""

    phi_rad: float = 0.0
    theta_rad: float = 0.0
    psi_rad: float = 0.0
    thrust_norm: float = 0.0
    q_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    type_mask: int = ATTITUDE_MODE_MASK
    stamp_ms: int = 0


class VehicleCore:
    """One quadrotor: physics, inner loop, PX4-style modes and its MAVLink endpoint."""

    PARAMS = ("COM_OF_LOSS_T", "SIM_MASS", "SIM_THRUST_MAX")

    def __init__(self, cfg: VehicleConfig) -> None:
        self.cfg = cfg
        self.codec = Codec(cfg.system_id, 1, cfg.signing_key,
                           Path(cfg.signing_stamp_file) if cfg.signing_stamp_file else None)
        self.model = Model(cfg.airframe)
        x, y, z = cfg.spawn_pos_nwu_m
        self.state: State = (0.0, 0.0, 0.0, 0.0, cfg.spawn_yaw_rad, 0.0, z, 0.0, x, 0.0, y, 0.0)
        self.pinned = z > 0.0  # spawned in the air: held in place until armed (a crane, not physics)
        self.landed = not self.pinned
        self.armed = False
        self.mode: tuple[int, int] = MODE_HOLD
        self.failsafe = False
        self.failsafe_since_s = 0.0
        self.hold_target_z_m = z
        self.setpoint = Setpoint(psi_rad=cfg.spawn_yaw_rad)
        self.last_setpoint_s = -math.inf
        self.setpoint_since_step = False
        self.landed_since_s = 0.0
        self.time_s = 0.0
        self._tick = 0
        self.inputs = (0.0, 0.0, 0.0, 0.0)
        self.dropped: Counter[str] = Counter()
        self.events: list[tuple[float, str]] = []
        self._outbox: list[tuple[bytes, Any]] = []
        self._next_telemetry_s = 0.0
        self._last_landed_reported: int | None = None
        self.message_interval_s: dict[int, float] = {}

    # ------------------------------------------------------------------ inputs
    def receive(self, data: bytes, addr: Any, now_s: float) -> list[MAVLinkMessage]:
        """Handle one datagram from `addr`; returns the messages that were valid and addressed to us."""
        handled = []
        codec_drops = self.codec.dropped.total()
        msgs = self.codec.parse(data)
        if not msgs and self.codec.dropped.total() == codec_drops:
            self.dropped["no_frame"] += 1  # e.g. an empty datagram: nothing the codec could even count
        for msg in msgs:
            if self._handle(msg, addr, now_s):
                handled.append(msg)
        return handled

    @property
    def drop_count(self) -> int:
        """Everything dropped so far: codec rejects (bad CRC, truncated, junk) plus ignored messages."""
        return self.codec.dropped.total() + self.dropped.total()

    def _for_me(self, msg: MAVLinkMessage) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.cfg.system_id) and tc in (0, 1)

    def _handle(self, msg: MAVLinkMessage, addr: Any, now_s: float) -> bool:
        mid = msg.get_msgId()
        if mid == MAV.MAVLINK_MSG_ID_HEARTBEAT:
            return True
        if not self._for_me(msg):
            self.dropped["other_target"] += 1
            return False
        if mid == MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            if msg.target_system != self.cfg.system_id:
                self.dropped["other_target"] += 1
                return False
            return self._on_setpoint(msg, now_s)
        if mid == MAV.MAVLINK_MSG_ID_COMMAND_LONG or mid == MAV.MAVLINK_MSG_ID_COMMAND_INT:
            params = (msg.param1, msg.param2, msg.param3, msg.param4)
            result = self._on_command(msg.command, params, msg, addr, now_s)
            self._send(
                self.codec.mav.command_ack_encode(
                    msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                ),
                addr,
            )
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for i in range(len(self.PARAMS)):
                self._send_param(i, addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            pid = _param_id(msg.param_id)
            idx = (
                msg.param_index
                if msg.param_index >= 0
                else (self.PARAMS.index(pid) if pid in self.PARAMS else -1)
            )
            if 0 <= idx < len(self.PARAMS):
                self._send_param(idx, addr)
            else:
                self.dropped["unknown_param"] += 1
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_SET:
            self._on_param_set(_param_id(msg.param_id), msg.param_value, addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            self._nak_ftp(msg, addr)
            return True
        self.dropped["unhandled_message"] += 1
        return False

    def _on_setpoint(self, msg: MAVLinkMessage, now_s: float) -> bool:
        q = tuple(float(v) for v in msg.q)
        thrust = float(msg.thrust)
        mask = int(msg.type_mask)
        if mask & IGNORE_ATTITUDE:
            self.dropped["setpoint_rate_mode_unsupported"] += 1
            return False
        if not all(math.isfinite(v) for v in q) or abs(quat_norm(q) - 1.0) > 1e-3:
            self.dropped["setpoint_bad_quaternion"] += 1
            return False
        if not (mask & IGNORE_THRUST) and not math.isfinite(thrust):
            self.dropped["setpoint_bad_thrust"] += 1
            return False
        roll, pitch, yaw = euler_from_quat(q)
        phi, theta, psi = euler_ned_to_nwu(roll, pitch, yaw)
        sp = self.setpoint
        sp.phi_rad, sp.theta_rad, sp.psi_rad, sp.q_wxyz = phi, theta, psi, q  # type: ignore[assignment]
        if not mask & IGNORE_THRUST:
            sp.thrust_norm = min(1.0, max(0.0, thrust))
        sp.type_mask = mask
        sp.stamp_ms = int(msg.time_boot_ms)
        self.last_setpoint_s = now_s
        self.setpoint_since_step = True
        return True

    # ---------------------------------------------------------------- commands
    def _on_command(
        self, command: int, p: tuple[float, ...], msg: MAVLinkMessage, addr: Any, now_s: float
    ) -> int:
        if command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return MAV.MAV_RESULT_DENIED  # NaN or junk is neither arm nor disarm
            return self._arm(p[0] == 1.0, p[1] == FORCE_MAGIC, now_s)
        if command == MAV.MAV_CMD_DO_SET_MODE:
            return self._set_mode(p, now_s)
        if command == MAV.MAV_CMD_NAV_LAND:
            if not self.armed:
                return MAV.MAV_RESULT_DENIED
            self._enter_mode(MODE_LAND, now_s)
            return MAV.MAV_RESULT_ACCEPTED
        if command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not math.isfinite(p[0]) or not math.isfinite(p[1]):
                return MAV.MAV_RESULT_DENIED
            self.message_interval_s[int(p[0])] = p[1] / 1e6
            return MAV.MAV_RESULT_ACCEPTED
        if command == MAV.MAV_CMD_REQUEST_MESSAGE:
            if not math.isfinite(p[0]):
                return MAV.MAV_RESULT_DENIED
            reply = self._message_by_id(int(p[0]), msg)
            if reply is None:
                return MAV.MAV_RESULT_UNSUPPORTED
            self._send(reply, addr)
            return MAV.MAV_RESULT_ACCEPTED
        if command == MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(self._autopilot_version(), addr)
            return MAV.MAV_RESULT_ACCEPTED
        self.dropped["unsupported_command"] += 1
        return MAV.MAV_RESULT_UNSUPPORTED

    def _arm(self, arm: bool, force: bool, now_s: float) -> int:
        if arm == self.armed:
            return MAV.MAV_RESULT_ACCEPTED  # idempotent: a retry of an accepted command
        if arm:
            self.armed = True
            self.pinned = False
            self.landed_since_s = now_s
            self.hold_target_z_m = self.state[6]
            self._event(now_s, "armed")
            return MAV.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            return MAV.MAV_RESULT_DENIED  # PX4 refuses to disarm in the air unless forced
        self._disarm(now_s)
        return MAV.MAV_RESULT_ACCEPTED

    def _disarm(self, now_s: float) -> None:
        self.armed = False
        self.failsafe = False
        if self.mode == MODE_OFFBOARD or self.mode == MODE_LAND:
            self.mode = MODE_HOLD
        self._event(now_s, "disarmed")

    def _set_mode(self, p: tuple[float, ...], now_s: float) -> int:
        if not all(math.isfinite(v) for v in p[:2]):
            return MAV.MAV_RESULT_DENIED
        base = int(p[0])
        main = int(p[1])
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        if not base & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV.MAV_RESULT_UNSUPPORTED
        if main == PX4_MAIN_OFFBOARD:
            if now_s - self.last_setpoint_s >= self.cfg.offboard_loss_timeout_s:
                return MAV.MAV_RESULT_TEMPORARILY_REJECTED  # PX4: no setpoint stream, no OFFBOARD
            self._enter_mode(MODE_OFFBOARD, now_s)
            return MAV.MAV_RESULT_ACCEPTED
        if main == PX4_MAIN_AUTO and sub in (PX4_SUB_AUTO_LOITER, PX4_SUB_AUTO_LAND):
            self._enter_mode((main, sub), now_s)
            return MAV.MAV_RESULT_ACCEPTED
        if main == PX4_MAIN_POSCTL:
            self._enter_mode(MODE_POSCTL, now_s)
            return MAV.MAV_RESULT_ACCEPTED
        return MAV.MAV_RESULT_UNSUPPORTED

    def _enter_mode(self, mode: tuple[int, int], now_s: float) -> None:
        changed = mode != self.mode
        if mode in (MODE_HOLD, MODE_POSCTL) and changed:
            self.hold_target_z_m = self.state[6]
        self.mode = mode
        if mode == MODE_OFFBOARD:
            self.failsafe = False
        if changed:  # announced after the change: the at-once HEARTBEAT must show the new mode
            self._event(now_s, "mode " + MODE_NAMES.get(mode, str(mode)))

    def _on_param_set(self, pid: str, value: float, addr: Any) -> None:
        if pid not in self.PARAMS or not math.isfinite(value) or value <= 0:
            self.dropped["bad_param_set"] += 1
            if pid in self.PARAMS:
                self._send_param(self.PARAMS.index(pid), addr)
            return
        if pid == "COM_OF_LOSS_T":
            self.cfg = replace(self.cfg, offboard_loss_timeout_s=float(value))
        else:
            af = self.cfg.airframe
            af = (
                replace(af, mass_kg=float(value))
                if pid == "SIM_MASS"
                else replace(af, max_thrust_n=float(value))
            )
            self.cfg = replace(self.cfg, airframe=af)
            self.model = Model(af)
        self._send_param(self.PARAMS.index(pid), addr)

    def _param_value(self, idx: int) -> float:
        name = self.PARAMS[idx]
        if name == "COM_OF_LOSS_T":
            return self.cfg.offboard_loss_timeout_s
        if name == "SIM_MASS":
            return self.cfg.airframe.mass_kg
        return self.cfg.airframe.max_thrust_n

    def _send_param(self, idx: int, addr: Any) -> None:
        self._send(
            self.codec.mav.param_value_encode(
                self.PARAMS[idx].encode(),
                self._param_value(idx),
                MAV.MAV_PARAM_TYPE_REAL32,
                len(self.PARAMS),
                idx,
            ),
            addr,
        )

    def _nak_ftp(self, msg: MAVLinkMessage, addr: Any) -> None:
        """Refuse MAVLink FTP (MAVProxy then falls back to the PARAM_* protocol)."""
        req = bytes(msg.payload)
        seq = struct.unpack_from("<H", req, 0)[0] if len(req) >= 2 else 0
        session = req[2] if len(req) > 2 else 0
        opcode = req[3] if len(req) > 3 else 0
        payload = bytearray(251)
        struct.pack_into("<HBBBBB", payload, 0, (seq + 1) & 0xFFFF, session, 129, 1, opcode, 0)
        payload[12] = 10 if opcode in (4, 5, 6, 7, 8) else 7  # FileNotFound / UnknownCommand
        self._send(
            self.codec.mav.file_transfer_protocol_encode(
                0, msg.get_srcSystem(), msg.get_srcComponent(), payload
            ),
            addr,
        )

    # ------------------------------------------------------------- physics
    def advance(self, period_s: float) -> None:
        """Integrate physics over `period_s` (RK4 at the physics rate, inner loop at the attitude rate).

        Flying OFFBOARD (the hot path) runs in `fly_attitude`, a fused loop on local floats; every other
        case, and the steps where the supervisor acts or the vehicle touches the ground, take the generic
        per-step path. Both do the same operations in the same order (tests/test_perf.py, bench/run.py).
        """
        cfg = self.cfg
        dt = 1.0 / cfg.physics_rate_hz
        steps = max(1, round(period_s * cfg.physics_rate_hz))
        inner_every = max(1, round(cfg.physics_rate_hz / cfg.attitude_rate_hz))
        self.setpoint_since_step = False
        while steps > 0:
            if self.armed and self.mode == MODE_OFFBOARD and not self.pinned and not self.landed:
                sp = self.setpoint
                tick0 = self._tick
                s, self.inputs, tick, touched = fly_attitude(
                    self.model, cfg.attitude_gains, self.state, self.inputs,
                    sp.thrust_norm * cfg.airframe.max_thrust_n, sp.phi_rad, sp.theta_rad, sp.psi_rad,
                    tick0, steps, inner_every, dt, self.last_setpoint_s, cfg.offboard_loss_timeout_s,
                )
                steps -= tick - tick0
                if touched:  # as _physics_step: landed at the step's start time, state on the ground
                    self.landed = True
                    self.landed_since_s = (tick - 1) * dt
                    s = (0.0, 0.0, 0.0, 0.0, s[4], 0.0, 0.0, 0.0, s[8], 0.0, s[10], 0.0)
                self.state = s
                self._tick = tick
                self.time_s = tick * dt
                if steps <= 0:
                    break
            self._supervise()
            if self._tick % inner_every == 0:  # by the global tick: the 500 Hz schedule survives any period
                self.inputs = self._control()
            self._physics_step(dt)
            self._tick += 1
            self.time_s = self._tick * dt
            steps -= 1

    def _supervise(self) -> None:
        """Mode logic that runs in simulation time: offboard-loss failsafe, failsafe land, auto-disarm."""
        now = self.time_s
        if not self.armed:
            return
        if self.mode == MODE_OFFBOARD and now - self.last_setpoint_s > self.cfg.offboard_loss_timeout_s:
            self.failsafe = True
            self.failsafe_since_s = now
            self._enter_mode(MODE_HOLD, now)
            self._event(now, "failsafe: offboard setpoints lost")
        if (
            self.failsafe
            and self.mode == MODE_HOLD
            and now - self.failsafe_since_s >= self.cfg.failsafe_hold_s
        ):
            self._enter_mode(MODE_LAND, now)
        if self.mode == MODE_LAND and self.landed and now - self.landed_since_s >= 1.0:
            self._disarm(now)

    def _control(self) -> tuple[float, float, float, float]:
        """U1..U4 for the current mode: OFFBOARD tracks the setpoint, HOLD/LAND the internal controller."""
        af = self.cfg.airframe
        if not self.armed or self.pinned:
            return 0.0, 0.0, 0.0, 0.0
        if self.mode == MODE_OFFBOARD:
            sp = self.setpoint
            u1 = sp.thrust_norm * af.max_thrust_n
            phi_d, theta_d, psi_d = sp.phi_rad, sp.theta_rad, sp.psi_rad
        else:
            if self.landed and self.mode != MODE_OFFBOARD:
                return 0.0, 0.0, 0.0, 0.0  # idle on the ground
            u1, phi_d, theta_d, psi_d = self._hold_or_land()
        u2, u3, u4 = attitude_control(self.model, self.state, phi_d, theta_d, psi_d, self.cfg.attitude_gains)
        return u1, u2, u3, u4

    def _hold_or_land(self) -> tuple[float, float, float, float]:
        """Internal brake-level-hold-altitude (HOLD/POSCTL) or descend (LAND) controller."""
        s = self.state
        af = self.cfg.airframe
        ax = -1.5 * s[9]
        ay = -1.5 * s[11]
        if self.mode == MODE_LAND:
            az = -2.0 * (s[7] + self.cfg.land_speed_mps)
        else:
            az = -2.0 * (s[6] - self.hold_target_z_m) - 3.0 * s[7]
        tilt = self.cfg.max_tilt_internal_rad
        c = max(0.5, math.cos(s[0]) * math.cos(s[2]))
        u1 = min(af.max_thrust_n, max(0.0, af.mass_kg * (af.g_mps2 + az) / c))
        psi = s[4]
        f = max(u1 / af.mass_kg, 1e-6)
        ux, uy = ax / f, ay / f
        phi_d = math.asin(max(-1.0, min(1.0, ux * math.sin(psi) - uy * math.cos(psi))))
        theta_d = math.asin(max(-1.0, min(1.0, (ux * math.cos(psi) + uy * math.sin(psi)) / math.cos(phi_d))))
        return u1, max(-tilt, min(tilt, phi_d)), max(-tilt, min(tilt, theta_d)), psi

    def _physics_step(self, dt: float) -> None:
        if self.pinned:
            return
        u1, u2, u3, u4 = self.inputs
        s = self.state
        af = self.cfg.airframe
        if self.landed:
            if u1 * math.cos(s[0]) * math.cos(s[2]) <= af.mass_kg * af.g_mps2:
                # resting on the ground: no sinking, no sliding, level; yaw may still turn
                self.state = (0.0, 0.0, 0.0, 0.0, s[4], 0.0, 0.0, 0.0, s[8], 0.0, s[10], 0.0)
                return
            self.landed = False
        s = self.model.rk4(s, u1, u2, u3, u4, dt)
        if s[6] <= 0.0:
            self.landed = True
            self.landed_since_s = self.time_s
            s = (0.0, 0.0, 0.0, 0.0, s[4], 0.0, 0.0, 0.0, s[8], 0.0, s[10], 0.0)
        self.state = s

    # ----------------------------------------------------------- telemetry
    @property
    def time_boot_ms(self) -> int:
        return int(round(self.time_s * 1000.0))

    def custom_mode(self) -> int:
        main, sub = self.mode
        return (main << 16) | (sub << 24)

    def landed_state(self) -> int:
        if self.landed:
            return MAV.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode == MODE_LAND:
            return MAV.MAV_LANDED_STATE_LANDING
        return MAV.MAV_LANDED_STATE_IN_AIR

    def _heartbeat(self) -> MAVLinkMessage:
        """HEARTBEAT: quadrotor, PX4, armed flag, PX4 custom mode, CRITICAL while a failsafe is active."""
        base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        if self.failsafe:
            status = MAV.MAV_STATE_CRITICAL
        else:
            status = MAV.MAV_STATE_ACTIVE if self.armed else MAV.MAV_STATE_STANDBY
        return self.codec.mav.heartbeat_encode(
            MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4, base, self.custom_mode(), status, 3
        )

    def heartbeat_frames(self) -> list[bytes]:
        """HEARTBEAT + SYS_STATUS + EXTENDED_SYS_STATE (the shell sends these at 1 Hz of wall time)."""
        mav = self.codec.mav
        hb = self._heartbeat()
        sensors = SENSORS | PREARM_CHECK
        # errors_comm: the drop counter, so a peer (or a test) can see that bad input is counted
        errors = min(self.drop_count, 0xFFFF)
        sys_status = mav.sys_status_encode(
            sensors, sensors, sensors, 100, 12600, -1, 100, 0, errors, 0, 0, 0, 0
        )
        return [self.codec.pack(hb), self.codec.pack(sys_status), self.codec.pack(self._extended_sys_state())]

    def _extended_sys_state(self) -> MAVLinkMessage:
        self._last_landed_reported = self.landed_state()
        return self.codec.mav.extended_sys_state_encode(
            MAV.MAV_VTOL_STATE_UNDEFINED, self._last_landed_reported
        )

    def telemetry_due(self) -> bool:
        """True when the telemetry schedule (in simulation time) wants a new sample."""
        return self.time_s + 1e-9 >= self._next_telemetry_s

    def telemetry_frames(self) -> list[bytes]:
        """One sample of the streamed telemetry, stamped with simulation time; LOCAL_POSITION_NED last.

        Framed by `simlink.wire` (the same bytes as pymavlink, ~3x cheaper); signed links use pymavlink.
        """
        mav = self.codec.mav
        if mav.signing.sign_outgoing:
            return self.telemetry_frames_pymavlink()
        self._next_telemetry_s = self.time_s + 1.0 / self.cfg.telemetry_rate_hz
        phi, p, th, q, psi, r, z, vz, x, vx, y, vy = self.state
        t_ms = int(round(self.time_s * 1000.0))
        # euler_nwu_to_ned, _body_rates_ned, nwu_to_ned inlined (sign flips only)
        roll, pitch, yaw = phi, -th, -psi
        q_ned, r_ned = -q, -r
        qw = quat_from_euler(roll, pitch, yaw)
        n, e, d = x, -y, -z
        vn, ve, vd = vx, -vy, -vz
        lat, lon = self._latlon(n, e)
        home_alt_m = self.cfg.home_alt_m
        out = [
            wire.ATTITUDE.frame(mav, t_ms, roll, pitch, yaw, p, q_ned, r_ned),
            wire.ATTITUDE_QUATERNION.frame(mav, t_ms, qw[0], qw[1], qw[2], qw[3], p, q_ned, r_ned,
                                           0, 0, 0, 0),
            wire.GLOBAL_POSITION_INT.frame(
                mav, t_ms, lat, lon, int(round((home_alt_m - d) * 1000)), int(round(-d * 1000)),
                int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)),
                int(round(math.degrees(yaw) % 360.0 * 100)) % 36000,
            ),
        ]
        if self.last_setpoint_s > -math.inf:
            sp = self.setpoint
            sq = sp.q_wxyz
            out.append(wire.ATTITUDE_TARGET.frame(mav, t_ms, sq[0], sq[1], sq[2], sq[3], 0.0, 0.0, 0.0,
                                                  sp.thrust_norm, sp.type_mask))
        landed = self.landed_state()
        if self._last_landed_reported != landed:
            self._last_landed_reported = landed
            out.append(wire.EXTENDED_SYS_STATE.frame(mav, MAV.MAV_VTOL_STATE_UNDEFINED, landed))
        out.append(wire.LOCAL_POSITION_NED.frame(mav, t_ms, n, e, d, vn, ve, vd))
        return out

    def telemetry_frames_pymavlink(self) -> list[bytes]:
        """`telemetry_frames` through pymavlink's message objects (signed links; the reference in tests)."""
        self._next_telemetry_s = self.time_s + 1.0 / self.cfg.telemetry_rate_hz
        mav = self.codec.mav
        s = self.state
        t_ms = self.time_boot_ms
        roll, pitch, yaw = euler_nwu_to_ned(s[0], s[2], s[4])
        p, q, r = _body_rates_ned(s)
        qw = quat_from_euler(roll, pitch, yaw)
        n, e, d = nwu_to_ned(s[8], s[10], s[6])
        vn, ve, vd = nwu_to_ned(s[9], s[11], s[7])
        out = [
            mav.attitude_encode(t_ms, roll, pitch, yaw, p, q, r),
            mav.attitude_quaternion_encode(t_ms, qw[0], qw[1], qw[2], qw[3], p, q, r),
            self._global_position(t_ms, n, e, d, vn, ve, vd, yaw),
        ]
        if self.last_setpoint_s > -math.inf:
            sp = self.setpoint
            out.append(
                mav.attitude_target_encode(t_ms, sp.type_mask, sp.q_wxyz, 0.0, 0.0, 0.0, sp.thrust_norm)
            )
        if self._last_landed_reported != self.landed_state():
            out.append(self._extended_sys_state())
        out.append(mav.local_position_ned_encode(t_ms, n, e, d, vn, ve, vd))
        return [self.codec.pack(m) for m in out]

    def _global_position(
        self, t_ms: int, n: float, e: float, d: float, vn: float, ve: float, vd: float, yaw: float
    ) -> MAVLinkMessage:
        lat, lon = self._latlon(n, e)
        hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
        return self.codec.mav.global_position_int_encode(
            t_ms,
            lat,
            lon,
            int(round((self.cfg.home_alt_m - d) * 1000)),
            int(round(-d * 1000)),
            int(round(vn * 100)),
            int(round(ve * 100)),
            int(round(vd * 100)),
            hdg,
        )

    def _latlon(self, n: float, e: float) -> tuple[int, int]:
        """Flat-earth offset from home, in degE7 (agrees with LOCAL_POSITION_NED to well under 1 cm here)."""
        lat = self.cfg.home_lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.cfg.home_lon_deg + math.degrees(
            e / (EARTH_RADIUS_M * math.cos(math.radians(self.cfg.home_lat_deg)))
        )
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def _home_position(self) -> MAVLinkMessage:
        c = self.cfg
        return self.codec.mav.home_position_encode(
            int(round(c.home_lat_deg * 1e7)),
            int(round(c.home_lon_deg * 1e7)),
            int(round(c.home_alt_m * 1000)),
            0.0,
            0.0,
            0.0,
            (1.0, 0.0, 0.0, 0.0),
            0.0,
            0.0,
            0.0,
            int(self.time_s * 1e6),
        )

    def _autopilot_version(self) -> MAVLinkMessage:
        uid = 0x5253494D00000000 + self.cfg.system_id  # "RSIM" + system id: unique per instance
        return self.codec.mav.autopilot_version_encode(
            CAPABILITIES,
            PX4_VERSION,
            0,
            0,
            0,
            bytes(8),
            bytes(8),
            bytes(8),
            0x26AC,
            0x0011,
            uid,
        )

    def _message_by_id(self, msg_id: int, request: MAVLinkMessage) -> MAVLinkMessage | None:
        if msg_id == MAV.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home_position()
        if msg_id == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version()
        if msg_id == MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return self._extended_sys_state()
        return None

    # ---------------------------------------------------------------- outbox
    def _send(self, msg: MAVLinkMessage, addr: Any) -> None:
        self._outbox.append((self.codec.pack(msg), addr))

    def take_outbox(self) -> list[tuple[bytes, Any]]:
        """Frames queued by replies since the last call, with their destination (None = all peers)."""
        out, self._outbox = self._outbox, []
        return out

    def _event(self, now_s: float, text: str) -> None:
        """Record a state change and announce it at once: HEARTBEAT (mode/armed) + STATUSTEXT, to every peer."""
        self.events.append((now_s, text))
        mav = self.codec.mav
        sev = MAV.MAV_SEVERITY_WARNING if "failsafe" in text else MAV.MAV_SEVERITY_INFO
        self._outbox.append((self.codec.pack(self._heartbeat()), None))
        self._outbox.append((self.codec.pack(mav.statustext_encode(sev, text.encode()[:50])), None))

    # ------------------------------------------------------------ lockstep
    def note_lockstep_timeout(self) -> None:
        """The lockstep barrier stepped without this vehicle's setpoint: say so (DEBUG STATUSTEXT, also in the
        tlog), so a run whose bounded wait fired is recognisable from its logs as not the deterministic run."""
        text = f"{LOCKSTEP_TIMEOUT_TEXT} t={self.time_s:.3f}"
        self._outbox.append((self.codec.pack(self.codec.mav.statustext_encode(MAV.MAV_SEVERITY_DEBUG,
                                                                                text.encode())), None))

    def has_setpoint_for(self, tick_ms: int) -> bool:
        """A setpoint for the current lockstep tick arrived (stamped with it, or unstamped)."""
        if not self.setpoint_since_step:
            return False
        st = self.setpoint.stamp_ms
        return st == 0 or st >= tick_ms

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))


def _body_rates_ned(s: State) -> tuple[float, float, float]:
    """Body rates reported on the wire; the model's Euler rates are used as rates (small-angle), FRD signs."""
    return s[1], -s[3], -s[5]


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).rstrip("\x00").strip()
