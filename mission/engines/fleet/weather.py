"""Weather of the fleet on arrays: each vehicle's wind (simlink/environment/weather.py: steady + 1-cosine gusts + Dryden
turbulence, advanced once per physics step at the step's start, held over it) and its sensor model
(simlink/environment/sensors.py: white noise + Gauss-Markov bias redrawn at the update rate,
    latency as a FIFO of samples).

Every vehicle draws from its own seeded generator (`simlink.weather.vehicle_rng`, the simulator's streams), in
blocks: a numpy Generator gives the same numbers in one call of n as in n calls of one, so the fleet meets the
same turbulence and the same noise as batch, draw for draw. The Dryden step keeps the simulator's reuse rule
(scales and coefficients recomputed only past a 0.1 % change), so its coefficients are the simulator's too.
Wind and sensor errors begin at the mission start, where the fleet begins (simlink/physics/plant.py Air's onset).
"""

from __future__ import annotations

import math

import numpy as np

from mission.engines.fleet.plant import PHI, PSI, TH, VX, VY, VZ, X, Y, Z
from simlink.environment.weather import (
    FT_M,
    MAX_ALTITUDE_M,
    MIN_AIRSPEED_MPS,
    MIN_ALTITUDE_M,
    REUSE_REL,
    SQRT3,
    STREAM_SENSORS,
    STREAM_WIND,
    dryden_advance,
    steady_wind_ned_mps,
    turbulence_w20_mps,
    vehicle_rng,
)

BLOCK_STEPS = 1024
NED_TO_NWU = np.array([[1.0], [-1.0], [-1.0]])  # companion.frames.ned_to_nwu, per row


