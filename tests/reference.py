"""Independent in-process reference of the rendezvous closed loop (pure numpy + scipy, no project code).

Written from the equations of the paper (docs/laws.md, errata applied) in a formulation deliberately different from the
project's, so that a mistake in either shows up when the tests compare the two:
- unicycle (eqs 34-36, 38) integrated in *Cartesian* coordinates (x, y, theta); rho, gamma and delta are computed
  from the Cartesian state at every right-hand-side evaluation (delta as the continuous lift of the direction to
  the goal), sin(gamma)cos(gamma)/gamma as sin(2 gamma)/(2 gamma) (no series guard); the project integrates the
  polar form instead;
- reference acceleration from differentiating the Cartesian unicycle velocity v (cos theta, sin theta):
  v' = K' k1 (goal - p) . e_theta + K k1 (omega (goal - p) . n_theta - v), a = v' e_theta + v omega n_theta; for
  the logn law K' is the backward difference of the agent's own gain history over the last sample,
  (K_k - K_{k-1}) / dt (0 at the first sample; RefParams.kdot), for the paper law 0 (eq 38 as printed);
- plant: the 12-state model of eq 2 (errata: z up, a_i and b_i of Bouabdallah) integrated by an adaptive
  Runge-Kutta 5(4) at rtol 1e-10 (the simulator: fixed-step RK4 at 1 kHz), with the attitude feedback
  linearization of eqs 25-27 (errata: K1 = d1 d2, K2 = d1 + d2) sampled at 500 Hz and held, as the reference
  parameter set's rates say (RefParams.attitude_hz = 0 closes it continuously instead: that alone moves rho by up
  to ~4 mm early in the flight, when the tilt saturates, and arrivals by ~10 us);
- outer loop sampled at the control rate with zero-order hold (as a 50 Hz companion does), as a thrust vector
  (`outer_loop`): each axis' desired acceleration (eqs 30-32: feed-forward and the pole-placed PD, gravity
  compensated) times m is the desired force; the thrust U1 is its vertical part over the vertical component of
  the measured axis R e3 (eq 30 corrected, R built as Rz Ry Rx), saturated to [0, 2 m g]; the new axis carries
  the horizontal force with that thrust, and seen from the desired heading (Rz(psi_d)^T) a ZYX axis is
  (cos phi sin theta, -sin phi, cos phi cos theta): roll from its lateral component, pitch from the forward one
  over what roll leaves, each sine saturated at 1, each angle clipped at the tilt limit (docs/laws.md); the
  project inverts eq 4's closed form instead;
- the rendezvous gain of each agent from every agent's measured horizontal distance at the same sample instant,
  held over the sample interval.
Integration: scipy's solve_ivp (RK45, rtol 1e-10) over each attitude sample (plants) and control interval
(unicycles), all agents stacked in one system.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

TWO_PI = 2.0 * math.pi
Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Command = tuple[float, float, float, float]
_TOL = {"method": "RK45", "rtol": 1e-10, "atol": 1e-12}  # DOP853: the same rho to 4e-14 m, 1.8x slower


@dataclass(frozen=True)
class RefParams:
    """The paper's reference parameter set (docs/laws.md) and the logn law's constants (README)."""

    m: float = 0.65
    l: float = 0.23
    ix: float = 7.5e-3
    iy: float = 7.5e-3
    iz: float = 1.3e-2
    jr: float = 6e-5
    g: float = 9.81
    omega_r: float = 0.0
    att_d: tuple[float, float] = (10.0, 15.0)
    alt_d: tuple[float, float] = (2.0, 3.0)
    xy_d: tuple[float, float] = (2.0, 2.0)
    tilt_max: float = math.radians(30.0)
    k1: float = 0.2
    k2: float = 1.0
    k3: float = 1.0
    rate_hz: float = 50.0
    attitude_hz: float = 500.0  # 0: attitude loop closed continuously
    logn_c: float = 5.0
    logn_k_min: float = 0.5
    logn_k_max: float = 1.6
    kdot: bool = True  # logn: the gain's rate in the reference acceleration


def _attitude_inputs(x: np.ndarray, cmd: Command, p: RefParams) -> tuple[float, float, float]:
    """U2, U3, U4 of eqs 25-27 (desired rates and accelerations zero, yaw error wrapped); cmd = (U1, r2, r3, r4)."""
    x1, x2, x3, x4, x5, x6 = x[0:6]
    _, r2, r3, r4 = cmd
    a1, a2 = (p.iy - p.iz) / p.ix, p.jr / p.ix
    a3, a4 = (p.iz - p.ix) / p.iy, p.jr / p.iy
    a5 = (p.ix - p.iy) / p.iz
    b1, b2, b3 = p.l / p.ix, p.l / p.iy, 1.0 / p.iz
    k_1, k_2 = p.att_d[0] * p.att_d[1], p.att_d[0] + p.att_d[1]
    om = p.omega_r
    u2 = (-a1 * x4 * x6 + a2 * x4 * om - k_1 * (x1 - r2) - k_2 * x2) / b1  # eq 25
    u3 = (-a3 * x2 * x6 - a4 * x2 * om - k_1 * (x3 - r3) - k_2 * x4) / b2  # eq 26
    u4 = (-a5 * x2 * x4 - k_1 * math.remainder(x5 - r4, TWO_PI) - k_2 * x6) / b3  # eq 27
    return u2, u3, u4


def _plant_rhs(x: np.ndarray, u: Command, p: RefParams) -> np.ndarray:
    """Eq 2 with the errata (z up, a_i and b_i of Bouabdallah) for inputs u = (U1, U2, U3, U4)."""
    x1, x2, x3, x4, x5, x6 = x[0:6]
    u1, u2, u3, u4 = u
    a1, a2 = (p.iy - p.iz) / p.ix, p.jr / p.ix
    a3, a4 = (p.iz - p.ix) / p.iy, p.jr / p.iy
    a5 = (p.ix - p.iy) / p.iz
    b1, b2, b3 = p.l / p.ix, p.l / p.iy, 1.0 / p.iz
    om = p.omega_r
    ux = math.cos(x1) * math.sin(x3) * math.cos(x5) + math.sin(x1) * math.sin(x5)  # eq 4 (errata)
    uy = math.cos(x1) * math.sin(x3) * math.sin(x5) - math.sin(x1) * math.cos(x5)
    return np.array([
        x2, a1 * x4 * x6 - a2 * x4 * om + b1 * u2,
        x4, a3 * x2 * x6 + a4 * x2 * om + b2 * u3,
        x6, a5 * x2 * x4 + b3 * u4,
        x[7], -p.g + math.cos(x1) * math.cos(x3) * u1 / p.m,
        x[9], ux * u1 / p.m,
        x[11], uy * u1 / p.m,
    ])


def _closed_rhs(x: np.ndarray, cmd: Command, p: RefParams) -> np.ndarray:
    """Eq 2 with the attitude loop of eqs 25-27 closed continuously (used when attitude_hz is 0)."""
    return _plant_rhs(x, (cmd[0], *_attitude_inputs(x, cmd, p)), p)


def _advance_fleet(y: np.ndarray, cmds: list[Command], dt: float, p: RefParams) -> np.ndarray:
    """Every vehicle (12 states each, stacked) over one control period under its setpoint: the attitude loop
    sampled at attitude_hz and held in between (as in the vehicle), or closed continuously if attitude_hz is 0."""
    n = len(cmds)
    if p.attitude_hz <= 0:
        def closed(_t: float, s: np.ndarray) -> np.ndarray:
            return np.concatenate([_closed_rhs(s[12 * i:12 * i + 12], cmds[i], p) for i in range(n)])

        return solve_ivp(closed, (0.0, dt), y, **_TOL).y[:, -1]
    subs = int(round(dt * p.attitude_hz))
    h = dt / subs
    for _ in range(subs):
        inputs = [(c[0], *_attitude_inputs(y[12 * i:12 * i + 12], c, p)) for i, c in enumerate(cmds)]

        def held(_t: float, s: np.ndarray, inputs: list[Command] = inputs) -> np.ndarray:
            return np.concatenate([_plant_rhs(s[12 * i:12 * i + 12], inputs[i], p) for i in range(n)])

        y = solve_ivp(held, (0.0, h), y, first_step=h, **_TOL).y[:, -1]
    return y


def _sincos_over(gam: float) -> float:
    """sin(gamma) cos(gamma) / gamma as sin(2 gamma) / (2 gamma); accurate for tiny gamma, 1 at 0."""
    return 1.0 if gam == 0.0 else math.sin(2.0 * gam) / (2.0 * gam)


def _polar(u: np.ndarray, goal: Vec2, delta_near: float) -> tuple[float, float, float]:
    """(rho, gamma, delta) of eq 34 from the unicycle (x, y, theta); delta on the branch nearest delta_near."""
    dx, dy = goal[0] - u[0], goal[1] - u[1]
    rho = math.hypot(dx, dy)
    delta = delta_near + math.remainder(math.atan2(dy, dx) - delta_near, TWO_PI)
    return rho, delta - u[2], delta


def _unicycle_control(u: np.ndarray, k: float, goal: Vec2, delta_near: float, p: RefParams) -> tuple[float, float]:
    """(v, omega) of eq 38: eq 36 multiplied by the rendezvous gain k."""
    rho, gam, delta = _polar(u, goal, delta_near)
    v = k * p.k1 * rho * math.cos(gam)
    omega = k * (p.k2 * gam + p.k1 * _sincos_over(gam) * (gam + p.k3 * delta))
    return v, omega


def _unicycle_rhs(u: np.ndarray, k: float, goal: Vec2, delta_near: float, p: RefParams) -> np.ndarray:
    """Cartesian unicycle: x' = v cos theta, y' = v sin theta, theta' = omega."""
    v, omega = _unicycle_control(u, k, goal, delta_near, p)
    return np.array([v * math.cos(u[2]), v * math.sin(u[2]), omega])


