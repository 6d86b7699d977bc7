"""`rendezvous sweep`: many missions (seeds x N x law x weather x link impairment) on Dask, one table.

    rendezvous sweep --uavs 5 --seeds 1-20 --law paper,logn --engine batch     # local cluster, a worker per core
    rendezvous sweep study.toml --workers 8                                    # a sweep file (mission/sweep/spec.py)
    rendezvous sweep study.toml --scheduler tcp://SCHEDULER:8786               # an existing Dask cluster

Why Dask (dask.distributed): the same code runs the sweep on this machine (a LocalCluster of worker processes,
started and stopped by the sweep) and on any number of hosts (`dask scheduler`, `dask worker` per host), with
futures that complete in any order, work stealing, and a lost worker's tasks rescheduled; it is pure Python on
PyPI, so `pip install -e '.[sweep]'` is all a host needs. It is an extra, not a core dependency: flying one
mission, the companion on a real vehicle and the simulator never need it.

Jobs (mission/sweep/spec.py) go to the workers in chunks (an engine's `chunk`, mission/sweep/engine.py); each row
goes to the table (mission/sweep/table.py) the moment its job finishes, and the table is sorted by job at the end,
so a sweep gives the same table whatever the number of workers or the order of completion (all but the wall
times and which worker ran each job: mission/sweep/table.RUN_DEPENDENT). A job that raised is a row with its error.
`--resume` skips the jobs already in the table (and flies again those whose row is an error); Ctrl-C keeps every
row written.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mission.analysis.metrics import radius_key
from mission.spec.schema import MissionError, load, to_toml
from mission.sweep.engine import ENGINES, EngineSpec, SweepJob, run_chunk
from mission.sweep.spec import (
    SweepDef,
    check_param,
    expand,
    is_sweep_file,
    load_sweep,
    parse_seeds,
    resolved,
    wind_params,
)
from mission.sweep.table import (
    FIELDS,
    ProgressBar,
    TableWriter,
    fields,
    make_row,
    read_done,
    summarize,
    summary_tables,
)

DASK_MISSING = ("rendezvous sweep runs on Dask, which is not installed: pip install -e '.[sweep]' "
                "(or pip install 'dask[distributed]')")


@dataclass(frozen=True)
class SweepPlan:
    """A validated sweep: what it flies, how, where the table goes, where it runs."""

    sweep: SweepDef
    jobs: list[SweepJob]
    rows: dict[int, dict[str, Any]]  # job -> its resolved parameters (the row's parameter columns)
    out: Path
    engine: str
    workers: int  # local cluster size (ignored with a scheduler)
    scheduler: str | None
    resume: bool

    @property
    def spec(self) -> EngineSpec:
        return ENGINES[self.engine]

    @property
    def radii_m(self) -> tuple[float, ...]:
        """Every job's radii: the base mission's (no sweep parameter changes them)."""
        return self.sweep.base.radii_m

    @property
    def inner_loop(self) -> bool:
        """The rows have the inner loop's column and metrics (the axis, or a base mission on an autopilot's loop)."""
        return any("inner_loop" in r for r in self.rows.values())


def _list(text: str, flag: str, name: str, conv: type = str) -> list[Any]:
    """A comma-separated axis, each value checked as parameter `name`."""
    out = []
    for part in (p.strip() for p in text.split(",")):
        try:
            value = conv(part) if conv is not str else part
        except ValueError:
            raise MissionError(f"{flag}: not a number: {part!r}") from None
        out.append(check_param(name, value, flag))
    return out


AXIS_FLAGS = ("uavs", "seeds", "wind", "turbulence", "sensors", "impair", "compare", "no_protocol", "law",
              "inner_loop")


def sweep_of_args(args: argparse.Namespace) -> SweepDef:
    """The sweep of the command line: a sweep file, or the base mission and the axis flags."""
    if args.mission is not None and is_sweep_file(args.mission):
        given = [f for f in AXIS_FLAGS if getattr(args, f, None)]  # (mission/api.py's namespace may lack new ones)
        if given:
            raise MissionError(f"--{given[0].replace('_', '-')}: a sweep file gives its own axes ([grid], "
                               "[random]); drop the flag or the file")
        d = load_sweep(args.mission)
    else:
        base = load(args.mission)
        grid: list[tuple[str, list[Any]]] = [("law", _list(args.law or "paper,logn", "--law", "law"))]
        grid.append(("protocol", [True, False] if args.compare else [not args.no_protocol]))
        if args.uavs is not None:
            grid.append(("uavs", _list(args.uavs, "--uavs", "uavs", int)))
        if args.wind is not None:
            grid.append(("wind", [wind_params(w.strip(), "--wind") for w in args.wind.split(",")]))
        for flag in ("turbulence", "sensors", "inner_loop"):
            if getattr(args, flag, None) is not None:
                grid.append((flag, _list(getattr(args, flag), f"--{flag.replace('_', '-')}", flag)))
        if args.impair:
            grid.append(("impair", [check_param("impair", s, "--impair") for s in args.impair]))
        if args.seeds:
            grid.append(("seed", parse_seeds(args.seeds)))
        d = SweepDef(base=base, grid=grid, fixed={})
    if args.time_limit is not None:
        d = replace(d, fixed={**d.fixed, "time_limit_s": check_param("time_limit_s", args.time_limit, "--time-limit")})
    return d


def plan_sweep(args: argparse.Namespace) -> SweepPlan:
    """Check the arguments and list the jobs. Raises MissionError with one line."""
    d = sweep_of_args(args)
    engine = args.engine or ("batch" if args.batch else None) or d.engine or "stack"
    if engine not in ENGINES:
        where = "--engine" if engine in (args.engine, "batch") else f"{d.source}: sweep.engine"
        raise MissionError(f"{where}: expected one of {', '.join(ENGINES)}, got {engine!r}")
    if args.workers is not None and args.workers < 1:
        raise MissionError(f"--workers: must be >= 1, got {args.workers}")
    if engine == "fleet":  # its vehicles fly the ideal loop only, as arrays (mission/engines/fleet)
        loops = {resolved(d.base, j.params).get("inner_loop", "ideal") for j in expand(d)}
        if loops - {"ideal"}:
            raise MissionError(f"--engine fleet: flies the ideal inner loop only, got inner_loop "
                               f"{sorted(loops - {'ideal'})[0]}; use --engine batch or stack")
    out = args.out or Path("runs") / "sweep"
    base_toml = to_toml(d.base)
    keep_dirs = engine == "stack" or args.keep
    jobs, rows = [], {}
    for j in expand(d):
        jobs.append(SweepJob(j.job, j.name, j.params, base_toml, str(out / j.name) if keep_dirs else None,
                             args.timeout))
        rows[j.job] = resolved(d.base, j.params)
    workers = args.workers or ((os.cpu_count() or 1) if ENGINES[engine].per_core else 1)
    return SweepPlan(d, jobs, rows, out, engine, workers, args.scheduler, args.resume)


class SweepSetupError(RuntimeError):
    """Dask missing, or the scheduler unreachable: one line."""


def open_client(stack: ExitStack, plan: SweepPlan) -> Any:
    """A Dask client: of the given scheduler, or of a LocalCluster of worker processes (one thread each, on
    loopback, the dashboard on an ephemeral port) that closes with `stack`."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SweepSetupError(DASK_MISSING) from None
    if plan.scheduler:
        try:
            client = stack.enter_context(Client(plan.scheduler, timeout=10))
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepSetupError(f"--scheduler {plan.scheduler}: cannot connect: {exc}") from None
        n = len(client.scheduler_info().get("workers", {}))
        print(f"{plan.scheduler}: {n} workers" + ("; the jobs wait for some to join" if not n else ""),
              file=sys.stderr, flush=True)
        return client
    cluster = stack.enter_context(LocalCluster(n_workers=plan.workers, threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                                               silence_logs=logging.ERROR, preload=["mission.sweep.engine"]))
    return stack.enter_context(Client(cluster))


