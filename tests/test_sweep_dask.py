"""`rendezvous sweep` on dask.distributed: a local cluster, an existing cluster (a real `dask scheduler` and two
`dask worker` processes on loopback), the same table whatever the workers, Ctrl-C and --resume, failed jobs.

Every job is a short batch-engine flight (the paper scenario, arrival at 1 m ends it after ~17 s simulated) so
the whole file stays well under a minute. Ports are ephemeral (--port 0, the real address read from the
scheduler file; dashboards on port 0); every process started here is stopped by its PID.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import _stop

SWEEP = """\
[sweep]
engine = "batch"
seed = 3

[base.mission]
radii_m = [1.0]  # the batch run stops once every UAV is inside 1 m: short jobs

[grid]
law = ["paper", "logn"]

[random]
count = 2
wind_mps = { uniform = [0.0, 4.0] }
wind_dir_deg = { uniform = [0.0, 360.0] }
seed = { int = [1, 1000] }
sensors = ["perfect", "mocap"]
"""
DRAWN = ("wind_mps", "wind_dir_deg", "seed", "sensors")


def sweep(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mission.cli", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)


def rows_of(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]


def same_sweep(rows: list[dict]) -> list[dict]:
    """A table without what depends on the run (wall times, which worker): what must not change."""
    from mission.sweep.table import RUN_DEPENDENT

    return [{k: v for k, v in r.items() if k not in RUN_DEPENDENT} for r in rows]


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sweepfile") / "study.toml"
    p.write_text(SWEEP)
    return p


@pytest.fixture(scope="module")
def reference(sweep_file, tmp_path_factory) -> list[dict]:
    """The sweep on a local cluster of one worker."""
    out = tmp_path_factory.mktemp("ref")
    proc = sweep(str(sweep_file), "--workers", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = rows_of(out)
    assert [r["job"] for r in rows] == list(range(4)) and all(r["arrived_all"] and not r["error"] for r in rows)
    return rows


def test_two_local_workers_give_the_table_of_one(sweep_file, reference, tmp_path):
    from mission.sweep.spec import draws, load_sweep

    proc = sweep(str(sweep_file), "--workers", "2", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = rows_of(tmp_path)
    assert same_sweep(rows) == same_sweep(reference)
    assert len({r["worker"] for r in rows}) == 2 and len({r["pid"] for r in rows}) == 2  # both workers flew
    assert len({r["pid"] for r in reference}) == 1 and reference[0]["pid"] != os.getpid()  # a worker process
    # the draws are the sweep's (its seed and the draw's index), computed here without any worker, and the same
    # two draws in both law cells: jobs 0-1 paper, 2-3 logn
    expected = draws(load_sweep(sweep_file))
    for r in rows:
        assert {k: r[k] for k in DRAWN} == expected[r["job"] % 2] and r["law"] == ("paper", "logn")[r["job"] // 2]
        assert 0.0 <= r["wind_mps"] <= 4.0 and 1 <= r["seed"] <= 1000
    assert len({r["wind_mps"] for r in rows}) == 2
    with open(tmp_path / "sweep.csv", newline="") as fh:  # the CSV is the same table, sorted by job too
        table = list(csv.DictReader(fh))
    assert [(int(c["job"]), c["name"], float(c["spread_s"])) for c in table] == [
        (r["job"], r["name"], r["spread_s"]) for r in rows]
    summary = json.loads((tmp_path / "sweep.json").read_text())["summary"]
    assert [(s["law"], s["runs"], s["arrived"]) for s in summary] == [("paper", 2, 2), ("logn", 2, 2)]
    for s in summary:
        spreads = sorted(r["spread_s"] * 1e3 for r in rows if r["law"] == s["law"])
        # p95 of two values, linear between the order statistics: x1 + 0.95 (x2 - x1)
        assert s["spread_p95_ms"] == pytest.approx(spreads[0] + 0.95 * (spreads[1] - spreads[0]), rel=1e-12)
        assert "p95" in proc.stdout and "[####" in proc.stderr and "eta" in proc.stderr


def _scheduler_address(path: Path, proc: subprocess.Popen, timeout_s: float = 30.0) -> str:
    """The address the scheduler bound (--port 0), from its scheduler file (read again if caught half-written)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, "dask scheduler died"
        try:
            return json.loads(path.read_text())["address"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.05)
    raise AssertionError("dask scheduler wrote no scheduler file")