def _series(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The series of the noise covariance's integrals below r = 0.01 (powers by products: pow is ~10x slower
    on arrays; the two agree to an ulp)."""
    x2 = x * x
    x3, x4 = x2 * x, x2 * x2
    x5, x6, x7 = x4 * x, x3 * x3, x4 * x3
    return (x - x2 + 2 * x3 / 3 - x4 / 3 + 2 * x5 / 15, x2 / 2 - 2 * x3 / 3 + x4 / 2 - 4 * x5 / 15 + x6 / 9,
            x3 / 3 - x4 / 2 + 2 * x5 / 5 - 2 * x6 / 9 + 2 * x7 / 21)


def _second_order_noise(r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """simlink.environment.weather._second_order_noise on arrays (series below r = 0.01, closed form above; each branch
    evaluated only where it applies)."""
    small = r < 0.01
    if small.all():  # the usual case near the ground (r = dt V / L, L of metres): no masks
        i0, i1, i2 = _series(r)
    else:
        i0, i1, i2 = np.empty_like(r), np.empty_like(r), np.empty_like(r)
        if small.any():
            i0[small], i1[small], i2[small] = _series(r[small])
        big = ~small
        x = r[big]
        e2 = np.exp(-2.0 * x)
        i0[big] = 0.5 * (1.0 - e2)
        i1[big] = 0.25 - e2 * (0.5 * x + 0.25)
        i2[big] = 0.25 - e2 * (0.5 * x * x + 0.5 * x + 0.25)
    q11, q12, q22 = i2, i1 - i2, i0 - 2.0 * i1 + i2
    l11 = np.sqrt(q11)
    l21 = q12 / l11
    return l11, l21, np.sqrt(np.maximum(q22 - l21 * l21, 0.0))


def dryden_coefficients(dt: float, tau_uv: np.ndarray, tau_w: np.ndarray) -> np.ndarray:
    """simlink.environment.weather.dryden_coefficients on arrays: (14, N)."""
    r = dt / tau_uv
    a = np.exp(-r)
    b = np.sqrt(-np.expm1(-2.0 * r))
    rw = dt / tau_w
    aw = np.exp(-rw)
    return np.stack((a, b, a * (1.0 + r), a * r, a * (1.0 - r), *_second_order_noise(r),
                     aw * (1.0 + rw), aw * rw, aw * (1.0 - rw), *_second_order_noise(rw)))


class FleetAir:
    """The wind at every vehicle; `wind_nwu` (3, N) is the wind of the current step in the plant's frame."""

    def __init__(self, steady_ned: np.ndarray, w20: np.ndarray, gusts: list, rngs: list, onset_s: float) -> None:
        self.steady = steady_ned
        self.gusts = gusts  # per vehicle: its Gust tuple (vehicle time)
        self.any_gust = any(gusts)
        self._group_gusts()
        self.w20 = w20
        self.turb = np.flatnonzero(w20 > 0.0)
        n = steady_ned.shape[1]
        horiz = np.hypot(steady_ned[0], steady_ned[1])
        safe = np.where(horiz > 0, horiz, 1.0)
        self.axis = np.where(horiz > 0, steady_ned[:2] / safe, np.array([[1.0], [0.0]]))
        self.onset_s = onset_s
        self.wind_nwu = np.zeros((3, n))
        self._set(steady_ned)
        self._rngs = [rngs[i] for i in self.turb]
        t = len(self.turb)
        init = np.array([[g.standard_normal(), *(0.5 * g.standard_normal(4)).tolist()] for g in self._rngs])
        self.state = tuple(init.T) if t else tuple(np.zeros((5, 0)))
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
        steady = np.array([steady_wind_ned_mps(v.wind.speed_mps, v.wind.from_deg, v.wind.up_mps) for v in vs]).T
        w20 = np.array([turbulence_w20_mps(v.wind.turbulence) for v in vs])
        rngs = [vehicle_rng(v.weather_seed, v.instance, STREAM_WIND) for v in vs]
        return cls(steady, w20, [tuple(sorted(v.wind.gusts, key=lambda g: g.start_s)) for v in vs], rngs,
                   vs[0].weather_from_s)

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
                    speed = g.speed_mps(t_s)
                    n, e = n + speed * g._to_ne[0], e + speed * g._to_ne[1]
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
            van, vae, vad = s[VX, ti] - m[0], -s[VY, ti] - m[1], -s[VZ, ti] - m[2]
            u, v, w = self._dryden(dt, s[Z, ti], np.sqrt(van * van + vae * vae + vad * vad))
            cx, sx = self.axis[0, ti], self.axis[1, ti]
            ned[0, ti] = m[0] + cx * u - sx * v
            ned[1, ti] = m[1] + sx * u + cx * v
            ned[2, ti] = m[2] + w
        self._set(ned)

    def _dryden(self, dt: float, alt: np.ndarray, airspeed: np.ndarray) -> tuple[np.ndarray, ...]:
        """simlink.environment.weather.Dryden.step for every turbulent vehicle."""
        h = np.minimum(np.maximum(alt, MIN_ALTITUDE_M), MAX_ALTITUDE_M)
        redo = np.abs(h - self.h_key) > REUSE_REL * self.h_key
        if redo.any():
            hr = h[redo]
            self.h_key[redo] = hr
            hf = np.minimum(np.maximum(hr, MIN_ALTITUDE_M), MAX_ALTITUDE_M) / FT_M
            self.scales[0, redo] = hf / (0.177 + 0.000823 * hf) ** 1.2 * FT_M
            self.scales[1, redo] = hf * FT_M
            s_w = 0.1 * self.w20[self.turb][redo]
            self.sigmas[0, redo] = s_w / (0.177 + 0.000823 * hf) ** 0.4
            self.sigmas[1, redo] = s_w
        l_uv, l_w = self.scales
        v = np.maximum(airspeed, MIN_AIRSPEED_MPS)
        r_uv, r_w = dt * v / l_uv, dt * v / l_w
        k_uv, k_w = self.r_key
        redo = (np.abs(r_uv - k_uv) > REUSE_REL * k_uv) | (np.abs(r_w - k_w) > REUSE_REL * k_w)
        if redo.any():
            self.coef[:, redo] = dryden_coefficients(dt, l_uv[redo] / v[redo], l_w[redo] / v[redo])
            self.r_key[0, redo], self.r_key[1, redo] = r_uv[redo], r_w[redo]
        if self._i + 5 > self._normals.shape[1]:
            self._normals = np.array([g.standard_normal(5 * BLOCK_STEPS) for g in self._rngs])
            self._i = 0
        n = self._normals[:, self._i:self._i + 5].T
        self._i += 5
        self.state = dryden_advance(self.state, self.coef, n)
        s = self.state
        s_uv, s_w = self.sigmas
        return s_uv * s[0], s_uv * (s[1] + SQRT3 * s[2]), s_w * (s[3] + SQRT3 * s[4])


