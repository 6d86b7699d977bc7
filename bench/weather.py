"""Weather sweep: how simultaneous the rendezvous stays in wind, turbulence and sensor noise, per law.

For every cell wind {0, 3, 6 m/s} x turbulence {none, light, moderate} x sensors {perfect, rtk, gps}, each law
(paper, logn, and no protocol) flies `--seeds` seeded missions in lockstep, in batch mode (the same cores as the
stack) or as one fleet (`--engine fleet`, mission/fleet: the same missions as arrays, pinned to batch by
tests/test_fleet.py within 1 ms / 1 cm, weather and noise included; ~50x cheaper for N = 10): the paper scenario
(N = 2; the seed only changes the weather and the noise) and `--uavs` random missions. It reports the spread at
1 m and 0.1 m, the mean arrival, the minimum pairwise separation, and the noise floor of the spread next to it:

    floor(R) = d_N * sqrt(sigma_sensor^2 + sigma_track^2) / (k1 * R)

sigma_sensor is the measured error of the distance each companion computes (its telemetry, noise and latency
included, against the ground truth), sigma_track the measured tracking error (true distance minus the distance
of the companion's own unicycle reference: what turbulence does to the flight), both over the final approach
rho < 2R; k1 R is the approach speed at R (K ~ 1 there). N UAVs whose distances are off by independent errors
of that size cross R at times off by independent errors sigma / (k1 R), and the spread is their range, whose
mean is d_N sigma for N normal errors (d_2 = 2/sqrt(pi) = 1.128, d_10 = 3.078: the range constant of quality
control), whatever the law: a spread within ~2x of the floor is at the floor. (Before 2026-12-15 the floor was
sqrt(2) sigma / (k1 R) for every N: the rms of one difference, 1.25x too high for N = 2, 2.2x too low for N = 10.)

Run: .venv/bin/python -m bench.weather [--seeds 5] [--uavs 10] [--scenario both|paper|uavs] [--engine batch|fleet]
         [--cells "6,light,rtk;0,none,gps"] [--inner-loops ideal,px4,ardupilot] [--latencies 0,0.02,0.05,0.1]
         [--append] [--quick] [--json bench/weather.json]
     .venv/bin/python -m bench.weather --markdown bench/weather.md   (the tables of every cell of the JSON file)
(`python bench/weather.py` runs the same.)
(`--inner-loops`: the grid on each inner loop, ArduCopter's on ArduCopter vehicles; `--latencies`: the grid at each
telemetry latency, replacing the presets' (the companion predicts over it: `[gains] telemetry_latency_s` auto);
`--cells`: only those wind,turbulence,sensors cells; `--set KEY=VALUE`: a [gains] or mission field changed in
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

if __name__ == "__main__" and not __package__:
    # `python bench/weather.py` is `python -m bench.weather` from the root (bench/run.py says why)
    import runpy

    sys.path[0] = str(Path(__file__).resolve().parent.parent)
    runpy.run_module("bench.weather", run_name="__main__", alter_sys=True)
    raise SystemExit(0)

import numpy as np

from mission.analysis import metrics as mx
from mission.engines.batch import Batch
from mission.engines.fleet import CHUNK_VEHICLES
from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.plant import X, Y
from mission.engines.fleet.setup import FleetSetup, build
from mission.spec import overrides
from mission.spec.schema import Environment, Mission, Sensors, load, random_mission

ROOT = Path(__file__).resolve().parents[1]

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


def mission_for(base: Mission, law: str, wind: float, turb: str, sensors: str, seed: int, loop: str = "ideal",
                latency_s: float | None = None) -> Mission:
    """One seeded mission of a cell: `base` flown by `law` in that weather, with those sensors (`latency_s`: the
    preset's latency replaced), on inner loop `loop` (ArduCopter's loop on ArduCopter vehicles)."""
    env = Environment(wind_mps=wind, wind_dir_deg=(seed * 73.0) % 360.0, turbulence=turb, seed=seed)
    m = replace(base, law="logn" if law == "none" else law, protocol=law != "none", environment=env,
                sensors=Sensors(preset=sensors, latency_s=latency_s), radii_m=(1.0, 0.5, 0.1))
    if loop == "ideal":
        return m
    if loop == "ardupilot":
        m = replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles))
    return overrides.apply(m, inner_loop=loop)


class MeasuredFleet(Fleet):
    """A fleet that also records, per tick, every companion's own distance against the ground truth, where the
    truth is inside 2 m (the final approach the floor is measured on; batch's pairs are filtered the same way)."""

    def __init__(self, fs: FleetSetup) -> None:
        super().__init__(fs)
        self.rho_pairs: list[list[tuple[float, float, float]]] = [[] for _ in fs.missions]

    def _control_tick(self, first: bool, now_ms: int) -> tuple[np.ndarray, ...]:
        out = super()._control_tick(first, now_ms)
        s = self.plant.s
        true = np.hypot(s[X] - self.goal[0], s[Y] - self.goal[1])
        near = np.flatnonzero(true < 2.0 * max(RADII))
        assert self.polar is not None
        for i, t, meas, ref in zip(self.mission_of[near].tolist(), true[near].tolist(),
                                   self.rho_prev[near].tolist(), self.polar[0][near].tolist()):
            self.rho_pairs[i].append((t, meas, ref))
        return out


Flight = tuple[dict, list[tuple[float, float, float]]]  # metrics, (true rho, the companion's rho, its reference's)


def fly_all(missions: list[Mission], engine: str) -> list[Flight]:
    """Every mission's metrics and distance samples: one batch run each, or fleets of up to CHUNK_VEHICLES."""
    if engine == "batch":
        out = []
        for m in missions:
            b = MeasuredBatch(m, protocol=m.protocol)
            out.append((b.run(), b.rho_pairs))
        return out
    flights: list[Flight] = []
    start = 0
    while start < len(missions):
        end, size = start, 0
        while end < len(missions) and (end == start or size + len(missions[end].vehicles) <= CHUNK_VEHICLES):
            size += len(missions[end].vehicles)
            end += 1
        chunk = missions[start:end]
        f = MeasuredFleet(build(chunk, [m.protocol for m in chunk]))
        flights += list(zip(f.run(), f.rho_pairs))
        start = end
    return flights


def range_constant(n: int) -> float:
    """d_N: the mean range (max - min) of n independent standard normal samples (1.128 for 2, 3.078 for 10)."""
    from scipy import integrate, stats

    return integrate.quad(lambda x: 1.0 - stats.norm.cdf(x) ** n - stats.norm.sf(x) ** n, -math.inf, math.inf)[0]


def floor_s(row: dict, r: float) -> float:
    """The spread floor at radius r of a row (its measured sigmas, its mission's N and k1)."""
    key = mx.radius_key(r)
    sigma = math.hypot(row[f"sigma_sensor_{key}_m"], row[f"sigma_track_{key}_m"])
    return range_constant(row["uavs"]) * sigma / (row["k1"] * r)


def cell(law: str, wind: float, turb: str, sensors: str, flights: list[Flight], uavs: int, k1: float) -> dict:
    """One cell from its seeds' flights: means over the seeds (spreads over the missions where every UAV arrived,
    and how many did)."""
    spreads: dict[str, list[float]] = {mx.radius_key(r): [] for r in RADII}
    means: list[float] = []
    seps: list[float] = []
    errors: dict[str, list[float]] = {mx.radius_key(r): [] for r in RADII}
    tracking: dict[str, list[float]] = {mx.radius_key(r): [] for r in RADII}
    arrived = 0
    for res, pairs in flights:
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
    out = {"law": law, "wind_mps": wind, "turbulence": turb, "sensors": sensors, "missions": len(flights),
           "uavs": uavs, "k1": k1, "arrived_all": arrived,
           "mean_arrival_s": statistics.fmean(means) if means else None,
           "min_separation_m": min(seps) if seps else None}
    for r in RADII:
        key = mx.radius_key(r)
        s = spreads[key]
        sd = [statistics.pstdev(e) if len(e) > 1 else 0.0 for e in (errors[key], tracking[key])]
        out[f"spread_{key}_s"] = statistics.fmean(s) if s else None
        out[f"arrived_{key}"] = len(s)
        out[f"sigma_sensor_{key}_m"], out[f"sigma_track_{key}_m"] = sd
        out[f"floor_{key}_s"] = floor_s(out, r)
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
    return (r["scenario"], r.get("inner_loop", "ideal"), r.get("latency_s"), r["law"], r["wind_mps"],
            r["turbulence"], r["sensors"])


def _title(scen: str, loop: str, latency_s: float | None) -> str:
    """A table's scenario, with its inner loop and latency when they are not the defaults."""
    return scen + ("" if loop == "ideal" else f", {loop}") + ("" if latency_s is None else
                                                               f", latency {latency_s * 1000:g} ms")


def _write(path: Path, kept: list[dict], rows: list[dict], wall_s: float, partial: bool) -> None:
    """The JSON file: the kept rows (an earlier part of the grid) with this run's rows replacing their cells."""
    new = {_key(r) for r in rows}
    doc = {"rows": [r for r in kept if _key(r) not in new] + rows, "wall_s_last_part": wall_s}
    path.write_text(json.dumps(doc | ({"partial": True} if partial else {}), indent=1))


def markdown(rows: list[dict]) -> str:
    """Per scenario, one table of every cell in the rows: spread at 1 m per law, logn's floor and its ratio to
    it, logn against no protocol, and how many missions got every UAV inside 0.1 m (logn)."""
    by = {_key(r): r for r in rows}
    out = []
    for scen, loop, lat in dict.fromkeys(_key(r)[:3] for r in rows):
        out += [f"| {_title(scen, loop, lat)}: spread at 1 m, ms | paper | logn | no protocol | floor | "
                "logn / floor | logn / no protocol | logn arrived at 0.1 m |", "|---" * 8 + "|"]
        cells = dict.fromkeys((r["wind_mps"], r["turbulence"], r["sensors"]) for r in rows
                              if _key(r)[:3] == (scen, loop, lat))
        for w, t, sn in cells:
            p, lg, no = (by.get((scen, loop, lat, law, w, t, sn)) for law in LAWS)
            if lg is None:
                continue

            def ms(r: dict | None) -> str:
                return "-" if r is None or r["spread_1_s"] is None else f"{r['spread_1_s'] * 1000:.1f}"

            ratio = "-" if lg["spread_1_s"] is None else f"{lg['spread_1_s'] / lg['floor_1_s']:.2f}"
            vs = ("-" if lg["spread_1_s"] is None or no is None or not no["spread_1_s"]
                  else f"{lg['spread_1_s'] / no['spread_1_s']:.2f}")
            out.append(f"| {w:g}, {t}, {sn} | {ms(p)} | {ms(lg)} | {ms(no)} | {lg['floor_1_s'] * 1000:.1f} | "
                       f"{ratio} | {vs} | {lg['arrived_0.1']}/{lg['missions']} |")
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--uavs", type=int, default=10, help="random missions of N UAVs beside the paper scenario")
    ap.add_argument("--scenario", choices=("both", "paper", "uavs"), default="both")
    ap.add_argument("--cells", help='only these cells: "WIND,TURBULENCE,SENSORS;..." (default: the whole grid)')
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a [gains] key or Mission field (float) changed in every mission")
    ap.add_argument("--append", action="store_true", help="merge into the JSON file instead of replacing it")
    ap.add_argument("--engine", choices=("batch", "fleet"), default="batch",
                    help="batch: one in-memory stack per mission; fleet: all missions as arrays (mission/fleet)")
    ap.add_argument("--inner-loops", default="ideal", help="inner loops to fly, e.g. ideal,px4,ardupilot")
    ap.add_argument("--latencies", default=None,
                    help="telemetry latencies [s] replacing the presets', e.g. 0,0.02,0.05,0.1 (default: the presets')")
    ap.add_argument("--quick", action="store_true", help="paper scenario only, 2 seeds")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "weather.json")
    ap.add_argument("--markdown", type=Path, metavar="FILE",
                    help="only write the JSON file's tables (every cell, per scenario) to FILE as markdown")
    a = ap.parse_args()
    if a.markdown:
        a.markdown.write_text(f"# `bench/weather.py` results ({a.json.name})\n\n" + markdown(
            json.loads(a.json.read_text())["rows"]))
        return
    paper = with_settings(load(None), a.set)
    scenarios = [("paper", lambda seed: paper)] if a.scenario != "uavs" else []
    seeds = 2 if a.quick else a.seeds
    if not a.quick and a.uavs and a.scenario != "paper":
        scenarios.append((f"N={a.uavs}", lambda seed: random_mission(paper, a.uavs, seed)))
    grid = [(w, t, s) for w in WINDS for t in TURBULENCE for s in SENSORS]
    if a.cells:
        grid = [(float(w), t, s) for w, t, s in (c.split(",") for c in a.cells.split(";"))]
    kept = json.loads(a.json.read_text())["rows"] if a.append and a.json.exists() else []
    for r in kept:  # rows of an earlier run: the floor as defined today, from their measured sigmas
        r.setdefault("uavs", 2 if r["scenario"] == "paper" else int(r["scenario"].split("=")[1]))
        r.setdefault("k1", paper.gains.k1)
        r.update({f"floor_{mx.radius_key(x)}_s": floor_s(r, x) for x in RADII})
    rows = []
    t0 = time.perf_counter()
    print(f"{'scenario':28} {'law':6} {'wind':>4} {'turb':9} {'sensors':8} {'arr':>5} "
          f"{'spread@1m':>10} {'floor@1m':>9} {'spread@0.1':>10} {'floor@0.1':>9} {'mean s':>7} {'min sep':>7}")
    loops = a.inner_loops.split(",")
    latencies = [None] if a.latencies is None else [float(x) for x in a.latencies.split(",")]
    for (name, base_of), loop, lat in ((sc, lp, la) for sc in scenarios for lp in loops for la in latencies):
        base = base_of(1)
        cells = [(w, t, sn, law) for w, t, sn in grid for law in LAWS]
        jobs = {c: [mission_for(base_of(seed), c[3], *c[:3], seed, loop, lat) for seed in range(1, seeds + 1)]
                for c in cells}
        flown: dict[tuple, list[Flight]] = {}
        if a.engine == "fleet":  # every cell of the scenario in one set of fleets
            everything = fly_all([m for c in cells for m in jobs[c]], "fleet")
            flown = {c: everything[i * seeds:(i + 1) * seeds] for i, c in enumerate(cells)}
        for c in cells:
            wind, turb, sensors, law = c
            flights = flown[c] if c in flown else fly_all(jobs[c], "batch")
            r = cell(law, wind, turb, sensors, flights, len(base.vehicles), base.gains.k1)
            r |= {"scenario": name, "seeds": seeds, "engine": a.engine, "inner_loop": loop, "latency_s": lat}
            rows.append(r)
            mean = "-" if r["mean_arrival_s"] is None else f"{r['mean_arrival_s']:.2f}"
            sep = "-" if r["min_separation_m"] is None else f"{r['min_separation_m']:.2f}"
            print(f"{_title(name, loop, lat)[:28]:28} {law:6} {wind:4.0f} {turb:9} {sensors:8} "
                  f"{r['arrived_0.1']:>2}/{r['missions']:<2} {fmt_ms(r['spread_1_s']):>10} "
                  f"{fmt_ms(r['floor_1_s']):>9} {fmt_ms(r['spread_0.1_s']):>10} "
                  f"{fmt_ms(r['floor_0.1_s']):>9} {mean:>7} {sep:>7}", flush=True)
            _write(a.json, kept, rows, time.perf_counter() - t0, partial=True)  # a cut run keeps its rows
    _write(a.json, kept, rows, time.perf_counter() - t0, partial=False)
    print(f"spreads and floors in ms (means over the missions where every UAV crossed the radius); "
          f"wrote {a.json} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