def test_a_sweep_runs_on_an_existing_dask_cluster(sweep_file, reference, tmp_path):
    from distributed import Client

    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "stdin": subprocess.DEVNULL}
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)], **quiet)]
    try:
        address = _scheduler_address(sched_file, procs[0])
        assert address.startswith("tcp://127.0.0.1:") and not address.endswith(":8786")
        for name in ("w1", "w2"):
            procs.append(subprocess.Popen([*dask, "worker", address, "--name", name, "--nthreads", "1", "--no-nanny",
                                           "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60"],
                                          **quiet))
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        out = tmp_path / "out"
        proc = sweep(str(sweep_file), "--scheduler", address, "--out", str(out))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert f"on {address}" in proc.stderr
        rows = rows_of(out)
        assert same_sweep(rows) == same_sweep(reference)
        assert {r["pid"] for r in rows} == {procs[1].pid, procs[2].pid}  # the rows came from both `dask worker`s
        assert len({r["worker"] for r in rows}) == 2
    finally:
        for p in reversed(procs):
            _stop(p)


def test_ctrl_c_keeps_the_rows_and_resume_flies_only_the_rest(tmp_path):
    """Ctrl-C after the first row: exit 130 with the rows so far on disk; --resume flies only the rest. Ten jobs
    on one worker leave the interrupt seconds of margin even on a loaded machine. The sweep is started here with
    SIGINT ignored, as a shell starts a background job (`cmd &`): it must still stop on SIGINT."""
    study = tmp_path / "study10.toml"
    study.write_text(SWEEP.replace("count = 2", "count = 5"))
    n_jobs = 10
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "sweep", str(study), "--workers", "1",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        table = out / "sweep.jsonl"
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and proc.poll() is None:
            if table.exists() and table.read_text().count("\n") >= 1:
                break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGINT)
        out_text, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # its own session: the sweep and its cluster's workers
            proc.wait(timeout=10)
    assert proc.returncode == 130, out_text + err
    kept = rows_of(out)
    assert 1 <= len(kept) < n_jobs, "the interrupt must land mid-sweep"
    assert all(not r["error"] for r in kept)
    with open(out / "sweep.csv", newline="") as fh:
        assert [int(c["job"]) for c in csv.DictReader(fh)] == [r["job"] for r in kept]
    again = sweep(str(study), "--workers", "1", "--resume", "--out", str(out))
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"resume: {len(kept)} of {n_jobs} jobs already in" in again.stderr
    rows = rows_of(out)
    assert [r["job"] for r in rows] == list(range(n_jobs)) and all(not r["error"] for r in rows)
    by_job = {r["job"]: r for r in rows}
    for k in kept:  # not flown again: the very row, wall time and worker pid included
        assert by_job[k["job"]] == k
    assert {r["pid"] for r in rows if r["job"] not in {k["job"] for k in kept}}.isdisjoint({k["pid"] for k in kept})


def fly_flaky(jobs):
    """A test engine: seed 2 raises (the whole chunk), the others fly in batch."""
    from mission.sweep.engine import fly_batch

    if any(j.params["seed"] == 2 for j in jobs):
        raise RuntimeError("seed 2 is cursed")
    return fly_batch(jobs)


def test_a_failing_job_is_a_row_with_its_error_and_resume_flies_it_again(tmp_path, monkeypatch):
    from distributed import Client, LocalCluster

    from mission.cli.main import build_parser
    from mission.sweep import engine as sweepengine
    from mission.sweep.runner import plan_sweep, run_sweep

    monkeypatch.setitem(sweepengine.ENGINES, "flaky", sweepengine.EngineSpec(f"{__name__}:fly_flaky"))
    parser = build_parser()
    argv = ["sweep", "--law", "logn", "--uavs", "2", "--seeds", "1-3", "--time-limit", "1", "--out", str(tmp_path)]
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0") as lc, \
            Client(lc) as client:
        rows, interrupted = run_sweep(plan_sweep(parser.parse_args([*argv, "--engine", "flaky"])), client,
                                      bar_stream=open(os.devnull, "w"))
        assert not interrupted and [r["seed"] for r in rows] == [1, 2, 3]
        assert rows[1]["error"] == "RuntimeError: seed 2 is cursed" and rows[1]["sim_time_s"] is None
        assert not rows[1]["arrived_all"] and rows[1]["worker"].startswith("inproc://")
        for r in (rows[0], rows[2]):  # the others flew: 1 s simulated after the start, not arrived, no error
            assert not r["error"] and r["sim_time_s"] == pytest.approx(1.0, abs=0.05) and not r["arrived_all"]
        assert rows_of(tmp_path) == rows
        again, _ = run_sweep(plan_sweep(parser.parse_args([*argv, "--engine", "batch", "--resume"])), client,
                             bar_stream=open(os.devnull, "w"))
    assert again[0] == rows[0] and again[2] == rows[2]  # kept as they were
    assert not again[1]["error"] and again[1]["sim_time_s"] == pytest.approx(1.0, abs=0.05)


def fly_or_die(jobs):
    """A test engine: the worker process running seed 3 dies (as on an out-of-memory kill). The last seed: on one
    worker thread the others have finished by then, so none of them was processing on the worker that died (an
    earlier seed let the scheduler's next task share its death now and then: a KilledWorker row too)."""
    from mission.sweep.engine import fly_batch

    if any(j.params["seed"] == 3 for j in jobs):
        os._exit(1)
    return fly_batch(jobs)


