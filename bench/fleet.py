"""The fleet engine's numbers (not a test), measured side by side in one run (one process: one core).

    .venv/bin/python bench/fleet.py            # ~2-4 min
    .venv/bin/python bench/fleet.py --quick    # ~1 min (seeds 1-100 in the sweep line)

- xp: the price of the namespace. The companion's per-tick law + controller (unicycle step, gain, dK_r/dt,
  reference, disturbance observer, translational FL), written once over an array namespace: as the flight code
  runs it (companion/control/flight.py `tick`, SCALAR on floats) against the same formulas called by the fleet
  (mission/engines/fleet, numpy) with one vehicle (why the flight code passes floats, not 1-element arrays) and
  per vehicle at 1000;
- throughput: vehicle-simulated seconds per wall second of fleets of random N = 2 missions, 2 to 2048 vehicles,
  on each inner loop (`--inner-loop ideal px4 ardupilot`, side by side per size), still air and (ideal) in
  weather (6 m/s, light turbulence, rtk sensors), with batch (one mission in memory) beside it;
- sweep: `fly_fleet` over the jobs of `rendezvous sweep --uavs 2 --seeds 1-1000` (2000 missions: paper and logn),
  flown to the end, in this process and split over every core (the rows must not change).
Writes bench/fleet.json (or --json).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

if __name__ == "__main__" and not __package__:
    # `python bench/fleet.py` is `python -m bench.fleet` from the root (bench/run.py says why)
    import runpy

    sys.path[0] = str(Path(__file__).resolve().parent.parent)
    runpy.run_module("bench.fleet", run_name="__main__", alter_sys=True)
    raise SystemExit(0)


from companion.control import flight
from mission.engines.batch import Batch
from mission.engines.fleet import fly_fleet
from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.setup import build
from mission.spec import overrides
from mission.spec.build import companion_config
from mission.spec.schema import Environment, Sensors, load, random_mission
from mission.sweep.runner import add_sweep_parser, plan_sweep

ROOT = Path(__file__).resolve().parent.parent

BASE = load(None)
WEATHER = {"environment": Environment(wind_mps=6.0, wind_dir_deg=270.0, turbulence="light", seed=1),
           "sensors": Sensors(preset="rtk")}


def _best(f, repeats: int) -> float:  # noqa: ANN001
    """The fastest of `repeats` timings of f() (s): the least disturbed by the machine's other load."""
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        out.append(time.perf_counter() - t)
    return min(out)


def bench_xp(ticks: int, repeats: int) -> dict:
    """Microseconds per companion tick: the flight code on floats, the fleet's numpy calls of the same formulas at
    1 and at 1000 vehicles."""
    m = replace(BASE, law="logn", gains=replace(BASE.gains, observer_pole=4.0))
    cfg = companion_config(m, 1, lockstep=True)
    law = cfg.flight_law()
    v = flight.VehicleState((4.0, -20.0, 0.5), (0.1, 0.2, 0.0), 0.05, -0.03, 0.0)

    def scalar() -> None:
        f = flight.start((4.0, -20.0), law.goal_xy_m, None, 2000)
        for k in range(ticks):
            now = 2000 + 20 * k
            f, _ = flight.tick(f, law, v, 20.0 - 0.01 * k, {2: (21.0 - 0.01 * k, 0.0)}, now,
                               peer_previous={2: (21.0 - 0.01 * (k - 1), 0.02)}, actuated=True)

    def array(n_missions: int, one: bool) -> float:
        ms = [replace(m, vehicles=m.vehicles[:1]) if one else m for _ in range(n_missions)]
        fl = Fleet(build(ms, [True] * n_missions))
        fl._meas = fl._raw = fl.plant.s
        fl._control_tick(True, 0)
        return _best(lambda: [fl._control_tick(False, 20 * (k + 1)) for k in range(ticks)], repeats) / ticks \
            / fl.orig.size

    s = _best(scalar, repeats) / ticks
    one = array(1, True)
    many = array(500, False)
    return {"scalar_us": s * 1e6, "array_1_us": one * 1e6, "array_1000_us_per_vehicle": many * 1e6,
            "array_1_over_scalar": one / s}


