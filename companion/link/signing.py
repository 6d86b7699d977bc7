"""MAVLink 2 message signing: key files, a monotonic signing clock that survives restarts, and a verifier.

Signature = first 6 bytes of SHA-256(secret_key + frame up to and including link_id and the 48-bit time stamp);
the time stamp counts 10 us units since 2015-01-01 UTC. The verifier checks the signature *before* it records
a stream's time stamp (pymavlink records it first, so one forged frame with a far-future stamp would lock the
genuine stream out), rejects replays (a stamp not newer than the stream's last), rejects new streams whose stamp
is more than a minute old, and lets through unsigned only the messages PX4 accepts unsigned.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
import time
from pathlib import Path

EPOCH_2015_S = 1420070400
STAMP_PER_S = 100_000
NEW_STREAM_MAX_AGE = 60 * STAMP_PER_S
# PX4 accepts these unsigned even with signing on: HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION
UNSIGNED_ALLOWED = frozenset({0, 109, 246, 247})
SIGNED_FLAG = 0x01
SIG_LEN = 13


class KeyError_(ValueError):
    """A key file problem, as one line."""


def keygen(path: str | Path) -> Path:
    """Write a new random 32-byte key as 64 hex characters, readable by the owner only; never overwrites."""
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return p


def load_key(path: str | Path) -> bytes:
    """The 32-byte secret of a key file (64 hex characters, or 32 raw bytes); refuses files others can read."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        raw = p.read_bytes()
    except OSError as exc:
        raise KeyError_(f"key file {p}: cannot read: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyError_(f"key file {p}: readable by others (mode {stat.S_IMODE(mode):o}); chmod 600 it")
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    if len(raw) == 32:
        return raw
    raise KeyError_(f"key file {p}: expected 64 hex characters or 32 raw bytes, got {len(raw)} bytes")


def wall_stamp(now_s: float | None = None) -> int:
    """The signing clock of the wall time: 10 us units since 2015-01-01 UTC."""
    return int(((time.time() if now_s is None else now_s) - EPOCH_2015_S) * STAMP_PER_S)


class Signer:
    """Outgoing time stamps: strictly increasing, never behind the wall clock, persisted so a restart (even
    with a clock that stepped back) never reuses a stamp the receivers have already seen."""

    def __init__(self, key: bytes, link_id: int = 0, state_file: Path | None = None) -> None:
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        self.key = key
        self.link_id = link_id
        self.state_file = state_file
        self._last = 0
        if state_file is not None:
            try:
                self._last = int(state_file.read_text().strip() or 0)
            except (OSError, ValueError):
                self._last = 0
        self._saved_at = 0.0

    def next_stamp(self) -> int:
        self._last = max(self._last + 1, wall_stamp())
        if self.state_file is not None and time.monotonic() - self._saved_at > 1.0:
            self.save()
        return self._last

    def save(self) -> None:
        if self.state_file is None:
            return
        self._saved_at = time.monotonic()
        tmp = self.state_file.with_suffix(self.state_file.suffix + ".tmp")
        try:
            tmp.write_text(str(self._last + 10 * STAMP_PER_S))  # margin: stamps used until the next save
            tmp.replace(self.state_file)
        except OSError:
            pass


class Verifier:
    """Checks incoming frames; `check(frame)` returns None to accept or the reason to drop."""

    def __init__(self, key: bytes, unsigned_allowed: frozenset[int] = UNSIGNED_ALLOWED) -> None:
        self.key = key
        self.unsigned_allowed = unsigned_allowed
        self.streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes, now_s: float | None = None) -> str | None:
        if len(frame) < 12 or frame[0] != 0xFD:
            return "not_mavlink2"
        msg_id = int.from_bytes(frame[7:10], "little")
        if not frame[2] & SIGNED_FLAG:
            return None if msg_id in self.unsigned_allowed else "unsigned"
        if len(frame) < 12 + frame[1] + SIG_LEN:
            return "bad_signature"
        body, sig = frame[:-6], frame[-6:]
        if hashlib.sha256(self.key + body).digest()[:6] != sig:
            return "bad_signature"
        link_id = frame[-13]
        stamp = int.from_bytes(frame[-12:-6], "little")
        key = (frame[5], frame[6], link_id)
        held = self.streams.get(key)
        if held is not None:
            if stamp <= held:
                return "replayed"
        elif stamp + NEW_STREAM_MAX_AGE < wall_stamp(now_s):
            return "replayed"
        self.streams[key] = stamp  # only after the signature proved the frame genuine
        return None
