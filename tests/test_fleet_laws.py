"""The fleet runs the flight software's and the simulator's formulas themselves, written once over an array
namespace (companion/control/arrays.py): each is called here with numpy on arrays of vehicles and with SCALAR
on floats, on seeded random inputs that reach every branch (clips, guards, series), and the two must agree. What
this pins is the namespace (numpy's where/clip/minimum/maximum against SCALAR's, a guarded branch finite for
every input), the fleet's own structure around the formulas (its peer means over each mission, the RK4 and the
loop of its plant against the simulator's hand-inlined hot path, its Dryden coefficients on the vehicles that
need them) and the state layout both share.

Tolerance: both sides do the same float64 operations in the same order; numpy's sin/cos/exp/log may differ
from libm by 1 ulp (relative 1.1e-16), which the few operations after them grow by at most a few ulps of the
largest intermediate value: TOL = 1e-12 relative to max(1, |value|) leaves ~1e4 of margin, while any difference
of structure (a skipped term that is not zero, another order of the RK4 stages) is orders of magnitude larger.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control import filters
from companion.control import rendezvous as rv
from companion.control import translation as tr
from mission.engines.fleet import control as fc
from mission.engines.fleet import laws as lw
from mission.engines.fleet.plant import Plant, PlantParams
from simlink.environment import weather as sw
from simlink.physics.attitude import AttitudeGains, fly_attitude
from simlink.physics.dynamics import Airframe, Model

TOL = 1e-12
N = 400
RNG = np.random.default_rng(2026)


def close(a, b, tol: float = TOL) -> None:  # noqa: ANN001
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert np.all(np.abs(a - b) <= tol * np.maximum(1.0, np.abs(b))), np.max(np.abs(a - b))


def _plant(model: Model, gains: AttitudeGains, drag: tuple[float, float, float], s: np.ndarray) -> Plant:
    prm = PlantParams(model.a1, model.a2, model.a3, model.a4, model.a5, model.b1, model.b2, model.b3, model.omega_r,
                      model.inv_m, model.airframe.mass_kg * model.g, model.g, gains.k1, gains.k2,
                      model.airframe.max_thrust_n, *drag)
    return Plant(prm, s, np.zeros(s.shape[1], dtype=bool), 0.001, 2)


def _states(n: int) -> np.ndarray:
    """Simulator-order states: tilted up to 0.6 rad, spinning, moving, well above the ground."""
    s = RNG.uniform(-1, 1, (n, 12)) * [0.6, 3, 0.6, 3, 3, 2, 1, 3, 20, 5, 20, 5]
    s[:, 6] += 5.0  # z > 0
    return s


@pytest.mark.parametrize("omega_r", [0.0, 300.0])
def test_plant_fly_equals_the_simulators_fused_offboard_loop(omega_r: float) -> None:
    """20 steps (inner loop every 2nd) from random states to random setpoints: simlink.attitude.fly_attitude."""
    model = Model(Airframe(omega_r_radps=omega_r, ix_kgm2=7.0e-3))  # Ix != Iy: a5 != 0, every term live
    gains = AttitudeGains()
    s = _states(N)
    thrust = RNG.uniform(0.0, 1.0, N)
    sp = RNG.uniform(-0.5, 0.5, (3, N))
    plant = _plant(model, gains, (0.0, 0.0, 0.0), s.T.copy())
    assert plant.prm.gyro == (omega_r != 0.0) and plant.prm.yaw_coupling
    plant.fly(40, 20, thrust, sp[0], sp[1], sp[2])
    for i in range(N):
        ref, *_ = fly_attitude(model, gains, tuple(s[i]), (0.0,) * 4, thrust[i] * model.airframe.max_thrust_n,
                               sp[0, i], sp[1, i], sp[2, i], 40, 20, 2, 0.001, math.inf, 1.0)
        close(plant.s[:, i], ref)


def test_plant_drag_step_equals_the_simulators_rk4_air() -> None:
    model = Model(Airframe())
    k_lin, qxy, qz = 0.39, 0.012, 0.024
    c_xy, c_dz = qxy / 0.65, (qz - qxy) / 0.65
    s = _states(N)
    wind = RNG.uniform(-8, 8, (3, N))
    u = RNG.uniform(-1, 1, (4, N)) * [[12], [0.1], [0.1], [0.05]]
    plant = _plant(model, AttitudeGains(), (k_lin, c_xy, c_dz), s.T.copy())
    plant.f = u[0] * model.inv_m
    plant.bu = np.stack((model.b1 * u[1], model.b2 * u[2], model.b3 * u[3]))
    plant._rk4((*wind, k_lin, c_xy, c_dz))
    for i in range(N):
        ref = model.rk4_air(tuple(s[i]), *u[:, i], 0.001, tuple(wind[:, i]), k_lin, c_xy, c_dz)
        close(plant.s[:, i], ref)


def test_unicycle_start() -> None:
    x, y = RNG.uniform(-25, 25, (2, N))
    heading = np.where(RNG.uniform(size=N) < 0.5, np.nan, RNG.uniform(-2 * math.pi, 2 * math.pi, N))
    out = rv.unicycle_start(x, y, 1.5, -2.0, heading, np)
    for i in range(N):
        p = rv.polar_from_start((x[i], y[i]), (1.5, -2.0), None if math.isnan(heading[i]) else heading[i])
        close([a[i] for a in out], [p.rho_m, p.gamma_rad, p.delta_rad])


def test_unicycle_step_and_reference() -> None:
    g = rv.UnicycleGains(0.2, 1.0, 1.0)
    rho = RNG.uniform(0.01, 30, N)
    gam = RNG.uniform(-1.5, 1.5, N) * np.where(RNG.uniform(size=N) < 0.3, 1e-5, 1.0)  # series branch too
    dl = RNG.uniform(-3, 3, N)
    k = RNG.uniform(0.5, 1.6, N)
    k_dot = RNG.uniform(-2, 2, N)
    st = rv.unicycle_step(rho, gam, dl, k, g, 0.02, np)
    ref = rv.unicycle_reference(*st, k, g, 1.5, -2.0, k_dot, np)
    for i in range(N):
        p = rv.step(rv.Polar(rho[i], gam[i], dl[i]), k[i], g, 0.02)
        close([a[i] for a in st], [p.rho_m, p.gamma_rad, p.delta_rad])
        r = rv.reference(p, k[i], g, (1.5, -2.0), k_dot[i])
        close([a[i] for a in ref], [*r.pos_xy_m, *r.vel_xy_mps, *r.acc_xy_mps2])


def test_gains_paper_logn_and_dk_dt() -> None:
    """Per mission (sizes 1..5, rho down to 0 and below the ln guard): each vehicle's gain from its peers."""
    sizes = np.array([1, 2, 3, 4, 5] * 10)
    grp = lw.Groups(sizes)
    n = int(sizes.sum())
    rho = RNG.uniform(0, 25, n) * np.where(RNG.uniform(size=n) < 0.1, 1e-4, 1.0)
    gam = RNG.uniform(-1.6, 1.6, n)
    gam[::7] = math.pi / 2 - 1e-3  # cos^2 < cos2_min: the clip guard
    p = rv.LognParams()
    paper = lw.paper_gain(rho, grp)
    e = lw.logn_disagreement(filters.log_guarded(rho, p.rho_min_m, np), grp)
    logn = rv.logn_gain_of(e, gam, p, np)
    e_rate = RNG.uniform(-1, 1, n)
    rate = rv.logn_gain_rate(logn, e, e_rate, gam[::-1], 0.02, p, np)
    for a, size in zip(grp.starts, sizes):
        for i in range(a, a + size):
            peers = [rho[j] for j in range(a, a + size) if j != i]
            close(paper[i], rv.paper_gain(rho[i], peers))
            ei = rv.logn_disagreement(rho[i], peers, p)
            close(e[i], ei)
            close(logn[i], rv.logn_gain(rho[i], peers, gam[i], p))
            close(rate[i], rv.logn_gain_rate(logn[i], ei, e_rate[i], gam[::-1][i], 0.02, p))


