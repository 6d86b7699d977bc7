"""`rendezvous replay TLOG --to URL`: re-send a tlog's frames at their flight's pace times `--speed`.

One frame per datagram. `udpout://H:P` sends to a ground station listening on P; `udpin://H:P` binds P and sends
to whoever has talked to it (first waits, bounded, for someone to talk). A link log holds both directions:
`--from 1:1` keeps what vehicle 1 sent (MAVProxy otherwise also takes the companion's heartbeat, base_mode 0, for
the vehicle's and misses ARMED). `--pace sim` paces by the messages' time_boot_ms (simulation time; a frame
without it, e.g. HEARTBEAT, goes at the time of the latest stamped frame before it), `--pace wall` by the tlog
stamps (the recorded wall clock). `auto` (default): sim for a lockstep run's log (whose wall stamps run at the
lockstep pace, ~10x faster than the flight), wall otherwise; see `choose_pace`.

Exit codes: 0 success; 2 unusable input (one line on stderr, never a traceback); 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import select
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.link import frame as wire
from mission.replay.pace import LOCKSTEP_RATIO, PACES, Records, choose_pace, sim_schedule, time_boot_ms, wall_schedule
from mission.stack.rundir import InputError, scan_log
from mission.stack.signals import StopOnSignal

# the pace functions are re-exported: `replay` is where a reader looks for them
__all__ = ["InputError", "choose_pace", "frame_header", "replay", "sim_schedule", "time_boot_ms", "wall_schedule"]

Address = tuple[str, int]
FORGET_TALKER_S = 10.0  # udpin: stop sending to an address not heard from for this long
POLL_S = 0.05  # longest sleep between checks for Ctrl-C and incoming datagrams


def frame_header(frame: bytes) -> tuple[int, int, int]:
    """(system id, component id, message id) of a raw MAVLink 1 or 2 frame."""
    return (*wire.sender(frame), wire.msg_id(frame))


@dataclass
class ReplayStats:
    """What a replay sent."""

    frames: int = 0
    log_span_s: float = 0.0  # of the schedule: simulation seconds (sim pace) or recorded wall seconds
    wall_s: float = 0.0
    interrupted: bool = False
    targets: list[Address] = field(default_factory=list)
    max_late_s: float = 0.0  # the latest any frame went out after its due time (this process's clock)


# --------------------------------------------------------------------------------------------------- sending
def _parse_url(url: str) -> tuple[str, str, int]:
    """(kind, host, port) of `--to`; a bad URL is an InputError naming `--to`."""
    from companion.app import parse_url

    try:
        return parse_url(url)
    except ValueError as exc:
        raise InputError(str(exc).replace("vehicle URL", "--to")) from None


class _Link:
    """The replay's UDP socket and its targets: the fixed address (udpout) or whoever talked lately (udpin)."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.kind, self.host, self.port = _parse_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.heard: dict[Address, float] = {}  # address -> monotonic time it was last heard
        self.fixed: list[Address] = [(self.host, self.port)] if self.kind == "udpout" else []

    def open(self) -> None:
        """Bind (udpin) and go non-blocking; a port that cannot be bound is an InputError."""
        if self.kind == "udpin":
            try:
                self.sock.bind((self.host, self.port))
            except OSError as exc:
                raise InputError(f"--to {self.url}: cannot bind UDP {self.host}:{self.port}: {exc.strerror}") from None
        self.sock.setblocking(False)

    def describe(self) -> str:
        """Where the frames go, for the announcement."""
        if self.kind == "udpin":
            h, p = self.sock.getsockname()
            return f"listening on udp {h}:{p}"
        return f"sending to udp {self.host}:{self.port}"

    def drain(self, now_mono_s: float) -> None:
        """Note who has sent us something (the datagrams themselves are dropped)."""
        for _ in range(256):
            try:
                _, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            self.heard[addr] = now_mono_s

    def idle(self, for_s: float) -> None:
        """Wait up to `for_s` (at most POLL_S) for a datagram, and note its sender."""
        select.select([self.sock], [], [], min(for_s, POLL_S))
        self.drain(time.monotonic())

    def wait_for_talker(self, wait_s: float, stop: StopOnSignal) -> None:
        """udpin: wait until someone talks to us; nobody within `wait_s` is an InputError."""
        deadline = time.monotonic() + wait_s
        while not self.heard and not stop.stopped:
            left_s = deadline - time.monotonic()
            if left_s <= 0:
                raise InputError(f"--to {self.url}: nobody sent anything within {wait_s:g} s")
            self.idle(left_s)

    def send(self, frame: bytes, now_mono_s: float) -> list[Address]:
        """Send one frame to every current target; returns them."""
        for a in [a for a, t in self.heard.items() if now_mono_s - t > FORGET_TALKER_S]:
            del self.heard[a]
        targets = list(dict.fromkeys(self.fixed + list(self.heard)))
        for a in targets:
            try:
                self.sock.sendto(frame, a)
            except OSError:
                pass  # e.g. ECONNREFUSED while the ground station starts: keep going
        return targets


def _wait_due(link: _Link, due_s: float, t0_s: float, max_duration_s: float | None, stop: StopOnSignal) -> bool:
    """Idle until monotonic time `due_s`; False if stopped first (a signal, or `max_duration_s` reached)."""
    while not stop.stopped:
        now_s = time.monotonic()
        if max_duration_s is not None and now_s - t0_s >= max_duration_s:
            stop.stopped = True
            break
        if now_s >= due_s:
            return True
        link.idle(due_s - now_s)
    return False


