"""The pure weather models against their statistics and formulas: wind (steady, Dryden, gusts), drag, sensors.

Seeds are fixed, so every result is deterministic; each statistical bound is ~5 standard errors (stated where it
is used), so it would hold for almost any seed too. For a stationary Gaussian process observed over T with
correlation time tau, the standard errors used below are (Bartlett): mean sigma sqrt(int rho / T); variance
sigma^2 sqrt(2 int rho^2 / T), with int rho = 2 tau, int rho^2 = tau for rho = exp(-|s|/tau) (Dryden u) and
int rho = tau, int rho^2 = 0.625 tau for rho = exp(-|s|/tau)(1 - |s|/(2 tau)) (Dryden v, w); M independent
chains divide each by sqrt(M).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from scipy.integrate import quad

from companion import frames
from simlink.environment import weather as W
from simlink.environment.sensors import PRESETS, Sensors, SensorSpec, sensor_spec
from simlink.physics.drag import Drag, body_z_ned, terminal_speed_mps

DT = 0.001  # physics step


def bits(values) -> bytes:
    """The exact bit pattern of a sequence of floats (so -0.0 and 0.0 differ)."""
    return struct.pack(f"{len(values)}d", *values)


# ---------------------------------------------------------------------------------------------- steady wind
def test_steady_wind_blows_from_its_direction():
    n, e, d = W.steady_wind_ned_mps(5.0, 0.0)
    assert n == pytest.approx(-5.0) and e == pytest.approx(0.0, abs=1e-12) and d == 0.0  # from north: southward
    n, e, _ = W.steady_wind_ned_mps(5.0, 90.0)
    assert n == pytest.approx(0.0, abs=1e-12) and e == pytest.approx(-5.0)  # from east: westward
    assert W.steady_wind_ned_mps(5.0, 225.0)[:2] == pytest.approx((5.0 / math.sqrt(2), 5.0 / math.sqrt(2)))
    assert W.steady_wind_ned_mps(0.0, 0.0, up_mps=1.5)[2] == -1.5  # an updraft is d < 0
    wind = W.Wind.from_spec(6.0, 0.0, 1.0)
    assert not wind.varying and not wind.still
    wind.step(DT, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    assert wind.velocity_ned_mps == wind.steady_ned_mps and wind.time_s == DT
    assert W.Wind().still


# ---------------------------------------------------------------------------------------------- Dryden
def test_dryden_scales_and_intensities_follow_mil_f_8785c():
    for alt_m in (3.0, 10.0, 50.0, 200.0):
        h = alt_m / 0.3048
        l_u, l_v, l_w = W.dryden_scales_m(alt_m)
        assert l_u == l_v == pytest.approx(h / (0.177 + 0.000823 * h) ** 1.2 * 0.3048, rel=1e-12)
        assert l_w == pytest.approx(alt_m, rel=1e-12)  # L_w = h
        s_u, s_v, s_w = W.dryden_sigmas_mps(8.0, alt_m)
        assert s_w == pytest.approx(0.8) and s_u == s_v == pytest.approx(0.8 / (0.177 + 0.000823 * h) ** 0.4)
    l_u, _, _ = W.dryden_scales_m(10.0)
    s_u, _, s_w = W.dryden_sigmas_mps(1.0, 10.0)
    assert l_u == pytest.approx(67.0, abs=0.5) and s_u / s_w == pytest.approx(1.89, abs=0.005)  # docs/weather.md
    assert W.dryden_scales_m(0.2) == W.dryden_scales_m(3.0)  # h >= 3 m
    assert W.dryden_scales_m(2000.0) == W.dryden_scales_m(304.8)  # the low-altitude model stops at 1000 ft
    kt = 1852.0 / 3600.0
    assert [W.turbulence_w20_mps(x) for x in ("none", "light", "moderate", "severe")] == pytest.approx(
        [0.0, 15 * kt, 30 * kt, 45 * kt])
    assert W.turbulence_w20_mps(4.0) == 4.0
    with pytest.raises(ValueError):
        W.turbulence_w20_mps("gale")


@pytest.mark.parametrize("r", [1e-7, 1e-4, 1e-3, 0.0099, 0.01, 0.05, 0.5, 3.0, 30.0])
def test_exact_step_covariance_of_the_second_order_filter(r):
    """Series (r < 0.01) and closed form against quadrature of Q = int_0^r e^{As} b b' e^{A's} ds."""
    integ = [quad(lambda s, k=k: s**k * math.exp(-2 * s), 0.0, r, epsabs=0, epsrel=1e-13)[0] for k in range(3)]
    q11, q12, q22 = integ[2], integ[1] - integ[2], integ[0] - 2 * integ[1] + integ[2]
    l11, l21, l22 = W._second_order_noise(r)
    assert (l11 * l11, l11 * l21, l21 * l21 + l22 * l22) == pytest.approx((q11, q12, q22), rel=1e-8)
    if r == 30.0:  # a step much longer than tau draws the stationary covariance I/4
        assert (l11, l21, l22) == pytest.approx((0.5, 0.0, 0.5), abs=1e-9)


def _ensemble(dt_s: float, tau_uv_s: float, tau_w_s: float, chains: int, steps: int, seed: int) -> np.ndarray:
    """Normalized outputs (u, v, w) of `chains` independent filters, shape (steps + 1, 3, chains), from the very
    `dryden_advance` the simulator runs, started stationary as `Dryden` is."""
    rng = np.random.default_rng(seed)
    c = W.dryden_coefficients(dt_s, tau_uv_s, tau_w_s)
    state = (rng.standard_normal(chains), *(0.5 * rng.standard_normal((4, chains))))
    out = np.empty((steps + 1, 3, chains))
    for k in range(steps + 1):
        xu, v1, v2, w1, w2 = state
        out[k] = (xu, v1 + W.SQRT3 * v2, w1 + W.SQRT3 * w2)
        state = W.dryden_advance(state, c, rng.standard_normal((5, chains)))
    return out


def _autocorr(x: np.ndarray, k: int) -> float:
    """Correlation of x_t and x_{t+k} (time on axis 0) about the known mean 0: a sample mean would bias it by
    ~ mean^2 / var, which at the 1 kHz one-step lag is larger than the effect measured."""
    a, b = x[:-k], x[k:]
    return float(np.sum(a * b) / math.sqrt(np.sum(a * a) * np.sum(b * b)))


def _rho(lag_s: float, tau_s: float, first_order: bool) -> float:
    x = lag_s / tau_s
    return math.exp(-x) if first_order else math.exp(-x) * (1.0 - 0.5 * x)


def test_dryden_output_mean_variance_and_autocorrelation():
    """h = 3 m, V = 15 m/s: tau_uv = L_u/V = 1.51 s, tau_w = 0.20 s. 2000 chains x 20 s at dt = 20 ms (the
    discretization is exact for any dt: r_uv = 0.013 and r_w = 0.1 use the closed form, the 1 kHz test below
    the series). Standard errors (module docstring, M T = 40000 s): variance u 0.9 %, v 0.7 %, w 0.25 %;
    mean u 0.009 sigma, v 0.006, w 0.002; autocorrelation at lag tau <~ 0.01. Bounds: 5 % / 0.05 / 0.05."""
    l_uv, _, l_w = W.dryden_scales_m(3.0)
    tau = (l_uv / 15.0, l_uv / 15.0, l_w / 15.0)
    assert tau[0] == pytest.approx(1.51, abs=0.01) and tau[2] == pytest.approx(0.2)
    dt = 0.02
    y = _ensemble(dt, tau[0], tau[2], chains=2000, steps=1000, seed=12)
    for axis, name in enumerate("uvw"):
        x = y[:, axis, :]
        assert abs(x.mean()) < 0.05, name  # unit sigma: the normalized output
        assert x.var() == pytest.approx(1.0, rel=0.05), name
        for lag_tau in (0.5, 1.0, 2.0):
            k = round(lag_tau * tau[axis] / dt)
            rho = _autocorr(x, k)
            assert rho == pytest.approx(_rho(k * dt, tau[axis], axis == 0), abs=0.05), (name, lag_tau, rho)
    # scaled by the intensities it is the turbulence in m/s: sigma_u, sigma_w for moderate turbulence at 3 m
    s_u, _, s_w = W.dryden_sigmas_mps(W.turbulence_w20_mps("moderate"), 3.0)
    assert (s_u * y[:, 0]).std() == pytest.approx(s_u, rel=0.03) and (s_w * y[:, 2]).std() == pytest.approx(
        s_w, rel=0.03)


def test_dryden_at_the_physics_step():
    """dt = 1 ms (r = 6.6e-4 and 5e-3: the series branch), 1000 chains x 2 s: variance SEs u 3.9 %, v 3.1 %,
    w 1.1 %; bounds 15 % / 15 % / 6 %. The one-step correlation rho(dt) (x_{t+1} = rho x_t + fresh noise, so
its SE is sqrt(1 - rho^2 / N) <= 9e-5 over N = 2e6 pairs) within 4e-4: e^{-r} for u, e^{-r}(1 - r/2) for v, w
(for w the first-order value would be 2.5e-3 off)."""
    l_uv, _, l_w = W.dryden_scales_m(3.0)
    tau = (l_uv / 15.0, l_uv / 15.0, l_w / 15.0)
    y = _ensemble(DT, tau[0], tau[2], chains=1000, steps=2000, seed=7)
    for axis, tol in ((0, 0.15), (1, 0.15), (2, 0.06)):
        x = y[:, axis, :]
        assert x.var() == pytest.approx(1.0, rel=tol)
        assert _autocorr(x, 1) == pytest.approx(_rho(DT, tau[axis], axis == 0), abs=4e-4)


def test_dryden_object_runs_the_tested_core_with_the_hover_rule():
    """`Dryden.step` is `dryden_advance` on its own draws, bit for bit; below 1 m/s it uses V = 1 m/s and below
    3 m the 3 m scales, so a hovering vehicle near the ground gets the same turbulence as at (3 m, 1 m/s)."""
    hover = W.Dryden(7.0, np.random.default_rng(3))
    ref = W.Dryden(7.0, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    state = (rng.standard_normal(), *(0.5 * rng.standard_normal(4)).tolist())
    normals = rng.standard_normal(W.Dryden.BLOCK).tolist()
    l_uv, _, l_w = W.dryden_scales_m(3.0)
    s_uv, _, s_w = W.dryden_sigmas_mps(7.0, 3.0)
    c = W.dryden_coefficients(DT, l_uv / 1.0, l_w / 1.0)
    for k in range(1000):
        got = hover.step(DT, 0.5, 0.3)
        assert got == ref.step(DT, 3.0, 1.0)
        state = W.dryden_advance(state, c, normals[5 * k:5 * k + 5])
        assert got == (s_uv * state[0], s_uv * (state[1] + W.SQRT3 * state[2]), s_w * (state[3] + W.SQRT3 * state[4]))
    # coefficients are reused while dt/tau stays within 0.1 % of the last computed value, recomputed beyond
    dry = W.Dryden(7.0, np.random.default_rng(3))
    dry.step(DT, 10.0, 6.0)
    coef = dry._coef
    dry.step(DT, 10.0, 6.0 * (1 + 9e-4))
    assert dry._coef is coef
    v = 6.0 * (1 + 1.1e-3)
    dry.step(DT, 10.0, v)
    assert dry._coef == W.dryden_coefficients(DT, W.dryden_scales_m(10.0)[0] / v, W.dryden_scales_m(10.0)[2] / v)


def test_wind_adds_turbulence_along_the_steady_wind():
    """u lies along the steady wind's horizontal direction, v to its right, w down, on top of the steady wind."""
    wind = W.Wind.from_spec(5.0, 135.0, 0.5, "light", rng=W.vehicle_rng(1, 0))
    dry = W.Dryden(W.turbulence_w20_mps("light"), W.vehicle_rng(1, 0))
    sn, se, sd = wind.steady_ned_mps
    ax = (sn / 5.0, se / 5.0)  # towards the north-west
    pos, vel = (0.0, 0.0, -8.0), (1.0, -2.0, 0.3)
    for _ in range(200):
        wind.step(DT, pos, vel)
        u, v, w = dry.step(DT, 8.0, math.dist(vel, wind.steady_ned_mps))
        assert wind.velocity_ned_mps == pytest.approx(
            (sn + ax[0] * u - ax[1] * v, se + ax[1] * u + ax[0] * v, sd + w), abs=1e-12)