def _reference(u: np.ndarray, k: float, goal: Vec2, delta_near: float, p: RefParams,
               k_dot: float = 0.0) -> tuple[Vec2, Vec2, Vec2]:
    """Position, velocity and acceleration of the unicycle (what the UAV tracks), differentiated in Cartesian;
    k_dot is the gain's rate."""
    v, omega = _unicycle_control(u, k, goal, delta_near, p)
    e = (math.cos(u[2]), math.sin(u[2]))
    n = (-e[1], e[0])
    to_goal = (goal[0] - u[0], goal[1] - u[1])
    # v = K k1 (goal - p) . e_theta; d/dt: K' k1 (goal - p) . e + K k1 ((-p') . e + (goal - p) . e')
    #                                     = K' k1 (goal - p) . e + K k1 (-v + omega (goal - p) . n)
    v_dot = (k_dot * p.k1 * (to_goal[0] * e[0] + to_goal[1] * e[1])
             + k * p.k1 * (-v + omega * (to_goal[0] * n[0] + to_goal[1] * n[1])))
    acc = (v_dot * e[0] + v * omega * n[0], v_dot * e[1] + v * omega * n[1])
    return (float(u[0]), float(u[1])), (v * e[0], v * e[1]), acc


def _rot_x(a: float) -> np.ndarray:
    """Rotation by `a` about x (the ZYX convention's roll)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    """Rotation by `a` about y (pitch)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> np.ndarray:
    """Rotation by `a` about z (yaw)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pd(gains: tuple[float, float], e: float, e_dot: float) -> float:
    """A second-order loop with poles at -d1, -d2: its characteristic polynomial (s + d1)(s + d2) gives
    e'' = -d1 d2 e - (d1 + d2) e'."""
    d1, d2 = gains
    return -d1 * d2 * e - (d1 + d2) * e_dot