def _chunks(jobs: list[SweepJob], size: int) -> list[list[SweepJob]]:
    return [jobs[i:i + size] for i in range(0, len(jobs), size)]


def run_sweep(plan: SweepPlan, client: Any, bar_stream: Any = sys.stderr) -> tuple[list[dict[str, Any]], bool]:
    """Every job not yet in the table on the client's cluster, rows streamed to the table; returns every row
    (sorted by job) and whether Ctrl-C cut the sweep short."""
    from distributed import as_completed

    plan.out.mkdir(parents=True, exist_ok=True)
    done = read_done(plan.out, plan.rows) if plan.resume else []
    writer = TableWriter(plan.out, done, plan.radii_m, plan.inner_loop)
    todo = [j for j in plan.jobs if j.job not in writer.rows]
    if plan.resume:
        print(f"resume: {len(done)} of {len(plan.jobs)} jobs already in {writer.jsonl_path}", file=sys.stderr)
    by_job = {j.job: j for j in plan.jobs}
    fly = plan.spec.function()
    futures = {client.submit(run_chunk, fly, chunk, pure=False): chunk for chunk in _chunks(todo, plan.spec.chunk)}
    bar = ProgressBar(len(todo), stream=bar_stream)
    interrupted = False
    try:
        for fut in as_completed(list(futures)):
            try:
                outcomes = fut.result()
            except Exception as exc:  # the task itself was lost (e.g. its worker died every time): rows all the same
                outcomes = [{"job": j.job, "metrics": None, "error": f"{type(exc).__name__}: {exc}", "wall_s": None,
                             "worker": "", "pid": None} for j in futures[fut]]
            for o in outcomes:
                job = by_job[o["job"]]
                row = make_row(job.job, job.name, plan.rows[job.job], o, plan.radii_m)
                writer.write(row)
                bar.update(bool(row["arrived_all"]) and not row["error"])
    except KeyboardInterrupt:
        interrupted = True
        logging.getLogger("distributed").setLevel(logging.CRITICAL)  # the shutdown's complaints are expected
        try:
            client.cancel(list(futures))
        except Exception:  # shutting down anyway; the rows are on disk
            pass
    finally:
        bar.close()
        rows = writer.finish()
    return rows, interrupted