def test_a_job_whose_worker_dies_is_a_row_too(tmp_path, monkeypatch):
    """The worker process dies mid-job: Dask gives up on that task (allowed-failures 0 here, 3 by default), the
    nanny starts a new worker, and the job is a row with the error; the other jobs fly. Worker saturation 1.0:
    the worker holds only the task it runs (Dask's default 1.1 hands a one-thread worker a second one, which
    would die with it and, with no retries allowed here, be a KilledWorker row as well)."""
    import dask
    from distributed import Client, LocalCluster

    from mission.cli.main import build_parser
    from mission.sweep import engine as sweepengine
    from mission.sweep.runner import plan_sweep, run_sweep

    monkeypatch.setitem(sweepengine.ENGINES, "mortal", sweepengine.EngineSpec(f"{__name__}:fly_or_die"))
    args = build_parser().parse_args(["sweep", "--law", "logn", "--uavs", "2", "--seeds", "1-3", "--time-limit",
                                      "1", "--engine", "mortal", "--out", str(tmp_path)])
    config = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    with dask.config.set(config), \
            LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                         dashboard_address="127.0.0.1:0", silence_logs=50) as lc, Client(lc) as client:
        rows, _ = run_sweep(plan_sweep(args), client, bar_stream=open(os.devnull, "w"))
    assert [r["seed"] for r in rows] == [1, 2, 3] and rows_of(tmp_path) == rows
    assert rows[2]["error"].startswith("KilledWorker") and rows[2]["sim_time_s"] is None
    assert not rows[0]["error"] and not rows[1]["error"] and rows[0]["sim_time_s"] == pytest.approx(1.0, abs=0.05)


def test_without_dask_the_sweep_names_the_extra(tmp_path):
    probe = ("import sys; sys.modules['distributed'] = None\n"
             "from mission.cli.main import main\n"
             f"sys.exit(main(['sweep', '--batch', '--law', 'logn', '--out', {str(tmp_path)!r}]))\n")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.splitlines()[-1] == ("error: rendezvous sweep runs on Dask, which is not installed: "
                                            "pip install -e '.[sweep]' (or pip install 'dask[distributed]')")


@pytest.mark.parametrize(("text", "error"), [
    ("[sweep]\n[grid]\nlaw = ['paper', 'fast']\n", "grid.law[1]: expected one of paper, logn, got 'fast'"),
    ("[sweep]\n[random]\ncount = 2\nwind_mps = { uniform = [5.0, 1.0] }\n",
     "random.wind_mps.uniform: must be [lo, hi] with lo <= hi, got [5.0, 1.0]"),
    ("[sweep]\n[random]\ncount = 2\nuavs = { int = [1, 4] }\n",
     "random.uavs.int: must be an integer in [2, 250], got 1"),
    ("[sweep]\n[grid]\nseed = [1]\n[random]\ncount = 1\nseed = { int = [1, 9] }\n",
     "random.seed: also a [grid] axis; give it in one of them"),
    ("[sweep]\n[base.mission]\nradii_m = 3\n",
     "base: mission.radii_m: must be a non-empty list of positive numbers, got 3"),
    ("[sweep]\n[grids]\n", "grids: unknown table (allowed: sweep, base, grid, random)"),
    ("[sweep]\n[grid]\nwind = ['6']\n", "grid.wind[0]: --wind '6': expected SPEED@DIR"),
])
def test_sweep_file_errors_name_the_field(tmp_path, text, error):
    from mission.spec.schema import MissionError
    from mission.sweep.spec import load_sweep

    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(MissionError) as exc:
        load_sweep(p)
    assert str(exc.value).startswith(f"{p}: {error}"), str(exc.value)


def test_the_readme_sweep_file_is_a_valid_sweep(tmp_path):
    """The README's sweep file example plans as it says: 2 laws x 2 sizes x 2 sensor presets x 50 draws."""
    from mission.cli.main import build_parser
    from mission.sweep.runner import plan_sweep

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = readme[readme.index("  ```toml\n  [sweep]") + len("  ```toml\n"):]
    block = block[:block.index("  ```\n")]
    (tmp_path / "study.toml").write_text("\n".join(line[2:] for line in block.splitlines()))
    paper = Path(__file__).resolve().parents[1] / "mission/spec/paper.toml"
    (tmp_path / "mission.toml").write_text(paper.read_text())
    plan = plan_sweep(build_parser().parse_args(["sweep", str(tmp_path / "study.toml")]))
    assert len(plan.jobs) == 2 * 2 * 2 * 50 and plan.engine == "batch"
    assert plan.sweep.cell_axes == ["law", "protocol", "uavs", "sensors"]
    assert plan.jobs[0].mission().radii_m == (1.0, 0.1)
    assert all(0.0 <= r["wind_mps"] <= 8.0 and r["turbulence"] in ("none", "light") for r in plan.rows.values())
