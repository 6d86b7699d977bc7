"""MAVLink 2 message signing: the signing clock and the verifier. Pure: the UTC clock is injected (a callable
returning seconds since the Unix epoch), key files and the persisted clock live in `keys.py`.

Signature = first 6 bytes of SHA-256(secret_key + frame up to and including link_id and the 48-bit time stamp);
the time stamp counts 10 us units since 2015-01-01 UTC. The verifier checks the signature *before* it records
a stream's time stamp (pymavlink records it first, so one forged frame with a far-future stamp would lock the
genuine stream out), rejects replays (a stamp not newer than the stream's last), rejects new streams whose stamp
is more than a minute old, and lets through unsigned only the messages it is told to (PX4 accepts HEARTBEAT,
RADIO_STATUS, ADSB_VEHICLE and COLLISION unsigned; our own endpoints accept none, see `Codec`). With a
`first_stamp` (the run's first signing stamp, set by the launcher) a stream of one of the `fleet_ids` that begins
before it is a replay of an earlier run: every sender of this run signs from that stamp on.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable

from companion.link import frame as wire

EPOCH_2015_S = 1420070400
STAMP_PER_S = 100_000
NEW_STREAM_MAX_AGE = 60 * STAMP_PER_S
# PX4 accepts these unsigned even with signing on: HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION
UNSIGNED_ALLOWED = frozenset({0, 109, 246, 247})
UtcClock = Callable[[], float]  # seconds since the Unix epoch


def wall_stamp(now_utc_s: float) -> int:
    """The signing clock at a UTC time: 10 us units since 2015-01-01 UTC."""
    return int((now_utc_s - EPOCH_2015_S) * STAMP_PER_S)


class Signer:
    """Outgoing time stamps: strictly increasing and never behind the UTC clock. `last_stamp` is the newest
    stamp used; the shell persists it (keys.StampStore) so a restart, even with a clock that stepped back, never
    reuses a stamp the receivers have already seen."""

    def __init__(self, key: bytes, clock: UtcClock, link_id: int = 0, last_stamp: int = 0) -> None:
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        self.key = key
        self.clock = clock
        self.link_id = link_id
        self.last_stamp = last_stamp

    def next_stamp(self) -> int:
        self.last_stamp = max(self.last_stamp + 1, wall_stamp(self.clock()))
        return self.last_stamp


class Verifier:
    """Checks incoming frames; `check(frame)` returns None to accept or the reason to drop. `clock` (UTC) judges
    the age of a new stream's first stamp."""

    def __init__(self, key: bytes, clock: UtcClock, unsigned_allowed: frozenset[int] = UNSIGNED_ALLOWED, *,
                 first_stamp: int = 0, fleet_ids: frozenset[int] = frozenset()) -> None:
        self.key = key
        self.clock = clock
        self.unsigned_allowed = unsigned_allowed
        self.first_stamp = first_stamp
        self.fleet_ids = fleet_ids
        self.streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes) -> str | None:
        if not wire.is_v2(frame):
            return "not_mavlink2"
        if not frame[2] & wire.INCOMPAT_SIGNED:
            return None if wire.msg_id(frame) in self.unsigned_allowed else "unsigned"
        sig = wire.signature(frame)
        if sig is None or hashlib.sha256(self.key + wire.signed_part(frame)).digest()[:6] != sig.signature:
            return "bad_signature"
        key = (*wire.sender(frame), sig.link_id)
        held = self.streams.get(key)
        if held is not None:
            if sig.stamp <= held:
                return "replayed"
        elif sig.stamp + NEW_STREAM_MAX_AGE < wall_stamp(self.clock()):
            return "replayed"
        elif sig.stamp < self.first_stamp and key[0] in self.fleet_ids:
            return "replayed"  # signed before this run began: recorded in an earlier one
        self.streams[key] = sig.stamp  # only after the signature proved the frame genuine
        return None
