"""Using a run's logs alone: `report` (metrics + plots), `replay` (re-stream a tlog), `verify` (re-run the control).

report  RUN_DIR_OR_TLOGS   recompute metrics.json and the plots from tlogs, no simulator. Positions from
                           `sitl_v{id}.tlog` (else `companion_v{id}_vehicle.tlog`, else any given tlog holding the
                           vehicle's LOCAL_POSITION_NED), K_r from `companion_v{id}_monitor.tlog`: the same functions
                           as `rendezvous run`, so on a run directory the numbers are identical.
replay  TLOG --to URL      re-send a tlog's frames at their pace times `--speed`, one frame per datagram.
                           `udpout://H:P` sends to a ground station listening on P; `udpin://H:P` binds P and sends
                           to whoever has talked to it (first waits, bounded, for someone to talk). A link log holds
                           both directions: `--from 1:1` keeps what vehicle 1 sent (MAVProxy otherwise also takes
                           the companion's heartbeat, base_mode 0, for the vehicle's and misses ARMED).
                           `--pace sim` paces by the messages' time_boot_ms (simulation time; a frame without it,
                           e.g. HEARTBEAT, goes at the time of the latest stamped frame before it), `--pace wall` by
                           the tlog stamps (the recorded wall clock). `auto` (default): sim for a lockstep run's log
                           (whose wall stamps run at the lockstep pace, ~10x faster than the flight), wall otherwise;
                           see `choose_pace`.
verify  RUN_DIR            per companion: merge its vehicle-link and peer-link tlogs by stamp (= its wall-clock
                           order), feed every received frame to a fresh `Companion` core built from the run's
                           mission.toml, poll where it sent a setpoint (now_wall = that record's stamp), and compare
                           the SET_ATTITUDE_TARGET it produces with the recorded one, in order: payload bytes must be
                           equal for a lockstep run; otherwise time_boot_ms equal and q, thrust within `--tolerance`.

Exit codes: 0 success; 1 a divergence (verify) or not every UAV arrived (report); 2 unusable input (one line on
stderr, never a traceback); 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import select
import signal
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.link import frame as wire
from companion.link.codec import MAV, Codec
from companion.link.tlog import TlogScan, scan_tlog

from . import metrics as mx
from .spec import Mission, MissionError, load

COMPANION_COMPONENT = MAV.MAV_COMP_ID_ONBOARD_COMPUTER
REALTIME_TOLERANCE = 1e-3  # default |q_i| and |thrust| tolerance of verify on a non-lockstep run

_SITL = re.compile(r"sitl_v(\d+)\.tlog$")
_COMP = re.compile(r"companion_v(\d+)_(vehicle|peers|monitor)\.tlog$")


class InputError(Exception):
    """Unusable input: printed as one `error:` line, exit code 2."""


# ------------------------------------------------------------------------------------------------ helpers
def frame_header(frame: bytes) -> tuple[int, int, int]:
    """(system id, component id, message id) of a raw MAVLink 1 or 2 frame."""
    return (*wire.sender(frame), wire.msg_id(frame))


frame_payload = wire.payload


def _scan(path: Path, warnings: list[str]) -> TlogScan:
    """Read one tlog; its problems become one warning line each; an unreadable file raises InputError."""
    try:
        scan = scan_tlog(path)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    problem = scan.problem()
    if problem:
        warnings.append(f"{path.name}: {problem}")
    return scan


def _load_mission(mission_file: Path | None, run_dir: Path | None) -> Mission:
    """--mission if given, else RUN_DIR/mission.toml if present, else the embedded paper scenario."""
    path = mission_file
    if path is None and run_dir is not None and (run_dir / "mission.toml").exists():
        path = run_dir / "mission.toml"
    try:
        return load(path)
    except MissionError as exc:
        raise InputError(str(exc)) from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None


def _recorded_protocol(run_dir: Path | None, m: Mission, choice: str) -> bool:
    """The protocol flag: --protocol on/off, else metrics.json's `protocol`, else the mission's."""
    if choice in ("on", "off"):
        return choice == "on"
    if run_dir is not None:
        try:
            value = json.loads((run_dir / "metrics.json").read_text()).get("protocol")
            if isinstance(value, bool):
                return value
        except (OSError, ValueError, AttributeError):
            pass
    return m.protocol


# ------------------------------------------------------------------------------------------------- report
@dataclass
class ReportSources:
    """Which tlog gives each UAV's positions and gains."""

    run_dir: Path | None
    positions: dict[int, Path] = field(default_factory=dict)
    gains: dict[int, Path] = field(default_factory=dict)
    other: list[Path] = field(default_factory=list)


