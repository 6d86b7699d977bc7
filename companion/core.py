"""Sans-IO companion: the client state machine toward one vehicle, around the rendezvous control tick.

Fed datagrams (`on_vehicle_datagram`, `on_peer_datagram`) and the wall time; `poll(now_wall)` returns what to
send as `(destination, frame)` with destination "vehicle", "peers" or "monitor", and `next_wake(now_wall)` says
when to call again. Behaviour runs on the vehicle's clock (telemetry time stamps), mapped to UTC for what
peers share (their stamps, aging, the mission start: `clock.py`'s TimeKeeper, fed SYSTEM_TIME and TIMESYNC by
the hooks marked "clock issue"); only link-level retries (command re-sends, our heartbeat, the bounded lockstep
peer wait) use the wall clock. The phases are in `phase.py`; the flight's control tick is the pure function
`flight.tick`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

from companion import dialect
from companion.acquire import PendingCommand, StreamOrder
from companion.arrival import within
from companion.clock import SIM_EPOCH_UTC_MS, TimeBase, TimeKeeper, unwrap_ms, wire_ms
from companion.control import flight
from companion.control import rendezvous as rv
from companion.control.filters import RhoFilter, filter_rho
from companion.control.translation import AttitudeThrust, Observer, TranslationGains, VehicleModel
from companion.frames import euler_ned_to_nwu, euler_nwu_to_ned, ned_to_nwu, quat_from_euler
from companion.link.claims import SystemClaims, addr_text
from companion.link.codec import MAV, Codec, MAVLinkMessage, telemetry_frames
from companion.link.signing import UtcClock
from companion.link.texts import PEER_WAIT_TIMEOUT_TEXT
from companion.peers import PeerLink, PeerTable, decode_distance, decode_distances, encode_distance
from companion.phase import Phase

Destination = Literal["vehicle", "peers", "monitor"]
COMPANION_COMPONENT = MAV.MAV_COMP_ID_ONBOARD_COMPUTER
PX4_MAIN_OFFBOARD = 6
PEER_LOST_NAME, PEER_BACK_NAME = b"peer_lost", b"peer_back"  # monitor link: a peer's distance went stale / back
SETPOINT_TYPE_MASK = (MAV.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE  # attitude + thrust
                      | MAV.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                      | MAV.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)

# SET_MESSAGE_INTERVAL, asked when the flight starts (in lockstep a fixed tick: the requests ride in the datagram
# of that tick's setpoint): what the control tick reads at its rate (ATTITUDE_TARGET too: the run's metrics read
# the flown setpoint from the vehicle's log), the rest at ground-station rates
CONTROL_RATE_MESSAGES = (MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                         MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET)
GROUND_STATION_HZ = {MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0, MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0}


REPEATS_BEFORE_REANSWER = 3  # lockstep: repeats without ATTITUDE_TARGET before a tick is answered again


@dataclass(frozen=True)
class CompanionConfig:
    """Everything one companion needs: its vehicle, peers, goal, gains and timing."""

    vehicle_id: int
    peer_ids: tuple[int, ...] = ()
    goal_xy_m: tuple[float, float] = (0.0, 0.0)
    altitude_m: float = 1.0
    heading_rad: float | None = None  # None: initial unicycle heading points at the goal
    start_s: float = 2.0  # mission start, mission time (UTC - epoch_utc_ms)
    epoch_utc_ms: int = SIM_EPOCH_UTC_MS  # UTC of mission time 0 (companion/clock.py: the time base)
    start_after_ready_s: float | None = None  # start rule "every peer ready, plus this" instead of start_s
    boot_time_stamps: bool = False  # the old time base (vehicle boot time as is): only tests use it
    control_rate_hz: float = 50.0
    unicycle: rv.UnicycleGains = field(default_factory=rv.UnicycleGains)
    translation: TranslationGains = field(default_factory=TranslationGains)
    model: VehicleModel = field(default_factory=VehicleModel)
    protocol: bool = True
    law: str = "paper"  # "paper" (eq 37) or "logn" (rate-normalised log-distance consensus)
    logn: rv.LognParams = field(default_factory=rv.LognParams)
    kdot: bool = True  # logn: dK_r/dt in the reference acceleration ([gains] reference_kdot)
    rho_filter_pole_radps: float = 0.0  # the distance filter's double pole; 0: off, rho as measured
    peer_timeout_s: float = 1.0
    lockstep: bool = False  # wait (bounded) for the peers' distances of the same tick: reproducible runs
    peer_wait_s: float = 1.0  # wall-clock bound of that wait (long enough for a loaded machine, paid once per
    # peer that falls silent; shorter than the simulator's lockstep timeout, so a waiting companion is not dropped)
    arrival_radius_m: float = 0.1
    report_radii_m: tuple[float, ...] = ()  # radii whose first crossing is reported as an event (mission radii_m)
    land_after_s: float | None = None  # after arrival; None = hold forever
    psi_d_rad: float = 0.0
    setpoints_before_offboard: int = 5
    link_timeout_s: float = 3.0  # wall time without anything from the vehicle -> LINK_LOST
    signing_key: bytes | None = None  # MAVLink 2 signing on the vehicle and peer links
    signing_stamp_file: str | None = None  # where the shell persists the signing clock (the core opens no file)
    signing_first_stamp: int = 0  # a fleet stream signed before this stamp is a replay (the launcher's run start)
    command_retry_s: float = 0.5
    request_intervals: bool = True  # ask the vehicle for CONTROL_RATE_MESSAGES / GROUND_STATION_HZ

    def message_intervals_us(self) -> dict[int, int]:
        """The SET_MESSAGE_INTERVAL requests: message id -> interval [us]."""
        control_us = round(1e6 / self.control_rate_hz)
        return {mid: control_us for mid in CONTROL_RATE_MESSAGES} | {
            mid: round(1e6 / hz) for mid, hz in GROUND_STATION_HZ.items()}

    def time_base(self) -> TimeBase:
        """The part of the configuration the time keeper uses."""
        return TimeBase(self.epoch_utc_ms, self.start_s, self.start_after_ready_s, boot_stamps=self.boot_time_stamps)

    def flight_law(self) -> flight.FlightLaw:
        """The part of the configuration the pure flight tick uses."""
        return flight.FlightLaw(self.goal_xy_m, self.altitude_m, self.psi_d_rad, self.unicycle, self.translation,
                                self.model, self.protocol, self.law, self.logn, self.kdot)


@dataclass
class Telemetry:
    """Latest vehicle state, converted to the paper frame."""

    stamp_ms: int = -1
    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    phi_rad: float = 0.0
    theta_rad: float = 0.0
    psi_rad: float = 0.0
    armed: bool = False
    main_mode: int = 0
    sub_mode: int = 0
    failsafe: bool = False  # HEARTBEAT system_status CRITICAL: the vehicle's own failsafe is active
    in_control: bool = False  # the vehicle's mode flies our setpoints (PX4 OFFBOARD, ArduCopter GUIDED_NOGPS)
    heartbeat_wall: float = -math.inf
    rx_wall: float = -math.inf

    def vehicle_state(self) -> flight.VehicleState:
        return flight.VehicleState(self.pos_m, self.vel_mps, self.phi_rad, self.theta_rad, self.psi_rad)

    @property
    def actuated(self) -> bool:
        """The vehicle flies our setpoints (armed, OFFBOARD): the disturbance observer's model holds."""
        return self.armed and self.in_control


