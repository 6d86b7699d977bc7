"""Seeded network impairment (loss, delay, jitter, duplication, reordering) and the UDP hub relay that applies it.

`Impairer` is sans-IO: `submit(datagram, now)` then `due(now)`. Its clock is whatever the caller passes: wall
seconds in real time, or simulation seconds in lockstep and batch runs (so a 100 ms delay is 100 ms of
simulated time however fast the run goes). The relay is a hub for the peer link: every companion sends its
distance to the hub, which forwards it to every other companion through an independent seeded impairment per
(sender, receiver) pair.
"""

from __future__ import annotations

import heapq
import math
import random
import re
import socket
import threading
import time
from dataclasses import dataclass, fields

from companion.link import frame as wire
from companion.link.codec import MAV
from companion.link.udp import UdpLoop, bind_udp

_UNITS = {"ms": 1e-3, "s": 1.0, "us": 1e-6}


@dataclass(frozen=True)
class Impairment:
    """What a link does to datagrams; probabilities in [0, 1], times in seconds."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0  # probability that a datagram is held back by an extra delay + jitter
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1], got {v}")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not 0.0 <= v <= 60.0:
                raise ValueError(f"{name}: must be in [0, 60] s, got {v}")

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) for f in fields(self) if f.name != "seed")


def parse_impairment(text: str) -> tuple[str, Impairment]:
    """'peers:loss=0.2,delay=50ms,jitter=5ms,dup=0.01,reorder=0.05,seed=3' -> ('peers', Impairment(...))."""
    link, sep, rest = text.partition(":")
    if not sep or link not in ("peers", "vehicle"):
        raise ValueError(f"--impair {text!r}: expected LINK:key=value,... with LINK 'peers' or 'vehicle'")
    kw: dict = {}
    keys = {"loss": "loss", "delay": "delay_s", "jitter": "jitter_s", "dup": "duplicate", "duplicate": "duplicate",
            "reorder": "reorder", "seed": "seed"}
    for part in filter(None, rest.split(",")):
        k, eq, v = part.partition("=")
        if not eq or k not in keys:
            raise ValueError(f"--impair {text!r}: unknown setting {part!r} (use {', '.join(sorted(keys))})")
        if keys[k] in ("delay_s", "jitter_s"):
            m = re.fullmatch(r"([0-9.]+)(ms|s|us)?", v)
            if not m:
                raise ValueError(f"--impair {text!r}: {k} wants a time like 50ms, got {v!r}")
            kw[keys[k]] = float(m.group(1)) * _UNITS[m.group(2) or "s"]
        elif keys[k] == "seed":
            kw["seed"] = int(v)
        else:
            try:
                kw[keys[k]] = float(v)
            except ValueError:
                raise ValueError(f"--impair {text!r}: {k} wants a number, got {v!r}") from None
    try:
        return link, Impairment(**kw)
    except ValueError as exc:
        raise ValueError(f"--impair {text!r}: {exc}") from None


class Impairer:
    """One direction of one link: decides each datagram's fate with its own seeded generator."""

    def __init__(self, spec: Impairment, stream: int = 0) -> None:
        self.spec = spec
        self.rng = random.Random(spec.seed * 1_000_003 + stream)
        self._queue: list[tuple[float, int, bytes]] = []
        self._n = 0
        self.submitted = 0
        self.dropped = 0
        self.duplicated = 0

    def submit(self, data: bytes, now: float) -> None:
        s = self.spec
        rng = self.rng
        self.submitted += 1
        if s.loss and rng.random() < s.loss:
            self.dropped += 1
            return
        copies = 2 if s.duplicate and rng.random() < s.duplicate else 1
        self.duplicated += copies - 1
        for _ in range(copies):
            t = now + s.delay_s + (rng.uniform(0.0, s.jitter_s) if s.jitter_s else 0.0)
            if s.reorder and rng.random() < s.reorder:
                t += s.delay_s + s.jitter_s + 0.02
            self._n += 1
            heapq.heappush(self._queue, (t, self._n, data))

    def due(self, now: float) -> list[bytes]:
        out = []
        q = self._queue
        while q and q[0][0] <= now:
            out.append(heapq.heappop(q)[2])
        return out

    def next_due(self) -> float:
        return self._queue[0][0] if self._queue else float("inf")


def link_counts(impairers: list[Impairer]) -> dict[str, int]:
    """What a set of impaired directions did, summed: for metrics.json (proof that the impairment ran)."""
    return {"submitted": sum(i.submitted for i in impairers), "dropped": sum(i.dropped for i in impairers),
            "duplicated": sum(i.duplicated for i in impairers)}


