"""Sans-IO distance exchange between companions. Pure.

On the wire each companion publishes one thing: its horizontal distance to the goal, as a standard MAVLink
NAMED_VALUE_FLOAT named "rho" whose time_boot_ms is the UTC of the measurement in milliseconds modulo 2^32
(companion/clock.py: every UAV's boot clock differs, UTC is common; the receiver unwraps it against its own UTC);
the MAVLink header's system id says who sent it. The table below holds full UTC milliseconds. Receivers keep,
per peer, the value with the newest time stamp (never simply the last to arrive), so reordered or duplicated
datagrams change nothing.

Stale-peer policy: a peer whose newest value is older than `timeout_s` (in UTC, against the receiver's own
current stamp) is absent: it leaves the gain's mean and max. With every peer absent the gain
falls back to K = 1, i.e. the agent flies plain regulation and still arrives.

Admission window (hostile or buggy peers): a value is judged against the receiver's own clock `now_ms` (the UTC
of its newest telemetry stamp). Stamps more than `future_s` (0.5 s) ahead of it are rejected, so one forged frame
with a far-future stamp cannot make every genuine value "not newer" afterwards; stamps already older than
`timeout_s` are rejected as stale (they could never be used). A held value that has ended up beyond the window
(our own clock went back: the vehicle restarted) no longer blocks newer ones, so no lockout outlives the
window. Distances above `max_rho_m` (10 km) are implausible and rejected. Every rejection is counted by reason.
The legitimate lead of a peer is one control tick (lockstep: it may publish tick k before we read our own
tick k) plus link jitter, far inside 0.5 s.

Manners (`PeerLink`): every companion also sends its HEARTBEAT on the peer link, at 1 Hz of vehicle time, so
a log reader or a ground station sees every peer; and every frame's sender id is checked against the address
that holds it (companion.link.claims): two peers with one id, or a peer with our own id, is a conflict.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass

from companion.clock import ReadyStart, unwrap_ms
from companion.link import frame as wire
from companion.link.claims import SystemClaims
from companion.link.codec import MAV, Codec, MAVLinkMessage

RHO_NAME = "rho"
PEER_HEARTBEAT_PERIOD_MS = 1000
WALL_HEARTBEAT_AFTER_S = 2.0  # no vehicle-time heartbeat for this long (no telemetry): the wall clock sends it
PEER_LIVE_S = 3.0  # an address silent this long (wall) no longer holds its system id (MAVSDK's link timeout)


class PeerLink:
    """The peer link's manners: our HEARTBEAT at 1 Hz, and who speaks for which system id.

    The heartbeat is scheduled in vehicle time (the first telemetry tick at or after each whole second), so a
    lockstep run sends it at the same ticks every time, however slowly it runs; only while no vehicle time runs
    (no telemetry tick for `WALL_HEARTBEAT_AFTER_S`: connecting, link lost) does the wall clock send it, so a
    ground station watching the peer link still sees every companion. Received heartbeats are counted per peer
    and otherwise ignored: distances alone drive the control law, and a peer's liveness is its distance's age
    (PeerTable).
    """

    def __init__(self, vehicle_id: int) -> None:
        self.next_hb_ms = 0
        self.last_hb_wall = -math.inf  # wall time of our last peer heartbeat
        self.last_tick_wall = -math.inf  # wall time of the last telemetry tick (vehicle time ran then)
        self.heartbeats: Counter[int] = Counter()  # heartbeats received, per peer system id
        self.claims = SystemClaims(f"peer link of companion {vehicle_id}", PEER_LIVE_S, own_id=vehicle_id,
                                   own_what=f"companion {vehicle_id}")

    def heartbeat_due(self, stamp_ms: int, now_wall: float) -> bool:
        """At a telemetry tick stamped `stamp_ms`: True when our peer heartbeat is due (vehicle time)."""
        self.last_tick_wall = now_wall
        if stamp_ms + PEER_HEARTBEAT_PERIOD_MS < self.next_hb_ms:
            self.next_hb_ms = 0  # vehicle time went back (the vehicle restarted): schedule afresh
        if stamp_ms < self.next_hb_ms:
            return False
        self.next_hb_ms = (stamp_ms // PEER_HEARTBEAT_PERIOD_MS + 1) * PEER_HEARTBEAT_PERIOD_MS
        self.last_hb_wall = now_wall
        return True

    def heartbeat_due_wall(self, now_wall: float) -> bool:
        """True when neither a heartbeat nor a telemetry tick happened for `WALL_HEARTBEAT_AFTER_S` (no vehicle
        time runs; a slow lockstep run still ticks, so it never gets here): send one now, then 1 Hz."""
        if now_wall < self.next_wall_heartbeat(now_wall):
            return False
        self.last_hb_wall = now_wall - (WALL_HEARTBEAT_AFTER_S - 1.0)
        return True

    def next_wall_heartbeat(self, now_wall: float) -> float:
        """When `heartbeat_due_wall` would next fire."""
        return max(self.last_hb_wall, self.last_tick_wall) + WALL_HEARTBEAT_AFTER_S

    def admit(self, msg: MAVLinkMessage, addr: object, now_wall: float) -> bool:
        """False for a frame the distance table must not see: a heartbeat (counted), or a frame from an address
        refused for its system id (a duplicate id)."""
        sid = msg.get_srcSystem()
        if not self.claims.observe(sid, addr, now_wall, what="a peer"):
            return False
        if msg.get_msgId() == MAV.MAVLINK_MSG_ID_HEARTBEAT:
            self.heartbeats[sid] += 1
            return False
        return True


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


def admit_datagram(data: bytes, codec: Codec, link: PeerLink, table: PeerTable, now_ms: int | None,
                   ready: ReadyStart | None, addr: object, now_wall: float) -> int:
    """A datagram from the peer link, sent from `addr` (if the shell knows it: duplicate ids are conflicts,
    `link.claims`): each distance admitted (the sender's id claim, then the table, its 32-bit UTC stamp unwrapped
    against our UTC `now_ms`, None while unknown; the start rule "ready + S" notes it too), heartbeats counted
    and otherwise ignored; returns how many distances became a peer's newest value. An unsigned datagram of
    distances only (the radio's, every tick) is read from its bytes; anything else, or any signed datagram
    (verified first), takes the codec."""
    n = 0
    fast = None if codec.verifier is not None else decode_distances(data)
    if fast is not None:  # what link.admit does for a distance: the sender's id claim, then the table
        for sid, stamp, rho in fast:
            if link.claims.observe(sid, addr, now_wall, what="a peer"):
                n += _admit_distance(table, ready, sid, stamp, rho, now_ms)
        return n
    for m in codec.parse(data):
        if not link.admit(m, addr, now_wall):
            continue
        d = decode_distance(m)
        if d is None:
            table.dropped["not_a_distance"] += 1
            continue
        n += _admit_distance(table, ready, *d, now_ms)
    return n


def _admit_distance(table: PeerTable, ready: ReadyStart | None, sid: int, stamp: int, rho: float,
                    now: int | None) -> int:
    """One peer distance (its 32-bit UTC stamp unwrapped against our UTC `now`) into the table; 1 if newest."""
    if ready is not None:
        ready.note_peer(sid, stamp)
    return table.update(sid, stamp if now is None else unwrap_ms(stamp, now), rho, now_ms=-1 if now is None else now)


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


_STAMP_VALUE = struct.Struct("<If")  # NAMED_VALUE_FLOAT's payload begins time_boot_ms (uint32), value (float)
_RHO = RHO_NAME.encode()
_NVF_ID = MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
_NVF_EXTRA = bytes([MAV.MAVLink_named_value_float_message.crc_extra])
_NAME_AT = wire.HEADER_LEN_V2 + _STAMP_VALUE.size  # where the name starts in the frame


def decode_distances(datagram: bytes) -> list[tuple[int, int, float]] | None:
    """(sender, stamp_ms, rho) of every frame of a peer datagram when each is a well-formed "rho" distance with
    a good CRC (what a radio datagram of N-1 peers' frames is, every tick); None for anything else, which then
    takes the codec's robust path and its counters. The same values `decode_distance` reads from pymavlink's
    message, at a fraction of the cost: a frame's bytes, its CRC and one struct unpack."""
    frames = wire.strict_v2(datagram)
    if not frames:
        return None
    out = []
    crc16, unpack, name_at = wire.crc16, _STAMP_VALUE.unpack_from, _NAME_AT
    for mid, f, raw in frames:
        end = wire.HEADER_LEN_V2 + raw[wire.RAW_LEN]  # payload: time_boot_ms, value, name (the name last)
        if (mid != _NVF_ID or end < name_at or crc16(f[1:end] + _NVF_EXTRA) != f[end] | f[end + 1] << 8
                or f[name_at:end].split(b"\x00", 1)[0] != _RHO):
            return None
        stamp_ms, rho_m = unpack(f, wire.HEADER_LEN_V2)
        out.append((raw[wire.RAW_SYSID], stamp_ms, rho_m))
    return out