# ---------------------------------------------------------------------------------------------- gusts
def test_one_minus_cosine_gust_shape():
    g = W.Gust(start_s=2.0, duration_s=10.0, peak_mps=3.0, dir_deg=90.0, ramp_s=3.0)
    assert g.speed_mps(1.999) == 0.0 and g.speed_mps(2.0) == 0.0 and g.speed_mps(12.001) == 0.0
    for x in np.linspace(0.0, 3.0, 31):  # (V_m/2)(1 - cos(pi x/d_m)) on the ramp up, mirrored on the ramp down
        assert g.speed_mps(2.0 + x) == pytest.approx(1.5 * (1.0 - math.cos(math.pi * x / 3.0)), abs=1e-12)
        assert g.speed_mps(12.0 - x) == pytest.approx(1.5 * (1.0 - math.cos(math.pi * x / 3.0)), abs=1e-12)
    assert g.speed_mps(3.5) == pytest.approx(1.5)  # half the peak at mid-ramp
    assert g.speed_mps(5.0) == 3.0 and g.speed_mps(7.0) == 3.0 and g.speed_mps(9.0) == 3.0  # peak from the ramp's end
    n, e, _ = g.velocity_ned_mps(6.0)
    assert n == pytest.approx(0.0, abs=1e-12) and e == pytest.approx(-3.0)  # from the east: blows west
    full = W.Gust(0.0, 4.0, 2.0)  # default ramp: the full 1-cosine pulse, peak at mid-duration
    assert full.speed_mps(2.0) == 2.0 and full.speed_mps(1.0) == pytest.approx(1.0)
    assert W.gust_ramp_s(30.0, 6.0) == 5.0 and W.gust_ramp_s(30.0, 0.2) == 30.0
    with pytest.raises(ValueError):
        W.Gust(0.0, 4.0, 2.0, ramp_s=2.5)


