"""The lockstep tick gate, pure: which telemetry samples call for a control tick, and when that tick may run.

Two rules make a lockstep run the same run every time:
- one answer per tick. The world frozen at t = 0 repeats its telemetry by the wall clock: a second answer to a
  tick already answered could reach the simulator after it stepped and pass for the next tick's. A repeat is
  answered again only when the vehicle shows, repeat after repeat, that it holds no setpoint at all (no
  ATTITUDE_TARGET, which comes before LOCAL_POSITION_NED in its sample): ours was lost (a lossy vehicle link),
  and without one the world never starts. Three in a row, because the simulator sends a repeat before it reads
  what came in meanwhile: only the third is sure to postdate a read.
- a bounded wait for the peers. A tick that uses the peers' distances runs once every peer that keeps up has
  published the same tick (`PeerTable.synced`), or after `wait_s` of wall time from the first tick still
  unserved; then the late peers are given up on until they catch up (`PeerTable.give_up`), and the wait is
  counted (`timeouts`): a run whose wait fired is not the deterministic lockstep run.
Wall time comes in as arguments; the gate touches no clock.
"""

from __future__ import annotations

import math

from companion.peers import PeerTable

REPEATS_BEFORE_REANSWER = 3  # lockstep: repeats without ATTITUDE_TARGET before a tick is answered again


class TickGate:
    """Lockstep's gate between the vehicle's samples and the control tick (module docstring); without lockstep
    every sample calls for a tick and nothing waits."""

    def __init__(self, lockstep: bool, wait_s: float, control_rate_hz: float) -> None:
        self.lockstep = lockstep
        self.wait_s = wait_s  # wall-clock bound of the peer wait
        self.slack_ms = int(round(3000.0 / control_rate_hz))  # a peer this far behind still keeps up
        self.pending = False  # a sample calls for a control tick
        self.wait_since: float | None = None  # wall time of the first sample still unserved
        self.answered_ms = -1  # the telemetry stamp our newest setpoint answered (lockstep: one answer per tick)
        self.echo_seen = False  # this datagram carried ATTITUDE_TARGET: the vehicle holds a setpoint
        self.repeats_unechoed = 0  # repeats of the answered stamp in a row without it
        self.timeouts = 0  # bounded peer waits that expired

    def datagram(self) -> None:
        """A vehicle datagram begins (its ATTITUDE_TARGET, if any, comes before its LOCAL_POSITION_NED)."""
        self.echo_seen = False

    def echo(self) -> None:
        """ATTITUDE_TARGET: the vehicle holds a setpoint."""
        self.echo_seen = True

    def sample(self, stamp_ms: int, now_wall: float) -> None:
        """A position sample stamped `stamp_ms` arrived at `now_wall`: a tick, unless it repeats one answered."""
        if self.lockstep and stamp_ms == self.answered_ms:
            self.repeats_unechoed = 0 if self.echo_seen else self.repeats_unechoed + 1
            if self.repeats_unechoed < REPEATS_BEFORE_REANSWER:
                return
        self.repeats_unechoed = 0
        if not self.pending:  # the bounded peer wait runs from the first tick still unserved
            self.wait_since = now_wall
        self.pending = True

    def answered(self, stamp_ms: int) -> None:
        """A setpoint answered the tick stamped `stamp_ms`."""
        self.answered_ms = stamp_ms

    def reset(self) -> None:
        """The acquisition starts over: no tick answered yet."""
        self.answered_ms = -1

    def cancel(self) -> None:
        """The vehicle link is lost: no tick to serve."""
        self.pending = False

    def release(self, now_wall: float, tick_ms: int | None, peers: PeerTable) -> list[int] | None:
        """With a tick pending: None while it waits for the peers; else the tick runs (no longer pending), and
        the list names the peers given up on (non-empty only when the wait expired). `tick_ms`: the tick's UTC
        when it uses the peers' distances in lockstep, else None (nothing to wait for)."""
        if self.lockstep and tick_ms is not None and not peers.synced(tick_ms, self.slack_ms):
            if self.wait_since is None or now_wall - self.wait_since < self.wait_s:
                return None
            late = peers.behind(tick_ms, self.slack_ms)
            peers.give_up(tick_ms, self.slack_ms)
            self.timeouts += 1
        else:
            late = []
        self.pending = False
        return late

    def next_wall(self) -> float:
        """When a pending tick stops waiting for its peers (inf: no wait runs)."""
        return self.wait_since + self.wait_s if self.pending and self.wait_since is not None else math.inf
