"""Sans-IO distance exchange between companions. Pure.

On the wire each companion publishes one thing: its horizontal distance to the goal, as a standard MAVLink
NAMED_VALUE_FLOAT named "rho" whose time_boot_ms is the vehicle time of the measurement; the MAVLink header's
system id says who sent it. Receivers keep, per peer, the value with the newest time stamp (never simply the
last to arrive), so reordered or duplicated datagrams change nothing.

Stale-peer policy: a peer whose newest value is older than `timeout_s` (in vehicle time, against the
receiver's own current stamp) is absent: it leaves the gain's mean and max. With every peer absent the gain
falls back to K = 1, i.e. the agent flies plain regulation and still arrives.

Admission window (hostile or buggy peers): a value is judged against the receiver's own clock `now_ms` (its
newest telemetry stamp). Stamps more than `future_s` (0.5 s) ahead of it are rejected, so one forged frame
with a far-future stamp cannot make every genuine value "not newer" afterwards; stamps already older than
`timeout_s` are rejected as stale (they could never be used). A held value that has ended up beyond the window
(our own clock went back: the vehicle restarted) no longer blocks newer ones, so no lockout outlives the
window. Distances above `max_rho_m` (10 km) are implausible and rejected. Every rejection is counted by reason.
The legitimate lead of a peer is one control tick (lockstep: it may publish tick k before we read our own
tick k) plus link jitter, far inside 0.5 s.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from .link.codec import MAV, Codec, MAVLinkMessage

RHO_NAME = "rho"


@dataclass
class PeerValue:
    """Newest distance heard from one peer, and the one it replaced (the peer's rate comes from the two)."""

    stamp_ms: int
    rho_m: float
    prev_stamp_ms: int | None = None
    prev_rho_m: float = math.nan


class PeerTable:
    """The neighbour table: newest distance per allowed peer system id, with staleness."""

    def __init__(self, peer_ids: tuple[int, ...], timeout_s: float = 1.0, future_s: float = 0.5,
                 max_rho_m: float = 10_000.0) -> None:
        self.peer_ids = frozenset(peer_ids)
        self.timeout_ms = int(round(timeout_s * 1000))
        self.future_ms = int(round(future_s * 1000))
        self.max_rho_m = max_rho_m
        self.values: dict[int, PeerValue] = {}
        self.lagging: dict[int, int] = {}  # peer -> tick it missed; not waited for until it reaches that tick
        self.dropped: Counter[str] = Counter()

    def update(self, system_id: int, stamp_ms: int, rho_m: float, now_ms: int) -> bool:
        """Offer one distance received when our own clock reads `now_ms` (-1: no telemetry yet); returns True if
        it became the peer's newest value."""
        reason = self._reject_reason(system_id, stamp_ms, rho_m, now_ms)
        if reason:
            self.dropped[reason] += 1
            return False
        held = self.values.get(system_id)
        if held is not None and held.stamp_ms < stamp_ms:
            self.values[system_id] = PeerValue(stamp_ms, rho_m, held.stamp_ms, held.rho_m)
        else:
            self.values[system_id] = PeerValue(stamp_ms, rho_m)
        if system_id in self.lagging and stamp_ms >= self.lagging[system_id]:
            del self.lagging[system_id]
        return True

    def _reject_reason(self, system_id: int, stamp_ms: int, rho_m: float, now_ms: int) -> str | None:
        if system_id not in self.peer_ids:
            return "unknown_sender"
        if not math.isfinite(rho_m) or rho_m < 0.0:
            return "bad_distance"
        if rho_m > self.max_rho_m:
            return "implausible_distance"
        if now_ms < 0:
            return "before_own_clock"
        if stamp_ms > now_ms + self.future_ms:
            return "future_stamp"
        if stamp_ms < now_ms - self.timeout_ms:
            return "stale_stamp"
        held = self.values.get(system_id)
        if held is not None and held.stamp_ms <= now_ms + self.future_ms and stamp_ms <= held.stamp_ms:
            return "not_newer"
        return None

    def fresh(self, now_ms: int) -> dict[int, float]:
        """Distances of the peers that are not stale at `now_ms`."""
        return {i: v.rho_m for i, v in self.values.items() if now_ms - v.stamp_ms <= self.timeout_ms}

    def behind(self, tick_ms: int, slack_ms: int) -> list[int]:
        """Lockstep: peers that kept up so far (newest stamp within `slack_ms`, not lagging) but lack the tick."""
        return [i for i, v in self.values.items()
                if tick_ms - slack_ms <= v.stamp_ms < tick_ms and i not in self.lagging]

    def fresh_with_age(self, now_ms: int) -> dict[int, tuple[float, float]]:
        """(distance, age in s) of the peers that are not stale at `now_ms`; age = now - the value's stamp."""
        return {i: (v.rho_m, (now_ms - v.stamp_ms) / 1000.0) for i, v in self.values.items()
                if now_ms - v.stamp_ms <= self.timeout_ms}

    def previous(self, now_ms: int) -> dict[int, tuple[float, float]]:
        """(the distance before the newest, s between their stamps) of the fresh peers that have one: each peer's
        rate from its own stamped successive values (dK_r/dt), whatever was lost or reordered on the way."""
        return {i: (v.prev_rho_m, (v.stamp_ms - v.prev_stamp_ms) / 1000.0) for i, v in self.values.items()
                if v.prev_stamp_ms is not None and now_ms - v.stamp_ms <= self.timeout_ms}

    def synced(self, tick_ms: int, slack_ms: int) -> bool:
        """True when no peer that keeps up is missing this tick's distance."""
        return not self.behind(tick_ms, slack_ms)

    def give_up(self, tick_ms: int, slack_ms: int) -> None:
        """The bounded wait for `tick_ms` expired: stop waiting for the late peers until they catch up."""
        for i in self.behind(tick_ms, slack_ms):
            self.lagging[i] = tick_ms


def encode_distance(codec: Codec, stamp_ms: int, rho_m: float) -> bytes:
    """The only frame a companion sends its peers."""
    return codec.pack(codec.mav.named_value_float_encode(stamp_ms & 0xFFFFFFFF, RHO_NAME.encode(), rho_m))


def decode_distance(msg: MAVLinkMessage) -> tuple[int, int, float] | None:
    """(sender system id, stamp_ms, rho) of a distance message, or None for anything else."""
    if msg.get_msgId() != MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
        return None
    name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
    if name.rstrip("\x00") != RHO_NAME:
        return None
    return msg.get_srcSystem(), int(msg.time_boot_ms), float(msg.value)
