"""`rendezvous run`: the whole mission, the simulator and one companion per UAV (mission/stack/launch.py), or
with --batch the same cores in memory (mission/engines/batch.py); --compare also flies the no-protocol baseline."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mission.cli.companion import mission_of
from mission.net.impair import Impairment, parse_impairment
from mission.spec import overrides
from mission.spec.schema import INNER_LOOPS, SENSOR_PRESETS, TURBULENCE_LEVELS, Mission, MissionError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register `run`."""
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
    r.add_argument("--inner-loop", choices=INNER_LOOPS,
                   help="every vehicle's inner loop: ideal (the paper's attitude loop, default), px4 or ardupilot "
                        "(that autopilot's own attitude and rate loops, mixer and rotors; for vehicles of that "
                        "autopilot)")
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


def _run_mission(args: argparse.Namespace) -> Mission:
    """The mission `run` flies: the file (or the paper's), --uavs/--seed, then --clock, --law, --speedup,
    --time-limit, --wind, --turbulence, --sensors, --inner-loop (mission/spec/overrides.py). Raises MissionError with
    one line."""
    return overrides.apply(mission_of(args), flags=True, uavs=args.uavs, seed=args.seed, clock=args.clock,
                           law=args.law, speedup=args.speedup, time_limit_s=args.time_limit,
                           wind=getattr(args, "wind", None), turbulence=getattr(args, "turbulence", None),
                           sensors=getattr(args, "sensors", None), inner_loop=getattr(args, "inner_loop", None))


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