def outer_loop(pos: Vec3, vel: Vec3, att: Vec3, ref: tuple[Vec2, Vec2, Vec2], z_ref: float, psi_d: float,
               p: RefParams = RefParams()) -> Command:
    """The outer loop as a thrust vector (paper frame, z up): (U1, phi_d, theta_d, psi_d) for the measured position,
    velocity and attitude (phi, theta, psi) tracking the unicycle reference at altitude z_ref.

    The desired acceleration is each axis' loop (eqs 30-32: feed-forward plus the pole-placed PD) plus gravity
    compensation; the desired force is F = m a. Eq 30 asks the thrust along the *measured* thrust axis
    b = R(phi, theta, psi) e3 to deliver F's vertical part: U1 = F_z / b_z, saturated to [0, 2 m g]. Eqs 31-32 then
    ask the new thrust axis to carry F's horizontal part with that thrust: its horizontal components are
    F_xy / U1. Seen from the desired heading, Rz(psi_d)^T, a ZYX axis is Ry(theta) Rx(phi) e3 =
    (cos phi sin theta, -sin phi, cos phi cos theta): roll is what the lateral component asks (sin phi_d = -c_y),
    pitch what the forward one asks of what roll leaves (cos phi_d sin theta_d = c_x), each sine saturated at 1
    (a demand the thrust cannot meet is met as far as it can be: docs/laws.md, eqs 31-32), then each angle clipped
    at the tilt limit. No thrust (U1 = 0) gives no direction: level."""
    m = p.m
    a = np.array([acc + _pd(p.xy_d, x - r, v - rv) for acc, x, r, v, rv in
                  zip(ref[2], pos[:2], ref[0], vel[:2], ref[1], strict=True)] + [p.g + _pd(p.alt_d, pos[2] - z_ref,
                                                                                            vel[2])])
    force = m * a
    axis_now = _rot_z(att[2]) @ _rot_y(att[1]) @ _rot_x(att[0]) @ np.array([0.0, 0.0, 1.0])
    u1 = float(np.clip(force[2] / axis_now[2], 0.0, 2.0 * m * p.g))
    if u1 == 0.0:
        return 0.0, 0.0, 0.0, psi_d
    c = _rot_z(psi_d).T @ np.array([force[0] / u1, force[1] / u1, 0.0])  # the new axis' horizontal part, heading frame
    phi = math.asin(float(np.clip(-c[1], -1.0, 1.0)))
    room = math.cos(phi)  # the forward reach of a unit axis rolled by phi
    theta = math.copysign(math.pi / 2, c[0]) if abs(c[0]) >= room else math.asin(c[0] / room)
    lim = p.tilt_max
    return u1, min(max(phi, -lim), lim), min(max(theta, -lim), lim), psi_d


