"""`rendezvous sitl`: the simulator alone, from flags or a mission file (flags given explicitly win).

Without --mission and without --spawn, `--vehicles N` for N = the embedded paper mission's count spawns the
vehicles at that mission's starts: what `rendezvous companion` flies without --mission, so the by-hand recipe
(`sitl --vehicles 2` and two `companion`s) flies the paper scenario; any other N spawns 2 m apart on y.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any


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


SITL_DEFAULTS = {"vehicles": 1, "clock": "realtime", "speedup": 1.0, "base_port": 14540, "local_port": 14580,
                 "gcs_port": 14550, "telemetry_rate": 50.0, "lockstep_timeout": 2.0}


def add_sitl_parser(sub: argparse._SubParsersAction) -> None:
    """`rendezvous sitl`: every flag defaults to None, so an explicitly given one is known (it wins over a mission)."""
    p = sub.add_parser("sitl", help="run N simulated PX4- or ArduCopter-like vehicles over MAVLink/UDP",
                       description="Without --mission the defaults apply; with one, its values do, and every flag "
                                   "given explicitly wins (a contradiction of the mission is an error).")
    d = SITL_DEFAULTS
    p.add_argument("--vehicles", type=_positive(int),
                   help=f"number of vehicles, system ids 1..N (default {d['vehicles']}; with --mission: its count, "
                        "which this must equal); without --mission and --spawn, 2 vehicles start where the "
                        "embedded paper mission's do (what `rendezvous companion` expects without --mission)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help=f"(default {d['clock']}; or the mission's)")
    p.add_argument("--speedup", type=_positive(float),
                   help=f"simulated seconds per wall second (default {d['speedup']}; or the mission's)")
    p.add_argument("--base-port", type=int,
                   help=f"vehicle i sends to companion port base+i, PX4 SITL style; 0 disables (default "
                        f"{d['base_port']}; with --mission: none)")
    p.add_argument("--local-port", type=int,
                   help=f"vehicle i binds local port local+i; 0 = ephemeral ports, see --ports-file (default "
                        f"{d['local_port']}; with --mission: its [ports] vehicle_base)")
    p.add_argument("--gcs-port", type=int,
                   help=f"ground-station output port; 0 disables (default {d['gcs_port']}; with --mission: none)")
    p.add_argument("--telemetry-rate", type=_positive(float),
                   help=f"telemetry and control rate [Hz] (default {d['telemetry_rate']}; or the mission's "
                        "[rates] control_hz)")
    p.add_argument("--spawn", type=_spawn, action="append", default=[],
                   help="spawn position x,y,z [m] (paper frame: north, west, up), once per vehicle "
                        "(default: with --vehicles equal to the embedded paper mission's count (2) its starts, "
                        "which `rendezvous companion` without --mission expects; otherwise 2 m apart on y; with "
                        "--mission: its starts)")
    p.add_argument("--expect", type=int, default=0,
                   help="lockstep: keep time at 0 until this many vehicles stream setpoints")
    p.add_argument("--log-dir", type=Path, help="write a tlog per vehicle here")
    p.add_argument("--lockstep-timeout", type=_positive(float),
                   help="lockstep: wall seconds to wait for a missing setpoint before stepping anyway (default "
                        f"{d['lockstep_timeout']}; or the mission's [clock] lockstep_timeout_s)")
    p.add_argument("--ports-file", type=Path, help="write the bound ports here as JSON")
    p.add_argument("--key", type=Path,
                   help="MAVLink 2 signing key file (see `rendezvous keygen`): every link signed (overrides the "
                        "mission's)")
    p.add_argument("--first-stamp", type=int, default=0, metavar="STAMP",
                   help="signed links: a stream of one of the vehicles' system ids whose first signing stamp "
                        "(10 us since 2015) is older than STAMP is a replay of an earlier run and dropped "
                        "(`run` passes the run's first stamp)")
    p.add_argument("--autopilot", choices=["px4", "ardupilot"],
                   help="every vehicle's personality: PX4 or ArduCopter (default px4; or the mission's per vehicle)")
    p.add_argument("--inner-loop", choices=["ideal", "px4", "ardupilot"],
                   help="every vehicle's inner loop: ideal (the paper's attitude loop; default, or the mission's), "
                        "px4 or ardupilot: that autopilot's own attitude and rate loops, mixer and rotors, their "
                        "parameters by the autopilot's names over PARAM_* (a vehicle of that autopilot only)")
    p.add_argument("--mission", type=Path,
                   help="take the vehicles (starts), airframe, rates, clock, ports and key from a mission file")
    p.add_argument("--radio-members", metavar="ID=HOST:PORT,...",
                   help="run the companions' peer radio: forward each member's distance frames to the others, "
                        "one datagram per member per tick (simlink/radio.py)")
    p.add_argument("--radio-port", type=int, default=0, help="the radio's UDP port (default 0: ephemeral, in "
                                                              "--ports-file)")
    p.add_argument("--vehicle-fds", help=argparse.SUPPRESS)  # the launcher's pre-bound sockets (inherited)
    p.add_argument("--radio-fd", type=int, help=argparse.SUPPRESS)
    p.add_argument("--radio-impair", metavar="k=v,...",
                   help="impair the radio per peer pair in simulation time, as `run --impair peers:k=v,...`")
    p.set_defaults(func=cmd_sitl)


class SitlArgError(ValueError):
    """A sitl command line that cannot be flown, as one line."""


@dataclass
class SitlSetup:
    """What `rendezvous sitl` runs: the vehicles, the clock, and the ports (0 = ephemeral; None = none)."""

    cfgs: list[Any]
    clock: Any
    local_port: int
    base_port: int | None
    gcs_port: int | None


def _given(args: argparse.Namespace, name: str, fallback: Any) -> Any:
    """The flag's value if it was given on the command line, else `fallback`."""
    v = getattr(args, name)
    return fallback if v is None else v


