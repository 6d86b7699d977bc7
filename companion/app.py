"""UDP shell around the sans-IO `Companion`: sockets, the wall clock, tlogs, signals.

Vehicle URLs follow MAVSDK: `udpin://HOST:PORT` binds and replies to whoever sends (PX4 SITL sends to 14540+i),
`udpout://HOST:PORT` sends to a vehicle listening there (our simulator's bound port) and learns nothing else.
The one event loop of every shell (`link/udp.UdpLoop`); every frame for one destination in one poll goes out
as one datagram.
"""

from __future__ import annotations

import gc
import signal
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.core import Companion
from companion.link import frame as wire
from companion.link import tickprof
from companion.link.codec import MAV, named_value_float, split_frames
from companion.link.keys import SigningClocks
from companion.link.tlog import TlogWriter
from companion.link.udp import UdpLoop, bind_udp
from companion.phase import Phase


def parse_url(url: str) -> tuple[str, str, int]:
    """('udpin'|'udpout', host, port) of a vehicle URL; raises ValueError with the reason."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in ("udpin", "udpout", "udp"):
        raise ValueError(f"vehicle URL {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ValueError(f"vehicle URL {url!r}: expected HOST:PORT after '://'")
    return ("udpout" if scheme == "udp" else scheme), host, int(port)


def parse_addr(text: str) -> tuple[str, int]:
    """HOST:PORT -> (host, port)."""
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"address {text!r}: expected HOST:PORT")
    return host, int(port)


class CompanionApp:
    """Runs one Companion until stopped; records both links as tlogs."""

    def __init__(
        self,
        core: Companion,
        vehicle_url: str,
        peers: list[tuple[str, int]],
        listen: tuple[str, int] | None = None,
        peer_fd: int | None = None,
        monitor: tuple[str, int] | None = None,
        log_dir: Path | None = None,
        echo: Callable[[str], None] | None = None,
        monitor_period_ms: int = 0,
        loop: UdpLoop | None = None,
    ) -> None:
        """`loop`: a loop shared with other apps in one process (companion/host.py), which then serves this app
        (`run` is the host's; `close` takes only this app's sockets off it); None: its own."""
        self.core = core
        signer, stamp_file = core.codec.signer, core.cfg.signing_stamp_file
        self.signing = SigningClocks([(signer, Path(stamp_file))] if signer and stamp_file else [])
        self.echo = echo  # where the one-line event log goes (None: quiet)
        self._echoed = 0
        kind, host, port = parse_url(vehicle_url)
        if kind == "udpin":
            self.vsock = bind_udp(host, port, what="vehicle link")
            self.vehicle_addr: Any = None  # learnt from the first datagram
        else:
            self.vsock = bind_udp("127.0.0.1" if host in ("127.0.0.1", "localhost") else "", 0, what="vehicle link")
            self.vehicle_addr = (host, port)
        if listen or peer_fd is not None:
            lh, lp = listen or ("127.0.0.1", 0)
            self.psock: socket.socket | None = bind_udp(lh, lp, what="peer link", fd=peer_fd)
        else:
            self.psock = None
        self.peer_addrs = peers
        self.monitor = monitor
        self.shared_loop = loop is not None
        self.loop = loop if loop is not None else UdpLoop()
        self.pending = True  # a datagram came in since the last service pass (the host serves only what is due)
        if self.psock:  # peers first: their distances for this tick are usually already queued
            self.loop.add(self.psock, self._on_peer_datagram, priority=0)
        self.loop.add(self.vsock, self._on_vehicle_datagram, priority=1)
        if self.psock:
            core.peer_link.claims.own_addr = self.psock.getsockname()
        # the addresses we were given speak for their ids before any other (a forged frame that came first)
        core.peer_link.claims.expected = {_resolved(a) for a in peers}
        if self.vehicle_addr is not None:
            core.vehicle_claims.expected = {_resolved(self.vehicle_addr)}
        self.refused: str | None = None  # a duplicate system id before the flight: the one-line error (exit 2)
        vid = core.cfg.vehicle_id
        self.vlog = TlogWriter(log_dir / f"companion_v{vid}_vehicle.tlog") if log_dir else None
        self.plog = TlogWriter(log_dir / f"companion_v{vid}_peers.tlog") if log_dir else None
        self.mlog = TlogWriter(log_dir / f"companion_v{vid}_monitor.tlog") if log_dir else None
        self.prof = tickprof.from_env(f"companion_v{vid}")  # per-tick stamps for bench/run.py; None unless asked
        self._poll_t = 0.0
        self._monitor_events: list[bytes] = []  # monitor frames not sent yet (see _monitor_due)
        self._monitor_values: dict[str, bytes] = {}
        self.monitor_period_ms = monitor_period_ms  # 0: every monitor frame as it comes (see _monitor_due)
        self._monitor_sent_ms = -monitor_period_ms

    def stop(self, *_: Any) -> None:
        if not self.shared_loop:
            self.loop.stop()

    def ports(self) -> dict:
        """The bound local ports (vehicle link, peer link), e.g. for a caller that asked for port 0."""
        return {"vehicle": self.vsock.getsockname()[1], "peers": self.psock.getsockname()[1] if self.psock else None}

    def summary(self) -> str:
        """One line of counters: what was dropped, by reason, on each link."""
        c = self.core
        vehicle = dict(c.codec.dropped)
        held = ",".join(str(i) for i in sorted(c.peers.values)) or "none"
        dup = c.vehicle_claims.dropped + c.peer_link.claims.dropped
        return (f"companion v{c.cfg.vehicle_id}: phase {c.phase}; dropped on the links {vehicle or 'nothing'}; "
                f"duplicate-id frames dropped {dict(dup) or 'none'}; "
                f"peer heartbeats {dict(sorted(c.peer_link.heartbeats.items())) or 'none'}; "
                f"message intervals {_results(c.interval_acks)}; "
                f"peer values rejected {dict(c.peers.dropped) or 'none'}; peers held {held}")

    def _on_vehicle_datagram(self, data: bytes, addr: Any, now_s: float) -> None:
        self.pending = True
        used = self.core.on_vehicle_datagram(data, now_s, addr)
        if self.prof:
            self.prof.mark("tel_rx", self.core.tel.stamp_ms, now_s)
        if used and self.vehicle_addr != addr:
            self.vehicle_addr = addr  # udpin: answer whoever the vehicle is
        if self.vlog and used:
            self.vlog.write_all(used)

    def _on_peer_datagram(self, data: bytes, addr: Any, now_s: float) -> None:
        self.pending = True
        self.core.on_peer_datagram(data, addr, now_s)
        if self.plog:
            self.plog.write_all(split_frames(data))

    def _send(self, out: list[tuple[str, bytes]]) -> None:
        """Every frame for one destination in one datagram (one sendto per destination and poll), then logged."""
        if not out:
            return
        # the distance first (a peer computes its setpoint from it), then the setpoint (the simulator steps on it),
        # the monitor last (it is logged and thinned first, and nobody waits for it)
        by_dest: dict[str, list[bytes]] = {"peers": [], "vehicle": [], "monitor": []}
        for dest, frame in out:
            by_dest[dest].append(frame)
        for dest, frames in by_dest.items():
            if not frames:
                continue
            if dest == "vehicle":
                if self.vehicle_addr is None:
                    continue
                targets = [self.vehicle_addr]
                sock = self.vsock
                log = self.vlog
            elif dest == "monitor":
                if self.mlog:
                    self.mlog.write_all(frames)  # the log keeps every frame; the monitor gets the newest
                frames = self._monitor_due(frames)
                if not frames or not self.monitor:
                    continue
                targets, sock, log = [self.monitor], self.psock or self.vsock, None
            else:
                targets = self.peer_addrs
                sock = self.psock or self.vsock
                log = self.plog
            data = frames[0] if len(frames) == 1 else b"".join(frames)
            if self.prof:  # handed to the kernel now (after sendto the receiver may run on our core)
                self._stamp_sent(dest, frames)
            for a in targets:
                try:
                    sock.sendto(data, a)
                except OSError:
                    pass
            if log:
                log.write_all(frames)

    def _monitor_due(self, frames: list[bytes]) -> list[bytes]:
        """What goes to the monitor now: with a `monitor_period_ms`, every event (STATUSTEXT) at once, distances
        and gains at most every that much vehicle time, the newest of each name only (the launcher wants
        progress, not every tick: two datagrams per companion per tick cost it a core at N = 10); else all."""
        if not self.monitor_period_ms:
            return frames
        for f in frames:
            nvf = named_value_float(f)
            if nvf is None:
                self._monitor_events.append(f)
            else:
                self._monitor_values[nvf[0]] = f
        now_ms = self.core.tel.stamp_ms
        if not self._monitor_events and 0 <= now_ms - self._monitor_sent_ms < self.monitor_period_ms:
            return []
        self._monitor_sent_ms = now_ms
        out = self._monitor_events + list(self._monitor_values.values())
        self._monitor_events, self._monitor_values = [], {}
        return out

    def _stamp_sent(self, dest: str, frames: list[bytes]) -> None:
        """Profiling: when this tick's distance and setpoint went out (the tick's poll began at `_poll_t`)."""
        assert self.prof is not None
        tick = self.core.tel.stamp_ms
        if dest == "peers":
            self.prof.mark("dist_sent", tick)
        elif dest == "vehicle" and any(wire.msg_id(f) == MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET for f in frames):
            self.prof.mark("sp_sent", tick)
            self.prof.mark("ready", tick, self._poll_t)

    def run(self) -> None:
        """Serve until `stop()` is called (SIGINT/SIGTERM when installed)."""
        # what start-up built (modules, the dialect's classes, the mission) lives as long as the process: out of
        # the cyclic collector's way, so its full passes walk only what the flight allocates
        gc.freeze()
        try:
            self.loop.run(self._service)
        finally:
            self.close()

    def _service(self, now_s: float) -> float:
        """Run what the core has due, send it, log events; the wall time the core next wants to run."""
        self.pending = False
        if self.prof:
            self._poll_t = tickprof.now()
        self._send(self.core.poll(now_s))
        refusal = self.core.refusal
        if refusal is not None:  # two systems with one id before the flight: refuse to start
            self.refused = refusal
            self.stop()  # a hosted app: its host sees `refused` and takes it off the loop
        if len(self.core.events) > self._echoed:
            if self.echo:
                self._echo_events()
            # printed (or not asked for): kept no longer, or peers that come and go would keep every event of a
            # long flight in memory (bench/soak.py: 34 000 per companion in an hour, 5.5 MiB)
            self.core.events.clear()
            self._echoed = 0
        self.signing.tick(now_s)
        # no flush here: the tlog writers' background flusher bounds what a kill can lose (50 ms)
        return self.core.next_wake(now_s)

    def _echo_events(self) -> None:
        """One line per new core event, stamped with vehicle time."""
        assert self.echo is not None
        vid = self.core.cfg.vehicle_id
        for t_s, text in self.core.events[self._echoed:]:
            stamp = f"t={t_s:8.3f} s" if t_s >= 0 else "t=       - "
            self.echo(f"{stamp}  v{vid} {text.text if isinstance(text, Phase) else text}")
        self._echoed = len(self.core.events)

    def close(self) -> None:
        if self.shared_loop:
            for s in (self.vsock, self.psock):
                if s:
                    self.loop.remove(s)
        else:
            self.loop.close()
        if self.prof:
            self.prof.dump()
            self.prof = None
        self.signing.save()
        for lg in (self.vlog, self.plog, self.mlog):
            if lg:
                lg.close()
        for s in (self.vsock, self.psock):
            if s:
                s.close()


def _resolved(addr: tuple[str, int]) -> tuple[str, int]:
    """(host, port) with the host as the address recvfrom reports (e.g. localhost -> 127.0.0.1)."""
    try:
        return socket.gethostbyname(addr[0]), addr[1]
    except OSError:
        return addr


def _results(acks: dict[int, int]) -> str:
    """MAV_RESULT counts as 'ACCEPTED x5' (or 'not answered')."""
    names = MAV.enums["MAV_RESULT"]
    return ", ".join(f"{names[r].name.removeprefix('MAV_RESULT_') if r in names else r} x{n}"
                     for r, n in sorted(acks.items())) or "not answered"


def install_signals(app: CompanionApp) -> None:
    signal.signal(signal.SIGINT, app.stop)
    signal.signal(signal.SIGTERM, app.stop)
