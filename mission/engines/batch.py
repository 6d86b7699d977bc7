"""In-process batch mode: the same sans-IO cores as `rendezvous run` (World + one Companion per UAV), wired in
memory instead of over UDP. Same messages, same lockstep rule, no sockets or processes: for sweeps and tests.

A synthetic wall clock drives the cores; it only advances when nobody has anything to do, so heartbeats and
command retries happen as in a real run but never cost real time.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

from companion.arrival import ArrivalWatch
from companion.clock import unwrap_ms
from companion.core import Companion
from companion.link import frame as wire
from companion.link.codec import MAV, Codec, named_value_float
from mission.analysis import metrics as mx
from mission.net.impair import Impairment
from mission.net.memnet import MemoryNet
from mission.spec.build import companion_config
from mission.spec.schema import Mission
from mission.spec.simbuild import clock_config, vehicle_configs
from mission.stack.logtail import distances_estimated
from simlink.endpoint.vehicle import VehicleCore
from simlink.physics import dynamics as dyn
from simlink.world import World

BATCH_EPOCH_UTC_S = 1_767_225_600.0  # 2026-01-01 UTC: where the synthetic clock of signed batch runs starts


class Batch:
    """One mission flown in memory; `run()` returns metrics like `rendezvous run` writes."""

    def __init__(self, m: Mission, *, protocol: bool = True, drop_peer: int | None = None,
                 drop_after_s: float = math.inf, peer_impairment: Impairment | None = None,
                 record_velocity: bool = False) -> None:
        self.m = m
        self.protocol = protocol
        self.wall = 0.0
        clock = self.clock_utc
        self.vehicles = [VehicleCore(c, clock_utc=clock) for c in vehicle_configs(m)]
        # the mission's own clock bounds; batch is always lockstep (its wall clock is synthetic)
        self.world = World(self.vehicles, clock_config(replace(m, clock="lockstep"), expect=len(self.vehicles)))
        self.companions = [Companion(companion_config(m, v.id, protocol=protocol, lockstep=True), clock_utc=clock,
                                     session_id=v.id) for v in m.vehicles]
        self.index = {v.id: i for i, v in enumerate(m.vehicles)}
        self.traces = {v.id: mx.Trace() for v in m.vehicles}
        # `record_velocity` (mission/api.py's trajectories): each trace sample's true velocity, paper frame
        self.velocities: dict[int, list[tuple[float, float, float]]] | None = (
            {v.id: [] for v in m.vehicles} if record_velocity else None)
        self.drop_peer = drop_peer  # a companion that falls silent (stops everything) at drop_after_s
        self.drop_after_s = drop_after_s
        self.net = self._network(peer_impairment)

    def _network(self, peer_impairment: Impairment | None) -> MemoryNet:
        """Every link of the stack as endpoints of one in-memory network: vehicle i <-> companion i, companion
        i's peer socket <-> every other one (impaired per pair when asked), companion i -> the monitor."""
        net = MemoryNet()
        for i, c in enumerate(self.companions):
            net.attach(("vehicle", i), lambda d, _src, i=i: self.world.on_datagram(i, d, ("companion", i), self.wall))
            net.attach(("monitor", i), lambda d, _src, i=i: self._on_monitor(i, d))
            if self.drop_peer is None:  # the hot path: nobody ever falls silent
                net.attach(("companion", i), lambda d, _src, f=c.on_vehicle_datagram: f(d, self.wall))
                net.attach(("peer", i), lambda d, _src, f=c.on_peer_datagram: f(d))
            else:
                net.attach(("companion", i),
                           lambda d, _src, i=i, c=c: self._alive(i) and c.on_vehicle_datagram(d, self.wall))
                net.attach(("peer", i), lambda d, _src, i=i, c=c: self._alive(i) and c.on_peer_datagram(d))
        imp = peer_impairment if peer_impairment is not None and peer_impairment.active else None
        if imp:
            n = len(self.companions)
            for a in range(n):
                for b in range(n):
                    if a != b:
                        net.impair(("peer", a), ("peer", b), imp, 1000 * a + b)
        return net

    def clock_utc(self) -> float:
        """The synthetic UTC clock of the signing clocks: a fixed epoch plus the synthetic wall clock."""
        return BATCH_EPOCH_UTC_S + self.wall

    def _alive(self, i: int) -> bool:
        return not (self.drop_peer == self.m.vehicles[i].id and self.world.time_s >= self.drop_after_s)

    def _record(self) -> None:
        t = self.world.time_s
        gx, gy = self.m.goal_xy_m
        for v, vs in zip(self.m.vehicles, self.vehicles):
            tr = self.traces[v.id]
            if tr.t_s and t <= tr.t_s[-1]:
                continue
            x, y, z = dyn.position_m(vs.state)
            phi, theta, psi = dyn.euler_rad(vs.state)
            tr.t_s.append(round(t * 1000) / 1000.0)
            tr.pos_m.append((x, y, z))
            tr.rho_m.append(math.hypot(x - gx, y - gy))
            tr.tilt_t_s.append(tr.t_s[-1])
            tr.tilt_deg.append(mx.tilt_deg(phi, theta))
            tr.att_rpy.append((phi, -theta, -psi))  # as ATTITUDE carries it (NED/FRD)
            sp = vs.setpoint
            tr.limit_t_s.append(tr.t_s[-1])
            tr.at_limit.append(max(abs(sp.phi_rad), abs(sp.theta_rad)) >= mx.TILT_LIMIT_RAD - 1e-4)
            tr.sp_q.append(sp.q_wxyz)
            rec = vs.personality.motor_record  # the truth log's DEBUG_VECT "motors" of the stack
            if rec is not None:
                tr.motor_t_s.append(tr.t_s[-1])
                tr.motor.append((float(rec[0]), float(rec[1]), rec[2]))
            if self.velocities is not None:
                self.velocities[v.id].append(dyn.velocity_mps(vs.state))

    def _hover_param(self, i: int, data: bytes) -> None:
        for msg in Codec(255, 0).parse(data):
            if msg.get_msgId() == MAV.MAVLINK_MSG_ID_PARAM_VALUE and mx._param_name(msg) in mx.HOVER_PARAMS:
                self.traces[self.m.vehicles[i].id].hover_param = float(msg.param_value)

    def _on_monitor(self, i: int, frame: bytes) -> None:
        """K_r and the companion's own distance as the stack's monitor log records them, with their own stamp."""
        nvf = named_value_float(frame)
        if nvf is None:
            return
        tr = self.traces[self.m.vehicles[i].id]
        epoch = self.m.epoch_utc_ms  # stamped in UTC: as mission time, as metrics.add_gains reads the stack's
        t_ms = unwrap_ms(nvf[1], epoch + self.world.tick_ms) - epoch
        if nvf[0] == "kr":
            tr.kr_t_s.append(t_ms / 1000.0)
            tr.kr.append(nvf[2])
        elif nvf[0] == "rho":
            mx.add_estimate(tr, t_ms, nvf[2])
        elif nvf[0] == mx.HOVER_NAME:
            tr.hover_companion = nvf[2]
        else:
            mx.note_peer_event(tr, nvf[0], t_ms, nvf[2])

    def _route(self, i: int, out: list[tuple[str, bytes]]) -> bool:
        """Send what companion i's core returned over the in-memory links; True if there was anything."""
        now_sim = self.world.time_s
        for dest, frame in out:
            if dest == "vehicle":
                self.net.send(("companion", i), ("vehicle", i), frame, now_sim)
            elif dest == "peers":
                for j in range(len(self.companions)):
                    if j != i:
                        self.net.send(("peer", i), ("peer", j), frame, now_sim)
            else:
                self.net.send(("companion", i), ("monitor", i), frame, now_sim)
        return bool(out)

    def run(self) -> dict:
        m = self.m
        t_end = m.start_s + m.time_limit_s
        watch = ArrivalWatch(round(m.start_s * 1000), min(m.radii_m))
        wall0 = time.perf_counter()
        n = len(self.companions)
        failures = [f"time limit of {m.time_limit_s:g} s (simulated) reached"]  # unless every UAV arrives
        while self.world.time_s < t_end:
            out, wake = self.world.service(self.wall)
            for i, data, _ in out:
                self.net.send(("vehicle", i), ("companion", i), data, self.world.time_s)
                if b"_HOVER" in data:  # a hover command the vehicle reports (PARAM_VALUE), as the stack's log has it
                    self._hover_param(i, data)
            if any(wire.is_v2(data) for _, data, _ in out):
                self._record()
            busy = False
            self.net.deliver_due(self.world.time_s)
            for _ in range(3):  # distances out, then the control ticks that waited for them
                for i in range(n):
                    if self._alive(i):
                        busy |= self._route(i, self.companions[i].poll(self.wall))
            for vid, tr in self.traces.items():
                if tr.t_s:
                    watch.sample(vid, round(tr.t_s[-1] * 1000), tr.rho_m[-1])
            if watch.done(set(self.traces), self.world.tick_ms):
                failures = []
                break
            if not busy and not out:
                # a dropped companion is never polled again: its overdue wake would creep the clock by 1e-6 s
                # per pass through the simulator's whole lockstep timeout (2 M passes, 40 s of CPU)
                wakes = [wake] + [c.next_wake(self.wall) for i, c in enumerate(self.companions) if self._alive(i)]
                self.wall = max(self.wall + 1e-6, min(wakes))
        return mx.compute(self.traces, start_s=m.start_s, radii_m=m.radii_m, protocol=self.protocol, law=m.law,
                          clock="batch", mission=m.name, altitudes_m={v.id: v.altitude_m for v in m.vehicles},
                          wall_time_s=time.perf_counter() - wall0, failures=failures,
                          estimates=distances_estimated(m))