def test_gusts_add_to_the_steady_wind_at_each_step_start():
    gusts = [W.Gust(0.5, 1.0, 2.0, 0.0), W.Gust(0.8, 0.4, 1.0, 90.0)]
    wind = W.Wind(W.steady_wind_ned_mps(4.0, 180.0), gusts=gusts)
    for _ in range(2000):
        t = wind.time_s
        wind.step(DT, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))
        g0, g1 = gusts[0].velocity_ned_mps(t), gusts[1].velocity_ned_mps(t)
        expect = (4.0 + g0[0] + g1[0], g0[1] + g1[1], 0.0)
        assert wind.velocity_ned_mps == pytest.approx(expect, abs=1e-9), t
        assert wind.mean_ned_mps == wind.velocity_ned_mps  # no turbulence: the mean is the wind
    train = W.gust_train(np.random.default_rng(5), 600.0)
    starts = [g.start_s for g in train]
    assert 15 <= len(train) <= 30 and all(20.0 <= b - a <= 40.0 for a, b in zip([0.0] + starts, starts))
    assert train == W.gust_train(np.random.default_rng(5), 600.0)


# ---------------------------------------------------------------------------------------------- drag
def test_drag_opposes_the_air_relative_velocity():
    drag = Drag()
    rng = np.random.default_rng(4)
    for _ in range(500):
        v, w = tuple(rng.normal(0, 5, 3)), tuple(rng.normal(0, 5, 3))
        bz = body_z_ned(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-math.pi, math.pi))
        f = drag.force_ned_n(v, w, bz)
        assert np.dot(f, np.subtract(v, w)) < 0.0
    f = drag.force_ned_n((0.0, 0.0, 0.0), W.steady_wind_ned_mps(6.0, 0.0))  # at rest, 6 m/s from the north
    assert f == pytest.approx((-(0.65 * 0.39 * 6.0 + 0.012 * 36.0), 0.0, 0.0))  # v_a = (6, 0, 0): pushed south
    # level, flow along body x: F = -(m k + c_xy |v|) v; along body z: c_z
    assert drag.force_ned_n((3.0, 0.0, 0.0), (0.0, 0.0, 0.0)) == pytest.approx((-(0.2535 + 0.036) * 3.0, 0, 0))
    assert drag.force_ned_n((0.0, 0.0, 2.0), (0.0, 0.0, 0.0)) == pytest.approx((0, 0, -(0.2535 + 0.048) * 2.0))
    assert drag.force_ned_n((1.0, 2.0, 3.0), (1.0, 2.0, 3.0)) == (0.0, 0.0, 0.0)
    assert not Drag.none().active and drag.active
    assert drag.accel_ned_mps2((3.0, 0.0, 0.0), (0.0, 0.0, 0.0))[0] == pytest.approx(-(0.39 + 0.036 / 0.65) * 3.0)