def _stamp_file(key: Path, i: int) -> str:
    """Where vehicle i's signing clock is kept (next to the key, as a mission's simulator keeps it)."""
    return f"{key.resolve()}.sitl-v{i + 1}.stamp"


def default_spawns(n: int) -> list[tuple[float, float, float]]:
    """Where `rendezvous sitl --vehicles N` without --mission or --spawn puts its vehicles (system ids 1..N): the
    embedded paper mission's starts when it has N vehicles with ids 1..N (what a `rendezvous companion` without
    --mission expects its vehicle to start at), else 2 m apart on y."""
    from mission.spec.schema import load

    paper = load(None)
    if sorted(paper.ids) == list(range(1, n + 1)):
        by_id = {v.id: v.start_m for v in paper.vehicles}
        return [by_id[i + 1] for i in range(n)]
    return [(0.0, 2.0 * i, 0.0) for i in range(n)]


def _sitl_standalone(args: argparse.Namespace) -> SitlSetup:
    """`rendezvous sitl` without a mission: the flags, the defaults for the rest."""
    from companion.link.keys import load_key
    from simlink.endpoint.vehicle import VehicleConfig
    from simlink.world import ClockConfig

    d = SITL_DEFAULTS
    n = _given(args, "vehicles", d["vehicles"])
    if args.spawn and len(args.spawn) != n:
        raise SitlArgError(f"--spawn given {len(args.spawn)} times for {n} vehicles")
    spawns = args.spawn or default_spawns(n)
    rate = _given(args, "telemetry_rate", d["telemetry_rate"])
    key = load_key(args.key) if args.key else None
    cfgs = [VehicleConfig(instance=i, spawn_pos_nwu_m=spawns[i], telemetry_rate_hz=rate, signing_key=key,
                          signing_stamp_file=_stamp_file(args.key, i) if args.key else None,
                          autopilot=args.autopilot or "px4", inner_loop=_given(args, "inner_loop", "ideal"))
            for i in range(n)]
    clock = ClockConfig(mode=_given(args, "clock", d["clock"]), speedup=_given(args, "speedup", d["speedup"]),
                        period_s=1.0 / rate, expect=args.expect,
                        lockstep_timeout_s=_given(args, "lockstep_timeout", d["lockstep_timeout"]))
    return SitlSetup(cfgs, clock, _given(args, "local_port", d["local_port"]),
                     _given(args, "base_port", d["base_port"]), _given(args, "gcs_port", d["gcs_port"]))


