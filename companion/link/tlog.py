"""Standard tlog writer and tolerant reader: each record is an 8-byte big-endian microsecond stamp + one raw frame.

Writer: stamps are wall-clock microseconds, forced strictly increasing. Buffered data reaches the OS at least
every `flush_interval_s` (default 50 ms) of wall time even when the writer is idle: a single background thread
per process flushes every open writer, so a process killed with SIGKILL loses at most ~that much. `close()`
(called by the shells on SIGINT/SIGTERM) flushes, fsyncs and closes.

Reader: MAVLink 2 and MAVLink 1 records; each record of a known message must pass its CRC. Anything else (a cut
last record, garbage, a corrupt frame) is skipped and counted, resynchronising on the next valid record.
"""

from __future__ import annotations

import os
import struct
import threading
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

from companion.link import frame as wire

_STAMP = struct.Struct(">Q")
_PACK_STAMP = _STAMP.pack
_EPOCH_2001_US = 978_307_200_000_000
_EPOCH_2100_US = 4_102_444_800_000_000
_DAY_US = 86_400_000_000


class _Flusher:
    """One daemon thread per process that flushes every live TlogWriter at a fixed wall-clock period."""

    def __init__(self) -> None:
        self._writers: weakref.WeakSet[TlogWriter] = weakref.WeakSet()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._period_s = 0.05

    def add(self, w: TlogWriter) -> None:
        """Register a writer (starting the thread on first use)."""
        with self._lock:
            self._writers.add(w)
            self._period_s = min(self._period_s, w.flush_interval_s)
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="tlog-flusher", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        while True:
            time.sleep(self._period_s)
            with self._lock:
                writers = list(self._writers)
            for w in writers:
                w.flush_if_dirty()


_FLUSHER = _Flusher()


class TlogWriter:
    """Append-only tlog file; call `write(frame)` for every frame sent or received on a link."""

    def __init__(self, path: str | Path, flush_interval_s: float = 0.05) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "ab", buffering=1 << 16)
        self._lock = threading.Lock()
        self._last_us = 0
        self.flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._dirty = False
        self.records = 0
        _FLUSHER.add(self)

    def write(self, frame: bytes, stamp_us: int | None = None) -> None:
        """Record one frame with the wall-clock time (or `stamp_us`), keeping stamps strictly increasing."""
        with self._lock:
            if self._f.closed:
                return
            us = int(time.time() * 1e6) if stamp_us is None else stamp_us
            if us <= self._last_us:
                us = self._last_us + 1
            self._last_us = us
            self._f.write(_STAMP.pack(us) + frame)
            self._recorded(1)

    def write_all(self, frames: list[bytes]) -> None:
        """Record several frames that crossed the link together (one datagram, one send): one clock reading,
        one lock, one buffered write; the stamps stay strictly increasing (+1 us per frame after the first)."""
        n = len(frames)
        if not n:
            return
        with self._lock:
            if self._f.closed:
                return
            us = int(time.time() * 1e6)
            if us <= self._last_us:
                us = self._last_us + 1
            if n == 1:
                self._f.write(_PACK_STAMP(us) + frames[0])
            else:
                self._f.write(b"".join([_PACK_STAMP(us + i) + fr for i, fr in enumerate(frames)]))
            self._last_us = us + n - 1
            self._recorded(n)

    def _recorded(self, n: int) -> None:
        """Bookkeeping after `n` records went into the buffer (lock held): flush once a period has passed."""
        self._dirty = True
        self.records += n
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval_s:
            self._flush_locked(now)

    def _flush_locked(self, now: float | None = None) -> None:
        if not self._f.closed:
            if self._dirty:
                self._f.flush()
                self._dirty = False
            self._last_flush = time.monotonic() if now is None else now

    def flush(self, now: float | None = None) -> None:
        """Push buffered records to the OS (survives the death of this process)."""
        with self._lock:
            self._flush_locked(now)

    def flush_if_dirty(self) -> None:
        """Flush if records are buffered (the background flusher's call); never raises."""
        if not self._dirty:
            return
        try:
            self.flush()
        except (OSError, ValueError):
            pass

    @property
    def closed(self) -> bool:
        """True once `close()` ran."""
        return self._f.closed

    def close(self) -> None:
        """Flush, fsync and close; safe to call twice."""
        with self._lock:
            if not self._f.closed:
                self._f.flush()
                try:
                    os.fsync(self._f.fileno())
                except OSError:
                    pass
                self._f.close()