@dataclass
class Acquisition:
    """Where the acquisition of the vehicle stands (stream, OFFBOARD, arm); replaced whole to start over."""

    setpoints_sent: int = 0  # setpoints of distinct ticks
    last_setpoint_ms: int = -1
    hold_m: tuple[float, float, float] | None = None  # where the UAV holds until the flight (re)starts
    observer: Observer | None = None  # the disturbance observer while holding (carried into the flight)


class Companion:
    """One UAV's flight software, I/O-free.

    Injected by the shell: `clock_utc` (UTC seconds; only the signing clock uses it), `session_id` (a random
    number per process, sent as our HEARTBEAT's custom_mode, free for an onboard controller: a log reader tells
    a restarted companion from a sequence wrap-around by it). The shell restores and persists the signing clock
(`codec.signer.last_stamp`)."""

    def __init__(self, cfg: CompanionConfig, *, clock_utc: UtcClock | None = None, session_id: int = 0) -> None:
        self.cfg = cfg
        self.codec = Codec(cfg.vehicle_id, COMPANION_COMPONENT, cfg.signing_key, clock=clock_utc,
                           first_stamp=cfg.signing_first_stamp, fleet_ids=frozenset({cfg.vehicle_id, *cfg.peer_ids}))
        self.peers = PeerTable(cfg.peer_ids, cfg.peer_timeout_s)
        self.tel = Telemetry()
        self.phase: Phase = Phase.CONNECTING
        self.events: list[tuple[float, str]] = []
        self._pending_tick = False
        self._tick_wait_since: float | None = None
        self._answered_ms = -1  # the telemetry stamp our newest setpoint answered (lockstep: one answer per tick)
        self._echo_seen = False  # this datagram carried ATTITUDE_TARGET: the vehicle holds a setpoint
        self._repeats_unechoed = 0  # repeats of the answered stamp in a row without it (see _on_position)
        self._out: list[tuple[Destination, bytes]] = []  # peer and monitor frames, packed
        self._vehicle_out: list[MAVLinkMessage] = []  # vehicle-bound messages, packed by poll in sending order
        self._next_heartbeat_wall = -math.inf
        self._acq = Acquisition()
        self._command = PendingCommand(cfg.command_retry_s)  # the one COMMAND_LONG in flight, retried
        self._law = cfg.flight_law()
        self.flight: flight.Flight | None = None  # the rendezvous flight, from the mission start on
        self.arrived_ms: int | None = None
        self.rho_m = math.nan  # our distance to the goal: as measured, or filtered ([gains] rho_filter_pole)
        self.rho_filter = RhoFilter()
        self._order = StreamOrder()  # the vehicle's frames placed in its stream by their 8-bit sequence
        self.peer_wait_timeouts = 0
        self._radii_left = self._all_radii()
        self._peers_heard: set[int] = set()  # peers with a fresh distance at the last control tick
        self.session_id = session_id
        self.dialect: dialect.Dialect = dialect.Px4()  # how to speak to the vehicle: from its HEARTBEAT
        self.peer_link = PeerLink(cfg.vehicle_id)  # peer heartbeats (vehicle time), who speaks for which id
        self._claims_logged = [(0, 0), (0, 0)]  # (conflicts, transients) logged, of the vehicle and peer claims
        self._ever_started = False  # the flight started once (duplicate ids no longer refuse the start)
        self.vehicle_claims = SystemClaims(f"vehicle link of companion {cfg.vehicle_id}", cfg.link_timeout_s)
        self._intervals_asked = not cfg.request_intervals
        self.interval_acks: dict[int, int] = {}  # MAV_RESULT -> how many SET_MESSAGE_INTERVAL replies said it
        # the clock issue: the vehicle's boot clock mapped to UTC (peer stamps, aging, the start); companion/clock.py
        self.time = TimeKeeper(cfg.time_base(), cfg.vehicle_id, COMPANION_COMPONENT, cfg.peer_ids)
        self._clock_utc = clock_utc
        self._ready_seen = False  # READY once: in the "ready + S" rule our distances go to the peers from then on

    @property
    def gain(self) -> float:
        """K_r of the last control tick (1 before the start)."""
        return self.flight.gain if self.flight else 1.0

    @property
    def polar(self) -> rv.Polar | None:
        return self.flight.polar if self.flight else None

    @property
    def start_ms(self) -> int | None:
        return self.flight.start_ms if self.flight else None

    # ----------------------------------------------------------------- input
    def on_vehicle_datagram(self, data: bytes, now_wall: float, addr: object = None) -> list[bytes]:
        """Telemetry, heartbeats and ACKs from the vehicle (at `addr`, if the shell knows it: a second system
        using the vehicle's id is a conflict, `vehicle_claims`); returns the frames used (the shell logs them)."""
        vid = self.cfg.vehicle_id
        self._echo_seen = False
        fast = None if self.codec.verifier is not None else telemetry_frames(data, vid)
        if fast is not None:
            return self._on_telemetry(fast, now_wall, addr)
        used = []
        for m in self.codec.parse(data):
            if m.get_srcSystem() != vid:
                continue
            if m.get_srcComponent() != 1:  # our id, not the autopilot: from elsewhere, someone else uses it
                owner = self.vehicle_claims.owner(vid)
                self.vehicle_claims.intruder(vid, addr, now_wall, f"a system at {addr_text(addr)} (component "
                                             f"{m.get_srcComponent()}) uses system id {vid}, this companion's "
                                             f"(the vehicle is at {addr_text(owner)})")
                continue
            if not self.vehicle_claims.observe(vid, addr, now_wall):
                continue
            used.append(bytes(m.get_msgbuf()))
            mid = m.get_msgId()
            t = self.tel
            t.rx_wall = now_wall
            if self.phase == Phase.LINK_LOST:
                self._reacquire("vehicle link back")
            seq = self._order.position(m.get_seq())
            if self.dialect.on_message(m):
                self._law = replace(self._law, model=self.dialect.model(self.cfg.model))  # MOT_THST_HOVER
            if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self._on_local_position(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz, now_wall)
            elif mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
                t.phi_rad, t.theta_rad, t.psi_rad = euler_ned_to_nwu(m.roll, m.pitch, m.yaw)
            elif mid == MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET:
                self._echo_seen = True
            elif mid == MAV.MAVLINK_MSG_ID_HEARTBEAT:
                if not self._order.newer_mode(seq):
                    continue  # reordered on the way: older than what we know of the mode already
                t.armed = bool(m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
                t.main_mode = (m.custom_mode >> 16) & 0xFF
                t.sub_mode = (m.custom_mode >> 24) & 0xFF
                t.failsafe = m.system_status == MAV.MAV_STATE_CRITICAL
                if self.phase in (Phase.CONNECTING, Phase.STREAMING) and not self.dialect.speaks(m.autopilot):
                    self.dialect = self._new_dialect(m.autopilot)
                    self.events.append((t.stamp_ms / 1000.0, f"autopilot {self.dialect.name}"))
                t.in_control = self.dialect.controlling(m.custom_mode)
                t.heartbeat_wall = now_wall
                if self.phase == Phase.CONNECTING:
                    self._to(Phase.STREAMING)
                elif self.phase == Phase.OFFBOARD and t.in_control:
                    self._command.done()  # the ACK was lost but the heartbeat shows the mode
                    self._to(Phase.ARMING)
                    self._command.ask(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
                elif self.phase == Phase.ARMING and t.armed:
                    self._command.done()
                    self._to(Phase.READY)
            elif mid == MAV.MAVLINK_MSG_ID_COMMAND_ACK:
                self._on_ack(m)
            elif mid in (MAV.MAVLINK_MSG_ID_SYSTEM_TIME, MAV.MAVLINK_MSG_ID_TIMESYNC):  # clock issue
                self._on_clock(m, now_wall)
        return used

    def _on_telemetry(self, frames: list[tuple[int, int, bytes, tuple]], now_wall: float, addr: object) -> list[bytes]:
        """The vehicle's per-tick datagram, read from its bytes (codec.telemetry_frames: only telemetry messages from
        the autopilot of our system id, CRCs good): what the loop of `on_vehicle_datagram` does with these messages,
        none of which is a HEARTBEAT, an ACK or a clock message, nor read by a dialect (`dialect.py`: ACKs and
        PARAM_VALUE only), without building them."""
        used = []
        t = self.tel
        vid = self.cfg.vehicle_id
        for mid, seq, frame, fields in frames:
            if not self.vehicle_claims.observe(vid, addr, now_wall):
                continue
            used.append(frame)
            t.rx_wall = now_wall
            if self.phase == Phase.LINK_LOST:
                self._reacquire("vehicle link back")
            self._order.position(seq)
            if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                self._on_local_position(*fields, now_wall)
            elif mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
                t.phi_rad, t.theta_rad, t.psi_rad = euler_ned_to_nwu(fields[1], fields[2], fields[3])
            elif mid == MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET:
                self._echo_seen = True
        return used

    def _on_local_position(self, time_boot_ms: int, x: float, y: float, z: float, vx: float, vy: float, vz: float,
                           now_wall: float) -> None:
        """LOCAL_POSITION_NED: a vehicle that went back in time restarted; else the new position and a tick."""
        t = self.tel
        if t.stamp_ms >= 0 and time_boot_ms + 1000 < t.stamp_ms:
            self._reacquire("vehicle time went back: the vehicle restarted", reset=True)
        t.pos_m = ned_to_nwu(x, y, z)
        t.vel_mps = ned_to_nwu(vx, vy, vz)
        t.stamp_ms = int(time_boot_ms)
        self._on_position(now_wall)

    # ------------------------------------------------------------- time base (companion/clock.py)
    def _local_ns(self, now_wall: float) -> int:
        """Our clock for TIMESYNC [ns]: the injected UTC clock (the shell's wall UTC), else the shell's time."""
        return round((self._clock_utc() if self._clock_utc is not None else now_wall) * 1e9)

    def _on_clock(self, m: MAVLinkMessage, now_wall: float) -> None:
        reply = self.time.on_vehicle_message(m, self._local_ns(now_wall))
        if reply is not None:
            self._vehicle_out.append(reply)
        if m.get_msgId() == MAV.MAVLINK_MSG_ID_SYSTEM_TIME:  # the estimates, to the logs (monitor link)
            self._out += [("monitor", self.codec.pack(f)) for f in self.time.log_frames(int(m.time_boot_ms))]

    @property
    def utc_ms(self) -> int | None:
        """UTC [ms] of our newest telemetry stamp (our clock for peers and the start), None while unknown."""
        return self.time.utc_ms(self.tel.stamp_ms)

    def on_peer_datagram(self, data: bytes, addr: object = None, now_wall: float = 0.0) -> int:
        """Distances (stamped in UTC, 32-bit on the wire; and heartbeats, counted and otherwise ignored) from peers
        at `addr` (if the shell knows it: duplicate ids are conflicts, `peer_link.claims`); returns how many were
        accepted as newest values."""
        n = 0
        now = self.utc_ms
        fast = None if self.codec.verifier is not None else decode_distances(data)  # signed: verify first
        if fast is not None:  # what peer_link.admit does for a distance: the sender's id claim, then the table
            for sid, stamp, rho in fast:
                if self.peer_link.claims.observe(sid, addr, now_wall, what="a peer"):
                    n += self._admit_distance(sid, stamp, rho, now)
            return n
        for m in self.codec.parse(data):
            if not self.peer_link.admit(m, addr, now_wall):
                continue
            d = decode_distance(m)
            if d is None:
                self.peers.dropped["not_a_distance"] += 1
                continue
            n += self._admit_distance(*d, now)
        return n

    def _admit_distance(self, sid: int, stamp: int, rho: float, now: int | None) -> int:
        """One peer distance (its 32-bit UTC stamp unwrapped against our UTC `now`) into the table; 1 if newest."""
        if self.time.ready is not None:
            self.time.ready.note_peer(sid, stamp)
        return self.peers.update(sid, stamp if now is None else unwrap_ms(stamp, now), rho,
                                 now_ms=-1 if now is None else now)

    def _on_position(self, now_wall: float) -> None:
        t = self.tel
        gx, gy = self.cfg.goal_xy_m
        self.rho_m = math.hypot(t.pos_m[0] - gx, t.pos_m[1] - gy)
        if self.cfg.rho_filter_pole_radps > 0.0:  # what K_r uses and the peers get: the filtered distance
            self.rho_filter = filter_rho(self.rho_filter, self.rho_m, t.stamp_ms, self.cfg.rho_filter_pole_radps)
            self.rho_m = self.rho_filter.rho_m
        utc = self.utc_ms
        frame = None
        if utc is not None:  # stamped in UTC (companion/clock.py); nothing to say before we know it
            frame = encode_distance(self.codec, wire_ms(utc), self.rho_m)
            self._ready_seen = self._ready_seen or self.phase == Phase.READY
            if self.time.ready is None or self._ready_seen:
                self._out.append(("peers", frame))
                if self.time.ready is not None:
                    self.time.ready.note_own(utc)
        if self.peer_link.heartbeat_due(t.stamp_ms, now_wall):  # after the distance: a datagram's first frame
            self._out.append(("peers", self._peer_heartbeat()))  # stays its stamp (mission.impair's hub clock)
        if frame is not None:
            self._out.append(("monitor", frame))
        if self.cfg.lockstep and t.stamp_ms == self._answered_ms:
            # a repeat of a tick already answered (the world frozen at t = 0 repeats its telemetry by the wall
            # clock): a second answer could reach the simulator after it stepped and pass for the next tick's.
            # Answered again only when the vehicle shows, repeat after repeat, that it holds no setpoint at all
            # (no ATTITUDE_TARGET, which comes before LOCAL_POSITION_NED in its sample): ours was lost (a lossy
            # vehicle link), and without one the world never starts. Three in a row, because the simulator sends
            # a repeat before it reads what came in meanwhile: only the third is sure to postdate a read.
            self._repeats_unechoed = 0 if self._echo_seen else self._repeats_unechoed + 1
            if self._repeats_unechoed < REPEATS_BEFORE_REANSWER:
                return
        self._repeats_unechoed = 0
        if not self._pending_tick:  # the bounded peer wait runs from the first tick still unserved
            self._tick_wait_since = now_wall
        self._pending_tick = True

    def _on_ack(self, m: MAVLinkMessage) -> None:
        if m.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:  # asked once per acquisition, never retried
            self.interval_acks[m.result] = self.interval_acks.get(m.result, 0) + 1
            return
        if m.target_system not in (0, self.cfg.vehicle_id) or m.command != self._command.command:
            return
        if m.result == MAV.MAV_RESULT_ACCEPTED:
            self._command.done()
            self._order.newer_mode(self._order.position(m.get_seq()))
            # the vehicle's next heartbeat will say so; heartbeats sent before the ACK arrived before it
            if m.command == MAV.MAV_CMD_DO_SET_MODE:
                self.tel.main_mode, self.tel.sub_mode = PX4_MAIN_OFFBOARD, 0
                self.tel.in_control = True
            elif m.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM:
                self.tel.armed = True
            if self.phase == Phase.OFFBOARD:
                self._to(Phase.ARMING)
                self._command.ask(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            elif self.phase == Phase.ARMING:
                self._to(Phase.READY)
        # any other result: poll re-sends the command at its retry time

    # ------------------------------------------------------------ commands
    def _send_command(self, now_wall: float) -> None:
        due = self._command.due(now_wall)
        if due is not None:
            command, p7 = due
            self._vehicle_out.append(self.codec.mav.command_long_encode(self.cfg.vehicle_id, 1, command, 0, *p7))

    def _new_dialect(self, autopilot: int) -> dialect.Dialect:
        return dialect.for_autopilot(autopilot, self.cfg.control_rate_hz, self.cfg.command_retry_s)

    def _reacquire(self, why: str, reset: bool = False) -> None:
        """Start the acquisition again (stream, OFFBOARD, arm); the flight resumes from where the UAV is."""
        self.events.append((self.tel.stamp_ms / 1000.0, why))
        self._acq = Acquisition()
        self._command.done()
        self.flight = None  # the flight resumes from where the UAV is when it is back in OFFBOARD
        self._order = StreamOrder()  # after a silence the 8-bit sequence may have wrapped any number of times
        self._intervals_asked = not self.cfg.request_intervals  # the vehicle may have restarted: ask again
        self._answered_ms = -1
        if reset:  # a restarted vehicle: its clock, and so the mission, start over
            self.arrived_ms = None
            self.time.reset()
            self.rho_filter = RhoFilter()
            self._radii_left = self._all_radii()
            self.tel.stamp_ms = -1
            self.tel.main_mode = 0
            self.tel.in_control = False
            self.dialect = self._new_dialect(self.dialect.autopilot)  # its parameters are set again
            self.tel.armed = False
        self._to(Phase.STREAMING)

    def _to(self, phase: Phase) -> None:
        if phase != self.phase:
            self.phase = phase
            self.events.append((self.tel.stamp_ms / 1000.0, phase))
            text = f"v{self.cfg.vehicle_id} {phase}".encode()[:50]
            self._out.append(("monitor", self.codec.pack(self.codec.mav.statustext_encode(6, text))))

    # ---------------------------------------------------------------- poll
    def poll(self, now_wall: float) -> list[tuple[Destination, bytes]]:
        """Run what is due and return the frames to send."""
        if (self.phase not in (Phase.CONNECTING, Phase.LINK_LOST, Phase.DONE)
                and now_wall - self.tel.rx_wall > self.cfg.link_timeout_s):
            self._to(Phase.LINK_LOST)  # no telemetry, no setpoints: the vehicle's own failsafe takes over
            self._pending_tick = False
            self._command.done()
        if self.phase != Phase.CONNECTING:  # the time base's requests (companion/clock.py)
            for req in (self.time.system_time_request(now_wall), self.time.request(now_wall, self._local_ns(now_wall))):
                if req is not None:
                    self._vehicle_out.append(req)
        if now_wall >= self._next_heartbeat_wall:
            self._next_heartbeat_wall = now_wall + 1.0
            self._vehicle_out.append(self._heartbeat_msg())
        if self.peer_link.heartbeat_due_wall(now_wall):  # no vehicle time runs: the wall clock keeps it alive
            self._out.append(("peers", self._peer_heartbeat()))
        self._log_conflicts()
        ticked = self._pending_tick and self._tick_ready(now_wall)
        if ticked:
            self._pending_tick = False
            self._control_tick()
        if ticked or not self.cfg.lockstep:
            # lockstep: a command goes out only just before a tick's setpoint, so it lands on that tick whether
            # or not the simulator has stepped since the ACK or HEARTBEAT that prompted it (else a one-tick wobble)
            self._send_command(now_wall)
        if self.phase == Phase.STREAMING:  # the autopilot's own set-up before the mode switch (ArduCopter)
            self._vehicle_out += self.dialect.poll(now_wall, self.codec.mav, self.cfg.vehicle_id)
        # commands before the setpoint: in lockstep the setpoint releases the tick, so the command must land
        # first; packed only now, in sending order, so signed time stamps never go backwards on the link
        msgs = sorted(self._vehicle_out, key=lambda m: m.get_msgId() != MAV.MAVLINK_MSG_ID_COMMAND_LONG)
        self._vehicle_out = []
        out = self._out + [("vehicle", self.codec.pack(m)) for m in msgs]
        self._out = []
        return out

    def _log_conflicts(self) -> None:
        """One event per new duplicate-id conflict (after the start they are logged and counted, not fatal) and
        per transient sender of a held id (a forged burst: logged and counted, nothing else)."""
        for i, claims in enumerate((self.vehicle_claims, self.peer_link.claims)):
            conflicts, transients = self._claims_logged[i]
            for line in claims.conflicts[conflicts:]:
                self.events.append((self.tel.stamp_ms / 1000.0, f"duplicate system id: {line}"))
            for line in claims.transients[transients:]:
                self.events.append((self.tel.stamp_ms / 1000.0, f"transient sender: {line}"))
            self._claims_logged[i] = (len(claims.conflicts), len(claims.transients))

    def _heartbeat_msg(self) -> MAVLinkMessage:
        """Our HEARTBEAT: an onboard controller, no autopilot; custom_mode = the session nonce."""
        return self.codec.mav.heartbeat_encode(MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0,
                                               self.session_id, MAV.MAV_STATE_ACTIVE, 3)

    def _peer_heartbeat(self) -> bytes:
        """The HEARTBEAT every peer (and a ground station watching the peer link) sees, signed with a key."""
        return self.codec.pack(self._heartbeat_msg())

    @property
    def refusal(self) -> str | None:
        """The first duplicate-id conflict on either link, while the flight has not started yet (the shell then
        refuses to start: exit 2); None once flying (conflicts are then logged and counted, the owner kept)."""
        if self._ever_started:
            return None
        lines = self.vehicle_claims.conflicts + self.peer_link.claims.conflicts
        return lines[0] if lines else None

    def next_wake(self, now_wall: float) -> float:
        """Wall time of the next thing `poll` wants to do (for the shell's select timeout)."""
        t = min(self._next_heartbeat_wall, self._command.next_wall,
                self.peer_link.next_wall_heartbeat(now_wall))
        if self.phase == Phase.STREAMING:
            t = min(t, self.dialect.next_wake())
        if self.phase != Phase.CONNECTING:
            t = min(t, self.time.next_request_s())
        if self._pending_tick and self._tick_wait_since is not None:
            t = min(t, self._tick_wait_since + self.cfg.peer_wait_s)
        return t

    def _tick_ready(self, now_wall: float) -> bool:
        starting = self.phase == Phase.READY and self.time.due(self.tel.stamp_ms)
        if not (self.cfg.lockstep and self.cfg.protocol and (starting or self.phase.flying)):
            return True
        slack = int(round(3000.0 / self.cfg.control_rate_hz))
        tick = self.utc_ms  # known: the start is due, or the flight runs
        if tick is None or self.peers.synced(tick, slack):
            return True
        if self._tick_wait_since is not None and now_wall - self._tick_wait_since >= self.cfg.peer_wait_s:
            late = self.peers.behind(tick, slack)
            self.peers.give_up(tick, slack)
            self.peer_wait_timeouts += 1
            # DEBUG severity: not a phase change; mission.metrics counts these (a run whose wait fired is not
            # the deterministic lockstep run)
            text = f"v{self.cfg.vehicle_id} {PEER_WAIT_TIMEOUT_TEXT} {','.join(map(str, late))}".encode()[:50]
            self._out.append(("monitor", self.codec.pack(self.codec.mav.statustext_encode(
                MAV.MAV_SEVERITY_DEBUG, text))))
            return True
        return False

    # ------------------------------------------------------------- control
    def _control_tick(self) -> None:
        t = self.tel
        if self.phase == Phase.CONNECTING:
            return
        now_ms = t.stamp_ms
        self._note_peers(now_ms)
        in_offboard = t.in_control
        if self.phase == Phase.STREAMING and self.dialect.ready_for_mode(self._acq.setpoints_sent,
                                                                         self.cfg.setpoints_before_offboard):
            self._to(Phase.OFFBOARD)
            self._command.ask(MAV.MAV_CMD_DO_SET_MODE, self.dialect.mode_params(t.armed))
        if self.phase == Phase.READY and self.time.due(now_ms):
            self._start(now_ms)
        left_offboard = not in_offboard and t.heartbeat_wall > -math.inf
        if (self.phase.flying or self.phase == Phase.INTERRUPTED) and left_offboard:
            if t.failsafe:
                self._reacquire("vehicle failsafe: taking it back")  # our stream was lost; resume the flight
            elif self.phase != Phase.INTERRUPTED:
                self._to(Phase.INTERRUPTED)  # someone else changed the mode: do not fight them
        if self.phase == Phase.LANDING and not t.armed:
            self._to(Phase.DONE)
        if self.phase.flying:
            att = self._fly(now_ms)
        else:
            if self._acq.hold_m is None:
                self._acq.hold_m = t.pos_m  # hold where the UAV is until the flight (re)starts
            self._acq.observer, att = flight.hold(self._law, t.vehicle_state(), self._acq.hold_m,
                                                  self._acq.observer, now_ms, t.actuated)
        self._send_setpoint(now_ms, att)

    def _ask_intervals(self) -> None:
        """SET_MESSAGE_INTERVAL for every message we want at a rate of our own (queued before the setpoint)."""
        self._intervals_asked = True
        for mid, us in self.cfg.message_intervals_us().items():
            self._vehicle_out.append(self.codec.mav.command_long_encode(
                self.cfg.vehicle_id, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(mid), float(us), 0, 0, 0, 0, 0))

    def _all_radii(self) -> list[float]:
        """The radii still to be reported, largest first."""
        return sorted(set(self.cfg.report_radii_m) | {self.cfg.arrival_radius_m}, reverse=True)

    def _note_peers(self, now_ms: int) -> None:
        """Events when a peer's distance goes stale (lost: it leaves the gain) or becomes fresh again."""
        utc = self.utc_ms
        if utc is None:
            return
        heard = set(self.peers.fresh(utc))
        timeout_s = self.peers.timeout_ms / 1000.0
        for i in sorted(self._peers_heard - heard):
            self.events.append((now_ms / 1000.0, f"peer {i} lost (no distance for {timeout_s:g} s)"))
            self._peer_event(PEER_LOST_NAME, i, utc)
        for i in sorted(heard - self._peers_heard):
            self.events.append((now_ms / 1000.0, f"peer {i} heard" if self.start_ms is None else f"peer {i} back"))
            if self.start_ms is not None:
                self._peer_event(PEER_BACK_NAME, i, utc)
        self._peers_heard = heard

    def _peer_event(self, name: bytes, peer_id: int, utc_ms: int) -> None:
        """A peer lost/back to the monitor link (NAMED_VALUE_FLOAT, value = the peer's id, stamped in UTC as every
        frame the peers and the launcher read): the progress line and the metrics (mission/analysis/metrics.py) read
        it."""
        msg = self.codec.mav.named_value_float_encode(wire_ms(utc_ms), name, float(peer_id))
        self._out.append(("monitor", self.codec.pack(msg)))

    def _start(self, now_ms: int) -> None:
        pos = self.tel.pos_m
        self.flight = flight.start((pos[0], pos[1]), self.cfg.goal_xy_m, self.cfg.heading_rad, now_ms,
                                   self._acq.observer)
        self._ever_started = True
        if not self._intervals_asked:
            self._ask_intervals()
        self._to(Phase.FLYING)

    def _fly(self, now_ms: int) -> AttitudeThrust:
        """The flight tick, then what it means for the phase: radii reached, arrival, landing; K_r to the
        monitor link."""
        cfg = self.cfg
        assert self.flight is not None
        filtered = cfg.rho_filter_pole_radps > 0.0
        utc = self.utc_ms  # peers are held, and aged, in UTC
        fresh = {} if utc is None else self.peers.fresh_with_age(utc)
        self.flight, att = flight.tick(self.flight, self._law, self.tel.vehicle_state(), self.rho_m,
                                       fresh, now_ms, peer_previous={} if utc is None else self.peers.previous(utc),
                                       rho_log_rate=self.rho_filter.log_rate if filtered else None,
                                       actuated=self.tel.actuated)
        while self._radii_left and within(self.rho_m, self._radii_left[0]):
            r = self._radii_left.pop(0)
            self.events.append((now_ms / 1000.0, f"within {r:g} m of the goal, "
                                f"{(now_ms - self.flight.start_ms) / 1000.0:.2f} s after the start"))
        if self.phase == Phase.FLYING and within(self.rho_m, cfg.arrival_radius_m):
            self.arrived_ms = now_ms
            self._to(Phase.ARRIVED)
        if (self.phase == Phase.ARRIVED and cfg.land_after_s is not None and self.arrived_ms is not None
                and now_ms - self.arrived_ms >= cfg.land_after_s * 1000):
            self._to(Phase.LANDING)
            self._command.ask(MAV.MAV_CMD_NAV_LAND, ())
        kr = self.codec.mav.named_value_float_encode(wire_ms(self.utc_ms or now_ms), b"kr", self.flight.gain)
        self._out.append(("monitor", self.codec.pack(kr)))
        return att

    def _send_setpoint(self, now_ms: int, att: AttitudeThrust) -> None:
        """SET_ATTITUDE_TARGET stamped with the tick (NED->FRD quaternion + normalized thrust); never NaN/inf."""
        q = quat_from_euler(*euler_nwu_to_ned(att.phi_rad, att.theta_rad, att.psi_rad))
        if not (all(math.isfinite(v) for v in q) and math.isfinite(att.thrust_norm)):
            self.events.append((now_ms / 1000.0, "non-finite setpoint suppressed"))
            return
        msg = self.codec.mav.set_attitude_target_encode(
            now_ms & 0xFFFFFFFF, self.cfg.vehicle_id, 1, SETPOINT_TYPE_MASK, q, 0.0, 0.0, 0.0, att.thrust_norm
        )
        self._vehicle_out.append(msg)
        self._answered_ms = now_ms
        if now_ms != self._acq.last_setpoint_ms:  # one per tick: not the wall-paced repeats of a frozen t = 0
            self._acq.setpoints_sent += 1
            self._acq.last_setpoint_ms = now_ms
