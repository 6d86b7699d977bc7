"""Subcommands beyond `sitl`: `companion` (one UAV's flight software) and `run` (the whole mission)."""

from __future__ import annotations

import argparse
import json
import math
import secrets
import sys
import time
from dataclasses import replace
from pathlib import Path

from mission.net.impair import Impairment, parse_impairment
from mission.spec.schema import SENSOR_PRESETS, TURBULENCE_LEVELS, Mission, MissionError, load, random_mission


def add_parsers(sub: argparse._SubParsersAction, companion_only: bool = False) -> None:
    """Register `companion`, `run`, `report`, `replay`, `verify`, `sweep` and `keygen` (`companion_only`: the
    first alone, for a companion process: the other commands' modules stay unloaded, start-up CPU per UAV)."""
    c = sub.add_parser("companion", help="fly one vehicle (any MAVLink autopilot) in the rendezvous")
    add_companion_args(c)
    c.set_defaults(func=cmd_companion)
    h = sub.add_parser("companion-host", help="several companions in one process, each as `companion` would fly it",
                       description="Each --companion takes the options of `rendezvous companion` for one UAV; all "
                                   "are served by one event loop (companion/host.py).")
    h.add_argument("--companion", action="append", required=True, metavar="ARGS",
                   help="one hosted companion's `rendezvous companion` options, e.g. '--id 2 --vehicle udpout://"
                        "127.0.0.1:14581' (repeat per companion)")
    h.set_defaults(func=cmd_companion_host)
    if companion_only:
        return

    r = sub.add_parser("run", help="simulator + one companion per UAV; prints results, writes logs and plots")
    r.add_argument("mission", nargs="?", type=Path, help="mission TOML (default: the paper scenario)")
    r.add_argument("--no-protocol", action="store_true", help="fly the baseline with K_r = 1")
    r.add_argument("--law", choices=["paper", "logn"], help="rendezvous law (default: the mission's)")
    r.add_argument("--compare", action="store_true", help="also fly the no-protocol baseline and compare")
    r.add_argument("--uavs", type=int, help="random mission with N UAVs (with --seed)")
    r.add_argument("--seed", type=int, help="places the --uavs random UAVs (default 1) and seeds the weather, as a "
                   "sweep job's seed does (default: the mission's [environment] seed)")
    r.add_argument("--clock", choices=["lockstep", "realtime"])
    r.add_argument("--speedup", type=float)
    r.add_argument("--time-limit", type=float, help="simulated seconds after the start")
    r.add_argument("--wind", metavar="SPEED@DIR",
                   help="steady wind [environment]: m/s blowing FROM DIR deg clockwise from north, e.g. 6@270")
    r.add_argument("--turbulence", metavar="LEVEL", help=f"Dryden turbulence: {', '.join(TURBULENCE_LEVELS)}")
    r.add_argument("--sensors", metavar="PRESET", help=f"what the telemetry carries: {', '.join(SENSOR_PRESETS)}")
    r.add_argument("--impair", action="append", default=[], metavar="LINK:k=v,...",
                   help="impair a link, e.g. peers:loss=0.3,delay=100ms,jitter=5ms,dup=0.01,reorder=0.05,seed=1")
    r.add_argument("--out", type=Path, help="output directory (default: the mission's out_dir)")
    r.add_argument("--quiet", action="store_true", help="no live progress")
    r.add_argument("--key", type=Path, help="sign every link with this key file (see `rendezvous keygen`)")
    r.add_argument("--restart-companions", type=int, default=0, metavar="N",
                   help="start a companion that died again, up to N times")
    r.add_argument("--kill", action="append", default=[], metavar="NAME@T",
                   help="fault injection: SIGKILL process NAME (e.g. companion_v2, sitl) at mission time T s")
    r.add_argument("--peer-link", choices=["auto", "radio", "unicast"], default="auto",
                   help="radio: distances through the simulator's peer radio, one datagram per companion per "
                        "tick; unicast: every companion sends to every other one; auto (default): unicast for "
                        "2 UAVs (the same 2 datagrams, one hop less), radio from 3")
    r.add_argument("--companions-per-process", type=int, default=1, metavar="K",
                   help="host K companions in one process (one event loop; companion-host): fewer processes to "
                        "wake per tick at large N; default 1, one process per companion")
    r.add_argument("--batch", action="store_true",
                   help="in-process batch mode: same cores wired in memory, no sockets (no tlogs)")
    r.set_defaults(func=cmd_run)
    from mission.analysis.report import add_report_parser
    from mission.analysis.verify import add_verify_parser
    from mission.replay.stream import add_replay_parser
    from mission.sweep.runner import add_sweep_parser

    add_report_parser(sub)  # metrics and plots from a run's logs alone
    add_replay_parser(sub)  # re-stream a tlog
    add_verify_parser(sub)  # re-run the companions' cores over their logs
    add_sweep_parser(sub)  # many missions over the cores, one table
    k = sub.add_parser("keygen", help="write a new 32-byte MAVLink signing key (mode 600)")
    k.add_argument("path", type=Path)
    k.set_defaults(func=cmd_keygen)


