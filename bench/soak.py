"""Soak: nothing grows over a long flight (a benchmark, not a test; tests/test_soak.py runs `--quick`).

    .venv/bin/python bench/soak.py            # N = 3 and N = 10, real time x20, one simulated hour at the goal
    .venv/bin/python bench/soak.py --quick    # N = 3, real time x5, 150 simulated s at the goal, loose bounds
    .venv/bin/python -m bench.soak --uavs 10 --speedup 4 --json /tmp/soak.json
    options: --uavs 3,10  --seed S  --speedup X  --clock realtime|lockstep  --companions-per-process K
             --hold-s H  --settle-s S  --window-s W  --period-s P  --timeout S (wall, per run)
             --json bench/soak.json  --keep (keep the run directories)

Each run is `rendezvous run --uavs N --seed S --clock realtime --speedup X` whose mission holds at the goal for
`land_after_s` = H simulated seconds after the arrival and then lands. Its launcher is a child process (this file
with `--child`): mission.stack.launch.Launcher with one change, the stop rule (not TAIL_MS after the last arrival
but H + LAND_MARGIN_S after it: every UAV holds for H, then lands). This process only watches: every
`--period-s` of wall time it samples every process of the run (the launcher, the simulator, each companion, from
pids.json): resident memory (/proc/PID/status VmRSS), open descriptors (/proc/PID/fd), CPU seconds and the size of
every tlog, with the simulation time of the sample (the newest LOCAL_POSITION_NED flushed to sitl_v1.tlog,
advanced by its wall-clock age x X, at most LAG_CAP_S of it).

After the run, over the hold (from `--settle-s` after the last arrival to the first landing):
- growth: the least-squares slope of RSS against simulation time, MiB per simulated hour, per process;
- descriptors: their range over the hold (constant: one value);
- tlog bytes per simulated second of each process's tlogs over the first and the last `--window-s` of the hold,
  counted untrimmed (MAVLink 2 trims a payload's trailing zeros, so a vehicle at rest logs shorter frames: the
  values change, not the log; the recorded bytes are kept beside them),
  their ratio and what changed (frames per second and bytes per record of the message ids that moved most), from
  the records' own wall-clock stamps (exact: no flush or sampling noise);
- lost: setpoints (SET_ATTITUDE_TARGET the companion logged as sent, while the simulator was receiving, that the
  simulator never logged; frames matched by their bytes), telemetry (LOCAL_POSITION_NED the simulator sent, while
  the companion was receiving, that the companion never logged), peer silences (metrics.json `peers_lost`);
- pacing: the speedup achieved over the hold, the share of control ticks answered (distinct setpoint stamps the
  simulator received per telemetry sample; in real time a companion that finds two samples waiting answers the
  newer only), offboard failsafes and vehicle-link losses (the companions' event lines);
- hold error: the largest horizontal distance to the goal and the largest altitude error of any UAV over the
  hold, from the simulator's LOCAL_POSITION_NED (still air, perfect sensors: the truth);
- the launcher after the flight: its peak RSS (VmHWM) while it reads the logs for metrics.json and the plots,
  over the position samples those traces hold (bytes per sample).
Prints a table per run and a markdown summary, checks the targets (TARGETS; `--quick`: QUICK_TARGETS), writes
bench/soak.json (or --json) and exits 1 if a target is missed.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import platform
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

if __name__ == "__main__" and not __package__:
    # `python bench/soak.py` is `python -m bench.soak` from the root (bench/run.py says why)
    import runpy

    sys.path[0] = str(Path(__file__).resolve().parent.parent)
    runpy.run_module("bench.soak", run_name="__main__", alter_sys=True)
    raise SystemExit(0)


from companion.link import frame as wire
from mission.spec.schema import Mission, load, random_mission

ROOT = Path(__file__).resolve().parent.parent

SET_ATTITUDE_TARGET = 82
LOCAL_POSITION_NED = 32
_LPN = struct.Struct("<I3f")  # LOCAL_POSITION_NED's time_boot_ms, x, y, z (MAVLink 2 trims trailing zeros)
_STAMP = struct.Struct(">Q")
LAND_MARGIN_S = 20.0  # simulated s after the last UAV's hold: every UAV has landed (from <= 5.5 m)
LAG_CAP_S = 0.1  # a sample's simulation time is extrapolated from the newest flushed record by at most this (wall)
MIB = 1024 * 1024
STOP_WAIT_S = 600.0  # a launcher stopped at the timeout still reads the logs for metrics.json (N = 10, 1 h: ~3 min)
SERIES_POINTS = 60  # samples kept per run in the results file (every k-th)
NO_ARRIVAL_FROM_S = 120.0  # a run where not every UAV arrived: growth and descriptors from here to its end

# The issue's targets: RSS growth per simulated hour <= 1 MiB (simulator, companions, and the launcher while the
# flight runs), descriptors constant, tlog bytes per second constant within 1 %, nothing lost, hold error <= 1 cm.
TARGETS = {"rss_mib_per_h": 1.0, "fd_range": 0, "tlog_ratio_dev": 0.01, "lost": 0, "hold_error_m": 0.01}
# --quick (tests/test_soak.py): 2 simulated minutes extrapolated to an hour multiply a single allocator step
# (0.03-0.2 MiB, measured) by 30, so 0-6 MiB/h measured and a bound of 16; the tlog windows are 30 s and the
# share of ticks answered moves with the machine's load (5 %); descriptors, losses and the hold error: the full
# targets.
QUICK_TARGETS = {"rss_mib_per_h": 16.0, "fd_range": 0, "tlog_ratio_dev": 0.05, "lost": 0, "hold_error_m": 0.01}
PACED_SPEEDUP = 0.97  # a real-time run whose hold ran slower than this x the asked speedup did not keep pace (nor
# one with an offboard failsafe or a vehicle-link loss); the share of control ticks answered is reported only (on a
# quiet machine N = 3 at x20 answers 90 % and holds to 0.6 um)


# ------------------------------------------------------------------ the mission and the launcher child
def soak_mission(n: int, seed: int, speedup: float, hold_s: float, clock: str = "realtime") -> Mission:
    """`--uavs N --seed S --clock CLOCK --speedup X`, holding H s at the goal before it lands."""
    m = random_mission(load(None), n, seed)
    return replace(m, name=f"soak-n{n}-s{seed}", environment=replace(m.environment, seed=seed), clock=clock,
                   speedup=speedup, land_after_s=hold_s, time_limit_s=hold_s + 120.0 + LAND_MARGIN_S)


def _status_kib(pid: int | str, key: str) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def run_child(args: argparse.Namespace) -> int:
    """`--child DIR`: the launcher of one soak run, in its own process (the parent samples it)."""
    from mission.analysis import metrics as mx
    from mission.stack.launch import Launcher

    class SoakLauncher(Launcher):
        """The launcher with the soak's stop rule: every UAV holds `land_after_s` after its arrival, then lands."""

        def _flight_over(self, watch, dead, end_ms) -> bool:
            if not super()._flight_over(watch, dead, end_ms):  # not every UAV has arrived (+ TAIL_MS) yet
                return False
            if self.progress.sim_ms >= end_ms or not watch.arrived_ms:
                return True  # the time limit (a failure, recorded)
            hold_ms = round((self.m.land_after_s + LAND_MARGIN_S) * 1000)
            return self.progress.sim_ms >= max(watch.arrived_ms.values()) + hold_ms

        def finish(self, wall_time_s):
            before = _status_kib("self", "VmRSS")
            t0 = time.monotonic()
            res = super().finish(wall_time_s)
            (self.run_dir.path / "soak_launcher.json").write_text(json.dumps({
                "rss_before_finish_kib": before, "hwm_after_finish_kib": _status_kib("self", "VmHWM"),
                "finish_wall_s": time.monotonic() - t0}))
            return res

    m = soak_mission(args.n, args.seed, args.speedup, args.hold_s, args.clock)
    launcher = SoakLauncher(m, args.child, protocol=True, quiet=True,
                            companions_per_process=args.companions_per_process)
    res = launcher.run()
    print(mx.table(res), flush=True)
    problem = launcher.wait_plots(res)
    if problem:
        print(f"warning: {problem}", flush=True)
    return 130 if launcher.interrupted else (1 if res["failures"] or not res["arrived_all"] else 0)


