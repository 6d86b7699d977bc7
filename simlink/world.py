"""N vehicles on one clock: lockstep barrier or real-time pacing, heartbeats by the wall clock.

Sans-IO: the shell passes wall time in and gets datagrams out. `service(now_wall)` returns what to send and
the wall time it next wants to be called; `on_datagram(...)` feeds one received datagram to its vehicle.

Messages due between two samples (an interval faster than the control period, or off its grid:
simlink/endpoint/telemetry.py) carry the state and stamp of their own instant in both clocks. In lockstep they go
in the step's datagram, before the sample (LOCAL_POSITION_NED, the companion's tick, stays last). In real time
each vehicle with such a message integrates up to the instant the paced clock reached (`advance_until`) and the
World sends them then, at their wall time; the step finishes at its own. A telemetry datagram longer than
MAX_DATAGRAM is split at frame boundaries (MAVSDK reads at most 2048 bytes of one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from companion.link.codec import MAV
from companion.link.frame import bundle
from simlink.endpoint.vehicle import VehicleCore

Outgoing = tuple[int, bytes, Any]  # (vehicle index, datagram, address or None for every known peer)
MAX_DATAGRAM = 1472  # bytes of MAVLink frames per telemetry datagram: one Ethernet MTU's UDP payload


@dataclass(frozen=True)
class ClockConfig:
    """How simulation time advances.

    lockstep: one period per round once every gating vehicle has sent its setpoint for the current tick, or
    after `lockstep_timeout_s` of wall time (counted and announced: that vehicle stops gating until its next
    setpoint). Before the start a vehicle gates once it has sent a setpoint and while its link is alive
    (anything heard within `gate_silence_s`: a companion answers each tick once, so it does not answer the
    frozen t = 0 telemetry's repeats, but its HEARTBEAT and TIMESYNC keep coming); the world starts once `expect`
    vehicles do (time stays at 0 until then). From the start on, every vehicle that
    has streamed gates until the barrier times out on it: time never moves past a missing setpoint unnoticed.
    While no vehicle gates, time follows the wall clock x `speedup`.
    realtime: simulation time = wall time x `speedup`.
    """

    mode: str = "lockstep"
    speedup: float = 1.0
    period_s: float = 0.02
    expect: int = 0
    lockstep_timeout_s: float = 2.0  # wall clock
    heartbeat_period_s: float = 1.0
    gate_silence_s: float = 3.0  # three 1 Hz HEARTBEAT periods (a link alive by its heartbeat alone)
    # the companions' bounded lockstep wait for their peers (wall clock), when known: it must end before this
    # barrier's timeout, or a companion still waiting for a peer would be dropped from the barrier
    peer_wait_s: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be 'lockstep' or 'realtime', got {self.mode!r}")
        if not (math.isfinite(self.speedup) and self.speedup > 0):
            raise ValueError(f"speedup must be a positive number, got {self.speedup!r}")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s > 0):
            raise ValueError(f"lockstep_timeout_s must be a positive number, got {self.lockstep_timeout_s!r}")
        if self.peer_wait_s is not None and not 0 < self.peer_wait_s < self.lockstep_timeout_s:
            raise ValueError(f"peer_wait_s ({self.peer_wait_s!r}) must be > 0 and < lockstep_timeout_s "
                             f"({self.lockstep_timeout_s!r})")


class World:
    """The vehicles and the rule that moves simulation time."""

    def __init__(self, vehicles: list[VehicleCore], clock: ClockConfig) -> None:
        self.vehicles = vehicles
        self.clock = clock
        n = len(vehicles)
        self.ticks = 0
        self.started = clock.expect <= 0
        self._last_setpoint_wall = [-math.inf] * n
        self._last_heard_wall = [-math.inf] * n
        self._timed_out = [False] * n
        self._wall0: float | None = None
        self._sim_at_wall0 = 0.0
        self._next_heartbeat_wall = -math.inf
        self._next_frozen_telemetry_wall = -math.inf
        self._waiting_since_wall: float | None = None
        self._telemetry_sent_for_tick = -1
        self.lockstep_timeouts = 0

    @property
    def time_s(self) -> float:
        return self.ticks * self.clock.period_s

    @property
    def tick_ms(self) -> int:
        return int(round(self.time_s * 1000.0))

    def on_datagram(self, index: int, data: bytes, addr: Any, now_wall: float) -> list:
        """Feed a datagram to vehicle `index`; returns the messages it accepted."""
        v = self.vehicles[index]
        msgs = v.receive(data, addr, v.time_s, clock_s=self.clock_s(now_wall), wall_s=now_wall)
        if msgs:
            self._last_heard_wall[index] = now_wall
        if any(m.get_msgId() == MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET for m in msgs):
            self._last_setpoint_wall[index] = now_wall
            self._timed_out[index] = False
        return msgs

    def clock_s(self, now_wall: float) -> float:
        """Simulation time at wall time `now_wall`: the current tick in lockstep; in real time the paced clock
        between two steps (what a TIMESYNC answer reads: a 20 ms step would be a 20 ms error)."""
        if self.clock.mode != "realtime" or self._wall0 is None:
            return self.time_s
        paced = self._sim_at_wall0 + (now_wall - self._wall0) * self.clock.speedup
        return min(max(paced, self.time_s), self.time_s + self.clock.period_s)

    def gating(self, now_wall: float) -> list[int]:
        """Vehicles whose setpoint the lockstep barrier waits for."""
        if not self.started:
            silence = self.clock.gate_silence_s
            return [i for i in range(len(self.vehicles)) if not self._timed_out[i]
                    and self._last_setpoint_wall[i] > -math.inf and now_wall - self._last_heard_wall[i] < silence]
        return [i for i in range(len(self.vehicles))
                if not self._timed_out[i] and self._last_setpoint_wall[i] > -math.inf]

    def _step(self) -> None:
        for v in self.vehicles:
            v.advance(self.clock.period_s)
        self.ticks += 1
        self._waiting_since_wall = None

    def _telemetry(self) -> list[Outgoing]:
        self._telemetry_sent_for_tick = self.ticks
        # frames queued during the step (state-change HEARTBEAT/STATUSTEXT) go first: they were packed, and with
        # signing stamped, before this telemetry; a receiver must never see a stream's stamps go backwards
        # (frames of messages due inside the step are packed with the sample, after those: see telemetry.sample)
        out: list[Outgoing] = self._replies()
        for i, v in enumerate(self.vehicles):
            frames = v.telemetry_frames()
            data = b"".join(frames)
            if len(data) <= MAX_DATAGRAM:
                out.append((i, data, None))
            else:
                out += [(i, d, None) for d in bundle(frames, MAX_DATAGRAM)]
        return out

    def _substeps(self, target_sim: float, end_us: int) -> list[Outgoing]:
        """Real time: the messages due inside the coming step whose instants the paced clock `target_sim` reached,
        each vehicle integrated up to them (what that integration announced first)."""
        period = self.clock.period_s
        moved = [i for i, v in enumerate(self.vehicles) if v.telemetry.next_due_us < end_us]
        for i in moved:
            self.vehicles[i].advance_until(period, target_sim)
        out = self._replies()
        for i in moved:
            out += [(i, d, None) for d in bundle(self.vehicles[i].substep_frames(), MAX_DATAGRAM)]
        return out

    def _replies(self) -> list[Outgoing]:
        out: list[Outgoing] = []
        for i, v in enumerate(self.vehicles):
            for frame, addr in v.take_outbox():
                out.append((i, frame, addr))
        return out

    def service(self, now_wall: float) -> tuple[list[Outgoing], float]:
        """Advance time as the clock rule allows; returns datagrams to send and the next wall time to call."""
        out = self._replies()
        c = self.clock
        if now_wall >= self._next_heartbeat_wall:
            # on a fixed grid, so late service calls do not stretch the period (1 Hz stays 1 Hz under load)
            nxt = self._next_heartbeat_wall + c.heartbeat_period_s
            self._next_heartbeat_wall = nxt if nxt > now_wall else now_wall + c.heartbeat_period_s
            for i, v in enumerate(self.vehicles):
                out.append((i, b"".join(v.heartbeat_frames()), None))
        if self._wall0 is None:
            self._wall0 = now_wall
        if self._telemetry_sent_for_tick < 0:
            out += self._telemetry()
        next_wake = self._next_heartbeat_wall
        if c.mode == "lockstep":
            gating = self.gating(now_wall)
            if not self.started and len(gating) >= c.expect:
                self.started = True
            if not self.started:
                # frozen at t = 0 until every expected companion streams; keep telemetry flowing by wall time
                if now_wall >= self._next_frozen_telemetry_wall:
                    self._next_frozen_telemetry_wall = now_wall + c.period_s
                    out += self._telemetry()
                return out, min(next_wake, self._next_frozen_telemetry_wall)
            if gating:
                tick_ms = self.tick_ms
                ready = all(self.vehicles[i].has_setpoint_for(tick_ms) for i in gating)
                if not ready:
                    if self._waiting_since_wall is None:
                        self._waiting_since_wall = now_wall
                    if now_wall - self._waiting_since_wall < c.lockstep_timeout_s:
                        return out, min(next_wake, self._waiting_since_wall + c.lockstep_timeout_s)
                    for i in gating:
                        if not self.vehicles[i].has_setpoint_for(tick_ms):
                            self._timed_out[i] = True
                            self.vehicles[i].note_lockstep_timeout()
                    self.lockstep_timeouts += 1
                self._step()
                out += self._telemetry()
                self._wall0, self._sim_at_wall0 = now_wall, self.time_s
                return out, now_wall  # call again at once: the next tick may already be ready
        # real-time pacing (also lockstep with no gating vehicle)
        assert self._wall0 is not None
        target_sim = self._sim_at_wall0 + (now_wall - self._wall0) * c.speedup
        stepped = 0
        while self.time_s + c.period_s <= target_sim + 1e-9 and stepped < 50:
            self._step()
            stepped += 1
            out += self._telemetry()
        if stepped == 50:  # far behind the wall clock: do not try to catch up forever
            self._wall0, self._sim_at_wall0 = now_wall, self.time_s
        next_tick_wall = self._wall0 + (self.time_s + c.period_s - self._sim_at_wall0) / c.speedup
        end_us = round((self.time_s + c.period_s) * 1e6)
        if any(v.telemetry.next_due_us < end_us for v in self.vehicles):  # messages due inside the coming step
            out += self._substeps(self._sim_at_wall0 + (now_wall - self._wall0) * c.speedup, end_us)
            subs = [t for v in self.vehicles if (t := v.next_substep_s(c.period_s)) is not None]
            if subs:
                next_tick_wall = min(next_tick_wall, self._wall0 + (min(subs) - self._sim_at_wall0) / c.speedup)
        return out, min(next_wake, next_tick_wall)
