"""`rendezvous companion` (one UAV's flight software against any MAVLink vehicle) and `rendezvous companion-host`
(several of them in one process). What a companion process imports stays small: no simulator, no other command.

Once its vehicle's first position and HEARTBEAT are in, the companion compares the position with its mission
start (`[[vehicles]] start_m`) and says in one event line when they are more than `START_TOLERANCE_M` apart
horizontally: the rendezvous flies from wherever the vehicle is, so a vehicle spawned elsewhere (another mission, or
a simulator started without it) flies a different scenario from the one the mission describes. A vehicle already
armed then is a flight under way (a restarted companion takes over mid-flight): nothing to say.
"""

from __future__ import annotations

import argparse
import json
import math
import secrets
import sys
import time
from dataclasses import replace
from pathlib import Path

from mission.spec.schema import Mission, MissionError, load

START_TOLERANCE_M = 1.0  # horizontal distance of the vehicle from its mission start that is worth a warning


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Register `companion` and `companion-host`."""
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
    c.add_argument("--mission", type=Path,
                   help="mission TOML (default: the embedded paper scenario; a vehicle more than "
                        f"{START_TOLERANCE_M:g} m from its start_m is one warning line)")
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


def mission_of(args: argparse.Namespace) -> Mission:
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


def far_from_start(pos_m: tuple[float, float, float], start_m: tuple[float, float, float],
                   vehicle_id: int) -> str | None:
    """The warning when a vehicle's position (paper frame) is more than START_TOLERANCE_M from its mission start,
    horizontally; None when it is near."""
    d = math.hypot(pos_m[0] - start_m[0], pos_m[1] - start_m[1])
    if not d > START_TOLERANCE_M:
        return None
    return (f"warning: vehicle {vehicle_id} is at x={pos_m[0]:.2f} y={pos_m[1]:.2f} m, {d:.2f} m from its mission "
            f"start x={start_m[0]:g} y={start_m[1]:g} m (paper frame): the rendezvous flies from where it is; "
            "spawn it there (`rendezvous sitl --mission FILE` or --spawn) or give its mission (--mission)")


def check_start(app, start_m: tuple[float, float, float], quiet: bool) -> None:
    """Once the vehicle's first position and HEARTBEAT have arrived, `far_from_start` (unless the vehicle is armed
    already) as one event of the companion's log (on stderr when quiet). Watches the core's vehicle datagrams until
    then only (a second at most: HEARTBEAT is 1 Hz): the wrapper then removes itself."""
    core = app.core
    forward = core.on_vehicle_datagram

    def first_position(data: bytes, now_wall: float, addr: object = None) -> list[bytes]:
        used = forward(data, now_wall, addr)
        t = core.tel
        if t.stamp_ms >= 0 and t.heartbeat_wall > -math.inf:  # both in: the class's own method from now on
            del core.on_vehicle_datagram
            line = None if t.armed else far_from_start(t.pos_m, start_m, core.cfg.vehicle_id)
            if line is not None:
                core.events.append((t.stamp_ms / 1000.0, line))
                if quiet:
                    print(line, file=sys.stderr, flush=True)
        return used

    core.on_vehicle_datagram = first_position


def companion_app(args: argparse.Namespace, loop=None):  # -> CompanionApp; loop: companion.link.udp.UdpLoop
    """The `CompanionApp` of one `rendezvous companion` command line (its ports file written). Raises
    MissionError / ValueError with one line."""
    from companion.app import CompanionApp, parse_addr, parse_url
    from companion.core import Companion
    from mission.spec.build import companion_config

    m = mission_of(args)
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
    check_start(app, next(v.start_m for v in m.vehicles if v.id == args.id), quiet=args.quiet)
    if args.ports_file:
        tmp = args.ports_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(app.ports()))
        tmp.replace(args.ports_file)
    return app


def cmd_companion(args: argparse.Namespace) -> int:
    """`rendezvous companion`: one UAV's flight software against any MAVLink vehicle."""
    from companion.app import install_signals

    try:
        app = companion_app(args)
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
            host.add(companion_app(parser.parse_args(shlex.split(text)), loop=host.loop))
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