def find_sources(paths: list[Path]) -> ReportSources:
    """Sort RUN_DIR or tlog paths into position and gain sources by their standard names."""
    if not paths:
        raise InputError("no run directory or tlog given")
    files: list[Path] = []
    run_dir: Path | None = None
    for p in paths:
        if p.is_dir():
            run_dir = run_dir or p
            files += sorted(p.glob("*.tlog"))
        elif p.is_file():
            files.append(p)
            run_dir = run_dir or p.parent
        else:
            raise InputError(f"{p}: no such file or directory")
    if not files:
        raise InputError(f"{paths[0]}: no .tlog files")
    src = ReportSources(run_dir)
    vehicle_logs: dict[int, Path] = {}
    for f in files:
        if (mt := _SITL.search(f.name)):
            src.positions[int(mt.group(1))] = f
        elif (mt := _COMP.search(f.name)):
            vid, kind = int(mt.group(1)), mt.group(2)
            if kind == "vehicle":
                vehicle_logs[vid] = f
            elif kind == "monitor":
                src.gains[vid] = f
        else:
            src.other.append(f)
    for vid, f in vehicle_logs.items():
        src.positions.setdefault(vid, f)
    return src


def _position_sysids(path: Path) -> set[int]:
    """System ids that send LOCAL_POSITION_NED in a tlog (for logs without a standard name)."""
    scan = scan_tlog(path)
    return {frame_header(fr)[0] for _, fr in scan.records
            if frame_header(fr)[2] == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED}


def report(paths: list[Path], *, mission_file: Path | None = None, out: Path | None = None,
           protocol: str = "auto", plots: bool = True) -> tuple[dict, list[str]]:
    """Recompute metrics.json (+ plots) from tlogs; returns (metrics, warnings). Raises InputError."""
    src = find_sources(paths)
    m = _load_mission(mission_file, src.run_dir)
    proto = _recorded_protocol(src.run_dir, m, protocol)
    warnings: list[str] = []
    traces: dict[int, mx.Trace] = {}
    skipped = 0
    failures: list[str] = []
    stamps: list[int] = []
    generic: dict[Path, set[int]] = {}
    for v in m.vehicles:
        tr = mx.Trace()
        path = src.positions.get(v.id)
        if path is None:
            for f in src.other:
                if f not in generic:
                    generic[f] = _position_sysids(f)
                if v.id in generic[f]:
                    path = f
                    break
        if path is not None:
            scan = _scan(path, warnings)
            if scan.records:
                stamps += [scan.records[0][0], scan.records[-1][0]]
            skipped += mx.read_positions(path, v.id, m.goal_xy_m, tr)
        if not tr.t_s:
            failures.append(f"UAV {v.id}: no position samples in the logs"
                            + (f" ({path.name})" if path else ""))
        gpath = src.gains.get(v.id)
        if gpath is not None:
            _scan(gpath, warnings)
            skipped += mx.read_gains(gpath, v.id, tr)
        traces[v.id] = tr
    if not any(tr.t_s for tr in traces.values()):
        detail = "; ".join(warnings) if warnings else "no LOCAL_POSITION_NED of the mission's vehicles " + str(m.ids)
        raise InputError(f"{src.run_dir}: nothing to report: {detail}")
    wall = (max(stamps) - min(stamps)) / 1e6 if stamps else None
    result = mx.compute(traces, start_s=m.start_s, radii_m=m.radii_m, protocol=proto, law=m.law, clock=m.clock,
                        mission=m.name, altitudes_m={v.id: v.altitude_m for v in m.vehicles},
                        wall_time_s=wall, failures=failures + [f"log {w}" for w in warnings],
                        skipped_bytes=skipped)
    dest = out or src.run_dir
    assert dest is not None
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "metrics.json").write_text(json.dumps(result, indent=2, allow_nan=False))
    if plots:
        from .plots import plot_run

        title = f"{m.name}: {'protocol' if proto else 'no protocol'} ({m.clock}, from logs)"
        result["plots"] = [str(p) for p in plot_run(traces, m.start_s, m.goal_xy_m, dest, title)]
    return result, warnings


