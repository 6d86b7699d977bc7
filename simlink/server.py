"""UDP shell around `World`: one socket per vehicle (sends from and receives on it, PX4 SITL style).

Telemetry goes to the configured companion port, the optional ground-station port, and every address that has
sent this vehicle a valid MAVLink frame in the last `peer_ttl_s` seconds. Blocking sockets + `selectors`: a
UDP round trip costs ~30 us this way against ~75-150 us with asyncio (docs/architecture.md).

Logs (`log_dir`): `sitl_v{id}.tlog`, the vehicle's end of its link; for a vehicle with weather (wind, drag or
sensor errors) also `sitl_v{id}_truth.tlog`, the ground truth per telemetry sample (true ATTITUDE and
LOCAL_POSITION_NED, DEBUG_VECT "wind_ned"; simlink/endpoint/telemetry.py), which the metrics read instead of the link's
estimate. Without weather the link carries the exact state, so the link's log is the truth and no other is kept.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

from companion.link import frame as wire
from companion.link import tickprof
from companion.link.codec import MAV
from companion.link.keys import SigningClocks
from companion.link.tlog import TlogWriter
from companion.link.udp import UdpLoop, bind_udp
from simlink.radio import Radio
from simlink.world import World

RADIO_STATS = "radio.json"  # in the log directory: the radio's counters, written when the simulator stops

SET_ATTITUDE_TARGET = MAV.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET


class SitlServer:
    """Runs a World over UDP until stopped."""

    def __init__(
        self,
        world: World,
        host: str = "127.0.0.1",
        local_ports: list[int] | None = None,
        companion_ports: list[int | None] | None = None,
        gcs_port: int | None = None,
        log_dir: Path | None = None,
        peer_ttl_s: float = 10.0,
        radio: Radio | None = None,
        radio_port: int = 0,
        fds: list[int] | None = None,
        radio_fd: int | None = None,
    ) -> None:
        n = len(world.vehicles)
        self.world = world
        self.host = host
        self.peer_ttl_s = peer_ttl_s
        local_ports = local_ports or [0] * n
        # `fds`: sockets a launcher bound and handed over (inherited), so it knew every port before we started
        self.socks = [bind_udp(host, local_ports[i], f"vehicle {i + 1}", fd=fds[i] if fds else None)
                      for i in range(n)]
        self.ports = [s.getsockname()[1] for s in self.socks]
        cps = companion_ports or [None] * n
        self.fixed_targets: list[list[tuple[str, int]]] = []
        for i in range(n):
            t = []
            if cps[i]:
                t.append((host, cps[i]))
            if gcs_port:
                t.append((host, gcs_port))
            self.fixed_targets.append(t)
        self.peers: list[dict[Any, float]] = [{} for _ in range(n)]
        self.loop = UdpLoop(burst=256)
        for i, s in enumerate(self.socks):
            self.loop.add(s, lambda data, addr, now, i=i: self._receive(i, data, addr, now))
        self.radio = radio  # the companions' peer medium (simlink/radio.py), on its own socket
        self.radio_sock = bind_udp(host, radio_port, "peer radio", fd=radio_fd) if radio is not None else None
        if self.radio_sock is not None:
            self.loop.add(self.radio_sock, self._on_radio_datagram, priority=-1)
        self.log_dir = log_dir
        self.logs = ([TlogWriter(log_dir / f"sitl_v{v.cfg.system_id}.tlog") for v in world.vehicles]
                     if log_dir else None)  # named by system id, as the README and every reader expect
        self.truth_logs: list[tuple[int, TlogWriter]] = []
        if log_dir:
            for i, v in enumerate(world.vehicles):
                if v.cfg.weather:
                    v.telemetry.record_truth = True
                    self.truth_logs.append((i, TlogWriter(log_dir / f"sitl_v{v.cfg.system_id}_truth.tlog")))
        self.signing = SigningClocks([(v.codec.signer, Path(v.cfg.signing_stamp_file)) for v in world.vehicles
                                      if v.codec.signer and v.cfg.signing_stamp_file])
        self.send_errors = 0
        self.refused: str | None = None  # a duplicate system id before any vehicle armed: the error line
        self.prof = tickprof.from_env("sitl")  # per-tick stamps for bench/run.py; None unless asked
        self._sysids = [v.cfg.system_id for v in world.vehicles]
        self._to_greet: set[tuple[int, Any]] = set()  # (vehicle, new address) owed a HEARTBEAT (see _greet)
        self._sent_at: dict[int, float] = {}  # profiling: when each vehicle's newest datagram went out
        if world.clock.mode == "realtime":  # the vehicles' UTC: the wall clock's now (whole ms) + simulation time
            epoch_us = round(time.time() * 1000) * 1000
            for v in world.vehicles:
                v.telemetry.utc_epoch_us = epoch_us
        if self.radio is not None and world.vehicles:  # the radio reads the distances' UTC stamps as ticks
            self.radio.epoch_utc_ms = world.vehicles[0].telemetry.utc_epoch_us // 1000

    def describe(self) -> dict:
        """Bound ports and targets, e.g. for a launcher that used ephemeral ports."""
        return {
            "utc_epoch_us": self.world.vehicles[0].telemetry.utc_epoch_us if self.world.vehicles else None,
            "vehicles": [
                {
                    "system_id": v.cfg.system_id,
                    "port": self.ports[i],
                    "targets": [list(t) for t in self.fixed_targets[i]],
                }
                for i, v in enumerate(self.world.vehicles)
            ]
        } | ({"radio": {"port": self.radio_sock.getsockname()[1],
                        "members": {str(i): list(a) for i, a in self.radio.members.items()}}}
             if self.radio is not None and self.radio_sock is not None else {})

    def stop(self, *_: Any) -> None:
        self.loop.stop()

    def _send(self, i: int, data: bytes, addr: Any, now: float) -> None:
        if addr is None:
            peers = self.peers[i]
            for a in [a for a, t in peers.items() if now - t > self.peer_ttl_s]:
                del peers[a]
            targets = list(dict.fromkeys(self.fixed_targets[i] + list(peers)))
        else:
            targets = [addr]
        if self.prof:  # handed to the kernel now (after sendto the receiver may already run on our core)
            self._sent_at[i] = tickprof.now()
        for a in targets:
            try:
                self.socks[i].sendto(data, a)
            except OSError:
                self.send_errors += 1  # e.g. ECONNREFUSED from a closed port: never fatal
        if self.logs:
            _log_frames(self.logs[i], data)

    def _receive(self, i: int, data: bytes, addr: Any, now: float) -> None:
        claims = self.world.vehicles[i].claims
        known, transient = len(claims.conflicts), len(claims.transients)
        msgs = self.world.on_datagram(i, data, addr, now)
        for line in claims.conflicts[known:]:  # two live senders with one system id (companion.link.claims)
            if not any(v.ever_armed for v in self.world.vehicles):
                self.refused = self.refused or line  # before the flight: refuse to go on (exit 2)
                self.loop.stop()
            print(f"simulator: {line}", file=sys.stderr, flush=True)
        for line in claims.transients[transient:]:  # a burst from another address: logged, nothing else
            print(f"simulator: transient sender: {line}", file=sys.stderr, flush=True)
        if msgs:
            peers = self.peers[i]
            if addr not in peers:
                if len(peers) >= 16:
                    del peers[min(peers, key=peers.__getitem__)]
                self._to_greet.add((i, addr))
            peers[addr] = now  # a valid frame: this address gets the vehicle's telemetry from now on
            if self.logs:
                for m in msgs:
                    self.logs[i].write(bytes(m.get_msgbuf()))
            if self.prof:
                for m in msgs:
                    if m.get_msgId() == SET_ATTITUDE_TARGET:
                        self.prof.mark(f"sp_rx:{self._sysids[i]}", m.time_boot_ms, now)

    def _on_radio_datagram(self, data: bytes, addr: Any, now: float) -> None:
        assert self.radio is not None
        self.radio.on_datagram(data, addr, self.world.tick_ms, self.world.time_s, now)

    def _radio_service(self, now: float) -> float | None:
        """Send what the radio releases; the wall time its bound expires."""
        assert self.radio is not None and self.radio_sock is not None
        for addr, data in self.radio.service(self.world.tick_ms, self.world.time_s, now):
            try:
                self.radio_sock.sendto(data, addr)
            except OSError:
                self.send_errors += 1
        return self.radio.next_wake()

    def _greet(self, sent: set[int], now: float) -> None:
        """A new address gets one HEARTBEAT right after its vehicle's next telemetry (so the client knows the
        vehicle's time when it connects), instead of waiting up to a second for the 1 Hz one (our companion and
        MAVSDK wait for a HEARTBEAT). Unsigned links only: on a signed one a frame packed now could overtake
        frames already stamped, and receivers drop stamps that go backwards."""
        for i, addr in [g for g in self._to_greet if g[0] in sent]:
            self._to_greet.discard((i, addr))
            v = self.world.vehicles[i]
            if v.codec.signer is None:
                self._send(i, v.telemetry.heartbeat(v), addr, now)

    def run(self, duration_s: float | None = None) -> None:
        """Serve until `stop()` (or SIGINT/SIGTERM when installed) or `duration_s` of wall time."""
        try:
            self.loop.run(self._service, duration_s)
        finally:
            self.close()

    def _service(self, now: float) -> float:
        self.signing.tick(now)
        radio_wake = self._radio_service(now) if self.radio is not None else None
        ticks = self.world.ticks
        out, wake = self.world.service(now)
        for i, data, addr in out:
            self._send(i, data, addr, now)
        if self._to_greet:
            self._greet({i for i, _, addr in out if addr is None}, now)
        if self.prof and self.world.ticks != ticks:  # a step: each vehicle's last datagram was its telemetry
            for i, t in self._sent_at.items():
                self.prof.mark(f"tel_sent:{self._sysids[i]}", self.world.tick_ms, t)
        for i, log in self.truth_logs:
            log.write_all(self.world.vehicles[i].take_truth())
        return wake if radio_wake is None else min(wake, radio_wake)

    def close(self) -> None:
        self.loop.close()
        if self.prof:
            self.prof.dump()
            self.prof = None
        self.signing.save()
        if self.logs:
            for lg in self.logs:
                lg.close()
            self.logs = None
        for _, lg in self.truth_logs:
            lg.close()
        self.truth_logs = []
        for s in self.socks:
            s.close()
        if self.radio_sock is not None:
            self.radio_sock.close()
            self.radio_sock = None
            if self.log_dir and self.radio is not None:
                (self.log_dir / RADIO_STATS).write_text(json.dumps(radio_stats(self.radio)))


def radio_stats(radio: Radio) -> dict:
    """The radio's counters, and what its impairment did (summed over the pairs), for the launcher's metrics."""
    links = list((radio.links or {}).values())
    return {"counts": dict(radio.counts),
            "impairment": {k: sum(getattr(lk, k, 0) for lk in links) for k in ("submitted", "dropped", "duplicated")}
            if links else None}


def _log_frames(log: TlogWriter, data: bytes) -> None:
    """Record each frame of a datagram we built ourselves."""
    log.write_all(wire.split(data))


def serve_forever(server: SitlServer, ports_file: Path | None = None) -> int:
    """Install signal handlers, announce ports, run; returns the exit code."""
    signal.signal(signal.SIGINT, server.stop)
    signal.signal(signal.SIGTERM, server.stop)
    info = server.describe()
    if ports_file:
        tmp = ports_file.with_suffix(".tmp")
        tmp.write_text(json.dumps(info))
        tmp.replace(ports_file)
    for v in info["vehicles"]:
        tgt = ", ".join(f"{h}:{p}" for h, p in v["targets"]) or "(replies only)"
        print(f"vehicle sysid {v['system_id']}: udp 127.0.0.1:{v['port']} -> {tgt}", flush=True)
    server.run()
    if server.refused:
        print(f"error: {server.refused}", file=sys.stderr, flush=True)
        return 2
    for v in server.world.vehicles:
        dropped = (dict(v.dropped) | {f"link:{k}": n for k, n in v.codec.dropped.items() if n}
                   | {f"duplicate_id:{k}": n for k, n in v.claims.dropped.items() if n})
        print(f"vehicle sysid {v.cfg.system_id}: {v.mode_name}, {'armed' if v.armed else 'disarmed'}; "
              f"dropped {dropped or 'nothing'}", file=sys.stderr, flush=True)
    print("simulator stopped", file=sys.stderr, flush=True)
    return 0
