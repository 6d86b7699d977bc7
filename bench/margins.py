"""Margins, as a control engineer reads them: how late the telemetry and how slow the attitude loop may be before
the rendezvous degrades, per law and inner loop (a benchmark, not a test).

    .venv/bin/python -m bench.margins                      # paper + logn x ideal, px4, ardupilot; fleet engine
    .venv/bin/python -m bench.margins --laws logn --loops px4 --engine batch --json /tmp/margins.json
    options: --laws paper,logn  --loops ideal,px4,ardupilot  --engine fleet|batch  --tol-s 0.005
             --max-latency-s 1.0  --json bench/margins.json  --markdown (the table only, from --json)

The paper scenario (N = 2), lockstep, still air, exact sensors; the figure of merit is the arrival spread at 1 m,
s(x). A condition x passes while s(x) <= 2 s(0) + 5 ms (s(0): the nominal flight's spread; "2x + 5 ms" keeps a
near-zero nominal spread from making any change a failure). Two margins per (law, inner loop):
- delay margin: the largest telemetry latency (`[sensors] latency_s`, the companion told it: `[gains]
  telemetry_latency_s` auto) that passes. Found on a coarse grid (GRID_S) to the first failure, then by bisection
  between the last pass and the first failure to `--tol-s`; "> max" when nothing up to `--max-latency-s` fails;
- attitude margin: the slowest attitude loop that passes, at zero latency: every attitude gain scaled by f < 1
  (ideal: `[gains] attitude_poles`; px4: MC_ROLL_P, MC_PITCH_P; ardupilot: ATC_ANG_RLL_P, ATC_ANG_PIT_P),
  bisection on f in [F_MIN, 1] to 0.01; reported as f and the resulting roll P [rad/s] (ideal: the slower pole).
A condition between a pass and a failure is assumed to be where the spread crosses the bound once (bisection);
the coarse grid guards against a failure island below the first grid failure only at its own points.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

if __name__ == "__main__" and not __package__:
    # `python bench/margins.py` is `python -m bench.margins` from the root (bench/run.py says why)
    import runpy

    sys.path[0] = str(Path(__file__).resolve().parent.parent)
    runpy.run_module("bench.margins", run_name="__main__", alter_sys=True)
    raise SystemExit(0)

from mission.engines.batch import Batch
from mission.engines.fleet import fly_missions
from mission.spec import overrides
from mission.spec.schema import Mission, load

ROOT = Path(__file__).resolve().parents[1]
GRID_S = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0)  # the delay margin's coarse grid [s]
F_MIN = 0.05  # the slowest attitude loop tried: 5 % of the nominal gains
F_TOL = 0.01
TOL_MS = 5.0  # a pass: spread <= 2 x nominal + TOL_MS
ATTITUDE_GAINS = {"px4": ("MC_ROLL_P", "MC_PITCH_P"), "ardupilot": ("ATC_ANG_RLL_P", "ATC_ANG_PIT_P")}


def scenario(law: str, loop: str) -> Mission:
    """The paper scenario flown by `law` on `loop` (ArduCopter's loop on ArduCopter vehicles)."""
    m = replace(load(None), law=law)
    if loop == "ardupilot":
        m = replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles))
    return overrides.apply(m, inner_loop=loop)


def with_latency(m: Mission, latency_s: float) -> Mission:
    """`m` with telemetry `latency_s` late (exact values otherwise)."""
    return replace(m, sensors=replace(m.sensors, latency_s=latency_s))


def _nominal_gain(m: Mission, loop: str, name: str) -> float:
    """An attitude gain of `loop` as the mission sets it, else the autopilot's default (simlink's names)."""
    given = dict(m.px4_params if loop == "px4" else m.ap_params)
    if name in given:
        return given[name]
    if loop == "px4":
        from simlink.autopilot.px4_loops import Px4Params
        return getattr(Px4Params(), name)
    from simlink.autopilot.ardupilot_loops import ApParams
    return getattr(ApParams(), name)


def with_attitude_scale(m: Mission, loop: str, f: float) -> tuple[Mission, float]:
    """`m` with its attitude loop's gains scaled by f; and the resulting roll gain [rad/s]."""
    if loop == "ideal":
        poles = tuple(p * f for p in m.gains.attitude_poles)
        return replace(m, gains=replace(m.gains, attitude_poles=poles)), min(poles)
    names = ATTITUDE_GAINS[loop]
    scaled = {n: _nominal_gain(m, loop, n) * f for n in names}
    key = "px4_params" if loop == "px4" else "ap_params"
    params = tuple((k, v) for k, v in getattr(m, key) if k not in scaled) + tuple(scaled.items())
    return replace(m, **{key: params}), scaled[names[0]]


