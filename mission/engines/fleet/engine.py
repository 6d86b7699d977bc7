"""The fleet loop: every vehicle of every mission stepped together, one control tick at a time, with batch's
timing (mission/engines/batch.py, lockstep):

- the fleet begins at the mission start tick with every vehicle armed, at rest at its spawn pose, holding it
  (what batch's vehicles do from arming, ~0.12 s, to the start): the disturbance observer and the distance
  filter carry the state the hold left them in (at rest: no disturbance, ln(rho) constant);
- at tick k every companion measures its vehicle (the sensor model from the start on), filters its distance,
  and computes its gain from its peers' distances of the same tick k (batch's lockstep exchange: each waits for
  the peers' tick-k values; age 0), then its setpoint; the plant flies it over the control period;
- at the start tick the unicycle starts from the measured position with K held at 1 (no step, dK/dt 0);
- arrival and the end as batch's loop: the true horizontal distance of each tick, `companion.arrival`'s stop
  rule (every UAV inside the smallest radius, the last TAIL_MS ago) checked before the time limit
  (tick time >= start_s + time_limit_s); the traces (true state, the setpoint's tilt clip) go to
  `mission.metrics.compute`, so the metrics are batch's, key for key.

A mission that ends leaves the arrays (the others fly on without it).
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion.arrival import TAIL_MS
from companion.control import rendezvous as rv
from companion.control.filters import log_guarded
from companion.control.translation import attitude_thrust
from mission.analysis import metrics as mx
from mission.engines.fleet import laws as lw
from mission.engines.fleet.control import LogTrack, Observer, filter_rho, observe, thrust_axis
from mission.engines.fleet.plant import PHI, PSI, THETA, VX, VY, VZ, Plant, X, Y, Z, at_rest
from mission.engines.fleet.setup import FleetSetup, heading, logn, plant_params, select, translation, unicycle
from mission.engines.fleet.weather import FleetAir, FleetSensors
from mission.stack.logtail import distances_estimated


class Fleet:
    """Many missions in one set of arrays; `run()` returns one metrics dict per mission (batch's keys)."""

    def __init__(self, fs: FleetSetup) -> None:
        self.fs = fs
        cs = fs.companions
        n = len(cs)
        self.orig = np.arange(n)  # active column -> vehicle index in fs
        self.mission_of = np.repeat(np.arange(len(fs.missions)), fs.sizes)
        per = fs.per_vehicle
        spawn = np.array([v.spawn_pos_nwu_m for v in fs.vehicles], dtype=float).T
        self.plant = Plant(plant_params(fs), at_rest(spawn, np.array([v.spawn_yaw_rad for v in fs.vehicles])),
                           spawn[2] <= 0.0, fs.dt, fs.inner_every)
        (self.tr, self.model), self.uni, self.logn = translation(fs), unicycle(fs), logn(fs)
        self.goal = (per(lambda c: c.goal_xy_m[0]), per(lambda c: c.goal_xy_m[1]))
        self.alt = per(lambda c: c.altitude_m)
        self.psi_d = per(lambda c: c.psi_d_rad)
        self.heading = per(heading)
        self.filter_pole = per(lambda c: c.rho_filter_pole_radps)
        self.observer_pole = per(lambda c: c.translation.observer_pole_radps)
        self.protocol = per(lambda c: float(c.protocol)) > 0
        self.is_logn = np.array([c.law == "logn" for c in cs])
        self.kdot = np.array([c.law == "logn" and c.kdot and c.protocol for c in cs])
        self.r_min = per(lambda c: c.arrival_radius_m)
        self.air = FleetAir.of(fs)
        self.sensors = FleetSensors.of(fs)
        self.groups = lw.Groups(fs.sizes)
        self.arrived_ms = np.full(n, -1, dtype=np.int64)
        self.end_col = np.full(len(fs.missions), -1)
        self.t_end = np.array([m.start_s + m.time_limit_s for m in fs.missions])  # batch's loop bound
        self.failed = np.zeros(len(fs.missions), dtype=bool)
        # per tick from the start: x, y, z, tilt deg, at limit, the companion's own distance (float32, as monitored)
        self._traces = np.zeros((1024, 6, n))
        self.at_limit = np.zeros(n, dtype=bool)
        self._hold_state()

    # ------------------------------------------------------------------ state at the start
    def _hold_state(self) -> None:
        """The companions' state after holding at the spawn pose: the hold setpoint's thrust in the observer,
        ln(rho) in the filter (both as the hold left them, at rest)."""
        s = self.plant.s
        n = s.shape[1]
        zeros = np.zeros(n)
        *_, thrust = attitude_thrust((s[X], s[Y], s[Z]), (s[VX], s[VY], s[VZ]), s[PHI], s[THETA], (s[X], s[Y]),
                                     (zeros, zeros), (zeros, zeros), s[Z], self.psi_d, self.tr, self.model,
                                     (zeros, zeros, zeros), np)
        self.obs = Observer(np.zeros((3, n)), np.zeros((3, n)), thrust * self.model.max_thrust_n,
                            thrust_axis(s[PHI], s[THETA], s[PSI]))
        rho = np.hypot(s[X] - self.goal[0], s[Y] - self.goal[1])
        self.filt = LogTrack(log_guarded(rho, xp=np), zeros.copy())
        self.polar: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.gain = np.ones(n)
        self.rho_prev = rho

    # ------------------------------------------------------------------ one tick
    def _measure(self, k: int) -> np.ndarray:
        """What every companion receives at tick k: (12, N) in the plant's rows, the truth or the estimate."""
        return self.plant.s if self.sensors is None else self.sensors.measure(k, self.plant.s)

    def _gain(self, rho: np.ndarray, gam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """K_r of every vehicle from its mission's distances of this tick, and logn's disagreement."""
        e = lw.logn_disagreement(log_guarded(rho, self.logn.rho_min_m, np), self.groups)
        k = np.where(self.is_logn, rv.logn_gain_of(e, gam, self.logn, np), lw.paper_gain(rho, self.groups))
        return np.where(self.protocol, k, 1.0), e

    def _control_tick(self, first: bool) -> tuple[np.ndarray, ...]:
        s = self._meas
        pos, vel = (s[X], s[Y], s[Z]), (s[VX], s[VY], s[VZ])
        gx, gy = self.goal
        rho = np.hypot(pos[0] - gx, pos[1] - gy)
        h = self.fs.period_s
        filtered = self.filter_pole > 0.0
        if filtered.any():
            rho = np.where(filtered, filter_rho(self.filt, rho, h, np.where(filtered, self.filter_pole, 1.0)), rho)
        if first:
            self.polar = rv.unicycle_start(pos[0], pos[1], gx, gy, self.heading, np)
            gamma_prev = self.polar[1]
        else:
            assert self.polar is not None
            gamma_prev = self.polar[1]
            self.polar = rv.unicycle_step(*self.polar, self.gain, self.uni, h, np)
        pr, pg, pd = self.polar
        k, e = self._gain(rho, pg)
        k_dot = np.zeros_like(k)
        if not first and self.kdot.any():
            diff_rate = rv.log_rate(rho, self.rho_prev, h, self.logn.rho_min_m, np)
            own = np.where(filtered, self.filt.rate, diff_rate)
            e_rate = np.where(self.groups.has_peers, own - self.groups.others_mean(diff_rate), 0.0)
            k_dot = np.where(self.kdot, rv.logn_gain_rate(k, e, e_rate, gamma_prev, h, self.logn, np), 0.0)
        px, py, vx, vy, ax, ay = rv.unicycle_reference(pr, pg, pd, k, self.uni, gx, gy, k_dot, np)
        obs_on = self.observer_pole > 0.0
        if obs_on.any():
            observe(self.obs, vel, thrust_axis(s[PHI], s[THETA], s[PSI]), h, self.tr, self.model)
            self.obs.dist[:, ~obs_on] = 0.0
        phi_d, th_d, psi_d, thrust = attitude_thrust(pos, vel, s[PHI], s[THETA], (px, py), (vx, vy), (ax, ay),
                                                     self.alt, self.psi_d, self.tr, self.model, self.obs.dist, np)
        psi_d = np.broadcast_to(psi_d, thrust.shape)
        self.obs.thrust_n = thrust * self.model.max_thrust_n
        self.gain, self.rho_prev = k, rho
        return phi_d, th_d, psi_d, thrust

    def _record(self, col: int) -> None:
        if col >= self._traces.shape[0]:
            self._traces = np.concatenate((self._traces, np.zeros_like(self._traces)), axis=0)
        s, rows = self.plant.s, self.orig
        t = self._traces[col]
        t[0, rows], t[1, rows], t[2, rows] = s[X], s[Y], s[Z]
        t[3, rows] = np.degrees(np.arccos(np.clip(np.cos(s[PHI]) * np.cos(s[THETA]), -1.0, 1.0)))
        t[4, rows] = self.at_limit

    def _finish(self, k: int, col: int) -> np.ndarray | None:
        """Missions whose stop rule holds at tick k, or whose time limit is reached, end here; returns the
        columns kept (None: every one)."""
        fs = self.fs
        t_ms = int(round(k * fs.period_s * 1000.0))
        s = self.plant.s
        inside = np.hypot(s[X] - self.goal[0], s[Y] - self.goal[1]) < self.r_min
        start_ms = round(fs.start_s * 1000)
        new = inside & (self.arrived_ms < 0) & (t_ms >= start_ms)
        self.arrived_ms[new] = t_ms
        g = self.groups
        all_in = np.minimum.reduceat(self.arrived_ms >= 0, g.starts)
        last = np.maximum.reduceat(self.arrived_ms, g.starts)
        done = all_in & (t_ms >= last + TAIL_MS)
        missions = self.mission_of[g.starts]  # active missions, in order
        ending = done | (k * fs.period_s >= self.t_end[missions])
        if not ending.any():
            return None
        self.end_col[missions[ending]] = col
        self.failed[missions[ending & ~done]] = True
        keep = np.flatnonzero(np.repeat(~ending, g.sizes))
        self._select(keep)
        return keep

    def _select(self, keep: np.ndarray) -> None:
        self.orig, self.mission_of = self.orig[keep], self.mission_of[keep]
        self.plant.select(keep)
        self.obs.select(keep)
        self.filt.select(keep)
        assert self.polar is not None
        self.polar = tuple(a[keep] for a in self.polar)  # type: ignore[assignment]
        for name in ("gain", "rho_prev", "alt", "psi_d", "heading", "filter_pole", "observer_pole", "protocol",
                     "is_logn", "kdot", "r_min", "arrived_ms", "at_limit"):
            setattr(self, name, getattr(self, name)[keep])
        self.goal = (self.goal[0][keep], self.goal[1][keep])
        self.tr, self.model, self.uni, self.logn = (select(p, keep) for p in (self.tr, self.model, self.uni,
                                                                                self.logn))
        if self.air is not None:
            self.air.select(keep)
        if self.sensors is not None:
            self.sensors.select(keep)
        _, sizes = np.unique(self.mission_of, return_counts=True)  # missions stay contiguous and in order
        self.groups = lw.Groups(sizes)

    # ------------------------------------------------------------------ the run
    def run(self) -> list[dict]:
        fs = self.fs
        wall0 = time.perf_counter()
        k0 = self._k0 = math.ceil(round(fs.start_s * 1000) / (fs.period_s * 1000) - 1e-9)
        k, col = k0, 0
        physics_tick = k0 * fs.steps_per_tick
        while self.orig.size:
            self._record(col)
            self._meas = self._measure(k)
            phi_d, th_d, psi_d, thrust = self._control_tick(k == k0)
            self._traces[col][5, self.orig] = self.rho_prev.astype(np.float32)  # batch's monitor "rho"
            keep = self._finish(k, col)
            if not self.orig.size:
                break
            if keep is not None:  # missions ended at this tick: their columns are gone
                phi_d, th_d, psi_d, thrust = phi_d[keep], th_d[keep], psi_d[keep], thrust[keep]
            self.at_limit = np.maximum(np.abs(phi_d), np.abs(th_d)) >= mx.TILT_LIMIT_RAD - 1e-4
            physics_tick = self.plant.fly(physics_tick, fs.steps_per_tick, thrust, phi_d, th_d, psi_d, self.air)
            k += 1
            col += 1
        return self._metrics((time.perf_counter() - wall0) / len(fs.missions))

    def traces(self, i: int) -> dict[int, mx.Trace]:
        """Mission i's traces from the start to its end, as batch records them (true state, 50 Hz)."""
        fs = self.fs
        m = fs.missions[i]
        first = int(np.sum(fs.sizes[:i]))
        cols = int(self.end_col[i]) + 1
        t_s = [round((self._k0 + c) * fs.period_s * 1000) / 1000.0 for c in range(cols)]
        gx, gy = m.goal_xy_m
        out = {}
        for j, v in enumerate(m.vehicles):
            x, y, z, tilt, lim, est = (self._traces[:cols, r, first + j].tolist() for r in range(6))
            out[v.id] = mx.Trace(t_s=t_s, pos_m=list(zip(x, y, z)),
                                 rho_m=[math.hypot(a - gx, b - gy) for a, b in zip(x, y)],
                                 tilt_t_s=t_s, tilt_deg=tilt, limit_t_s=t_s, at_limit=[bool(b) for b in lim],
                                 est_t_s=t_s, est_rho_m=est)
        return out

    def _metrics(self, wall_per_mission_s: float) -> list[dict]:
        fs = self.fs
        out = []
        for i, m in enumerate(fs.missions):
            failures = [f"time limit of {m.time_limit_s:g} s (simulated) reached"] if self.failed[i] else []
            out.append(mx.compute(self.traces(i), start_s=m.start_s, radii_m=m.radii_m, protocol=fs.protocols[i],
                                  law=m.law, clock="fleet", mission=m.name,
                                  altitudes_m={v.id: v.altitude_m for v in m.vehicles},
                                  wall_time_s=wall_per_mission_s, failures=failures,
                                  estimates=distances_estimated(m)))
        return out
