"""Arrival spread against peer-link loss and delay for the paper scenario (full MAVLink stack, lockstep; the
hub relay's delays run in simulation time). Every cell must complete and arrive.

Run: .venv/bin/python bench/impair.py [--law logn|paper] [--json bench/impair.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

LOSSES = (0.0, 0.1, 0.3, 0.5)
DELAYS_MS = (0, 20, 100, 250)


def cell(law: str, loss: float, delay_ms: int, seed: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        args = [sys.executable, "-m", "mission.cli", "run", "--quiet", "--law", law, "--out", d]
        if loss or delay_ms:
            args += ["--impair", f"peers:loss={loss},delay={delay_ms}ms,seed={seed}"]
        proc = subprocess.run(args, capture_output=True, text=True, timeout=900)
        m = json.loads((Path(d) / "metrics.json").read_text())
        m["exit_code"] = proc.returncode
        return m


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--law", default="logn", choices=["logn", "paper"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=Path(__file__).with_name("impair.json"))
    a = ap.parse_args()
    table = {}
    print(f"spread at 0.1 m [ms], paper scenario, law {a.law}, peer link impaired (rows: loss, columns: delay)")
    print("loss \\ delay " + "".join(f"{d:>10} ms" for d in DELAYS_MS))
    ok = True
    for loss in LOSSES:
        cells = []
        for delay in DELAYS_MS:
            m = cell(a.law, loss, delay, a.seed)
            s = m["spread_s"]["0.1"]
            ok &= m["arrived_all"] and m["exit_code"] == 0
            table[f"{loss}/{delay}"] = {"spread_s": s, "mean_arrival_s": m["mean_arrival_s"]["0.1"],
                                        "arrived_all": m["arrived_all"]}
            cells.append(f"{'-' if s is None else f'{s * 1e3:.2f}':>13}")
        print(f"{int(loss * 100):>10} % " + "".join(cells), flush=True)
    a.json.write_text(json.dumps({"law": a.law, "cells": table}, indent=2))
    print("every cell arrived" if ok else "SOME CELLS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
