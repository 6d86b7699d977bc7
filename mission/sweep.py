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
from dataclasses import replace
from pathlib import Path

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
    m = load(mission_path)
    if uavs is not None:
        m = random_mission(m, uavs, seed if seed is not None else 1)
    m = replace(m, law=law, clock="lockstep")
    if time_limit_s is not None:
        m = replace(m, time_limit_s=time_limit_s)
    return m


def _failed_row(why: str) -> dict:
    """The table row of a run that produced no metrics."""
    return {"arrived_all": False, "spread_s": None, "mean_arrival_s": None, "sim_time_s": None,
            "flight_wall_s": None, "failures": why}


def _summary_of(metrics: dict) -> dict:
    radii = metrics.get("radii_m") or []
    key = _rkey(min(radii)) if radii else None
    spread = (metrics.get("spread_s") or {}).get(key) if key else None
    mean = (metrics.get("mean_arrival_s") or {}).get(key) if key else None
    return {
        "arrived_all": bool(metrics.get("arrived_all")),
        "spread_s": spread,
        "mean_arrival_s": mean,
        "sim_time_s": metrics.get("sim_time_s"),
        "flight_wall_s": metrics.get("wall_time_s"),
        "failures": "; ".join(metrics.get("failures") or []),
    }


def _rkey(r: float) -> str:
    from .metrics import radius_key

    return radius_key(r)


def run_batch_job(job: dict) -> dict:
    """One mission in batch mode (runs in a worker process)."""
    from .batch import Batch

    t = time.perf_counter()
    try:
        m = build_mission(job["mission"], job["uavs"], job["seed"], job["law"], job["time_limit_s"])
        res = Batch(m, protocol=job["protocol"]).run()
        if job["out"]:
            d = Path(job["out"])
            d.mkdir(parents=True, exist_ok=True)
            (d / "metrics.json").write_text(json.dumps(res, indent=2))
        row = _summary_of(res)
    except Exception as exc:  # one bad run must not stop the sweep
        row = _failed_row(f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - t
    return row


def run_full_job(job: dict) -> dict:
    """One mission as `rendezvous run` (whole stack, its own processes)."""
    d = Path(job["out"])
    argv = [
        sys.executable,
        "-m",
        "mission.cli",
        "run",
        "--quiet",
        "--out",
        str(d),
        "--law",
        job["law"],
        "--clock",
        "lockstep",
    ]
    if job["mission"]:
        argv.insert(4, job["mission"])
    if job["uavs"] is not None:
        argv += ["--uavs", str(job["uavs"]), "--seed", str(job["seed"])]
    if job["time_limit_s"] is not None:
        argv += ["--time-limit", str(job["time_limit_s"])]
    if not job["protocol"]:
        argv.append("--no-protocol")
    t = time.perf_counter()
    try:
        p = subprocess.run(
            argv,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            stdin=subprocess.DEVNULL,
            timeout=job["timeout_s"],
        )
        code = p.returncode
    except subprocess.TimeoutExpired:  # subprocess.run kills the launcher; its children die with it
        code = None
    try:
        row = _summary_of(json.loads((d / "metrics.json").read_text()))
    except (OSError, ValueError):
        row = _failed_row("")
    if code is None:
        row["failures"] = (
            row["failures"] + "; " if row["failures"] else ""
        ) + f"timeout {job['timeout_s']:.0f} s"
    row["wall_s"] = time.perf_counter() - t
    return row


class ProgressBar:
    def __init__(self, total: int, stream=sys.stderr, width: int = 30) -> None:
        self.total, self.stream, self.width = total, stream, width
        self.done = 0
        self.failed = 0
        self.t0 = time.monotonic()
        self.tty = stream.isatty()
        self._last = -1.0

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        now = time.monotonic()
        if not self.tty and self.done < self.total and now - self._last < 2.0:
            return  # not a terminal: a line every 2 s at most
        self._last = now
        el = now - self.t0
        eta = el / self.done * (self.total - self.done)
        fill = round(self.width * self.done / self.total)
        text = (
            f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} runs"
            f"{f', {self.failed} not arrived' if self.failed else ''}  {el:.0f} s elapsed, eta {eta:.0f} s"
        )
        print(("\r" + text) if self.tty else text, end="" if self.tty else "\n", file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


def summarize(rows: list[dict]) -> list[dict]:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["law"], r["protocol"]), []).append(r)
    out = []
    for (law, protocol), rs in groups.items():
        sp = [r["spread_s"] for r in rs if r["spread_s"] is not None]
        ma = [r["mean_arrival_s"] for r in rs if r["mean_arrival_s"] is not None]
        sim = sum(r["sim_time_s"] or 0.0 for r in rs)
        wall = sum(r["wall_s"] for r in rs)
        out.append(
            {
                "law": law,
                "protocol": protocol,
                "runs": len(rs),
                "arrived": sum(r["arrived_all"] for r in rs),
                "spread_mean_ms": statistics.mean(sp) * 1e3 if sp else None,
                "spread_median_ms": statistics.median(sp) * 1e3 if sp else None,
                "spread_max_ms": max(sp) * 1e3 if sp else None,
                "mean_arrival_s": statistics.mean(ma) if ma else None,
                "mean_arrival_sd_s": statistics.stdev(ma) if len(ma) > 1 else None,
                "sim_s_per_wall_s_per_job": sim / wall if wall > 0 else None,
            }
        )
    return out


