"""`rendezvous sweep`: many missions over the cores, one table."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest


def test_sweep_runs_every_mission_and_summarises_per_law(small_sweep):
    tmp_path, proc = small_sweep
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


# The table of the sweep above as printed before the sweep code was reshaped: batch runs are deterministic, so the
# jobs as dataclasses, the split cmd_sweep, the outcome rows and the move to Dask must reproduce it to the last digit.
# captured before the reshape; the logn row changed once since, on purpose: the weather work added dK_r/dt to
# logn's reference (spread 0.04 -> 0.00 ms, mean arrival 25.332 -> 25.340 s); the paper law and no protocol are
# as they were. The p95 column came with the Dask sweep: with two seeds it is min + 0.95 (max - min),
# min = 2 mean - max: paper 90.18 + 0.95 * 169.48 = 251.19 ms, no protocol 4023.99 + 0.95 * 139.98 = 4156.97 ms.
TABLE_BEFORE_RESHAPE = """\
law    protocol runs arrived   spread@0.1 m mean    median       p95       max  mean arrival      sd
paper  yes         2       2           174.92 ms 174.92 ms 251.19 ms 259.66 ms      26.617 s   0.075
paper  no          2       2          4093.98 ms 4093.98 ms 4156.97 ms 4163.97 ms      26.619 s   0.078
logn   yes         2       2             0.00 ms   0.00 ms   0.00 ms   0.00 ms      25.340 s   0.172
logn   no          2       2          4093.98 ms 4093.98 ms 4156.97 ms 4163.97 ms      26.619 s   0.078"""


def test_small_sweep_table_is_unchanged_by_the_reshape(small_sweep):
    tmp_path, proc = small_sweep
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


# ------------------------------------------------------------------------------------ every radius
def test_a_row_carries_the_spread_and_mean_arrival_at_every_radius(tmp_path):
    """make_row / TableWriter: `spread_s@R` and `mean_arrival_s@R` for each of the sweep's radii, in the mission's
    order, after the smallest radius's `spread_s` and `mean_arrival_s` (kept: the same numbers again); a job that
    raised has them empty; the CSV's header is the row's columns."""
    import csv

    from mission.sweep.table import FIELDS, TableWriter, fields, make_row, summarize, summary_tables

    radii = (1.0, 0.5, 0.1)
    metrics = {"radii_m": list(radii), "arrived_all": True, "sim_time_s": 27.0, "wall_time_s": 1.0, "failures": [],
               "spread_s": {"1": 0.3, "0.5": 0.2, "0.1": 0.1}, "mean_arrival_s": {"1": 14.0, "0.5": 18.0, "0.1": 26.0}}
    where = {"error": "", "wall_s": 1.5, "worker": "w", "pid": 7}
    params = {"law": "paper", "protocol": True, "uavs": 2, "seed": 1, "wind_mps": 0.0, "wind_dir_deg": 0.0,
              "turbulence": "none", "sensors": "perfect", "impair": "", "time_limit_s": 90.0}
    row = make_row(0, "0000_paper_p_s1", params, {"metrics": metrics, **where}, radii)
    assert list(row) == fields(radii)
    after = fields(radii).index("mean_arrival_s") + 1
    assert fields(radii)[after:after + 7] == ["spread_s@1", "mean_arrival_s@1", "spread_s@0.5", "mean_arrival_s@0.5",
                                              "spread_s@0.1", "mean_arrival_s@0.1", "sim_time_s"]
    assert [c for c in fields(radii) if "@" not in c] == FIELDS  # the columns as they were, in their order
    assert (row["spread_s"], row["mean_arrival_s"]) == (0.1, 26.0) == (row["spread_s@0.1"], row["mean_arrival_s@0.1"])
    assert (row["spread_s@1"], row["mean_arrival_s@0.5"]) == (0.3, 18.0)
    failed = make_row(1, "0001_paper_p_s2", params, {"metrics": None, **where, "error": "RuntimeError: x"}, radii)
    assert list(failed) == fields(radii) and failed["spread_s@1"] is None and failed["mean_arrival_s@0.5"] is None
    writer = TableWriter(tmp_path, [], radii)
    writer.write(row)
    writer.write(failed)
    rows = writer.finish()
    with open(tmp_path / "sweep.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0]) == fields(radii) and table[0]["spread_s@0.5"] == "0.2" and table[1]["spread_s@0.5"] == ""
    assert [json.loads(line) for line in (tmp_path / "sweep.jsonl").read_text().splitlines()] == rows
    by_radius = {"0.1": summarize(rows, ["law"]), "1": summarize(rows, ["law"], 1.0),
                 "0.5": summarize(rows, ["law"], "0.5")}
    assert by_radius["1"][0]["spread_mean_ms"] == pytest.approx(300.0) and by_radius["0.5"][0]["mean_arrival_s"] == 18.0
    text = summary_tables(by_radius, ["law"], "0.1")
    heads = [line for line in text.splitlines() if line.startswith("law")]
    assert [h.split()[3] for h in heads] == ["spread@0.1", "spread@1", "spread@0.5"]  # the smallest first


def test_a_sweep_table_and_summary_cover_every_radius_of_the_base_mission(tmp_path):
    """A sweep file whose base mission has radii 2 and 0.3 m: sweep.csv and sweep.jsonl carry both radii's
    columns, equal to each job's own metrics.json (--keep); the printed summary has a table per radius (the
    smallest first, as always) and sweep.json every radius's summary; its `runs` keep the smallest radius's
    columns (as before)."""
    import csv

    study = tmp_path / "study.toml"
    study.write_text('[sweep]\nengine = "batch"\n\n[base.mission]\nradii_m = [2.0, 0.3]\ntime_limit_s = 40.0\n\n'
                     '[grid]\nlaw = ["paper", "logn"]\n')
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sweep", str(study), "--workers", "1", "--keep",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]
    assert len(rows) == 2
    for r in rows:
        m = json.loads((out / r["name"] / "metrics.json").read_text())
        for key in ("2", "0.3"):
            assert r[f"spread_s@{key}"] == m["spread_s"][key] and r[f"mean_arrival_s@{key}"] == m["mean_arrival_s"][key]
        assert (r["spread_s"], r["mean_arrival_s"]) == (r["spread_s@0.3"], r["mean_arrival_s@0.3"])
    with open(out / "sweep.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert {"spread_s@2", "mean_arrival_s@2", "spread_s@0.3", "mean_arrival_s@0.3"} <= set(header)
    assert proc.stdout.index("spread@0.3 m mean") < proc.stdout.index("spread@2 m mean")
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["radius_m"] == "0.3" and doc["radii_m"] == ["2", "0.3"]
    assert list(doc["summary_by_radius"]) == ["2", "0.3"]
    assert doc["summary_by_radius"]["0.3"] == doc["summary"]
    paper = next(s for s in doc["summary_by_radius"]["2"] if s["law"] == "paper")
    assert paper["spread_mean_ms"] == pytest.approx(next(r["spread_s@2"] for r in rows if r["law"] == "paper") * 1e3)
    assert "spread_s@2" not in doc["runs"][0] and "spread_s" in doc["runs"][0]