def _on_loop(m, loop: str):  # noqa: ANN001, ANN202
    """Mission m with every vehicle on inner loop `loop` (ArduCopter vehicles for ArduCopter's)."""
    if loop == "ardupilot":
        m = replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles))
    return overrides.apply(m, inner_loop=loop)


def _fleet_rate(n_missions: int, sim_s: float, weather: bool, loop: str = "ideal") -> tuple[float, float]:
    """Vehicle-simulated seconds per wall second and per CPU second of this process (one core: numpy's
    element-wise functions run on one thread) of one fleet of random N = 2 missions flown `sim_s` on `loop`."""
    ms = [_on_loop(replace(random_mission(BASE, 2, s), law="logn", time_limit_s=sim_s,
                           **(WEATHER if weather else {})), loop) for s in range(1, n_missions + 1)]
    t, c = time.perf_counter(), time.process_time()
    rows = Fleet(build(ms, [True] * n_missions)).run()
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    veh_s = sum(r["sim_time_s"] * len(r["uavs"]) for r in rows)
    return veh_s / wall, veh_s / cpu


def bench_throughput(sizes: list[int], sim_s: float, loops: list[str]) -> list[dict]:
    """Per size and inner loop (measured side by side: the loops of one size one after the other)."""
    rows = []
    for veh in sizes:
        for loop in loops:
            weather = veh in (2, 512, 2048) and loop == "ideal"
            rows.append({"vehicles": veh, "loop": loop, "still": _fleet_rate(veh // 2, sim_s, False, loop),
                         "weather": _fleet_rate(veh // 2, sim_s, True, loop) if weather else None})
    return rows


def bench_batch() -> dict:
    """Batch's rate (wall, CPU) for the paper scenario, still air and in weather."""
    out = {}
    for name, extra in (("still", {}), ("weather", WEATHER)):
        m = replace(BASE, law="logn", **extra)
        t, c = time.perf_counter(), time.process_time()
        r = Batch(m).run()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        veh_s = r["sim_time_s"] * len(r["uavs"])
        out[name] = (veh_s / wall, veh_s / cpu)
    return out


def _sweep_jobs(seeds: str) -> list:
    """The jobs of `rendezvous sweep --uavs 2 --seeds SEEDS` (default laws paper and logn, protocol on)."""
    ap = argparse.ArgumentParser()
    add_sweep_parser(ap.add_subparsers())
    return plan_sweep(ap.parse_args(["sweep", "--uavs", "2", "--seeds", seeds, "--engine", "fleet"])).jobs


def bench_sweep(seeds: str, workers: int) -> dict:
    """fly_fleet over the sweep's jobs: in this process, then split over `workers` processes."""
    jobs = _sweep_jobs(seeds)
    t, c = time.perf_counter(), time.process_time()
    rows = fly_fleet(jobs)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    parts = [jobs[i::workers] for i in range(workers)]
    t = time.perf_counter()
    with cf.ProcessPoolExecutor(workers) as pool:
        split = [r for part in pool.map(fly_fleet, parts) for r in part]
    wall_pool = time.perf_counter() - t
    strip = lambda rs: sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in rs),  # noqa: E731
                              key=lambda r: (r["mission"], r["law"]))
    spreads = {law: [r["spread_s"]["0.1"] for r in rows if r["arrived_all"] and r["law"] == law]
               for law in ("paper", "logn")}
    return {"seeds": seeds, "missions": len(jobs), "wall_s": wall, "cpu_s": cpu, "workers": workers,
            "wall_s_workers": wall_pool, "same_rows_split": strip(rows) == strip(split),
            "arrived": sum(r["arrived_all"] for r in rows), "sim_s": sum(r["sim_time_s"] for r in rows),
            "spread_0.1_median_ms": {k: statistics.median(v) * 1e3 if v else None for k, v in spreads.items()}}


def table(res: dict) -> str:
    x = res["xp"]
    lines = ["fleet engine (one process)",
             "companion tick (law + controller), us: on floats (SCALAR) "
             f"{x['scalar_us']:.1f} | on arrays (numpy), 1 vehicle {x['array_1_us']:.1f} "
             f"({x['array_1_over_scalar']:.1f}x) | per vehicle at 1000 {x['array_1000_us_per_vehicle']:.2f}",
             "vehicle-sim-s per s (wall | CPU)  vehicles  loop        still        weather"]
    pair = lambda v: "            -" if v is None else f"{v[0]:6.0f} |{v[1]:6.0f}"  # noqa: E731
    b = res["batch"]
    lines.append(f"  batch (one mission)                    2  ideal  {pair(b['still'])} {pair(b['weather'])}")
    for r in res["throughput"]:
        lines.append(f"  fleet                             {r['vehicles']:6d}  {r.get('loop', 'ideal'):9s}"
                     f"{pair(r['still'])} {pair(r['weather'])}")
    s = res.get("sweep")
    if s is None:
        return "\n".join(lines)
    med = s["spread_0.1_median_ms"]
    lines.append(f"sweep --uavs 2 --seeds {s['seeds']} (paper, logn): fly_fleet of {s['missions']} missions "
                 f"{s['wall_s']:.1f} s wall ({s['cpu_s']:.1f} s CPU) in one process, {s['wall_s_workers']:.1f} s "
                 f"over {s['workers']} (same rows: {s['same_rows_split']}); {s['arrived']} arrived, "
                 f"{s['sim_s']:.0f} s simulated; median spread at 0.1 m paper {med['paper']:.2f} ms, "
                 f"logn {med['logn']:.4f} ms")
    return "\n".join(lines)


def run(quick: bool, log=lambda text: None, loops: list[str] | None = None,  # noqa: ANN001
        sizes: list[int] | None = None, sweep: bool = True) -> dict:
    """Every measurement of this bench; `log` gets progress lines."""
    res: dict = {"date": time.strftime("%Y-%m-%d %H:%M"), "load_avg_start": os.getloadavg()}
    log("fleet: xp ...\n")
    res["xp"] = bench_xp(200 if quick else 500, 3 if quick else 5)
    log("fleet: batch ...\n")
    res["batch"] = bench_batch()
    log("fleet: throughput ...\n")
    res["throughput"] = bench_throughput(sizes or [2, 64, 512, 1024, 2048], 2.0 if quick else 4.0,
                                         loops or ["ideal"])
    if sweep:
        log("fleet: sweep ...\n")
        res["sweep"] = bench_sweep("1-100" if quick else "1-1000", os.cpu_count() or 1)
    res["load_avg_end"] = os.getloadavg()
    return res


def report_for_run(res: dict, args: argparse.Namespace) -> None:
    """bench/run.py's hook (after its table): measure, print the fleet's table, add it to run.py's results."""
    res["fleet"] = run(args.quick, lambda text: print(text, end="", file=sys.stderr, flush=True))
    print("\n" + table(res["fleet"]))
    args.json.write_text(json.dumps(res, indent=2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter: fewer repeats, seeds 1-100 in the sweep")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "fleet.json")
    ap.add_argument("--inner-loop", nargs="+", default=["ideal", "px4", "ardupilot"],
                    choices=["ideal", "px4", "ardupilot"], help="the inner loops of the throughput lines")
    ap.add_argument("--vehicles", type=int, nargs="+", default=None, help="fleet sizes (default 2 .. 2048)")
    ap.add_argument("--no-sweep", action="store_true", help="skip the sweep line")
    args = ap.parse_args(argv)
    res = run(args.quick, lambda text: print(text, end="", file=sys.stderr, flush=True), args.inner_loop,
              args.vehicles, not args.no_sweep)
    args.json.write_text(json.dumps(res, indent=2))
    print(table(res))
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