def test_body_z_axis_is_the_plants_thrust_axis():
    """The plant's thrust acceleration direction (paper frame, z up) converted to NED is -b3 (FRD z down)."""
    for phi, theta, psi in ((0.1, -0.2, 0.7), (-0.3, 0.25, -2.0), (0.0, 0.0, 1.0)):
        up_nwu = (math.cos(phi) * math.sin(theta) * math.cos(psi) + math.sin(phi) * math.sin(psi),
                  math.cos(phi) * math.sin(theta) * math.sin(psi) - math.sin(phi) * math.cos(psi),
                  math.cos(phi) * math.cos(theta))
        b3 = body_z_ned(*frames.euler_nwu_to_ned(phi, theta, psi))
        assert np.negative(frames.nwu_to_ned(*up_nwu)) == pytest.approx(b3, abs=1e-12)


def test_terminal_speed_at_30_and_45_deg():
    """docs/weather.md: 9.8 m/s at 30 deg, 14.7 m/s at 45 deg with the defaults (its rounding: the quadratic
    m g tan(tilt) = m k v + c v^2 gives 9.891 and 14.794); tolerance 1.5 %. A point mass at that tilt with the
    full body-frame drag (c_z included) and the thrust holding altitude settles there too (to 1e-6)."""
    drag = Drag()
    for deg, ref in ((30.0, 9.8), (45.0, 14.7)):
        tilt = math.radians(deg)
        v_t = terminal_speed_mps(drag, tilt)
        assert v_t == pytest.approx(ref, rel=0.015)
        b3 = body_z_ned(0.0, -tilt, 0.0)  # nose down, flying north
        v = 0.0
        for _ in range(6000):  # 60 s of explicit Euler at 10 ms: tau = 1/(k + 2 c v/m) < 2.6 s
            f = drag.force_ned_n((v, 0.0, 0.0), (0.0, 0.0, 0.0), b3)
            thrust = (0.65 * 9.81 + f[2]) / b3[2]  # vertical balance: -T b3_d + m g + F_d = 0
            v += 0.01 * (-thrust * b3[0] + f[0]) / 0.65
        assert v == pytest.approx(v_t, rel=1e-6)


