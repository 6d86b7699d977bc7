"""Signing key files and the persisted signing clock: the file side of `signing.py` (I/O)."""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from companion.link.signing import STAMP_PER_S, Signer, wall_stamp


class KeyFileError(ValueError):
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
        raise KeyFileError(f"key file {p}: cannot read: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"key file {p}: readable by others (mode {stat.S_IMODE(mode):o}); chmod 600 it")
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    if len(raw) == 32:
        return raw
    raise KeyFileError(f"key file {p}: expected 64 hex characters or 32 raw bytes, got {len(raw)} bytes")


class StampStore:
    """The signing clock's newest stamp, persisted next to the key: read once at start, written by the shell
    about once a second and at exit, with a margin that covers the stamps used until the next write."""

    MARGIN = 10 * STAMP_PER_S

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> int:
        """The stamp to continue after (0 if the file is missing or unreadable)."""
        try:
            return int(self.path.read_text().strip() or 0)
        except (OSError, ValueError):
            return 0

    def save(self, last_stamp: int) -> None:
        self.write(last_stamp + self.MARGIN)

    def write(self, stamp: int) -> None:
        """Persist exactly `stamp`: the signer restored from it signs after it."""
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        try:
            tmp.write_text(str(stamp))
            tmp.replace(self.path)
        except OSError:
            pass


def align_stamps(paths: list[Path], now_utc_s: float) -> int:
    """Start every signer of a run at one stamp: the newest of the stores and of the clock, written to each store;
    returns it. Every frame this run signs is newer, every frame an earlier run signed is older (each earlier
    stamp is below its own store), so receivers told this stamp drop the earlier run's frames as replays."""
    stores = [StampStore(p) for p in paths]
    first = max([wall_stamp(now_utc_s), *(s.load() for s in stores)])
    for s in stores:
        s.write(first)
    return first


class SigningClocks:
    """The shell's side of the signing clocks of some codecs: restore each from its stamp file at start, write
    it back about once a second (`tick`) and at exit (`save`)."""

    def __init__(self, pairs: list[tuple[Signer, Path]], period_s: float = 1.0) -> None:
        self._pairs = [(signer, StampStore(path)) for signer, path in pairs]
        self.period_s = period_s
        self._next_s = -1.0
        for signer, store in self._pairs:
            signer.last_stamp = max(signer.last_stamp, store.load())

    def tick(self, now_s: float) -> None:
        if self._pairs and now_s >= self._next_s:
            self._next_s = now_s + self.period_s
            self.save()

    def save(self) -> None:
        for signer, store in self._pairs:
            store.save(signer.last_stamp)
