"""`rendezvous run`: the simulator + one companion process per UAV over UDP on loopback, supervised (or K
companions per process, `--companions-per-process K`: `rendezvous companion-host`, companion/host.py).

Every port is ephemeral: the launcher binds every socket of the run (port 0: the simulator's, one per vehicle and
the peer radio's; each companion's peer socket) and hands each over as an inherited file descriptor, so all real
ports are known before any process starts, and the simulator and the companions start at once. Children die with the
launcher (PR_SET_PDEATHSIG), Ctrl-C stops them all (each flushes and closes its tlogs), and the run still writes its
metrics from what was recorded.
"""

from __future__ import annotations

import json
import os
import selectors
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from companion.arrival import ArrivalWatch
from companion.clock import SIM_EPOCH_UTC_MS, unwrap_ms
from companion.link.codec import MAV, Codec
from companion.link.keys import align_stamps
from companion.link.udp import bind_udp
from mission.analysis import metrics as mx
from mission.analysis.plotworker import PlotWorker
from mission.analysis.report import metrics_from_logs, plot_title, read_logs, sources_in
from mission.net.impair import Impairment, PeerHub, VehicleLinkRelay, link_counts
from mission.spec.build import signing_key, stamp_file
from mission.spec.schema import Mission, to_toml
from mission.stack.logtail import PositionTail, truth_tails
from mission.stack.rundir import SITL_PROCESS, RunDir, companion_process
from mission.stack.signals import StopOnSignal
from mission.stack.spawn import ForkedChild, preload, spawn

LOOPBACK = "127.0.0.1"
PORTS_WAIT_S = 20.0  # the simulator must report its ports within this (wall clock)
PROGRESS_PERIOD_S = 0.5  # live progress line, wall clock
# Under vehicle-link impairment a lost datagram costs one short bounded lockstep wait, and the companions' peer
# wait stays below it (the mission's [clock] rule): the pair written into the run's mission.toml.
IMPAIRED_LOCKSTEP_TIMEOUT_S = 0.05
IMPAIRED_PEER_WAIT_S = 0.025
MONITOR_PERIOD_S = 0.1  # progress from each companion at most this often (vehicle time): the launcher stays idle
PEER_LINKS = ("auto", "radio", "unicast")  # how the companions reach each other (`run --peer-link`)


def mission_as_flown(m: Mission, impair: dict[str, Impairment]) -> Mission:
    """The mission every process of the run reads: under vehicle-link impairment, short lockstep bounds (never
    longer than the mission's own, still peer wait < lockstep timeout)."""
    if "vehicle" not in impair:
        return m
    return replace(m, lockstep_timeout_s=min(m.lockstep_timeout_s, IMPAIRED_LOCKSTEP_TIMEOUT_S),
                   peer_wait_s=min(m.peer_wait_s, IMPAIRED_PEER_WAIT_S))


