"""`rendezvous run`: the simulator + one companion process per UAV over UDP on loopback, supervised.

Every port is ephemeral: the simulator binds port 0 and writes its ports to a file; the launcher binds each
companion's peer socket (port 0) and hands it over as an inherited file descriptor, so all real ports are known
before any process starts talking. Children die with the launcher (PR_SET_PDEATHSIG), Ctrl-C stops them all
(each flushes and closes its tlogs), and the run still writes its metrics from what was recorded.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from companion.link.codec import MAV, Codec
from companion.link.udp import bind_udp

from . import metrics as mx
from .impair import Impairment, PeerHub, VehicleLinkRelay, link_counts
from .spec import Mission, to_toml

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class Progress:
    """What the monitor socket has told us so far."""

    rho: dict[int, tuple[int, float]] = field(default_factory=dict)
    kr: dict[int, float] = field(default_factory=dict)
    phase: dict[int, str] = field(default_factory=dict)
    sim_ms: int = 0

    def line(self, start_s: float) -> str:
        t = self.sim_ms / 1000.0 - start_s
        cells = []
        for vid in sorted(self.rho):
            k = self.kr.get(vid)
            cells.append(f"rho{vid}={self.rho[vid][1]:6.2f}" + (f" K{vid}={k:.3f}" if k is not None else ""))
        return f"t={t:7.2f}s  " + "  ".join(cells)


class RunError(RuntimeError):
    """The run could not start (a child failed before it was up)."""


class Launcher:
    """Starts, watches and stops the processes of one run."""

    def __init__(self, mission: Mission, out_dir: Path, *, protocol: bool, quiet: bool = False,
                 wall_limit_s: float | None = None, impair: dict[str, Impairment] | None = None,
                 restart_companions: int = 0, kills: list[tuple[str, float]] | None = None) -> None:
        self.m = mission
        self.restart_companions = restart_companions  # how many times a dead companion is started again
        self.kills = sorted(kills or [], key=lambda k: k[1])  # fault injection: (process name, sim time s)
        self._argv: dict[str, tuple[list[str], tuple[int, ...]]] = {}
        self.restarts: dict[str, int] = {}
        self.impair = {k: v for k, v in (impair or {}).items() if v.active}
        self.out = out_dir
        self.protocol = protocol
        self.quiet = quiet
        self.procs: dict[str, subprocess.Popen] = {}
        self.progress = Progress()
        self.failures: list[str] = []
        self.interrupted = False
        self.hub: PeerHub | None = None
        self.relay: VehicleLinkRelay | None = None
        # generous wall bound: lockstep runs far faster than real time, realtime runs at `speedup`
        budget = (mission.start_s + mission.time_limit_s) / (mission.speedup if mission.clock == "realtime" else 1.0)
        self.wall_limit_s = wall_limit_s or (60.0 + 3.0 * budget)

    # ------------------------------------------------------------ processes
    def _spawn(self, name: str, argv: list[str], pass_fds: tuple[int, ...] = ()) -> subprocess.Popen:
        self._argv[name] = (argv, pass_fds)
        log = open(self.out / f"{name}.log", "ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen([sys.executable, "-m", "mission.cli", *argv], stdout=log, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, pass_fds=pass_fds, env=env, preexec_fn=_die_with_parent)
        log.close()
        self.procs[name] = p
        tmp = self.out / "pids.json.tmp"  # written whole, then renamed: a reader never sees half a file
        tmp.write_text(json.dumps({n: q.pid for n, q in self.procs.items()}))
        tmp.replace(self.out / "pids.json")
        return p

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every child (companions first, so their last records land), then SIGKILL stragglers."""
        order = sorted(self.procs, key=lambda n: n == "sitl")
        for name in order:
            p = self.procs[name]
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for name in order:
            p = self.procs[name]
            try:
                p.wait(timeout=max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
                self.failures.append(f"{name} did not stop on SIGTERM and was killed")

    # ------------------------------------------------------------------ run
    def run(self) -> dict:
        """Fly the mission; returns the metrics (also written to metrics.json)."""
        self.out.mkdir(parents=True, exist_ok=True)
        for old in self.out.glob("*.tlog"):
            old.unlink()
        mission_file = self.out / "mission.toml"
        mission_file.write_text(to_toml(self.m))
        ports_file = self.out / "ports.json"
        ports_file.unlink(missing_ok=True)
        t_wall0 = time.monotonic()
        monitor = bind_udp(what="launcher monitor")
        peer_socks: list[socket.socket] = []
        old_int = signal.getsignal(signal.SIGINT)
        old_term = signal.getsignal(signal.SIGTERM)

        def on_signal(*_):
            self.interrupted = True

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        try:
            sitl_argv = ["sitl", "--mission", str(mission_file), "--ports-file", str(ports_file),
                         "--log-dir", str(self.out), "--expect", str(len(self.m.vehicles))]
            if "vehicle" in self.impair:
                sitl_argv += ["--lockstep-timeout", "0.05"]  # a lost datagram costs one short bounded wait
            self._spawn("sitl", sitl_argv)
            ports = self._wait_ports(ports_file)
            if "vehicle" in self.impair:
                ids = [v.id for v in self.m.vehicles]
                self.relay = VehicleLinkRelay(self.impair["vehicle"], [("127.0.0.1", ports[i]) for i in ids])
                self.relay.start()
                ports = dict(zip(ids, self.relay.front_ports))
            for v in self.m.vehicles:
                port = self.m.peer_base_port + len(peer_socks) if self.m.peer_base_port else 0
                peer_socks.append(bind_udp("127.0.0.1", port, what=f"peer link of vehicle {v.id}"))
            peer_ports = [s.getsockname()[1] for s in peer_socks]
            mon = f"127.0.0.1:{monitor.getsockname()[1]}"
            if "peers" in self.impair:
                hub = PeerHub(self.impair["peers"],
                              {v.id: ("127.0.0.1", peer_ports[i]) for i, v in enumerate(self.m.vehicles)},
                              lockstep=self.m.clock == "lockstep")
                hub.start()
                self.hub = hub
            for i, v in enumerate(self.m.vehicles):
                if self.hub:
                    peers = f"127.0.0.1:{self.hub.port}"
                else:
                    peers = ",".join(f"127.0.0.1:{p}" for j, p in enumerate(peer_ports) if j != i)
                argv = ["companion", "--mission", str(mission_file), "--id", str(v.id),
                        "--vehicle", f"udpout://127.0.0.1:{ports[v.id]}", "--peer-fd", str(peer_socks[i].fileno()),
                        "--peers", peers, "--monitor", mon, "--log-dir", str(self.out)]
                if not self.protocol:
                    argv.append("--no-protocol")
                if self.hub:
                    argv.append("--no-peer-wait")  # delayed or lost distances never arrive on the same tick
                self._spawn(f"companion_v{v.id}", argv, pass_fds=(peer_socks[i].fileno(),))
            if not self.restart_companions:
                for s in peer_socks:
                    s.close()  # the companions own them now (kept open only to restart a companion)
                peer_socks = []
            self._watch(monitor, t_wall0)
        finally:
            self.stop_all()
            if self.hub:
                self.hub.stop()
            if self.relay:
                self.relay.stop()
            monitor.close()
            for s in peer_socks:
                s.close()
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
        wall = time.monotonic() - t_wall0
        if self.interrupted:
            self.failures.append("interrupted (Ctrl-C / SIGTERM): results cover what was recorded")
        return self.finish(wall)

    def _wait_ports(self, ports_file: Path) -> dict[int, int]:
        deadline = time.monotonic() + 20.0
        sitl = self.procs["sitl"]
        while time.monotonic() < deadline and not self.interrupted:
            if ports_file.exists():
                info = json.loads(ports_file.read_text())
                return {v["system_id"]: v["port"] for v in info["vehicles"]}
            if sitl.poll() is not None:
                tail = (self.out / "sitl.log").read_text(errors="replace").strip().splitlines()[-3:]
                raise RunError("simulator exited before it was up: " + " | ".join(tail))
            time.sleep(0.02)
        raise RunError("simulator did not report its ports within 20 s" if not self.interrupted else "interrupted")

    def _watch(self, monitor: socket.socket, t_wall0: float) -> None:
        codec = Codec(255, 0)
        sel = selectors.DefaultSelector()
        sel.register(monitor, selectors.EVENT_READ)
        m = self.m
        smallest = min(m.radii_m)
        start_ms = round(m.start_s * 1000)
        end_ms = round((m.start_s + m.time_limit_s) * 1000)
        arrived_at: dict[int, int] = {}
        tail_ms = 500
        next_print = 0.0
        dead: set[str] = set()
        tty = sys.stderr.isatty()
        while not self.interrupted:
            now = time.monotonic()
            if now - t_wall0 > self.wall_limit_s:
                self.failures.append(f"wall-clock limit of {self.wall_limit_s:.0f} s reached")
                break
            pr = self.progress
            while self.kills and pr.sim_ms >= self.kills[0][1] * 1000:
                name, at = self.kills.pop(0)
                if name in self.procs and self.procs[name].poll() is None:
                    self.procs[name].kill()
                    self.failures.append(f"fault injected: {name} killed (SIGKILL) at t={at - m.start_s:.1f} s")
            for name, p in list(self.procs.items()):
                if name not in dead and p.poll() is not None:
                    self.failures.append(f"{name} exited early with code {p.returncode}")
                    if name != "sitl" and self.restarts.get(name, 0) < self.restart_companions:
                        self.restarts[name] = self.restarts.get(name, 0) + 1
                        argv, fds = self._argv[name]
                        self._spawn(name, argv, fds)
                        self.failures.append(f"{name} restarted ({self.restarts[name]})")
                    else:
                        dead.add(name)
            if "sitl" in dead:
                self.failures.append("the simulator died: run aborted")
                break
            if len(dead) == len(self.procs) - 1 and "sitl" not in dead:
                break  # every companion is gone
            for _ in sel.select(0.1):
                for _ in range(1000):
                    try:
                        data = monitor.recv(65535)
                    except BlockingIOError:
                        break
                    for msg in codec.parse(data):
                        self._on_monitor(msg)
            pr = self.progress
            for vid, (stamp, rho) in pr.rho.items():
                if stamp >= start_ms and rho < smallest and vid not in arrived_at and vid in pr.kr:
                    arrived_at[vid] = stamp
            live = {v.id for v in m.vehicles if f"companion_v{v.id}" not in dead}
            if (live and live <= set(arrived_at)
                    and pr.sim_ms >= max(arrived_at[i] for i in live) + tail_ms):
                break  # every UAV whose companion is alive has arrived
            if pr.sim_ms >= end_ms:
                self.failures.append(f"time limit of {m.time_limit_s:g} s (simulated) reached")
                break
            if not self.quiet and now >= next_print:
                next_print = now + 0.5
                line = pr.line(m.start_s)
                print(("\r" + line + "   ") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)
        if not self.quiet and tty:
            print(file=sys.stderr)

    def _on_monitor(self, msg) -> None:
        pr = self.progress
        sid = msg.get_srcSystem()
        mid = msg.get_msgId()
        if mid == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            name = mx._name(msg)
            if name == "rho":
                held = pr.rho.get(sid)
                if held is None or msg.time_boot_ms >= held[0]:
                    pr.rho[sid] = (msg.time_boot_ms, float(msg.value))
                pr.sim_ms = max(pr.sim_ms, msg.time_boot_ms)
            elif name == "kr":
                pr.kr[sid] = float(msg.value)
        elif mid == MAV.MAVLINK_MSG_ID_STATUSTEXT and msg.severity != MAV.MAV_SEVERITY_DEBUG:
            pr.phase[sid] = msg.text.split(" ")[-1] if isinstance(msg.text, str) else str(msg.text)

    def finish(self, wall_time_s: float | None) -> dict:
        """Metrics and plots from the logs in the output directory."""
        counts = {}
        if self.hub:
            counts["peers"] = link_counts(list(self.hub.links.values()))
        if self.relay:
            counts["vehicle"] = link_counts(self.relay.up + self.relay.down)
        return report_from_logs(self.out, self.m, protocol=self.protocol, wall_time_s=wall_time_s,
                                failures=self.failures, extra={"impairment": counts} if counts else None)


def report_from_logs(out: Path, m: Mission, *, protocol: bool, wall_time_s: float | None,
                     failures: list[str] | None = None, plots: bool = True, extra: dict | None = None) -> dict:
    """Recompute metrics.json (and the plots) of a run directory from its tlogs (`extra`: keys only the live run
    knows, e.g. the impairment relays' counters)."""
    from .plots import plot_run

    traces: dict[int, mx.Trace] = {}
    skipped = 0
    for v in m.vehicles:
        tr = mx.Trace()
        sim_log = out / f"sitl_v{v.id}.tlog"
        comp_log = out / f"companion_v{v.id}_vehicle.tlog"
        src = sim_log if sim_log.exists() else comp_log
        if src.exists():
            skipped += mx.read_positions(src, v.id, m.goal_xy_m, tr)
        monitor_log = out / f"companion_v{v.id}_monitor.tlog"
        if monitor_log.exists():
            skipped += mx.read_gains(monitor_log, v.id, tr)
        traces[v.id] = tr
    result = mx.compute(traces, start_s=m.start_s, radii_m=m.radii_m, protocol=protocol, law=m.law, clock=m.clock,
                        mission=m.name, altitudes_m={v.id: v.altitude_m for v in m.vehicles},
                        wall_time_s=wall_time_s, failures=failures, skipped_bytes=skipped)
    result.update(extra or {})
    (out / "metrics.json").write_text(json.dumps(result, indent=2, allow_nan=False))
    if plots:
        title = f"{m.name}: {f'law {m.law}' if protocol else 'no protocol'} ({m.clock})"
        result_paths = plot_run(traces, m.start_s, m.goal_xy_m, out, title)
        result["plots"] = [str(p) for p in result_paths]
    return result


def spread_line(with_p: dict, without_p: dict) -> str:
    """One line comparing the protocol run against the no-protocol baseline at the smallest radius."""
    key = mx.radius_key(min(with_p["radii_m"]))
    a, b = with_p["spread_s"][key], without_p["spread_s"][key]
    fmt = lambda s: "-" if s is None else f"{s * 1000:.1f} ms"  # noqa: E731
    ratio = f" ({b / a:.0f}x smaller)" if a and b and math.isfinite(b / a) else ""
    return f"spread at {key} m: protocol {fmt(a)} vs no protocol {fmt(b)}{ratio}"