def test_translation_control_and_observer() -> None:
    gains = tr.TranslationGains(observer_pole_radps=4.0)
    model = tr.VehicleModel()
    pos = RNG.uniform(-20, 20, (3, N))
    vel = RNG.uniform(-6, 6, (3, N))
    att = RNG.uniform(-0.6, 0.6, (3, N))
    ref = tuple(RNG.uniform(-20, 20, (6, N)) * [[1], [1], [0.3], [0.3], [0.5], [0.5]])
    dist = RNG.uniform(-3, 3, (3, N))
    o = fc.Observer(RNG.uniform(-6, 6, (3, N)), dist.copy(), RNG.uniform(0, 12.7, N), RNG.uniform(-1, 1, (3, N)))
    o0 = fc.Observer(o.vel.copy(), o.dist.copy(), o.thrust_n.copy(), o.e3.copy())
    e3 = fc.thrust_axis(*att)
    fc.observe(o, vel, e3, 0.02, gains, model)
    out = tr.attitude_thrust(pos, vel, att[0], att[1], ref[0:2], ref[2:4], ref[4:6], 1.5, 0.0, gains, model, o.dist,
                             np)
    for i in range(N):
        close(e3[:, i], tr.thrust_axis(*att[:, i]))
        so = tr.Observer(1000, tuple(o0.vel[:, i]), tuple(o0.dist[:, i]), o0.thrust_n[i], tuple(o0.e3[:, i]))
        so = tr.observe(so, tuple(vel[:, i]), tuple(att[:, i]), 1020, gains, model)
        close(o.vel[:, i], so.vel_mps)
        close(o.dist[:, i], so.dist_mps2)
        c = tr.control(tuple(pos[:, i]), tuple(vel[:, i]), att[0, i], att[1, i], (ref[0][i], ref[1][i]),
                       (ref[2][i], ref[3][i]), (ref[4][i], ref[5][i]), 1.5, 0.0, gains, model, so.dist_mps2)
        close([np.broadcast_to(a, (N,))[i] for a in out], [c.phi_rad, c.theta_rad, c.psi_rad, c.thrust_norm])
    assert np.any(np.abs(out[0]) >= gains.max_tilt_rad - 1e-12)  # the tilt clip was exercised


