"""Whole `rendezvous` processes as the benchmarks run them: wall time, peak memory and CPU seconds per process
role (from the launcher's pids.json and /proc), and the small helpers of their tables. Shared by bench/run.py and
bench/hosts.py (which import this module, never each other).
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from mission.spec.schema import MissionError, load

ROOT = Path(__file__).resolve().parent.parent
RENDEZVOUS = [sys.executable, "-m", "mission.cli"]  # the command, by its entry module (a child process)


# ------------------------------------------------------------------ processes and memory
def _vmhwm_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds a process has used so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def run_process(argv: list[str], out: Path, timeout_s: float, cwd: Path = ROOT) -> dict:
    """Run `rendezvous ...` (of the tree at `cwd`) to completion; wall time of the whole process, peak memory
    and CPU seconds per process role."""
    out.mkdir(parents=True, exist_ok=True)
    peak: dict[str, int] = {}
    cpu: dict[str, float] = {}  # newest CPU seconds seen per process (children: until they exit)
    t0 = time.perf_counter()
    p = subprocess.Popen(
        RENDEZVOUS + argv,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )
    pids_file = out / "pids.json"
    deadline = t0 + timeout_s
    timed_out = False
    while p.poll() is None:
        if time.perf_counter() > deadline:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
            timed_out = True
            break
        roles = {"launcher": p.pid}
        try:
            roles.update(json.loads(pids_file.read_text()))
        except (OSError, ValueError):
            pass
        seen: set[int] = set()  # a companion host is listed once per hosted companion too: count its pid once
        for name, pid in roles.items():
            if pid in seen:
                continue
            seen.add(pid)
            kib = _vmhwm_kib(pid)
            role = "companion" if name.startswith("companion") else name
            if kib is not None:
                peak[role] = max(peak.get(role, 0), kib)
            c = _cpu_s(pid)
            if c is not None:
                cpu[name] = c
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    text = p.stdout.read().decode(errors="replace") if p.stdout else ""
    metrics = {}
    try:
        metrics = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        pass
    return {
        "wall_s": wall,
        "code": p.returncode,
        "timed_out": timed_out,
        "metrics": metrics,
        "peak_kib": peak,
        "cpu_s": {"sitl": cpu.get("sitl"), "companions": sum(v for k, v in cpu.items() if k.startswith("companion")),
                  "launcher": cpu.get("launcher")},
        "tail": text.strip().splitlines()[-3:],
        "out": out,
    }


def companion_cpu_per_tick_ms(r: dict) -> float | None:
    """CPU ms one companion process spent per control tick of the flight (whole process, start-up included):
    the companions' CPU seconds over (UAVs x simulated s x control rate)."""
    m, cpu = r["metrics"], r["cpu_s"].get("companions")
    try:
        rate_hz = load(r["out"] / "mission.toml").rates.control_hz
    except (OSError, MissionError):
        rate_hz = 50.0
    n, sim = len(m.get("uavs") or []), m.get("sim_time_s")
    return 1e3 * cpu / (n * sim * rate_hz) if cpu and n and sim else None


def mission_args(n: int | None, seed: int) -> list[str]:
    return [] if n is None else ["--uavs", str(n), "--seed", str(seed)]


def label(n: int | None) -> str:
    return "paper (N=2)" if n is None else f"N={n}"


def med(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return statistics.median(xs) if xs else None


def fmt(x, spec=".1f", unit=""):
    return "-" if x is None else f"{x:{spec}}{unit}"