# ------------------------------------------------------------------ sampling
def _fd_count(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds a process has used so far."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _tail_sim_s(path: Path, speedup: float) -> float | None:
    """Simulation time now: the newest LOCAL_POSITION_NED flushed to a simulator tlog (its time_boot_ms), advanced
    by the record's wall-clock age x `speedup` (0 in lockstep), at most LAG_CAP_S of it; None before there is one."""
    try:
        with open(path, "rb") as f:
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - 8192))
            data = f.read()
    except OSError:
        return None
    best = None
    i = data.find(b"\xfd", 8)
    while i >= 8:  # candidate frames; the last valid LOCAL_POSITION_NED wins
        n = wire.length_at(data, i)
        if (n is not None and i + n <= len(data) and i + 10 <= len(data) and data[i + 7] == LOCAL_POSITION_NED
                and not data[i + 8] and not data[i + 9] and wire.crc_ok(data[i:i + n])):
            best = (_STAMP.unpack_from(data, i - 8)[0], wire.first_u32(data[i:i + n]))
        i = data.find(b"\xfd", i + 1)
    if best is None:
        return None
    stamp_us, boot_ms = best
    age_s = min(max(0.0, time.time() - stamp_us / 1e6), LAG_CAP_S)
    return boot_ms / 1000.0 + age_s * speedup


def sample(out: Path, launcher_pid: int, speedup: float) -> dict:
    """One sample of every process of the run (a hosted companion is listed under its host's pid too)."""
    pids = {"launcher": launcher_pid}
    try:
        pids.update(json.loads((out / "pids.json").read_text()))
    except (OSError, ValueError):
        pass
    rss, fds, cpu = {}, {}, {}
    for name, pid in pids.items():
        kib, nfd, c = _status_kib(pid, "VmRSS"), _fd_count(pid), _cpu_s(pid)
        if kib is not None and nfd is not None and c is not None:
            rss[name], fds[name], cpu[name] = kib, nfd, c
    tlogs = {}
    for p in out.glob("*.tlog"):
        try:
            tlogs[p.name] = p.stat().st_size
        except OSError:
            pass
    return {"wall_s": time.monotonic(), "sim_s": _tail_sim_s(out / "sitl_v1.tlog", speedup), "rss_kib": rss,
            "fds": fds, "cpu_s": cpu, "tlog_bytes": tlogs, "pids": pids}


