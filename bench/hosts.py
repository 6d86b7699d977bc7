"""Several companions per process against one per process (`run --companions-per-process K`), side by side.

    .venv/bin/python -m bench.run --hosts 10:1,5,10 --hosts 50:1,25 --hosts 100:50 [--repeats R]

For each N the K values run alternating, repeat by repeat (the same machine load for each), lockstep, whole
`rendezvous run` processes: real-time factor of the process and of the flight, wall s, CPU s per role (every
companion process together), whether every UAV arrived, the spread at 0.1 m, lockstep waits that expired.
"""

from __future__ import annotations

import os
from pathlib import Path

from bench.stack import companion_cpu_per_tick_ms, fmt, label, med, mission_args, run_process


def parse_spec(text: str) -> tuple[int, list[int]]:
    """`N:K,K,...` -> (N, [K, ...]); raises ValueError with the reason."""
    n, sep, ks = text.partition(":")
    if not sep or not n.isdigit() or not all(k.isdigit() and int(k) >= 1 for k in ks.split(",")):
        raise ValueError(f"--hosts {text!r}: expected N:K,K,... e.g. 50:1,25")
    return int(n), [int(k) for k in ks.split(",")]


def bench_hosts(specs: list[tuple[int, list[int]]], seed: int, repeats: int, timeout_s: float, tmp: Path,
                log) -> list[dict]:
    rows = []
    for n, ks in specs:
        runs: dict[int, list[dict]] = {k: [] for k in ks}
        reps = repeats if n < 50 else 1  # N >= 50: minutes per run
        for rep in range(reps):
            for k in ks:
                d = tmp / f"hosts_N{n}_K{k}_{rep}"
                log(f"  N={n:<4d} K={k:<4d} run {rep + 1}/{reps} ...")
                r = run_process(["run", "--quiet", "--out", str(d), *mission_args(n, seed),
                                 "--companions-per-process", str(k)], d, timeout_s)
                m = r["metrics"]
                sim = m.get("sim_time_s")
                r["rtf"] = sim / r["wall_s"] if sim and not r["timed_out"] else None
                r["rtf_flight"] = sim / m["wall_time_s"] if sim and m.get("wall_time_s") else None
                runs[k].append(r)
                log(f" {r['wall_s']:.1f} s wall, rtf {r['rtf'] or 0:.2f}x (flight {r['rtf_flight'] or 0:.2f}x)"
                    f"{' TIMEOUT' if r['timed_out'] else ''} exit {r['code']}, arrived {m.get('arrived_all')}\n")
        for k, rs in runs.items():
            last = rs[-1]["metrics"]
            spread = (last.get("spread_s") or {}).get("0.1")
            rows.append({
                "mission": label(n), "uavs": n, "per_process": k, "repeats": len(rs),
                "rtf": med([r["rtf"] for r in rs]), "rtf_flight": med([r["rtf_flight"] for r in rs]),
                "wall_s": med([r["wall_s"] for r in rs]), "sim_s": last.get("sim_time_s"),
                "cpu_s": {role: med([r["cpu_s"][role] for r in rs]) for role in ("sitl", "companions", "launcher")},
                "companion_cpu_per_tick_ms": med([companion_cpu_per_tick_ms(r) for r in rs]),
                "arrived_all": last.get("arrived_all"), "spread_0.1_ms": spread * 1e3 if spread is not None else None,
                "lockstep_timeouts": last.get("lockstep_timeouts"), "failures": last.get("failures"),
                "timed_out": any(r["timed_out"] for r in rs), "exit": [r["code"] for r in rs],
            })
    return rows


def _waits(counts: dict | None) -> str:
    """Expired lockstep waits as simulator/peer wait (0/0 in a reproducible run)."""
    return "-" if counts is None else f"{counts.get('simulator', 0)}/{counts.get('peer_wait', 0)}"


def hosts_table(rows: list[dict], load_start: tuple, load_end: tuple) -> list[str]:
    lines = ["companions per process (K), lockstep, whole `rendezvous run`, alternating runs, medians",
             f"{'mission':9s} {'K':>4s} {'runs':>4s} {'sim s':>6s} {'wall s':>7s} {'whole rtf':>9s} "
             f"{'flight rtf':>10s} {'CPU s sim/comp/launcher':>24s} {'comp ms/tick':>12s} {'arrived':>7s} "
             f"{'spread@0.1m':>11s} {'ls waits':>8s}"]
    for r in rows:
        c = r["cpu_s"]
        cpu = "/".join(fmt(c[k], ".1f") for k in ("sitl", "companions", "launcher"))
        spread = r["spread_0.1_ms"]
        lines.append(f"{r['mission']:9s} {r['per_process']:>4d} {r['repeats']:>4d} {fmt(r['sim_s'], '.1f'):>6s} "
                     f"{fmt(r['wall_s'], '.1f'):>7s} {fmt(r['rtf'], '.2f', 'x'):>9s} "
                     f"{fmt(r['rtf_flight'], '.2f', 'x'):>10s} {cpu:>24s} "
                     f"{fmt(r['companion_cpu_per_tick_ms'], '.3f'):>12s} {str(r['arrived_all']):>7s} "
                     f"{(fmt(spread, '.3f') + ' ms') if spread is not None else '-':>11s} "
                     f"{_waits(r['lockstep_timeouts']):>8s}" + ("  TIMEOUT" if r["timed_out"] else ""))
    by_n: dict[int, dict[int, dict]] = {}
    for r in rows:
        by_n.setdefault(r["uavs"], {})[r["per_process"]] = r
    for n, byk in by_n.items():
        one = byk.get(1)
        for k, r in byk.items():
            if one is None or k == 1 or not (one["rtf_flight"] and r["rtf_flight"]):
                continue
            cpu1, cpuk = one["cpu_s"]["companions"], r["cpu_s"]["companions"]
            lines.append(f"  N={n}: K={k} / K=1 flight rtf {r['rtf_flight'] / one['rtf_flight']:.2f}x, whole "
                         f"{(r['rtf'] or 0) / (one['rtf'] or 1):.2f}x, companion CPU "
                         f"{(cpuk / cpu1) if cpu1 and cpuk else float('nan'):.2f}x")
    lines.append("load average (1/5/15 min) at the start {}, at the end {}; {} cpus".format(
        "/".join(f"{x:.1f}" for x in load_start), "/".join(f"{x:.1f}" for x in load_end), os.cpu_count()))
    return lines
