"""Who speaks for a MAVLink system id on one link: the established sender kept, live duplicates detected. Pure.

Two systems sending with one system id is a classic multi-vehicle mistake (every PX4 SITL instance left at
MAV_SYS_ID 1, a ground station set to a vehicle's id): a ground station merges them into one vehicle and the
commands and telemetry of both mix. Any local process can also send a datagram with any id to any loopback port,
so a single forged frame must never decide anything. A link keeps, per system id, the address that spoke first
(the *owner*); only the owner's frames are used.

- A frame with that id from another address (a *rival*) is dropped and counted, always: it touches no state. The
  rival's activity is tracked (its first and newest frame).
- A rival is a *live duplicate* once its frames span `live_span_s` (1.5 s: two MAVLink heartbeat periods, so a real
  system sending 1 Hz heartbeats qualifies after its third) while the owner is alive too (heard within `live_s`):
  that is the conflict, recorded as one line naming both addresses, and the rival is refused for good. The caller
  decides what a conflict means (the companion and the simulator refuse to start: exit 2, before the flight;
  after it, they log and fly on with the owner).
- A rival that never spans `live_span_s` (a burst of forged frames) is *transient*: one line in `transients` per
  address (the first `MAX_RIVALS`), its frames counted, nothing else.
- An owner silent for more than `live_s` hands the id over to the next address that uses it (a process restarted
  on a new port takes over from its dead predecessor); so does an owner whose own frames never spanned
  `live_span_s` and that has been silent for a heartbeat period once a rival is live (a forged burst that came
  first does not keep the real system out).
- `expected`: the addresses the caller was configured with (the vehicle of a udpout link, the peers given with
  --peers): when set, only they can hold an id; a frame from any other address is a rival, never an owner.

`own_id`/`own_addr`: the id this endpoint itself sends with on the link; another address using it is a rival of
ours (our own frames are always alive), a conflict once it is live. Addresses are opaque (host, port) tuples; time
is the caller's.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

LIVE_SPAN_S = 1.5
HEARTBEAT_PERIOD_S = 1.0  # a live MAVLink system is heard at least this often (its 1 Hz HEARTBEAT)
MAX_RIVALS = 64  # rivals tracked per id (the stalest forgotten first): a flood of addresses cannot grow the table


def addr_text(addr: Any) -> str:
    """HOST:PORT of a socket address tuple (anything else as repr)."""
    if isinstance(addr, tuple) and len(addr) >= 2:
        return f"{addr[0]}:{addr[1]}"
    return repr(addr)


@dataclass
class _Rival:
    first_s: float
    last_s: float


@dataclass
class _Claim:
    owner: Any
    owner_seen: float
    owner_first: float = 0.0  # its first frame (since it took the id): its frames' span proves it alive
    rivals: dict[Any, _Rival] = field(default_factory=dict)
    refused: set = field(default_factory=set)


class SystemClaims:
    """One link's system ids and the addresses that use them; `conflicts` collects the one-line reports of live
    duplicates, `transients` those of senders that never became live; `dropped` counts refused frames per id."""

    def __init__(self, link: str, live_s: float = 3.0, own_id: int | None = None, own_addr: Any = None,
                 own_what: str = "this endpoint", live_span_s: float = LIVE_SPAN_S,
                 expected: frozenset | set = frozenset()) -> None:
        self.link = link  # e.g. "peer link of companion 1": where, in the report
        self.live_s = live_s
        self.live_span_s = live_span_s
        self.own_id = own_id
        self.own_addr = own_addr
        self.own_what = own_what
        self.expected = set(expected)
        self._claims: dict[int, _Claim] = {}
        self.conflicts: list[str] = []
        self.transients: list[str] = []
        self._transient_seen: set[tuple[int, Any]] = set()
        self.dropped: Counter[int] = Counter()  # frames refused, per system id

    def owner(self, system_id: int) -> Any:
        """The address that holds `system_id`, or None."""
        if system_id == self.own_id:
            return self.own_addr
        c = self._claims.get(system_id)
        return c.owner if c else None

    def observe(self, system_id: int, addr: Any, now_s: float, what: str = "system") -> bool:
        """A valid frame from `addr` sent as `system_id` at `now_s`; True only for the owner's frames (the caller
        uses them), False for every other (dropped and counted)."""
        if addr is None:
            return True  # no address known (replayed input): nothing to compare
        if system_id == self.own_id:
            if addr == self.own_addr:
                return True  # our own frames reflected back
            c = self._claims.setdefault(system_id, _Claim(self.own_addr, now_s))
            c.owner_seen = now_s  # we are always alive
            self._rival(system_id, c, addr, now_s,
                        f"{what} at {addr_text(addr)} uses system id {system_id}, the id of "
                        f"{self.own_what} at {addr_text(self.own_addr)}")
            return False
        c = self._claims.get(system_id)
        if self.expected and addr not in self.expected:  # configured senders only: anyone else is a rival
            if c is None:
                c = self._claims[system_id] = _Claim(None, -float("inf"), -float("inf"))
            text = (f"{what} at {addr_text(addr)} uses system id {system_id}, not one of the configured senders"
                    if c.owner is None else
                    f"two systems with system id {system_id}: {addr_text(c.owner)} and {addr_text(addr)}")
            self._rival(system_id, c, addr, now_s, text)
            return False
        if c is None or c.owner is None:
            self._claims[system_id] = _Claim(addr, now_s, now_s, refused=c.refused if c else set())
            return True
        if addr == c.owner:
            c.owner_seen = now_s
            return True
        if addr in c.refused:
            self.dropped[system_id] += 1
            return False
        if now_s - c.owner_seen > self.live_s:
            self._hand_over(system_id, c, addr, now_s)  # the owner went silent, or the configured sender came
            return True
        if self._rival(system_id, c, addr, now_s,
                       f"two systems with system id {system_id}: {addr_text(c.owner)} and {addr_text(addr)}"):
            self._hand_over(system_id, c, addr, now_s)  # live, and the owner never was: it was a burst
            return True
        return False

    def _hand_over(self, system_id: int, c: _Claim, addr: Any, now_s: float) -> None:
        c.rivals.pop(addr, None)
        self._claims[system_id] = _Claim(addr, now_s, now_s, rivals=c.rivals, refused=c.refused)

    def intruder(self, system_id: int, addr: Any, now_s: float, conflict: str) -> None:
        """A frame with `system_id` from `addr` that can never own the id (e.g. another component using the
        vehicle's id from elsewhere): tracked and dropped as a rival, never handed the id."""
        c = self._claims.get(system_id)
        if c is None or addr is None or addr == c.owner:
            return
        if addr in c.refused:
            self.dropped[system_id] += 1
            return
        self._rival(system_id, c, addr, now_s, conflict)

    def _rival(self, system_id: int, c: _Claim, addr: Any, now_s: float, conflict: str) -> bool:
        """A frame of a rival of `c`'s owner: dropped, and a conflict once the rival is live while the owner is;
        True when the rival is live and the owner never was (the caller may hand the id over)."""
        self.dropped[system_id] += 1
        r = c.rivals.get(addr)
        if r is None or now_s - r.last_s > self.live_s:  # new, or back after a silence: its span starts again
            if r is None and len(c.rivals) >= MAX_RIVALS:
                del c.rivals[min(c.rivals, key=lambda a: c.rivals[a].last_s)]
            r = c.rivals[addr] = _Rival(now_s, now_s)
        r.last_s = now_s
        if len(self.transients) < MAX_RIVALS and (system_id, addr) not in self._transient_seen:
            self._transient_seen.add((system_id, addr))
            holder = "nobody yet" if c.owner is None else addr_text(c.owner)
            self.transients.append(f"{self.link}: {addr_text(addr)} sent as system id {system_id} (held by "
                                   f"{holder}): dropped")
        if r.last_s - r.first_s < self.live_span_s or now_s - c.owner_seen > self.live_s:
            return False
        if (c.owner_seen - c.owner_first < self.live_span_s and now_s - c.owner_seen > HEARTBEAT_PERIOD_S
                and c.owner != self.own_addr):
            return True  # the owner was a burst: never live, and silent longer than any live system is
        self.report(system_id, conflict, addr)
        return False

    def report(self, system_id: int, text: str, rival: Any) -> None:
        """Record a conflict over `system_id` (one line, once) and refuse `rival` for it from now on."""
        c = self._claims.get(system_id)
        if c is not None:
            c.refused.add(rival)
            c.rivals.pop(rival, None)
        line = f"{self.link}: {text}"
        if line not in self.conflicts:
            self.conflicts.append(line)