def add_companion_args(c: argparse.ArgumentParser) -> None:
    """The options of `rendezvous companion` (also one `companion-host --companion` each)."""
    c.add_argument("--vehicle", required=True, help="udpin://HOST:PORT (bind) or udpout://HOST:PORT (send to)")
    c.add_argument("--id", type=int, required=True, help="the vehicle's id (MAVLink system id) in the mission")
    c.add_argument("--peers", default="", help="comma-separated HOST:PORT of the other companions' peer sockets")
    c.add_argument("--listen", help="HOST:PORT to bind this companion's peer socket")
    c.add_argument("--peer-fd", type=int, help=argparse.SUPPRESS)
    c.add_argument("--monitor", help="HOST:PORT that receives progress (distance, K_r, phase)")
    c.add_argument("--monitor-period", type=float, default=0.0, metavar="S",
                   help="send the monitor distance and K_r at most every S s of vehicle time, the newest only "
                        "(events at once); default 0: every frame")
    c.add_argument("--mission", type=Path, help="mission TOML (default: the embedded paper scenario)")
    c.add_argument("--no-protocol", action="store_true", help="fly with K_r = 1 (baseline)")
    c.add_argument("--no-peer-wait", action="store_true",
                   help="lockstep: do not wait for the peers' same-tick distances (impaired peer links)")
    c.add_argument("--log-dir", type=Path, help="write the vehicle-link and peer-link tlogs here")
    c.add_argument("--key", type=Path, help="MAVLink 2 signing key file (overrides the mission's)")
    c.add_argument("--first-stamp", type=int, default=0, metavar="STAMP",
                   help="signed links: a stream of a fleet member's system id whose first signing stamp (10 us "
                        "since 2015) is older than STAMP is a replay of an earlier run and dropped (`run` passes "
                        "the run's first stamp)")
    c.add_argument("--ports-file", type=Path, help="write the bound local ports here as JSON")
    c.add_argument("--quiet", action="store_true",
                   help="no event log on stdout (connected, OFFBOARD, armed, started, radii, peers, link, landing)")


def cmd_keygen(args: argparse.Namespace) -> int:
    """`rendezvous keygen`: a new signing key, never over an existing file."""
    from companion.link.keys import keygen

    try:
        p = keygen(args.path)
    except FileExistsError:
        print(f"error: {args.path} exists; refusing to overwrite a key", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {args.path}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote {p} (32-byte key, mode 600)")
    return 0


def _mission(args: argparse.Namespace) -> Mission:
    """The mission of the command line, with --key applied and the key checked (errors are one line)."""
    from companion.link.keys import KeyFileError, load_key

    m = load(getattr(args, "mission", None))
    if getattr(args, "key", None):
        m = replace(m, key_file=str(args.key.resolve()))
    if m.key_file:
        try:
            load_key(m.key_file)
        except KeyFileError as exc:
            raise MissionError(str(exc)) from None
    return m


def _companion_app(args: argparse.Namespace, loop=None):  # -> CompanionApp; loop: companion.link.udp.UdpLoop
    """The `CompanionApp` of one `rendezvous companion` command line (its ports file written). Raises
    MissionError / ValueError with one line."""
    from companion.app import CompanionApp, parse_addr, parse_url
    from companion.core import Companion
    from mission.spec.build import companion_config

    m = _mission(args)
    cfg = companion_config(m, args.id, protocol=False if args.no_protocol else None,
                           lockstep=False if args.no_peer_wait else None)
    if args.first_stamp:
        cfg = replace(cfg, signing_first_stamp=args.first_stamp)
    parse_url(args.vehicle)
    peers = [parse_addr(p) for p in args.peers.split(",") if p.strip()]
    listen = parse_addr(args.listen) if args.listen else None
    monitor = parse_addr(args.monitor) if args.monitor else None
    echo = None if args.quiet else (lambda line: print(line, flush=True))
    core = Companion(cfg, clock_utc=time.time, session_id=secrets.randbits(32))
    app = CompanionApp(core, args.vehicle, peers, listen=listen, peer_fd=args.peer_fd, monitor=monitor,
                       log_dir=args.log_dir, echo=echo, monitor_period_ms=max(0, round(args.monitor_period * 1000)),
                       loop=loop)
    if args.ports_file:
        tmp = args.ports_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(app.ports()))
        tmp.replace(args.ports_file)
    return app