@dataclass
class SweepResult:
    """What a sweep gave: every row (sorted by job), the summary per cell at every radius (radius key -> cells,
    in the mission's order), the smallest radius's key, the wall time, and whether Ctrl-C cut it short."""

    rows: list[dict[str, Any]]
    summary_by_radius: dict[str, list[dict[str, Any]]]
    radius: str
    wall_s: float
    interrupted: bool


def execute(plan: SweepPlan, bar_stream: Any = sys.stderr) -> SweepResult:
    """Run a planned sweep on Dask (a local cluster or the plan's scheduler), summarise it per cell at every
    radius and write sweep.json beside the streamed sweep.csv and sweep.jsonl. Raises SweepSetupError."""
    t0_s = time.perf_counter()
    with ExitStack() as stack:
        client = open_client(stack, plan)
        rows, interrupted = run_sweep(plan, client, bar_stream)
    wall_s = time.perf_counter() - t0_s
    cells = plan.sweep.cell_axes
    radius = radius_key(min(plan.radii_m))
    # the smallest radius from its own columns (`spread_s`, `mean_arrival_s`: also in rows resumed from a table
    # written before the per-radius columns)
    by_radius = {radius_key(r): summarize(rows, cells, None if radius_key(r) == radius else r)
                 for r in plan.radii_m}
    # sweep.json: the summary and every row at the smallest radius as before (`radius_m`, `summary`, `runs` with
    # the columns of FIELDS), every radius's summary in `summary_by_radius` (its rows' columns: sweep.jsonl)
    doc = {"radius_m": radius, "radii_m": [radius_key(r) for r in plan.radii_m], "engine": plan.engine,
           "scheduler": plan.scheduler, "workers": plan.workers, "wall_s": wall_s, "cells": cells,
           "summary": by_radius[radius], "summary_by_radius": by_radius,
           "runs": [{k: r.get(k) for k in (fields((), True) if plan.inner_loop else FIELDS)} for r in rows]}
    (plan.out / "sweep.json").write_text(json.dumps(doc, indent=2))
    return SweepResult(rows, by_radius, radius, wall_s, interrupted)