class Flights:
    """Flies missions on one engine and counts them (the spread at 1 m in ms; inf when a UAV never arrived)."""

    def __init__(self, engine: str) -> None:
        self.engine = engine
        self.flown = 0
        self.wall_s = 0.0

    def spreads_ms(self, missions: list[Mission]) -> list[float]:
        t0 = time.perf_counter()
        if self.engine == "fleet":
            rows = fly_missions(missions, [m.protocol for m in missions])
        else:
            rows = [Batch(m).run() for m in missions]
        self.flown += len(missions)
        self.wall_s += time.perf_counter() - t0
        out = []
        for r in rows:
            s = (r.get("spread_s") or {}).get("1")
            out.append(math.inf if s is None else 1000.0 * s)
        return out

    def spread_ms(self, m: Mission) -> float:
        return self.spreads_ms([m])[0]


def bisect(passes: Callable[[float], bool], good: float, bad: float, tol: float) -> float:
    """The last passing x between a passing `good` and a failing `bad`, to `tol`."""
    while abs(bad - good) > tol:
        mid = 0.5 * (good + bad)
        good, bad = (mid, bad) if passes(mid) else (good, mid)
    return good


def margins(law: str, loop: str, fl: Flights, tol_s: float, max_latency_s: float) -> dict:
    """Both margins of one (law, inner loop), with the spreads that decided them."""
    m = scenario(law, loop)
    nominal = fl.spread_ms(m)
    bound = 2.0 * nominal + TOL_MS
    seen: dict[str, dict[float, float]] = {"latency": {}, "attitude": {}}

    def latency_ok(x: float) -> bool:
        s = seen["latency"][round(x, 6)] = fl.spread_ms(with_latency(m, x))
        return s <= bound

    good, bad = 0.0, None
    for x in (g for g in GRID_S if g <= max_latency_s):
        if latency_ok(x):
            good = x
        else:
            bad = x
            break
    delay = None if bad is None else bisect(latency_ok, good, bad, tol_s)

    def attitude_ok(f: float) -> bool:
        s = seen["attitude"][round(f, 6)] = fl.spread_ms(with_attitude_scale(m, loop, f)[0])
        return s <= bound

    f = F_MIN if attitude_ok(F_MIN) else bisect(lambda x: attitude_ok(x), 1.0, F_MIN, F_TOL)
    return {"law": law, "loop": loop, "nominal_spread_ms": nominal, "bound_ms": bound,
            "delay_margin_s": delay, "delay_margin_beyond_s": good if delay is None else None,
            "attitude_scale": f, "attitude_roll_gain_radps": with_attitude_scale(m, loop, f)[1],
            "spreads_ms": {k: {str(x): s for x, s in sorted(v.items())} for k, v in seen.items()}}


def markdown(rows: list[dict]) -> list[str]:
    """The table the README quotes."""
    out = ["| law | inner loop | spread at 1 m, nominal | delay margin | slowest attitude loop (gain x f, roll P) |",
           "|---|---|---|---|---|"]
    for r in rows:
        d = (f"> {r['delay_margin_beyond_s'] * 1000:.0f} ms" if r["delay_margin_s"] is None
             else f"{r['delay_margin_s'] * 1000:.0f} ms")
        a = f"x{r['attitude_scale']:.2f} ({r['attitude_roll_gain_radps']:.2f} rad/s)"
        if r["attitude_scale"] <= F_MIN:
            a = f"<= {a} (the slowest tried)"
        out.append(f"| {r['law']} | {r['loop']} | {r['nominal_spread_ms']:.3f} ms | {d} | {a} |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--laws", default="paper,logn")
    ap.add_argument("--loops", default="ideal,px4,ardupilot")
    ap.add_argument("--engine", choices=("fleet", "batch"), default="fleet")
    ap.add_argument("--tol-s", type=float, default=0.005, help="the delay margin's resolution [s]")
    ap.add_argument("--max-latency-s", type=float, default=1.0)
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "margins.json")
    ap.add_argument("--markdown", action="store_true", help="print the table of --json, fly nothing")
    args = ap.parse_args(argv)
    if args.markdown:
        print("\n".join(markdown(json.loads(args.json.read_text())["rows"])))
        return 0
    fl = Flights(args.engine)
    rows = []
    for loop in args.loops.split(","):
        for law in args.laws.split(","):
            t0 = time.perf_counter()
            try:
                r = margins(law, loop, fl, args.tol_s, args.max_latency_s)
            except (ValueError, NotImplementedError) as exc:  # an engine that cannot fly this loop says so
                print(f"{law} on {loop}: {exc}", file=sys.stderr)
                continue
            rows.append(r)
            print(markdown([r])[-1], f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    doc = {"engine": args.engine, "flights": fl.flown, "flight_wall_s": fl.wall_s, "tol_ms": TOL_MS,
           "rows": rows}
    args.json.write_text(json.dumps(doc, indent=1) + "\n")
    print("\n".join(markdown(rows)))
    print(f"{fl.flown} flights on the {args.engine} engine, {fl.wall_s:.0f} s; wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
