"""Weather of the fleet on arrays: each vehicle's wind (simlink/environment/weather.py: steady + 1-cosine gusts +
Dryden turbulence, advanced once per physics step at the step's start, held over it) and its sensor model
(simlink/environment/sensors.py: white noise + Gauss-Markov bias redrawn at the update rate, latency as a FIFO
of samples).

The wind's formulas are simlink.environment.weather's, called with numpy (scales, intensities, the exact
discretization with both branches of its noise factor, the filters' advance, the hover rule, the reuse rule,
the gusts, the turbulence axes); each vehicle starts from the state its simulator `Wind` would (built here, one
per vehicle, from the mission's spec and the vehicle's seeded stream) and draws from that stream in blocks: a
numpy Generator gives the same numbers in one call of n as in n calls of one, so the fleet meets the same
turbulence and the same noise as batch, draw for draw. The sensor model's formulas are
simlink.environment.sensors' error model (the bias, the white noise, the redraw rate, the latency in ticks),
called with numpy, drawing from each vehicle's sensor stream in the same order. This module keeps only the
bookkeeping of many vehicles (which of them recompute their cached scales or coefficients at a step: the
simulator's reuse rule, per vehicle; which redraw their sensor error at a tick; the delay line as a ring of
ticks). Wind and sensor errors begin at the mission start, where the fleet begins (simlink/physics/plant.py
Air's onset).
"""

from __future__ import annotations

import numpy as np

from companion.frames import wrap_pi
from mission.engines.fleet.plant import PHI, PSI, THETA, VX, VY, VZ, X, Y, Z
from simlink.environment.sensors import (
    NORMALS_PER_DRAW,
    estimate_error,
    gauss_markov,
    latency_ticks,
    next_redraw_s,
    redraw_due,
    stationary_bias,
)
from simlink.environment.weather import (
    STREAM_SENSORS,
    Dryden,
    airspeed_mps,
    clamped_altitude_m,
    dryden_advance,
    dryden_coefficients,
    dryden_intensities,
    dryden_scale_lengths,
    dryden_velocity,
    hover_rates,
    stale,
    vehicle_rng,
    with_turbulence,
)

NED_TO_NWU = np.array([[1.0], [-1.0], [-1.0]])  # companion.frames.ned_to_nwu, per row