def cmd_companion(args: argparse.Namespace) -> int:
    """`rendezvous companion`: one UAV's flight software against any MAVLink vehicle."""
    from companion.app import install_signals

    try:
        app = _companion_app(args)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    install_signals(app)
    app.run()
    if app.refused:
        print(f"error: {app.refused}", file=sys.stderr, flush=True)
        return 2
    print(app.summary(), file=sys.stderr, flush=True)
    return 0


class _RaisingParser(argparse.ArgumentParser):
    """A parser whose errors are a ValueError (one hosted companion's bad options), not an exit."""

    def error(self, message: str):  # type: ignore[override]
        raise ValueError(message)


def cmd_companion_host(args: argparse.Namespace) -> int:
    """`rendezvous companion-host`: every --companion's app on one loop in this process; a refusal (duplicate
    system id) is that companion's one line at once, exit 2 at the end, and the others fly on."""
    import shlex

    from companion.host import CompanionHost, install_signals
    from companion.link.udp import UdpLoop

    parser = _RaisingParser(prog="rendezvous companion-host --companion")
    add_companion_args(parser)
    host = CompanionHost(UdpLoop(), on_refused=lambda a: print(f"error: {a.refused}", file=sys.stderr, flush=True))
    try:
        for text in args.companion:
            host.add(_companion_app(parser.parse_args(shlex.split(text)), loop=host.loop))
    except (MissionError, ValueError) as exc:
        print(f"error: --companion {text!r}: {exc}", file=sys.stderr)
        for app in host.apps:
            app.close()
        return 2
    install_signals(host)
    host.run()
    for app in host.apps:
        if not app.refused:
            print(app.summary(), file=sys.stderr, flush=True)
    return 2 if host.refused else 0


def _run_mission(args: argparse.Namespace) -> Mission:
    """The mission `run` flies: the file (or the paper's), --uavs/--seed, then --clock, --law, --speedup,
    --time-limit, --wind, --turbulence, --sensors. Raises MissionError with one line."""
    m = _mission(args)
    if args.uavs is not None:
        if not 2 <= args.uavs <= 250:
            raise MissionError(f"--uavs: must be in [2, 250], got {args.uavs}")
        m = random_mission(m, args.uavs, 1 if args.seed is None else args.seed)
    if args.seed is not None:  # as a sweep job's seed (mission.sweepfile.job_mission): the same mission
        m = replace(m, environment=replace(m.environment, seed=args.seed))
    if args.clock:
        m = replace(m, clock=args.clock)
    if args.law:
        m = replace(m, law=args.law)
    if args.speedup is not None:
        if not args.speedup > 0:
            raise MissionError(f"--speedup: must be > 0, got {args.speedup}")
        m = replace(m, speedup=args.speedup)
    if args.time_limit is not None:
        if not args.time_limit > 0:
            raise MissionError(f"--time-limit: must be > 0, got {args.time_limit}")
        m = replace(m, time_limit_s=args.time_limit)
    return _weather(args, m)


def parse_wind(text: str) -> tuple[float, float]:
    """`--wind SPEED@DIR` as (m/s, deg FROM, clockwise from north). Raises MissionError with one line."""
    speed, sep, direction = text.partition("@")
    try:
        v, d = float(speed), float(direction)
    except ValueError:
        v = d = math.nan
    if not sep or not (math.isfinite(v) and math.isfinite(d)):
        raise MissionError(f"--wind {text!r}: expected SPEED@DIR (m/s @ deg the wind blows from), e.g. 6@270")
    if not 0.0 <= v <= 100.0 or not -360.0 <= d <= 360.0:
        raise MissionError(f"--wind {text!r}: speed must be in [0, 100] m/s and direction in [-360, 360] deg")
    return v, d


def _weather(args: argparse.Namespace, m: Mission) -> Mission:
    """--wind, --turbulence and --sensors over the mission's [environment] and [sensors]."""
    env, sensors = m.environment, m.sensors
    if getattr(args, "wind", None) is not None:
        speed, direction = parse_wind(args.wind)
        env = replace(env, wind_mps=speed, wind_dir_deg=direction)
    if getattr(args, "turbulence", None) is not None:
        if args.turbulence not in TURBULENCE_LEVELS:
            raise MissionError(f"--turbulence: must be one of {', '.join(TURBULENCE_LEVELS)}, got {args.turbulence!r}")
        env = replace(env, turbulence=args.turbulence)
    if getattr(args, "sensors", None) is not None:
        if args.sensors not in SENSOR_PRESETS:
            raise MissionError(f"--sensors: must be one of {', '.join(SENSOR_PRESETS)}, got {args.sensors!r}")
        sensors = replace(sensors, preset=args.sensors)
    return replace(m, environment=env, sensors=sensors)


