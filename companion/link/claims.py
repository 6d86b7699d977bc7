"""Who speaks for a MAVLink system id on one link: duplicate system ids detected, the established sender kept. Pure.

Two systems sending with one system id is a classic multi-vehicle mistake (every PX4 SITL instance left at
MAV_SYS_ID 1, a ground station set to a vehicle's id): a ground station merges them into one vehicle and the
commands and telemetry of both mix. A link keeps, per system id, the address that spoke first (the *owner*).

- A frame with that id from another address is a *rival*. It is accepted provisionally: a process that restarts
  on a new port (a relaunched companion) must be able to take over from its dead predecessor.
- When the owner speaks again while the rival is alive (heard within `live_s`), both are alive at once: that is
  the conflict. It is recorded as one line naming both addresses; the rival is refused from then on (its frames
  with that id are dropped and counted) and the owner keeps the id. The caller decides what a conflict means
  (the companion and the simulator refuse to start: exit 2, before the flight; after it, they log and fly on).
- An owner silent for more than `live_s` hands the id over to the next address that uses it.

`own_id`/`own_addr`: the id this endpoint itself sends with on the link; any other address using it is a conflict
at once (there is no frame of ours to wait for). Addresses are opaque (host, port) tuples; time is the caller's.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any


def addr_text(addr: Any) -> str:
    """HOST:PORT of a socket address tuple (anything else as repr)."""
    if isinstance(addr, tuple) and len(addr) >= 2:
        return f"{addr[0]}:{addr[1]}"
    return repr(addr)


@dataclass
class _Claim:
    owner: Any
    owner_seen: float
    rival: Any = None
    rival_seen: float = float("-inf")
    refused: set = field(default_factory=set)


class SystemClaims:
    """One link's system ids and the addresses that use them; `conflicts` collects the one-line reports."""

    def __init__(self, link: str, live_s: float = 3.0, own_id: int | None = None, own_addr: Any = None,
                 own_what: str = "this endpoint") -> None:
        self.link = link  # e.g. "peer link of companion 1": where, in the report
        self.live_s = live_s
        self.own_id = own_id
        self.own_addr = own_addr
        self.own_what = own_what
        self._claims: dict[int, _Claim] = {}
        self.conflicts: list[str] = []
        self.dropped: Counter[int] = Counter()  # frames refused, per system id

    def owner(self, system_id: int) -> Any:
        """The address that holds `system_id`, or None."""
        c = self._claims.get(system_id)
        return c.owner if c else None

    def observe(self, system_id: int, addr: Any, now_s: float, what: str = "system") -> bool:
        """A valid frame from `addr` sent as `system_id` at `now_s`; False when it must be dropped (a refused rival,
        or someone using our own id)."""
        if addr is None:
            return True  # no address known (replayed input): nothing to compare
        if system_id == self.own_id:
            if addr == self.own_addr:
                return True  # our own frames reflected back
            self.report(system_id, f"{what} at {addr_text(addr)} uses system id {system_id}, the id of "
                                   f"{self.own_what} at {addr_text(self.own_addr)}", addr)
            return False
        c = self._claims.get(system_id)
        if c is None:
            self._claims[system_id] = _Claim(addr, now_s)
            return True
        if addr == c.owner:
            c.owner_seen = now_s
            if c.rival is not None and now_s - c.rival_seen <= self.live_s:
                self.report(system_id, f"two systems with system id {system_id}: {addr_text(c.owner)} and "
                                          f"{addr_text(c.rival)}", c.rival)
            return True
        if addr in c.refused:
            self.dropped[system_id] += 1
            return False
        if now_s - c.owner_seen > self.live_s:
            self._claims[system_id] = _Claim(addr, now_s, refused=c.refused)  # the owner went silent: hand over
            return True
        c.rival, c.rival_seen = addr, now_s  # provisional until the owner speaks again
        return True

    def report(self, system_id: int, text: str, rival: Any) -> None:
        """Record a conflict over `system_id` (one line, once) and refuse `rival` for it from now on."""
        c = self._claims.get(system_id)
        if c is not None:
            c.refused.add(rival)
            c.rival = None if c.rival == rival else c.rival
        line = f"{self.link}: {text}"
        if line not in self.conflicts:
            self.conflicts.append(line)
        self.dropped[system_id] += 1