def _outer(x: np.ndarray, ref: tuple[Vec2, Vec2, Vec2], z_ref: float, p: RefParams) -> Command:
    """outer_loop on the 12-state vector of eq 2 (x, y, z at 8, 10, 6; rates at 9, 11, 7; phi, theta, psi at 0, 2,
    4), at the paper's psi_d = 0."""
    return outer_loop((x[8], x[10], x[6]), (x[9], x[11], x[7]), (x[0], x[2], x[4]), ref, z_ref, 0.0, p)


def gains_paper(rhos: list[float], protocol: bool) -> list[float]:
    """K_i = 1 + (rho_i - mean_{j != i} rho_j) / max rho (eq 37 generalised), or 1 without the protocol."""
    n = len(rhos)
    big = max(rhos)
    if not protocol or n < 2 or big <= 0.0:
        return [1.0] * n
    total = sum(rhos)
    return [1.0 + (r - (total - r) / (n - 1)) / big for r in rhos]


def gains_logn(rhos: list[float], gammas: list[float], p: RefParams = RefParams()) -> list[float]:
    """K_i = clip((1 + c (ln rho_i - mean_{j != i} ln rho_j)) / cos^2 gamma_i, K_min, K_max) (README's logn law)."""
    logs = np.log(np.maximum(np.asarray(rhos), 1e-3))
    n = len(rhos)
    out = []
    for i in range(n):
        num = 1.0 + p.logn_c * (logs[i] - (logs.sum() - logs[i]) / (n - 1))
        c2 = math.cos(gammas[i]) ** 2
        k = (p.logn_k_max if num > 0 else p.logn_k_min) if c2 < 1e-3 else num / c2
        out.append(float(min(max(k, p.logn_k_min), p.logn_k_max)))
    return out


