"""Sans-IO MAVLink vehicle: one simulated quadrotor (PX4 or ArduCopter), the facade the World and the tests use.

No sockets and no clocks: the shell feeds datagrams with `receive(data, addr, now_s)`, advances physics with
`advance(period_s)`, and collects `(frame_bytes, addr_or_None)` from `take_outbox()` (None = all peers).
Simulation time is the only time used for behaviour (offboard loss, failsafe, telemetry intervals and stamps);
the wall clock only paces HEARTBEAT/SYS_STATUS, which the shell triggers with `heartbeat_frames()`.

The rooms behind it: the autopilot `personality` (simlink/autopilot/personality.py: arming, modes, failsafe, HEARTBEAT
words, parameters, the control law; PX4's `Commander` or `ArduCopter`, one object chosen by `VehicleConfig.autopilot`
in `PERSONALITIES`), `telemetry` (encoders and per-message intervals), `identity` (who we are, home, system id
claims), `holdland` (HOLD/LAND position control), `plant` (dynamics and the attitude loop), `params`, `setpoint`.
This module is the endpoint: it routes messages and commands to them, applies what the personality decides and
queues every frame they return; none of them holds the vehicle (telemetry reads it through its `VehicleView`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from companion.link.codec import MAV, Codec, MAVLinkMessage
from companion.link.signing import UtcClock
from companion.link.texts import LOCKSTEP_TIMEOUT_TEXT
from simlink.autopilot.ardupilot import ArduCopter
from simlink.autopilot.commander import Commander
from simlink.autopilot.holdland import HoldLand
from simlink.autopilot.personality import FlightMode, Personality, Transition
from simlink.autopilot.px4 import MODE_HOLD, MODE_LAND, MODE_NAMES, MODE_OFFBOARD, MODE_POSCTL
from simlink.autopilot.setpoint import ATTITUDE_MODE_MASK, Setpoint
from simlink.config import VehicleConfig
from simlink.endpoint import identity, params
from simlink.endpoint.telemetry import DEBUG_VECT, Telemetry
from simlink.environment.sensors import Sensors
from simlink.environment.weather import STREAM_SENSORS, Vec3, vehicle_rng
from simlink.physics.dynamics import State
from simlink.physics.plant import Air, Inputs, Plant

__all__ = ["LOCKSTEP_TIMEOUT_TEXT", "MODE_HOLD", "MODE_LAND", "MODE_NAMES", "MODE_OFFBOARD", "MODE_POSCTL",
           "ATTITUDE_MODE_MASK", "Setpoint", "VehicleConfig", "VehicleCore"]

AUTOPILOT_COMPONENT = 1
MOTORS_NAME = b"motors"  # the truth log's DEBUG_VECT of an autopilot's own inner loop (`take_truth`)
# VehicleConfig.autopilot -> its personality (any other name: PX4's, as before)
PERSONALITIES: dict[str, Callable[[VehicleConfig], Personality]] = {"px4": Commander.from_config,
                                                                    "ardupilot": ArduCopter.from_config}


class VehicleCore:
    """One quadrotor: its MAVLink endpoint in front of the personality, telemetry, controllers and plant."""

    def __init__(self, cfg: VehicleConfig, *, clock_utc: UtcClock | None = None) -> None:
        """`clock_utc` (injected, UTC seconds) drives the signing clock only; the shell restores and persists
        that clock (`codec.signer.last_stamp`)."""
        self.cfg = cfg
        self.codec = Codec(cfg.system_id, AUTOPILOT_COMPONENT, cfg.signing_key, clock=clock_utc,
                           first_stamp=cfg.signing_first_stamp, fleet_ids=cfg.signing_fleet_ids)
        self.personality: Personality = PERSONALITIES.get(cfg.autopilot, Commander.from_config)(cfg)
        air = None
        if not cfg.wind.still or cfg.drag.active:
            air = Air(cfg.wind.at_vehicle(cfg.weather_seed, cfg.instance), cfg.drag, cfg.airframe.mass_kg,
                      cfg.weather_from_s)
        self.plant = Plant(cfg.airframe, cfg.attitude_gains, cfg.spawn_pos_nwu_m, cfg.spawn_yaw_rad,
                           cfg.physics_rate_hz, cfg.plant_input_rate_hz, air)  # rotors: U1..U4 every tick
        self.holdland = HoldLand.for_airframe(cfg.airframe, cfg.max_tilt_internal_rad, cfg.land_speed_mps,
                                              cfg.spawn_pos_nwu_m[2])
        sensors = None if cfg.sensors.perfect else Sensors(
            cfg.sensors, vehicle_rng(cfg.weather_seed, cfg.instance, STREAM_SENSORS))
        self.telemetry = Telemetry(self.codec, round(1e6 / cfg.telemetry_rate_hz), cfg.home_lat_deg, sensors,
                                   cfg.weather_from_s, boot_offset_ms=cfg.boot_offset_ms,
                                   utc_epoch_us=cfg.utc_epoch_us, physics_step_us=1e6 / cfg.physics_rate_hz)
        self.setpoint = Setpoint(psi_rad=cfg.spawn_yaw_rad)
        self.home = identity.Home.at_spawn(cfg.spawn_pos_nwu_m)
        self.identity = cfg.identity or self.personality.default_identity  # AUTOPILOT_VERSION's values
        self.claims = identity.link_claims(cfg.system_id)  # which address speaks for which system id
        self.ever_armed = False
        self.last_setpoint_s = -math.inf
        self.setpoint_since_step = False
        self.dropped: Counter[str] = Counter()
        self.events: list[tuple[float, str]] = []
        self._outbox: list[tuple[bytes, Any]] = []
        self._rx_clock_s = 0.0  # the simulation clock at the datagram being handled (receive's clock_s)
        self._period_end_tick = -1  # the physics tick the period `advance_until` began ends at (-1: none begun)
        self._ack_param2 = 0  # the COMMAND_ACK's result_param2 of the command being handled (a capped interval)
        self._motors_seq = _Sequence(cfg.system_id, AUTOPILOT_COMPONENT)  # the inner loop's truth records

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
            ok, conflicts = identity.claim(self.claims, msg, addr, claim_s)
            for line in conflicts:  # a new live duplicate: recorded, and announced to everyone
                self.events.append((self.time_s, line))
                self._statustext(MAV.MAV_SEVERITY_WARNING, identity.duplicate_text(msg.get_srcSystem()))
            if not ok:
                continue  # a second address using an established system id (simlink.endpoint.identity)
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
            self._ack_param2 = 0
            result = self._on_command(msg, addr, now_s)
            self._send(self.codec.mav.command_ack_encode(msg.command, result, 0, self._ack_param2,
                                                         msg.get_srcSystem(), msg.get_srcComponent()), addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            table = self.personality.param_names
            for i in range(len(table)):
                self._send(params.param_value(self.codec.mav, self.cfg, table, i), addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            table = self.personality.param_names
            idx = params.index_of(msg, table)
            if idx >= 0:
                self._send(params.param_value(self.codec.mav, self.cfg, table, idx), addr)
            else:
                self.dropped["unknown_param"] += 1
            return True
        if mid == MAV.MAVLINK_MSG_ID_PARAM_SET:
            self._on_param_set(params.param_id(msg.param_id), msg.param_value, addr)
            return True
        if mid == MAV.MAVLINK_MSG_ID_TIMESYNC:  # time base: answered as PX4 does (telemetry.timesync_reply)
            reply = self.telemetry.timesync_reply(msg, self._rx_clock_s)
            if reply is not None:
                self._outbox.append((reply, addr))
            return reply is not None
        if mid == MAV.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
            self._send(params.ftp_nak(self.codec.mav, msg), addr)
            return True
        if self.personality.on_message(msg, self.cfg.system_id, self.telemetry, now_s):
            self._apply(self.personality.take_transitions())  # e.g. ArduCopter's SET_MODE, REQUEST_DATA_STREAM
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
        result = self.personality.command(command, p, now_s, self.last_setpoint_s, self.plant.landed)
        if result is not None:
            self._apply(self.personality.take_transitions())
            return result
        tel = self.telemetry
        if command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:
            result, self._ack_param2 = tel.request_interval(p[0], p[1])  # the capped interval, if it was capped
            return result
        # who we are: AUTOPILOT_VERSION, HOME, PROTOCOL_VERSION
        asked = identity.request(command, p[0], self.identity, self.codec.pack, self._requested)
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

    def _requested(self, msg_id: int) -> bytes | int:
        """REQUEST_MESSAGE of `msg_id` now: its frame, or the MAV_RESULT refusing it."""
        return self.telemetry.request(msg_id, self)

    def _on_param_set(self, pid: str, value: float, addr: Any) -> None:
        table = self.personality.param_names
        new = params.with_value(self.cfg, table, pid, value)
        if new is None:
            self.dropped["bad_param_set"] += 1
        else:
            self._configure(new)
        if pid in table:
            self._send(params.param_value(self.codec.mav, self.cfg, table, table.index(pid)), addr)

    def _configure(self, cfg: VehicleConfig) -> None:
        """Take a changed config (a parameter was set) into every room that keeps a copy of it."""
        airframe_changed = cfg.airframe != self.cfg.airframe
        self.cfg = cfg
        self.personality.configure(cfg)
        if airframe_changed:
            self.plant.set_airframe(cfg.airframe)
            self.holdland = HoldLand.for_airframe(cfg.airframe, cfg.max_tilt_internal_rad, cfg.land_speed_mps,
                                                  self.holdland.target_altitude_m)

    def _apply(self, transitions: list[Transition]) -> None:
        """Act on the personality's decisions, then announce each one."""
        for t in transitions:
            if t.armed:
                self.plant.release(t.t_s)
                self.home = identity.Home.here(self.plant.state)  # PX4 sets home at arming and announces it
                frame = self.telemetry.request(MAV.MAVLINK_MSG_ID_HOME_POSITION, self)
                assert isinstance(frame, bytes)  # HOME_POSITION always has something to report
                self._outbox.append((frame, None))
                self.ever_armed = True
            if t.armed or t.hold:
                self.holdland.capture(self.plant.state)
            self._event(t.t_s, t.text)

    # ------------------------------------------------------------- physics
    def advance(self, period_s: float) -> None:
        """Integrate physics over `period_s` (RK4 at the physics rate, inner loop at the attitude rate), or over
        what remains of the period `advance_until` began.

        A message due by its own interval inside the period (telemetry.py: faster than the samples, or off their
        grid) stops the physics at the first physics tick at or after its instant, where `Telemetry.substep`
        takes its fields (that tick's state and time_boot_ms); the next sample frames them first. The physics is
        the same with or without such stops (the fused path keeps its clock and held inputs in the plant), and
        without any (the default schedule) it is one `_physics` call, as before.
        """
        plant = self.plant
        end = self._period_end_tick
        if end < 0:  # a new period
            end = plant.tick + plant.steps_in(period_s)
        self._period_end_tick = -1
        self.setpoint_since_step = False  # the lockstep barrier's: a setpoint after this step, not during it
        if self.telemetry.next_due_us < round(end * plant.dt * 1e6):
            self._substeps(end, end)
        self._physics(end - plant.tick)

    def advance_until(self, period_s: float, until_s: float) -> None:
        """Real time: begin the period (or go on with the one begun), as far as the last instant up to `until_s`
        (simulation time) at which a message is due inside it, taking those messages (`Telemetry.substep`); the
        World sends them now (`substep_frames`) and finishes the period with `advance` when its end is due."""
        plant = self.plant
        if self._period_end_tick < 0:
            self._period_end_tick = plant.tick + plant.steps_in(period_s)
        self._substeps(self._period_end_tick, math.floor(until_s * plant.physics_rate_hz + 1e-6))

    def next_substep_s(self, period_s: float) -> float | None:
        """Simulation time of the next instant inside the period begun (else the one `advance(period_s)` would
        integrate) at which a message is due: the physics tick `advance` would stop at; None if there is none."""
        plant = self.plant
        end = self._period_end_tick
        if end < 0:
            end = plant.tick + plant.steps_in(period_s)
        tick = self._tick_at(self.telemetry.next_due_us)
        return tick * plant.dt if tick < end else None

    def _tick_at(self, instant_us: int) -> int:
        """The first physics tick at or after a simulation instant [us]."""
        return max(self.plant.tick, math.ceil(instant_us * self.plant.physics_rate_hz * 1e-6 - 1e-6))

    def _substeps(self, end: int, limit: int) -> None:
        """Physics to each instant before tick `end` and at most tick `limit` at which a message is due, taking
        the messages there (bounded: each call leaves every due message's next instant after this tick)."""
        plant, tel = self.plant, self.telemetry
        for _ in range(end - plant.tick + 1):
            tick = self._tick_at(tel.next_due_us)
            if tick >= end or tick > limit:
                return
            self._physics(tick - plant.tick)
            tel.substep(self)

    def substep_frames(self) -> list[bytes]:
        """The frames of the messages taken inside the current period so far, framed now (the real-time World
        sends them at their paced time; otherwise the next `telemetry_frames` holds them)."""
        return self.telemetry.take_pending()

    def _physics(self, steps: int) -> None:
        """`steps` physics steps. Flying a live setpoint (OFFBOARD, ArduCopter's GUIDED as a throttle: the hot path)
        runs the personality's `fly`, `Plant.fly`'s fused loop on local floats; every other case, and the steps
        where the personality acts or the vehicle touches the ground, take the generic per-step path with the
        personality's `control` law. Both do the same operations in the same order (tests/test_perf.py,
        bench/run.py)."""
        plant, autopilot = self.plant, self.personality
        while steps > 0:
            if autopilot.offboard_flying(plant.pinned, plant.landed, plant.time_s, self.last_setpoint_s):
                steps -= autopilot.fly(plant, self.setpoint, steps, self.last_setpoint_s, self.cfg.airframe)
                if steps <= 0:
                    break
            autopilot.supervise(plant.time_s, self.last_setpoint_s, plant.landed, plant.landed_since_s)
            self._apply(autopilot.take_transitions())
            if plant.inner_loop_due():
                plant.inputs = self._control()
            plant.step()
            steps -= 1

    def _control(self) -> Inputs:
        """U1..U4 of this inner-loop step: the personality's control law for its mode."""
        return self.personality.control(self.plant, self.setpoint, self.last_setpoint_s, self.holdland,
                                        self.cfg.airframe)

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
        return self.personality.armed

    @property
    def mode(self) -> FlightMode:
        return self.personality.mode

    @property
    def mode_name(self) -> str:
        return self.personality.mode.name

    @property
    def failsafe(self) -> bool:
        return self.personality.failsafe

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
        return self.personality.custom_mode

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: on the ground, landing (armed in LAND), else in the air."""
        if self.plant.landed:
            return MAV.MAV_LANDED_STATE_ON_GROUND
        if self.personality.is_landing:
            return MAV.MAV_LANDED_STATE_LANDING
        return MAV.MAV_LANDED_STATE_IN_AIR

    # ----------------------------------------------------------- telemetry
    def heartbeat_frames(self) -> list[bytes]:
        """HEARTBEAT + SYS_STATUS + EXTENDED_SYS_STATE (the shell sends these at 1 Hz of wall time)."""
        return self.telemetry.heartbeat_group(self)

    def telemetry_frames(self) -> list[bytes]:
        """One telemetry sample: the messages due now in simulation time, stamped with it; LOCAL_POSITION_NED last.

        Framed by `simlink.endpoint.wire` (the same bytes as pymavlink, ~3x cheaper); signed links use pymavlink."""
        return self.telemetry.sample(self)

    def telemetry_frames_pymavlink(self) -> list[bytes]:
        """`telemetry_frames` through pymavlink's message objects (signed links; the reference in tests)."""
        return self.telemetry.sample(self, pymavlink=True)

    def take_truth(self) -> list[bytes]:
        """The ground-truth frames (true ATTITUDE, LOCAL_POSITION_NED, the wind) of the samples since the last
        call, for the shell's truth log; recorded only while `telemetry.record_truth` is set. With the autopilot's
        own inner loop one more follows them: DEBUG_VECT "motors" (time_usec the simulation time; x the rate-loop
        steps with a motor at 0 or 1, y the rate-loop steps, both counted since the vehicle was made; z the plant's
        true hover command), on a sequence of its own."""
        out = self.telemetry.take_truth()
        rec = self.personality.motor_record
        if out and rec is not None:
            out.append(DEBUG_VECT.frame(self._motors_seq, round(self.time_s * 1e6), float(rec[0]), float(rec[1]),
                                        rec[2], MOTORS_NAME))
        return out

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
        self._statustext(sev, text.encode()[:50])

    def _statustext(self, severity: int, text: bytes) -> None:
        """A STATUSTEXT to every peer."""
        self._outbox.append((self.codec.pack(self.codec.mav.statustext_encode(severity, text)), None))

    # ------------------------------------------------------------ lockstep
    def note_lockstep_timeout(self) -> None:
        """The lockstep barrier stepped without this vehicle's setpoint: say so (DEBUG STATUSTEXT, also in the
        tlog), so a run whose bounded wait fired is recognisable from its logs as not the deterministic run."""
        self._statustext(MAV.MAV_SEVERITY_DEBUG, f"{LOCKSTEP_TIMEOUT_TEXT} t={self.time_s:.3f}".encode())

    def has_setpoint_for(self, tick_ms: int) -> bool:
        """A setpoint for the current lockstep tick arrived (stamped with it, or unstamped)."""
        if not self.setpoint_since_step:
            return False
        st = self.setpoint.stamp_ms
        return st == 0 or st >= tick_ms + self.cfg.boot_offset_ms  # the companion stamps our boot clock


class _Sequence:
    """A MAVLink sequence of its own, with the vehicle's ids (the truth log's inner-loop records)."""

    __slots__ = ("seq", "srcSystem", "srcComponent")

    def __init__(self, system_id: int, component_id: int) -> None:
        self.seq, self.srcSystem, self.srcComponent = 0, system_id, component_id
