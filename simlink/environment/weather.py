"""Wind for the simulator: steady wind, Dryden turbulence (MIL-F-8785C, low altitude), discrete 1-cosine gusts.

Pure models (facts and formulas: docs/weather.md): time comes in as the physics step `dt_s`,
randomness as a seeded `numpy.random.Generator` (one per vehicle, `vehicle_rng`), no clock, no I/O, no global
state, so lockstep runs are deterministic. Frame: NED world frame (north, east, down), m and m/s; the altitude
above ground is -pos_ned_m[2] (the plant's ground is d = 0). The wind is updated once per physics step (1 kHz)
and held constant across that step's RK4 stages, as ArduPilot's SITL does; the plant uses v_a = v - w.

Conventions: a direction is the one the wind blows FROM, in degrees clockwise from north (METAR, ArduPilot's
SIM_WIND_DIR): wind from 0 deg blows towards the south, w_north < 0. Vertical wind is given up-positive
(`up_mps`, an updraft), so w_down = -up_mps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from companion.control.arrays import SCALAR, piecewise

if TYPE_CHECKING:  # numpy is loaded by the first generator made (a still-air run never needs it)
    import numpy as np

Vec3 = tuple[float, float, float]
FT_M = 0.3048
KT_MPS = 1852.0 / 3600.0
# MIL-F-8785C low-altitude intensity: the wind speed at 20 ft (6.1 m); light / moderate / severe = 15 / 30 / 45 kt
TURBULENCE_W20_MPS = {"none": 0.0, "light": 15.0 * KT_MPS, "moderate": 30.0 * KT_MPS, "severe": 45.0 * KT_MPS}
MIN_ALTITUDE_M = 3.0  # docs/weather.md: h >= 3 m (the scales vanish at the ground)
MAX_ALTITUDE_M = 1000.0 * FT_M  # the low-altitude model holds below 1000 ft; above it we keep its 1000 ft values
MIN_AIRSPEED_MPS = 1.0  # hover rule: V = max(|v_a|, 1 m/s), since tau = L/V diverges at V -> 0
STREAM_WIND, STREAM_SENSORS = 0, 1  # independent random streams per vehicle, so noise never shifts the wind
# Dryden scales, intensities and filter coefficients are recomputed only when the altitude or dt/tau moved by
# more than 0.1 % since they were computed: <= 0.1 % error in tau, <= 0.04 % in sigma, ~3 us saved per step.
REUSE_REL = 1e-3


def vehicle_rng(seed: int, instance: int, stream: int = STREAM_WIND) -> np.random.Generator:
    """The random generator of one vehicle's model: independent streams per (seed, vehicle, purpose)."""
    import numpy as np

    return np.random.default_rng([seed, instance, stream])


def steady_wind_ned_mps(speed_mps: float, from_deg: float, up_mps: float = 0.0) -> Vec3:
    """Horizontal wind of `speed_mps` blowing FROM `from_deg` (clockwise from north), plus an updraft."""
    a = math.radians(from_deg)
    return -speed_mps * math.cos(a), -speed_mps * math.sin(a), -up_mps


def turbulence_w20_mps(level: str | float) -> float:
    """Wind speed at 6 m (20 ft) setting the Dryden intensity: a preset name or an explicit value in m/s."""
    if isinstance(level, str):
        if level not in TURBULENCE_W20_MPS:
            raise ValueError(f"turbulence must be one of {sorted(TURBULENCE_W20_MPS)} or m/s, got {level!r}")
        return TURBULENCE_W20_MPS[level]
    if not (math.isfinite(level) and level >= 0.0):
        raise ValueError(f"turbulence W20 must be a finite speed >= 0, got {level!r}")
    return float(level)


def clamped_altitude_m(alt_m: float, xp: Any = SCALAR) -> float:
    """The altitude the low-altitude model is evaluated at: within [MIN_ALTITUDE_M, MAX_ALTITUDE_M]."""
    return xp.clip(alt_m, MIN_ALTITUDE_M, MAX_ALTITUDE_M)


def dryden_scale_lengths(alt_m: float, xp: Any = SCALAR) -> tuple[float, float]:
    """(L_u = L_v, L_w) [m]: L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (h in ft, clamped)."""
    h = clamped_altitude_m(alt_m, xp) / FT_M
    return h / (0.177 + 0.000823 * h) ** 1.2 * FT_M, h * FT_M


def dryden_scales_m(alt_m: float) -> Vec3:
    """Turbulence scale lengths L_u, L_v, L_w [m]: L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (h in ft)."""
    l_uv, l_w = dryden_scale_lengths(alt_m)
    return l_uv, l_uv, l_w


