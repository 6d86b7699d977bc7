"""Weather sweep: how simultaneous the rendezvous stays in wind, turbulence and sensor noise, per law.

For every cell wind {0, 3, 6 m/s} x turbulence {none, light, moderate} x sensors {perfect, rtk, gps}, each law
(paper, logn, and no protocol) flies `--seeds` seeded missions in batch mode (the same cores as the stack, in
lockstep): the paper scenario (N = 2; the seed only changes the weather and the noise) and `--uavs` random
missions. It reports the spread at 1 m and 0.1 m, the mean arrival, the minimum pairwise separation, and the
noise floor of the spread next to it:

    floor(R) = sqrt(2) * sqrt(sigma_sensor^2 + sigma_track^2) / (k1 * R)

sigma_sensor is the measured error of the distance each companion computes (its telemetry, noise and latency
included, against the ground truth), sigma_track the measured tracking error (true distance minus the distance
of the companion's own unicycle reference: what turbulence does to the flight), both over the final approach
rho < 2R; k1 R is the approach speed at R (K ~ 1 there). Two UAVs whose distances are off by independent errors
of that size cannot cross R closer in time than that, whatever the law: a spread within ~2x of the floor is at
the floor.

Run: .venv/bin/python bench/weather.py [--seeds 5] [--uavs 10] [--scenario both|paper|uavs]
         [--cells "6,light,rtk;0,none,gps"] [--append] [--quick] [--json bench/weather.json]
(`--cells`: only those wind,turbulence,sensors cells; `--set KEY=VALUE`: a [gains] or mission field changed in
every mission, e.g. `--set observer_pole=12 --set logn_c=15`; `--append`: merge the rows into the JSON file, replacing
rows of the same scenario, law and cell, so a grid too long for one sitting is run in parts.)
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mission import metrics as mx  # noqa: E402
from mission.batch import Batch  # noqa: E402
from mission.spec import Environment, Mission, Sensors, load, random_mission  # noqa: E402

WINDS = (0.0, 3.0, 6.0)
TURBULENCE = ("none", "light", "moderate")
SENSORS = ("perfect", "rtk", "gps")
LAWS = ("paper", "logn", "none")
RADII = (1.0, 0.1)


class MeasuredBatch(Batch):
    """A batch run that also records, per tick, each companion's own distance against the ground truth."""

    def __init__(self, m: Mission, **kw) -> None:
        super().__init__(m, **kw)
        self.rho_pairs: list[tuple[float, float, float]] = []  # (true rho, the companion's rho, its reference's)

    def _record(self) -> None:
        super()._record()
        for v, c in zip(self.m.vehicles, self.companions):
            tr = self.traces[v.id]
            if tr.rho_m and math.isfinite(c.rho_m) and c.polar is not None:
                self.rho_pairs.append((tr.rho_m[-1], c.rho_m, c.polar.rho_m))


def mission_for(base: Mission, law: str, wind: float, turb: str, sensors: str, seed: int) -> Mission:
    env = Environment(wind_mps=wind, wind_dir_deg=(seed * 73.0) % 360.0, turbulence=turb, seed=seed)
    return replace(base, law="logn" if law == "none" else law, protocol=law != "none", environment=env,
                   sensors=Sensors(preset=sensors), radii_m=(1.0, 0.5, 0.1))


def fly(m: Mission) -> tuple[dict, list[tuple[float, float, float]]]:
    b = MeasuredBatch(m, protocol=m.protocol)
    return b.run(), b.rho_pairs


def cell(base_of, law: str, wind: float, turb: str, sensors: str, seeds: int) -> dict:
    """One cell: means over the seeds (spreads over the missions where every UAV arrived, and how many did)."""
    spreads: dict[str, list[float]] = {mx.radius_key(r): [] for r in RADII}
    means: list[float] = []
    seps: list[float] = []
    errors: dict[str, list[float]] = {mx.radius_key(r): [] for r in RADII}
    tracking: dict[str, list[float]] = {mx.radius_key(r): [] for r in RADII}
    arrived = 0
    for seed in range(1, seeds + 1):
        m = mission_for(base_of(seed), law, wind, turb, sensors, seed)
        res, pairs = fly(m)
        for r in RADII:
            key = mx.radius_key(r)
            if res["spread_s"][key] is not None:
                spreads[key].append(res["spread_s"][key])
            errors[key] += [meas - true for true, meas, _ in pairs if true < 2 * r]
            tracking[key] += [true - ref for true, _, ref in pairs if true < 2 * r]
        arrived += bool(res["arrived_all"])
        if res["mean_arrival_s"]["0.1"] is not None:
            means.append(res["mean_arrival_s"]["0.1"])
        if res["min_separation"]:
            seps.append(res["min_separation"]["m"])
    k1 = base_of(1).gains.k1
    out = {"law": law, "wind_mps": wind, "turbulence": turb, "sensors": sensors, "missions": seeds,
           "arrived_all": arrived, "mean_arrival_s": statistics.fmean(means) if means else None,
           "min_separation_m": min(seps) if seps else None}
    for r in RADII:
        key = mx.radius_key(r)
        s = spreads[key]
        sd = [statistics.pstdev(e) if len(e) > 1 else 0.0 for e in (errors[key], tracking[key])]
        out[f"spread_{key}_s"] = statistics.fmean(s) if s else None
        out[f"arrived_{key}"] = len(s)
        out[f"sigma_sensor_{key}_m"], out[f"sigma_track_{key}_m"] = sd
        out[f"floor_{key}_s"] = math.sqrt(2) * math.hypot(*sd) / (k1 * r)
    return out


