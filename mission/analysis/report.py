"""Metrics and plots from a run's logs alone: the one metrics-from-logs of `rendezvous run` and `report`.

report  RUN_DIR_OR_TLOGS   recompute metrics.json and the plots from tlogs, no simulator. Positions from
                           `sitl_v{id}.tlog` (else `companion_v{id}_vehicle.tlog`, else any given tlog holding the
                           vehicle's LOCAL_POSITION_NED), positions and tilt from `sitl_v{id}_truth.tlog` instead
                           when there is one (weather: the link carries an estimate, the metrics use the
                           truth; an autopilot's own inner loop: its record, DEBUG_VECT "motors"),
                           K_r from `companion_v{id}_monitor.tlog`: `read_logs` and
                           `metrics_from_logs` are what `rendezvous run` calls, so on a run directory the numbers
                           are identical.

Exit codes: 0 every UAV arrived; 1 not every UAV arrived; 2 unusable input (one line on stderr); 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from companion.link import frame as wire
from companion.link.codec import MAV
from companion.link.tlog import scan_tlog
from mission.analysis import metrics as mx
from mission.spec.schema import Mission
from mission.stack.logtail import distances_estimated
from mission.stack.rundir import InputError, RunDir, classify, scan_log


@dataclass
class LogSources:
    """Which tlog gives each UAV's positions and gains, and the run directory they belong to."""

    run: RunDir | None
    positions: dict[int, Path] = field(default_factory=dict)
    gains: dict[int, Path] = field(default_factory=dict)
    truth: dict[int, Path] = field(default_factory=dict)  # the simulator's ground truth (weather runs)
    other: list[Path] = field(default_factory=list)  # tlogs without a standard name


def sources_in(files: Iterable[Path], run: RunDir | None) -> LogSources:
    """Sort tlogs into position and gain sources by their standard names (RunDir's): the simulator's end of a
    vehicle link first, else the companion's end."""
    src = LogSources(run)
    vehicle_logs: dict[int, Path] = {}
    for f in files:
        name = classify(f)
        if name is None:
            src.other.append(f)
        elif name.kind == "sitl":
            src.positions[name.vehicle_id] = f
        elif name.kind == "vehicle":
            vehicle_logs[name.vehicle_id] = f
        elif name.kind == "monitor":
            src.gains[name.vehicle_id] = f
        elif name.kind == "truth":
            src.truth[name.vehicle_id] = f
    for vid, f in vehicle_logs.items():
        src.positions.setdefault(vid, f)
    return src


def find_sources(paths: list[Path]) -> LogSources:
    """The sources of `report`'s arguments: run directories and/or tlog files. Raises InputError."""
    if not paths:
        raise InputError("no run directory or tlog given")
    files: list[Path] = []
    run: RunDir | None = None
    for p in paths:
        if p.is_dir():
            run = run or RunDir(p)
            files += RunDir(p).tlogs()
        elif p.is_file():
            files.append(p)
            run = run or RunDir(p.parent)
        else:
            raise InputError(f"{p}: no such file or directory")
    if not files:
        raise InputError(f"{paths[0]}: no .tlog files")
    return sources_in(files, run)


@dataclass
class RunLogs:
    """What the logs of one run hold: each UAV's trace, and what could not be read."""

    traces: dict[int, mx.Trace]
    skipped_bytes: int = 0
    warnings: list[str] = field(default_factory=list)  # one line per damaged log
    missing: list[str] = field(default_factory=list)  # one line per UAV without a position sample
    wall_span_s: float | None = None  # recorded wall time from the first to the last position record

    @property
    def problems(self) -> list[str]:
        """The failures a run rebuilt from logs alone reports: UAVs without samples, then damaged logs."""
        return self.missing + [f"log {w}" for w in self.warnings]


def _position_sysids(path: Path) -> set[int]:
    """System ids that send LOCAL_POSITION_NED in a tlog (for logs without a standard name)."""
    return {wire.sender(fr)[0] for _, fr in scan_tlog(path).records
            if wire.msg_id(fr) == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED}


def _position_log(src: LogSources, vehicle_id: int, generic: dict[Path, set[int]]) -> Path | None:
    """The tlog with `vehicle_id`'s positions: its standard one, else the first other log that holds them."""
    path = src.positions.get(vehicle_id)
    if path is None:
        for f in src.other:
            if f not in generic:
                generic[f] = _position_sysids(f)
            if vehicle_id in generic[f]:
                return f
    return path


def read_logs(m: Mission, src: LogSources) -> RunLogs:
    """Every UAV's trace of mission `m` from its sources, each tlog read once. Raises InputError if unreadable."""
    logs = RunLogs({})
    stamps_us: list[int] = []
    generic: dict[Path, set[int]] = {}
    for v in m.vehicles:
        tr = mx.Trace()
        path = _position_log(src, v.id, generic)
        if path is not None:
            scan = scan_log(path, logs.warnings)
            if scan.records:
                stamps_us += [scan.records[0][0], scan.records[-1][0]]
            mx.add_positions(scan.records, v.id, m.goal_xy_m, tr, m.epoch_utc_ms)
            logs.skipped_bytes += scan.skipped
        tpath = src.truth.get(v.id)
        if tpath is not None:
            _use_truth(tr, tpath, v.id, m, logs)
            path = path or tpath
        if not tr.t_s:
            logs.missing.append(f"UAV {v.id}: no position samples in the logs" + (f" ({path.name})" if path else ""))
        gpath = src.gains.get(v.id)
        if gpath is not None:
            scan = scan_log(gpath, logs.warnings)
            mx.add_gains(scan.records, v.id, tr, m.epoch_utc_ms)
            logs.skipped_bytes += scan.skipped
        logs.traces[v.id] = tr
    logs.wall_span_s = (max(stamps_us) - min(stamps_us)) / 1e6 if stamps_us else None
    return logs