@dataclass
class Progress:
    """What the monitor socket has told us so far, in mission time (the companions stamp in UTC)."""

    rho: dict[int, tuple[int, float]] = field(default_factory=dict)  # id -> (stamp ms, distance m)
    kr: dict[int, float] = field(default_factory=dict)
    sim_ms: int = 0
    peer_events: dict[int, mx.Trace] = field(default_factory=dict)  # observer -> its peer lost/back events
    epoch_utc_ms: int = SIM_EPOCH_UTC_MS  # mission time 0

    def mission_ms(self, stamp_ms: int) -> int:
        """A 32-bit UTC stamp of a companion's frame as mission time [ms]."""
        return unwrap_ms(stamp_ms, self.epoch_utc_ms + self.sim_ms) - self.epoch_utc_ms

    def line(self, start_s: float) -> str:
        """One progress line: mission time, each distance and gain."""
        t_s = self.sim_ms / 1000.0 - start_s
        cells = []
        for vid in sorted(self.rho):
            k = self.kr.get(vid)
            cells.append(f"rho{vid}={self.rho[vid][1]:6.2f}" + (f" K{vid}={k:.3f}" if k is not None else ""))
        latest: dict[int, dict] = {}  # each peer's latest silence, as its first observer saw it
        for e in mx.peers_lost(self.peer_events, start_s):
            if e["peer"] not in latest or e["lost_s"] > latest[e["peer"]]["lost_s"]:
                latest[e["peer"]] = e
        cells += [mx.peer_silence_text(e) for _, e in sorted(latest.items())]
        return f"t={t_s:7.2f}s  " + "  ".join(cells)

    def on_monitor(self, msg: Any) -> None:
        """Take one monitor message: a companion's distance ("rho", newest stamp wins) or gain ("kr")."""
        if msg.get_msgId() != MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return
        sid = msg.get_srcSystem()
        name = mx._name(msg)
        if name == "rho":
            t_ms = self.mission_ms(msg.time_boot_ms)
            held = self.rho.get(sid)
            if held is None or t_ms >= held[0]:
                self.rho[sid] = (t_ms, float(msg.value))
            self.sim_ms = max(self.sim_ms, t_ms)
        elif name == "kr":
            self.kr[sid] = float(msg.value)
        else:
            tr = self.peer_events.setdefault(sid, mx.Trace())
            if mx.note_peer_event(tr, name, self.mission_ms(msg.time_boot_ms), msg.value) \
                    and tr.peer_events[-1][1] == "lost":  # the line shows each peer's latest silence: only it is kept
                peer = tr.peer_events[-1][2]  # (a long flight whose peers come and go would keep every event)
                tr.peer_events[:-1] = [e for e in tr.peer_events[:-1] if e[2] != peer]


def impairment_arg(spec: Impairment) -> str:
    """An impairment as the simulator's `--radio-impair` reads it back (mission.impair.parse_impairment)."""
    return (f"loss={spec.loss!r},delay={spec.delay_s:.9f}s,jitter={spec.jitter_s:.9f}s,dup={spec.duplicate!r},"
            f"reorder={spec.reorder!r},seed={spec.seed}")


class RunError(RuntimeError):
    """The run could not start (a child failed before it was up)."""