def _kills(texts: list[str], m: Mission, per_process: int = 1) -> list[tuple[str, float]]:
    """`--kill NAME@T` as (process name, vehicle time s); T is mission time, after the start. With several
    companions per process a companion cannot be killed alone: an error, not a kill of its co-hosted ones."""
    from mission.stack.rundir import SITL_PROCESS, companion_process

    kills = []
    for text in texts:
        name, _, at = text.partition("@")
        try:
            kills.append((name, float(at) + m.start_s))
        except ValueError:
            raise MissionError(f"--kill {text!r}: expected NAME@SECONDS, e.g. companion_v2@8") from None
        if name != SITL_PROCESS and name not in {companion_process(i) for i in m.ids}:
            raise MissionError(f"--kill {text!r}: no process named {name!r} (sitl, companion_v<id>)")
        if name != SITL_PROCESS and per_process > 1:
            raise MissionError(f"--kill {text!r}: with --companions-per-process {per_process} {name} shares its "
                               "process with other companions; kill it with --companions-per-process 1")
    return kills


def _impairments(texts: list[str]) -> dict[str, Impairment]:
    """`--impair LINK:k=v,...` by link name (the last one given for a link wins)."""
    impair = {}
    for text in texts:
        link, spec = parse_impairment(text)
        impair[link] = spec
    return impair


def _fly_batch(m: Mission, protocol: bool, d: Path, impair: dict[str, Impairment]) -> dict:
    """One variant in batch mode (no sockets, no tlogs): its metrics.json and table."""
    from mission.analysis import metrics as mx
    from mission.engines.batch import Batch
    from mission.stack.rundir import RunDir

    res = Batch(m, protocol=protocol, peer_impairment=impair.get("peers")).run()
    d.mkdir(parents=True, exist_ok=True)
    RunDir(d).metrics_json.write_text(json.dumps(res, indent=2))
    print(mx.table(res))
    return res


def _write_comparison(out: Path, results: list[dict]) -> None:
    """`--compare`: the spread line, and both spreads in comparison.json."""
    from mission.analysis.metrics import spread_line
    from mission.stack.rundir import RunDir

    print(spread_line(results[0], results[1]))
    RunDir(out).comparison_json.write_text(json.dumps({"protocol": results[0]["spread_s"],
                                                       "no_protocol": results[1]["spread_s"]}, indent=2))


def cmd_run(args: argparse.Namespace) -> int:
    """`rendezvous run`: one variant, or with --compare the protocol and the no-protocol baseline."""
    from mission.analysis import metrics as mx
    from mission.stack.launch import Launcher, RunError
    from mission.stack.rundir import RunDir

    try:
        m = _run_mission(args)
        if args.companions_per_process < 1:
            raise MissionError(f"--companions-per-process: must be >= 1, got {args.companions_per_process}")
        kills = _kills(args.kill, m, args.companions_per_process)
        impair = _impairments(args.impair)
    except (MissionError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.batch and "vehicle" in impair:
        print("error: --batch has no vehicle link to impair (peers only)", file=sys.stderr)
        return 2
    out = args.out or Path(m.out_dir)
    variants = [(not args.no_protocol, out)]
    if args.compare and not args.no_protocol:
        variants = [(True, out / "protocol"), (False, out / "no_protocol")]
    results = []
    code = 0
    for protocol, d in variants:
        if args.batch:
            res = _fly_batch(m, protocol, d, impair)
            results.append(res)
            if res["failures"] or not res["arrived_all"]:
                code = 1
            continue
        launcher = Launcher(m, d, protocol=protocol, quiet=args.quiet, impair=impair,
                            restart_companions=args.restart_companions, kills=kills, peer_link=args.peer_link,
                            companions_per_process=args.companions_per_process)
        try:
            res = launcher.run()
        except RunError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(mx.table(res), flush=True)
        problem = launcher.wait_plots(res)  # rendered in the background while the table was printed
        if problem:
            print(f"warning: {problem}", file=sys.stderr)
        print(f"wrote {RunDir(d).metrics_json}, {len(RunDir(d).tlogs())} tlogs, plots: "
              + ", ".join(Path(p).name for p in res.get("plots", [])))
        results.append(res)
        if launcher.interrupted:
            return 130
        if res["failures"] or not res["arrived_all"]:
            code = 1
    if len(results) == 2:
        _write_comparison(out, results)
    return code