def fmt_ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1000:.2f}"


def with_settings(m: Mission, settings: list[str]) -> Mission:
    """`m` with each KEY=VALUE applied: a field of its [gains] if it has one, else of the mission."""
    for kv in settings:
        key, value = kv.split("=", 1)
        if hasattr(m.gains, key):
            m = replace(m, gains=replace(m.gains, **{key: float(value)}))
        else:
            m = replace(m, **{key: float(value)})
    return m


def _key(r: dict) -> tuple:
    return r["scenario"], r["law"], r["wind_mps"], r["turbulence"], r["sensors"]


def _write(path: Path, kept: list[dict], rows: list[dict], wall_s: float, partial: bool) -> None:
    """The JSON file: the kept rows (an earlier part of the grid) with this run's rows replacing their cells."""
    new = {_key(r) for r in rows}
    doc = {"rows": [r for r in kept if _key(r) not in new] + rows, "wall_s_last_part": wall_s}
    path.write_text(json.dumps(doc | ({"partial": True} if partial else {}), indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--uavs", type=int, default=10, help="random missions of N UAVs beside the paper scenario")
    ap.add_argument("--scenario", choices=("both", "paper", "uavs"), default="both")
    ap.add_argument("--cells", help='only these cells: "WIND,TURBULENCE,SENSORS;..." (default: the whole grid)')
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a [gains] key or Mission field (float) changed in every mission")
    ap.add_argument("--append", action="store_true", help="merge into the JSON file instead of replacing it")
    ap.add_argument("--quick", action="store_true", help="paper scenario only, 2 seeds")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "weather.json")
    a = ap.parse_args()
    paper = with_settings(load(None), a.set)
    scenarios = [("paper", lambda seed: paper)] if a.scenario != "uavs" else []
    seeds = 2 if a.quick else a.seeds
    if not a.quick and a.uavs and a.scenario != "paper":
        scenarios.append((f"N={a.uavs}", lambda seed: random_mission(paper, a.uavs, seed)))
    grid = [(w, t, s) for w in WINDS for t in TURBULENCE for s in SENSORS]
    if a.cells:
        grid = [(float(w), t, s) for w, t, s in (c.split(",") for c in a.cells.split(";"))]
    kept = json.loads(a.json.read_text())["rows"] if a.append and a.json.exists() else []
    rows = []
    t0 = time.perf_counter()
    print(f"{'scenario':9} {'law':6} {'wind':>4} {'turb':9} {'sensors':8} {'arr':>5} "
          f"{'spread@1m':>10} {'floor@1m':>9} {'spread@0.1':>10} {'floor@0.1':>9} {'mean s':>7} {'min sep':>7}")
    for name, base_of in scenarios:
        for wind, turb, sensors in grid:
            for law in LAWS:
                r = cell(base_of, law, wind, turb, sensors, seeds) | {"scenario": name, "seeds": seeds}
                rows.append(r)
                mean = "-" if r["mean_arrival_s"] is None else f"{r['mean_arrival_s']:.2f}"
                sep = "-" if r["min_separation_m"] is None else f"{r['min_separation_m']:.2f}"
                print(f"{name:9} {law:6} {wind:4.0f} {turb:9} {sensors:8} "
                      f"{r['arrived_0.1']:>2}/{r['missions']:<2} {fmt_ms(r['spread_1_s']):>10} "
                      f"{fmt_ms(r['floor_1_s']):>9} {fmt_ms(r['spread_0.1_s']):>10} "
                      f"{fmt_ms(r['floor_0.1_s']):>9} {mean:>7} {sep:>7}", flush=True)
                _write(a.json, kept, rows, time.perf_counter() - t0, partial=True)  # a cut run keeps its rows
    _write(a.json, kept, rows, time.perf_counter() - t0, partial=False)
    print(f"spreads and floors in ms (means over the missions where every UAV crossed the radius); "
          f"wrote {a.json} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
