"""Sans-IO MAVLink vehicle: one simulated quadrotor with PX4 semantics, the facade the World and the tests use.

No sockets and no clocks: the shell feeds datagrams with `receive(data, addr, now_s)`, advances physics with
`advance(period_s)`, and collects `(frame_bytes, addr_or_None)` from `take_outbox()` (None = all peers).
Simulation time is the only time used for behaviour (offboard loss, failsafe, telemetry intervals and stamps);
the wall clock only paces HEARTBEAT/SYS_STATUS, which the shell triggers with `heartbeat_frames()`.

The rooms behind it: `commander` (arming, modes, failsafe), `telemetry` (encoders and per-message intervals),
`holdland` (HOLD/LAND position control), `plant` (dynamics and the attitude loop), `params`, `setpoint`, `px4`.
This module is the endpoint: it routes messages and commands to them and applies what the commander decides.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from companion.link.codec import MAV, Codec, MAVLinkMessage
from companion.link.signing import UtcClock
from companion.link.texts import LOCKSTEP_TIMEOUT_TEXT
from simlink.autopilot.ardupilot import ArduCopter
from simlink.autopilot.commander import Commander, Transition
from simlink.autopilot.holdland import HoldLand
from simlink.autopilot.px4 import MODE_HOLD, MODE_LAND, MODE_NAMES, MODE_OFFBOARD, MODE_POSCTL, Mode
from simlink.autopilot.setpoint import ATTITUDE_MODE_MASK, Setpoint
from simlink.config import VehicleConfig
from simlink.endpoint import identity, params
from simlink.endpoint.telemetry import Telemetry
from simlink.environment.sensors import Sensors
from simlink.environment.weather import STREAM_SENSORS, Vec3, vehicle_rng
from simlink.physics.dynamics import State
from simlink.physics.plant import NO_INPUTS, Air, Inputs, Plant

__all__ = ["LOCKSTEP_TIMEOUT_TEXT", "MODE_HOLD", "MODE_LAND", "MODE_NAMES", "MODE_OFFBOARD", "MODE_POSCTL",
           "ATTITUDE_MODE_MASK", "Setpoint", "VehicleConfig", "VehicleCore"]

AUTOPILOT_COMPONENT = 1


class VehicleCore:
    """One quadrotor: its MAVLink endpoint in front of the commander, telemetry, controllers and plant."""

    PARAMS = params.NAMES

    def __init__(self, cfg: VehicleConfig, *, clock_utc: UtcClock | None = None) -> None:
        """`clock_utc` (injected, UTC seconds) drives the signing clock only; the shell restores and persists
        that clock (`codec.signer.last_stamp`)."""
        self.cfg = cfg
        self.codec = Codec(cfg.system_id, AUTOPILOT_COMPONENT, cfg.signing_key, clock=clock_utc,
                           first_stamp=cfg.signing_first_stamp, fleet_ids=cfg.signing_fleet_ids)
        self.commander: Commander | ArduCopter = Commander(cfg.offboard_loss_timeout_s, cfg.failsafe_hold_s)
        self.ardupilot: ArduCopter | None = None  # the ArduCopter personality (cfg.autopilot), else PX4's
        if cfg.autopilot == "ardupilot":
            self.commander = self.ardupilot = ArduCopter(cfg.ardupilot)
        air = None
        if not cfg.wind.still or cfg.drag.active:
            air = Air(cfg.wind.at_vehicle(cfg.weather_seed, cfg.instance), cfg.drag, cfg.airframe.mass_kg,
                      cfg.weather_from_s)
        self.plant = Plant(cfg.airframe, cfg.attitude_gains, cfg.spawn_pos_nwu_m, cfg.spawn_yaw_rad,
                           cfg.physics_rate_hz, cfg.attitude_rate_hz, air)
        self.holdland = HoldLand.for_airframe(cfg.airframe, cfg.max_tilt_internal_rad, cfg.land_speed_mps,
                                              cfg.spawn_pos_nwu_m[2])
        sensors = None if cfg.sensors.perfect else Sensors(
            cfg.sensors, vehicle_rng(cfg.weather_seed, cfg.instance, STREAM_SENSORS))
        self.telemetry = Telemetry(self.codec, round(1e6 / cfg.telemetry_rate_hz), cfg.home_lat_deg, sensors,
                                   cfg.weather_from_s, boot_offset_ms=cfg.boot_offset_ms,
                                   utc_epoch_us=cfg.utc_epoch_us)
        self.setpoint = Setpoint(psi_rad=cfg.spawn_yaw_rad)
        self.home = identity.Home.at_spawn(cfg.spawn_pos_nwu_m)
        self.identity = cfg.identity or identity.default_for(self.commander)  # AUTOPILOT_VERSION's values
        self.claims = identity.link_claims(cfg.system_id)  # which address speaks for which system id
        self.ever_armed = False
        self.last_setpoint_s = -math.inf
        self.setpoint_since_step = False
        self.dropped: Counter[str] = Counter()
        self.events: list[tuple[float, str]] = []
        self._outbox: list[tuple[bytes, Any]] = []
        self._rx_clock_s = 0.0  # the simulation clock at the datagram being handled (receive's clock_s)

    # ------------------------------------------------------------------ inputs
    def receive(self, data: bytes, addr: Any, now_s: float, *, clock_s: float | None = None,
                wall_s: float | None = None) -> list[MAVLinkMessage]:
        """Handle one datagram from `addr`; returns the messages that were valid and addressed to us. `clock_s`:
        the simulation clock at reception when it runs between steps (realtime; TIMESYNC answers read it).
        `wall_s`: the shell's wall clock, which judges who is a live sender of a system id (other systems live in
        wall time: a lockstep run's 40x would make a 50 ms burst span 2 s); None: `now_s`."""
        self._rx_clock_s = now_s if clock_s is None else clock_s
        claim_s = now_s if wall_s is None else wall_s
        handled = []
        codec_drops = self.codec.dropped.total()
        msgs = self.codec.parse(data)
        if not msgs and self.codec.dropped.total() == codec_drops:
            self.dropped["no_frame"] += 1  # e.g. an empty datagram: nothing the codec could even count
        for msg in msgs:
            if not identity.claim(self, msg, addr, claim_s):
                continue  # a second address using an established system id (simlink.identity)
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
        return ts in (0, self.cfg.system_id) and tc in (0, AUTOPILOT_COMPONENT)

    def _handle(self, msg: MAVLinkMessage, addr: Any, now_s: float) -> bool:
        """Route one message; False when it was not for us or not something we handle (counted)."""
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
            result = self._on_command(msg, addr, now_s)
            self._send(self.codec.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                         msg.get_srcComponent()), addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for i in range(len(params.names(self.cfg))):
                self._send(params.param_value(self.codec.mav, self.cfg, i), addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            idx = params.index_of(msg, self.cfg)
            if idx >= 0:
                self._send(params.param_value(self.codec.mav, self.cfg, idx), addr)
            else:
                self.dropped["unknown_param"] += 1
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_SET:
            self._on_param_set(params.param_id(msg.param_id), msg.param_value, addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_TIMESYNC:  # clock issue: answered as PX4 does (telemetry.timesync_reply)
            reply = self.telemetry.timesync_reply(msg, self._rx_clock_s)
            if reply is not None:
                self._outbox.append((reply, addr))
            return reply is not None
        if mid == MAV.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            self._send(params.ftp_nak(self.codec.mav, msg), addr)
            return True
        if self.ardupilot is not None and self.ardupilot.on_message(msg, self.cfg.system_id, self.telemetry, now_s):
            self._apply(self.ardupilot.take_transitions())  # SET_MODE, REQUEST_DATA_STREAM
            return True
        self.dropped["unhandled_message"] += 1
        return False

    def _on_setpoint(self, msg: MAVLinkMessage, now_s: float) -> bool:
        reason = self.setpoint.accept(msg)
        if reason is not None:
            self.dropped[reason] += 1
            return False
        self.last_setpoint_s = now_s
        self.setpoint_since_step = True
        return True

    def _on_command(self, msg: MAVLinkMessage, addr: Any, now_s: float) -> int:
        """The MAV_RESULT of a COMMAND_LONG/INT; replies other than the ACK are queued to the requester."""
        command = msg.command
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        result = self.commander.command(command, p, now_s, self.last_setpoint_s, self.plant.landed)
        if result is not None:
            self._apply(self.commander.take_transitions())
            return result
        tel = self.telemetry
        if command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            return tel.set_interval(p[0], p[1])
        asked = identity.request(self, command, p[0])  # who we are: AUTOPILOT_VERSION, HOME, PROTOCOL_VERSION
        if asked is not None:
            result, frame = asked
            if frame is not None:
                self._outbox.append((frame, addr))  # the message first, then the ACK (as PX4)
            return result
        if command == MAV.MAV_CMD_REQUEST_MESSAGE:
            reply = tel.request(p[0], self)
            if isinstance(reply, int):
                return reply
            self._outbox.append((reply, addr))
            return MAV.MAV_RESULT_ACCEPTED
        if command == MAV.MAV_CMD_GET_MESSAGE_INTERVAL:
            frame = tel.message_interval(int(p[0])) if math.isfinite(p[0]) else None
            if frame is None:
                return MAV.MAV_RESULT_UNSUPPORTED
            self._outbox.append((frame, addr))
            return MAV.MAV_RESULT_ACCEPTED
        self.dropped["unsupported_command"] += 1
        return MAV.MAV_RESULT_UNSUPPORTED

    def _on_param_set(self, pid: str, value: float, addr: Any) -> None:
        new = params.with_value(self.cfg, pid, value)
        if new is None:
            self.dropped["bad_param_set"] += 1
        else:
            self._configure(new)
        table = params.names(self.cfg)
        if pid in table:
            self._send(params.param_value(self.codec.mav, self.cfg, table.index(pid)), addr)

    def _configure(self, cfg: VehicleConfig) -> None:
        """Take a changed config (a parameter was set) into every room that keeps a copy of it."""
        airframe_changed = cfg.airframe != self.cfg.airframe
        self.cfg = cfg
        if self.ardupilot is not None:
            self.ardupilot.params = cfg.ardupilot
        else:
            self.commander.offboard_loss_timeout_s = cfg.offboard_loss_timeout_s
        if airframe_changed:
            self.plant.set_airframe(cfg.airframe)
            self.holdland = HoldLand.for_airframe(cfg.airframe, cfg.max_tilt_internal_rad, cfg.land_speed_mps,
                                                  self.holdland.target_altitude_m)

    def _apply(self, transitions: list[Transition]) -> None:
        """Act on the commander's decisions, then announce each one."""
        for t in transitions:
            if t.armed:
                self.plant.release(t.t_s)
                self._outbox.append((identity.set_home_here(self), None))  # PX4 sets and announces home
                self.ever_armed = True
            if t.armed or t.hold:
                self.holdland.capture(self.plant.state)
            self._event(t.t_s, t.text)

    # ------------------------------------------------------------- physics
    def advance(self, period_s: float) -> None:
        """Integrate physics over `period_s` (RK4 at the physics rate, inner loop at the attitude rate).

        Flying OFFBOARD (the hot path) runs `Plant.fly`, a fused loop on local floats; every other case, and
        the steps where the commander acts or the vehicle touches the ground, take the generic per-step path.
        Both do the same operations in the same order (tests/test_perf.py, bench/run.py).
        """
        plant, commander = self.plant, self.commander
        steps = plant.steps_in(period_s)
        self.setpoint_since_step = False
        while steps > 0:
            if commander.offboard_flying(plant.pinned, plant.landed, plant.time_s, self.last_setpoint_s):
                sp = self.setpoint
                steps -= plant.fly(sp.thrust_norm * self.cfg.airframe.max_thrust_n, sp.phi_rad, sp.theta_rad,
                                   sp.psi_rad, steps, self.last_setpoint_s, commander.offboard_loss_timeout_s)
                if steps <= 0:
                    break
            commander.supervise(plant.time_s, self.last_setpoint_s, plant.landed, plant.landed_since_s)
            self._apply(commander.take_transitions())
            if plant.inner_loop_due():
                plant.inputs = self._control()
            plant.step()
            steps -= 1

    def _control(self) -> Inputs:
        """U1..U4 for the current mode: OFFBOARD tracks the setpoint, HOLD/POSCTL/LAND the vehicle's own loops."""
        commander, plant = self.commander, self.plant
        if not commander.armed or plant.pinned:
            return NO_INPUTS
        if self.ardupilot is not None:
            return self.ardupilot.control(plant, self.setpoint, self.last_setpoint_s, self.holdland,
                                          self.cfg.airframe)
        max_thrust_n = self.cfg.airframe.max_thrust_n
        if commander.mode == MODE_OFFBOARD:
            sp = self.setpoint
            return plant.attitude_inputs(sp.thrust_norm * max_thrust_n, sp.phi_rad, sp.theta_rad, sp.psi_rad)
        if plant.landed:
            return NO_INPUTS  # idle on the ground
        s = plant.state
        cmd = self.holdland.land(s) if commander.mode == MODE_LAND else self.holdland.hold(s)
        return plant.attitude_inputs(cmd.thrust_norm * max_thrust_n, cmd.phi_rad, cmd.theta_rad, cmd.psi_rad)

    # ---------------------------------------------------- state, as the World and the tests read it
    @property
    def state(self) -> State:
        return self.plant.state

    @property
    def time_s(self) -> float:
        return self.plant.time_s

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.plant.time_s * 1000.0)) + self.cfg.boot_offset_ms

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def mode(self) -> Mode:
        return self.commander.mode

    @property
    def mode_name(self) -> str:
        return self.commander.mode.name

    @property
    def failsafe(self) -> bool:
        return self.commander.failsafe

    @property
    def pinned(self) -> bool:
        return self.plant.pinned

    @property
    def landed(self) -> bool:
        return self.plant.landed

    @landed.setter
    def landed(self, value: bool) -> None:
        self.plant.landed = value

    @property
    def wind_ned_mps(self) -> Vec3:
        """The wind at the vehicle during the last physics step, NED [m/s] (zero in still air)."""
        air = self.plant.air
        return (0.0, 0.0, 0.0) if air is None else air.wind_ned_mps

    @property
    def hold_target_z_m(self) -> float:
        return self.holdland.target_altitude_m

    def custom_mode(self) -> int:
        """The HEARTBEAT custom_mode word of the current mode."""
        return self.commander.mode.custom_mode

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: on the ground, landing (armed in LAND), else in the air."""
        if self.plant.landed:
            return MAV.MAV_LANDED_STATE_ON_GROUND
        if self.commander.is_landing:
            return MAV.MAV_LANDED_STATE_LANDING
        return MAV.MAV_LANDED_STATE_IN_AIR

    # ----------------------------------------------------------- telemetry
    def heartbeat_frames(self) -> list[bytes]:
        """HEARTBEAT + SYS_STATUS + EXTENDED_SYS_STATE (the shell sends these at 1 Hz of wall time)."""
        return self.telemetry.heartbeat_group(self)

    def telemetry_frames(self) -> list[bytes]:
        """One telemetry sample: the messages due now in simulation time, stamped with it; LOCAL_POSITION_NED last.

        Framed by `simlink.wire` (the same bytes as pymavlink, ~3x cheaper); signed links use pymavlink."""
        return self.telemetry.sample(self)

    def telemetry_frames_pymavlink(self) -> list[bytes]:
        """`telemetry_frames` through pymavlink's message objects (signed links; the reference in tests)."""
        return self.telemetry.sample(self, pymavlink=True)

    def take_truth(self) -> list[bytes]:
        """The ground-truth frames (true ATTITUDE, LOCAL_POSITION_NED, the wind) of the samples since the last
        call, for the shell's truth log; recorded only while `telemetry.record_truth` is set."""
        return self.telemetry.take_truth()

    @property
    def _last_landed_reported(self) -> int | None:
        """The landed state EXTENDED_SYS_STATE last reported (tests/test_perf.py saves and restores it)."""
        return self.telemetry.last_landed_reported

    @_last_landed_reported.setter
    def _last_landed_reported(self, value: int | None) -> None:
        self.telemetry.last_landed_reported = value

    @property
    def _next_telemetry_s(self) -> float:
        """When the next default-rate sample is due (tests/test_perf.py compares it across framings)."""
        return self.telemetry.last_sample_s + 1.0 / self.cfg.telemetry_rate_hz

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
        sev = MAV.MAV_SEVERITY_WARNING if "failsafe" in text else MAV.MAV_SEVERITY_INFO
        self._outbox.append((self.telemetry.heartbeat(self), None))
        self._outbox.append((self.codec.pack(self.codec.mav.statustext_encode(sev, text.encode()[:50])), None))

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
        return st == 0 or st >= tick_ms + self.cfg.boot_offset_ms  # the companion stamps our boot clock
