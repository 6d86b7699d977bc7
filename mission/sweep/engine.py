"""How a sweep flies its jobs: engines, and the task a Dask worker runs.

An engine is a plain function `fly(jobs: list[SweepJob]) -> list[dict | BaseException]`: one result per job, in
the same order, each the metrics of that mission (the `metrics.json` interface of mission/analysis/metrics.py; the row
uses `arrived_all`, `radii_m`, `spread_s`, `mean_arrival_s`, `sim_time_s`, `wall_time_s`, `failures`) or the
exception that job raised. It must be a module-level function (workers import it by name: every worker host
needs this project installed), and each result must depend on its job alone (not on the other jobs of the chunk,
nor on the worker), so a sweep's table is the same whatever the chunking or the number of workers. An engine
that flies many missions at once (as arrays) takes a chunk of jobs per task: `EngineSpec.chunk`.

Registering one is one entry of `ENGINES`, e.g. the fleet engine:

    "fleet": EngineSpec("mission.engines.fleet:fly_fleet", chunk=256, per_core=True),

`job.mission()` is the Mission to fly (lockstep), `job.impairment()` its peer-link impairment (None: ideal),
`job.protocol` whether the protocol is on.
"""

from __future__ import annotations

import importlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mission.net.impair import Impairment
from mission.spec.schema import Mission, to_toml
from mission.stack.rundir import RunDir
from mission.sweep.spec import job_impairment, job_mission


@dataclass(frozen=True)
class SweepJob:
    """What a worker needs to fly one job: plain, picklable data (the base mission as TOML text)."""

    job: int
    name: str
    params: dict[str, Any]  # mission/sweep/spec.PARAMS; None = the base mission's value
    base_toml: str
    out: str | None = None  # this job's run directory (stack: always; batch: with --keep); on the worker's host
    timeout_s: float = 900.0  # wall-clock bound of one full-stack run

    def mission(self) -> Mission:
        """The mission this job flies."""
        return job_mission(self.base_toml, self.params)

    def impairment(self) -> Impairment | None:
        """The job's peer-link impairment."""
        return job_impairment(self.params)

    @property
    def protocol(self) -> bool:
        return self.mission().protocol


Fly = Callable[[list[SweepJob]], list[Any]]


@dataclass(frozen=True)
class EngineSpec:
    """An engine: its function ("module:function"), jobs per task, and whether the default is a worker per core
    (else one worker: a full-stack job is itself several processes)."""

    fly: str
    chunk: int = 1
    per_core: bool = True

    def function(self) -> Fly:
        """The engine's function (imported here, pickled by name to the workers)."""
        module, _, name = self.fly.partition(":")
        return getattr(importlib.import_module(module), name)


def fly_batch(jobs: list[SweepJob]) -> list[Any]:
    """In-process batch mode (mission/engines/batch.py: the flight software's cores, wired in memory), one by one."""
    from mission.engines.batch import Batch

    out: list[Any] = []
    for job in jobs:
        try:
            m = job.mission()
            res = Batch(m, protocol=m.protocol, peer_impairment=job.impairment()).run()
            if job.out:
                d = RunDir(job.out)
                d.path.mkdir(parents=True, exist_ok=True)
                d.metrics_json.write_text(json.dumps(res, indent=2))
            out.append(res)
        except Exception as exc:  # one bad job must not take its chunk with it
            out.append(exc)
    return out


def stack_argv(job: SweepJob, mission_file: str) -> list[str]:
    """`rendezvous run` of one job (the whole stack: simulator and companion processes)."""
    argv = [sys.executable, "-m", "mission.cli", "run", mission_file, "--quiet", "--out", str(job.out),
            "--clock", "lockstep"]
    if not job.protocol:
        argv.append("--no-protocol")
    if job.params["impair"]:
        argv += ["--impair", "peers:" + job.params["impair"]]
    return argv


def fly_stack(jobs: list[SweepJob]) -> list[Any]:
    """Each job as a `rendezvous run` subprocess of its mission file (bounded by the job's timeout)."""
    out: list[Any] = []
    for job in jobs:
        try:
            d = RunDir(str(job.out) if job.out else tempfile.mkdtemp(prefix=f"sweep-{job.name}-"))
            d.path.mkdir(parents=True, exist_ok=True)
            job = SweepJob(job.job, job.name, job.params, job.base_toml, str(d.path), job.timeout_s)
            mission_file = d.path / "sweep_mission.toml"
            mission_file.write_text(to_toml(job.mission()))
            try:
                subprocess.run(stack_argv(job, str(mission_file)), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, timeout=job.timeout_s)
                timed_out = False
            except subprocess.TimeoutExpired:  # subprocess.run kills the launcher; its children die with it
                timed_out = True
            res = json.loads(d.metrics_json.read_text()) if d.metrics_json.exists() else {}
            if timed_out:
                res["failures"] = [*res.get("failures", []), f"timeout {job.timeout_s:.0f} s"]
            if not res:
                raise RuntimeError(f"rendezvous run wrote no {d.metrics_json}")
            out.append(res)
        except Exception as exc:
            out.append(exc)
    return out


ENGINES: dict[str, EngineSpec] = {
    "batch": EngineSpec("mission.sweep.engine:fly_batch", chunk=1, per_core=True),
    "stack": EngineSpec("mission.sweep.engine:fly_stack", chunk=1, per_core=False),
    "fleet": EngineSpec("mission.engines.fleet:fly_fleet", chunk=256, per_core=True),  # many missions as arrays
}


def _worker_address() -> str:
    """The Dask worker this runs on (its address), or host:pid outside Dask."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"{socket.gethostname()}:{os.getpid()}"


def run_chunk(fly: Fly, jobs: list[SweepJob]) -> list[dict[str, Any]]:
    """The task a worker runs: fly a chunk, and give each job's outcome as (job, metrics or error, wall time,
    worker, pid). An engine that raises turns into an error for every job of the chunk, never a lost job."""
    t0_s = time.perf_counter()
    try:
        results = fly(jobs)
        if len(results) != len(jobs):
            raise RuntimeError(f"engine returned {len(results)} results for {len(jobs)} jobs")
    except Exception as exc:
        results = [exc] * len(jobs)
    wall_s = (time.perf_counter() - t0_s) / max(1, len(jobs))  # a chunk's wall time, shared evenly
    worker, pid = _worker_address(), os.getpid()
    out = []
    for job, res in zip(jobs, results):
        if isinstance(res, BaseException):
            out.append({"job": job.job, "metrics": None, "error": f"{type(res).__name__}: {res}",
                        "wall_s": wall_s, "worker": worker, "pid": pid})
        else:
            out.append({"job": job.job, "metrics": res, "error": "", "wall_s": wall_s, "worker": worker,
                        "pid": pid})
    return out


def dask_setup(worker: Any) -> None:
    """Preload of the sweep's own local workers: Ctrl-C is the sweep's to handle (it flushes the table, then
    closes the cluster); a worker process that took the terminal's SIGINT itself would die mid-job."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread (an in-process worker): nothing to do
        pass