def _stamp_s(frame: bytes) -> float | None:
    """time_boot_ms of a distance (NAMED_VALUE_FLOAT) frame, in seconds; None for anything else."""
    if wire.is_v2(frame) and wire.msg_id(frame) == MAV.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
        return wire.first_u32(frame) / 1000.0
    return None


class PeerHub:
    """UDP hub for the peer link: forwards every companion's datagrams to all the others, impaired.

    Clock: in lockstep the newest distance stamp seen (simulation time), otherwise the wall clock. Runs the
    shells' UdpLoop in a thread of the launcher.
    """

    def __init__(self, spec: Impairment, members: dict[int, tuple[str, int]], lockstep: bool) -> None:
        self.spec = spec
        self.members = members
        self.lockstep = lockstep
        self.sock = bind_udp(what="peer hub")
        self.port = self.sock.getsockname()[1]
        ids = sorted(members)
        self.links = {(a, b): Impairer(spec, 1000 * a + b) for a in ids for b in ids if a != b}
        self._clock = 0.0
        self.loop = UdpLoop()
        self.loop.add(self.sock, self._on_datagram)
        self._thread = threading.Thread(target=self.loop.run, args=(self._service,), name="peer-hub", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self.loop.stop()
        self._thread.join(timeout=2)
        self.loop.close()
        self.sock.close()

    def _now(self) -> float:
        return self._clock if self.lockstep else time.monotonic()

    def _on_datagram(self, data: bytes, _addr: object, _now_wall: float) -> None:
        if not wire.is_v2(data):
            return
        sender = wire.sender(data)[0]
        stamp = _stamp_s(data)
        if stamp is not None and stamp > self._clock:
            self._clock = stamp
        for (a, _), lk in self.links.items():
            if a == sender:
                lk.submit(data, self._now())

    def _service(self, _now_wall: float) -> float:
        """Forward what is due; wake again when the next datagram is (wall clock), or poll (lockstep)."""
        now = self._now()
        for (_, b), lk in self.links.items():
            for d in lk.due(now):
                try:
                    self.sock.sendto(d, self.members[b])
                except OSError:
                    pass
        if self.lockstep:  # simulation time moves only with the next distance: wait for datagrams
            return math.inf
        nxt = min((lk.next_due() for lk in self.links.values()), default=math.inf)
        return time.monotonic() + max(0.0, nxt - now)


class VehicleLinkRelay:
    """Impairs every companion <-> vehicle link: companion i talks to `front_ports[i]`, the relay talks to the
    vehicle from its own socket, and each direction has its own seeded Impairer. Wall-clock time."""

    def __init__(self, spec: Impairment, vehicle_addrs: list[tuple[str, int]]) -> None:
        self.spec = spec
        self.vehicles = vehicle_addrs
        self.front: list[socket.socket] = []
        self.back: list[socket.socket] = []
        for _ in vehicle_addrs:
            for group in (self.front, self.back):
                group.append(bind_udp(what="vehicle-link relay"))
        self.front_ports = [s.getsockname()[1] for s in self.front]
        n = len(vehicle_addrs)
        self.up = [Impairer(spec, 2 * i) for i in range(n)]  # companion -> vehicle
        self.down = [Impairer(spec, 2 * i + 1) for i in range(n)]  # vehicle -> companion
        self.companion: list[tuple[str, int] | None] = [None] * n
        self.loop = UdpLoop()
        for i in range(n):
            self.loop.add(self.front[i], lambda d, addr, now, i=i: self._from_companion(i, d, addr, now))
            self.loop.add(self.back[i], lambda d, addr, now, i=i: self.down[i].submit(d, now))
        self._thread = threading.Thread(target=self.loop.run, args=(self._service,), name="vehicle-relay",
                                        daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self.loop.stop()
        self._thread.join(timeout=2)
        self.loop.close()
        for s in self.front + self.back:
            s.close()

    def _from_companion(self, i: int, data: bytes, addr: tuple[str, int], now: float) -> None:
        self.companion[i] = addr
        self.up[i].submit(data, now)

    def _service(self, now: float) -> float:
        """Forward what is due both ways; wake when the next datagram is."""
        for i in range(len(self.vehicles)):
            for d in self.up[i].due(now):
                try:
                    self.back[i].sendto(d, self.vehicles[i])
                except OSError:
                    pass
            dest = self.companion[i]
            for d in self.down[i].due(now):
                if dest is not None:
                    try:
                        self.front[i].sendto(d, dest)
                    except OSError:
                        pass
        return min(lk.next_due() for lk in self.up + self.down)
