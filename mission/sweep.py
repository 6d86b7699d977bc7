"""`rendezvous sweep`: many missions (seeds x laws x protocol on/off) over the available cores, one table.

    rendezvous sweep --uavs 5 --seeds 1-20 --law paper,logn --batch      # in-process batch mode, one per core
    rendezvous sweep --uavs 2 --seeds 1-4 --jobs 1                        # full stack (`rendezvous run`) each

Batch runs go to a process pool (one mission per worker process at a time, `--jobs`, default: every core).
Full-stack runs are `rendezvous run` subprocesses (each is itself 2 + N processes, so the default is one at a
time). A progress bar goes to stderr; the table of every run (`sweep.csv`, `sweep.json`) and a summary per
variant (mean and max spread at the smallest radius, mean arrival, how many arrived) go to `--out`.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import json
import math
import os
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TextIO

from .metrics import radius_key
from .rundir import RunDir
from .spec import Mission, MissionError, load, random_mission


def parse_seeds(text: str) -> list[int]:
    """'1-20', '1,3,7' or '1-5,9' -> sorted unique seeds."""
    out: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise MissionError(f"--seeds: expected e.g. 1-20 or 1,3,7, got {text!r}") from None
        if hi < lo:
            raise MissionError(f"--seeds: empty range {part!r}")
        out.update(range(lo, hi + 1))
    if not out:
        raise MissionError("--seeds: no seed given")
    return sorted(out)


def build_mission(
    mission_path: str | None, uavs: int | None, seed: int | None, law: str, time_limit_s: float | None
) -> Mission:
    """A sweep's mission: the file (or the paper's), random with `uavs` UAVs if given, the law, lockstep."""
    m = load(mission_path)
    if uavs is not None:
        m = random_mission(m, uavs, seed if seed is not None else 1)
    m = replace(m, law=law, clock="lockstep")
    if time_limit_s is not None:
        m = replace(m, time_limit_s=time_limit_s)
    return m


@dataclass(frozen=True)
class SweepJob:
    """One run of a sweep (picklable: batch jobs go to worker processes)."""

    name: str  # also its output directory under --out
    law: str
    protocol: bool
    seed: int | None  # None: the mission file itself, not a random mission
    mission: str | None  # mission file (None: the paper scenario)
    uavs: int | None  # random missions of this many UAVs
    time_limit_s: float | None
    timeout_s: float  # wall-clock bound of a full-stack run
    out: str | None  # where its metrics.json goes (None: nowhere, batch without --keep)

    def build(self) -> Mission:
        """The mission this job flies."""
        return build_mission(self.mission, self.uavs, self.seed, self.law, self.time_limit_s)

    def run_argv(self) -> list[str]:
        """`rendezvous run` for this job (full stack)."""
        argv = [sys.executable, "-m", "mission.cli", "run"]
        if self.mission:
            argv.append(self.mission)
        argv += ["--quiet", "--out", str(self.out), "--law", self.law, "--clock", "lockstep"]
        if self.uavs is not None:
            argv += ["--uavs", str(self.uavs), "--seed", str(self.seed)]
        if self.time_limit_s is not None:
            argv += ["--time-limit", str(self.time_limit_s)]
        if not self.protocol:
            argv.append("--no-protocol")
        return argv


@dataclass
class Outcome:
    """What one run gave, as its row of the table (after the job's name, law, protocol, uavs, seed)."""

    arrived_all: bool = False
    spread_s: float | None = None  # at the smallest radius
    mean_arrival_s: float | None = None
    sim_time_s: float | None = None
    flight_wall_s: float | None = None  # the run's own wall time (metrics.json)
    failures: str = ""
    wall_s: float = 0.0  # the job's wall time, start-up included

    @classmethod
    def of_metrics(cls, metrics: dict) -> Outcome:
        """The outcome of a run from its metrics."""
        radii = metrics.get("radii_m") or []
        key = radius_key(min(radii)) if radii else None
        return cls(arrived_all=bool(metrics.get("arrived_all")),
                   spread_s=(metrics.get("spread_s") or {}).get(key) if key else None,
                   mean_arrival_s=(metrics.get("mean_arrival_s") or {}).get(key) if key else None,
                   sim_time_s=metrics.get("sim_time_s"), flight_wall_s=metrics.get("wall_time_s"),
                   failures="; ".join(metrics.get("failures") or []))


def run_batch_job(job: SweepJob) -> Outcome:
    """One mission in batch mode (runs in a worker process)."""
    from .batch import Batch

    t0_s = time.perf_counter()
    try:
        res = Batch(job.build(), protocol=job.protocol).run()
        if job.out:
            d = RunDir(job.out)
            d.path.mkdir(parents=True, exist_ok=True)
            d.metrics_json.write_text(json.dumps(res, indent=2))
        outcome = Outcome.of_metrics(res)
    except Exception as exc:  # one bad run must not stop the sweep
        outcome = Outcome(failures=f"{type(exc).__name__}: {exc}")
    outcome.wall_s = time.perf_counter() - t0_s
    return outcome


def run_full_job(job: SweepJob) -> Outcome:
    """One mission as `rendezvous run` (whole stack, its own processes)."""
    t0_s = time.perf_counter()
    try:
        p = subprocess.run(job.run_argv(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           stdin=subprocess.DEVNULL, timeout=job.timeout_s)
        code: int | None = p.returncode
    except subprocess.TimeoutExpired:  # subprocess.run kills the launcher; its children die with it
        code = None
    try:
        outcome = Outcome.of_metrics(json.loads(RunDir(str(job.out)).metrics_json.read_text()))
    except (OSError, ValueError):
        outcome = Outcome()
    if code is None:
        outcome.failures = (outcome.failures + "; " if outcome.failures else "") + f"timeout {job.timeout_s:.0f} s"
    outcome.wall_s = time.perf_counter() - t0_s
    return outcome


class ProgressBar:
    """Runs done, failed, elapsed and ETA on stderr: redrawn on a terminal, a line every 2 s otherwise."""

    def __init__(self, total: int, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.total, self.stream, self.width = total, stream, width
        self.done = 0
        self.failed = 0
        self.start_mono_s = time.monotonic()
        self.tty = stream.isatty()
        self._last_print_s = -1.0

    def update(self, ok: bool) -> None:
        """One more run finished (`ok`: every UAV arrived)."""
        self.done += 1
        self.failed += 0 if ok else 1
        now_s = time.monotonic()
        if not self.tty and self.done < self.total and now_s - self._last_print_s < 2.0:
            return  # not a terminal: a line every 2 s at most
        self._last_print_s = now_s
        elapsed_s = now_s - self.start_mono_s
        eta_s = elapsed_s / self.done * (self.total - self.done)
        fill = round(self.width * self.done / self.total)
        failed = f", {self.failed} not arrived" if self.failed else ""
        text = (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} runs{failed}  "
                f"{elapsed_s:.0f} s elapsed, eta {eta_s:.0f} s")
        print(("\r" + text) if self.tty else text, end="" if self.tty else "\n", file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar's line on a terminal."""
        if self.tty:
            print(file=self.stream, flush=True)


def summarize(rows: list[dict]) -> list[dict]:
    """One summary per (law, protocol): runs, arrived, spread mean/median/max, mean arrival and its sd."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["law"], r["protocol"]), []).append(r)
    out = []
    for (law, protocol), rs in groups.items():
        sp = [r["spread_s"] for r in rs if r["spread_s"] is not None]
        ma = [r["mean_arrival_s"] for r in rs if r["mean_arrival_s"] is not None]
        sim = sum(r["sim_time_s"] or 0.0 for r in rs)
        wall = sum(r["wall_s"] for r in rs)
        out.append({"law": law, "protocol": protocol, "runs": len(rs), "arrived": sum(r["arrived_all"] for r in rs),
                    "spread_mean_ms": statistics.mean(sp) * 1e3 if sp else None,
                    "spread_median_ms": statistics.median(sp) * 1e3 if sp else None,
                    "spread_max_ms": max(sp) * 1e3 if sp else None,
                    "mean_arrival_s": statistics.mean(ma) if ma else None,
                    "mean_arrival_sd_s": statistics.stdev(ma) if len(ma) > 1 else None,
                    "sim_s_per_wall_s_per_job": sim / wall if wall > 0 else None})
    return out


def _f(x: float | None, spec: str) -> str:
    """A number of the table, "-" when missing or not finite."""
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def summary_table(summary: list[dict], radius: str) -> str:
    """The printed table of the summaries."""
    lines = [
        f"{'law':6s} {'protocol':8s} {'runs':>4s} {'arrived':>7s} {'spread@' + radius + ' m mean':>19s} "
        f"{'median':>9s} {'max':>9s} {'mean arrival':>13s} {'sd':>7s}"
    ]
    for s in summary:
        lines.append(
            f"{s['law']:6s} {'yes' if s['protocol'] else 'no':8s} {s['runs']:4d} {s['arrived']:7d} "
            f"{_f(s['spread_mean_ms'], '.2f') + ' ms':>19s} {_f(s['spread_median_ms'], '.2f') + ' ms':>9s} "
            f"{_f(s['spread_max_ms'], '.2f') + ' ms':>9s} {_f(s['mean_arrival_s'], '.3f') + ' s':>13s} "
            f"{_f(s['mean_arrival_sd_s'], '.3f'):>7s}"
        )
    return "\n".join(lines)


CSV_FIELDS = ["name", "law", "protocol", "uavs", "seed", "arrived_all", "spread_s", "mean_arrival_s", "sim_time_s",
              "flight_wall_s", "wall_s", "failures"]


@dataclass(frozen=True)
class SweepPlan:
    """A validated sweep: the jobs, where they write, how many at a time."""

    base: Mission  # the first job's mission (names the sweep, gives the radius of the table)
    jobs: list[SweepJob]
    out: Path
    workers: int
    batch: bool
    uavs: int  # UAVs per mission


def _laws(text: str) -> list[str]:
    """`--law paper,logn` as a list; anything else is a MissionError."""
    laws = [x.strip() for x in text.split(",") if x.strip()]
    for law in laws:
        if law not in ("paper", "logn"):
            raise MissionError(f"--law: expected paper and/or logn, got {law!r}")
    return laws


def plan_sweep(args: argparse.Namespace) -> SweepPlan:
    """Check the arguments and list the jobs: laws x protocols x seeds. Raises MissionError with one line."""
    laws = _laws(args.law)
    if args.uavs is not None and not 2 <= args.uavs <= 250:
        raise MissionError(f"--uavs: must be in [2, 250], got {args.uavs}")
    seeds: list[int | None] = list(parse_seeds(args.seeds)) if args.seeds else [None]
    if args.uavs is None and args.seeds:
        raise MissionError("--seeds needs --uavs N (seeds choose random N-UAV missions)")
    mission = str(args.mission) if args.mission else None
    base = build_mission(mission, args.uavs, seeds[0], laws[0], args.time_limit)  # validates the file
    out = args.out or Path("runs") / "sweep"
    protocols = [True, False] if args.compare else [not args.no_protocol]
    jobs = []
    for law in laws:
        for protocol in protocols:
            for seed in seeds:
                name = f"{law}_{'p' if protocol else 'np'}_s{seed if seed is not None else 0}"
                jobs.append(SweepJob(name=name, law=law, protocol=protocol, seed=seed, mission=mission,
                                     uavs=args.uavs, time_limit_s=args.time_limit, timeout_s=args.timeout,
                                     out=str(out / name) if (not args.batch or args.keep) else None))
    workers = args.jobs or ((os.cpu_count() or 1) if args.batch else 1)
    return SweepPlan(base, jobs, out, workers, args.batch, args.uavs or len(base.vehicles))


def run_jobs(plan: SweepPlan) -> tuple[list[dict], bool]:
    """Every job of the plan (a process pool for batch, threads driving subprocesses otherwise), with a
    progress bar; returns the rows in job order and whether Ctrl-C cut the sweep short."""
    bar = ProgressBar(len(plan.jobs))
    rows: list[dict] = [{} for _ in plan.jobs]
    pool_cls = cf.ProcessPoolExecutor if plan.batch else cf.ThreadPoolExecutor
    fn = run_batch_job if plan.batch else run_full_job
    interrupted = False
    with pool_cls(max_workers=plan.workers) as pool:
        futs = {pool.submit(fn, j): k for k, j in enumerate(plan.jobs)}
        try:
            for fut in cf.as_completed(futs):
                k = futs[fut]
                j = plan.jobs[k]
                outcome = fut.result()
                rows[k] = {"name": j.name, "law": j.law, "protocol": j.protocol, "uavs": plan.uavs, "seed": j.seed,
                           **asdict(outcome)}
                bar.update(outcome.arrived_all)
        except KeyboardInterrupt:
            interrupted = True
            for f in futs:
                f.cancel()
    bar.close()
    return [r for r in rows if r], interrupted


def write_tables(plan: SweepPlan, rows: list[dict], summary: list[dict], radius: str, wall_s: float) -> None:
    """sweep.csv (one row per run) and sweep.json (summary and rows) in the plan's output directory."""
    with open(plan.out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in CSV_FIELDS})
    doc = {"radius_m": radius, "mode": "batch" if plan.batch else "full", "wall_s": wall_s, "jobs": plan.workers,
           "summary": summary, "runs": rows}
    (plan.out / "sweep.json").write_text(json.dumps(doc, indent=2))


def cmd_sweep(args: argparse.Namespace) -> int:
    """`rendezvous sweep`: plan, run every job, summarise per (law, protocol), write the tables."""
    try:
        plan = plan_sweep(args)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    plan.out.mkdir(parents=True, exist_ok=True)
    what = plan.base.name if args.uavs is None else f"{args.uavs} UAVs"
    print(f"sweep: {len(plan.jobs)} runs of {what} ({'batch' if plan.batch else 'full stack'}), "
          f"{plan.workers} at a time", file=sys.stderr, flush=True)
    t0_s = time.perf_counter()
    rows, interrupted = run_jobs(plan)
    wall_s = time.perf_counter() - t0_s
    summary = summarize(rows)
    radius = radius_key(min(plan.base.radii_m))
    write_tables(plan, rows, summary, radius, wall_s)
    print(summary_table(summary, radius))
    sim_s = sum(r["sim_time_s"] or 0.0 for r in rows)
    print(f"{len(rows)} runs, {sim_s:.0f} s simulated in {wall_s:.1f} s wall ({sim_s / wall_s:.0f}x real time "
          f"overall); wrote {plan.out}/sweep.csv, {plan.out}/sweep.json")
    if interrupted:
        return 130
    return 0 if all(r["arrived_all"] for r in rows) else 1


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    """Register `sweep`."""
    s = sub.add_parser("sweep", help="many missions (seeds x laws) over the available cores; one table")
    s.add_argument("mission", nargs="?", type=Path, help="mission TOML (default: the paper scenario)")
    s.add_argument("--uavs", type=int, help="random missions with N UAVs, one per seed")
    s.add_argument("--seeds", help="seeds of the random missions, e.g. 1-20 or 1,3,7 (needs --uavs)")
    s.add_argument("--law", default="paper,logn", help="comma-separated laws (default paper,logn)")
    s.add_argument("--no-protocol", action="store_true", help="fly the baseline with K_r = 1")
    s.add_argument("--compare", action="store_true", help="fly every mission with and without the protocol")
    s.add_argument("--batch", action="store_true", help="in-process batch mode (no sockets), one run per core")
    s.add_argument("--jobs", type=int, help="runs at a time (default: every core with --batch, else 1)")
    s.add_argument("--time-limit", type=float, help="simulated seconds after the start")
    s.add_argument("--timeout", type=float, default=900.0, help="wall-clock bound per full-stack run [s]")
    s.add_argument("--out", type=Path, help="output directory (default runs/sweep)")
    s.add_argument("--keep", action="store_true", help="batch: also write each run's metrics.json")
    s.set_defaults(func=cmd_sweep)
