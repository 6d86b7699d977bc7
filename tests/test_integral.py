"""The translational loop in steady wind (disturbance observer, companion/control/translation.py) and the distance
filter
(companion/control/filters.py), on a plant of this file: no simulator wind, no MAVLink.

The plant is a point mass under thrust U1 along R e3 of its attitude, gravity and a disturbance acceleration;
each angle follows its setpoint through the attitude loop of the reference parameter set closed exactly by
feedback linearization (angle'' = -150 (angle - setpoint) - 25 angle', poles 10 and 15 rad/s); RK4 at 500 Hz,
the companion's control functions at 50 Hz with the setpoint held in between (as the vehicle holds it).
Steady wind w acts through the drag of docs/weather.md (Drag) on the air-relative velocity v - w:
a = -k_lin (v - w) - (c / m) |v - w| (v - w), k_lin = 0.39 1/s, c = 0.012 N/(m/s)^2 horizontally, 0.024
vertically, m = 0.65 kg: a hovering UAV in a 6 m/s wind feels 0.39 * 6 + 0.012 * 36 / 0.65 = 3.00 m/s^2.
"""

from __future__ import annotations

import math
import random
import statistics
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm

from companion.control import filters
from companion.control import flight as fl
from companion.control import rendezvous as rv
from companion.control.translation import AttitudeThrust, Observer, TranslationGains, VehicleModel, thrust_axis
from mission.spec.build import OBSERVER_POLE_RADPS, RHO_FILTER_POLE_RADPS, companion_config
from mission.spec.schema import load

MODEL = VehicleModel()
K_LIN, C_XY, C_Z = 0.39, 0.012, 0.024
OBSERVER_POLE = OBSERVER_POLE_RADPS  # what mission/spec/build.py turns on in windy missions (4 rad/s)
Vec3 = tuple[float, float, float]
Accel = Callable[[Vec3], Vec3]  # disturbance acceleration as a function of the UAV's velocity


def wind_drag(speed_mps: float, from_deg: float) -> Accel:
    """Drag of a steady wind blowing FROM `from_deg` (clockwise from north; paper frame x north, y west)."""
    a = math.radians(from_deg)
    w = (-speed_mps * math.cos(a), speed_mps * math.sin(a), 0.0)  # towards from_deg + 180: south for a north wind

    def accel(v: Vec3) -> Vec3:
        rel = (v[0] - w[0], v[1] - w[1], v[2] - w[2])
        speed = math.sqrt(rel[0] ** 2 + rel[1] ** 2 + rel[2] ** 2)
        return (-K_LIN * rel[0] - C_XY / MODEL.mass_kg * speed * rel[0],
                -K_LIN * rel[1] - C_XY / MODEL.mass_kg * speed * rel[1],
                -K_LIN * rel[2] - C_Z / MODEL.mass_kg * speed * rel[2])

    return accel


def constant(a: Vec3) -> Accel:
    """A disturbance acceleration that does not depend on the state."""
    return lambda _v: a