def dryden_intensities(w20_mps: float, alt_m: float, xp: Any = SCALAR) -> tuple[float, float]:
    """(sigma_u = sigma_v, sigma_w): sigma_w = 0.1 W20, sigma_u = sigma_w / (0.177 + 0.000823 h)^0.4 (h in ft)."""
    h = clamped_altitude_m(alt_m, xp) / FT_M
    s_w = 0.1 * w20_mps
    return s_w / (0.177 + 0.000823 * h) ** 0.4, s_w


def dryden_sigmas_mps(w20_mps: float, alt_m: float) -> Vec3:
    """Turbulence intensities: sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4."""
    s_uv, s_w = dryden_intensities(w20_mps, alt_m)
    return s_uv, s_uv, s_w


def _noise_integrals_series(r: float) -> tuple[float, float, float]:
    """int_0^r s^k e^{-2s} ds, k = 0, 1, 2, by their series (r < 0.01)."""
    return ((r - r * r + 2 * r**3 / 3 - r**4 / 3 + 2 * r**5 / 15),
            (r * r / 2 - 2 * r**3 / 3 + r**4 / 2 - 4 * r**5 / 15 + r**6 / 9),
            (r**3 / 3 - r**4 / 2 + 2 * r**5 / 5 - 2 * r**6 / 9 + 2 * r**7 / 21))


def _noise_integrals_closed(r: float, xp: Any = SCALAR) -> tuple[float, float, float]:
    """int_0^r s^k e^{-2s} ds, k = 0, 1, 2, in closed form (r >= 0.01)."""
    e2 = xp.exp(-2.0 * r)
    return 0.5 * (1.0 - e2), 0.25 - e2 * (0.5 * r + 0.25), 0.25 - e2 * (0.5 * r * r + 0.5 * r + 0.25)


def _second_order_noise(r: float, xp: Any = SCALAR) -> tuple[float, float, float]:
    """Cholesky factor (l11, l21, l22) of the exact one-step noise covariance of the normalized v/w filter.

    In time units of tau the filter is xi' = [[0, 1], [-1, -2]] xi + [0, 1] dW (critically damped, stationary
    covariance I/4); over r = dt/tau the covariance is Q_ij = int_0^r e^{As} b b' e^{A's} ds, with entries
    int s^k e^{-2s} ds (k = 0, 1, 2). Below r = 0.01 their series (5 terms, relative error < 1e-10) replaces the
    closed form, which cancels catastrophically for tiny r (hover: tau up to minutes)."""
    i0, i1, i2 = piecewise(xp, r < 0.01, _noise_integrals_series, lambda x: _noise_integrals_closed(x, xp), r)
    q11, q12, q22 = i2, i1 - i2, i0 - 2.0 * i1 + i2
    l11 = xp.sqrt(q11)
    l21 = q12 / l11
    return l11, l21, xp.sqrt(xp.maximum(q22 - l21 * l21, 0.0))


def dryden_coefficients(dt_s: float, tau_uv_s: float, tau_w_s: float, xp: Any = SCALAR) -> tuple[float, ...]:
    """Exact discretization over dt of the normalized (unit-variance) Dryden filters for correlation times
    tau_uv = L_u/V (u and v: L_u = L_v) and tau_w = L_w/V; the tuple feeds `dryden_advance`."""
    r = dt_s / tau_uv_s
    a = xp.exp(-r)
    b = xp.sqrt(-xp.expm1(-2.0 * r))  # u: AR(1) keeping variance 1
    rw = dt_s / tau_w_s
    aw = xp.exp(-rw)
    return (a, b, a * (1.0 + r), a * r, a * (1.0 - r), *_second_order_noise(r, xp),
            aw * (1.0 + rw), aw * rw, aw * (1.0 - rw), *_second_order_noise(rw, xp))


def stale(value: float, key: float, xp: Any = SCALAR) -> bool:
    """Has `value` moved by more than REUSE_REL from `key`, the value the cached scales or coefficients were
    computed at (a key of -1: never computed)? |value - key| > REUSE_REL key, written without a call."""
    d, tol = value - key, REUSE_REL * key
    return (d > tol) | (-d > tol)