def _send_all(link: _Link, records: Records, schedule: list[float], speed: float, max_duration_s: float | None,
              stop: StopOnSignal, stats: ReplayStats) -> None:
    """Send every record at its scheduled time / speed (monotonic clock); a late frame goes at once."""
    t0_s = time.monotonic()
    stats.log_span_s = schedule[-1]
    for (_, frame), at_s in zip(records, schedule, strict=True):
        due_s = t0_s + at_s / speed
        if not _wait_due(link, due_s, t0_s, max_duration_s, stop):
            stats.interrupted = max_duration_s is None or time.monotonic() - t0_s < max_duration_s
            break
        now_s = time.monotonic()
        stats.max_late_s = max(stats.max_late_s, now_s - due_s)
        stats.targets = link.send(frame, now_s)
        stats.frames += 1
    stats.wall_s = time.monotonic() - t0_s


def replay(records: Records, url: str, *, speed: float = 1.0, wait_s: float = 30.0,
           max_duration_s: float | None = None, announce: Callable[[str], Any] | None = None,
           schedule: list[float] | None = None) -> ReplayStats:
    """Send `records` to `url` at `schedule` / speed (seconds after the start; default: the tlog stamps); stops on
    SIGINT/SIGTERM or `max_duration_s`. A late frame goes at once, so lateness never accumulates."""
    if schedule is None:
        schedule = wall_schedule(records)
    if len(schedule) != len(records):
        raise ValueError("one schedule entry per record")
    link = _Link(url)
    stats = ReplayStats()
    try:
        link.open()
        if announce:
            announce(f"replay: {len(records)} frames, {link.describe()}, speed x{speed:g}")
        with StopOnSignal() as stop:
            if link.kind == "udpin":
                link.wait_for_talker(wait_s, stop)
            if records:
                _send_all(link, records, schedule, speed, max_duration_s, stop, stats)
    finally:
        link.sock.close()
    return stats


# ------------------------------------------------------------------------------------------------------ CLI
def _from_sender(records: Records, sender: str, path: Path) -> Records:
    """`--from SYSID[:COMPID]`: only the frames that system (component) sent."""
    sysid, _, compid = sender.partition(":")
    if not sysid.isdigit() or (compid and not compid.isdigit()):
        raise InputError(f"--from {sender!r}: expected SYSID or SYSID:COMPID")
    want_sys, want_comp = int(sysid), int(compid) if compid else None
    kept = [(us, f) for us, f in records
            if wire.sender(f)[0] == want_sys and want_comp in (None, wire.sender(f)[1])]
    if not kept:
        raise InputError(f"{path}: no frames from {sender}")
    return kept


def cmd_replay(args: argparse.Namespace) -> int:
    """`rendezvous replay`."""
    if not args.speed > 0 or not math.isfinite(args.speed):
        print(f"error: --speed: must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    try:
        _parse_url(args.to)
        warnings: list[str] = []
        path = Path(args.tlog)
        if not path.is_file():
            raise InputError(f"{path}: no such file")
        scan = scan_log(path, warnings)
        if not scan.records:
            raise InputError(f"{path}: {scan.problem()}")
        records = _from_sender(scan.records, args.sender, path) if args.sender else scan.records
        pace, schedule, why = choose_pace(args.pace, records, path)
        for w in warnings:
            print(f"warning: {w}", file=sys.stderr)
        stats = replay(records, args.to, speed=args.speed, wait_s=args.wait, max_duration_s=args.max_duration,
                       announce=lambda s: print(f"{s}, {pace} pace: {why}", file=sys.stderr, flush=True),
                       schedule=schedule)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    what = "interrupted after" if stats.interrupted else "replayed"
    span = "simulation" if pace == "sim" else "recorded wall"
    print(f"{what} {stats.frames} of {len(records)} frames ({stats.log_span_s:.2f} s of {span} time) in "
          f"{stats.wall_s:.2f} s, at most {stats.max_late_s * 1e3:.1f} ms late"
          + (f", skipped {scan.skipped} unreadable bytes" if scan.skipped else ""), flush=True)
    return 130 if stats.interrupted else 0


def _positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def add_replay_parser(sub: argparse._SubParsersAction) -> None:
    """Register `replay`."""
    p = sub.add_parser("replay", help="re-stream a tlog to a ground station / MAVSDK at its flight's pace")
    p.add_argument("tlog", type=Path)
    p.add_argument("--to", required=True, help="udpout://HOST:PORT (send to) or udpin://HOST:PORT (bind, answer)")
    p.add_argument("--speed", type=_positive_float, default=1.0, help="pace factor (2 = twice as fast)")
    p.add_argument("--pace", choices=PACES, default="auto",
                   help="sim: by the messages' time_boot_ms; wall: by the tlog stamps (the recorded wall clock); "
                        "auto: sim for a lockstep run (RUN_DIR/mission.toml, else time_boot_ms running faster "
                        f"than {LOCKSTEP_RATIO:g}x the stamps), wall otherwise")
    p.add_argument("--wait", type=_positive_float, default=30.0,
                   help="udpin: seconds to wait for someone to talk first")
    p.add_argument("--max-duration", type=_positive_float, help="stop after this many wall seconds")
    p.add_argument("--from", dest="sender", metavar="SYSID[:COMPID]",
                   help="only frames sent by this system (component), e.g. 1:1 = what vehicle 1 sent; a ground "
                        "station then sees just the vehicle, as on its own link")
    p.set_defaults(func=cmd_replay)
