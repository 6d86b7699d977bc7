"""`rendezvous sweep --engine fleet`: the fleet as a sweep engine on the local Dask cluster. Its rows equal the
batch engine's (every arrival within tests/test_fleet.py's SAME_LOOP_S = 10 us, 20x the float32 gap measured
between the two engines: a mean of arrivals is within 10 us, a spread, the difference of two, within 20 us). The
2000-mission sweep of 1000 seeds is `python bench/fleet_sweep.py` (70-100 s: a benchmark)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from conftest import SMALL_SWEEP
from test_fleet import SAME_LOOP_S


def sweep(*args: str, timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mission.cli", "sweep", *args], capture_output=True, text=True,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)


def rows_of(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "sweep.jsonl").read_text().splitlines()]


def test_fleet_engine_rows_equal_the_batch_engines(tmp_path: Path, small_sweep) -> None:  # noqa: ANN001
    """`sweep --engine fleet` gives the batch sweep's rows (the shared one of conftest: 3 UAVs, seeds 1-2, both
    laws with and without the protocol), arrivals within the fleet's bounds."""
    p = sweep(*SMALL_SWEEP, "--engine", "fleet", "--workers", "1", "--out", str(tmp_path / "fleet"), timeout_s=300.0)
    assert p.returncode == 0, p.stdout + p.stderr
    fleet, batch = rows_of(tmp_path / "fleet"), rows_of(small_sweep[0])
    assert len(fleet) == len(batch) == 8  # 2 missions x 2 laws x protocol on/off
    for f, b in zip(fleet, batch):
        assert (f["job"], f["name"], f["arrived_all"], f["failures"], f["sim_time_s"], f["error"]) == \
            (b["job"], b["name"], b["arrived_all"], b["failures"], b["sim_time_s"], b["error"])
        assert abs(f["spread_s"] - b["spread_s"]) <= 2 * SAME_LOOP_S, (f["name"], f["spread_s"], b["spread_s"])
        assert abs(f["mean_arrival_s"] - b["mean_arrival_s"]) <= SAME_LOOP_S, (f["name"], f["mean_arrival_s"],
                                                                              b["mean_arrival_s"])