def dryden_advance(state: Sequence, c: Sequence, n: Sequence) -> tuple:
    """One step of the normalized filters: state (xu, v1, v2, w1, w2), coefficients `c`, five N(0,1) draws `n`.

    Arithmetic only, so it runs alike on floats (the simulator) and numpy arrays (many chains, in the tests).
    u = sigma_u xu; v = sigma_v (v1 + sqrt3 v2); w = sigma_w (w1 + sqrt3 w2): each output has variance sigma^2,
    u with autocorrelation exp(-lag/tau), v and w exp(-lag/tau)(1 - lag/(2 tau)) (MIL-F-8785C forms)."""
    xu, v1, v2, w1, w2 = state
    a, b, p11, p12, p22, l11, l21, l22, q11, q12, q22, m11, m21, m22 = c
    return (a * xu + b * n[0],
            p11 * v1 + p12 * v2 + l11 * n[1], -p12 * v1 + p22 * v2 + l21 * n[1] + l22 * n[2],
            q11 * w1 + q12 * w2 + m11 * n[3], -q12 * w1 + q22 * w2 + m21 * n[3] + m22 * n[4])


SQRT3 = math.sqrt(3.0)


def dryden_velocity(state: Sequence, s_uv: float, s_w: float) -> Vec3:
    """(u, v, w) [m/s] of the normalized filters' state at the intensities sigma_u = sigma_v and sigma_w."""
    return s_uv * state[0], s_uv * (state[1] + SQRT3 * state[2]), s_w * (state[3] + SQRT3 * state[4])


def dryden_stationary(rng: np.random.Generator) -> tuple[float, ...]:
    """A draw of the normalized filters' state from their stationary distribution (xu ~ N(0, 1), the v and w
    pairs with covariance I/4): the air was turbulent before the simulation began."""
    xu = rng.standard_normal()
    v1, v2, w1, w2 = (0.5 * rng.standard_normal(4)).tolist()
    return (xu, v1, v2, w1, w2)


def hover_rates(dt_s: float, airspeed_mps: float, l_uv_m: float, l_w_m: float, xp: Any = SCALAR
                ) -> tuple[float, float, float]:
    """(V, dt/tau_uv, dt/tau_w) with the hover rule V = max(|v_a|, 1 m/s) and tau = L/V."""
    v = xp.maximum(airspeed_mps, MIN_AIRSPEED_MPS)
    return v, dt_s * v / l_uv_m, dt_s * v / l_w_m


class Dryden:
    """Dryden turbulence of one vehicle in the turbulence axes (u longitudinal, v lateral, w down), in m/s.

    Starts from the stationary distribution (the air was turbulent before the simulation began), so its
    statistics hold from t = 0. Normal draws are taken from `rng` in fixed blocks (deterministic per seed)."""

    BLOCK = 5 * 1024

    def __init__(self, w20_mps: float, rng: np.random.Generator) -> None:
        self.w20_mps = w20_mps
        self._rng = rng
        self.state: tuple[float, ...] = dryden_stationary(rng)
        self._normals: list[float] = []
        self._i = 0
        self._h_key = -1.0
        self._scales = self._sigmas = (0.0, 0.0)
        self._r_key = (-1.0, -1.0)
        self._coef: tuple[float, ...] = ()

    def step(self, dt_s: float, alt_m: float, airspeed_mps: float) -> Vec3:
        """Advance by dt at altitude `alt_m` and air-relative speed `airspeed_mps`; returns (u, v, w) in m/s."""
        h = clamped_altitude_m(alt_m)
        if stale(h, self._h_key):
            self._h_key = h
            self._scales, self._sigmas = dryden_scale_lengths(h), dryden_intensities(self.w20_mps, h)
        l_uv, l_w = self._scales
        v_mps, r_uv, r_w = hover_rates(dt_s, airspeed_mps, l_uv, l_w)
        k_uv, k_w = self._r_key
        if stale(r_uv, k_uv) or stale(r_w, k_w):
            self._coef = dryden_coefficients(dt_s, l_uv / v_mps, l_w / v_mps)
            self._r_key = (r_uv, r_w)
        i = self._i
        if i + 5 > len(self._normals):
            self._normals, i = self._rng.standard_normal(self.BLOCK).tolist(), 0
        self._i = i + 5
        s = self.state = dryden_advance(self.state, self._coef, self._normals[i:i + 5])
        s_uv, s_w = self._sigmas
        return dryden_velocity(s, s_uv, s_w)


