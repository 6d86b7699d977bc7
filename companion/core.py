"""The companion's sans-IO core: one UAV's flight software toward its vehicle and its peers, around the rendezvous
control tick. `Companion` is a router between its links and its small pure parts.

Three doors, as every core here: datagrams in with the wall time (`on_vehicle_datagram`, `on_peer_datagram`),
`poll(now_wall)` returns what to send as `(destination, frame)` with destination "vehicle", "peers" or
"monitor", and `next_wake(now_wall)` says when to call again. Behaviour runs on the vehicle's clock (telemetry
time stamps), mapped to UTC for what peers share (their stamps, aging, the mission start); only link-level
retries (command re-sends, our heartbeat, the bounded lockstep peer wait) use the wall clock.

The parts, each pure (time comes in as arguments), each in its own module:
  vehicle.py    `tel`: the vehicle as we see it (VehicleView, paper frame); one reader per message, which both
                decode paths (the per-tick datagram from its bytes, pymavlink for the rest) call
  acquire.py    `acq`: stream, mode (OFFBOARD / GUIDED_NOGPS), arm, hold; the stream's order; the one command
  dialect.py    `dialect`: PX4's or ArduCopter's terms, from the HEARTBEAT
  clock.py      `time`: the vehicle's boot clock against UTC (SYSTEM_TIME, TIMESYNC), the start rules
  peers.py      `peers`, `peer_link`: the distance table, admission, the peer link's heartbeat and id claims
  gate.py       `gate`: lockstep's tick gate (one answer per tick, the bounded wait for the peers)
  progress.py   `progress`: our distance to the goal, the radii crossed, the arrival, peers lost and back
  control/flight.py  `flight`: the rendezvous flight's control tick, a pure function
  control/hover.py  `hover`: the hover thrust it flies: the vehicle's parameter, learned in flight (the thrust
                model of `_law`)
  outbox.py     `out`: every frame we send, encoded in one place (the setpoint among them), in sending order
  conflicts.py  `conflicts`: duplicate system ids on the links, logged, and refusing the start
The phases are in `phase.py`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from companion.clock import SIM_EPOCH_UTC_MS, TimeBase, TimeKeeper, wire_ms
from companion.conflicts import ConflictLog
from companion.control import flight
from companion.control import rendezvous as rv
from companion.control.translation import AttitudeThrust, TranslationGains, VehicleModel, on_ground
from companion.estimates import Estimates
from companion.gate import TickGate
from companion.link.claims import SystemClaims
from companion.link.codec import MAV, Codec, MAVLinkMessage, telemetry_frames
from companion.link.signing import UtcClock
from companion.outbox import Destination, Outbox
from companion.peers import PeerLink, PeerTable, admit_datagram, encode_distance
from companion.phase import Phase
from companion.progress import Progress
from companion.vehicle import dialect
from companion.vehicle.acquire import Acquirer
from companion.vehicle.view import READ_TELEMETRY, VehicleView, from_autopilot, wire_fields

COMPANION_COMPONENT = MAV.MAV_COMP_ID_ONBOARD_COMPUTER

# SET_MESSAGE_INTERVAL, asked when the flight starts (in lockstep a fixed tick: the requests ride in the datagram
# of that tick's setpoint): what the control tick reads at its rate (ATTITUDE_TARGET too: the run's metrics read
# the flown setpoint from the vehicle's log), the rest at ground-station rates
CONTROL_RATE_MESSAGES = (MAV.MAVLINK_MSG_ID_ATTITUDE, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                         MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET)
GROUND_STATION_HZ = {MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0, MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0}
HOVER_NAME = b"hover"  # the hover thrust on the monitor link (NAMED_VALUE_FLOAT; mission/analysis/metrics.py reads it)
HOVER_LEARNING = (Phase.READY, Phase.FLYING, Phase.ARRIVED)  # phases whose intervals the estimator may fuse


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
    telemetry_latency_s: float = 0.0  # the state estimate's age, predicted over (control/predict.py); 0: off
    attitude_k: tuple[float, float] = (150.0, 25.0)  # the vehicle's attitude loop as the predictor models it:
    # phi'' = K1 (phi_d - phi) - K2 phi' [1/s^2, 1/s] ([gains] predictor_attitude_k; the ideal loop's (10, 15) poles)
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
    hover_estimator: str = "auto"  # "auto" | "on" | "off": when the learned hover thrust is flown (control/hover.py)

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


class Readout:
    """What the shells, the batch engine and the metrics read of a companion, read only: K_r, the reference, the
    start, the distance, the arrival, the lockstep waits, the UTC clock, the start refusal (`Companion`'s state)."""

    flight: flight.Flight | None
    progress: Progress
    gate: TickGate
    time: TimeKeeper
    tel: VehicleView
    conflicts: ConflictLog
    _ever_started: bool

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

    @property
    def rho_m(self) -> float:
        """Our distance to the goal: as measured, or filtered ([gains] rho_filter_pole)."""
        return self.progress.rho_m

    @property
    def arrived_ms(self) -> int | None:
        return self.progress.arrived_ms

    @property
    def peer_wait_timeouts(self) -> int:
        """How often the bounded lockstep wait for the peers expired."""
        return self.gate.timeouts

    @property
    def utc_ms(self) -> int | None:
        """UTC [ms] of our newest telemetry stamp (our clock for peers and the start), None while unknown."""
        return self.time.utc_ms(self.tel.stamp_ms)

    @property
    def refusal(self) -> str | None:
        """The first duplicate-id conflict on either link, while the flight has not started yet (the shell then
        refuses to start: exit 2); None once flying (conflicts are then logged and counted, the owner kept)."""
        return None if self._ever_started else self.conflicts.first_conflict()


class Companion(Readout):
    """One UAV's flight software, I/O-free: the router between its links and its parts (module docstring).

    Injected by the shell: `clock_utc` (UTC seconds: the signing clock, our TIMESYNC clock), `session_id` (a
    random number per process, sent as our HEARTBEAT's custom_mode, free for an onboard controller: a log reader
    tells a restarted companion from a sequence wrap-around by it). The shell restores and persists the signing
    clock (`codec.signer.last_stamp`)."""

    def __init__(self, cfg: CompanionConfig, *, clock_utc: UtcClock | None = None, session_id: int = 0) -> None:
        self.cfg = cfg
        self.codec = Codec(cfg.vehicle_id, COMPANION_COMPONENT, cfg.signing_key, clock=clock_utc,
                           first_stamp=cfg.signing_first_stamp, fleet_ids=frozenset({cfg.vehicle_id, *cfg.peer_ids}))
        self.peers = PeerTable(cfg.peer_ids, cfg.peer_timeout_s)
        self.tel = VehicleView()
        self.phase: Phase = Phase.CONNECTING
        self.events: list[tuple[float, str]] = []
        self.gate = TickGate(cfg.lockstep, cfg.peer_wait_s, cfg.control_rate_hz)  # lockstep: when a tick runs
        self.out = Outbox(self.codec, cfg.vehicle_id, session_id)  # every frame we send, encoded there
        self.acq = Acquirer(cfg.command_retry_s, cfg.request_intervals)  # stream, mode, arm, hold; the command
        self.interval_acks = self.acq.interval_acks  # MAV_RESULT -> how many SET_MESSAGE_INTERVAL replies said it
        self._law = cfg.flight_law()
        self.flight: flight.Flight | None = None  # the rendezvous flight, from the mission start on
        self.progress = Progress(cfg.goal_xy_m, cfg.rho_filter_pole_radps, cfg.report_radii_m, cfg.arrival_radius_m)
        self.session_id = session_id
        self.dialect: dialect.Dialect = dialect.Px4(cfg.command_retry_s)  # how to speak to it: from its HEARTBEAT
        # the state predicted over the telemetry's latency, the hover thrust learned (estimates.py)
        self.est = Estimates(cfg.telemetry_latency_s, 1.0 / cfg.control_rate_hz, cfg.attitude_k, cfg.hover_estimator,
                             cfg.model)
        self.peer_link = PeerLink(cfg.vehicle_id)  # peer heartbeats (vehicle time), who speaks for which id
        self.vehicle_claims = SystemClaims(f"vehicle link of companion {cfg.vehicle_id}", cfg.link_timeout_s)
        self.conflicts = ConflictLog(self.vehicle_claims, self.peer_link.claims)
        self._ever_started = False  # the flight started once (duplicate ids no longer refuse the start)
        # time base: the vehicle's boot clock mapped to UTC (peer stamps, aging, the start); companion/clock.py
        self.time = TimeKeeper(cfg.time_base(), cfg.vehicle_id, COMPANION_COMPONENT, cfg.peer_ids, clock_utc)
        self._next_heartbeat_wall = -math.inf

    # ----------------------------------------------------------------- input
    def on_vehicle_datagram(self, data: bytes, now_wall: float, addr: object = None) -> list[bytes]:
        """Telemetry, heartbeats and ACKs from the vehicle (at `addr`, if the shell knows it: a second system
        using the vehicle's id is a conflict, `vehicle_claims`); returns the frames used (the shell logs them).
        The per-tick telemetry datagram is read from its bytes (codec.telemetry_frames: telemetry messages from our
        autopilot only, CRCs good; none is a HEARTBEAT, an ACK or a clock message, nor read by a dialect), anything
        else (or a signed link) through pymavlink; both give each message's fields to the same reader."""
        vid = self.cfg.vehicle_id
        self.gate.datagram()
        used = []
        fast = None if self.codec.verifier is not None else telemetry_frames(data, vid)
        if fast is not None:
            for mid, seq, frame, fields in fast:
                if self._from_vehicle(seq, addr, now_wall) is not None:
                    used.append(frame)
                    self._on_telemetry(mid, fields, now_wall)
            return used
        for m in self.codec.parse(data):
            if not from_autopilot(m, vid, self.vehicle_claims, addr, now_wall):
                continue
            pos = self._from_vehicle(m.get_seq(), addr, now_wall)
            if pos is None:
                continue
            used.append(bytes(m.get_msgbuf()))
            mid = m.get_msgId()
            if self.dialect.on_message(m):  # MPC_THR_HOVER, MOT_THST_HOVER: the prior of the hover thrust
                self.est.new_prior(self.dialect.model(self.cfg.model))
                self._set_model()
            if mid in READ_TELEMETRY:
                self._on_telemetry(mid, wire_fields(m), now_wall)
            elif mid == MAV.MAVLINK_MSG_ID_HEARTBEAT:
                self._on_heartbeat(m, pos, now_wall)
            elif mid == MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:  # on the ground or not: the hover estimator's gate
                self.tel.read_extended_sys_state(m)
            elif mid == MAV.MAVLINK_MSG_ID_COMMAND_ACK:
                self._to(self.acq.on_ack(m, self.phase, self.tel, vid))
            elif mid in (MAV.MAVLINK_MSG_ID_SYSTEM_TIME, MAV.MAVLINK_MSG_ID_TIMESYNC):  # the time base (clock.py)
                replies, logs = self.time.on_clock_message(m, now_wall)
                self.out.vehicle(*replies)
                self.out.send("monitor", *logs)  # its estimates, to the logs
        return used

    def _from_vehicle(self, seq: int, addr: object, now_wall: float) -> int | None:
        """A frame of our vehicle (sequence number `seq`) from `addr`: its stream position, None if the address
        does not hold the vehicle's id; the link is alive (back from LINK_LOST: acquired again)."""
        if not self.vehicle_claims.observe(self.cfg.vehicle_id, addr, now_wall):
            return None
        self.tel.rx_wall = now_wall
        if self.phase == Phase.LINK_LOST:
            self._reacquire("vehicle link back")
        return self.acq.order.position(seq)

    def _on_telemetry(self, mid: int, fields: tuple, now_wall: float) -> None:
        """One telemetry message (fields in wire order, from either decode path): the view, and a tick."""
        t = self.tel
        if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if t.restarted(fields):
                self._reacquire("vehicle time went back: the vehicle restarted", reset=True)
            t.read_local_position(fields)
            self._on_position(now_wall)
        elif mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
            t.read_attitude(fields)
        elif mid == MAV.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            self.gate.echo()

    def _on_heartbeat(self, m: MAVLinkMessage, pos: int, now_wall: float) -> None:
        """The vehicle's HEARTBEAT (at stream position `pos`): its mode and arming, the dialect, acquisition."""
        t = self.tel
        if not self.acq.order.newer_mode(pos):
            return  # reordered on the way: older than what we know of the mode already
        t.read_heartbeat(m)
        if self.phase in (Phase.CONNECTING, Phase.STREAMING) and not self.dialect.speaks(m.autopilot):
            self.dialect = dialect.for_autopilot(m.autopilot, self.cfg.control_rate_hz, self.cfg.command_retry_s)
            self.events.append((t.stamp_ms / 1000.0, f"autopilot {self.dialect.name}"))
        t.in_control = self.dialect.controlling(m.custom_mode)
        t.heartbeat_wall = now_wall
        self._to(self.acq.on_heartbeat(self.phase, t))

    def _vehicle_state(self) -> flight.VehicleState:
        return self.est.vehicle_state(self.tel)

    def _on_position(self, now_wall: float) -> None:
        """A position sample: our distance to the peers (and the monitor link), then a tick for the gate."""
        t = self.tel
        self.est.on_sample(t, self._law.model, self.flight.observer if self.flight is not None else self.acq.observer)
        rho_m = self.progress.measure(self._vehicle_state().pos_m, t.stamp_ms)
        utc = self.utc_ms
        frame = None
        if utc is not None:  # stamped in UTC (companion/clock.py); nothing to say before we know it
            frame = encode_distance(self.codec, wire_ms(utc), rho_m)
            ready = self.time.ready  # the start rule "ready + S": our distances go out from our READY on
            if ready is None or ready.publish(utc, self.phase == Phase.READY):
                self.out.frame("peers", frame)
        if self.peer_link.heartbeat_due(t.stamp_ms, now_wall):  # after the distance: a datagram's first frame
            self.out.peer_heartbeat()  # stays its stamp (mission.impair's hub clock)
        if frame is not None:
            self.out.frame("monitor", frame)
        self.gate.sample(t.stamp_ms, now_wall)  # a tick, unless it repeats one answered (gate.py)

    def on_peer_datagram(self, data: bytes, addr: object = None, now_wall: float = 0.0) -> int:
        """Distances (stamped in UTC, 32-bit on the wire; and heartbeats, counted and otherwise ignored) from peers
        at `addr` (if the shell knows it: duplicate ids are conflicts, `peer_link.claims`); returns how many were
        accepted as newest values."""
        return admit_datagram(data, self.codec, self.peer_link, self.peers, self.utc_ms, self.time.ready, addr,
                              now_wall)

    # ----------------------------------------------------------- phases
    def _reacquire(self, why: str, reset: bool = False) -> None:
        """Start the acquisition again (stream, OFFBOARD, arm); the flight resumes from where the UAV is."""
        self.events.append((self.tel.stamp_ms / 1000.0, why))
        self.acq.restart()
        self.flight = None  # the flight resumes from where the UAV is when it is back in OFFBOARD
        self.gate.reset()
        if reset:  # a restarted vehicle: its clock, and so the mission, start over
            self.progress.restart()
            self.time.reset()
            self.tel.forget()
            self.dialect = dialect.for_autopilot(self.dialect.autopilot, self.cfg.control_rate_hz,
                                                 self.cfg.command_retry_s)  # its parameters are set again
            self.est.restart(self.cfg.model)
            self._set_model()
        self._to(Phase.STREAMING)

    def _to(self, phase: Phase | None) -> None:
        """Enter `phase` (None: stay): an event, and a STATUSTEXT to the monitor link."""
        if phase is not None and phase != self.phase:
            self.phase = phase
            self.events.append((self.tel.stamp_ms / 1000.0, phase))
            self.out.phase(phase)

    # ---------------------------------------------------------------- poll
    def poll(self, now_wall: float) -> list[tuple[Destination, bytes]]:
        """Run what is due and return the frames to send."""
        if (self.phase not in (Phase.CONNECTING, Phase.LINK_LOST, Phase.DONE)
                and now_wall - self.tel.rx_wall > self.cfg.link_timeout_s):
            self._to(Phase.LINK_LOST)  # no telemetry, no setpoints: the vehicle's own failsafe takes over
            self.gate.cancel()
            self.acq.command.done()
        if self.phase != Phase.CONNECTING:  # the time base's requests (companion/clock.py)
            self.out.vehicle(*self.time.requests(now_wall))
        if now_wall >= self._next_heartbeat_wall:
            self._next_heartbeat_wall = now_wall + 1.0
            self.out.vehicle(self.out.heartbeat())
        if self.peer_link.heartbeat_due_wall(now_wall):  # no vehicle time runs: the wall clock keeps it alive
            self.out.peer_heartbeat()
        self.events.extend((self.tel.stamp_ms / 1000.0, line) for line in self.conflicts.new_lines())
        late = self.gate.release(now_wall, self._gated_tick(), self.peers) if self.gate.pending else None
        if late:  # the peer wait expired (gate.py): announced and counted
            self.out.peer_wait_timeout(late)
        if late is not None:
            self._control_tick()
        if late is not None or not self.cfg.lockstep:
            # lockstep: a command goes out only just before a tick's setpoint, so it lands on that tick whether
            # or not the simulator has stepped since the ACK or HEARTBEAT that prompted it (else a one-tick wobble)
            if (due := self.acq.command.due(now_wall)) is not None:
                self.out.command(*due)
        # the autopilot's own set-up before the mode switch (ArduCopter's; PX4's MPC_THR_HOVER read, which in
        # lockstep goes out only with a tick's setpoint, as a command does)
        if self.phase == Phase.STREAMING and (late is not None or not self.cfg.lockstep
                                              or not getattr(self.dialect, "tick_aligned", False)):
            self.out.vehicle(*self.dialect.poll(now_wall, self.codec.mav, self.cfg.vehicle_id))
        return self.out.take()  # commands before the setpoint (outbox.py)

    def next_wake(self, now_wall: float) -> float:
        """Wall time of the next thing `poll` wants to do (for the shell's select timeout)."""
        t = min(self._next_heartbeat_wall, self.acq.command.next_wall, self.peer_link.next_wall_heartbeat(now_wall))
        if self.phase == Phase.STREAMING:
            t = min(t, self.dialect.next_wake())
        if self.phase != Phase.CONNECTING:
            t = min(t, self.time.next_request_s())
        return min(t, self.gate.next_wall())

    def _gated_tick(self) -> int | None:
        """UTC of the pending tick when it uses the peers' distances (the flight runs, or starts), else None."""
        starting = self.phase == Phase.READY and self.time.due(self.tel.stamp_ms)
        return self.utc_ms if self.cfg.protocol and (starting or self.phase.flying) else None

    # ------------------------------------------------------------- control
    def _control_tick(self) -> None:
        """One control tick at the vehicle's newest sample: the phase moves on, then a setpoint goes out (the
        flight's, or the hold's)."""
        t = self.tel
        if self.phase == Phase.CONNECTING:
            return
        now_ms = t.stamp_ms
        self._note_peers(now_ms)
        in_offboard = t.in_control
        self._to(self.acq.on_tick(self.phase, self.dialect, self.cfg.setpoints_before_offboard, t.armed))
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
        self._learn_hover(now_ms)
        state = self._vehicle_state()  # read once: the controllers and the wire see the same state
        att = self._fly(now_ms, state) if self.phase.flying else self.acq.hold(self._law, state, t.actuated, now_ms)
        att = on_ground(att) if t.on_ground else att  # PX4's MPC_TILTMAX_LND until it has taken off
        wire = self.dialect.as_sent(att, state) if self.phase.flying else att  # ArduCopter's boost
        if not self.out.setpoint(now_ms, wire):  # SET_ATTITUDE_TARGET stamped with the tick; never NaN/inf
            self.events.append((now_ms / 1000.0, "non-finite setpoint suppressed"))
            return
        self.est.sent(att, self._law.model, now_ms)  # what the vehicle flies until the next sample
        self.gate.answered(now_ms)
        self.acq.sent(now_ms)

    def _learn_hover(self, now_ms: int) -> None:
        """The hover thrust estimator on this tick's sample (estimates.py), fused while the vehicle flies our
        setpoints in the air (EXTENDED_SYS_STATE); its events, the thrust model, its value to the monitor link."""
        t = self.tel
        events, changed, report = self.est.learn(t, now_ms, t.actuated and t.airborne and self.phase in HOVER_LEARNING,
                                                 self._law.model.g_mps2)
        self.events += [(now_ms / 1000.0, e) for e in events]
        if changed:
            self._set_model()
        if report is not None:
            self.out.value(HOVER_NAME, self.utc_ms or now_ms, report)

    def _set_model(self) -> None:
        """The flight's thrust model: the dialect's (the mission's, or through the vehicle's hover parameter), or
        linear through the hover thrust learned in flight (estimates.py)."""
        self._law = replace(self._law, model=self.est.model(self.dialect.model(self.cfg.model)))

    def _note_peers(self, now_ms: int) -> None:
        """Events when a peer's distance goes stale or fresh again (progress.py); a note of each to the monitor
        link (NAMED_VALUE_FLOAT, value = the peer's id), which the metrics read (mission/analysis/metrics.py)."""
        utc = self.utc_ms
        if utc is not None:
            for name, i in self.progress.peers(now_ms, self.peers, utc, self.start_ms is not None, self.events):
                self.out.value(name, utc, float(i))

    def _start(self, now_ms: int) -> None:
        """The mission start: the flight begins where the UAV is (the hold's observer carried into it)."""
        pos = self._vehicle_state().pos_m
        self.flight = flight.start((pos[0], pos[1]), self.cfg.goal_xy_m, self.cfg.heading_rad, now_ms,
                                   self.acq.observer)
        self._ever_started = True
        if self.acq.intervals_due():  # queued before the setpoint
            self.out.intervals(self.cfg.message_intervals_us())
        self._to(Phase.FLYING)

    def _fly(self, now_ms: int, state: flight.VehicleState) -> AttitudeThrust:
        """The flight tick, then what it means for the phase: radii reached, arrival, landing; K_r to the
        monitor link."""
        assert self.flight is not None
        p = self.progress
        utc = self.utc_ms  # peers are held, and aged, in UTC
        fresh = {} if utc is None else self.peers.fresh_with_age(utc)
        self.flight, att = flight.tick(self.flight, self._law, state, p.rho_m,
                                       fresh, now_ms, peer_previous={} if utc is None else self.peers.previous(utc),
                                       rho_log_rate=p.rho_log_rate, actuated=self.tel.actuated)
        p.crossed(now_ms, self.flight.start_ms, self.events)
        if self.phase == Phase.FLYING and p.arrives(now_ms):
            self._to(Phase.ARRIVED)
        if self.phase == Phase.ARRIVED and p.landing_due(now_ms, self.cfg.land_after_s):
            self._to(Phase.LANDING)
            self.acq.command.ask(MAV.MAV_CMD_NAV_LAND, ())
        self.out.value(b"kr", self.utc_ms or now_ms, self.flight.gain)
        return att