class PointMass:
    """The plant: position, velocity, ZYX angles and their rates (paper frame), a held setpoint."""

    def __init__(self, pos: Vec3, disturbance: Accel) -> None:
        self.s = [*pos, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.disturbance = disturbance
        self.setpoint = (0.0, 0.0, 0.0, MODEL.mass_kg * MODEL.g_mps2)  # phi_d, theta_d, psi_d, U1

    def _rates(self, s: list[float]) -> list[float]:
        phi_d, theta_d, psi_d, u1 = self.setpoint
        e3 = thrust_axis(s[6], s[7], s[8])
        d = self.disturbance((s[3], s[4], s[5]))
        k = u1 / MODEL.mass_kg
        return [s[3], s[4], s[5], k * e3[0] + d[0], k * e3[1] + d[1], k * e3[2] - MODEL.g_mps2 + d[2],
                s[9], s[10], s[11], -150.0 * (s[6] - phi_d) - 25.0 * s[9], -150.0 * (s[7] - theta_d) - 25.0 * s[10],
                -150.0 * (s[8] - psi_d) - 25.0 * s[11]]

    def advance(self, t_s: float, h: float = 0.002) -> None:
        """RK4 over t_s with the setpoint held."""
        for _ in range(round(t_s / h)):
            s = self.s
            k1 = self._rates(s)
            k2 = self._rates([a + h / 2 * b for a, b in zip(s, k1)])
            k3 = self._rates([a + h / 2 * b for a, b in zip(s, k2)])
            k4 = self._rates([a + h * b for a, b in zip(s, k3)])
            self.s = [a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(s, k1, k2, k3, k4)]

    def state(self) -> fl.VehicleState:
        """What the companion measures (exactly)."""
        s = self.s
        return fl.VehicleState((s[0], s[1], s[2]), (s[3], s[4], s[5]), s[6], s[7], s[8])

    def fly(self, att: AttitudeThrust) -> None:
        """Hold a companion setpoint for the next interval."""
        self.setpoint = (att.phi_rad, att.theta_rad, att.psi_rad, att.thrust_norm * MODEL.max_thrust_n)


def law(observer_pole: float, law_name: str = "logn", protocol: bool = True) -> fl.FlightLaw:
    """The paper mission's flight law for UAV 1 (altitude 1 m) with the given observer pole."""
    return fl.FlightLaw((0.0, 0.0), 1.0, 0.0, rv.UnicycleGains(),
                        TranslationGains(observer_pole_radps=observer_pole), MODEL, protocol, law_name,
                        rv.LognParams())


def hold_run(target: Vec3, start: Vec3, disturbance: Accel, pole: float, t_s: float,
             z_target: float | None = None) -> tuple[np.ndarray, np.ndarray, list[Vec3]]:
    """Hold `target` from rest at `start` for t_s: (times, positions, disturbance estimates) at 50 Hz."""
    lw = replace(law(pole), altitude_m=target[2] if z_target is None else z_target)
    plant = PointMass(start, disturbance)
    obs: Observer | None = None
    ts, ps, ds = [], [], []
    for k in range(round(t_s * 50) + 1):
        obs, att = fl.hold(lw, plant.state(), target, obs, 20 * k, actuated=True)
        ts.append(0.02 * k)
        ps.append(plant.s[0:3])
        ds.append(obs.dist_mps2 if obs else (0.0, 0.0, 0.0))
        plant.fly(att)
        plant.advance(0.02)
    return np.array(ts), np.array(ps), ds


# ------------------------------------------------------------------------------------ steady state
def test_pd_alone_leaves_a_d_over_k1_and_the_observer_removes_it() -> None:
    """A constant 3 m/s^2 (x) and 0.5 m/s^2 (z, down) disturbance while holding (0, 0, 1): the paper's PD loop
    settles a_d / K1 off, 3 / 4 = 0.75 m horizontally and -0.5 / K11 = -0.5 / 6 = -0.083 m in altitude (to 1e-5 m
    after 15 s); with the observer (double pole at 4 rad/s) the offset goes to 0: within 1 mm from 8 s on (the
    poles' bound is 5.4 s, next test), below 1 um at 15 s, and d_hat is the disturbance to 1e-6 m/s^2."""
    d = (3.0, 0.0, -0.5)
    _, pd, _ = hold_run((0.0, 0.0, 1.0), (0.0, 0.0, 1.0), constant(d), 0.0, 15.0)
    assert pd[-1][0] == pytest.approx(3.0 / 4.0, abs=1e-5)
    assert pd[-1][2] - 1.0 == pytest.approx(-0.5 / 6.0, abs=1e-5)
    ts, ob, ds = hold_run((0.0, 0.0, 1.0), (0.0, 0.0, 1.0), constant(d), OBSERVER_POLE, 15.0)
    after8 = ts >= 8.0
    assert np.max(np.abs(ob[after8, 0])) < 1e-3 and np.max(np.abs(ob[after8, 2] - 1.0)) < 1e-3
    assert abs(ob[-1][0]) < 1e-6 and abs(ob[-1][2] - 1.0) < 1e-6
    assert ds[-1][0] == pytest.approx(3.0, abs=1e-6) and ds[-1][2] == pytest.approx(-0.5, abs=1e-6)


def _linear_offset(t: np.ndarray, d: float, k1: float, k2: float, pole: float) -> np.ndarray:
    """The x offset e of the linearised closed loop after a disturbance step d at t = 0: e'' = b (b: applied plus
    disturbance acceleration), the attitude loop between command and acceleration, b'' = 150 (a_cmd + d - b) -
    25 b' with a_cmd = -k1 e - k2 e' - d_hat, and the observer's error with its double pole (v_err' = d_err -
    2 pole v_err, d_err' = -pole^2 v_err, d_err = d - d_hat)."""
    a = np.array([[0, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [0, 0, 0, 1, 0, 0],
                  [-150 * k1, -150 * k2, -150, -25, 0, 150], [0, 0, 0, 0, -2 * pole, 1], [0, 0, 0, 0, -pole ** 2, 0]],
                 dtype=float)
    x0 = np.array([0.0, 0.0, d, 0.0, 0.0, d])
    return np.array([(expm(a * ti) @ x0)[0] for ti in t])


def test_the_observer_settles_as_its_poles_say() -> None:
    """The simulated offset after a 3 m/s^2 step follows the linearised loop: the x-y PD poles (2, 2) through the
    attitude loop (10, 15) become -1.37, -2.53 +- 4.15j, -18.6 (the PD alone has exactly these), plus the
    observer's double pole at -4. Model: peak 0.368 m at 0.84 s, below 1 mm from 5.4 s on (the -1.37 mode);
    simulated (50 Hz sampling, exact attitude loop): peak 0.358 m at 0.82 s, largest difference from the model
    15 mm (tolerance 3 cm), below 1 mm from 5.4 s on (bound: from 6 s on)."""
    ts, ob, _ = hold_run((0.0, 0.0, 1.0), (0.0, 0.0, 1.0), constant((3.0, 0.0, 0.0)), OBSERVER_POLE, 12.0)
    lin = _linear_offset(ts, 3.0, 4.0, 4.0, OBSERVER_POLE)
    assert np.max(np.abs(ob[:, 0] - lin)) < 0.03
    assert 0.33 < np.max(ob[:, 0]) < 0.39 and np.max(lin) == pytest.approx(0.368, abs=1e-3)
    assert np.max(np.abs(lin[ts >= 5.4])) < 1e-3 and np.max(np.abs(ob[ts >= 6.0, 0])) < 1e-3


# ------------------------------------------------------------------------------------ anti-windup
def test_a_saturated_transient_does_not_wind_the_observer_up() -> None:
    """Holding the origin in a constant 3 m/s^2 disturbance (against +x) until the observer has converged, then
    a 15 m step of the hold point along +x: the tilt sits at its 30 deg clip for about 3 s. The estimate is not
    wound up by the saturation: |d_hat - d| stays below 0.01 m/s^2 throughout (measured 1.5e-3), and the step
    overshoots by less than 5 cm (measured: none, it arrives from below); the PD loop alone overshoots the same
    step by 1.04 m in still air (the clip's own overshoot) and stops 0.75 m short in the disturbance."""
    d = (-3.0, 0.0, 0.0)
    lw = law(OBSERVER_POLE)
    plant = PointMass((0.0, 0.0, 1.0), constant(d))
    obs: Observer | None = None
    xs, errs, clipped = [], [], 0
    for k in range(round(20.0 * 50)):
        target = (0.0, 0.0, 1.0) if k < 250 else (15.0, 0.0, 1.0)
        obs, att = fl.hold(lw, plant.state(), target, obs, 20 * k, actuated=True)
        if k >= 250:
            xs.append(plant.s[0])
            errs.append(abs(obs.dist_mps2[0] - d[0]))
            clipped += abs(att.theta_rad) >= math.radians(30.0) - 1e-9 or abs(att.phi_rad) >= math.radians(30.0) - 1e-9
        plant.fly(att)
        plant.advance(0.02)
    assert clipped * 0.02 > 2.0, clipped  # the transient saturates
    assert max(errs) < 0.01, max(errs)
    assert max(xs) - 15.0 < 0.05 and abs(xs[-1] - 15.0) < 1e-3
    _, still, _ = hold_run((15.0, 0.0, 1.0), (0.0, 0.0, 1.0), constant((0.0, 0.0, 0.0)), 0.0, 15.0)
    assert np.max(still[:, 0]) - 15.0 > 0.9
    _, pd, _ = hold_run((15.0, 0.0, 1.0), (0.0, 0.0, 1.0), constant(d), 0.0, 15.0)
    assert pd[-1][0] == pytest.approx(15.0 - 0.75, abs=1e-4)


def test_observer_off_is_bitwise_the_paper_controller() -> None:
    """Observer pole 0: the hold and the flight tick give exactly the setpoints of the controller without it."""
    plant = PointMass((1.0, -2.0, 0.7), constant((0.4, 0.1, 0.0)))
    lw = law(0.0)
    f = fl.start((1.0, -2.0), (0.0, 0.0), None, 0)
    for k in range(60):
        obs, att = fl.hold(lw, plant.state(), (1.0, -2.0, 1.0), None, 20 * k, actuated=True)
        assert obs is None
        f2, att2 = fl.tick(f, lw, plant.state(), math.hypot(*plant.s[0:2]), {}, 20 * k, actuated=True)
        assert f2.observer is None
        f = f2
        plant.fly(att2)
        plant.advance(0.02)


# ------------------------------------------------------------------------------------ the rendezvous in wind
PAPER = [((4.0, -20.0, 0.1), 1.0), ((8.0, 20.0, 3.0), 1.5)]


def rendezvous_in_wind(disturbance: Accel, pole: float, t_s: float = 36.0, hold_s: float = 2.0
                       ) -> tuple[list[float | None], list[float]]:
    """The paper scenario (logn, both UAVs, ideal peer link) on two plants: hold `hold_s`, then fly. Returns each
    UAV's first time inside 0.1 m after the start (None: never) and its largest distance over the last 4 s."""
    laws = [replace(law(pole), altitude_m=alt) for _, alt in PAPER]
    plants = [PointMass(p, disturbance) for p, _ in PAPER]
    obs: list[Observer | None] = [None, None]
    flights: list[fl.Flight | None] = [None, None]
    prev: list[float] = [math.nan, math.nan]
    arrived: list[float | None] = [None, None]
    tail = [0.0, 0.0]
    start_ms = round(hold_s * 1000)
    for k in range(round((hold_s + t_s) * 50) + 1):
        now = 20 * k
        rhos = [math.hypot(p.s[0], p.s[1]) for p in plants]
        for i, (p, lw) in enumerate(zip(plants, laws)):
            j = 1 - i
            if now < start_ms:
                obs[i], att = fl.hold(lw, p.state(), PAPER[i][0][:2] + (PAPER[i][1],), obs[i], now, actuated=True)
            else:
                f = flights[i] or fl.start(PAPER[i][0][:2], (0.0, 0.0), None, now, obs[i])
                previous = {j: (prev[j], 0.02)} if not math.isnan(prev[j]) else {}
                flights[i], att = fl.tick(f, lw, p.state(), rhos[i], {j: (rhos[j], 0.0)}, now,
                                          peer_previous=previous, actuated=True)
                t = (now - start_ms) / 1000.0
                if arrived[i] is None and rhos[i] < 0.1:
                    arrived[i] = t
                if t >= t_s - 4.0:
                    tail[i] = max(tail[i], rhos[i])
            p.fly(att)
        prev = rhos
        for p in plants:
            p.advance(0.02)
    return arrived, tail


def test_pd_alone_never_reaches_0_1_m_in_a_6_mps_wind() -> None:
    """Steady 6 m/s wind from the north, PD loop alone: both UAVs stall about 0.75 m downwind of the goal
    (measured 0.75 and 0.75 m), never inside 0.1 m (docs/weather.md's figure for the paper's controller)."""
    arrived, tail = rendezvous_in_wind(wind_drag(6.0, 0.0), 0.0)
    assert arrived == [None, None]
    assert all(0.6 < r < 0.9 for r in tail), tail


@pytest.mark.parametrize("from_deg", [0, 45, 90, 135, 180, 225, 270, 315])
def test_every_uav_reaches_0_1_m_in_8_mps_wind_from_any_direction(from_deg: int) -> None:
    """Steady 8 m/s wind (drag 4.3 m/s^2 at hover, a 24 deg lean) from each of 8 directions, observer on: both UAVs
    of the paper scenario get inside 0.1 m and stay there (largest distance over the last 4 s of 36 s below
    0.1 m; measured below 1 mm), arriving within 0.5 s of each other (measured below 0.1 s)."""
    arrived, tail = rendezvous_in_wind(wind_drag(8.0, from_deg), OBSERVER_POLE)
    assert None not in arrived, arrived
    assert max(tail) < 0.1, tail
    assert abs(arrived[0] - arrived[1]) < 0.5, arrived


# ------------------------------------------------------------------------------------ distance filter
def test_alpha_beta_poles_and_ramp_tracking() -> None:
    """The tracker's gains put both poles of its error dynamics at exp(-pole h); it follows a ramp with no steady
    lag; its step response is the continuous one's, 1 - (1 - pole t) exp(-pole t) (a type-2 tracker overshoots a
    step by exp(-2) = 13.5 % at t = 2 / pole; rho itself never steps), within 0.03 (measured 0.016)."""
    pole, h = 5.0, 0.02
    alpha, beta = filters.alpha_beta_gains(pole, h)
    roots = np.roots([1.0, -(2.0 - alpha - beta), 1.0 - alpha])
    assert np.allclose(roots, math.exp(-pole * h), atol=1e-6)
    t: filters.Track | None = None
    for k in range(400):
        t = filters.track(t, 3.0 - 0.2 * 0.02 * k, 20 * k, pole)
    assert t.value == pytest.approx(3.0 - 0.2 * 0.02 * 399, abs=1e-9) and t.rate == pytest.approx(-0.2, abs=1e-9)
    t = filters.track(None, 0.0, 0, pole)
    worst = peak = 0.0
    for k in range(1, 200):
        t = filters.track(t, 1.0, 20 * k, pole)
        peak = max(peak, t.value)
        worst = max(worst, abs((1.0 - t.value) - (1 - pole * 0.02 * k) * math.exp(-pole * 0.02 * k)))
    assert worst < 0.03, worst
    assert peak - 1.0 == pytest.approx(math.exp(-2.0), abs=0.02)


def test_filter_bandwidth_against_the_consensus_rate() -> None:
    """The tracker's frequency response (2 pole s + pole^2) / (s + pole)^2 at the logn consensus rate
    k1 c N/(N-1) = 2 rad/s (N = 2) for the 5 rad/s default: phase lag 4.9 deg, gain 1.10; measured on the sampled
    filter by driving it with a 2 rad/s sine for 30 s: gain within 2 % and phase within 1 deg of that."""
    pole, w = 5.0, 2.0
    t: filters.Track | None = None
    out, ins = [], []
    for k in range(1500):
        x = math.sin(w * 0.02 * k)
        t = filters.track(t, x, 20 * k, pole)
        ins.append(x)
        out.append(t.value)
    tt = np.arange(1500) * 0.02
    tail = tt > 10.0
    basis = np.column_stack([np.sin(w * tt[tail]), np.cos(w * tt[tail])])
    (a, b), *_ = np.linalg.lstsq(basis, np.array(out)[tail], rcond=None)
    gain, phase = math.hypot(a, b), math.degrees(math.atan2(b, a))
    h = (2 * pole * 1j * w + pole ** 2) / (1j * w + pole) ** 2
    assert gain == pytest.approx(abs(h), rel=0.02)
    assert phase == pytest.approx(math.degrees(np.angle(h)), abs=1.0)
    assert abs(h) == pytest.approx(1.104, abs=1e-3) and math.degrees(np.angle(h)) == pytest.approx(-4.94, abs=0.01)


@pytest.mark.parametrize(("sigma_m", "rho_m"), [(0.01, 5.0), (0.1, 5.0)])
def test_filtered_distances_give_a_quieter_gain(sigma_m: float, rho_m: float) -> None:
    """Two UAVs at 5 m (rtk-size 1 cm and gps-size 0.1 m white position noise on each distance, 50 Hz), the logn
    gain from raw and from filtered distances (each UAV filters its own before publishing, as the companion
    does): the variance of K drops to 0.12 of the raw one (theory: the tracker keeps 0.120 of white-noise
    variance, `filters.variance_ratios`; bound 0.2), its mean moves by less than 1 % of its spread."""
    rng = random.Random(7)
    p = rv.LognParams()
    alpha, beta = filters.alpha_beta_gains(5.0, 0.02)
    assert filters.variance_ratios(alpha, beta)[0] == pytest.approx(0.120, abs=1e-3)
    fs = [filters.RhoFilter(), filters.RhoFilter()]
    raw_k, filt_k = [], []
    for k in range(5000):
        z = [rho_m + rng.gauss(0.0, sigma_m), rho_m + rng.gauss(0.0, sigma_m)]
        fs = [filters.filter_rho(f, r, 20 * k, 5.0) for f, r in zip(fs, z)]
        if k >= 100:
            raw_k.append(rv.logn_gain(z[0], [z[1]], 0.0, p))
            filt_k.append(rv.logn_gain(fs[0].rho_m, [fs[1].rho_m], 0.0, p))
    ratio = statistics.pvariance(filt_k) / statistics.pvariance(raw_k)
    assert ratio < 0.2, ratio
    assert abs(statistics.fmean(filt_k) - statistics.fmean(raw_k)) < 0.01 * statistics.pstdev(raw_k) + 1e-3


# ------------------------------------------------------------------------------------ the mission's keys
def test_weather_gains_are_off_in_still_air_and_on_in_weather() -> None:
    """[gains] observer_pole and rho_filter_pole default to auto (-1): off in the paper mission (its controller
    and its numbers bit for bit), the observer on (4 rad/s) when [environment] has wind, the filter on (5 rad/s)
    when [sensors] adds position noise; a value given wins (0 = off even in weather). reference_kdot defaults on
    (logn only)."""
    m = load()
    c = companion_config(m, 1)
    assert (c.translation.observer_pole_radps, c.rho_filter_pole_radps, c.kdot) == (0.0, 0.0, True)
    windy = replace(m, environment=replace(m.environment, wind_mps=6.0))
    assert companion_config(windy, 1).translation.observer_pole_radps == OBSERVER_POLE_RADPS == 4.0
    assert companion_config(windy, 1).rho_filter_pole_radps == 0.0
    noisy = replace(m, sensors=replace(m.sensors, preset="rtk"))
    assert companion_config(noisy, 1).rho_filter_pole_radps == RHO_FILTER_POLE_RADPS == 5.0
    assert companion_config(noisy, 1).translation.observer_pole_radps == 0.0
    explicit = replace(m, sensors=replace(m.sensors, pos_white_m=(0.01, 0.01, 0.0)))
    assert companion_config(explicit, 1).rho_filter_pole_radps == RHO_FILTER_POLE_RADPS
    off = replace(windy, gains=replace(m.gains, observer_pole=0.0, rho_filter_pole=2.5, reference_kdot=False))
    c = companion_config(off, 1)
    assert (c.translation.observer_pole_radps, c.rho_filter_pole_radps, c.kdot) == (0.0, 2.5, False)
