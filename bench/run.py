"""The benchmark suite (not a test): speed of the whole stack, batch mode, physics, real-time latency, memory.

    .venv/bin/python bench/run.py            # full: repeats 3, N = 2 (paper), 5, 10, 20, 50; ~15-25 min
    .venv/bin/python bench/run.py --quick    # short: repeat 1, paper + N = 5, 10; realtime N = 2; ~2 min
    .venv/bin/python bench/run.py --ticks --baseline DIR   # tick breakdown + an older checkout vs this tree
    .venv/bin/python bench/run.py --hosts 10:1,5 --hosts 50:1,25   # K companions per process vs 1 (bench/hosts.py)
    options: --repeats R  --uavs 5,10,20,50  --seed S  --timeout S (per run)  --json bench/results.json

Everything is measured in this one run, side by side, as medians over the repeats:
- where one lockstep tick's wall time goes for N = 2 and 10 (simulator, to companion, companion, peer wait,
  back; p50/p99), for each configuration of TICK_CONFIGS back to back (unicast peers, the peer radio), from the
  stamps the shells take under RENDEZVOUS_TICK_PROFILE; CPU seconds per process;
- with --baseline DIR: an older checkout's whole `rendezvous run` alternating with this tree's;
- lockstep `rendezvous run` as a whole process (startup, flight, metrics and plots included): real-time factor
  = simulated s / wall s of the process (`rtf`), and of the flight alone (`rtf_flight`: metrics' wall_time_s);
- the same mission with `--batch` (same cores wired in memory): rtf of the process and of the flight loop, and
  the ratio batch / full stack;
- physics cost per vehicle-step (one 1 kHz RK4 step + the 500 Hz inner loop, OFFBOARD) for N = 1, 10, 100,
  1000: the simulator's implementation (VehicleCore.advance -> fused scalar loop), the textbook tuple/zip RK4
  it replaced (bare RK4 only), and a vectorised numpy fleet (bench/npphysics.py);
- real time at 1x (N = 2 and 10): setpoint-to-applied latency = the simulator's tlog stamp of a received
  SET_ATTITUDE_TARGET (written after the vehicle accepted it) minus the companion's tlog stamp of the same
  frame (written right after sendto), p50/p99/max; telemetry age = the companion's receive stamp of a
  LOCAL_POSITION_NED frame minus the simulator's send stamp of the same frame; frames lost on either link;
- peak memory (VmHWM) per process: launcher, simulator, each companion (max over companions).
Frames are matched by their bytes (sequence number + time stamp make them unique). Both ends stamp with the
wall clock of this machine, so the differences are one-machine latencies.
Writes the numbers to bench/results.json (or --json) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:
    # `python bench/run.py` (the README's spelling) is `python -m bench.run` from the root: the benchmark is a module of
    # the bench package, found from the root, never from a directory of scripts on sys.path
    import runpy

    sys.path[0] = str(Path(__file__).resolve().parent.parent)
    runpy.run_module("bench.run", run_name="__main__", alter_sys=True)
    raise SystemExit(0)

from bench.stack import ROOT, companion_cpu_per_tick_ms, fmt, label, med, mission_args, run_process
from companion.link.tickprof import PROFILE_ENV

SET_ATTITUDE_TARGET = 82
LOCAL_POSITION_NED = 32


def bench_missions(
    ns: list[int | None], seed: int, repeats: int, timeout_s: float, tmp: Path, log, extra_args: list[str] = ()
) -> list[dict]:
    """Each mission through the lockstep full stack and batch, `extra_args` (e.g. `--inner-loop px4`) on both."""
    rows = []
    for n in ns:
        row: dict = {"mission": label(n), "uavs": 2 if n is None else n}
        for mode, extra in (("full", []), ("batch", ["--batch"])):
            runs = []
            reps = repeats if (n or 2) < 20 else 1  # N = 20, 50: one run of each (slow)
            for k in range(reps):
                d = tmp / f"{mode}_{label(n).replace(' ', '_')}_{k}"
                log(f"  {mode:5s} {label(n):12s} run {k + 1}/{reps} ...")
                r = run_process(
                    ["run", "--quiet", "--out", str(d), *mission_args(n, seed), *extra_args, *extra], d, timeout_s
                )
                m = r["metrics"]
                sim = m.get("sim_time_s")
                r["rtf"] = sim / r["wall_s"] if sim and not r["timed_out"] else None
                r["rtf_flight"] = sim / m["wall_time_s"] if sim and m.get("wall_time_s") else None
                runs.append(r)
                log(
                    f" {r['wall_s']:.1f} s wall, rtf {r['rtf'] or 0:.1f}x"
                    + f" (flight {r['rtf_flight'] or 0:.1f}x)"
                    + (" TIMEOUT" if r["timed_out"] else "")
                    + (f" exit {r['code']}" if r["code"] else "")
                    + "\n"
                )
            last = runs[-1]["metrics"]
            spread = (last.get("spread_s") or {}).get("0.1")
            row[mode] = {
                "rtf": med([r["rtf"] for r in runs]),
                "rtf_flight": med([r["rtf_flight"] for r in runs]),
                "wall_s": med([r["wall_s"] for r in runs]),
                "sim_s": last.get("sim_time_s"),
                "repeats": len(runs),
                "arrived_all": last.get("arrived_all"),
                "spread_0.1_ms": spread * 1e3 if spread is not None else None,
                "failures": last.get("failures"),
                "timed_out": any(r["timed_out"] for r in runs),
                "peak_mib": {k: v / 1024 for k, v in runs[-1]["peak_kib"].items()},
            }
        f, b = row["full"]["rtf"], row["batch"]["rtf"]
        row["batch_over_full"] = b / f if f and b else None
        rows.append(row)
    return rows


# ------------------------------------------------------------------ physics per vehicle-step
def textbook_rk4(model, s, u1, u2, u3, u4, dt):
    """The RK4 the simulator used before (tuple/zip generators around Model.derivative), for comparison."""
    d = model.derivative
    k1 = d(s, u1, u2, u3, u4)
    h = 0.5 * dt
    k2 = d(tuple(a + h * b for a, b in zip(s, k1, strict=False)), u1, u2, u3, u4)
    k3 = d(tuple(a + h * b for a, b in zip(s, k2, strict=False)), u1, u2, u3, u4)
    k4 = d(tuple(a + dt * b for a, b in zip(s, k3, strict=False)), u1, u2, u3, u4)
    c = dt / 6.0
    return tuple(
        a + c * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=False)
    )


def bench_physics(ns: list[int], budget_steps: int, repeats: int) -> list[dict]:
    import numpy as np

    from bench.npphysics import VectorFleet
    from bench.physics import flying_vehicles
    from simlink.physics.attitude import AttitudeGains
    from simlink.physics.dynamics import Airframe, Model

    model = Model(Airframe())
    rows = []
    for n in ns:
        ticks = max(2, budget_steps // (20 * n))
        # the simulator: VehicleCore.advance (supervisor + fused inner loop + RK4), OFFBOARD
        vs = flying_vehicles(n)
        sim_us = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(ticks):
                for v in vs:
                    v.last_setpoint_s = v.time_s
                    v.advance(0.02)
            sim_us.append((time.perf_counter() - t) / (ticks * 20 * n) * 1e6)
        # the same on PX4's own inner loop (simlink/physics/rotorcraft.py's fused path: its loops and rotors)
        vs_px4 = flying_vehicles(n, "px4")
        px4_us = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(ticks):
                for v in vs_px4:
                    v.last_setpoint_s = v.time_s
                    v.advance(0.02)
            px4_us.append((time.perf_counter() - t) / (ticks * 20 * n) * 1e6)
        # textbook RK4 alone (what the simulator did per step before, without the inner loop)
        s0 = (0.05, 0.0, -0.03, 0.0, 0.1, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        old_us = []
        steps = max(200, min(budget_steps, 20000))
        for _ in range(repeats):
            s = s0
            t = time.perf_counter()
            for _ in range(steps):
                s = textbook_rk4(model, s, 6.4, 0.001, -0.001, 0.0, 0.001)
            old_us.append((time.perf_counter() - t) / steps * 1e6)
        new_us = []
        for _ in range(repeats):
            s = s0
            t = time.perf_counter()
            for _ in range(steps):
                s = model.rk4(s, 6.4, 0.001, -0.001, 0.0, 0.001)
            new_us.append((time.perf_counter() - t) / steps * 1e6)
        # vectorised numpy fleet, same closed loop
        st = np.array([v.state for v in vs]).T
        fleet = VectorFleet(model, AttitudeGains(), st)
        u1 = np.full(n, 0.52 * model.airframe.max_thrust_n)
        phi_d, th_d, psi_d = np.full(n, 0.05), np.full(n, 0.03), np.full(n, -0.1)
        np_ticks = max(2, min(ticks, 50))
        np_us = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(np_ticks):
                fleet.advance(20, 0.001, 2, u1, phi_d, th_d, psi_d)
            np_us.append((time.perf_counter() - t) / (np_ticks * 20 * n) * 1e6)
        rows.append(
            {
                "n": n,
                "simulator_us": med(sim_us),
                "simulator_px4_us": med(px4_us),
                "rk4_textbook_us": med(old_us),
                "rk4_inlined_us": med(new_us),
                "numpy_fleet_us": med(np_us),
            }
        )
    return rows


def bench_telemetry(repeats: int) -> dict:
    from bench.physics import flying_vehicles

    (v,) = flying_vehicles(1)
    out = {}
    for name, fn in (("wire_us", v.telemetry_frames), ("pymavlink_us", v.telemetry_frames_pymavlink)):
        xs = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(2000):
                fn()
            xs.append((time.perf_counter() - t) / 2000 * 1e6)
        out[name] = med(xs)
    return out


# ------------------------------------------------------------------ old tree against this one
def bench_baseline(ns: list[int | None], old: Path, seed: int, repeats: int, tmp: Path, log) -> list[dict]:
    """Whole `rendezvous run` of an older checkout (`--baseline DIR`, e.g. `git archive main | tar -x -C DIR`)
    and of this tree, alternating run by run (the same machine load for both); medians."""
    rows = []
    for n in ns:
        runs: dict[str, list[dict]] = {"old": [], "new": []}
        for k in range(repeats):
            for name, cwd in (("old", old), ("new", ROOT)):
                d = tmp / f"baseline_{name}_{label(n).replace(' ', '_')}_{k}"
                log(f"  {name} {label(n):12s} run {k + 1}/{repeats} ...")
                r = run_process(["run", "--quiet", "--out", str(d), *mission_args(n, seed)], d, 900, cwd=cwd)
                m = r["metrics"]
                r["rtf"] = m["sim_time_s"] / r["wall_s"] if m.get("sim_time_s") else None
                r["rtf_flight"] = m["sim_time_s"] / m["wall_time_s"] if m.get("wall_time_s") else None
                runs[name].append(r)
                log(f" {r['wall_s']:.2f} s, rtf {r['rtf'] or 0:.1f}x (flight {r['rtf_flight'] or 0:.1f}x)\n")
        row = {"mission": label(n), "repeats": repeats}
        for name, rs in runs.items():
            row[name] = {"rtf": med([r["rtf"] for r in rs]), "rtf_flight": med([r["rtf_flight"] for r in rs]),
                         "wall_s": med([r["wall_s"] for r in rs]),
                         "companion_cpu_s": med([r["cpu_s"]["companions"] for r in rs]),
                         "companion_cpu_per_tick_ms": med([companion_cpu_per_tick_ms(r) for r in rs])}
        rows.append(row)
    return rows


def _pair(a: float | None, b: float | None, spec: str) -> str:
    return f"{fmt(a, spec)}/{fmt(b, spec)}"


def baseline_table(rows: list[dict], old: str) -> list[str]:
    if not rows:
        return []
    lines = ["", f"whole `rendezvous run`, lockstep: old tree ({old}) against this one, alternating runs, medians",
             f"{'mission':12s} {'old whole':>10s} {'new whole':>10s} {'ratio':>6s} {'old flight':>11s} "
             f"{'new flight':>11s} {'ratio':>6s} {'old wall s':>10s} {'new wall s':>10s} "
             f"{'comp CPU s old/new':>18s} {'ms/tick old/new':>15s}"]
    for r in rows:
        o, n = r["old"], r["new"]
        ratio = n["rtf"] / o["rtf"] if o["rtf"] and n["rtf"] else None
        fratio = n["rtf_flight"] / o["rtf_flight"] if o["rtf_flight"] and n["rtf_flight"] else None
        lines.append(f"{r['mission']:12s} {fmt(o['rtf'], '.1f', 'x'):>10s} {fmt(n['rtf'], '.1f', 'x'):>10s} "
                     f"{fmt(ratio, '.2f', 'x'):>6s} {fmt(o['rtf_flight'], '.1f', 'x'):>11s} "
                     f"{fmt(n['rtf_flight'], '.1f', 'x'):>11s} {fmt(fratio, '.2f', 'x'):>6s} "
                     f"{fmt(o['wall_s'], '.2f'):>10s} {fmt(n['wall_s'], '.2f'):>10s} "
                     f"{_pair(o['companion_cpu_s'], n['companion_cpu_s'], '.2f'):>18s} "
                     f"{_pair(o['companion_cpu_per_tick_ms'], n['companion_cpu_per_tick_ms'], '.3f'):>15s}")
    lines.append("  comp CPU s: all companion processes together, start-up included; ms/tick: per companion per "
                 "control tick")
    return lines


# ------------------------------------------------------------------ where a lockstep tick goes
TICK_PARTS = ("simulator", "to companion", "companion", "peer wait", "back")


def tick_parts(d: Path, ids: list[int], start_ms: int) -> list[dict[str, float]]:
    """Per lockstep tick (from the mission start on), its wall time split along the critical path: the companion
    whose setpoint reached the simulator last. simulator = that companion's telemetry sent minus the previous
    tick's last setpoint received (stepping every vehicle, framing, sending); to companion = its receipt minus the
    send; companion = distance out minus receipt, plus setpoint out minus the moment its peers were in (the
    control tick); peer wait = peers in minus distance out; back = setpoint received minus sent. The parts add
    up to the tick (seconds). Stamps: companion/link/tickprof.py."""
    def load(role: str) -> dict[str, dict[int, float]]:
        raw = json.loads((d / f"tickprof_{role}.json").read_text())
        return {ev: {int(k): v for k, v in xs.items()} for ev, xs in raw.items()}

    sim = load("sitl")
    comp = {i: load(f"companion_v{i}") for i in ids}
    ticks = sorted(k for k in sim.get(f"tel_sent:{ids[0]}", {}) if k >= start_ms)
    rows = []
    for prev, k in zip(ticks, ticks[1:], strict=False):
        try:
            rx_prev = max(sim[f"sp_rx:{i}"][prev] for i in ids)
            c = max(ids, key=lambda i: sim[f"sp_rx:{i}"][k])
            e = comp[c]
            sent, rx = sim[f"tel_sent:{c}"][k], e["tel_rx"][k]
            dist, ready, sp = e["dist_sent"][k], e["ready"][k], e["sp_sent"][k]
            sp_rx = sim[f"sp_rx:{c}"][k]
        except KeyError:
            continue  # a tick some process did not stamp (shutdown)
        ready = max(ready, dist)  # peers already in when the distance went out: no wait
        rows.append({"simulator": sent - rx_prev, "to companion": rx - sent,
                     "companion": (dist - rx) + (sp - ready), "peer wait": ready - dist, "back": sp_rx - sp,
                     "tick": sp_rx - rx_prev})
    return rows


def _ms(x: float | None) -> float | None:
    return None if x is None else 1e3 * x


def bench_ticks(ns: list[int | None], configs: list[tuple[str, list[str]]], seed: int, tmp: Path,
                log) -> list[dict]:
    """The tick breakdown of each mission under each configuration, run back to back (same machine load)."""
    out = []
    for n in ns:
        for name, extra in configs:
            d = tmp / f"ticks_{label(n).replace(' ', '_')}_{name}"
            d.mkdir(parents=True, exist_ok=True)
            log(f"  ticks {label(n):12s} {name:10s} ...")
            os.environ[PROFILE_ENV] = str(d)
            try:
                r = run_process(["run", "--quiet", "--out", str(d), *mission_args(n, seed), *extra], d, 600)
            finally:
                del os.environ[PROFILE_ENV]
            m = r["metrics"]
            ids = [int(i) for i in m.get("uavs", [])]
            try:
                rows = tick_parts(d, ids, round(m["start_s"] * 1000)) if ids else []
            except (OSError, ValueError, KeyError):
                rows = []
            parts = {p: {"p50_ms": _ms(_pct([x[p] for x in rows], 50)), "p99_ms": _ms(_pct([x[p] for x in rows], 99))}
                     for p in (*TICK_PARTS, "tick")}
            rtf = m["sim_time_s"] / m["wall_time_s"] if m.get("wall_time_s") else None
            out.append({"mission": label(n), "config": name, "ticks": len(rows), "parts": parts,
                        "rtf_flight": rtf, "rtf": m["sim_time_s"] / r["wall_s"] if m.get("sim_time_s") else None,
                        "clean": not any((m.get("lockstep_timeouts") or {}).values()), "cpu_s": r["cpu_s"],
                        "companion_cpu_per_tick_ms": companion_cpu_per_tick_ms(r),
                        "wall_s": r["wall_s"]})
            log(f" {len(rows)} ticks, flight {rtf or 0:.1f}x\n")
    return out


# ------------------------------------------------------------------ real time at 1x
def _pct(xs: list[float], p: float) -> float | None:
    if not xs:
        return None
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, math.ceil(p / 100.0 * len(xs)) - 1))]


def latency_from_logs(d: Path, n: int) -> dict:
    from companion.link.tlog import read_tlog

    lat, age = [], []
    sent_sp = recv_sp = sent_tel = recv_tel = 0
    for vid in range(1, n + 1):
        comp, _ = read_tlog(d / f"companion_v{vid}_vehicle.tlog")
        sim, _ = read_tlog(d / f"sitl_v{vid}.tlog")
        sim_rx = {f: t for t, f in sim if len(f) > 9 and f[7] == SET_ATTITUDE_TARGET}
        sim_tx = {f: t for t, f in sim if len(f) > 9 and f[7] == LOCAL_POSITION_NED}
        comp_tx = [(t, f) for t, f in comp if len(f) > 9 and f[7] == SET_ATTITUDE_TARGET]  # companion-sent
        comp_rx = {f: t for t, f in comp if len(f) > 9 and f[7] == LOCAL_POSITION_NED and f in sim_tx}
        for t, f in comp_tx:
            if f in sim_rx:
                lat.append((sim_rx[f] - t) / 1e3)
        for f, t in comp_rx.items():
            age.append((t - sim_tx[f]) / 1e3)
        # lost = sent while the other end was demonstrably listening (between its first and last receipt)
        if sim_rx:
            lo, hi = min(sim_rx.values()), max(sim_rx.values())
            window = [f for t, f in comp_tx if lo <= t <= hi]
            sent_sp += len(window)
            recv_sp += sum(1 for f in window if f in sim_rx)
        if comp_rx:
            first = min(sim_tx[f] for f in comp_rx)
            last = max(sim_tx[f] for f in comp_rx)
            window = [f for f, t in sim_tx.items() if first <= t <= last]
            sent_tel += len(window)
            recv_tel += sum(1 for f in window if f in comp_rx)
    return {
        "setpoint_ms": {
            "p50": _pct(lat, 50),
            "p99": _pct(lat, 99),
            "max": max(lat) if lat else None,
            "n": len(lat),
        },
        "telemetry_age_ms": {
            "p50": _pct(age, 50),
            "p99": _pct(age, 99),
            "max": max(age) if age else None,
            "n": len(age),
        },
        "setpoints_lost": sent_sp - recv_sp,
        "telemetry_lost": sent_tel - recv_tel,
    }


def bench_realtime(ns: list[int], seconds: float, seed: int, tmp: Path, log) -> list[dict]:
    rows = []
    for n in ns:
        d = tmp / f"realtime_{n}"
        log(f"  realtime 1x N={n} ({seconds:.0f} s after the start) ...")
        r = run_process(
            [
                "run",
                "--quiet",
                "--clock",
                "realtime",
                "--time-limit",
                str(seconds),
                "--out",
                str(d),
                *mission_args(None if n == 2 else n, seed),
            ],
            d,
            seconds + 120,
        )
        res = latency_from_logs(d, n)
        res.update({"n": n, "peak_mib": {k: v / 1024 for k, v in r["peak_kib"].items()}})
        log(f" p99 setpoint {res['setpoint_ms']['p99'] or float('nan'):.2f} ms\n")
        rows.append(res)
    return rows


# ------------------------------------------------------------------ table
def table(res: dict) -> str:
    lines = [
        f"rendezvous benchmarks  ({res['machine']}, {res['date']}, repeats {res['repeats']}, medians)",
        "",
    ]
    lines.append("lockstep, real-time factor (sim s / wall s); whole process | flight loop only"
                 + (f"; inner loop {res['inner_loop']}" if res.get("inner_loop") else ""))
    lines.append(
        f"{'mission':14s} {'sim s':>6s} {'full stack':>17s} {'batch':>17s} {'batch/full':>10s} "
        f"{'spread@0.1m':>11s} {'peak MiB sim/comp/launch':>25s}"
    )
    for r in res["missions"]:
        f, b = r["full"], r["batch"]
        pk = f["peak_mib"]
        mem = "/".join(fmt(pk.get(k), ".0f") for k in ("sitl", "companion", "launcher"))
        ok = "" if f["arrived_all"] else " (not all arrived)"
        lines.append(
            f"{r['mission']:14s} {fmt(f['sim_s']):>6s} {fmt(f['rtf'], '.1f', 'x'):>8s} | "
            f"{fmt(f['rtf_flight'], '.1f', 'x'):>6s} {fmt(b['rtf'], '.1f', 'x'):>8s} | "
            f"{fmt(b['rtf_flight'], '.1f', 'x'):>6s} {fmt(r['batch_over_full'], '.1f', 'x'):>10s} "
            f"{fmt(f['spread_0.1_ms'], '.2f', ' ms'):>11s} {mem:>25s}{ok}"
        )
    if "physics" not in res:  # --missions-only
        return "\n".join(lines)
    lines += ["", "physics per vehicle-step (1 kHz RK4 + 500 Hz inner loop, OFFBOARD), microseconds"]
    lines.append(
        f"{'N':>5s} {'simulator':>10s} {'px4 loop':>9s} {'numpy fleet':>12s} {'bare RK4 inlined':>17s} "
        f"{'bare RK4 textbook':>18s}"
    )
    for r in res["physics"]:
        lines.append(
            f"{r['n']:5d} {fmt(r['simulator_us'], '.2f'):>10s} {fmt(r.get('simulator_px4_us'), '.2f'):>9s} "
            f"{fmt(r['numpy_fleet_us'], '.2f'):>12s} "
            f"{fmt(r['rk4_inlined_us'], '.2f'):>17s} {fmt(r['rk4_textbook_us'], '.2f'):>18s}"
        )
    t = res["telemetry"]
    lines.append(
        f"telemetry sample (5-6 frames): {fmt(t['wire_us'])} us (simlink.wire) vs "
        f"{fmt(t['pymavlink_us'])} us (pymavlink)"
    )
    lines += tick_table(res.get("ticks", []))
    lines += baseline_table(res.get("baseline", []), str(res.get("baseline_dir")))
    lines += ["", "real time at 1x: setpoint-to-applied and telemetry age, ms"]
    lines.append(
        f"{'N':>3s} {'setpoint p50':>12s} {'p99':>7s} {'max':>7s} {'telemetry age p50':>18s} {'p99':>7s} "
        f"{'lost sp/tel':>11s}"
    )
    for r in res["realtime"]:
        s, a = r["setpoint_ms"], r["telemetry_age_ms"]
        lines.append(
            f"{r['n']:3d} {fmt(s['p50'], '.2f'):>12s} {fmt(s['p99'], '.2f'):>7s} {fmt(s['max'], '.2f'):>7s} "
            f"{fmt(a['p50'], '.2f'):>18s} {fmt(a['p99'], '.2f'):>7s} "
            f"{r['setpoints_lost']:>5d}/{r['telemetry_lost']:<5d}"
        )
    return "\n".join(lines)


def tick_table(rows: list[dict]) -> list[str]:
    """The tick breakdown: p50 / p99 of each part in ms, per mission and configuration."""
    if not rows:
        return []
    lines = ["", "where one lockstep tick's wall time goes (critical path: the companion whose setpoint came in "
             "last), ms p50 / p99"]
    head = f"{'mission':12s} {'config':8s} {'ticks':>5s} " + " ".join(f"{p:>13s}" for p in (*TICK_PARTS, "tick"))
    lines.append(head + f" {'flight rtf':>10s} {'CPU s sim/comp/launcher':>24s} {'comp ms/tick':>12s}")
    for r in rows:
        cells = " ".join(f"{fmt(r['parts'][p]['p50_ms'], '.3f')}/{fmt(r['parts'][p]['p99_ms'], '.2f')}".rjust(13)
                         for p in (*TICK_PARTS, "tick"))
        c = r["cpu_s"]
        cpu = "/".join(fmt(c.get(k), ".2f") for k in ("sitl", "companions", "launcher"))
        lines.append(f"{r['mission']:12s} {r['config']:8s} {r['ticks']:5d} {cells} "
                     f"{fmt(r['rtf_flight'], '.1f', 'x'):>10s} {cpu:>24s} "
                     f"{fmt(r.get('companion_cpu_per_tick_ms'), '.3f'):>12s}"
                     + ("" if r["clean"] else " (lockstep timeouts)"))
    base = {r["mission"]: r for r in rows if r["config"] == rows[0]["config"]}
    for r in rows:
        b = base.get(r["mission"])
        if b is not None and r is not b and b["rtf_flight"] and r["rtf_flight"]:
            lines.append(f"  {r['mission']}: {r['config']} / {b['config']} flight rtf "
                         f"{r['rtf_flight'] / b['rtf_flight']:.2f}x, median tick "
                         f"{b['parts']['tick']['p50_ms'] / r['parts']['tick']['p50_ms']:.2f}x shorter")
    return lines


# (name, extra `rendezvous run` arguments), run back to back; the first is the baseline of the ratios
TICK_CONFIGS = [("unicast", ["--peer-link", "unicast"]), ("radio", ["--peer-link", "radio"])]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--quick", action="store_true", help="short version: 1 repeat, N = 2, 5, 10; realtime N = 2"
    )
    ap.add_argument("--repeats", type=int)
    ap.add_argument(
        "--uavs", default=None, help="comma-separated N besides the paper scenario (default 5,10,20,50)"
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=900.0, help="wall-clock bound per run [s]")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results.json")
    ap.add_argument("--keep", action="store_true", help="keep the run directories (printed)")
    ap.add_argument("--ticks", action="store_true",
                    help="only the lockstep tick breakdown (N = 2 and 10, every configuration back to back)")
    ap.add_argument("--baseline", type=Path, metavar="DIR",
                    help="also run an older checkout's `rendezvous run` alternating with this tree's (paper, N = 10)")
    ap.add_argument("--hosts", action="append", default=[], metavar="N:K,K,...",
                    help="only: N UAVs with K companions per process, each K alternating run by run (bench/hosts.py)")
    ap.add_argument("--inner-loop", choices=("ideal", "px4", "ardupilot"),
                    help="the missions fly this inner loop (run's --inner-loop; default: the mission's)")
    ap.add_argument("--missions-only", action="store_true",
                    help="only the missions (full stack and batch), e.g. `--missions-only --uavs '' --inner-loop px4`")
    args = ap.parse_args(argv)
    if args.hosts:
        return _main_hosts(args)
    repeats = args.repeats or (1 if args.quick else 3)
    uavs = ("5,10" if args.quick else "5,10,20,50") if args.uavs is None else args.uavs  # '': the paper one only
    ns = [int(x) for x in uavs.split(",") if x]

    def log(text: str) -> None:
        print(text, end="", file=sys.stderr, flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="rendezvous-bench-"))
    res: dict = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cpus, Python {platform.python_version()}",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "repeats": repeats,
        "quick": args.quick,
        "load_avg_start": os.getloadavg(),
        "baseline_dir": str(args.baseline) if args.baseline else None,
    }
    loop_args = ["--inner-loop", args.inner_loop] if args.inner_loop else []
    res["inner_loop"] = args.inner_loop
    if args.missions_only:
        res["missions"] = bench_missions([None, *ns], args.seed, repeats, args.timeout, tmp, log, loop_args)
        args.json.write_text(json.dumps(res, indent=2))
        print(table(res))
        shutil.rmtree(tmp, ignore_errors=True) if not args.keep else None
        return 0
    log("lockstep tick breakdown ...\n")
    res["ticks"] = bench_ticks([None, 10], TICK_CONFIGS, args.seed, tmp, log)
    if args.baseline:
        log("old tree against this one ...\n")
        res["baseline"] = bench_baseline([None, 10], args.baseline, args.seed, repeats, tmp, log)
    if args.ticks:
        res["load_avg_end"] = os.getloadavg()
        load = "load average (1/5/15 min) at the start {}, at the end {}".format(
            *("/".join(f"{x:.1f}" for x in res[k]) for k in ("load_avg_start", "load_avg_end")))
        print("\n".join(tick_table(res["ticks"]) + baseline_table(res.get("baseline", []), str(args.baseline))
                        + ["", load]))
        shutil.rmtree(tmp, ignore_errors=True) if not args.keep else None
        return 0
    log("physics ...\n")
    res["physics"] = bench_physics([1, 10, 100, 1000], 20000 if args.quick else 60000, repeats)
    res["telemetry"] = bench_telemetry(repeats)
    log("missions (lockstep full stack and batch) ...\n")
    res["missions"] = bench_missions([None, *ns], args.seed, repeats, args.timeout, tmp, log, loop_args)
    log("real time ...\n")
    res["realtime"] = bench_realtime(
        [2] if args.quick else [2, 10], 4.0 if args.quick else 8.0, args.seed, tmp, log
    )
    res["load_avg_end"] = os.getloadavg()
    args.json.write_text(json.dumps(res, indent=2))
    print(table(res))
    from bench import fleet

    fleet.report_for_run(res, args)  # the fleet engine beside batch and stack (bench/fleet.py)
    print(f"\nwrote {args.json}" + (f"; runs in {tmp}" if args.keep else ""))
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _main_hosts(args: argparse.Namespace) -> int:
    """`--hosts`: companions per process, side by side (bench/hosts.py); writes its rows to --json."""
    from bench import hosts

    specs = [hosts.parse_spec(t) for t in args.hosts]
    tmp = Path(tempfile.mkdtemp(prefix="rendezvous-bench-"))
    load0 = os.getloadavg()
    rows = hosts.bench_hosts(specs, args.seed, args.repeats or 2, args.timeout,
                             tmp, lambda text: print(text, end="", file=sys.stderr, flush=True))
    load1 = os.getloadavg()
    args.json.write_text(json.dumps({"date": time.strftime("%Y-%m-%d %H:%M"), "hosts": rows,
                                     "load_avg_start": load0, "load_avg_end": load1}, indent=2, default=str))
    print("\n".join(hosts.hosts_table(rows, load0, load1)))
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