class Launcher:
    """Starts, watches and stops the processes of one run."""

    def __init__(self, mission: Mission, out_dir: Path, *, protocol: bool, quiet: bool = False,
                 wall_limit_s: float | None = None, impair: dict[str, Impairment] | None = None,
                 restart_companions: int = 0, kills: list[tuple[str, float]] | None = None,
                 peer_link: str = "auto", companions_per_process: int = 1) -> None:
        self.impair = {k: v for k, v in (impair or {}).items() if v.active}
        self.m = mission_as_flown(mission, self.impair)
        if peer_link not in PEER_LINKS:
            raise ValueError(f"peer link must be one of {', '.join(PEER_LINKS)}, got {peer_link!r}")
        if peer_link == "auto":  # for N = 2, N(N-1) = N: the radio would only add a hop through the simulator
            peer_link = "unicast" if len(mission.vehicles) <= 2 else "radio"
        self.peer_link = peer_link  # radio: through the simulator's radio (O(N) datagrams per tick); unicast
        self.radio_port: int | None = None
        if companions_per_process < 1:
            raise ValueError(f"companions per process must be >= 1, got {companions_per_process}")
        self.per_process = companions_per_process  # 1: one `companion` process per UAV; K: `companion-host`s
        # vehicle id -> the name of the process that runs its companion (companion_v<id>, or companion_host<j>)
        self.process_of: dict[int, str] = {v.id: companion_process(v.id) for v in mission.vehicles}
        self.hosted: dict[str, list[int]] = {}  # companion_host<j> -> the vehicle ids it runs
        self._first_stamp = 0  # signed runs: the first signing stamp of this run (_align_signing_clocks)
        self._monitor_from: set[tuple[str, int]] = set()  # the companions' peer sockets, which send the monitor
        self.monitor_dropped: Counter[str] = Counter()  # monitor datagrams from any other address
        self.monitor_codec: Codec | None = None
        self.restart_companions = restart_companions  # how many times a dead companion is started again
        self.kills = sorted(kills or [], key=lambda k: k[1])  # fault injection: (process name, mission time s)
        if companions_per_process > 1 and any(name != SITL_PROCESS for name, _ in self.kills):
            raise ValueError("a hosted companion cannot be killed alone (its host runs others): use 1 per process")
        self._argv: dict[str, tuple[list[str], tuple[int, ...]]] = {}
        self.restarts: dict[str, int] = {}
        self.run_dir = RunDir(out_dir)
        self.protocol = protocol
        self.quiet = quiet
        self.procs: dict[str, subprocess.Popen | ForkedChild] = {}
        self.progress = Progress(epoch_utc_ms=self.m.epoch_utc_ms)
        self.failures: list[str] = []
        self.interrupted = False
        self.hub: PeerHub | None = None
        self.relay: VehicleLinkRelay | None = None
        self._peer_socks: list[socket.socket] = []  # kept open only to restart a companion
        self.truth: dict[int, PositionTail] = {}  # the stop rule's source when distances are estimates
        self._sim_socks: list[socket.socket] = []  # the simulator's, until it has inherited them
        self._radio_sock: socket.socket | None = None
        self.plots = PlotWorker()  # renders after the metrics; started as run() says
        self._utc_epoch_us: int | None = None  # the simulator's UTC of simulation time 0 (its ports file)
        # generous wall bound: lockstep runs far faster than real time, realtime runs at `speedup`
        budget_s = (mission.start_s + mission.time_limit_s) / (mission.speedup if mission.clock == "realtime" else 1.0)
        # (x N/2 from 7 UAVs: the wall time of a tick grows at least as N on this machine; N = 100 flew 0.04x)
        self.wall_limit_s = wall_limit_s or (60.0 + max(3.0, 0.5 * len(mission.vehicles)) * budget_s)

    def _interrupt(self) -> None:
        """Ctrl-C / SIGTERM during the run: stop supervising; the children are stopped and metrics written."""
        self.interrupted = True

    # ------------------------------------------------------------ processes
    def _spawn(self, name: str, argv: list[str], pass_fds: tuple[int, ...] = ()) -> subprocess.Popen | ForkedChild:
        """Start `rendezvous ARGV` as child `name` (output to its log) and record its pid in pids.json."""
        self._argv[name] = (argv, pass_fds)
        p = spawn(argv, self.run_dir.process_log(name), pass_fds, sched_batch=self.m.clock == "lockstep")
        self.procs[name] = p
        pids = self.run_dir.pids_json
        tmp = pids.with_name(pids.name + ".tmp")  # written whole, then renamed: a reader never sees half a file
        listed = {n: q.pid for n, q in self.procs.items()}
        for host, ids in self.hosted.items():  # each hosted companion by its own name too (its host's pid)
            if host in listed:
                listed.update({companion_process(i): listed[host] for i in ids})
        tmp.write_text(json.dumps(listed))
        tmp.replace(pids)
        return p

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every child (companions first, so their last records land), then SIGKILL stragglers."""
        order = sorted(self.procs, key=lambda n: n == SITL_PROCESS)
        for name in order:
            p = self.procs[name]
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline_s = time.monotonic() + grace_s
        for name in order:
            p = self.procs[name]
            try:
                p.wait(timeout=max(0.05, deadline_s - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
                self.failures.append(f"{name} did not stop on SIGTERM and was killed")

    # ------------------------------------------------------------------ run
    def run(self) -> dict:
        """Fly the mission; returns the metrics (also written to metrics.json)."""
        self._prepare_dir()
        wall0_s = time.monotonic()
        monitor = bind_udp(what="launcher monitor")
        with StopOnSignal(on_stop=self._interrupt):
            try:
                self._start(monitor)
                early = len(self.m.vehicles) <= (os.cpu_count() or 1)
                if early:  # loads matplotlib at a low priority while the flight runs (mission/analysis/plotworker.py)
                    self.plots.start()
                self._watch(monitor, wall0_s)
                if not early:  # loads it while the processes stop and the logs are read
                    self.plots.start()
            finally:
                self._shutdown(monitor)
        wall_s = time.monotonic() - wall0_s
        rejected = self.monitor_dropped + (self.monitor_codec.dropped if self.monitor_codec else Counter())
        if rejected:  # forged or stray frames at the monitor port: said, whatever --quiet says
            print(f"launcher: monitor frames dropped {dict(sorted(rejected.items()))}", file=sys.stderr, flush=True)
        if self.interrupted:
            self.failures.append("interrupted (Ctrl-C / SIGTERM): results cover what was recorded")
        return self.finish(wall_s)

    def _prepare_dir(self) -> None:
        """An empty run directory but for the mission as flown (old tlogs and ports removed)."""
        d = self.run_dir
        d.path.mkdir(parents=True, exist_ok=True)
        for old in d.tlogs():
            old.unlink()
        d.mission_toml.write_text(to_toml(self.m))
        d.ports_json.unlink(missing_ok=True)

    def _start(self, monitor: socket.socket) -> None:
        """Start the simulator, the relays and one companion per UAV."""
        preload()  # once here rather than in every child (mission/stack/spawn.py)
        self._align_signing_clocks()
        peer_ports = self._bind_peer_sockets()
        self._monitor_from = {(LOOPBACK, p) for p in peer_ports}
        ports = self._bind_simulator_sockets()  # every port known before anything starts: start all at once
        self._start_simulator(peer_ports)
        self._close_sim_sockets()  # the simulator owns them now (a companion started after it never holds them)
        if self.m.clock == "realtime":  # except in real time: the companions' start needs the simulator's epoch
            self._wait_ports()
            self._fix_realtime_start()
        if "vehicle" in self.impair:
            ids = self.m.ids
            self.relay = VehicleLinkRelay(self.impair["vehicle"], [(LOOPBACK, ports[i]) for i in ids])
            self.relay.start()
            ports = dict(zip(ids, self.relay.front_ports))
        if "peers" in self.impair and self.peer_link == "unicast":
            self.hub = PeerHub(self.impair["peers"],
                               {v.id: (LOOPBACK, peer_ports[i]) for i, v in enumerate(self.m.vehicles)},
                               lockstep=self.m.clock == "lockstep")
            self.hub.start()
        self._start_companions(ports, peer_ports, f"{LOOPBACK}:{monitor.getsockname()[1]}")
        if not self.restart_companions:
            self._close_peer_sockets()  # the companions own them now
        self._wait_ports()  # the simulator is up (or the run fails here with its reason)

    def _align_signing_clocks(self) -> None:
        """Signed: every signer of this run starts at one stamp, which every process is told (--first-stamp):
        a fleet stream that begins before it was recorded in an earlier run and is dropped as a replay."""
        if not self.m.key_file:
            return
        roles = [f"{r}-v{v.id}" for v in self.m.vehicles for r in ("sitl", "companion")]
        paths = [Path(stamp_file(self.m, r)) for r in roles]  # type: ignore[arg-type]
        self._first_stamp = align_stamps(paths, time.time())

    def _signing_args(self) -> list[str]:
        return ["--first-stamp", str(self._first_stamp)] if self._first_stamp else []

    def _bind_simulator_sockets(self) -> dict[int, int]:
        """The simulator's sockets, bound here and inherited by it: one per vehicle (the mission's vehicle_base +
        i, or ephemeral) and the peer radio's; returns {vehicle id: its port}."""
        base = self.m.vehicle_base_port
        self._sim_socks = [bind_udp(LOOPBACK, base + i if base else 0, what=f"vehicle {v.id}")
                           for i, v in enumerate(self.m.vehicles)]
        if self.peer_link == "radio":
            self._radio_sock = bind_udp(LOOPBACK, 0, what="peer radio")
            self.radio_port = self._radio_sock.getsockname()[1]
        return {v.id: s.getsockname()[1] for v, s in zip(self.m.vehicles, self._sim_socks)}

    def _close_sim_sockets(self) -> None:
        for s in self._sim_socks + ([self._radio_sock] if self._radio_sock else []):
            s.close()
        self._sim_socks, self._radio_sock = [], None

    def _start_simulator(self, peer_ports: list[int]) -> None:
        """The simulator of the mission as flown (its lockstep bounds too) on the sockets bound for it, with the
        peer radio unless the peers are unicast."""
        d = self.run_dir
        fds = [s.fileno() for s in self._sim_socks]
        argv = ["sitl", "--mission", str(d.mission_toml), "--ports-file", str(d.ports_json),
                "--log-dir", str(d.path), "--expect", str(len(self.m.vehicles)),
                "--vehicle-fds", ",".join(map(str, fds)), *self._signing_args()]
        if self._radio_sock is not None:
            fds.append(self._radio_sock.fileno())
            argv += ["--radio-fd", str(fds[-1])]
            argv += ["--radio-members", ",".join(f"{v.id}={LOOPBACK}:{p}" for v, p in zip(self.m.vehicles, peer_ports))]
            if "peers" in self.impair:
                argv += ["--radio-impair", impairment_arg(self.impair["peers"])]
        self._spawn(SITL_PROCESS, argv, pass_fds=tuple(fds))

    def _fix_realtime_start(self) -> None:
        """Real time without a start_utc: the start is the simulator's wall-clock epoch (reported with its ports)
        + start_s, written into the mission as flown before any companion reads it."""
        if self.m.clock != "realtime" or self.m.start_utc_ms is not None or self._utc_epoch_us is None:
            return
        self.m = replace(self.m, start_utc_ms=self._utc_epoch_us // 1000 + round(self.m.start_s * 1000))
        self.run_dir.mission_toml.write_text(to_toml(self.m))
        self.progress.epoch_utc_ms = self.m.epoch_utc_ms

    def _bind_peer_sockets(self) -> list[int]:
        """One peer socket per companion (the mission's peer_base + i, or ephemeral); returns their ports."""
        for v in self.m.vehicles:
            port = self.m.peer_base_port + len(self._peer_socks) if self.m.peer_base_port else 0
            self._peer_socks.append(bind_udp(LOOPBACK, port, what=f"peer link of vehicle {v.id}"))
        return [s.getsockname()[1] for s in self._peer_socks]

    def _start_companions(self, ports: dict[int, int], peer_ports: list[int], monitor: str) -> None:
        """One companion per UAV on its vehicle port, its inherited peer socket, the peers (or the hub); with K
        per process, each `companion-host` takes K of these command lines (the same options, one each)."""
        d = self.run_dir
        lines: list[tuple[int, list[str], int]] = []  # (vehicle id, `companion` argv, its inherited fd)
        for i, v in enumerate(self.m.vehicles):
            if self.radio_port is not None:
                peers = f"{LOOPBACK}:{self.radio_port}"
            elif self.hub:
                peers = f"{LOOPBACK}:{self.hub.port}"
            else:
                peers = ",".join(f"{LOOPBACK}:{p}" for j, p in enumerate(peer_ports) if j != i)
            fd = self._peer_socks[i].fileno()
            argv = ["companion", "--mission", str(d.mission_toml), "--id", str(v.id),
                    "--vehicle", f"udpout://{LOOPBACK}:{ports[v.id]}", "--peer-fd", str(fd),
                    "--peers", peers, "--monitor", monitor, "--monitor-period", str(MONITOR_PERIOD_S),
                    "--log-dir", str(d.path), *self._signing_args()]
            if not self.protocol:
                argv.append("--no-protocol")
            if "peers" in self.impair:
                argv.append("--no-peer-wait")  # delayed or lost distances never arrive on the same tick
            lines.append((v.id, argv, fd))
        if self.per_process == 1:
            for vid, argv, fd in lines:
                self._spawn(companion_process(vid), argv, pass_fds=(fd,))
            return
        k = self.per_process
        for j in range(0, len(lines), k):
            group = lines[j:j + k]
            name = f"companion_host{j // k + 1}"
            self.hosted[name] = [vid for vid, _, _ in group]
            for vid, _, _ in group:
                self.process_of[vid] = name
            argv = ["companion-host"]
            for _, line, _ in group:
                argv += ["--companion", shlex.join(line[1:])]  # the options of `companion`
            self._spawn(name, argv, pass_fds=tuple(fd for _, _, fd in group))

    def _close_peer_sockets(self) -> None:
        """Close the launcher's copies of the peer sockets."""
        for s in self._peer_socks:
            s.close()
        self._peer_socks = []

    def _shutdown(self, monitor: socket.socket) -> None:
        """Stop every child and relay; close the launcher's sockets."""
        self.stop_all()
        if self.hub:
            self.hub.stop()
        if self.relay:
            self.relay.stop()
        monitor.close()
        self._close_peer_sockets()
        self._close_sim_sockets()

    def _wait_ports(self) -> dict[int, int]:
        """{vehicle id: port} from the simulator's ports file, once it is up. Raises RunError."""
        deadline_s = time.monotonic() + PORTS_WAIT_S
        sitl = self.procs[SITL_PROCESS]
        ports_file = self.run_dir.ports_json
        while time.monotonic() < deadline_s and not self.interrupted:
            if ports_file.exists():
                info = json.loads(ports_file.read_text())
                self._utc_epoch_us = info.get("utc_epoch_us")
                return {v["system_id"]: v["port"] for v in info["vehicles"]}
            if sitl.poll() is not None:
                log = self.run_dir.process_log(SITL_PROCESS)
                tail = log.read_text(errors="replace").strip().splitlines()[-3:]
                raise RunError("simulator exited before it was up: " + " | ".join(tail))
            time.sleep(0.02)
        if self.interrupted:
            return {}  # Ctrl-C while it started: the run ends as any interrupted run (exit 130, metrics written)
        raise RunError(f"simulator did not report its ports within {PORTS_WAIT_S:.0f} s")

    # ---------------------------------------------------------------- watch
    def _watch(self, monitor: socket.socket, wall0_s: float) -> None:
        """Supervise until every UAV with a live companion has arrived, a limit is reached or a child dies."""
        key = signing_key(self.m)  # signed: the monitor stream is verified like every other link
        codec = Codec(255, 0, key, clock=time.time, first_stamp=self._first_stamp, fleet_ids=frozenset(self.m.ids))
        self.monitor_codec = codec
        sel = selectors.DefaultSelector()
        sel.register(monitor, selectors.EVENT_READ)
        m = self.m
        watch = ArrivalWatch(round(m.start_s * 1000), min(m.radii_m))
        self.truth = truth_tails(self.m, self.run_dir)
        end_ms = round((m.start_s + m.time_limit_s) * 1000)
        next_print_wall_s = 0.0
        dead: set[str] = set()
        tty = sys.stderr.isatty()
        while not self.interrupted:
            now_wall_s = time.monotonic()
            if now_wall_s - wall0_s > self.wall_limit_s:
                self.failures.append(f"wall-clock limit of {self.wall_limit_s:.0f} s reached")
                break
            self._inject_faults()
            self._supervise(dead)
            if SITL_PROCESS in dead:
                self.failures.append("the simulator died: run aborted")
                break
            if len(dead) == len(self.procs) - 1:
                break  # every companion is gone
            self._drain_monitor(sel, monitor, codec)
            if self._flight_over(watch, dead, end_ms):
                break
            if not self.quiet and now_wall_s >= next_print_wall_s:
                next_print_wall_s = now_wall_s + PROGRESS_PERIOD_S
                line = self.progress.line(m.start_s)
                print(("\r" + line + "   ") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)
        if not self.quiet and tty:
            print(file=sys.stderr)

    def _inject_faults(self) -> None:
        """SIGKILL each `--kill` target whose mission time has come."""
        pr = self.progress
        while self.kills and pr.sim_ms >= self.kills[0][1] * 1000:
            name, at_s = self.kills.pop(0)
            if name in self.procs and self.procs[name].poll() is None:
                self.procs[name].kill()
                self.failures.append(f"fault injected: {name} killed (SIGKILL) at t={at_s - self.m.start_s:.1f} s")

    def _supervise(self, dead: set[str]) -> None:
        """Note children that exited; restart a dead companion while `--restart-companions` allows."""
        for name, p in list(self.procs.items()):
            if name in dead or p.poll() is None:
                continue
            self.failures.append(f"{self._named(name)} exited early with code {p.returncode}")
            if name != SITL_PROCESS and self.restarts.get(name, 0) < self.restart_companions:
                self.restarts[name] = self.restarts.get(name, 0) + 1
                argv, fds = self._argv[name]
                self._spawn(name, argv, fds)
                self.failures.append(f"{self._named(name)} restarted ({self.restarts[name]})")
            else:
                dead.add(name)

    def _named(self, process: str) -> str:
        """A process as the failures name it: a host with the companions it runs."""
        ids = self.hosted.get(process)
        return f"{process} ({', '.join(companion_process(i) for i in ids)})" if ids else process

    def _drain_monitor(self, sel: selectors.BaseSelector, monitor: socket.socket, codec: Codec) -> None:
        """Wait up to 0.1 s for monitor datagrams and take every one that is queued."""
        for _ in sel.select(0.1):
            for _ in range(1000):
                try:
                    data, addr = monitor.recvfrom(65535)
                except BlockingIOError:
                    break
                if addr not in self._monitor_from:  # only the companions' peer sockets send their monitor frames
                    self.monitor_dropped["unknown_address"] += 1
                    continue
                for msg in codec.parse(data):
                    self.progress.on_monitor(msg)

    def _flight_over(self, watch: ArrivalWatch, dead: set[str], end_ms: int) -> bool:
        """Every UAV whose companion is alive has arrived (companion.arrival's rule, on the simulator's truth),
        or the time limit is up."""
        pr = self.progress
        live = {v.id for v in self.m.vehicles if self.process_of[v.id] not in dead}
        if self.truth:
            for vid, tail in self.truth.items():
                for stamp_ms, rho_m in tail.new_samples():
                    if vid in pr.kr:  # its flight runs
                        watch.sample(vid, stamp_ms, rho_m)
            # the tail is counted in the truth's own time (its log is flushed behind the monitor)
            now_ms = min((self.truth[v].last_ms for v in live), default=pr.sim_ms)
        else:
            for vid, (stamp_ms, rho_m) in pr.rho.items():
                if vid in pr.kr:  # its flight runs
                    watch.sample(vid, stamp_ms, rho_m)
            now_ms = pr.sim_ms
        if watch.done(live, now_ms):
            return True
        if pr.sim_ms >= end_ms:
            self.failures.append(f"time limit of {self.m.time_limit_s:g} s (simulated) reached")
            return True
        return False

    def _radio_stats(self) -> dict | None:
        """What the simulator's radio wrote when it stopped (simlink/server.py), or None."""
        try:
            return json.loads(self.run_dir.radio_json.read_text())
        except (OSError, ValueError):
            return None

    def finish(self, wall_time_s: float | None) -> dict:
        """Metrics and plots from the logs in the run directory (report's own functions)."""
        counts = {}
        if self.hub:
            counts["peers"] = link_counts(list(self.hub.links.values()))
        if self.relay:
            counts["vehicle"] = link_counts(self.relay.up + self.relay.down)
        d = self.run_dir
        radio = self._radio_stats()
        if radio and radio.get("impairment"):
            counts["peers"] = radio["impairment"]
        logs = read_logs(self.m, sources_in(d.tlogs(), d))
        result = metrics_from_logs(d, self.m, logs, protocol=self.protocol, wall_time_s=wall_time_s,
                                   failures=self.failures, extra={"impairment": counts} if counts else None,
                                   plots=False)
        m = self.m
        result["plots"] = [str(p) for p in self.plots.submit(logs.traces, m.start_s, m.goal_xy_m, d.path,
                                                             plot_title(m, self.protocol))]
        return result

    def wait_plots(self, result: dict | None = None) -> str | None:
        """Wait for the plots `finish` handed over (call after printing the results); None, or what failed.
        `result`'s "plots" then lists the files that were written."""
        problem = self.plots.wait()
        if result is not None:
            result["plots"] = [p for p in result.get("plots", []) if Path(p).exists()]
        return problem
