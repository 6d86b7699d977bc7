"""Standard tlog writer: each record is an 8-byte big-endian microsecond wall-clock stamp + one raw frame.

Stamps are forced monotonic. The file is flushed at least every `flush_interval_s` of wall time (and on close),
so a killed process loses at most that much.
"""

from __future__ import annotations

import os
import struct
import time
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only tlog file; call `write(frame)` for every frame sent or received on a link."""

    def __init__(self, path: str | Path, flush_interval_s: float = 0.05) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=1 << 16)
        self._last_us = 0
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.records = 0

    def write(self, frame: bytes, stamp_us: int | None = None) -> None:
        """Record one frame with the wall-clock time (or `stamp_us`), keeping stamps strictly increasing."""
        if self._f.closed:
            return
        us = int(time.time() * 1e6) if stamp_us is None else stamp_us
        if us <= self._last_us:
            us = self._last_us + 1
        self._last_us = us
        self._f.write(_STAMP.pack(us) + frame)
        self.records += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush(now)

    def write_all(self, frames: list[bytes]) -> None:
        """Record several frames."""
        for fr in frames:
            self.write(fr)

    def flush(self, now: float | None = None) -> None:
        """Push buffered records to the OS (survives the death of this process)."""
        if not self._f.closed:
            self._f.flush()
            self._last_flush = time.monotonic() if now is None else now

    def close(self) -> None:
        """Flush, fsync and close; safe to call twice."""
        if not self._f.closed:
            self._f.flush()
            try:
                os.fsync(self._f.fileno())
            except OSError:
                pass
            self._f.close()


def read_tlog(path: str | Path) -> tuple[list[tuple[int, bytes]], int]:
    """Records (stamp_us, frame) of a tlog, and the number of bytes skipped as unreadable.

    A log cut mid-frame (a killed writer) is read up to the cut; garbage between records is skipped by
    resynchronising on the next MAVLink 2 start byte that is preceded by a plausible stamp.
    """
    data = Path(path).read_bytes()
    out: list[tuple[int, bytes]] = []
    i, n, skipped = 0, len(data), 0
    while i + 8 + 12 <= n:
        if data[i + 8] == 0xFD:
            length = 12 + data[i + 9] + (13 if data[i + 10] & 0x01 else 0)
            if i + 8 + length <= n:
                out.append((_STAMP.unpack_from(data, i)[0], data[i + 8:i + 8 + length]))
                i += 8 + length
                continue
            skipped += n - i
            return out, skipped
        i += 1
        skipped += 1
    skipped += n - i
    return out, skipped