LATENCY_EPS_S = 1e-9  # simlink.sensors.LATENCY_EPS_S
NORMAL_BLOCK = 12 * 256


class FleetSensors:
    """The estimate every companion receives (simlink.sensors.Sensors per vehicle, on arrays)."""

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
            self.bias[:, i] = self.sig_b[:, i] * rngs[i].standard_normal(3)
        self.error = np.zeros((9, n))
        self.last_t = np.full(n, np.nan)
        self.next_update = np.full(n, -np.inf)
        self._buf = np.zeros((n, NORMAL_BLOCK))
        self._idx = np.full(n, NORMAL_BLOCK)
        lat = col(lambda sp: sp.latency_s)
        self.lag = np.array([next(m for m in range(10**6) if m * period_s >= x - LATENCY_EPS_S) for x in lat])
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
        """12 normals for each vehicle in `rows` from its own stream: (12, len(rows))."""
        for i in rows[self._idx[rows] >= NORMAL_BLOCK]:
            self._buf[i] = self.rngs[i].standard_normal(NORMAL_BLOCK)
            self._idx[i] = 0
        out = self._buf[rows[:, None], self._idx[rows, None] + np.arange(12)].T
        self._idx[rows] += 12
        return out

    def _redraw(self, t: float) -> None:
        due = self.active & ((self.update_hz == 0.0) | (t >= self.next_update - LATENCY_EPS_S))
        rows = np.flatnonzero(due)
        if not rows.size:
            return
        x = self._normals(rows)
        last = self.last_t[rows]
        dt = np.where(np.isnan(last), 0.0, t - last)
        tau = self.tau[rows]
        a = np.exp(-dt / tau)
        k = np.sqrt(-np.expm1(-2.0 * dt / tau))
        b = a * self.bias[:, rows] + k * self.sig_b[:, rows] * x[9:12]
        self.bias[:, rows] = b
        w = self.white[:, rows]
        self.error[0:3, rows] = b + w[0:3] * x[0:3]
        self.error[3:9, rows] = w[3:9] * x[3:9]
        self.last_t[rows] = t
        hz = self.update_hz[rows]
        upd = hz > 0.0
        if upd.any():
            period = 1.0 / hz[upd]
            self.next_update[rows[upd]] = (np.floor(t / period + LATENCY_EPS_S) + 1) * period

    def measure(self, k: int, s: np.ndarray) -> np.ndarray:
        """The state every companion sees at control tick k, in the plant's rows (the truth where perfect)."""
        if self._k0 is None:
            self._k0 = k
        t = self.tick_s(k)
        self._redraw(t)
        e = self.error
        truth = np.stack((s[X], -s[Y], -s[Z], s[VX], -s[VY], -s[VZ], s[PHI], -s[TH], -s[PSI]))
        reading = truth + e
        reading[8] = (reading[8] + math.pi) % (2.0 * math.pi) - math.pi
        slot = self._ring.shape[0]
        self._ring[k % slot, :9] = reading
        back = np.minimum(self.lag, k - self._k0)
        r = self._ring[(k - back) % slot, :9, np.arange(s.shape[1])].T
        out = s.copy()
        act = self.active
        out[X], out[Y], out[Z] = np.where(act, r[0], s[X]), np.where(act, -r[1], s[Y]), np.where(act, -r[2], s[Z])
        out[VX], out[VY], out[VZ] = (np.where(act, r[3], s[VX]), np.where(act, -r[4], s[VY]),
                                     np.where(act, -r[5], s[VZ]))
        out[PHI], out[TH], out[PSI] = (np.where(act, r[6], s[PHI]), np.where(act, -r[7], s[TH]),
                                       np.where(act, -r[8], s[PSI]))
        return out