def test_distance_filter() -> None:
    value, rate = RNG.uniform(-3, 3, N), RNG.uniform(-1, 1, N)
    rho = RNG.uniform(0, 25, N)
    f = fc.LogTrack(value.copy(), rate.copy())
    out = fc.filter_rho(f, rho, 0.02, 5.0)
    for i in range(N):
        s = filters.filter_rho(filters.RhoFilter(filters.Track(value[i], rate[i], 980)), rho[i], 1000, 5.0)
        close([out[i], f.rate[i]], [s.rho_m, s.log_rate])


# The Dryden noise factors come from the closed form i2 = 0.25 - e^{-2r}(r^2/2 + r/2 + 1/4) ~ r^3/3 (used from
# r = 0.01 up): a 1-ulp difference in exp is amplified by 0.25 / i2 <= 7.5e5, then once more in the Cholesky's
# q22 - l21^2: up to ~1e-10 relative (measured 7.7e-11), so those entries get NOISE_TOL; the rest TOL.
NOISE_TOL = 1e-9
NOISE_ROWS = [5, 6, 7, 11, 12, 13]


def test_dryden_coefficients_both_branches() -> None:
    tau_uv = np.exp(RNG.uniform(-2, 6, N))  # r = dt / tau from 1e-6 (series) to 0.007 and past 0.01
    tau_w = np.exp(RNG.uniform(-6, 3, N))
    out = np.array(sw.dryden_coefficients(0.001, tau_uv, tau_w, np))
    assert np.any(0.001 / tau_w > 0.01) and np.any(0.001 / tau_uv < 0.01)
    filt = [i for i in range(14) if i not in NOISE_ROWS]
    calm = tau_w > 0.1  # every r below 0.01: the fleet's unmasked path
    out_calm = np.array(sw.dryden_coefficients(0.001, tau_uv[calm], tau_w[calm], np))
    for got, tu, tw in ((out, tau_uv, tau_w), (out_calm, tau_uv[calm], tau_w[calm])):
        for i in range(tu.size):
            ref = np.array(sw.dryden_coefficients(0.001, tu[i], tw[i]))
            close(got[filt, i], ref[filt])
            close(got[NOISE_ROWS, i], ref[NOISE_ROWS], NOISE_TOL)


