"""The fleet loop: every vehicle of every mission stepped together, one control tick at a time, with batch's
timing (mission/engines/batch.py, lockstep):

- the fleet begins at the mission start tick with every vehicle armed, at rest at its spawn pose, holding it
  (what batch's vehicles do from arming, ~0.12 s, to the start): the disturbance observer and the distance
  filter carry the state the hold left them in (at rest: no disturbance, ln(rho) constant);
- with late telemetry the companions' state predictors (companion/control/predict.py, on the fleet's arrays) start
  with a full window of hold periods (batch's companions predict from arming on); at tick k every companion
  measures its vehicle (the sensor model from the start on), predicts its state over the latency, filters its distance,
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
from dataclasses import replace
from itertools import repeat

import numpy as np

from companion.arrival import TAIL_MS
from companion.control import hover as hv
from companion.control import predict as pred
from companion.control import rendezvous as rv
from companion.control.filters import log_guarded
from companion.control.flight import VehicleState
from companion.control.translation import LANDED_TILT_RAD, AttitudeThrust, attitude_thrust, landed_tilt
from companion.frames import euler_nwu_to_ned
from companion.vehicle.dialect import boost_compensated
from mission.analysis import metrics as mx
from mission.engines.fleet import laws as lw
from mission.engines.fleet.control import LogTrack, Observer, filter_rho, observe, thrust_axis
from mission.engines.fleet.hover import FIRST_GATED_MS, FleetHover
from mission.engines.fleet.plant import PHI, PSI, THETA, VX, VY, VZ, Plant, Px4Loops, X, Y, Z, at_rest, uniform
from mission.engines.fleet.setup import (
    FleetSetup,
    heading,
    inner_loops,
    logn,
    plant_params,
    select,
    translation,
    unicycle,
)
from mission.engines.fleet.weather import FleetAir, FleetSensors
from mission.stack.logtail import distances_estimated
from simlink.autopilot.px4_loops import px4_motor_commands
from simlink.physics.motors import omega_command
from simlink.physics.rotorcraft import quat_ned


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
        s0, landed0 = at_rest(spawn, np.array([v.spawn_yaw_rad for v in fs.vehicles])), spawn[2] <= 0.0
        self.plant = Plant(plant_params(fs), s0, landed0, fs.dt, fs.inner_every, inner_loops(fs, s0, landed0))
        # ArduCopter's angle boost: its companions compensate it in flight (companion/vehicle/dialect.py)
        self.angle_boost = fs.inner_loop == "ardupilot" and bool(fs.vehicles[0].ap_params.ATC_ANGLE_BOOST)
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
        self._hover = None if self.plant.loops is None else self.plant.loops.hover.copy()  # by vehicle index in fs
        # per tick from the start: x, y, z, tilt deg, at limit, the companion's own distance (float32, as monitored)
        self._traces = np.zeros((1024, 6, n))
        # per tick, as batch's telemetry carries them (float32): the true roll, pitch, yaw (NED), the setpoint
        # quaternion flown over the period before; with an autopilot's own loop its counters (saturated, steps)
        self._att_traces = np.zeros((1024, 9 if self.plant.loops is not None else 7, n), dtype=np.float32)
        self.at_limit = np.zeros(n, dtype=bool)
        self._t_s: list[float] = []  # the ticks' times (`_times`)
        self._first = np.concatenate(([0], np.cumsum(fs.sizes)[:-1]))  # each mission's first vehicle
        self._hold_state()
        self.sp_q = np.array(quat_ned(0.0 * self.psi_d, 0.0 * self.psi_d, self.psi_d, np))  # the hold's: level
        self._hold_hover(landed0)
        self._hold_rotors(landed0)

    # ------------------------------------------------------------------ state at the start
    def _hold_state(self) -> None:
        """The companions' state after holding at the spawn pose: the hold setpoint's thrust in the observer,
        ln(rho) in the filter (both as the hold left them, at rest)."""
        s = self.plant.s
        n = s.shape[1]
        zeros = np.zeros(n)
        hold = attitude_thrust((s[X], s[Y], s[Z]), (s[VX], s[VY], s[VZ]), s[PHI], s[THETA], (s[X], s[Y]),
                               (zeros, zeros), (zeros, zeros), s[Z], self.psi_d, self.tr, self.model,
                               (zeros, zeros, zeros), np)
        thrust = self._hold_thrust = hold[3]
        self._hold_predictor(hold)
        self.obs = Observer(np.zeros((3, n)), np.zeros((3, n)), thrust * self.model.max_thrust_n,
                            thrust_axis(s[PHI], s[THETA], s[PSI]))
        rho = np.hypot(s[X] - self.goal[0], s[Y] - self.goal[1])
        self.filt = LogTrack(log_guarded(rho, xp=np), zeros.copy())
        self.polar: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.gain = np.ones(n)
        self.rho_prev = rho

    def _hold_rotors(self, landed: np.ndarray) -> None:
        """PX4's rotors of the vehicles on the ground at the speeds the hold's thrust spins them to (at rest: no
        torque), as batch's have run since arming, not at the idle speed of arming (`setup.check` keeps them on
        the ground through the hold): the takeoff's first period as batch's."""
        loops = self.plant.loops
        if not isinstance(loops, Px4Loops) or not landed.any():
            return
        zeros = np.zeros_like(self._hold_thrust)
        cmd, _ = px4_motor_commands(loops.p, self._hold_thrust, (zeros, zeros, zeros), np)
        cmd = np.where(landed, np.array(cmd), loops.cmd)
        w = omega_command(loops.rotors, cmd, np)
        loops.cmd, loops.w_cmd, loops.omega = cmd, w, np.where(landed, w, loops.omega)

    def _hold_predictor(self, hold: tuple[np.ndarray, ...]) -> None:
        """The state predictors (None: no companion has latency), their window full of periods of the hold
        setpoint `hold` flown at rest up to the start tick's sample, as batch's companions fill it from arming on."""
        cs, fs = self.fs.companions, self.fs
        ticks = np.array([pred.latency_ticks(c.telemetry_latency_s, fs.period_s) for c in cs])
        self.pred: pred.Predictor | None = None
        if not ticks.any():
            return
        s, size = self.plant.s, int(ticks.max())
        k0 = math.ceil(round(fs.start_s * 1000) / (fs.period_s * 1000) - 1e-9)  # run()'s start tick
        p = pred.Predictor(ticks, size, uniform([c.attitude_k[0] for c in cs]), uniform([c.attitude_k[1] for c in cs]),
                           stamp_ms=-1)
        p = pred.restart(p, (s[PHI], s[THETA], s[PSI]), self._stamp_ms(k0 - size))
        phi_d, th_d, psi_d, thrust = hold
        p = pred.sent(p, AttitudeThrust(phi_d, th_d, np.broadcast_to(psi_d, thrust.shape), thrust), self.model)
        for k in range(k0 - size + 1, k0 + 1):
            p = pred.advance(p, self._stamp_ms(k), (s[PHI], s[THETA], s[PSI]), self.model, np)
        self.pred = p

    def _hold_hover(self, landed: np.ndarray) -> None:
        """The hover thrust estimators at the start tick, after the hold at rest from batch's first gated tick
        (fleet/hover.py), and the thrust model of those that fly their estimate already."""
        fs, cs = self.fs, self.fs.companions
        k0 = math.ceil(round(fs.start_s * 1000) / (fs.period_s * 1000) - 1e-9)  # run()'s start tick
        n = len(cs)
        m = self.model
        self._max_thrust_n = np.broadcast_to(m.max_thrust_n, n).copy()  # the dialect's model (no estimate flown)
        mass_g = np.broadcast_to(m.mass_kg * m.g_mps2, n)
        self.hover = FleetHover([c.hover_estimator for c in cs], mass_g / self._max_thrust_n, self._hold_thrust,
                                ~landed, np.broadcast_to(m.g_mps2, n).astype(float),
                                FIRST_GATED_MS["ardupilot" if fs.inner_loop == "ardupilot" else "px4"],
                                [self._stamp_ms(k) for k in range(k0)])
        self._hover_reported = np.full(n, math.nan)  # by vehicle index in fs: the last report of a mission ended
        engaged = self.hover.engaged_ms >= 0
        if engaged.any():
            h = self.hover
            self._fly_hover(np.where(engaged, hv.blend(h.base, h.hover, h.last_ms, h.engaged_ms, xp=np), math.nan))

    def _fly_hover(self, flown: np.ndarray) -> None:
        """The thrust model linear through the hover thrust flown where it is a number (dialect.hover_model), the
        dialect's elsewhere."""
        m = self.model
        with np.errstate(invalid="ignore", divide="ignore"):
            self.model = replace(m, max_thrust_n=np.where(np.isnan(flown), self._max_thrust_n,
                                                          m.mass_kg * m.g_mps2 / flown))

    def _stamp_ms(self, k: int) -> int:
        """Tick k's telemetry stamp [ms] (batch's vehicle time)."""
        return int(round(k * self.fs.period_s * 1000.0))

    # ------------------------------------------------------------------ one tick
    def _measure(self, k: int) -> np.ndarray:
        """What every companion receives at tick k: (12, N) in the plant's rows, the truth or the estimate, then
        its state as the controllers use it: predicted over the latency (companion.core's `_predict`)."""
        s = self._raw = self.plant.s if self.sensors is None else self.sensors.measure(k, self.plant.s)
        p = self.pred
        if p is None:
            return s
        att = (s[PHI], s[THETA], s[PSI])
        if k != self._k0:  # the start tick's period is in the hold's window
            p = self.pred = pred.advance(p, self._stamp_ms(k), att, self.model, np)
        v = pred.predict(p, VehicleState((s[X], s[Y], s[Z]), (s[VX], s[VY], s[VZ]), *att),
                         (self.obs.dist[0], self.obs.dist[1], self.obs.dist[2]), np)
        out = s.copy()
        out[X], out[Y], out[Z] = v.pos_m
        out[VX], out[VY], out[VZ] = v.vel_mps
        out[PHI], out[THETA], out[PSI] = v.phi_rad, v.theta_rad, v.psi_rad
        return out

    def _gain(self, rho: np.ndarray, gam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """K_r of every vehicle from its mission's distances of this tick, and logn's disagreement."""
        e = lw.logn_disagreement(log_guarded(rho, self.logn.rho_min_m, np), self.groups)
        k = np.where(self.is_logn, rv.logn_gain_of(e, gam, self.logn, np), lw.paper_gain(rho, self.groups))
        return np.where(self.protocol, k, 1.0), e

    def _control_tick(self, first: bool, now_ms: int) -> tuple[np.ndarray, ...]:
        s = self._meas
        hover = self.hover
        if hover.any_active:  # core.py `_learn_hover`: on the measured sample, gated in the air (fleet/hover.py)
            raw = self._raw
            flown = hover.sample(now_ms, (raw[VX], raw[VY], raw[VZ]), np.cos(raw[PHI]) * np.cos(raw[THETA]),
                                 ~self.plant.landed)
            if flown is not None:
                self._fly_hover(flown)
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
        ground = self.plant.landed  # core.py: EXTENDED_SYS_STATE joins the sample where the landed state changes
        if ground.any():  # on the ground the tilt is limited (PX4's MPC_TILTMAX_LND), the thrust as computed
            lp, lt = landed_tilt(phi_d, th_d, psi_d, LANDED_TILT_RAD, np)
            phi_d, th_d = np.where(ground, lp, phi_d), np.where(ground, lt, th_d)
        self.obs.thrust_n = thrust * self.model.max_thrust_n
        if hover.any_active:
            hover.sent(thrust)
        if self.pred is not None:
            self.pred = pred.sent(self.pred, AttitudeThrust(phi_d, th_d, psi_d, thrust), self.model)
        self.gain, self.rho_prev = k, rho
        if self.angle_boost:  # the throttle on the wire; the observer and the predictor keep the collective
            thrust = boost_compensated(thrust, np.cos(s[PHI]) * np.cos(s[THETA]), np)
        return phi_d, th_d, psi_d, thrust

    def _columns(self) -> np.ndarray | slice:
        """The active vehicles' columns of the traces: a slice while every vehicle flies (cheaper to assign)."""
        return slice(None) if self.orig.size == self._traces.shape[2] else self.orig

    def _record(self, col: int) -> None:
        if col >= self._traces.shape[0]:
            self._traces = np.concatenate((self._traces, np.zeros_like(self._traces)), axis=0)
        s, rows = self.plant.s, self._columns()
        t = self._traces[col]
        t[0, rows], t[1, rows], t[2, rows] = s[X], s[Y], s[Z]
        t[3, rows] = np.degrees(np.arccos(np.clip(np.cos(s[PHI]) * np.cos(s[THETA]), -1.0, 1.0)))
        t[4, rows] = self.at_limit
        if col >= self._att_traces.shape[0]:
            self._att_traces = np.concatenate((self._att_traces, np.zeros_like(self._att_traces)), axis=0)
        a = self._att_traces[col]
        a[0, rows], a[1, rows], a[2, rows] = euler_nwu_to_ned(s[PHI], s[THETA], s[PSI])
        a[3:7, rows] = self.sp_q
        loops = self.plant.loops
        if loops is not None:
            a[7, rows], a[8, rows] = loops.saturated_steps, loops.rate_steps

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
        leaving = np.repeat(ending, g.sizes)
        self._hover_reported[self.orig[leaving]] = self.hover.reported[leaving]
        keep = np.flatnonzero(~leaving)
        self._select(keep)
        return keep

    def _select(self, keep: np.ndarray) -> None:
        self.orig, self.mission_of = self.orig[keep], self.mission_of[keep]
        self.plant.select(keep)
        self.hover.select(keep)
        self._max_thrust_n = self._max_thrust_n[keep]
        self.obs.select(keep)
        self.filt.select(keep)
        if self.pred is not None:
            p = select(self.pred, keep)
            self.pred = replace(p, periods=tuple(select(per, keep) for per in p.periods))
        assert self.polar is not None
        self.polar = tuple(a[keep] for a in self.polar)  # type: ignore[assignment]
        for name in ("gain", "rho_prev", "alt", "psi_d", "heading", "filter_pole", "observer_pole", "protocol",
                     "is_logn", "kdot", "r_min", "arrived_ms", "at_limit"):
            setattr(self, name, getattr(self, name)[keep])
        self.goal = (self.goal[0][keep], self.goal[1][keep])
        self.sp_q = self.sp_q[:, keep]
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
            phi_d, th_d, psi_d, thrust = self._control_tick(k == k0, self._stamp_ms(k))
            self._traces[col][5, self._columns()] = self.rho_prev.astype(np.float32)  # batch's monitor "rho"
            keep = self._finish(k, col)
            if not self.orig.size:
                break
            if keep is not None:  # missions ended at this tick: their columns are gone
                phi_d, th_d, psi_d, thrust = phi_d[keep], th_d[keep], psi_d[keep], thrust[keep]
            self.at_limit = np.maximum(np.abs(phi_d), np.abs(th_d)) >= mx.TILT_LIMIT_RAD - 1e-4
            self.sp_q = np.array(quat_ned(phi_d, th_d, psi_d, np))
            physics_tick = self.plant.fly(physics_tick, fs.steps_per_tick, thrust, phi_d, th_d, psi_d, self.air,
                                          tuple(self.sp_q))  # the loops fly the setpoint recorded
            k += 1
            col += 1
        return self._metrics((time.perf_counter() - wall0) / len(fs.missions))

    def _times(self, cols: int) -> list[float]:
        """The first `cols` ticks' times [mission s] (batch's clock: the stamps rounded to the ms), kept as one list
        for every mission of the run (a mission's are its prefix)."""
        if len(self._t_s) < cols:
            fs = self.fs
            self._t_s = [round((self._k0 + c) * fs.period_s * 1000) / 1000.0 for c in range(cols)]
        return self._t_s[:cols]

    def traces(self, i: int, attitude: bool = True) -> dict[int, mx.Trace]:
        """Mission i's traces from the start to its end, as batch records them (true state, 50 Hz); `attitude`
        False: without the attitude and setpoint samples (`_metrics` computes their error on arrays). Each
        mission's block of samples is turned into lists at once (one tolist per mission, not per vehicle and record)."""
        fs = self.fs
        m = fs.missions[i]
        first = int(self._first[i])
        cols = int(self.end_col[i]) + 1
        t_s = self._times(cols)
        gx, gy = m.goal_xy_m
        out = {}
        loops = self.plant.loops
        n = len(m.vehicles)
        rec = self._traces[:cols, :, first:first + n]
        block = rec.transpose(2, 1, 0).tolist()  # vehicle, record, tick
        # the offsets from the goal (the float subtraction math.hypot(x - gx, y - gy) would do) and the limit flags
        off = (rec[:, :2] - np.array([[gx], [gy]])).transpose(2, 1, 0).tolist()
        limits = (rec[:, 4] != 0.0).T.tolist()
        rows = range(self._att_traces.shape[1]) if attitude else range(7, self._att_traces.shape[1])
        att_block = self._att_traces[:cols, rows.start:rows.stop, first:first + n].astype(float).transpose(2, 1, 0)
        att_block = att_block.tolist()
        for j, v in enumerate(m.vehicles):
            x, y, z, tilt, _, est = block[j]
            att = [[] for _ in range(rows.start)] + att_block[j]
            tr = mx.Trace(t_s=t_s, pos_m=list(zip(x, y, z)), rho_m=list(map(math.hypot, *off[j])),
                          tilt_t_s=t_s, tilt_deg=tilt, limit_t_s=t_s, at_limit=limits[j],
                          est_t_s=t_s, est_rho_m=est, att_rpy=list(zip(*att[0:3])), sp_q=list(zip(*att[3:7])))
            if loops is not None:  # the truth log's "motors" record: (saturated steps, steps, true hover)
                tr.motor_t_s, tr.motor = t_s, list(zip(att[7], att[8], repeat(float(self._hover[first + j]))))
            reported = float(self._hover_reported[first + j])  # the monitor link's last "hover" (float32)
            tr.hover_companion = None if math.isnan(reported) else reported
            out[v.id] = tr
        return out

    def _metrics(self, wall_per_mission_s: float) -> list[dict]:
        fs = self.fs
        out = []
        err = self._attitude_errors()
        for i, m in enumerate(fs.missions):
            failures = [f"time limit of {m.time_limit_s:g} s (simulated) reached"] if self.failed[i] else []
            res = mx.compute(self.traces(i, attitude=False), start_s=m.start_s, radii_m=m.radii_m,
                             protocol=fs.protocols[i], law=m.law, clock="fleet", mission=m.name,
                             altitudes_m={v.id: v.altitude_m for v in m.vehicles}, wall_time_s=wall_per_mission_s,
                             failures=failures, estimates=distances_estimated(m))
            sim_end = m.start_s + res["sim_time_s"]
            window = mx.flight_window(res["arrival_s"][mx.radius_key(min(m.radii_m))], m.start_s, sim_end)
            res["attitude_error_rms_deg"] = self._attitude_error_rms(i, window, err)
            out.append(res)
        return out

    def _attitude_errors(self) -> np.ndarray:
        """Per tick and vehicle (every vehicle of the run at once), the angle [deg] between the setpoint and the true
        attitude (float32, as batch's telemetry has them); NaN where a vehicle's mission had ended (zeros)."""
        cols = int(self.end_col.max()) + 1
        a = self._att_traces[:cols, :7].astype(float)
        q = quat_ned(a[:, 0], -a[:, 1], -a[:, 2], np)  # quat_from_euler of the NED angles
        sp = a[:, 3:7].transpose(1, 0, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.abs(q[0] * sp[0] + q[1] * sp[1] + q[2] * sp[2] + q[3] * sp[3])
            nq = np.sqrt((q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
                         * (sp[0] ** 2 + sp[1] ** 2 + sp[2] ** 2 + sp[3] ** 2))
            return np.degrees(2.0 * np.arccos(np.minimum(1.0, d / nq)))

    def _attitude_error_rms(self, i: int, window: tuple[float, float], err: np.ndarray) -> dict[str, float | None]:
        """mission.analysis.metrics' attitude_error_rms_deg of mission i from `_attitude_errors`: RMS over the
        samples in the window."""
        fs = self.fs
        first, n = int(self._first[i]), int(fs.sizes[i])
        cols = int(self.end_col[i]) + 1
        t_s = np.array(self._times(cols))
        e = err[:cols][(t_s >= window[0]) & (t_s <= window[1])][:, first:first + n]
        rms = np.sqrt(np.sum(e * e, axis=0) / len(e)) if len(e) else [None] * n
        return {str(v.id): None if r is None else float(r) for v, r in zip(fs.missions[i].vehicles, rms)}