class FleetAir:
    """The wind at every vehicle; `wind_nwu` (3, N) is the wind of the current step in the plant's frame."""

    def __init__(self, winds: list, onset_s: float) -> None:
        """`winds`: each vehicle's simulator wind (simlink.environment.weather.Wind), as built, not yet stepped."""
        self.steady = np.array([w.steady_ned_mps for w in winds], dtype=float).T
        self.gusts = [w.gusts for w in winds]  # per vehicle: its gusts in start order (vehicle time)
        self.any_gust = any(self.gusts)
        self._group_gusts()
        self.w20 = np.array([w.dryden.w20_mps if w.dryden else 0.0 for w in winds])
        self.turb = np.flatnonzero(self.w20 > 0.0)
        self.axis = np.array([w._axis for w in winds], dtype=float).T
        self.onset_s = onset_s
        self.wind_nwu = np.zeros((3, len(winds)))
        self._set(self.steady)
        dry = [winds[i].dryden for i in self.turb]
        self._rngs = [d._rng for d in dry]
        t = len(dry)
        self.state = tuple(np.array([d.state for d in dry]).T) if t else tuple(np.zeros((5, 0)))
        self.h_key = np.full(t, -1.0)
        self.r_key = np.full((2, t), -1.0)
        self.scales = np.zeros((2, t))
        self.sigmas = np.zeros((2, t))
        self.coef = np.zeros((14, t))
        self._normals = np.zeros((t, 0))
        self._i = 0

    @classmethod
    def of(cls, fs) -> FleetAir | None:  # noqa: ANN001 - fs: setup.FleetSetup
        """The fleet's air, None when no vehicle has wind or drag (the plant's still-air step)."""
        vs = fs.vehicles
        if all(v.wind.still and not v.drag.active for v in vs):
            return None
        return cls([v.wind.at_vehicle(v.weather_seed, v.instance) for v in vs], vs[0].weather_from_s)

    def _group_gusts(self) -> None:
        """Vehicles meeting the same gusts (one mission's, or equal missions'): one evaluation per group."""
        groups: dict[tuple, list[int]] = {}
        for i, gs in enumerate(self.gusts):
            if gs:
                groups.setdefault(gs, []).append(i)
        self._gust_groups = [(gs, np.array(ix)) for gs, ix in groups.items()]

    def _set(self, ned: np.ndarray) -> None:
        self.wind_nwu = ned * NED_TO_NWU

    def select(self, keep: np.ndarray) -> None:
        mask = np.zeros(self.w20.size, dtype=bool)
        mask[keep] = True
        tkeep = np.flatnonzero(mask[self.turb])
        self.steady, self.axis, self.w20 = self.steady[:, keep], self.axis[:, keep], self.w20[keep]
        self.gusts = [self.gusts[i] for i in keep]
        self._group_gusts()
        self.wind_nwu = self.wind_nwu[:, keep]
        self.turb = np.flatnonzero(self.w20 > 0.0)
        self._rngs = [self._rngs[i] for i in tkeep]
        self.state = tuple(s[tkeep] for s in self.state)
        self.h_key, self.r_key, self.scales = self.h_key[tkeep], self.r_key[:, tkeep], self.scales[:, tkeep]
        self.sigmas, self.coef, self._normals = self.sigmas[:, tkeep], self.coef[:, tkeep], self._normals[tkeep]

    def _mean(self, t_s: float) -> np.ndarray:
        """Steady wind plus every gust at t (NED, (3, N))."""
        if not self.any_gust:
            return self.steady
        mean = self.steady.copy()
        for gs, ix in self._gust_groups:
            n, e = mean[0, ix], mean[1, ix]
            for g in gs:  # in start order, as Wind.step adds the active ones
                if g.start_s <= t_s:
                    n, e = g.added(n, e, t_s)
            mean[0, ix], mean[1, ix] = n, e
        return mean

    def advance(self, t_s: float, dt: float, s: np.ndarray) -> None:
        """The wind for the step [t_s, t_s + dt) from the state at its start."""
        if t_s < self.onset_s - 0.5 * dt or not (self.any_gust or self.turb.size):
            if t_s >= self.onset_s - 0.5 * dt:
                self._set(self.steady)
            return
        ned = self._mean(t_s)
        if self.turb.size:
            ned = ned.copy() if ned is self.steady else ned
            ti = slice(None) if self.turb.size == self.w20.size else self.turb
            m = ned[:, ti]
            speed = airspeed_mps((s[VX, ti], -s[VY, ti], -s[VZ, ti]), m, np)
            uvw = self._dryden(dt, s[Z, ti], speed)
            ned[0, ti], ned[1, ti], ned[2, ti] = with_turbulence(m, self.axis[:, ti], uvw)
        self._set(ned)

    def _dryden(self, dt: float, alt: np.ndarray, airspeed: np.ndarray) -> tuple[np.ndarray, ...]:
        """simlink.environment.weather.Dryden.step for every turbulent vehicle: the scales and the coefficients
        recomputed for the vehicles whose own cached ones are stale."""
        h = clamped_altitude_m(alt, np)
        redo = stale(h, self.h_key, np)
        if redo.any():
            hr = h[redo]
            self.h_key[redo] = hr
            self.scales[:, redo] = dryden_scale_lengths(hr, np)
            self.sigmas[:, redo] = dryden_intensities(self.w20[self.turb][redo], hr, np)
        l_uv, l_w = self.scales
        v, r_uv, r_w = hover_rates(dt, airspeed, l_uv, l_w, np)
        k_uv, k_w = self.r_key
        redo = stale(r_uv, k_uv, np) | stale(r_w, k_w, np)
        if redo.any():
            self.coef[:, redo] = dryden_coefficients(dt, l_uv[redo] / v[redo], l_w[redo] / v[redo], np)
            self.r_key[0, redo], self.r_key[1, redo] = r_uv[redo], r_w[redo]
        if self._i + 5 > self._normals.shape[1]:
            self._normals = np.array([g.standard_normal(Dryden.BLOCK) for g in self._rngs])
            self._i = 0
        n = self._normals[:, self._i:self._i + 5].T
        self._i += 5
        self.state = dryden_advance(self.state, self.coef, n)
        return dryden_velocity(self.state, self.sigmas[0], self.sigmas[1])


NORMAL_BLOCK = NORMALS_PER_DRAW * 256  # normals drawn per vehicle at once (the stream is the same in blocks)