def cmd_report(args: argparse.Namespace) -> int:
    """`rendezvous report`."""
    try:
        res, warnings = report(args.paths, mission_file=args.mission, out=args.out, protocol=args.protocol,
                               plots=not args.no_plots)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(mx.table(res))
    dest = args.out or find_sources(args.paths).run_dir
    print(f"wrote {dest}/metrics.json" + (f" (skipped {res['skipped_bytes']} unreadable log bytes)"
                                          if res["skipped_bytes"] else "")
          + ("" if args.no_plots else ", plots: " + ", ".join(Path(p).name for p in res.get("plots", []))))
    return 0 if res["arrived_all"] else 1


# ------------------------------------------------------------------------------------------------- replay
def _parse_url(url: str) -> tuple[str, str, int]:
    from companion.app import parse_url

    try:
        return parse_url(url)
    except ValueError as exc:
        raise InputError(str(exc).replace("vehicle URL", "--to")) from None


class _Stop:
    """SIGINT/SIGTERM set a flag (restored on exit) so a replay stops between frames."""

    def __init__(self) -> None:
        self.stopped = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Stop:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._on)
        return self

    def _on(self, *_: Any) -> None:
        self.stopped = True

    def __exit__(self, *_: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


PACES = ("auto", "sim", "wall")
CLOCK_JUMP_MS = 1000  # a time_boot_ms this far from the running clock is a jump (restart, gap) or an outlier
LOCKSTEP_RATIO = 1.5  # auto pace without mission.toml: simulation time ran this much faster than the tlog stamps


def _time_boot_ms_fields() -> dict[int, tuple[int, int]]:
    """msgid -> (byte offset of time_boot_ms in the payload, payload size) for every common message that has it."""
    sizes = {"int8_t": 1, "uint8_t": 1, "char": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4,
             "float": 4, "int64_t": 8, "uint64_t": 8, "double": 8}
    out: dict[int, tuple[int, int]] = {}
    for msgid, cls in MAV.mavlink_map.items():
        if "time_boot_ms" not in cls.fieldnames:
            continue
        offset = 0
        for name in cls.ordered_fieldnames:  # wire order
            if name == "time_boot_ms":
                out[msgid] = (offset, cls.unpacker.size)
                break
            k = cls.fieldnames.index(name)
            offset += sizes.get(cls.fieldtypes[k], 1) * max(1, cls.array_lengths[k])
    return out


_TBM = _time_boot_ms_fields()


def time_boot_ms(frame: bytes) -> int | None:
    """The time_boot_ms field of a raw MAVLink 1 or 2 frame, or None if its message has none (HEARTBEAT, ...)."""
    _, _, msgid = frame_header(frame)
    where = _TBM.get(msgid)
    if where is None:
        return None
    offset, size = where
    payload = frame_payload(frame).ljust(size, b"\0")  # MAVLink 2 drops trailing zero bytes
    return int.from_bytes(payload[offset:offset + 4], "little")


def wall_schedule(records: list[tuple[int, bytes]]) -> list[float]:
    """Send time of each record in seconds after the first, at speed 1: the recorded tlog stamps."""
    s0 = records[0][0] if records else 0
    return [(us - s0) / 1e6 for us, _ in records]


def sim_schedule(records: list[tuple[int, bytes]]) -> list[float] | None:
    """Send time of each record in seconds after the first, at speed 1, from simulation time; None if no frame has
    time_boot_ms.

    Simulation time is the running maximum of time_boot_ms (reordered or lagging frames never hold it back);
    a frame without the field, or before the first stamped one, goes with the latest stamped frame before it.
    A value more than CLOCK_JUMP_MS away from the clock counts only if the next stamped frame confirms it
    (within CLOCK_JUMP_MS of it): forward, the flight's time really passed (a gap in the log); backward, the
    vehicle clock restarted and the schedule goes on from where it was. Unconfirmed, it is an outlier (a forged
    or corrupt stamp) and paced like an unstamped frame.
    """
    stamps = [time_boot_ms(f) for _, f in records]
    nxt: list[int | None] = [None] * len(stamps)
    following: int | None = None
    for k in range(len(stamps) - 1, -1, -1):
        nxt[k] = following
        if stamps[k] is not None:
            following = stamps[k]
    if following is None:
        return None
    done_ms = 0  # simulation time of the finished clock segments
    seg_start: int | None = None  # first and highest time_boot_ms of the current segment
    seg_max = 0
    out: list[float] = []
    for t, t_next in zip(stamps, nxt, strict=True):
        if t is not None:
            if seg_start is None:
                seg_start = seg_max = t
            elif abs(t - seg_max) <= CLOCK_JUMP_MS:
                seg_max = max(seg_max, t)
            elif t_next is not None and abs(t_next - t) <= CLOCK_JUMP_MS:  # a jump the next frame confirms
                if t > seg_max:
                    seg_max = t
                else:
                    done_ms += seg_max - seg_start
                    seg_start = seg_max = t
        out.append((done_ms + (seg_max - seg_start if seg_start is not None else 0)) / 1e3)
    return out


def _mission_clock(tlog: Path | None) -> str | None:
    """The `[clock] mode` of the run that wrote `tlog` (its directory's mission.toml), or None if unknown."""
    if tlog is None or not (tlog.parent / "mission.toml").is_file():
        return None
    try:
        return load(tlog.parent / "mission.toml").clock
    except (MissionError, OSError):
        return None


def choose_pace(pace: str, records: list[tuple[int, bytes]], tlog: Path | None = None) -> tuple[str, list[float], str]:
    """("sim" or "wall", the send schedule at speed 1, why) for `--pace` auto / sim / wall.

    auto: sim when the log is from a lockstep run, i.e. mission.toml next to the tlog says `[clock] mode =
    "lockstep"`; without a readable mission.toml, when simulation time spans more than LOCKSTEP_RATIO x the tlog
    stamps (a lockstep run records at ~10x its flight; a real-time run at its --speedup). Wall for everything
    else, and for a log without any time_boot_ms. Raises InputError for `sim` on such a log.
    """
    if pace not in PACES:
        raise InputError(f"--pace {pace!r}: expected one of {', '.join(PACES)}")
    wall = wall_schedule(records)
    if pace == "wall":
        return "wall", wall, "--pace wall"
    sim = sim_schedule(records)
    if sim is None:
        if pace == "sim":
            raise InputError("--pace sim: no frame in the log carries time_boot_ms (use --pace wall)")
        return "wall", wall, "no time_boot_ms in the log"
    if pace == "sim":
        return "sim", sim, "--pace sim"
    clock = _mission_clock(tlog)
    if clock is not None:
        return ("sim", sim, "lockstep run (mission.toml)") if clock == "lockstep" else \
            ("wall", wall, f"{clock} run (mission.toml)")
    ratio = sim[-1] / wall[-1] if wall[-1] > 0 else (math.inf if sim[-1] > 0 else 1.0)
    if ratio > LOCKSTEP_RATIO:
        return "sim", sim, f"simulation time ran {ratio:.1f}x the wall stamps: lockstep"
    return "wall", wall, f"simulation time ran {ratio:.1f}x the wall stamps"


@dataclass
class ReplayStats:
    """What a replay sent."""

    frames: int = 0
    log_span_s: float = 0.0  # of the schedule: simulation seconds (sim pace) or recorded wall seconds
    wall_s: float = 0.0
    interrupted: bool = False
    targets: list[tuple[str, int]] = field(default_factory=list)
    max_late_s: float = 0.0  # the latest any frame went out after its due time (this process's clock)


def replay(records: list[tuple[int, bytes]], url: str, *, speed: float = 1.0, wait_s: float = 30.0,
           max_duration_s: float | None = None, announce: Any = None,
           schedule: list[float] | None = None) -> ReplayStats:
    """Send `records` to `url` at `schedule` / speed (seconds after the start; default: the tlog stamps); stops on
    SIGINT/SIGTERM or `max_duration_s`. A late frame goes at once, so lateness never accumulates."""
    if schedule is None:
        schedule = wall_schedule(records)
    if len(schedule) != len(records):
        raise ValueError("one schedule entry per record")
    kind, host, port = _parse_url(url)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stats = ReplayStats()
    heard: dict[tuple[str, int], float] = {}
    try:
        if kind == "udpin":
            try:
                sock.bind((host, port))
            except OSError as exc:
                raise InputError(f"--to {url}: cannot bind UDP {host}:{port}: {exc.strerror}") from None
        sock.setblocking(False)
        fixed = [(host, port)] if kind == "udpout" else []
        if announce:
            h, p = sock.getsockname()
            announce(f"replay: {len(records)} frames, "
                     + (f"listening on udp {h}:{p}" if kind == "udpin" else f"sending to udp {host}:{port}")
                     + f", speed x{speed:g}")

        def drain(now: float) -> None:
            for _ in range(256):
                try:
                    _, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    continue
                heard[addr] = now

        with _Stop() as stop:
            if kind == "udpin":
                deadline = time.monotonic() + wait_s
                while not heard and not stop.stopped:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise InputError(f"--to {url}: nobody sent anything within {wait_s:g} s")
                    select.select([sock], [], [], min(left, 0.05))
                    drain(time.monotonic())
            if not records:
                return stats
            t0 = time.monotonic()
            stats.log_span_s = schedule[-1]
            for (_, frame), at_s in zip(records, schedule, strict=True):
                due = t0 + at_s / speed
                while not stop.stopped:
                    now = time.monotonic()
                    if max_duration_s is not None and now - t0 >= max_duration_s:
                        stop.stopped = True
                        break
                    if now >= due:
                        break
                    select.select([sock], [], [], min(due - now, 0.05))
                    drain(time.monotonic())
                if stop.stopped:
                    stats.interrupted = max_duration_s is None or time.monotonic() - t0 < max_duration_s
                    break
                now = time.monotonic()
                stats.max_late_s = max(stats.max_late_s, now - due)
                for a in [a for a, t in heard.items() if now - t > 10.0]:
                    del heard[a]
                targets = list(dict.fromkeys(fixed + list(heard)))
                for a in targets:
                    try:
                        sock.sendto(frame, a)
                    except OSError:
                        pass  # e.g. ECONNREFUSED while the ground station starts: keep going
                stats.frames += 1
                stats.targets = targets
            stats.wall_s = time.monotonic() - t0
    finally:
        sock.close()
    return stats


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
        scan = _scan(path, warnings)
        if not scan.records:
            raise InputError(f"{path}: {scan.problem()}")
        records = scan.records
        if args.sender:
            sysid, _, compid = args.sender.partition(":")
            if not sysid.isdigit() or (compid and not compid.isdigit()):
                raise InputError(f"--from {args.sender!r}: expected SYSID or SYSID:COMPID")
            want = (int(sysid), int(compid) if compid else None)
            records = [(us, f) for us, f in records
                       if frame_header(f)[0] == want[0] and want[1] in (None, frame_header(f)[1])]
            if not records:
                raise InputError(f"{path}: no frames from {args.sender}")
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


# ------------------------------------------------------------------------------------------------- verify
@dataclass
class VerifyResult:
    """Outcome of re-running one companion's control core over its logs."""

    vehicle_id: int
    compared: int = 0
    max_diff: float = 0.0
    divergence: str | None = None
    notes: list[str] = field(default_factory=list)

    def line(self, exact: bool) -> str:
        """One summary line."""
        if self.divergence:
            return f"v{self.vehicle_id}: DIVERGED after {self.compared} matching setpoints: {self.divergence}"
        how = "bitwise equal" if exact else f"max |diff| {self.max_diff:.3g}"
        return f"v{self.vehicle_id}: {self.compared} setpoints regenerated ({how})"


def _setpoint_diff(a: Any, b: Any) -> float:
    """Largest absolute difference of the quaternion components and the thrust of two setpoints."""
    return max([abs(x - y) for x, y in zip(a.q, b.q, strict=True)] + [abs(a.thrust - b.thrust)])


def _describe_setpoint(msg: Any) -> str:
    q = ", ".join(f"{x:.9g}" for x in msg.q)
    return f"q=[{q}] thrust={msg.thrust:.9g}"


def _session_of(frame: bytes) -> int | None:
    """custom_mode of a HEARTBEAT frame (the companion's session nonce), or None if it does not decode."""
    msgs = Codec(255, 0).parse(frame)
    return msgs[0].custom_mode if msgs and msgs[0].get_msgId() == MAV.MAVLINK_MSG_ID_HEARTBEAT else None


def verify_companion(m: Mission, vid: int, vehicle_records: list[tuple[int, bytes]],
                     peer_records: list[tuple[int, bytes]], *, protocol: bool,
                     tolerance: float | None = None, peer_wait: bool | None = None) -> VerifyResult:
    """Feed one companion's recorded inputs through a fresh core and compare its setpoints with the recorded ones.

    `tolerance` None: exact (payload bytes equal); otherwise time_boot_ms equal and q, thrust within it.
    `peer_wait` None: the lockstep same-tick wait as the mission's clock implies (False = `--no-peer-wait`).
    """
    from companion.autopilot import Companion

    from .build import companion_config

    cfg = companion_config(m, vid, protocol=protocol, lockstep=peer_wait)
    utc_s = [0.0]  # the recorded wall clock (tlog stamps are UTC): what a signed core's clocks read in the replay
    core = Companion(cfg, clock_utc=lambda: utc_s[0])
    dec = Codec(255, 0)
    session_id: int | None = None  # our HEARTBEAT's custom_mode: a new value = a restarted companion process
    res = VerifyResult(vid)
    merged = sorted([(s, 0, i, fr) for i, (s, fr) in enumerate(vehicle_records)]
                    + [(s, 1, i, fr) for i, (s, fr) in enumerate(peer_records)])
    generated: deque[bytes] = deque()
    start_us = merged[0][0] if merged else 0

    def collect(now_s: float) -> None:
        for dest, fr in core.poll(now_s):
            if dest == "vehicle" and frame_header(fr)[2] == MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
                generated.append(fr)

    stamp = start_us
    try:
        for stamp, link, _, frame in merged:
            now_s = utc_s[0] = stamp / 1e6
            sysid, compid, msgid = frame_header(frame)
            ours = sysid == vid and (link == 1 or compid == COMPANION_COMPONENT)
            if not ours:
                if link == 0:
                    core.on_vehicle_datagram(frame, now_s)
                else:
                    core.on_peer_datagram(frame)
                continue
            session = _session_of(frame) if msgid == MAV.MAVLINK_MSG_ID_HEARTBEAT and link == 0 else None
            if session is not None and session_id is not None and session != session_id:
                # a fresh codec after a silence: the companion process was restarted; so is its core
                res.notes.append(f"companion restarted at wall +{(stamp - start_us) / 1e6:.3f} s into the log: "
                                 "later setpoints checked against a fresh core")
                core = Companion(cfg, clock_utc=lambda: utc_s[0])
                generated.clear()
            if session is not None:
                session_id = session
            if msgid != MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET or link != 0:
                continue
            # poll only where the log proves a control tick ran; if the core still waits (its peer wait is
            # wall-clock), the record shows the original stopped waiting by now: let its wake time pass
            collect(now_s)
            for _ in range(3):
                if generated:
                    break
                wake = core.next_wake(now_s)
                if not math.isfinite(wake):
                    break
                now_s = max(now_s, wake)
                collect(now_s)
            rec = (dec.parse(frame) or [None])[0]
            where = f"wall +{(stamp - start_us) / 1e6:.3f} s into the log"
            if rec is None:
                res.notes.append(f"recorded setpoint at {where} does not decode; skipped")
                continue
            t_s = rec.time_boot_ms / 1000.0
            when = f"vehicle time {t_s:.3f} s (t={t_s - m.start_s:.3f} s after the start, {where})"
            if not generated:
                res.divergence = (f"at {when}: recorded SET_ATTITUDE_TARGET {_describe_setpoint(rec)} but the core "
                                  f"produced no setpoint (phase {core.phase})")
                return res
            gen_frame = generated.popleft()
            gen = dec.parse(gen_frame)[0]
            if tolerance is None:
                same = frame_payload(gen_frame) == frame_payload(frame)
                diff = 0.0 if same else math.inf
            else:
                diff = _setpoint_diff(gen, rec)
                same = gen.time_boot_ms == rec.time_boot_ms and diff <= tolerance
            if not same:
                d = _setpoint_diff(gen, rec)
                extra = "" if gen.time_boot_ms == rec.time_boot_ms else f" for time_boot_ms {gen.time_boot_ms}"
                res.divergence = (f"at {when}: recorded SET_ATTITUDE_TARGET {_describe_setpoint(rec)} vs regenerated "
                                  f"{_describe_setpoint(gen)}{extra} (max |diff| {d:.3g}"
                                  + (f" > tolerance {tolerance:g})" if tolerance is not None else ", exact required)"))
                return res
            res.max_diff = max(res.max_diff, diff)
            res.compared += 1
    except Exception as exc:  # noqa: BLE001 - the core under test failing on recorded input is a divergence
        res.divergence = (f"at wall +{(stamp - start_us) / 1e6:.3f} s into the log the control core raised "
                          f"{type(exc).__name__}: {exc}")
        return res
    if generated:
        res.notes.append(f"{len(generated)} regenerated setpoint(s) after the last recorded one (log ends)")
    return res


def verify(run_dir: Path, *, mission_file: Path | None = None, protocol: str = "auto",
           tolerance: float | None = None, vehicle: int | None = None,
           peer_wait: str = "auto") -> tuple[list[VerifyResult], list[str], bool]:
    """Verify every companion of a run directory; returns (results, warnings, exact). Raises InputError.

    `peer_wait` "auto": the mission's (lockstep waits for the peers' same tick); "on"/"off" force it. The core is
    polled only at recorded setpoints, so the wall-clock wait cannot make it fire early and rarely matters.
    """
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: not a run directory")
    m = _load_mission(mission_file, run_dir)
    proto = _recorded_protocol(run_dir, m, protocol)
    exact = tolerance is None and m.clock == "lockstep"
    tol = None if exact else (REALTIME_TOLERANCE if tolerance is None else tolerance)
    ids = [v.id for v in m.vehicles if vehicle is None or v.id == vehicle]
    if not ids:
        raise InputError(f"--vehicle {vehicle}: not a vehicle of mission {m.name!r} (ids {m.ids})")
    warnings: list[str] = []
    results = []
    for vid in ids:
        vpath = run_dir / f"companion_v{vid}_vehicle.tlog"
        ppath = run_dir / f"companion_v{vid}_peers.tlog"
        if not vpath.exists():
            raise InputError(f"{vpath}: missing (verify needs each companion's vehicle-link tlog)")
        vscan = _scan(vpath, warnings)
        if not vscan.records:
            raise InputError(f"{vpath}: {vscan.problem()}")
        if not any(frame_header(f)[:3] == (vid, COMPANION_COMPONENT, MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET)
                   for _, f in vscan.records):
            raise InputError(f"{vpath}: no SET_ATTITUDE_TARGET sent by companion {vid} in the log"
                             + (f" ({vscan.problem()})" if vscan.problem() else ""))
        pscan = _scan(ppath, warnings) if ppath.exists() else TlogScan()
        if not ppath.exists() and len(m.vehicles) > 1:
            warnings.append(f"{ppath.name}: missing; verifying without peer distances")
        primary = m.clock == "lockstep" if peer_wait == "auto" else peer_wait == "on"
        res = verify_companion(m, vid, vscan.records, pscan.records, protocol=proto, tolerance=tol,
                               peer_wait=primary)
        results.append(res)
    return results, warnings, exact


def cmd_verify(args: argparse.Namespace) -> int:
    """`rendezvous verify`."""
    if args.tolerance is not None and not args.tolerance >= 0:
        print(f"error: --tolerance: must be >= 0, got {args.tolerance}", file=sys.stderr)
        return 2
    try:
        results, warnings, exact = verify(args.run_dir, mission_file=args.mission, protocol=args.protocol,
                                          tolerance=args.tolerance, vehicle=args.vehicle, peer_wait=args.peer_wait)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    tol_value = REALTIME_TOLERANCE if args.tolerance is None else args.tolerance
    tol = "exact (lockstep)" if exact else f"tolerance {tol_value:g} on q and thrust"
    print(f"verify {args.run_dir}: {tol}")
    for r in results:
        print(r.line(exact))
        for n in r.notes:
            print(f"  note: {n}")
    ok = all(r.divergence is None for r in results)
    print("verify: OK" if ok else "verify: FAILED")
    return 0 if ok else 1


# ---------------------------------------------------------------------------------------------------- CLI
def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def add_replay_parsers(sub: argparse._SubParsersAction) -> None:
    """Register `report`, `replay` and `verify`."""
    r = sub.add_parser("report", help="recompute metrics.json and plots of a run from its tlogs alone")
    r.add_argument("paths", nargs="+", type=Path, metavar="RUN_DIR_OR_TLOGS")
    r.add_argument("--mission", type=Path, help="mission TOML (default: RUN_DIR/mission.toml, else the paper's)")
    r.add_argument("--out", type=Path, help="where to write metrics.json and plots (default: the run directory)")
    r.add_argument("--protocol", choices=["auto", "on", "off"], default="auto",
                   help="label of the run (auto: metrics.json, else the mission)")
    r.add_argument("--no-plots", action="store_true")
    r.set_defaults(func=cmd_report)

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

    v = sub.add_parser("verify", help="re-run each companion's control core on its logs; compare the setpoints")
    v.add_argument("run_dir", type=Path)
    v.add_argument("--mission", type=Path, help="mission TOML (default: RUN_DIR/mission.toml)")
    v.add_argument("--protocol", choices=["auto", "on", "off"], default="auto",
                   help="auto: metrics.json's protocol, else the mission's")
    v.add_argument("--tolerance", type=float,
                   help=f"compare q and thrust within this (default: exact in lockstep, {REALTIME_TOLERANCE:g} "
                        "otherwise)")
    v.add_argument("--vehicle", type=int, help="only this vehicle id")
    v.add_argument("--peer-wait", choices=["auto", "on", "off"], default="auto",
                   help="the companions' lockstep same-tick peer wait (auto: the mission's)")
    v.set_defaults(func=cmd_verify)