def _f(x, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def summary_table(summary: list[dict], radius: str) -> str:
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


def cmd_sweep(args: argparse.Namespace) -> int:
    try:
        laws = [x.strip() for x in args.law.split(",") if x.strip()]
        for law in laws:
            if law not in ("paper", "logn"):
                raise MissionError(f"--law: expected paper and/or logn, got {law!r}")
        if args.uavs is not None and not 2 <= args.uavs <= 250:
            raise MissionError(f"--uavs: must be in [2, 250], got {args.uavs}")
        seeds: list[int | None] = parse_seeds(args.seeds) if args.seeds else [None]
        if args.uavs is None and args.seeds:
            raise MissionError("--seeds needs --uavs N (seeds choose random N-UAV missions)")
        mission = str(args.mission) if args.mission else None
        base = build_mission(mission, args.uavs, seeds[0], laws[0], args.time_limit)  # validates the file
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / "sweep"
    out.mkdir(parents=True, exist_ok=True)
    protocols = [True, False] if args.compare else [not args.no_protocol]
    jobs = []
    for law in laws:
        for protocol in protocols:
            for seed in seeds:
                name = f"{law}_{'p' if protocol else 'np'}_s{seed if seed is not None else 0}"
                jobs.append(
                    {
                        "mission": mission,
                        "uavs": args.uavs,
                        "seed": seed,
                        "law": law,
                        "protocol": protocol,
                        "time_limit_s": args.time_limit,
                        "timeout_s": args.timeout,
                        "out": str(out / name) if (not args.batch or args.keep) else None,
                        "name": name,
                    }
                )
    ncpu = os.cpu_count() or 1
    workers = args.jobs or (ncpu if args.batch else 1)
    print(
        f"sweep: {len(jobs)} runs of {base.name if args.uavs is None else f'{args.uavs} UAVs'} "
        f"({'batch' if args.batch else 'full stack'}), {workers} at a time",
        file=sys.stderr,
        flush=True,
    )
    bar = ProgressBar(len(jobs))
    rows: list[dict] = [{} for _ in jobs]
    t0 = time.perf_counter()
    pool_cls = cf.ProcessPoolExecutor if args.batch else cf.ThreadPoolExecutor
    fn = run_batch_job if args.batch else run_full_job
    interrupted = False
    with pool_cls(max_workers=workers) as pool:
        futs = {pool.submit(fn, j): k for k, j in enumerate(jobs)}
        try:
            for fut in cf.as_completed(futs):
                k = futs[fut]
                j = jobs[k]
                r = fut.result()
                rows[k] = {
                    "name": j["name"],
                    "law": j["law"],
                    "protocol": j["protocol"],
                    "uavs": args.uavs or len(base.vehicles),
                    "seed": j["seed"],
                    **r,
                }
                bar.update(r["arrived_all"])
        except KeyboardInterrupt:
            interrupted = True
            for f in futs:
                f.cancel()
    bar.close()
    rows = [r for r in rows if r]
    wall = time.perf_counter() - t0
    summary = summarize(rows)
    radius = _rkey(min(base.radii_m))
    fields = [
        "name",
        "law",
        "protocol",
        "uavs",
        "seed",
        "arrived_all",
        "spread_s",
        "mean_arrival_s",
        "sim_time_s",
        "flight_wall_s",
        "wall_s",
        "failures",
    ]
    with open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in fields})
    (out / "sweep.json").write_text(
        json.dumps(
            {
                "radius_m": radius,
                "mode": "batch" if args.batch else "full",
                "wall_s": wall,
                "jobs": workers,
                "summary": summary,
                "runs": rows,
            },
            indent=2,
        )
    )
    print(summary_table(summary, radius))
    sim = sum(r["sim_time_s"] or 0.0 for r in rows)
    print(
        f"{len(rows)} runs, {sim:.0f} s simulated in {wall:.1f} s wall "
        f"({sim / wall:.0f}x real time overall); "
        f"wrote {out}/sweep.csv, {out}/sweep.json"
    )
    if interrupted:
        return 130
    return 0 if all(r["arrived_all"] for r in rows) else 1


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("sweep", help="many missions (seeds x laws) over the available cores; one table")
    s.add_argument("mission", nargs="?", type=Path, help="mission TOML (default: the paper scenario)")
    s.add_argument("--uavs", type=int, help="random missions with N UAVs, one per seed")
    s.add_argument("--seeds", help="seeds of the random missions, e.g. 1-20 or 1,3,7 (needs --uavs)")
    s.add_argument("--law", default="paper,logn", help="comma-separated laws (default paper,logn)")
    s.add_argument("--no-protocol", action="store_true", help="fly the baseline with K_r = 1")
    s.add_argument("--compare", action="store_true", help="fly every mission with and without the protocol")
    s.add_argument(
        "--batch", action="store_true", help="in-process batch mode (no sockets), one run per core"
    )
    s.add_argument("--jobs", type=int, help="runs at a time (default: every core with --batch, else 1)")
    s.add_argument("--time-limit", type=float, help="simulated seconds after the start")
    s.add_argument("--timeout", type=float, default=900.0, help="wall-clock bound per full-stack run [s]")
    s.add_argument("--out", type=Path, help="output directory (default runs/sweep)")
    s.add_argument("--keep", action="store_true", help="batch: also write each run's metrics.json")
    s.set_defaults(func=cmd_sweep)