class FleetSensors:
    """The estimate every companion receives: simlink.environment.sensors' error model (the same functions, with
    numpy) for every vehicle, each from its own stream; the delay line a ring of ticks, the latency in ticks."""

    def __init__(self, specs: list, rngs: list, period_s: float, tick_s) -> None:  # noqa: ANN001
        n = len(specs)
        self.active = np.array([not sp.perfect for sp in specs])
        col = lambda f: np.array([f(sp) for sp in specs], dtype=float).T  # noqa: E731
        self.white = np.concatenate((col(lambda sp: sp.pos_white_m), col(lambda sp: sp.vel_white_mps),
                                     col(lambda sp: sp.att_white_rad)))
        self.sig_b = col(lambda sp: sp.pos_bias_m)
        self.tau = col(lambda sp: sp.bias_tau_s)
        self.update_hz = col(lambda sp: sp.update_hz)
        self.rngs = rngs
        self.bias = np.zeros((3, n))
        for i in np.flatnonzero(self.active):
            self.bias[:, i] = stationary_bias(self.sig_b[:, i], rngs[i].standard_normal(3))
        self.error = np.zeros((9, n))
        self.last_t = np.full(n, np.nan)
        self.next_update = np.full(n, -np.inf)
        self._buf = np.zeros((n, NORMAL_BLOCK))
        self._idx = np.full(n, NORMAL_BLOCK)
        self.lag = np.array([latency_ticks(sp.latency_s, period_s) for sp in specs])
        self._ring = np.zeros((int(self.lag.max()) + 1, 12, n))
        self._k0: int | None = None
        self.tick_s = tick_s  # control tick -> the simulator's time (physics ticks x dt)

    @classmethod
    def of(cls, fs) -> FleetSensors | None:  # noqa: ANN001 - fs: setup.FleetSetup
        vs = fs.vehicles
        if all(v.sensors.perfect for v in vs):
            return None
        rngs = [vehicle_rng(v.weather_seed, v.instance, STREAM_SENSORS) for v in vs]
        return cls([v.sensors for v in vs], rngs, fs.period_s, lambda k: (k * fs.steps_per_tick) * fs.dt)

    def select(self, keep: np.ndarray) -> None:
        for name in ("active", "bias", "error", "last_t", "next_update", "lag", "rngs", "_buf", "_idx", "white",
                     "sig_b", "tau", "update_hz"):
            v = getattr(self, name)
            setattr(self, name, [v[i] for i in keep] if isinstance(v, list) else v[..., keep]
                    if name not in ("_buf",) else v[keep])
        self._ring = self._ring[:, :, keep]

    def _normals(self, rows: np.ndarray) -> np.ndarray:
        """One draw's normals for each vehicle in `rows` from its own stream: (NORMALS_PER_DRAW, len(rows))."""
        for i in rows[self._idx[rows] >= NORMAL_BLOCK]:
            self._buf[i] = self.rngs[i].standard_normal(NORMAL_BLOCK)
            self._idx[i] = 0
        out = self._buf[rows[:, None], self._idx[rows, None] + np.arange(NORMALS_PER_DRAW)].T
        self._idx[rows] += NORMALS_PER_DRAW
        return out

    def _redraw(self, t: float) -> None:
        """Sensors._redraw for the vehicles whose error is due at t."""
        rows = np.flatnonzero(self.active & redraw_due(t, self.next_update, self.update_hz))
        if not rows.size:
            return
        x = self._normals(rows)
        b = gauss_markov(self.bias[:, rows], self.sig_b[:, rows], self.tau[rows], t, self.last_t[rows], x[9:12], np)
        self.bias[:, rows] = b
        self.error[:, rows] = estimate_error(b, self.white[:, rows], x)
        self.last_t[rows] = t
        self.next_update[rows] = next_redraw_s(t, self.update_hz[rows], np)

    def measure(self, k: int, s: np.ndarray) -> np.ndarray:
        """The state every companion sees at control tick k, in the plant's rows (the truth where perfect)."""
        if self._k0 is None:
            self._k0 = k
        t = self.tick_s(k)
        self._redraw(t)
        truth = np.stack((s[X], -s[Y], -s[Z], s[VX], -s[VY], -s[VZ], s[PHI], -s[THETA], -s[PSI]))
        reading = truth + self.error
        reading[8] = wrap_pi(reading[8])
        slot = self._ring.shape[0]
        self._ring[k % slot, :9] = reading
        back = np.minimum(self.lag, k - self._k0)
        r = self._ring[(k - back) % slot, :9, np.arange(s.shape[1])].T
        out = s.copy()
        act = self.active
        out[X], out[Y], out[Z] = np.where(act, r[0], s[X]), np.where(act, -r[1], s[Y]), np.where(act, -r[2], s[Z])
        out[VX], out[VY], out[VZ] = (np.where(act, r[3], s[VX]), np.where(act, -r[4], s[VY]),
                                     np.where(act, -r[5], s[VZ]))
        out[PHI], out[THETA], out[PSI] = (np.where(act, r[6], s[PHI]), np.where(act, -r[7], s[THETA]),
                                       np.where(act, -r[8], s[PSI]))
        return out
