"""The `rendezvous` command line: sitl, companion, run (and more as they land)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


def _positive(kind: type):
    def conv(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return v
    return conv


def _spawn(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--spawn wants x,y,z in metres (paper frame), got {text!r}") from None
    return x, y, z


def add_sitl_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sitl", help="run N simulated PX4-like vehicles over MAVLink/UDP")
    p.add_argument("--vehicles", type=_positive(int), default=1, help="number of vehicles (system ids 1..N)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="realtime")
    p.add_argument("--speedup", type=_positive(float), default=1.0, help="simulated seconds per wall second")
    p.add_argument("--base-port", type=int, default=14540,
                   help="vehicle i sends to companion port base+i (PX4 SITL style); 0 disables")
    p.add_argument("--local-port", type=int, default=None,
                   help="vehicle i binds local port local+i; 0 = ephemeral ports (see --ports-file)")
    p.add_argument("--gcs-port", type=int, default=14550, help="ground-station output port; 0 disables")
    p.add_argument("--telemetry-rate", type=_positive(float), default=50.0, help="telemetry rate [Hz]")
    p.add_argument("--spawn", type=_spawn, action="append", default=[],
                   help="spawn position x,y,z [m] (paper frame: north, west, up), once per vehicle")
    p.add_argument("--expect", type=int, default=0,
                   help="lockstep: keep time at 0 until this many vehicles stream setpoints")
    p.add_argument("--log-dir", type=Path, help="write a tlog per vehicle here")
    p.add_argument("--lockstep-timeout", type=_positive(float), default=2.0,
                   help="lockstep: wall seconds to wait for a missing setpoint before stepping anyway")
    p.add_argument("--ports-file", type=Path, help="write the bound ports here as JSON")
    p.add_argument("--mission", type=Path,
                   help="take vehicles (spawn), airframe, rates, clock and key from a mission file "
                        "(local ports: the mission's [ports] vehicle_base, 0 = ephemeral, unless --local-port)")
    p.set_defaults(func=cmd_sitl)


def cmd_sitl(args: argparse.Namespace) -> int:
    from simlink.server import SitlServer, serve_forever
    from simlink.vehicle import VehicleConfig, VehicleCore
    from simlink.world import ClockConfig, World

    if args.mission:
        return _sitl_from_mission(args)
    n = args.vehicles
    if args.spawn and len(args.spawn) != n:
        print(f"error: --spawn given {len(args.spawn)} times for {n} vehicles", file=sys.stderr)
        return 2
    spawns = args.spawn or [(0.0, 2.0 * i, 0.0) for i in range(n)]
    cfgs = [VehicleConfig(instance=i, spawn_pos_nwu_m=spawns[i], telemetry_rate_hz=args.telemetry_rate)
            for i in range(n)]
    world = World([VehicleCore(c, clock_utc=time.time) for c in cfgs],
                  ClockConfig(mode=args.clock, speedup=args.speedup, period_s=1.0 / args.telemetry_rate,
                              expect=args.expect, lockstep_timeout_s=args.lockstep_timeout))
    lp = 14580 if args.local_port is None else args.local_port
    local = [lp + i if lp else 0 for i in range(n)]
    comp = [args.base_port + i if args.base_port else None for i in range(n)]
    server = SitlServer(world, local_ports=local, companion_ports=comp, gcs_port=args.gcs_port or None,
                        log_dir=args.log_dir)
    return serve_forever(server, args.ports_file)


def _sitl_from_mission(args: argparse.Namespace) -> int:
    """The simulator of a mission: one vehicle per mission vehicle, the mission's clock, ephemeral ports."""
    from companion.link.keys import KeyFileError
    from mission.build import vehicle_configs
    from mission.spec import MissionError, load
    from simlink.server import SitlServer, serve_forever
    from simlink.vehicle import VehicleCore
    from simlink.world import ClockConfig, World

    try:
        m = load(args.mission)
        cfgs = vehicle_configs(m)
    except (MissionError, KeyFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    world = World([VehicleCore(c, clock_utc=time.time) for c in cfgs],
                  ClockConfig(mode=m.clock, speedup=m.speedup, period_s=1.0 / m.rates.control_hz,
                              expect=args.expect, lockstep_timeout_s=args.lockstep_timeout))
    n = len(cfgs)
    base = m.vehicle_base_port if args.local_port is None else args.local_port
    server = SitlServer(world, local_ports=[base + i if base else 0 for i in range(n)],
                        companion_ports=[None] * n, gcs_port=None, log_dir=args.log_dir)
    return serve_forever(server, args.ports_file)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rendezvous", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_sitl_parser(sub)
    try:
        from mission import commands
    except ImportError:
        commands = None
    if commands is not None:
        commands.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `rendezvous report RUN | head`: the reader left, not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0


if __name__ == "__main__":
    sys.exit(main())
