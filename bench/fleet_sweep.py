"""The 2000-mission sweep: `rendezvous sweep --engine fleet --uavs 2 --seeds 1-1000` (2000 missions: paper and logn),
its wall time beside the 2-minute target, and a check that every mission arrived. A benchmark, not a test: it
takes 70-100 s on this 2-core machine (moved out of the default test run, which it pushed past 10 minutes).

    python bench/fleet_sweep.py [--seeds 1-1000] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-1000")
    ap.add_argument("--workers", type=int, help="local cluster size (default: the sweep's, a worker per core)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        argv = [sys.executable, "-m", "mission.cli", "sweep", "--engine", "fleet", "--uavs", "2", "--seeds", a.seeds,
                "--out", tmp] + (["--workers", str(a.workers)] if a.workers else [])
        t0 = time.perf_counter()
        p = subprocess.run(argv, capture_output=True, text=True, stdin=subprocess.DEVNULL)
        wall_s = time.perf_counter() - t0
        if p.returncode != 0:
            print(p.stdout[-2000:] + p.stderr[-2000:], file=sys.stderr)
            return 1
        rows = [json.loads(line) for line in (Path(tmp) / "sweep.jsonl").read_text().splitlines()]
    arrived = sum(1 for r in rows if r["arrived_all"] and not r["error"])
    print(f"rendezvous sweep --engine fleet --uavs 2 --seeds {a.seeds}: {len(rows)} missions, {arrived} arrived, "
          f"{wall_s:.1f} s wall (target <= 120 s for seeds 1-1000)")
    return 0 if arrived == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