@dataclass(frozen=True)
class Gust:
    """A discrete gust: 1-cosine ramp up to `peak_mps` over `ramp_s`, held, and the mirror ramp down, all within
    [start_s, start_s + duration_s]; horizontal, blowing FROM `dir_deg`. The default ramp, duration/2, is the
    full 1-cosine pulse (peak at mid-duration). MIL-F-8785C: v = (V_m/2)(1 - cos(pi x/d_m)) for 0 <= x <= d_m,
    then V_m; a gust of length d_m met at airspeed V has ramp_s = d_m / V (`gust_ramp_s`)."""

    start_s: float
    duration_s: float
    peak_mps: float
    dir_deg: float = 0.0
    ramp_s: float | None = None
    _to_ne: tuple[float, float] = field(init=False, repr=False, compare=False, default=(0.0, 0.0))

    def __post_init__(self) -> None:
        ramp = 0.5 * self.duration_s if self.ramp_s is None else self.ramp_s
        if not (self.duration_s > 0.0 and 0.0 < ramp <= 0.5 * self.duration_s):
            raise ValueError(f"gust needs duration_s > 0 and 0 < ramp_s <= duration_s / 2, got {self}")
        object.__setattr__(self, "ramp_s", ramp)
        object.__setattr__(self, "_to_ne", steady_wind_ned_mps(1.0, self.dir_deg)[:2])  # unit, downwind

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def speed_mps(self, t_s: float) -> float:
        """The gust's speed at time t (0 outside its interval)."""
        x = t_s - self.start_s
        if x < 0.0 or x > self.duration_s:
            return 0.0
        ramp = self.ramp_s
        x = min(x, self.duration_s - x)
        return self.peak_mps if x >= ramp else 0.5 * self.peak_mps * (1.0 - math.cos(math.pi * x / ramp))

    def velocity_ned_mps(self, t_s: float) -> Vec3:
        """The gust's wind vector at time t."""
        speed = self.speed_mps(t_s)
        return speed * self._to_ne[0], speed * self._to_ne[1], 0.0

    def added(self, n: float, e: float, t_s: float) -> tuple[float, float]:
        """The horizontal wind (n, e) with this gust's at time t added (floats, or arrays of vehicles)."""
        speed = self.speed_mps(t_s)
        return n + speed * self._to_ne[0], e + speed * self._to_ne[1]


def airspeed_mps(vel_ned_mps: Sequence, mean_ned_mps: Sequence, xp: Any = SCALAR) -> float:
    """|v - w_mean|: the air-relative speed that sets the Dryden time scales (the turbulence does not feed its own
    time scale)."""
    van, vae, vad = vel_ned_mps[0] - mean_ned_mps[0], vel_ned_mps[1] - mean_ned_mps[1], vel_ned_mps[2] - mean_ned_mps[2]
    return xp.sqrt(van * van + vae * vae + vad * vad)


def with_turbulence(mean_ned_mps: Sequence, axis: Sequence, uvw_mps: Sequence) -> Vec3:
    """The mean wind plus the turbulence: u along `axis` (the steady wind's horizontal direction), v to its right,
    w down (floats, or arrays of vehicles)."""
    n, e, d = mean_ned_mps
    cx, sx = axis
    u, v, w = uvw_mps
    return n + cx * u - sx * v, e + sx * u + cx * v, d + w


def gust_ramp_s(length_m: float, airspeed_mps: float) -> float:
    """Ramp time of a gust of length d_m met at airspeed V (hover rule: V >= 1 m/s)."""
    return length_m / max(airspeed_mps, MIN_AIRSPEED_MPS)


def gust_train(rng: np.random.Generator, until_s: float, every_s: tuple[float, float] = (20.0, 40.0),
               peak_mps: float = 3.0, ramp_s: float = 5.0, dir_deg: float = 0.0) -> tuple[Gust, ...]:
    """Full 1-cosine gusts starting at uniform random intervals in `every_s` until `until_s` (docs/weather.md
    "gusty": every 20-40 s, V_m = 3 m/s, d_m = 30 m, i.e. a 5 s ramp at 6 m/s mean wind)."""
    out, t = [], 0.0
    while True:
        t += float(rng.uniform(*every_s))
        if t >= until_s:
            return tuple(out)
        out.append(Gust(t, 2.0 * ramp_s, peak_mps, dir_deg))