def _use_truth(tr: mx.Trace, path: Path, vehicle_id: int, m: Mission, logs: RunLogs) -> None:
    """Positions, distances and measured tilt from the simulator's truth log instead of the link's estimate
    (the link's log still gives the commanded tilt and the lockstep notes); an empty truth log changes nothing."""
    scan = scan_log(path, logs.warnings)
    logs.skipped_bytes += scan.skipped
    truth = mx.Trace()
    mx.add_positions(scan.records, vehicle_id, m.goal_xy_m, truth, m.epoch_utc_ms, tr.utc_minus_boot_us)
    if truth.t_s:
        tr.t_s, tr.pos_m, tr.rho_m = truth.t_s, truth.pos_m, truth.rho_m
        tr.tilt_t_s, tr.tilt_deg, tr.att_rpy = truth.tilt_t_s, truth.tilt_deg, truth.att_rpy
        tr.wind_t_s, tr.wind_ned_mps = truth.wind_t_s, truth.wind_ned_mps
        tr.motor_t_s, tr.motor = truth.motor_t_s, truth.motor  # an autopilot's own inner loop's record


def mission_start_s(m: Mission, traces: dict[int, mx.Trace]) -> float:
    """The start in mission time: `start_s`, or with the "ready + S" rule the instant the companions agreed on,
    the first K_r sample of the logs (each companion's flight sends K_r from its first tick on)."""
    if m.start_after_ready_s is None:
        return m.start_s
    firsts = [tr.kr_t_s[0] for tr in traces.values() if tr.kr_t_s]
    return min(firsts) if firsts else m.start_s


def metrics_from_logs(dest: RunDir, m: Mission, logs: RunLogs, *, protocol: bool, wall_time_s: float | None,
                      failures: list[str], extra: dict | None = None, plots: bool = True,
                      note: str = "") -> dict:
    """The metrics of a run from its logs, written to `dest`/metrics.json, and its plots (their paths under the
    result's "plots"); `extra`: keys only a live run knows (the impairment relays' counters)."""
    start_s = mission_start_s(m, logs.traces)
    result = mx.compute(logs.traces, start_s=start_s, radii_m=m.radii_m, protocol=protocol, law=m.law,
                        clock=m.clock, mission=m.name, altitudes_m={v.id: v.altitude_m for v in m.vehicles},
                        wall_time_s=wall_time_s, failures=failures, skipped_bytes=logs.skipped_bytes,
                        estimates=distances_estimated(m))
    result.update(extra or {})
    dest.path.mkdir(parents=True, exist_ok=True)
    dest.metrics_json.write_text(json.dumps(result, indent=2, allow_nan=False))
    if plots:
        from mission.analysis.plots import plot_run

        result["plots"] = [str(p) for p in plot_run(logs.traces, start_s, m.goal_xy_m, dest,
                                                    plot_title(m, protocol, note))]
    return result


def plot_title(m: Mission, protocol: bool, note: str = "") -> str:
    """The plots' title: mission, law or baseline, clock."""
    return f"{m.name}: {f'law {m.law}' if protocol else 'no protocol'} ({m.clock}{note})"


def report(paths: list[Path], *, mission_file: Path | None = None, out: Path | None = None,
           protocol: str = "auto", plots: bool = True) -> tuple[dict, list[str]]:
    """Recompute metrics.json (+ plots) from tlogs; returns (metrics, warnings). Raises InputError."""
    src = find_sources(paths)
    assert src.run is not None  # find_sources found at least one file
    m = src.run.load_mission(mission_file)
    proto = src.run.recorded_protocol(m, protocol)
    logs = read_logs(m, src)
    if not any(tr.t_s for tr in logs.traces.values()):
        detail = "; ".join(logs.warnings) if logs.warnings else \
            "no LOCAL_POSITION_NED of the mission's vehicles " + str(m.ids)
        raise InputError(f"{src.run}: nothing to report: {detail}")
    dest = RunDir(out) if out is not None else src.run
    result = metrics_from_logs(dest, m, logs, protocol=proto, wall_time_s=logs.wall_span_s,
                               failures=logs.problems, plots=plots, note=", from logs")
    return result, logs.warnings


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
    dest = RunDir(args.out) if args.out else find_sources(args.paths).run
    assert dest is not None  # report() found the sources
    print(f"wrote {dest.metrics_json}"
          + (f" (skipped {res['skipped_bytes']} unreadable log bytes)" if res["skipped_bytes"] else "")
          + ("" if args.no_plots else ", plots: " + ", ".join(Path(p).name for p in res.get("plots", []))))
    return 0 if res["arrived_all"] else 1


def add_report_parser(sub: argparse._SubParsersAction) -> None:
    """Register `report`."""
    r = sub.add_parser("report", help="recompute metrics.json and plots of a run from its tlogs alone")
    r.add_argument("paths", nargs="+", type=Path, metavar="RUN_DIR_OR_TLOGS")
    r.add_argument("--mission", type=Path, help="mission TOML (default: RUN_DIR/mission.toml, else the paper's)")
    r.add_argument("--out", type=Path, help="where to write metrics.json and plots (default: the run directory)")
    r.add_argument("--protocol", choices=["auto", "on", "off"], default="auto",
                   help="label of the run (auto: metrics.json, else the mission)")
    r.add_argument("--no-plots", action="store_true")
    r.set_defaults(func=cmd_report)
