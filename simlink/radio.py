"""The peer radio: the medium the companions' distance frames cross, as part of the simulated world. Pure.

Each companion sends its distance frame once per tick to the radio; the radio forwards every frame intact (the
bytes as sent, signature included: it cannot read or change what it carries, receivers verify as before) and
hands every member, once per tick, one datagram holding its peers' frames. That is N datagrams in and N out
per tick instead of N(N-1): O(N).

When a tick's frames go out: once every member that keeps up has sent a distance stamped with the newest tick any
member has sent (capped at the world's current tick), or after `wait_s` of wall time (a member that missed it is
then not waited for again until it catches up, the companions' own rule, companion/peers.py). The world's tick caps
what a stamp can claim, so a frame stamped in the far future moves nothing. In lockstep nobody is waited for twice,
and the bound is half the companions' peer wait, so their wait still ends on their own terms.

Impairment (mission/net/impair.py's seeded `Impairer`, injected by the caller: this module draws no random
number) applies per (sender, receiver) pair and per frame, on the simulation clock; released frames join the
next tick's datagram. Without impairment a frame reaches every receiver in the tick it was sent.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

from companion.link import frame as wire
from companion.link.codec import MAV
from simlink.config import LOCKSTEP_EPOCH_UTC_US

WIRE_MS = 1 << 32  # distance stamps are UTC ms modulo 2^32 (companion/clock.py)

Address = Any  # whatever the shell's sockets use, e.g. ("127.0.0.1", 14601)


class PairImpairer(Protocol):
    """One direction of one peer pair (mission.impair.Impairer)."""

    def submit(self, data: bytes, now: float) -> None: ...

    def due(self, now: float) -> list[bytes]: ...


class Radio:
    """Members (system id -> address), per-receiver outboxes, the per-tick release rule."""

    def __init__(self, members: dict[int, Address], wait_s: float = 0.5,
                 impairer: Callable[[int, int], PairImpairer] | None = None,
                 epoch_utc_ms: int = LOCKSTEP_EPOCH_UTC_US // 1000) -> None:
        self.members = dict(members)
        self.epoch_utc_ms = epoch_utc_ms  # UTC of simulation time 0: maps the frames' UTC stamps onto ticks
        self.by_addr = {a: i for i, a in members.items()}
        self.wait_s = wait_s
        self.links = ({(a, b): impairer(a, b) for a in members for b in members if a != b}
                      if impairer else None)
        self.pending: dict[int, list[bytes]] = {i: [] for i in members}
        self.newest: dict[int, int] = {i: -1 for i in members}  # newest distance stamp per member (capped)
        self.lagging: dict[int, int] = {}  # member -> tick it missed; not waited for until it reaches it
        self._since_wall: float | None = None  # when the frames waiting now began to wait
        self.counts: Counter[str] = Counter()  # datagrams_in, frames_in, datagrams_out, frames_out, releases, ...

    def on_datagram(self, data: bytes, addr: Address, tick_ms: int, now_sim_s: float, now_wall: float) -> None:
        """A datagram from a member's address (anything else is dropped and counted)."""
        sender = self.by_addr.get(addr)
        if sender is None:
            self.counts["unknown_address"] += 1
            return
        self.counts["datagrams_in"] += 1
        frames = wire.split(data)
        if sum(map(len, frames)) != len(data):
            self.counts["bad_bytes"] += 1  # forwarded: the frames before them; receivers judge everything
        for f in frames:
            self.counts["frames_in"] += 1
            if wire.msg_id(f) == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
                stamp = min(self.tick_of(wire.first_u32(f), tick_ms), tick_ms)
                if stamp > self.newest[sender]:
                    self.newest[sender] = stamp
            if self.links is None:
                for j, box in self.pending.items():
                    if j != sender:
                        box.append(f)
            else:
                for j in self.members:
                    if j != sender:
                        self.links[(sender, j)].submit(f, now_sim_s)
        if sender in self.lagging and self.newest[sender] >= self.lagging[sender]:
            del self.lagging[sender]
        if self._since_wall is None:
            self._since_wall = now_wall

    def tick_of(self, stamp_wire_ms: int, tick_ms: int) -> int:
        """A distance's 32-bit UTC stamp as simulation time [ms]: the instant nearest the current tick with
        those low 32 bits (the receivers' own unwrap, against UTC now)."""
        d = (stamp_wire_ms - self.epoch_utc_ms - tick_ms) % WIRE_MS
        return tick_ms + (d - WIRE_MS if d >= WIRE_MS // 2 else d)

    def waiting_for(self, tick_ms: int) -> list[int]:
        """Members that keep up but have not sent tick `tick_ms`'s distance yet."""
        return [i for i, s in self.newest.items() if s < tick_ms and i not in self.lagging]

    def service(self, tick_ms: int, now_sim_s: float, now_wall: float) -> list[tuple[Address, bytes]]:
        """The datagrams to send now: one per member with frames waiting, once this tick is complete."""
        if self.links is not None:
            for (_, b), link in self.links.items():
                self.pending[b] += link.due(now_sim_s)
        if self._since_wall is None:
            if not any(self.pending.values()):
                return []
            self._since_wall = now_wall  # impaired frames came due with nothing else waiting
        late = self.waiting_for(min(tick_ms, max(self.newest.values(), default=-1)))
        if late:
            if now_wall - self._since_wall < self.wait_s:
                return []
            for i in late:
                self.lagging[i] = tick_ms
            self.counts["wait_expired"] += 1
        return self._release()

    def next_wake(self) -> float | None:
        """Wall time the release bound expires (None: nothing waits)."""
        return None if self._since_wall is None else self._since_wall + self.wait_s

    def _release(self) -> list[tuple[Address, bytes]]:
        self._since_wall = None
        out = []
        for j, box in self.pending.items():
            if box:
                for data in wire.bundle(box):
                    out.append((self.members[j], data))
                self.counts["frames_out"] += len(box)
                self.pending[j] = []
        self.counts["datagrams_out"] += len(out)
        self.counts["releases"] += 1
        return out