class Wind:
    """The wind at one vehicle: steady + gusts + Dryden turbulence, in NED m/s, advanced once per physics step.

    `step(dt, pos, vel)` sets `velocity_ned_mps` to the wind for the coming step [time_s, time_s + dt)
    (gusts evaluated at its start) and advances `time_s`. Turbulence rides on the steady wind's horizontal
    direction (u along it, north when calm): MIL-F-8785C aligns u with the relative mean wind, which is the
    steady wind for a hovering vehicle, and a fixed axis keeps the field continuous when the air-relative speed
    passes through zero. The Dryden airspeed is V = |v - w_mean| (w_mean = steady + gusts, `mean_ned_mps`: the
    turbulence does not feed its own time scale). Without turbulence and gusts the wind is constant and `step`
    returns at once (`varying` is False: the plant need not call it)."""

    def __init__(self, steady_ned_mps: Vec3 = (0.0, 0.0, 0.0), w20_mps: float = 0.0,
                 gusts: Sequence[Gust] = (), rng: np.random.Generator | None = None) -> None:
        if w20_mps > 0.0 and rng is None:
            raise ValueError("turbulence needs a seeded generator (vehicle_rng)")
        self.steady_ned_mps = steady_ned_mps
        self.gusts = tuple(sorted(gusts, key=lambda g: g.start_s))
        self.dryden = Dryden(w20_mps, rng) if w20_mps > 0.0 and rng is not None else None
        self.varying = bool(self.gusts) or self.dryden is not None
        self.time_s = 0.0
        self.velocity_ned_mps: Vec3 = steady_ned_mps
        self.mean_ned_mps: Vec3 = steady_ned_mps
        horizontal = math.hypot(steady_ned_mps[0], steady_ned_mps[1])
        self._axis = (steady_ned_mps[0] / horizontal, steady_ned_mps[1] / horizontal) if horizontal else (1.0, 0.0)
        self._next_gust = 0
        self._active: list[Gust] = []
        self._prune_s = math.inf  # the earliest end among the active gusts

    @classmethod
    def from_spec(cls, speed_mps: float = 0.0, from_deg: float = 0.0, up_mps: float = 0.0,
                  turbulence: str | float = "none", gusts: Sequence[Gust] = (),
                  rng: np.random.Generator | None = None) -> Wind:
        """The mission's `[environment]` terms: wind_mps, wind_dir_deg, wind_up_mps, turbulence, gusts."""
        return cls(steady_wind_ned_mps(speed_mps, from_deg, up_mps), turbulence_w20_mps(turbulence), gusts, rng)

    @property
    def still(self) -> bool:
        """No wind at all (the plant may skip the air-relative arithmetic)."""
        return not self.varying and self.steady_ned_mps == (0.0, 0.0, 0.0)

    def step(self, dt_s: float, pos_ned_m: Vec3, vel_ned_mps: Vec3) -> None:
        """The wind for the step [time_s, time_s + dt_s) at the vehicle's position and velocity."""
        t = self.time_s
        self.time_s = t + dt_s
        if not self.varying:
            return
        n, e, d = self.steady_ned_mps
        if self.gusts:
            gusts = self.gusts
            while self._next_gust < len(gusts) and gusts[self._next_gust].start_s <= t:
                g = gusts[self._next_gust]
                self._active.append(g)
                self._prune_s = min(self._prune_s, g.end_s)
                self._next_gust += 1
            if t > self._prune_s:
                self._active = [g for g in self._active if g.end_s >= t]
                self._prune_s = min((g.end_s for g in self._active), default=math.inf)
            for g in self._active:
                n, e = g.added(n, e, t)
        mean = self.mean_ned_mps = (n, e, d)
        if self.dryden is None:
            self.velocity_ned_mps = mean
        else:
            uvw = self.dryden.step(dt_s, -pos_ned_m[2], airspeed_mps(vel_ned_mps, mean))
            self.velocity_ned_mps = with_turbulence(mean, self._axis, uvw)


@dataclass(frozen=True)
class WindSpec:
    """The wind of a mission (`[environment]`), the same for every vehicle; each vehicle draws its own
    turbulence from `vehicle_rng(seed, instance, STREAM_WIND)` (`at_vehicle`)."""

    speed_mps: float = 0.0
    from_deg: float = 0.0
    up_mps: float = 0.0
    turbulence: str | float = "none"
    gusts: tuple[Gust, ...] = ()

    @property
    def still(self) -> bool:
        """No wind at all: no steady wind, no updraft, no turbulence, no gust."""
        return (self.speed_mps == 0.0 and self.up_mps == 0.0 and turbulence_w20_mps(self.turbulence) == 0.0
                and not self.gusts)

    def at_vehicle(self, seed: int, instance: int) -> Wind:
        """The wind model of one vehicle (its own turbulence stream)."""
        return Wind.from_spec(self.speed_mps, self.from_deg, self.up_mps, self.turbulence, self.gusts,
                              vehicle_rng(seed, instance, STREAM_WIND))
