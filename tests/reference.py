"""Independent in-process reference of the rendezvous closed loop (pure numpy + scipy, no project code).

Written from the equations in shared/paper.md (errata applied), not from the project's modules, so the test
that compares it with the full multi-process MAVLink run checks the stack against the mathematics:
- plant: the 12-state model (z up) with the attitude feedback-linearization loop as continuous feedback;
- outer loop sampled at the control rate with zero-order hold (as a 50 Hz companion does): translational FL
  with the exact inversion of eq 4, tilt and thrust saturation;
- unicycle reference in polar form with the rendezvous gain held over each sample interval;
- all agents in one ODE, so the gain of each uses every agent's distance at the same instant.
Integration by scipy's solve_ivp (DOP853, tight tolerances) over each sample interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp


@dataclass(frozen=True)
class RefParams:
    m: float = 0.65
    l: float = 0.23
    ix: float = 7.5e-3
    iy: float = 7.5e-3
    iz: float = 1.3e-2
    jr: float = 6e-5
    g: float = 9.81
    att_d: tuple[float, float] = (10.0, 15.0)
    alt_d: tuple[float, float] = (2.0, 3.0)
    xy_d: tuple[float, float] = (2.0, 2.0)
    tilt_max: float = math.radians(30.0)
    k1: float = 0.2
    k2: float = 1.0
    k3: float = 1.0
    rate_hz: float = 50.0


def _plant_rhs(x: np.ndarray, cmd: tuple[float, float, float, float], p: RefParams) -> np.ndarray:
    """Eq 2 (errata) with the inner attitude FL loop closed continuously; cmd = (U1, phi_d, theta_d, psi_d)."""
    phi, dphi, th, dth, psi, dpsi = x[0:6]
    u1, phi_d, th_d, psi_d = cmd
    a1 = (p.iy - p.iz) / p.ix  # a2 = a4 = Jr/I multiply Omega_r, which is 0 in the reference parameter set
    a3 = (p.iz - p.ix) / p.iy
    a5 = (p.ix - p.iy) / p.iz
    b1, b2, b3 = p.l / p.ix, p.l / p.iy, 1.0 / p.iz
    K1, K2 = p.att_d[0] * p.att_d[1], p.att_d[0] + p.att_d[1]
    # eqs 25-27 with Omega_r = 0 and zero desired rates/accelerations
    u2 = (-a1 * dth * dpsi - K1 * (phi - phi_d) - K2 * dphi) / b1
    u3 = (-a3 * dphi * dpsi - K1 * (th - th_d) - K2 * dth) / b2
    e_psi = (psi - psi_d + math.pi) % (2 * math.pi) - math.pi
    u4 = (-a5 * dphi * dth - K1 * e_psi - K2 * dpsi) / b3
    rot_e3 = np.array([
        math.cos(phi) * math.sin(th) * math.cos(psi) + math.sin(phi) * math.sin(psi),
        math.cos(phi) * math.sin(th) * math.sin(psi) - math.sin(phi) * math.cos(psi),
        math.cos(phi) * math.cos(th),
    ])
    acc = rot_e3 * u1 / p.m - np.array([0.0, 0.0, p.g])
    return np.array([
        dphi, a1 * dth * dpsi + b1 * u2,
        dth, a3 * dphi * dpsi + b2 * u3,
        dpsi, a5 * dphi * dth + b3 * u4,
        x[7], acc[2], x[9], acc[0], x[11], acc[1],
    ])


def _polar_rhs(s: np.ndarray, k: float, p: RefParams) -> np.ndarray:
    rho, gam, dl = s
    scg = 1.0 - 2.0 * gam * gam / 3.0 if abs(gam) < 1e-4 else math.sin(gam) * math.cos(gam) / gam
    return np.array([
        -k * p.k1 * rho * math.cos(gam) ** 2,
        -k * (p.k2 * gam + p.k1 * p.k3 * dl * scg),
        k * p.k1 * math.sin(gam) * math.cos(gam),
    ])


def _reference(s: np.ndarray, k: float, p: RefParams, goal: tuple[float, float]):
    rho, gam, dl = s
    h = dl - gam
    scg = 1.0 - 2.0 * gam * gam / 3.0 if abs(gam) < 1e-4 else math.sin(gam) * math.cos(gam) / gam
    v = k * p.k1 * rho * math.cos(gam)
    om = k * (p.k2 * gam + p.k1 * scg * (gam + p.k3 * dl))
    drho, dgam, _ = _polar_rhs(s, k, p)
    dv = k * p.k1 * (drho * math.cos(gam) - rho * math.sin(gam) * dgam)
    pos = (goal[0] - rho * math.cos(dl), goal[1] - rho * math.sin(dl))
    vel = (v * math.cos(h), v * math.sin(h))
    acc = (dv * math.cos(h) - v * om * math.sin(h), dv * math.sin(h) + v * om * math.cos(h))
    return pos, vel, acc


def _outer(x: np.ndarray, ref, z_ref: float, p: RefParams) -> tuple[float, float, float, float]:
    pos, vel, acc = ref
    kz1, kz2 = p.alt_d[0] * p.alt_d[1], p.alt_d[0] + p.alt_d[1]
    kx1, kx2 = p.xy_d[0] * p.xy_d[1], p.xy_d[0] + p.xy_d[1]
    c = max(math.cos(x[0]) * math.cos(x[2]), 0.1)
    u1 = min(max(p.m * (p.g - kz1 * (x[6] - z_ref) - kz2 * x[7]) / c, 0.0), 2 * p.m * p.g)
    ax = acc[0] - kx1 * (x[8] - pos[0]) - kx2 * (x[9] - vel[0])
    ay = acc[1] - kx1 * (x[10] - pos[1]) - kx2 * (x[11] - vel[1])
    ux, uy = p.m * ax / u1, p.m * ay / u1
    psi_d = 0.0
    phi_d = math.asin(np.clip(ux * math.sin(psi_d) - uy * math.cos(psi_d), -1, 1))
    th_d = math.asin(np.clip((ux * math.cos(psi_d) + uy * math.sin(psi_d)) / math.cos(phi_d), -1, 1))
    lim = p.tilt_max
    return u1, float(np.clip(phi_d, -lim, lim)), float(np.clip(th_d, -lim, lim)), psi_d


def gains_paper(rhos: list[float], protocol: bool) -> list[float]:
    """K_i = 1 + (rho_i - mean_{j != i} rho_j) / max rho (eq 37 generalised), or 1 without the protocol."""
    if not protocol:
        return [1.0] * len(rhos)
    big = max(rhos)
    if big <= 0:
        return [1.0] * len(rhos)
    n = len(rhos)
    return [1.0 + (r - (sum(rhos) - r) / (n - 1)) / big for r in rhos]


def gains_logn(rhos: list[float], gammas: list[float], c: float = 5.0, k_min: float = 0.5,
               k_max: float = 1.6) -> list[float]:
    """K_i = clip((1 + c (ln rho_i - mean_{j != i} ln rho_j)) / cos^2 gamma_i, K_min, K_max)."""
    logs = [math.log(max(r, 1e-3)) for r in rhos]
    n = len(rhos)
    out = []
    for i in range(n):
        e = logs[i] - (sum(logs) - logs[i]) / (n - 1)
        c2 = math.cos(gammas[i]) ** 2
        k = (k_max if 1 + c * e > 0 else k_min) if c2 < 1e-3 else (1 + c * e) / c2
        out.append(min(max(k, k_min), k_max))
    return out


def simulate(starts: list[tuple[float, float, float]], altitudes: list[float], *, protocol: bool = True,
             t_end: float = 32.0, goal: tuple[float, float] = (0.0, 0.0), p: RefParams = RefParams(),
             law: str = "paper"):
    """Closed loop of N agents from rest at `starts`; returns (t [s since start], rho [N x samples], z)."""
    n = len(starts)
    dt = 1.0 / p.rate_hz
    xs = []
    polars = []
    for (x0, y0, z0) in starts:
        xs.append(np.array([0, 0, 0, 0, 0, 0, z0, 0, x0, 0, y0, 0], dtype=float))
        dx, dy = goal[0] - x0, goal[1] - y0
        polars.append(np.array([math.hypot(dx, dy), 0.0, math.atan2(dy, dx)]))
    steps = int(round(t_end / dt))
    ts = np.arange(steps + 1) * dt
    rho_hist = np.zeros((n, steps + 1))
    z_hist = np.zeros((n, steps + 1))
    for k in range(steps + 1):
        rhos = [math.hypot(x[8] - goal[0], x[10] - goal[1]) for x in xs]
        rho_hist[:, k] = rhos
        z_hist[:, k] = [x[6] for x in xs]
        if k == steps:
            break
        if law == "logn" and protocol:
            kr = gains_logn(rhos, [pol[1] for pol in polars])
        else:
            kr = gains_paper(rhos, protocol)
        cmds = [_outer(xs[i], _reference(polars[i], kr[i], p, goal), altitudes[i], p) for i in range(n)]
        state = np.concatenate([np.concatenate([xs[i], polars[i]]) for i in range(n)])

        def rhs(_t, y, cmds=cmds, kr=kr):
            out = np.empty_like(y)
            for i in range(n):
                o = 15 * i
                out[o:o + 12] = _plant_rhs(y[o:o + 12], cmds[i], p)
                out[o + 12:o + 15] = _polar_rhs(y[o + 12:o + 15], kr[i], p)
            return out

        sol = solve_ivp(rhs, (0.0, dt), state, method="DOP853", rtol=1e-10, atol=1e-12)
        y = sol.y[:, -1]
        xs = [y[15 * i:15 * i + 12].copy() for i in range(n)]
        polars = [y[15 * i + 12:15 * i + 15].copy() for i in range(n)]
    return ts, rho_hist, z_hist


def crossing(ts: np.ndarray, rho: np.ndarray, radius: float) -> float | None:
    """First time rho drops below radius, linearly interpolated between samples."""
    below = np.nonzero(rho < radius)[0]
    if len(below) == 0:
        return None
    k = below[0]
    if k == 0:
        return float(ts[0])
    return float(ts[k - 1] + (rho[k - 1] - radius) / (rho[k - 1] - rho[k]) * (ts[k] - ts[k - 1]))