def cmd_sweep(args: argparse.Namespace) -> int:
    """`rendezvous sweep`: plan, run every job on Dask, summarise per cell, write the tables."""
    try:
        plan = plan_sweep(args)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    where = plan.scheduler or f"a local cluster of {plan.workers} worker{'s' if plan.workers > 1 else ''}"
    print(f"sweep: {len(plan.jobs)} runs of {plan.sweep.base.name} (engine {plan.engine}) on {where}",
          file=sys.stderr, flush=True)
    # Ctrl-C / kill -INT stop the sweep (rows kept, exit 130) even when it was started with SIGINT ignored, as a
    # shell starts a background job and as Python then leaves it: `rendezvous run` handles it the same way
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        res = execute(plan)
    except (SweepSetupError, MissionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rows = res.rows
    print(summary_tables(res.summary_by_radius, plan.sweep.cell_axes, res.radius))
    sim_s = sum(r["sim_time_s"] or 0.0 for r in rows)
    print(f"{len(rows)} runs, {sim_s:.0f} s simulated in {res.wall_s:.1f} s wall ({sim_s / res.wall_s:.0f}x real "
          f"time overall); wrote {plan.out}/sweep.csv, sweep.jsonl, sweep.json")
    if res.interrupted:
        print(f"interrupted: {len(rows)} of {len(plan.jobs)} jobs in the table; --resume flies the rest",
              file=sys.stderr)
        return 130
    return 0 if all(r["arrived_all"] and not r["error"] for r in rows) else 1


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    """Register `sweep`."""
    s = sub.add_parser("sweep", help="many missions (seeds x N x law x weather x impairment) on Dask; one table")
    s.add_argument("mission", nargs="?", type=Path,
                   help="a sweep file (TOML with [sweep]) or the base mission TOML (default: the paper scenario)")
    s.add_argument("--uavs", help="random missions with N UAVs (one per seed), e.g. 2 or 2,5,10")
    s.add_argument("--seeds", help="seeds, e.g. 1-20 or 1,3,7: place --uavs random UAVs and seed the weather")
    s.add_argument("--law", help="comma-separated laws (default paper,logn)")
    s.add_argument("--no-protocol", action="store_true", help="fly the baseline with K_r = 1")
    s.add_argument("--compare", action="store_true", help="fly every mission with and without the protocol")
    s.add_argument("--wind", metavar="S@D,...", help="steady winds, m/s @ deg they blow FROM, e.g. 0@0,6@270")
    s.add_argument("--turbulence", metavar="LEVEL,...", help="Dryden turbulence levels, e.g. none,light")
    s.add_argument("--sensors", metavar="PRESET,...", help="sensor presets, e.g. perfect,rtk")
    s.add_argument("--inner-loop", metavar="LOOP,...",
                   help="inner loops, e.g. ideal,px4 (px4 / ardupilot: that autopilot's own loops and rotors)")
    s.add_argument("--impair", action="append", default=[], metavar="k=v,...",
                   help="a peer-link impairment (repeat for an axis; 'none' = ideal), e.g. loss=0.3,delay=100ms")
    s.add_argument("--engine", help=f"how each job flies: {' | '.join(ENGINES)} (default: the file's, else stack)")
    s.add_argument("--batch", action="store_true", help="same as --engine batch")
    s.add_argument("--workers", "--jobs", dest="workers", type=int,
                   help="local cluster size (default: a worker per core for batch, 1 for stack)")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler's workers instead")
    s.add_argument("--resume", action="store_true", help="skip the jobs already in --out's table")
    s.add_argument("--time-limit", type=float, help="simulated seconds after the start")
    s.add_argument("--timeout", type=float, default=900.0, help="wall-clock bound per full-stack run [s]")
    s.add_argument("--out", type=Path, help="output directory (default runs/sweep)")
    s.add_argument("--keep", action="store_true", help="batch: also write each run's metrics.json")
    s.set_defaults(func=cmd_sweep)