# ---------------------------------------------------------------------------------------------- sensors
def test_perfect_sensors_return_the_truth_bitwise():
    sensors = Sensors(sensor_spec("perfect"))
    for t, pos, vel, att in ((0.0, (-0.0, 1e-300, -3.5), (0.1, -0.0, 5e-324), (-0.0, 0.3, math.pi)),
                             (0.02, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.1, 0.2, -math.pi))):
        r = sensors.measure(t, pos, vel, att)
        assert r.stamp_s == t and r.pos_ned_m is pos and r.vel_ned_mps is vel and r.att_rad is att
        assert bits(r.pos_ned_m + r.vel_ned_mps + r.att_rad) == bits(pos + vel + att)
    assert PRESETS["perfect"].perfect and not PRESETS["gps"].perfect


def test_white_noise_std_and_whiteness():
    """20000 independent samples: the std's relative SE is 1/sqrt(2N) = 0.5 % (bound 3 %); lag-1 correlation
    SE 1/sqrt(N) = 0.007 (bound 0.035); means SE sigma/sqrt(N) (bound 5 SE)."""
    spec = SensorSpec(pos_white_m=(0.1, 0.1, 0.2), vel_white_mps=(0.05, 0.05, 0.05), att_white_rad=(0.01,) * 3)
    sensors = Sensors(spec, W.vehicle_rng(9, 0, W.STREAM_SENSORS))
    n = 20000
    rows = np.array([sum(sensors.measure(k * 0.02, (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), (0.0, 0.1, 0.2))[1:], ())
                     for k in range(n)])
    err = rows - np.array([1.0, 2.0, -3.0, 0.5, 0.0, 0.0, 0.0, 0.1, 0.2])
    sig = np.array([*spec.pos_white_m, *spec.vel_white_mps, *spec.att_white_rad])
    assert err.std(axis=0) == pytest.approx(sig, rel=0.03)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * sig / math.sqrt(n))
    lag1 = np.mean(err[:-1] * err[1:], axis=0) / err.var(axis=0)
    assert np.all(np.abs(lag1) < 0.035)