def test_fleet_wind_is_the_simulators_wind_per_vehicle() -> None:
    """FleetAir (the fleet's bookkeeping of many vehicles: which recompute their scales and coefficients, block
    draws, gusts per group) against each vehicle's simulator Wind stepped alone, over moving states that cross
    the reuse rule's threshold, the altitude clamp and the hover rule."""
    from mission.engines.fleet.weather import FleetAir
    from simlink.physics.dynamics import VX, VY, VZ, X, Y, Z

    specs = [sw.WindSpec(6.0, 270.0, 0.5, "light", (sw.Gust(0.05, 0.2, 3.0, 200.0),)), sw.WindSpec(3.0, 30.0),
             sw.WindSpec(0.0, 0.0, 0.0, "severe"), sw.WindSpec(8.0, 135.0, 0.0, "moderate")]
    n = 12
    fleet = FleetAir([specs[i % 4].at_vehicle(7, i) for i in range(n)], 0.0)
    alone = [specs[i % 4].at_vehicle(7, i) for i in range(n)]
    s = _states(n).T
    s[Z] = np.linspace(0.5, 400.0, n)  # below 3 m and above 1000 ft too
    s[VX, :3] = 0.0  # hovering: V = 1 m/s
    for k in range(300):
        t = k * 0.001
        s[VX:VY + 1:2] += 0.05 * RNG.standard_normal((2, n))
        fleet.advance(t, 0.001, s)
        for i, w in enumerate(alone):
            w.time_s = t
            w.step(0.001, (s[X, i], -s[Y, i], -s[Z, i]), (s[VX, i], -s[VY, i], -s[VZ, i]))
            close(fleet.wind_nwu[:, i] * [1, -1, -1], w.velocity_ned_mps)


@pytest.mark.parametrize("periods", [2, 6])
def test_state_predictor(periods: int) -> None:
    """companion.control.predict on arrays of vehicles (the fleet's predictor) against it on floats: random
    attitudes, setpoints (yaw across the wrap), per-vehicle attitude models and windows of 1..4 periods (partly
    filled after 2 periods, trimmed after 6), random measured states and disturbance estimates."""
    from companion.control import predict as pr
    from companion.control.flight import VehicleState

    rng = np.random.default_rng(7)
    model = tr.VehicleModel()
    n = 60
    ticks = rng.integers(1, 5, n)
    k1, k2 = rng.uniform(50.0, 250.0, n), rng.uniform(10.0, 35.0, n)
    att0 = rng.uniform(-0.6, 0.6, (3, n))
    fleet = pr.restart(pr.Predictor(ticks, int(ticks.max()), k1, k2), tuple(att0), 1000)
    scalar = [pr.restart(pr.Predictor(int(ticks[i]), int(ticks[i]), float(k1[i]), float(k2[i])),
                         tuple(float(a) for a in att0[:, i]), 1000) for i in range(n)]
    for k in range(periods):
        sp = rng.uniform(-0.5, 0.5, (3, n))
        sp[2] += rng.choice([0.0, 3.0], n)
        thrust = rng.uniform(0.2, 0.8, n)
        fleet = pr.advance(pr.sent(fleet, tr.AttitudeThrust(sp[0], sp[1], sp[2], thrust), model), 1020 + 20 * k,
                           tuple(att0), model, np)
        for i in range(n):
            a = tr.AttitudeThrust(float(sp[0, i]), float(sp[1, i]), float(sp[2, i]), float(thrust[i]))
            scalar[i] = pr.advance(pr.sent(scalar[i], a, model), 1020 + 20 * k, tuple(att0[:, i]), model)
    pos, vel = rng.uniform(-20, 20, (3, n)), rng.uniform(-5, 5, (3, n))
    att, dist = rng.uniform(-0.6, 0.6, (3, n)), rng.uniform(-3, 3, (3, n))
    got = pr.predict(fleet, VehicleState(tuple(pos), tuple(vel), *att), tuple(dist), np)
    for i in range(n):
        p = scalar[i]
        assert len(p.periods) == min(periods, int(ticks[i]))
        close(np.array(fleet.att)[:, i], p.att)
        close(np.array(fleet.rate)[:, i], p.rate)
        want = pr.predict(p, VehicleState(tuple(pos[:, i]), tuple(vel[:, i]), *att[:, i]), tuple(dist[:, i]))
        close(np.array(got.pos_m)[:, i], want.pos_m)
        close(np.array(got.vel_mps)[:, i], want.vel_mps)
        close([got.phi_rad[i], got.theta_rad[i], got.psi_rad[i]], (want.phi_rad, want.theta_rad, want.psi_rad))
