"""`rendezvous sweep`: many missions over the cores, one table."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest


def test_sweep_runs_every_mission_and_summarises_per_law(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sweep", "--uavs", "3", "--seeds", "1-2",
                           "--law", "paper,logn", "--compare", "--batch", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    d = json.loads((tmp_path / "sweep.json").read_text())
    runs = d["runs"]
    assert len(runs) == 8 and all(r["arrived_all"] for r in runs)  # 2 laws x 2 seeds x with/without protocol
    assert sorted({(r["law"], r["protocol"], r["seed"]) for r in runs}) == sorted(
        (law, p, s) for law in ("paper", "logn") for p in (True, False) for s in (1, 2))
    summary = {(s["law"], s["protocol"]): s for s in d["summary"]}
    # the laws' known ordering on the same missions: logn << paper << no protocol
    assert summary[("logn", True)]["spread_max_ms"] < 1.0
    assert summary[("logn", True)]["spread_mean_ms"] < summary[("paper", True)]["spread_mean_ms"]
    assert summary[("paper", True)]["spread_mean_ms"] < summary[("paper", False)]["spread_mean_ms"]
    assert (tmp_path / "sweep.csv").read_text().count("\n") == 9
    assert "spread@0.1 m" in proc.stdout and "runs" in proc.stderr  # the table, and the progress bar


# The table of the sweep above as printed before the reshape (issue 11): batch runs are deterministic, so the
# jobs as dataclasses, the split cmd_sweep, the outcome rows and the move to Dask must reproduce it to the last digit.
# captured before the reshape; the logn row changed once since, on purpose: the weather issue added dK_r/dt to
# logn's reference (spread 0.04 -> 0.00 ms, mean arrival 25.332 -> 25.340 s); the paper law and no protocol are
# as they were. The p95 column came with the Dask sweep (issue 14): with two seeds it is min + 0.95 (max - min),
# min = 2 mean - max: paper 90.18 + 0.95 * 169.48 = 251.19 ms, no protocol 4023.99 + 0.95 * 139.98 = 4156.97 ms.
TABLE_BEFORE_RESHAPE = """\
law    protocol runs arrived   spread@0.1 m mean    median       p95       max  mean arrival      sd
paper  yes         2       2           174.92 ms 174.92 ms 251.19 ms 259.66 ms      26.617 s   0.075
paper  no          2       2          4093.98 ms 4093.98 ms 4156.97 ms 4163.97 ms      26.619 s   0.078
logn   yes         2       2             0.00 ms   0.00 ms   0.00 ms   0.00 ms      25.340 s   0.172
logn   no          2       2          4093.98 ms 4093.98 ms 4156.97 ms 4163.97 ms      26.619 s   0.078"""


def test_small_sweep_table_is_unchanged_by_the_reshape(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sweep", "--uavs", "3", "--seeds", "1-2",
                           "--law", "paper,logn", "--compare", "--batch", "--jobs", "1", "--keep",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith(TABLE_BEFORE_RESHAPE + "\n"), proc.stdout
    runs = json.loads((tmp_path / "sweep.json").read_text())["runs"]
    names = [f"{law}_{p}_s{s}" for law in ("paper", "logn") for p in ("p", "np") for s in (1, 2)]
    assert [r["name"] for r in runs] == [f"{k:04d}_{n}" for k, n in enumerate(names)]
    assert list(runs[0]) == ["job", "name", "law", "protocol", "uavs", "seed", "wind_mps", "wind_dir_deg",
                             "turbulence", "sensors", "impair", "time_limit_s", "arrived_all", "spread_s",
                             "mean_arrival_s", "sim_time_s", "flight_wall_s", "failures", "error", "wall_s", "worker",
                             "pid"]
    for r in runs:  # --keep: each batch run's metrics.json, whose spread is the row's
        m = json.loads((tmp_path / r["name"] / "metrics.json").read_text())
        assert m["spread_s"]["0.1"] == r["spread_s"] and m["law"] == r["law"] and m["protocol"] == r["protocol"]


def test_sweep_jobs_are_dataclasses_and_a_stack_job_is_a_run_command(tmp_path):
    """plan_sweep: laws x protocols x seeds as SweepJob; a full-stack job is `rendezvous run` of its mission."""
    from mission.cli.main import build_parser
    from mission.spec.schema import MissionError
    from mission.sweep.engine import SweepJob, stack_argv
    from mission.sweep.runner import plan_sweep

    parser = build_parser()
    args = parser.parse_args(["sweep", "--uavs", "4", "--seeds", "3,5", "--law", "logn", "--compare",
                              "--time-limit", "30", "--out", str(tmp_path)])
    plan = plan_sweep(args)
    assert plan.workers == 1 and plan.engine == "stack"  # full stack: one at a time, as before
    assert [(j.name, j.params["protocol"], j.params["seed"]) for j in plan.jobs] == [
        ("0000_logn_p_s3", True, 3), ("0001_logn_p_s5", True, 5), ("0002_logn_np_s3", False, 3),
        ("0003_logn_np_s5", False, 5)]
    job = plan.jobs[2]
    assert isinstance(job, SweepJob) and job.out == str(tmp_path / "0002_logn_np_s3")
    assert stack_argv(job, "m.toml")[1:] == ["-m", "mission.cli", "run", "m.toml", "--quiet", "--out", job.out,
                                             "--clock", "lockstep", "--no-protocol"]
    m = job.mission()
    assert m.name == "random-n4-s3" and m.time_limit_s == 30.0 and not m.protocol and m.law == "logn"
    assert m.vehicles == load_random(4, 3).vehicles and m.environment.seed == 3  # the seed seeds the weather too
    assert plan.rows[2] == {"law": "logn", "protocol": False, "uavs": 4, "seed": 3, "wind_mps": 0.0,
                            "wind_dir_deg": 0.0, "turbulence": "none", "sensors": "perfect", "impair": "",
                            "time_limit_s": 30.0}
    for argv, text in ((["--law", "fast"], "--law: expected one of paper, logn, got 'fast'"),
                       (["--uavs", "1"], "--uavs: must be an integer in [2, 250], got 1"),
                       (["--wind", "6"], "--wind: --wind '6': expected SPEED@DIR (m/s @ deg the wind blows from), "
                                         "e.g. 6@270"),
                       (["--impair", "vehicle:loss=0.1"], "--impair: the sweep impairs the peer link only (peers:...)"),
                       (["--engine", "warp"], "--engine: expected one of batch, stack, fleet, got 'warp'")):
        with pytest.raises(MissionError, match="^" + re.escape(text) + "$"):
            plan_sweep(parser.parse_args(["sweep", *argv]))


def load_random(n: int, seed: int):
    from mission.spec.schema import load, random_mission

    return random_mission(load(None), n, seed)