def test_gauss_markov_bias_stationary_std_and_correlation_time():
    """3000 independent sensors (bias only: sigma_b 1/1/2 m, tau 30 s), observed at 0, tau, 2 tau and on a 1 s
    grid. Stationary std SE 1/sqrt(2M) = 1.3 % (bound 6 %); correlation at lag tau e^-1, at 2 tau e^-2, SE
    (1 - rho^2)/sqrt(M) < 0.017 (bound 0.07). Exact over any dt: 30 steps of 1 s give the same law."""
    spec = SensorSpec(pos_bias_m=(1.0, 1.0, 2.0), bias_tau_s=30.0)
    m = 3000
    coarse, fine = [], []
    for i in range(m):
        s = Sensors(spec, W.vehicle_rng(21, i, W.STREAM_SENSORS))
        coarse.append([s.measure(t, (0.0, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3).pos_ned_m for t in (0.0, 30.0, 60.0)])
        s = Sensors(spec, W.vehicle_rng(22, i, W.STREAM_SENSORS))
        fine.append([s.measure(float(t), (0.0, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3).pos_ned_m for t in range(31)])
    for b in (np.array(coarse), np.array(fine)[:, [0, 30]]):  # (sensor, time, axis)
        assert b.std(axis=0) == pytest.approx(np.tile([1.0, 1.0, 2.0], (b.shape[1], 1)), rel=0.06)
        rho = np.mean(b[:, 0] * b[:, 1], axis=0) / np.sqrt(b[:, 0].var(axis=0) * b[:, 1].var(axis=0))
        assert rho == pytest.approx([math.exp(-1.0)] * 3, abs=0.07)
    b = np.array(coarse)
    rho2 = np.mean(b[:, 0] * b[:, 2], axis=0) / np.sqrt(b[:, 0].var(axis=0) * b[:, 2].var(axis=0))
    assert rho2 == pytest.approx([math.exp(-2.0)] * 3, abs=0.07)


def test_latency_delays_a_step_by_exactly_the_latency():
    sensors = Sensors(SensorSpec(latency_s=0.1))  # noise-free, so no generator needed
    seen = []
    for k in range(2000):
        t = k * DT
        x = 1.0 if k >= 1000 else 0.0
        r = sensors.measure(t, (x, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        seen.append(r.pos_ned_m[0])
        assert r.stamp_s == (max(k - 100, 0) * DT)
    assert seen.index(1.0) == 1100 and all(s == 0.0 for s in seen[:1100]) and all(s == 1.0 for s in seen[1100:])


def test_gps_error_is_redrawn_at_the_fix_rate():
    """gps: 5 Hz fixes, 100 ms late; sampled at 50 Hz the error changes only at multiples of 0.2 s."""
    sensors = Sensors.preset("gps", seed=3, instance=1)
    errors = []
    for k in range(200):
        t = k * 0.02
        r = sensors.measure(t, (t, 0.0, -10.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        if k >= 5:
            assert r.stamp_s == pytest.approx(t - 0.1)
        errors.append(r.pos_ned_m[0] - r.stamp_s)
    changes = [k for k in range(1, 200) if errors[k] != pytest.approx(errors[k - 1], abs=1e-12)]
    assert changes and all((k - 5) % 10 == 0 for k in changes)  # (k * 20 ms - 100 ms) on the 200 ms grid


# ---------------------------------------------------------------------------------------------- determinism
def _wind_run(seed: int, instance: int) -> list[float]:
    wind = W.Wind.from_spec(6.0, 30.0, 0.0, "moderate", [W.Gust(0.2, 0.5, 2.0, 10.0)],
                            W.vehicle_rng(seed, instance))
    out: list[float] = []
    for k in range(1000):
        wind.step(DT, (0.0, 0.0, -10.0), (0.001 * k, 0.0, 0.0))
        out.extend(wind.velocity_ned_mps)
    return out


def _sensor_run(seed: int, instance: int) -> list[float]:
    sensors = Sensors.preset("rtk", seed, instance)
    return [x for k in range(200) for x in sum(sensors.measure(k * 0.02, (1.0, 2.0, -3.0), (0.0,) * 3,
                                                               (0.0, 0.0, 0.5))[1:], ())]


def test_same_seed_same_bits_other_vehicle_other_weather():
    assert bits(_wind_run(1, 0)) == bits(_wind_run(1, 0))
    assert bits(_sensor_run(1, 0)) == bits(_sensor_run(1, 0))
    assert _wind_run(1, 0) != _wind_run(1, 1) and _wind_run(1, 0) != _wind_run(2, 0)
    assert _sensor_run(1, 0) != _sensor_run(1, 1)
    # the streams are independent: a vehicle's wind does not depend on whether its sensors draw noise
    assert W.vehicle_rng(1, 0).standard_normal() != W.vehicle_rng(1, 0, W.STREAM_SENSORS).standard_normal()


def test_everything_off_is_inert():
    wind, drag = W.Wind.from_spec(), Drag.none()
    assert wind.still and not wind.varying and not drag.active
    wind.step(DT, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0))
    assert wind.velocity_ned_mps == (0.0, 0.0, 0.0)
    assert drag.force_ned_n((3.0, 2.0, 1.0), wind.velocity_ned_mps) == (-0.0, -0.0, -0.0)
    with pytest.raises(ValueError):
        W.Wind(w20_mps=5.0)  # turbulence without a seeded generator
    with pytest.raises(ValueError):
        Sensors(sensor_spec("gps"))
