"""In-process batch mode: the same sans-IO cores as `rendezvous run` (World + one Companion per UAV), wired in
memory instead of over UDP. Same messages, same lockstep rule, no sockets or processes: for sweeps and tests.

A synthetic wall clock drives the cores; it only advances when nobody has anything to do, so heartbeats and
command retries happen as in a real run but never cost real time.
"""

from __future__ import annotations

import math
import time

from companion.autopilot import Companion
from simlink.vehicle import VehicleCore
from simlink.world import ClockConfig, World

from . import metrics as mx
from .build import companion_config, vehicle_configs
from .impair import Impairer, Impairment
from .spec import Mission


class Batch:
    """One mission flown in memory; `run()` returns metrics like `rendezvous run` writes."""

    def __init__(self, m: Mission, *, protocol: bool = True, drop_peer: int | None = None,
                 drop_after_s: float = math.inf, peer_impairment: Impairment | None = None) -> None:
        self.m = m
        self.protocol = protocol
        self.vehicles = [VehicleCore(c) for c in vehicle_configs(m)]
        self.world = World(self.vehicles, ClockConfig(mode="lockstep", period_s=1.0 / m.rates.control_hz,
                                                      expect=len(self.vehicles)))
        self.companions = [Companion(companion_config(m, v.id, protocol=protocol, lockstep=True))
                           for v in m.vehicles]
        self.index = {v.id: i for i, v in enumerate(m.vehicles)}
        self.traces = {v.id: mx.Trace() for v in m.vehicles}
        self.drop_peer = drop_peer  # a companion that falls silent (stops everything) at drop_after_s
        self.drop_after_s = drop_after_s
        self.wall = 0.0
        n = len(m.vehicles)
        imp = peer_impairment if peer_impairment is not None and peer_impairment.active else None
        self.links = {(a, b): Impairer(imp, 1000 * a + b) for a in range(n) for b in range(n) if a != b} if imp else {}

    def _alive(self, i: int) -> bool:
        return not (self.drop_peer == self.m.vehicles[i].id and self.world.time_s >= self.drop_after_s)

    def _record(self) -> None:
        t = self.world.time_s
        gx, gy = self.m.goal_xy_m
        for v, vs in zip(self.m.vehicles, self.vehicles):
            s = vs.state
            tr = self.traces[v.id]
            if tr.t_s and t <= tr.t_s[-1]:
                continue
            tr.t_s.append(round(t * 1000) / 1000.0)
            tr.pos_m.append((s[8], s[10], s[6]))
            tr.rho_m.append(math.hypot(s[8] - gx, s[10] - gy))
            tr.tilt_t_s.append(tr.t_s[-1])
            tr.tilt_deg.append(mx.tilt_deg(s[0], s[2]))
            sp = vs.setpoint
            tr.limit_t_s.append(tr.t_s[-1])
            tr.at_limit.append(max(abs(sp.phi_rad), abs(sp.theta_rad)) >= mx.TILT_LIMIT_RAD - 1e-4)

    def _route(self, i: int, out) -> bool:
        busy = False
        for dest, frame in out:
            busy = True
            if dest == "vehicle":
                self.world.on_datagram(i, frame, ("companion", i), self.wall)
            elif dest == "peers":
                for j, c in enumerate(self.companions):
                    if j == i:
                        continue
                    if self.links:  # impaired peer link: delays run in simulation time
                        self.links[(i, j)].submit(frame, self.world.time_s)
                    elif self._alive(j):
                        c.on_peer_datagram(frame)
            elif dest == "monitor" and frame[7] == 251:  # NAMED_VALUE_FLOAT: keep K_r for the plots
                c = self.companions[i]
                if c.phase in ("FLYING", "ARRIVED"):
                    tr = self.traces[self.m.vehicles[i].id]
                    tr.kr_t_s.append(c.tel.stamp_ms / 1000.0)
                    tr.kr.append(c.gain)
        return busy

    def run(self) -> dict:
        m = self.m
        t_end = m.start_s + m.time_limit_s
        smallest = min(m.radii_m)
        arrived: dict[int, float] = {}
        wall0 = time.perf_counter()
        n = len(self.companions)
        failures = [f"time limit of {m.time_limit_s:g} s (simulated) reached"]  # unless every UAV arrives
        while self.world.time_s < t_end:
            out, wake = self.world.service(self.wall)
            for i, data, _ in out:
                if self._alive(i):
                    self.companions[i].on_vehicle_datagram(data, self.wall)
            if any(data.startswith(b"\xfd") for _, data, _ in out):
                self._record()
            busy = False
            for (_, j), lk in self.links.items():
                for frame in lk.due(self.world.time_s):
                    if self._alive(j):
                        self.companions[j].on_peer_datagram(frame)
            for _ in range(3):  # distances out, then the control ticks that waited for them
                for i in range(n):
                    if self._alive(i):
                        busy |= self._route(i, self.companions[i].poll(self.wall))
            for vid, tr in self.traces.items():
                if vid not in arrived and tr.t_s and tr.t_s[-1] >= m.start_s and tr.rho_m[-1] < smallest:
                    arrived[vid] = tr.t_s[-1]
            if len(arrived) == n and self.world.time_s >= max(arrived.values()) + 0.5:
                failures = []
                break
            if not busy and not out:
                wakes = [wake] + [c.next_wake(self.wall) for c in self.companions]
                self.wall = max(self.wall + 1e-6, min(wakes))
        return mx.compute(self.traces, start_s=m.start_s, radii_m=m.radii_m, protocol=self.protocol, law=m.law,
                          clock="batch", mission=m.name, altitudes_m={v.id: v.altitude_m for v in m.vehicles},
                          wall_time_s=time.perf_counter() - wall0, failures=failures)