def _sitl_from_mission(args: argparse.Namespace) -> SitlSetup:
    """The simulator of a mission, with every flag given explicitly applied over it (a contradiction raises)."""
    from dataclasses import replace

    from mission.spec.schema import load
    from mission.spec.simbuild import clock_config, vehicle_configs

    m = load(args.mission)
    if args.key:
        m = replace(m, key_file=str(args.key.resolve()))
    n = len(m.vehicles)
    if args.vehicles is not None and args.vehicles != n:
        raise SitlArgError(f"--vehicles {args.vehicles} contradicts the mission's {n} vehicles")
    if args.spawn and len(args.spawn) != n:
        raise SitlArgError(f"--spawn given {len(args.spawn)} times for the mission's {n} vehicles")
    cfgs = vehicle_configs(m)
    if args.spawn:
        cfgs = [replace(c, spawn_pos_nwu_m=s) for c, s in zip(cfgs, args.spawn, strict=True)]
    if args.autopilot or args.inner_loop:  # one replace: the pair is checked together (VehicleConfig)
        cfgs = [replace(c, autopilot=args.autopilot or c.autopilot, inner_loop=args.inner_loop or c.inner_loop)
                for c in cfgs]
    clock = clock_config(m, expect=args.expect)
    if args.telemetry_rate is not None:
        cfgs = [replace(c, telemetry_rate_hz=args.telemetry_rate) for c in cfgs]
        clock = replace(clock, period_s=1.0 / args.telemetry_rate)
    if args.lockstep_timeout is not None and clock.peer_wait_s is not None \
            and not args.lockstep_timeout > clock.peer_wait_s:
        raise SitlArgError(f"--lockstep-timeout {args.lockstep_timeout:g} contradicts the mission's "
                           f"clock.peer_wait_s {clock.peer_wait_s:g} (the simulator must wait longer)")
    clock = replace(clock, mode=_given(args, "clock", clock.mode), speedup=_given(args, "speedup", clock.speedup),
                    lockstep_timeout_s=_given(args, "lockstep_timeout", clock.lockstep_timeout_s))
    return SitlSetup(cfgs, clock, _given(args, "local_port", m.vehicle_base_port), args.base_port, args.gcs_port)


def cmd_sitl(args: argparse.Namespace) -> int:
    """`rendezvous sitl`: the simulator alone, from flags or a mission (flags given explicitly win)."""
    from companion.link.keys import KeyFileError
    from mission.spec.schema import MissionError
    from simlink.endpoint.vehicle import VehicleCore
    from simlink.server import SitlServer, serve_forever
    from simlink.world import World

    try:
        setup = (_sitl_from_mission if args.mission else _sitl_standalone)(args)
    except (SitlArgError, MissionError, KeyFileError, ValueError) as exc:  # ValueError: e.g. the clock's bounds
        print(f"error: {exc}", file=sys.stderr)
        return 2
    n, lp, base = len(setup.cfgs), setup.local_port, setup.base_port
    if args.first_stamp:
        fleet = frozenset(c.system_id for c in setup.cfgs)
        setup = replace(setup, cfgs=[replace(c, signing_first_stamp=args.first_stamp, signing_fleet_ids=fleet)
                                     for c in setup.cfgs])
    world = World([VehicleCore(c, clock_utc=time.time) for c in setup.cfgs], setup.clock)
    try:
        radio = _radio(args, setup.clock)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    server = SitlServer(world, local_ports=[lp + i if lp else 0 for i in range(n)],
                        companion_ports=[base + i if base else None for i in range(n)],
                        gcs_port=setup.gcs_port or None, log_dir=args.log_dir, radio=radio,
                        radio_port=args.radio_port, radio_fd=args.radio_fd,
                        fds=[int(f) for f in args.vehicle_fds.split(",")] if args.vehicle_fds else None)
    return serve_forever(server, args.ports_file)


def _radio(args: argparse.Namespace, clock: Any) -> Any:
    """The peer radio of `--radio-members` (None without), impaired by `--radio-impair`. Its release bound: half
    the companions' peer wait in lockstep (their own wait still ends first), one control period in real time."""
    if not args.radio_members:
        if args.radio_impair:
            raise ValueError("--radio-impair needs --radio-members")
        return None
    from mission.net.impair import Impairer, parse_impairment
    from simlink.radio import Radio

    members = {}
    for part in filter(None, args.radio_members.split(",")):
        sid, eq, addr = part.partition("=")
        host, _, port = addr.rpartition(":")
        if not eq or not sid.isdigit() or not host or not port.isdigit():
            raise ValueError(f"--radio-members {part!r}: expected ID=HOST:PORT")
        members[int(sid)] = (host, int(port))
    impairer = None
    if args.radio_impair:
        _, spec = parse_impairment("peers:" + args.radio_impair)
        impairer = (lambda a, b: Impairer(spec, 1000 * a + b)) if spec.active else None
    wait_s = (clock.peer_wait_s or 1.0) / 2.0 if clock.mode == "lockstep" else clock.period_s / clock.speedup
    return Radio(members, wait_s=wait_s, impairer=impairer)