@dataclass
class TlogScan:
    """What a tolerant read of one tlog found."""

    records: list[tuple[int, bytes]] = field(default_factory=list)
    size: int = 0
    skipped: int = 0  # bytes not part of any valid record
    tail: int = 0  # bytes of an incomplete last record (the log was cut mid-frame), part of `skipped`
    mavlink1: int = 0  # records holding MAVLink 1 frames
    unknown: int = 0  # records whose message id the common dialect does not know (CRC unchecked)
    first_bad_offset: int | None = None

    def problem(self) -> str | None:
        """One line describing why the log is unusable or imperfect, or None for a clean log."""
        if self.size == 0:
            return "empty log (0 bytes)"
        if not self.records:
            return f"no MAVLink records found ({self.skipped} of {self.size} bytes unreadable)"
        parts = []
        if self.tail:
            parts.append(f"cut mid-record: last {self.tail} bytes incomplete")
        if self.skipped - self.tail:
            parts.append(f"{self.skipped - self.tail} unreadable bytes skipped (first at offset "
                         f"{self.first_bad_offset})")
        if self.mavlink1:
            parts.append(f"{self.mavlink1} MAVLink 1 records")
        if self.unknown:
            parts.append(f"{self.unknown} records of messages unknown to the common dialect")
        return "; ".join(parts) or None


def scan_bytes(data: bytes) -> TlogScan:
    """Tolerant parse of tlog bytes (see `scan_tlog`)."""
    scan = TlogScan(size=len(data))
    i, n = 0, len(data)
    last_us: int | None = None
    bad_from: int | None = None  # start of the current run of unreadable bytes

    def mark_bad(at: int) -> None:
        if scan.first_bad_offset is None:
            scan.first_bad_offset = at

    while i < n:
        ok = False
        length = wire.length_at(data, i + 8) if i + 8 + wire.MIN_LEN_V1 <= n else None
        if length is not None:
            if i + 8 + length <= n:
                us = _STAMP.unpack_from(data, i)[0]
                frame = data[i + 8:i + 8 + length]
                hdr = wire.header(frame)
                crc = wire.crc_ok(frame)
                if hdr.incompat_flags & ~wire.INCOMPAT_SIGNED:
                    ok = False  # an incompatibility flag no receiver knows: not a MAVLink 2 frame we can use
                elif crc is None:  # unknown message (another dialect): only the stamp can vouch for it
                    if last_us is not None:
                        ok = abs(us - last_us) < _DAY_US
                    else:
                        ok = hdr.version == 2 and _EPOCH_2001_US <= us < _EPOCH_2100_US
                else:
                    ok = crc
                if ok:
                    if bad_from is not None:
                        scan.skipped += i - bad_from
                        bad_from = None
                    scan.records.append((us, frame))
                    scan.mavlink1 += hdr.version == 1
                    scan.unknown += crc is None
                    last_us = us
                    i += 8 + length
                    continue
        if bad_from is None:
            bad_from = i
            mark_bad(i)
        # jump to the next position whose byte 8 further on is a MAVLink start byte
        m = wire.START_RE.search(data, i + 9)
        i = n if m is None else m.start() - 8
    if bad_from is not None:
        scan.skipped += n - bad_from
        # an incomplete last record: the unreadable run starts with a record that runs past the end
        j = bad_from + 8
        if j < n and data[j] in wire.START_BYTES:
            length = wire.length_at(data, j)
            if length is None or j + length > n:
                scan.tail = n - bad_from
    return scan


def scan_tlog(path: str | Path) -> TlogScan:
    """Tolerant read of a tlog file: valid records in order plus counts of what was skipped and why."""
    return scan_bytes(Path(path).read_bytes())


def read_tlog(path: str | Path) -> tuple[list[tuple[int, bytes]], int]:
    """Records (stamp_us, frame) of a tlog, and the number of bytes skipped as unreadable.

    A log cut mid-frame (a killed writer) is read up to the cut; garbage between records is skipped by
    resynchronising on the next record that is a valid MAVLink frame (CRC checked for known messages).
    """
    scan = scan_tlog(path)
    return scan.records, scan.skipped
