"""Acquiring the vehicle, pure: stream hold setpoints, switch to the mode that flies them (OFFBOARD, the dialect's
GUIDED_NOGPS), arm, hold until the mission start (READY).

`Acquirer` is that part of the companion's phase machine (`phase.py`), driven by the companion (`core.py`):
each step returns the phase it leads to (None: no change), which the companion enters. Its two small pieces:
ordering the vehicle's frames by their 8-bit sequence number (`StreamOrder`, so a reordered HEARTBEAT never
undoes what a newer frame showed), and one COMMAND_LONG retried until its ACK (`PendingCommand`; the companion
sends it when due). `restart()` starts over (the vehicle link back, its failsafe, a restarted vehicle); the flight
then resumes from where the UAV is. Wall time comes in as arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.control import flight
from companion.control.translation import AttitudeThrust, Observer
from companion.link.codec import MAV, MAVLinkMessage
from companion.phase import Phase
from companion.vehicle.dialect import Dialect
from companion.vehicle.view import VehicleView


@dataclass
class StreamOrder:
    """The vehicle's frames share one 8-bit sequence counter: ~250 telemetry frames lie between two 1 Hz
    heartbeats, so heartbeats alone cannot be ordered modulo 256. Each frame's number is placed in the whole
    stream relative to the newest frame seen (up to 127 ahead, else behind); mode information is taken only from
    a frame newer than the one it last came from. `StreamOrder()` anew after a silence (the counter may have
    wrapped any number of times)."""

    newest: int | None = None  # stream position of the newest vehicle frame
    mode_from: int | None = None  # stream position of the frame our mode information came from

    def position(self, seq: int) -> int:
        """The stream position of a frame with sequence number `seq` (and the newest position, updated)."""
        if self.newest is None:
            self.newest = seq
            return seq
        delta = (seq - self.newest) % 256
        pos = self.newest + delta if delta < 128 else self.newest + delta - 256
        self.newest = max(self.newest, pos)
        return pos

    def newer_mode(self, pos: int) -> bool:
        """True (and remembered) if a frame at stream position `pos` is newer than the one our mode information
        came from."""
        if self.mode_from is None or pos > self.mode_from:
            self.mode_from = pos
            return True
        return False


@dataclass
class PendingCommand:
    """At most one command in flight: sent at once, then again every `retry_s` of wall time until `done()`."""

    retry_s: float
    command: int | None = None
    params: tuple[float, ...] = field(default_factory=tuple)
    next_wall: float = math.inf

    def ask(self, command: int, params: tuple[float, ...]) -> None:
        """Send `command` with `params` at the next `due` (replacing whatever was pending)."""
        self.command, self.params, self.next_wall = command, params, -math.inf

    def done(self) -> None:
        """Nothing pending any more (its ACK came, or the vehicle's state shows it took effect)."""
        self.command, self.next_wall = None, math.inf

    def due(self, now_wall: float) -> tuple[int, tuple[float, ...]] | None:
        """(command, its 7 params) to send now, or None; a send sets the next retry time."""
        if self.command is None or now_wall < self.next_wall:
            return None
        self.next_wall = now_wall + self.retry_s
        return self.command, tuple(self.params) + (0.0,) * (7 - len(self.params))


class Acquirer:
    """Where the acquisition of the vehicle stands, and its steps (module docstring)."""

    def __init__(self, retry_s: float, request_intervals: bool) -> None:
        self.command = PendingCommand(retry_s)  # the one COMMAND_LONG in flight, retried
        self.request_intervals = request_intervals  # ask the vehicle for message rates of our own at the start
        self.interval_acks: dict[int, int] = {}  # MAV_RESULT -> how many SET_MESSAGE_INTERVAL replies said it
        self.restart()

    def restart(self) -> None:
        """Start over: stream, mode, arm (the vehicle may have restarted: the intervals are asked again)."""
        self.setpoints_sent = 0  # setpoints of distinct ticks
        self.last_setpoint_ms = -1
        self.hold_m: tuple[float, float, float] | None = None  # where the UAV holds until the flight (re)starts
        self.observer: Observer | None = None  # the disturbance observer while holding (carried into the flight)
        self.command.done()
        self.order = StreamOrder()  # after a silence the 8-bit sequence may have wrapped any number of times
        self.intervals_asked = not self.request_intervals

    def on_heartbeat(self, phase: Phase, tel: VehicleView) -> Phase | None:
        """The vehicle's HEARTBEAT, read into `tel`: the first one starts the stream; the mode or arming it shows
        moves the acquisition on (when the ACK was lost)."""
        if phase == Phase.CONNECTING:
            return Phase.STREAMING
        if phase == Phase.OFFBOARD and tel.in_control:
            self.command.done()  # the ACK was lost but the heartbeat shows the mode
            self.command.ask(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            return Phase.ARMING
        if phase == Phase.ARMING and tel.armed:
            self.command.done()
            return Phase.READY
        return None

    def on_ack(self, m: MAVLinkMessage, phase: Phase, tel: VehicleView, vehicle_id: int) -> Phase | None:
        """COMMAND_ACK from the vehicle: SET_MESSAGE_INTERVAL's counted; our pending command's, when accepted,
        shows in `tel` at once (the vehicle's next heartbeat will say so; those sent before the ACK are older) and
        moves the acquisition on. Any other result: the command is sent again at its retry time."""
        if m.command == MAV.MAV_CMD_SET_MESSAGE_INTERVAL:  # asked once per acquisition, never retried
            self.interval_acks[m.result] = self.interval_acks.get(m.result, 0) + 1
            return None
        if (m.target_system not in (0, vehicle_id) or m.command != self.command.command
                or m.result != MAV.MAV_RESULT_ACCEPTED):
            return None
        self.command.done()
        self.order.newer_mode(self.order.position(m.get_seq()))
        tel.read_accepted(m.command)
        if phase == Phase.OFFBOARD:
            self.command.ask(MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            return Phase.ARMING
        return Phase.READY if phase == Phase.ARMING else None

    def on_tick(self, phase: Phase, dialect: Dialect, setpoints_before: int, armed: bool) -> Phase | None:
        """A control tick while streaming: enough setpoints streamed (PX4 wants a stream before OFFBOARD; the
        dialect's set-up done) -> ask for the mode."""
        if phase == Phase.STREAMING and dialect.ready_for_mode(self.setpoints_sent, setpoints_before):
            self.command.ask(MAV.MAV_CMD_DO_SET_MODE, dialect.mode_params(armed))
            return Phase.OFFBOARD
        return None

    def hold(self, law: flight.FlightLaw, state: flight.VehicleState, actuated: bool, now_ms: int) -> AttitudeThrust:
        """The setpoint of a tick outside the flight: hold where the UAV is (`state`, as the controllers use it) at
        the first such tick after the acquisition (re)started (the disturbance observer runs from there while
        `actuated`, and is carried into the flight)."""
        if self.hold_m is None:
            self.hold_m = state.pos_m
        self.observer, att = flight.hold(law, state, self.hold_m, self.observer, now_ms, actuated)
        return att

    def sent(self, stamp_ms: int) -> None:
        """A setpoint went out for the tick stamped `stamp_ms` (counted once per tick: not the wall-paced repeats
        of a frozen t = 0)."""
        if stamp_ms != self.last_setpoint_ms:
            self.setpoints_sent += 1
            self.last_setpoint_ms = stamp_ms

    def intervals_due(self) -> bool:
        """True once per acquisition when the message intervals are to be asked (the flight starts)."""
        due = not self.intervals_asked
        self.intervals_asked = True
        return due