def soak_run(n: int, args: argparse.Namespace, tmp: Path, log) -> dict:
    """Fly one soak run (its launcher a child process) and sample it until it exits or `--timeout`."""
    out = tmp / f"soak_n{n}"
    out.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, str(Path(__file__).resolve()), "--child", str(out), "--n", str(n), "--seed",
            str(args.seed), "--speedup", str(args.speedup), "--hold-s", str(args.hold_s), "--clock", args.clock,
            "--companions-per-process", str(args.companions_per_process)]
    t0 = time.monotonic()
    load0 = os.getloadavg()
    with open(out / "launcher.log", "wb") as lf:
        p = subprocess.Popen(argv, cwd=ROOT, stdout=lf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    samples: list[dict] = []
    known: dict[str, int] = {}  # every pid seen, to stop what is left by pid at the end
    timed_out = False
    pace = args.speedup if args.clock == "realtime" else 2.0  # lockstep: N = 10 flies at 2-3x on 2 loaded cores
    timeout_s = args.timeout or 120.0 + 3.0 * (args.hold_s + 180.0) / pace
    next_t = t0
    try:
        while p.poll() is None:
            if time.monotonic() - t0 > timeout_s:
                timed_out = True
                break
            s = sample(out, p.pid, args.speedup if args.clock == "realtime" else 0.0)
            known.update(s["pids"])
            samples.append(s)
            next_t += args.period_s
            time.sleep(max(0.0, next_t - time.monotonic()))
    finally:
        _stop(p, known)
    wall = time.monotonic() - t0
    load = "/".join(f"{a:.1f}-{b:.1f}" for a, b in zip(load0, os.getloadavg(), strict=True))
    run = {"n": n, "clock": args.clock, "speedup": args.speedup, "hold_s": args.hold_s,
           "companions_per_process": args.companions_per_process, "wall_s": wall, "code": p.returncode,
           "timed_out": timed_out, "load_avg": load}
    (out / "samples.json").write_text(json.dumps(samples))  # `--analyse DIR` reads them again
    (out / "soak_run.json").write_text(json.dumps(run))
    log(f" {wall:.0f} s wall, {len(samples)} samples" + (" TIMEOUT" if timed_out else "")
        + (f" exit {p.returncode}" if p.returncode else "") + "\n")
    return {**run, "out": out, "samples": samples}


def reload_run(out: Path) -> dict:
    """A kept run directory's run as `soak_run` returned it (`--analyse DIR`: the analysis again, no flight)."""
    samples = json.loads((out / "samples.json").read_text())
    try:
        run = json.loads((out / "soak_run.json").read_text())
    except (OSError, ValueError):
        wall = samples[-1]["wall_s"] - samples[0]["wall_s"] if samples else 0.0
        run = {"wall_s": wall, "code": None, "timed_out": False, "load_avg": None}
    m = load(out / "mission.toml")  # the mission as flown: its clock, speedup and hold
    hosts = {name for s in samples for name in s["pids"] if name.startswith("companion_host")}
    k = math.ceil(len(m.vehicles) / len(hosts)) if hosts else 1
    run = {"n": len(m.vehicles), "clock": m.clock, "speedup": m.speedup, "hold_s": m.land_after_s,
           "companions_per_process": k, **run}
    return {**run, "out": out, "samples": samples}


def _stop(p: subprocess.Popen, known: dict[str, int]) -> None:
    """The launcher (SIGTERM: it stops its children), then any child of it still alive, by pid."""
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)  # it stops its children, then writes metrics.json from the logs
        try:
            p.wait(STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
    for name, pid in known.items():
        if name != "launcher" and pid != p.pid and Path(f"/proc/{pid}").exists():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


# ------------------------------------------------------------------ logs after the run
def _records(path: Path):
    """(stamp us, frame) of a tlog we wrote whole (fast: lengths from the headers, no CRC)."""
    try:
        data = path.read_bytes()
    except OSError:
        return
    i, n = 0, len(data)
    length_at = wire.length_at
    while i + 8 < n:
        k = length_at(data, i + 8)
        if k is None or i + 8 + k > n:
            return
        yield _STAMP.unpack_from(data, i)[0], data[i + 8:i + 8 + k]
        i += 8 + k


def _lpn(frame: bytes) -> tuple[int, float, float, float]:
    body = wire.payload(frame)[:_LPN.size]
    return _LPN.unpack(body + bytes(_LPN.size - len(body)))


def vehicle_links(out: Path, m: Mission, hold: tuple[float, float], window_s: float) -> dict:
    """Per vehicle: setpoints and telemetry lost on its link, control ticks answered (over the hold, its first and
    its last `window_s`) and the hold error over `hold` (mission s = simulation s: every vehicle boots at
    simulation time 0 here)."""
    goal_x, goal_y = m.goal_xy_m
    tot = {"setpoints_sent": 0, "setpoints_lost": 0, "telemetry_sent": 0, "telemetry_lost": 0, "hold_ticks": 0,
           "hold_answered": 0, "hold_xy_m": 0.0, "hold_z_m": 0.0, "position_samples": 0}
    per: dict[int, dict] = {}
    lo_ms, hi_ms = round(hold[0] * 1000), round(hold[1] * 1000)
    w_ms = round(window_s * 1000)
    win = {"first": [0, 0], "last": [0, 0]}  # ticks, answered

    def windows(t_ms: int):
        if lo_ms <= t_ms <= lo_ms + w_ms:
            yield "first"
        if hi_ms - w_ms <= t_ms <= hi_ms:
            yield "last"
    for v in m.vehicles:
        sim_rx: set[bytes] = set()
        sim_tx: dict[bytes, int] = {}
        answered: set[int] = set()  # setpoint stamps (the tick each answered) received over the hold
        ticks = 0
        xy = z = 0.0
        last_ms = -1
        for us, f in _records(out / f"sitl_v{v.id}.tlog"):
            mid = f[7] | f[8] << 8 | f[9] << 16
            if mid == SET_ATTITUDE_TARGET:
                sim_rx.add(f)
                t_ms = wire.first_u32(f)
                if lo_ms <= t_ms <= hi_ms and t_ms not in answered:
                    answered.add(t_ms)
                    for k in windows(t_ms):
                        win[k][1] += 1
            elif mid == LOCAL_POSITION_NED and f[5] == v.id:
                sim_tx[f] = us
                t_ms, x, y, zz = _lpn(f)
                if t_ms > last_ms:
                    last_ms = t_ms
                    tot["position_samples"] += 1
                    if lo_ms <= t_ms <= hi_ms:  # NED -> paper frame: x north, y west, z up
                        ticks += 1
                        for k in windows(t_ms):
                            win[k][0] += 1
                        xy = max(xy, math.hypot(x - goal_x, -y - goal_y))
                        z = max(z, abs(-zz - v.altitude_m))
        comp_tx: list[tuple[int, bytes]] = []
        comp_rx: list[bytes] = []
        for us, f in _records(out / f"companion_v{v.id}_vehicle.tlog"):
            mid = f[7] | f[8] << 8 | f[9] << 16
            if mid == SET_ATTITUDE_TARGET and f[5] == v.id and f[6] != 1:
                comp_tx.append((us, f))
            elif mid == LOCAL_POSITION_NED and f in sim_tx:
                comp_rx.append(f)
        # lost = sent while the other end was demonstrably listening (between its first and last receipt)
        rx_at = [t for t, f in comp_tx if f in sim_rx]
        window = [f for t, f in comp_tx if rx_at and rx_at[0] <= t <= rx_at[-1]]
        got = set(comp_rx)
        ts = [sim_tx[f] for f in comp_rx]
        t_lo, t_hi = (min(ts), max(ts)) if ts else (1, 0)
        twin = [f for f, t in sim_tx.items() if t_lo <= t <= t_hi]
        row = {"setpoints_sent": len(window), "setpoints_lost": sum(1 for f in window if f not in sim_rx),
               "telemetry_sent": len(twin), "telemetry_lost": sum(1 for f in twin if f not in got),
               "hold_ticks": ticks, "hold_answered": len(answered), "hold_xy_m": xy, "hold_z_m": z}
        per[v.id] = row
        for k in ("setpoints_sent", "setpoints_lost", "telemetry_sent", "telemetry_lost", "hold_ticks",
                  "hold_answered"):
            tot[k] += row[k]
        tot["hold_xy_m"], tot["hold_z_m"] = max(tot["hold_xy_m"], xy), max(tot["hold_z_m"], z)
    tot["ticks_answered"] = tot["hold_answered"] / tot["hold_ticks"] if tot["hold_ticks"] else None
    for k, (n, a) in win.items():
        tot[f"ticks_answered_{k}"] = a / n if n else None
    tot["per_vehicle"] = per
    return tot


def _event_lines(out: Path) -> dict[str, int]:
    """Offboard failsafes and vehicle-link losses in the companions' event lines (companion*.log)."""
    counts = {"failsafes": 0, "link_lost": 0}
    for p in out.glob("companion*.log"):
        for line in p.read_text(errors="replace").splitlines():
            counts["failsafes"] += "vehicle failsafe" in line
            counts["link_lost"] += "vehicle link lost" in line
    return counts


# ------------------------------------------------------------------ analysis
def _fit(xs: list[float], ys: list[float]) -> float | None:
    """Least-squares slope dy/dx."""
    if len(xs) < 3:
        return None
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx if sxx else None


def _processes(samples: list[dict]) -> tuple[list[str], dict[str, str]]:
    """The processes of the run, one name per pid (a companion host, not each companion it hosts), and the
    process that writes each companion's tlogs (companion_v{id} -> itself or its host)."""
    pids: dict[str, int] = {}
    for s in samples:
        pids.update(s["pids"])
    by_pid: dict[int, str] = {}
    for name, pid in sorted(pids.items(), key=lambda kv: kv[0].startswith("companion_v")):
        by_pid.setdefault(pid, name)  # launcher, sitl and hosts first: a hosted companion takes its host's name
    names = sorted(by_pid.values(), key=lambda n: (n != "launcher", n != "sitl", len(n), n))
    return names, {name: by_pid[pid] for name, pid in pids.items()}


def _owner(tlog: str, writer: dict[str, str]) -> str:
    """The process that writes a tlog: sitl_v*.tlog the simulator, companion_v{id}_*.tlog that companion's."""
    if tlog.startswith("sitl_"):
        return "sitl"
    base = "_".join(tlog.split("_")[:2])
    return writer.get(base, base)


def _sim_to_wall(out: Path) -> tuple[list[int], list[int]]:
    """(simulation ms, wall-clock stamp us) of every LOCAL_POSITION_NED sample in sitl_v1.tlog: where each
    simulated instant happened on the wall clock every tlog is stamped with."""
    sim_ms, wall_us = [], []
    for us, f in _records(out / "sitl_v1.tlog"):
        if f[7] == LOCAL_POSITION_NED and not f[8] and not f[9] and f[5] == 1:
            t = wire.first_u32(f)
            if not sim_ms or t > sim_ms[-1]:
                sim_ms.append(t)
                wall_us.append(us)
    return sim_ms, wall_us


def untrimmed_len(frame: bytes) -> int:
    """A tlog record's bytes (stamp + frame) had its payload not been trimmed: MAVLink 2 drops a payload's trailing
    zero bytes, so a frame's length follows its values (a vehicle at rest sends zero rates: a shorter ATTITUDE),
    not the log's growth. v1 frames and messages the dialect does not know count as recorded."""
    if frame[0] != wire.STX_V2:
        return 8 + len(frame)
    full = wire.payload_len(wire.msg_id(frame))
    return 8 + len(frame) if full is None else 8 + len(frame) - frame[1] + max(full, frame[1])


def tlog_rates(out: Path, writer: dict[str, str], windows: dict[str, tuple[float, float]]) -> dict[str, dict]:
    """Per process, for each window (simulation s): the bytes its tlogs recorded (stamp + frame, i.e. file bytes)
    per simulated second, and per message id the frames and bytes, from the records' own wall-clock stamps (exact:
    no flush or sampling in it)."""
    sim_ms, wall_us = _sim_to_wall(out)
    if not sim_ms:
        return {}

    def wall_at(t_s: float) -> int:
        i = min(bisect.bisect_left(sim_ms, round(t_s * 1000)), len(sim_ms) - 1)
        return wall_us[i]

    edges = {k: (wall_at(a), wall_at(b), b - a) for k, (a, b) in windows.items()}
    res: dict[str, dict] = {}
    for path in sorted(out.glob("*.tlog")):
        proc = res.setdefault(_owner(path.name, writer), {k: {"bytes": 0, "untrimmed": 0, "by_msg": {}}
                                                            for k in windows})
        for us, f in _records(path):
            for k, (lo, hi, _) in edges.items():
                if lo <= us < hi:
                    w = proc[k]
                    w["bytes"] += 8 + len(f)
                    w["untrimmed"] += untrimmed_len(f)
                    mid = f[7] | f[8] << 8 | f[9] << 16
                    c = w["by_msg"].setdefault(mid, [0, 0])
                    c[0] += 1
                    c[1] += 8 + len(f)
    for proc in res.values():
        for k, w in proc.items():
            w["bps"] = w["bytes"] / edges[k][2]
            w["untrimmed_bps"] = w["untrimmed"] / edges[k][2]
    return res


def rate_change(r: dict, top: int = 3) -> str:
    """What changed between the first and the last window of a process's tlogs: the message ids whose bytes per
    second changed most, with their frames per second and bytes per record (stamp + frame)."""
    a, b = r["first"], r["last"]
    wa, wb = r["first_s"], r["last_s"]
    mids = set(a["by_msg"]) | set(b["by_msg"])
    delta = sorted(mids, key=lambda m: -abs(b["by_msg"].get(m, [0, 0])[1] / wb - a["by_msg"].get(m, [0, 0])[1] / wa))
    parts = []
    for m in delta[:top]:
        (na, ba), (nb, bb) = a["by_msg"].get(m, [0, 0]), b["by_msg"].get(m, [0, 0])
        if abs(bb / wb - ba / wa) < 1e-3 * a["bps"]:
            break
        parts.append(f"msg {m}: {na / wa:.2f} -> {nb / wb:.2f} frames/s, {ba / max(na, 1):.2f} -> "
                     f"{bb / max(nb, 1):.2f} B/record")
    return "; ".join(parts) or "-"


def analyse(run: dict, args: argparse.Namespace) -> dict:
    """Growth, descriptors, tlog rates, losses, pacing and hold error of one soak run."""
    out: Path = run["out"]
    hold_s = run["hold_s"]
    m = soak_mission(run["n"], args.seed, run["speedup"], hold_s, run["clock"])
    res: dict = {"n": run["n"], "speedup": run["speedup"], "clock": run["clock"], "hold_s": hold_s,
                 "companions_per_process": run["companions_per_process"], "wall_s": run["wall_s"],
                 "code": run["code"], "timed_out": run["timed_out"], "samples": len(run["samples"]),
                 "run_dir": str(out), "load_avg": run.get("load_avg")}
    try:
        metrics = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        metrics = {}
    res["failures"] = metrics.get("failures", ["no metrics.json"]) + (["timed out"] if run["timed_out"] else [])
    r_min = str(min(m.radii_m))
    arrivals = (metrics.get("arrival_s") or {}).get(r_min) or {}
    start = metrics.get("start_s", m.start_s)
    res["arrival_s"] = arrivals
    res["final_altitude_m"] = metrics.get("final_altitude_m")
    res["sim_time_s"] = metrics.get("sim_time_s")
    res["events"] = _event_lines(out)
    res["peers_lost"] = len(metrics.get("peers_lost") or [])
    sims = [s["sim_s"] for s in run["samples"] if s["sim_s"] is not None and "sitl" in s["rss_kib"]]
    if arrivals and None not in arrivals.values() and len(arrivals) == run["n"]:
        last_arrival = start + max(arrivals.values())
        first_landing = start + min(arrivals.values()) + hold_s
        hold = (last_arrival + args.settle_s, min(first_landing, max(sims, default=first_landing)))
        if hold[1] - hold[0] < args.settle_s:
            res["error"] = (f"no hold: the last UAV arrived at {last_arrival:.0f} s, the flight ended at "
                            f"{max(sims, default=0.0):.0f} s")
            hold = (NO_ARRIVAL_FROM_S, max(sims, default=0.0))
    else:  # still measured (memory, descriptors, logs) from NO_ARRIVAL_FROM_S to the end, and a miss
        res["error"] = "not every UAV arrived"
        hold = (NO_ARRIVAL_FROM_S, max(sims, default=0.0))
    res["hold_window_s"] = hold
    # while the simulator runs: after it, the launcher reads the logs (reported apart, `launcher_after`)
    samples = [s for s in run["samples"] if s["sim_s"] is not None and hold[0] <= s["sim_s"] <= hold[1]
               and "sitl" in s["rss_kib"]]
    res["hold_samples"] = len(samples)
    if len(samples) < 3:
        res["error"] = f"{len(samples)} samples over the hold" + (f" ({res['error']})" if res.get("error") else "")
        res["processes"] = {}
        return res
    res["achieved_speedup"] = ((samples[-1]["sim_s"] - samples[0]["sim_s"])
                               / (samples[-1]["wall_s"] - samples[0]["wall_s"]))
    names, writer = _processes(run["samples"])
    w = min(args.window_s, (hold[1] - hold[0]) / 3)
    res["window_s"] = w
    rows = {}
    for name in names:
        pts = [(s["sim_s"], s["rss_kib"][name], s["fds"][name]) for s in samples if name in s["rss_kib"]]
        if len(pts) < 3:
            rows[name] = {"error": "too few samples"}
            continue
        slope = _fit([t for t, _, _ in pts], [k / 1024 for _, k, _ in pts])  # MiB per simulated s
        row = {"rss_start_mib": pts[0][1] / 1024, "rss_end_mib": pts[-1][1] / 1024,
               "rss_min_mib": min(k for _, k, _ in pts) / 1024, "rss_max_mib": max(k for _, k, _ in pts) / 1024,
               "rss_growth_mib_per_h": None if slope is None else slope * 3600.0,
               "fds_start": pts[0][2], "fds_end": pts[-1][2],
               "fd_range": max(f for _, _, f in pts) - min(f for _, _, f in pts)}
        cs = [s for s in samples if name in s["cpu_s"]]
        if len(cs) >= 2 and cs[-1]["wall_s"] > cs[0]["wall_s"]:
            row["cpu_frac"] = (cs[-1]["cpu_s"][name] - cs[0]["cpu_s"][name]) / (cs[-1]["wall_s"] - cs[0]["wall_s"])
        rows[name] = row
    windows = {"first": (hold[0], hold[0] + w), "last": (hold[1] - w, hold[1])}
    for name, r in tlog_rates(out, writer, windows).items():
        row = rows.get(name)
        if row is None or row.get("error"):
            continue
        first, last = r["first"]["bps"], r["last"]["bps"]
        full_first, full_last = r["first"]["untrimmed_bps"], r["last"]["untrimmed_bps"]
        r["first_s"] = r["last_s"] = w
        # the target is judged on the untrimmed bytes (what the log would hold were no payload trimmed); the bytes
        # as recorded are kept beside them
        row.update({"tlog_bps_first": full_first, "tlog_bps_last": full_last,
                    "tlog_ratio": full_last / full_first if full_first and full_last else None,
                    "tlog_recorded_bps_first": first, "tlog_recorded_bps_last": last,
                    "tlog_recorded_ratio": last / first if first and last else None, "tlog_change": rate_change(r)})
    res["processes"] = rows
    res["links"] = vehicle_links(out, m, hold, w)
    try:
        res["radio"] = json.loads((out / "radio.json").read_text())
    except (OSError, ValueError):
        res["radio"] = None
    try:
        lj = json.loads((out / "soak_launcher.json").read_text())
        extra = (lj["hwm_after_finish_kib"] - lj["rss_before_finish_kib"]) * 1024
        ns = res["links"]["position_samples"]
        res["launcher_after"] = {**lj, "extra_bytes": extra, "position_samples": ns,
                                 "bytes_per_sample": extra / ns if ns else None}
    except (OSError, ValueError, KeyError, TypeError):
        res["launcher_after"] = None
    every = max(1, math.ceil(len(run["samples"]) / SERIES_POINTS))
    res["series"] = {"columns": ["sim_s", "wall_s", "tlog_bytes", "{process: [rss_kib, fds, cpu_s]}"],
                     "rows": [[s["sim_s"], round(s["wall_s"] - run["samples"][0]["wall_s"], 2),
                               sum(s["tlog_bytes"].values()),
                               {k: [s["rss_kib"][k], s["fds"][k], round(s["cpu_s"][k], 2)] for k in names
                                if k in s["rss_kib"]}] for s in run["samples"][::every]]}
    return res


def paced(res: dict) -> list[str]:
    """Why a real-time run did not keep pace with its clock (empty: it did)."""
    if res["clock"] != "realtime" or res.get("error"):
        return []
    why = []
    got = res.get("achieved_speedup")
    if got is not None and got < PACED_SPEEDUP * res["speedup"]:
        why.append(f"the hold ran at x{got:.2f} of x{res['speedup']:g}")
    if res["events"]["failsafes"] or res["events"]["link_lost"]:
        why.append(f"{res['events']['failsafes']} offboard failsafes, {res['events']['link_lost']} link losses")
    return why


def check(res: dict, targets: dict) -> list[str]:
    """The targets this run misses (empty: every one holds)."""
    if res.get("error") and not res.get("processes"):
        return [res["error"] + (f" ({'; '.join(res['failures'])})" if res["failures"] else "")]
    miss = [res["error"]] if res.get("error") else []
    if res["failures"]:
        miss.append("failures: " + "; ".join(res["failures"]))
    for name, r in res["processes"].items():
        if r.get("error"):
            miss.append(f"{name}: {r['error']}")
            continue
        g = r["rss_growth_mib_per_h"]
        if g is None or g > targets["rss_mib_per_h"]:
            miss.append(f"{name}: RSS grows {fmt(g, '.2f')} MiB/h (> {targets['rss_mib_per_h']:g})")
        if r["fd_range"] > targets["fd_range"]:
            miss.append(f"{name}: descriptors {r['fds_start']} -> {r['fds_end']} (range {r['fd_range']})")
        ratio = r.get("tlog_ratio")
        if name != "launcher" and (ratio is None or abs(ratio - 1.0) > targets["tlog_ratio_dev"]):
            miss.append(f"{name}: tlog rate last/first {fmt(ratio, '.4f')} "
                        f"(not within {targets['tlog_ratio_dev']:.0%})")
    lk = res["links"]
    if lk["setpoints_lost"] + lk["telemetry_lost"] + res["peers_lost"] > targets["lost"]:
        miss.append(f"lost: {lk['setpoints_lost']} setpoints, {lk['telemetry_lost']} telemetry, "
                    f"{res['peers_lost']} peer silences")
    err = max(lk["hold_xy_m"], lk["hold_z_m"])
    if err > targets["hold_error_m"]:
        miss.append(f"hold error {err * 100:.3f} cm (> {targets['hold_error_m'] * 100:g} cm)")
    miss += [f"real time not kept: {w}" for w in paced(res)]
    return miss


# ------------------------------------------------------------------ tables
def fmt(x, spec=".2f", unit="") -> str:
    return "-" if x is None else f"{x:{spec}}{unit}"


def _label(res: dict) -> str:
    clock = f"real time x{res['speedup']:g}" if res["clock"] == "realtime" else "lockstep"
    k = res["companions_per_process"]
    return f"N = {res['n']}, {clock}" + (f", {k} companions per process" if k > 1 else "")


def table(res: dict) -> list[str]:
    head = f"{_label(res)}: hold {res['hold_s']:g} s"
    if res.get("error") and not res.get("processes"):
        return [head, f"  {res['error']}" + (f" ({'; '.join(res['failures'])})" if res["failures"] else ""),
                f"  events: {res['events']}, peer silences {res['peers_lost']}"]
    a, b = res["hold_window_s"]
    lines = [head + (f" ({res['error']}; measured from {NO_ARRIVAL_FROM_S:g} s to the end)" if res.get("error")
                     else "") + f", fitted over simulated {a:.0f}-{b:.0f} s ({res['hold_samples']} samples, windows of "
             f"{res['window_s']:.0f} s); {res['wall_s']:.0f} s wall, load average {res.get('load_avg')}",
             f"{'process':15s} {'RSS start':>9s} {'RSS end':>8s} {'MiB/h':>7s} {'fds':>7s} "
             f"{'tlog B/s first':>14s} {'last':>9s} {'ratio':>7s} {'CPU':>5s}"]
    for name, r in res["processes"].items():
        if r.get("error"):
            lines.append(f"{name:15s} {r['error']}")
            continue
        lines.append(f"{name:15s} {r['rss_start_mib']:9.2f} {r['rss_end_mib']:8.2f} "
                     f"{fmt(r['rss_growth_mib_per_h'], '+.3f'):>7s} {r['fds_start']:>3d}/{r['fds_end']:<3d} "
                     f"{fmt(r.get('tlog_bps_first'), '.0f'):>14s} {fmt(r.get('tlog_bps_last'), '.0f'):>9s} "
                     f"{fmt(r.get('tlog_ratio'), '.4f'):>7s} {fmt(r.get('cpu_frac'), '.0%'):>5s}")
    for name, r in res["processes"].items():
        if r.get("tlog_ratio") is not None and abs(r["tlog_ratio"] - 1.0) > 0.001:
            lines.append(f"  {name} tlog change: {r['tlog_change']}")
    lk = res["links"]
    lines.append(f"lost: setpoints {lk['setpoints_lost']}/{lk['setpoints_sent']}, telemetry "
                 f"{lk['telemetry_lost']}/{lk['telemetry_sent']}, peer silences {res['peers_lost']}; hold error "
                 f"{lk['hold_xy_m'] * 1000:.4f} mm horizontal, {lk['hold_z_m'] * 1000:.4f} mm altitude")
    lines.append(f"pacing: x{fmt(res.get('achieved_speedup'), '.2f')} over the hold, "
                 f"{fmt(lk['ticks_answered'], '.1%')} of the control ticks answered ("
                 f"{fmt(lk['ticks_answered_first'], '.1%')} in the first window, "
                 f"{fmt(lk['ticks_answered_last'], '.1%')} in the last), "
                 f"{res['events']['failsafes']} offboard failsafes, {res['events']['link_lost']} link losses")
    la = res.get("launcher_after")
    if la:
        lines.append(f"launcher after the flight (metrics.json + plots from the logs, {la['finish_wall_s']:.1f} s): "
                     f"peak {la['hwm_after_finish_kib'] / 1024:.1f} MiB, +{la['extra_bytes'] / MIB:.1f} MiB for "
                     f"{la['position_samples']} position samples = {fmt(la['bytes_per_sample'], '.0f')} B/sample")
    return lines


def markdown(runs: list[dict]) -> list[str]:
    """The summary as a markdown table: per run the launcher, the simulator and the companions (their ranges)."""
    lines = ["| run | process | RSS start -> end [MiB] | growth [MiB/h] | fds | tlog [B/s] first -> last | ratio |",
             "|---|---|---|---|---|---|---|"]
    for res in runs:
        if res.get("error") and not res.get("processes"):
            lines.append(f"| {_label(res)} | - | {res['error']} | | | | |")
            continue
        procs = res["processes"]
        groups = [("launcher", ["launcher"]), ("simulator", ["sitl"]),
                  (f"companions ({len(procs) - 2})", [k for k in procs if k not in ("launcher", "sitl")])]
        for title, keys in groups:
            rs = [procs[k] for k in keys if not procs[k].get("error")]
            if not rs:
                continue

            def span(key: str, spec: str, rs=rs) -> str:
                vals = [r[key] for r in rs if r.get(key) is not None]
                if not vals:
                    return "-"
                lo, hi = min(vals), max(vals)
                return f"{lo:{spec}}" if f"{lo:{spec}}" == f"{hi:{spec}}" else f"{lo:{spec}}..{hi:{spec}}"

            fds = span("fds_start", "d") + (" const" if all(r["fd_range"] == 0 for r in rs) else " varies")
            tl = "-" if title == "launcher" else f"{span('tlog_bps_first', '.0f')} -> {span('tlog_bps_last', '.0f')}"
            lines.append(f"| {_label(res)} | {title} | {span('rss_start_mib', '.2f')} -> {span('rss_end_mib', '.2f')}"
                         f" | {span('rss_growth_mib_per_h', '+.3f')} | {fds} | {tl} | "
                         f"{'-' if title == 'launcher' else span('tlog_ratio', '.4f')} |")
    return lines


def dump(doc: dict) -> str:
    """The results file: indented, but each sample of a run's series on one line."""
    marks = {}
    for i, r in enumerate(doc["runs"]):
        if isinstance(r.get("series"), dict):
            marks[i] = r["series"]["rows"]
            r["series"]["rows"] = f"@rows{i}@"
    try:
        text = json.dumps(doc, indent=1, default=str)
    finally:
        for i, rows in marks.items():
            doc["runs"][i]["series"]["rows"] = rows
    for i, rows in marks.items():
        text = text.replace(f'"@rows{i}@"', "[\n" + ",\n".join(json.dumps(x, separators=(",", ":"), default=str)
                                                             for x in rows) + "\n  ]")
    return text + "\n"


# ------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 3, x5, 150 simulated s at the goal, loose bounds")
    ap.add_argument("--uavs", default=None, help="comma-separated N (default 3,10; --quick 3)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--speedup", type=float, default=None, help="real-time speedup (default 20; --quick 5)")
    ap.add_argument("--clock", choices=["realtime", "lockstep"], default="realtime",
                    help="lockstep: the same soak as fast as the machine goes, every tick answered")
    ap.add_argument("--companions-per-process", type=int, default=1, help="K companions per process")
    ap.add_argument("--hold-s", type=float, default=None, help="simulated s at the goal (default 3600; quick 150)")
    ap.add_argument("--settle-s", type=float, default=None,
                    help="simulated s after the last arrival left out of the fit (default 60; quick 30)")
    ap.add_argument("--window-s", type=float, default=None,
                    help="simulated s of the first and last tlog-rate windows (default 600; quick 30)")
    ap.add_argument("--period-s", type=float, default=None, help="wall s between samples (default 2; quick 0.5)")
    ap.add_argument("--timeout", type=float, default=None, help="wall-clock bound per run [s]")
    ap.add_argument("--json", type=Path, default=None, help="results file (default bench/soak.json; quick: none)")
    ap.add_argument("--keep", action="store_true", help="keep the run directories (printed)")
    ap.add_argument("--analyse", type=Path, action="append", default=[], metavar="DIR",
                    help="analyse a kept run directory again (its mission.toml says how it flew), no flight")
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    q = args.quick
    args.speedup = args.speedup or (5.0 if q else 20.0)
    args.hold_s = args.hold_s if args.hold_s is not None else (150.0 if q else 3600.0)
    if args.child is not None:
        return run_child(args)
    args.settle_s = args.settle_s if args.settle_s is not None else (30.0 if q else 60.0)
    args.window_s = args.window_s or (30.0 if q else 600.0)
    args.period_s = args.period_s or (0.5 if q else 2.0)
    ns = [int(x) for x in (args.uavs or ("3" if q else "3,10")).split(",") if x]
    targets = QUICK_TARGETS if q else TARGETS
    if args.json is None and not q:
        args.json = ROOT / "bench" / "soak.json"

    def log(text: str) -> None:
        print(text, end="", file=sys.stderr, flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="rendezvous-soak-"))
    doc: dict = {"machine": f"{platform.machine()}, {os.cpu_count()} cpus, Python {platform.python_version()}",
                 "date": time.strftime("%Y-%m-%d %H:%M"), "argv": sys.argv[1:] if argv is None else argv,
                 "quick": q, "settle_s": args.settle_s, "window_s": args.window_s, "period_s": args.period_s,
                 "seed": args.seed, "targets": targets, "load_avg_start": os.getloadavg(), "runs": []}
    ok = True
    try:
        for n in args.analyse or ns:
            if args.analyse:
                res = analyse(reload_run(n), args)
            else:
                log(f"soak N={n}: {args.clock} x{args.speedup:g}, hold {args.hold_s:g} s ...")
                res = analyse(soak_run(n, args, tmp, log), args)
            res["misses"] = check(res, targets)
            ok = ok and not res["misses"]
            doc["runs"].append(res)
            print("\n".join(table(res)))
            print("targets: " + ("all met" if not res["misses"] else "MISSED: " + "; ".join(res["misses"])) + "\n",
                  flush=True)
        print("\n".join(markdown(doc["runs"])))
    finally:
        doc["load_avg_end"] = os.getloadavg()
        if args.json:
            args.json.write_text(dump(doc))
            print(f"wrote {args.json}")
        if args.keep:
            print(f"runs in {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