def simulate(starts: list[tuple[float, float, float]], altitudes: list[float], *, protocol: bool = True,
             t_end: float = 32.0, goal: Vec2 = (0.0, 0.0), p: RefParams = RefParams(), law: str = "paper",
             headings: list[float | None] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop of N agents from rest at `starts`; returns (t [s since start], rho [N x samples], z [N x samples]).

    `headings` (rad, paper frame) are the initial unicycle headings; None (default) points each at the goal.
    """
    n = len(starts)
    dt = 1.0 / p.rate_hz
    planes = [np.array([0, 0, 0, 0, 0, 0, z0, 0, x0, 0, y0, 0], dtype=float) for (x0, y0, z0) in starts]
    unis, deltas = [], []
    for i, (x0, y0, _) in enumerate(starts):
        delta = math.atan2(goal[1] - y0, goal[0] - x0)
        hd = headings[i] if headings is not None else None
        # gamma = delta - theta is the angle from the heading to the goal direction: start it in [-pi, pi]
        unis.append(np.array([x0, y0, delta if hd is None else delta - math.remainder(delta - hd, TWO_PI)]))
        deltas.append(delta)
    steps = int(round(t_end / dt))
    ts = np.arange(steps + 1) * dt
    rho_hist = np.zeros((n, steps + 1))
    z_hist = np.zeros((n, steps + 1))
    kr_prev: list[float] | None = None  # the gains of the previous sample (their backward difference is K')
    for k in range(steps + 1):
        rhos = [math.hypot(x[8] - goal[0], x[10] - goal[1]) for x in planes]
        rho_hist[:, k] = rhos
        z_hist[:, k] = [x[6] for x in planes]
        if k == steps:
            break
        if law == "logn" and protocol:
            kr = gains_logn(rhos, [_polar(unis[i], goal, deltas[i])[1] for i in range(n)], p)
        elif law in ("paper", "logn"):
            kr = gains_paper(rhos, protocol)
        else:
            raise ValueError(f"unknown law {law!r}")
        use_kdot = p.kdot and protocol and law == "logn" and kr_prev is not None
        kdots = [(kr[i] - kr_prev[i]) * p.rate_hz if use_kdot else 0.0 for i in range(n)]  # type: ignore[index]
        kr_prev = kr
        cmds = [_outer(planes[i], _reference(unis[i], kr[i], goal, deltas[i], p, kdots[i]), altitudes[i], p)
                for i in range(n)]
        y = _advance_fleet(np.concatenate(planes), cmds, dt, p)
        planes = [y[12 * i:12 * i + 12] for i in range(n)]
        u = solve_ivp(lambda _t, s, kr=kr, d0=tuple(deltas): np.concatenate(
            [_unicycle_rhs(s[3 * i:3 * i + 3], kr[i], goal, d0[i], p) for i in range(n)]),
            (0.0, dt), np.concatenate(unis), **_TOL).y[:, -1]
        unis = [u[3 * i:3 * i + 3] for i in range(n)]
        deltas = [_polar(unis[i], goal, deltas[i])[2] for i in range(n)]
    return ts, rho_hist, z_hist


def unicycle(start_xy: Vec2, heading: float | None, k: float, t_end: float, goal: Vec2 = (0.0, 0.0),
             p: RefParams = RefParams()) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The unicycle alone under a constant gain k: (t, position, velocity, acceleration [samples x 2]) at rate_hz,
    what a UAV would be told to track; heading None points it at the goal."""
    dt = 1.0 / p.rate_hz
    delta = math.atan2(goal[1] - start_xy[1], goal[0] - start_xy[0])
    u = np.array([start_xy[0], start_xy[1], delta if heading is None else delta - math.remainder(delta - heading,
                                                                                                  TWO_PI)])
    steps = int(round(t_end / dt))
    out = np.zeros((3, steps + 1, 2))
    for i in range(steps + 1):
        out[:, i, :] = _reference(u, k, goal, delta, p)
        if i < steps:
            u = solve_ivp(lambda _t, s, d0=delta: _unicycle_rhs(s, k, goal, d0, p), (0.0, dt), u, **_TOL).y[:, -1]
            delta = _polar(u, goal, delta)[2]
    return np.arange(steps + 1) * dt, out[0], out[1], out[2]


def crossing(ts: np.ndarray, rho: np.ndarray, radius: float) -> float | None:
    """First time rho drops below radius, linearly interpolated between samples."""
    below = np.nonzero(rho < radius)[0]
    if len(below) == 0:
        return None
    k = below[0]
    if k == 0:
        return float(ts[0])
    return float(ts[k - 1] + (rho[k - 1] - radius) / (rho[k - 1] - rho[k]) * (ts[k] - ts[k - 1]))


@functools.lru_cache(maxsize=16)
def simulate_cached(starts: tuple[tuple[float, float, float], ...], altitudes: tuple[float, ...], protocol: bool,
                    law: str, t_end: float, goal: Vec2 = (0.0, 0.0), headings: tuple[float | None, ...] | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """simulate() memoised on hashable arguments, so test modules of one session share runs; arrays read-only."""
    out = simulate(list(starts), list(altitudes), protocol=protocol, t_end=t_end, goal=goal, law=law,
                   headings=None if headings is None else list(headings))
    for a in out:
        a.flags.writeable = False
    return out


def arrival_errors(metrics: dict, ts: np.ndarray, rho: np.ndarray, ids: list[int]) -> tuple[float, float]:
    """Worst |t - t_ref| over every UAV and radius, and worst |spread - spread_ref| over radii, of a metrics.json
    (its documented arrival_s / spread_s) against this reference (agents in the order of `ids`)."""
    worst_t = worst_spread = 0.0
    for r in metrics["radii_m"]:
        key = f"{float(r):g}"
        t_ref = [crossing(ts, rho[i], r) for i in range(len(ids))]
        if None in t_ref:
            raise AssertionError(f"the reference does not reach {r} m by {ts[-1]} s: {t_ref}")
        for i, vid in enumerate(ids):
            t = metrics["arrival_s"][key][str(vid)]
            if t is None:
                raise AssertionError(f"UAV {vid} did not reach {r} m")
            worst_t = max(worst_t, abs(t - t_ref[i]))
        worst_spread = max(worst_spread, abs(metrics["spread_s"][key] - (max(t_ref) - min(t_ref))))
    return worst_t, worst_spread
