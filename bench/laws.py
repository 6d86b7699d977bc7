"""Law comparison: paper (eq 37) vs logn, per scenario and link condition, from three independent computations
measured side by side in one run: the full MAVLink stack (`rendezvous run`, lockstep, processes + UDP), the
in-process batch mode (same cores, no sockets) and, on ideal links, the scipy reference of tests/reference.py.

Run: .venv/bin/python -m bench.laws [--seeds 5] [--quick] [--json bench/laws.json]   (or bench/laws.py)
Prints a table: spread at 0.1 m (ms), mean arrival (s), peak tilt (deg) and time at the tilt limit (s).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from types import ModuleType

if __name__ == "__main__" and not __package__:
    # `python bench/laws.py` is `python -m bench.laws` from the root (bench/run.py says why)
    import runpy

    sys.path[0] = str(Path(__file__).resolve().parent.parent)
    runpy.run_module("bench.laws", run_name="__main__", alter_sys=True)
    raise SystemExit(0)

from mission.engines.batch import Batch
from mission.net.impair import Impairment
from mission.spec.schema import load, random_mission

ROOT = Path(__file__).resolve().parents[1]

LOSSY = "peers:loss=0.3,delay=100ms,seed=7"


def stack(law: str, scenario: tuple[str, int], lossy: bool) -> dict:
    with tempfile.TemporaryDirectory() as d:
        args = [sys.executable, "-m", "mission.cli", "run", "--quiet", "--law", law, "--out", d]
        if scenario[0] == "n10":
            args += ["--uavs", "10", "--seed", str(scenario[1])]
        if lossy:
            args += ["--impair", LOSSY]
        subprocess.run(args, check=False, capture_output=True, timeout=900)
        return json.loads((Path(d) / "metrics.json").read_text())


def batch(law: str, scenario: tuple[str, int], lossy: bool) -> dict:
    m = replace(load(), law=law)
    if scenario[0] == "n10":
        m = random_mission(m, 10, scenario[1])
    imp = Impairment(loss=0.3, delay_s=0.1, seed=7) if lossy else None
    return Batch(m, peer_impairment=imp).run()


def _reference_module() -> ModuleType:
    """tests/reference.py, loaded from its file (tests/ is not a package, and sys.path stays as it is)."""
    if (mod := sys.modules.get("reference")) is None:
        spec = importlib.util.spec_from_file_location("reference", ROOT / "tests" / "reference.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules["reference"] = mod  # before it runs: its dataclasses look their module up
        spec.loader.exec_module(mod)
    return mod


def reference(law: str, scenario: tuple[str, int]) -> float | None:
    ref = _reference_module()
    m = load() if scenario[0] == "paper" else random_mission(load(), 10, scenario[1])
    ts, rho, _ = ref.simulate([v.start_m for v in m.vehicles], [v.altitude_m for v in m.vehicles], law=law,
                              t_end=30.0)
    t = [ref.crossing(ts, r, 0.1) for r in rho]
    return None if None in t else max(t) - min(t)


def summary(runs: list[dict]) -> dict:
    """Means over the runs (spread only if every run arrived); tilt figures over what was recorded."""
    spreads = [r["spread_s"]["0.1"] for r in runs]
    ok = [s for s in spreads if s is not None]
    means = [r["mean_arrival_s"]["0.1"] for r in runs if r["mean_arrival_s"]["0.1"] is not None]
    tilts = [v for r in runs for v in r["peak_tilt_deg"].values() if v is not None]
    limits = [max(vals) for r in runs if (vals := [v for v in r["time_at_tilt_limit_s"].values() if v is not None])]
    return {
        "spread_ms": statistics.mean(ok) * 1e3 if ok and len(ok) == len(spreads) else None,
        "arrived": f"{len(ok)}/{len(spreads)}",
        "mean_arrival_s": statistics.mean(means) if means else None,
        "peak_tilt_deg": max(tilts) if tilts else None,
        "at_limit_s": statistics.mean(limits) if limits else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="batch + reference only (no processes)")
    ap.add_argument("--no-reference-n10", action="store_true", help="skip the (slow) scipy reference for N = 10")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "laws.json")
    a = ap.parse_args()
    scenarios = {"paper": [("paper", 0)], "n10": [("n10", s) for s in range(1, a.seeds + 1)]}
    rows = []
    for name, group in scenarios.items():
        for lossy in (False, True):
            for law in ("paper", "logn"):
                row = {"scenario": name, "link": "30% loss, 100 ms" if lossy else "ideal", "law": law}
                row["batch"] = summary([batch(law, sc, lossy) for sc in group])
                if not a.quick:
                    row["stack"] = summary([stack(law, sc, lossy) for sc in group])
                if not lossy and not (name == "n10" and a.no_reference_n10):
                    refs = [reference(law, sc) for sc in group]
                    row["reference_spread_ms"] = statistics.mean(refs) * 1e3 if None not in refs else None
                rows.append(row)
                print(_fmt(row), flush=True)
    a.json.write_text(json.dumps(rows, indent=2))
    print(f"wrote {a.json}")
    return 0


def _fmt(row: dict) -> str:
    def f(v, p=2):
        return "-" if v is None else f"{v:.{p}f}"

    st = row.get("stack", {})
    b = row["batch"]
    return (f"{row['scenario']:>6} | {row['link']:>16} | {row['law']:>5} | arrived {st.get('arrived', b['arrived'])}"
            f" | spread ms: stack {f(st.get('spread_ms'))}"
            f" batch {f(b['spread_ms'])} ref {f(row.get('reference_spread_ms'))} | mean arrival "
            f"{f(st.get('mean_arrival_s', b['mean_arrival_s']))} s | peak tilt "
            f"{f(st.get('peak_tilt_deg', b['peak_tilt_deg']), 1)} deg | at limit "
            f"{f(st.get('at_limit_s', b['at_limit_s']))} s")


if __name__ == "__main__":
    sys.exit(main())
