"""`rendezvous sweep`: many missions over the cores, one table."""

from __future__ import annotations

import json
import subprocess
import sys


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
