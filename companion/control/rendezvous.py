"""Unicycle regulation in polar form (paper eqs 34-36) re-timed by a rendezvous gain (eqs 37-38). Pure.

State (rho, gamma, delta): distance to the goal, angle from the heading to the goal direction, direction of the
goal seen from the agent. The gain K multiplies v and omega alike, so it re-times the motion along the same path.
Integrated in polar form: v sin(gamma)/rho = K k1 sin(gamma) cos(gamma) removes every 1/rho, and
sin(gamma)cos(gamma)/gamma uses its series near 0. No angle wrapping (delta is continuous).

Each formula is written once over an array namespace `xp` (companion/control/arrays.py): `unicycle_start`,
`unicycle_rates`, `unicycle_step`, `unicycle_reference`, `paper_gain_of`, `logn_disagreement_of`,
`logn_gain_of`, `logn_gain_rate`, `log_rate`, `aged` take floats (the default, SCALAR: the flight code) or arrays
of vehicles (numpy: the fleet engine); `polar_from_start`, `step`, `reference` and the gains over a list of
peers are the flight code's API on `Polar` and `Reference`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from companion.control.arrays import SCALAR
from companion.control.filters import log_guarded


@dataclass(frozen=True)
class UnicycleGains:
    """Regulation gains of eq 36 (reference set: k1 = 0.2, k2 = 1.0, k3 = 1.0)."""

    k1: float = 0.2
    k2: float = 1.0
    k3: float = 1.0


@dataclass(frozen=True)
class Polar:
    """Unicycle state in polar coordinates about the goal."""

    rho_m: float
    gamma_rad: float
    delta_rad: float


@dataclass(frozen=True)
class Reference:
    """What the UAV tracks: horizontal position, velocity and acceleration (paper frame x-y)."""

    pos_xy_m: tuple[float, float]
    vel_xy_mps: tuple[float, float]
    acc_xy_mps2: tuple[float, float]


def sincos_over(gamma: float, xp: Any = SCALAR) -> float:
    """sin(gamma) cos(gamma) / gamma, with its series 1 - 2 gamma^2 / 3 near 0."""
    small = xp.abs(gamma) < 1e-4
    safe = xp.where(small, 1.0, gamma)
    return xp.where(small, 1.0 - 2.0 * gamma * gamma / 3.0, xp.sin(safe) * xp.cos(safe) / safe)


def unicycle_start(x: float, y: float, goal_x: float, goal_y: float, heading_rad: float, xp: Any = SCALAR
                   ) -> tuple[float, float, float]:
    """(rho, gamma, delta) of an agent at (x, y); heading nan means pointing at the goal (gamma = 0)."""
    dx, dy = goal_x - x, goal_y - y
    delta = xp.arctan2(dy, dx)
    toward = xp.isnan(heading_rad)
    gamma = xp.where(toward, 0.0, (delta - xp.where(toward, 0.0, heading_rad) + xp.pi) % (2.0 * xp.pi) - xp.pi)
    return xp.hypot(dx, dy), gamma, delta


def polar_from_start(
    pos_xy_m: tuple[float, float], goal_xy_m: tuple[float, float], heading_rad: float | None = None
) -> Polar:
    """Initial polar state of an agent at `pos_xy_m`; heading None means pointing at the goal (gamma = 0)."""
    return Polar(*unicycle_start(pos_xy_m[0], pos_xy_m[1], goal_xy_m[0], goal_xy_m[1],
                                 math.nan if heading_rad is None else heading_rad))


def unicycle_rates(rho: float, gam: float, dl: float, k: float, g: UnicycleGains, xp: Any = SCALAR
                   ) -> tuple[float, float, float]:
    """d/dt (rho, gamma, delta) of eq 35 under the control of eq 38 with rendezvous gain k."""
    cg = xp.cos(gam)
    sc = xp.sin(gam) * cg
    rho_dot = -k * g.k1 * rho * cg * cg
    delta_dot = k * g.k1 * sc
    gamma_dot = -k * (g.k2 * gam + g.k1 * g.k3 * dl * sincos_over(gam, xp))
    return rho_dot, gamma_dot, delta_dot


def polar_rates(s: Polar, k: float, g: UnicycleGains) -> tuple[float, float, float]:
    """d/dt (rho, gamma, delta) of eq 35 under the control of eq 38 with rendezvous gain k."""
    return unicycle_rates(s.rho_m, s.gamma_rad, s.delta_rad, k, g)


def unicycle_step(rho: float, gam: float, dl: float, k: float, g: UnicycleGains, dt: float, xp: Any = SCALAR
                  ) -> tuple[float, float, float]:
    """(rho, gamma, delta) advanced by dt with the gain held (classical RK4)."""
    h = dt / 2
    r1, g1, d1 = unicycle_rates(rho, gam, dl, k, g, xp)
    r2, g2, d2 = unicycle_rates(rho + h * r1, gam + h * g1, dl + h * d1, k, g, xp)
    r3, g3, d3 = unicycle_rates(rho + h * r2, gam + h * g2, dl + h * d2, k, g, xp)
    r4, g4, d4 = unicycle_rates(rho + dt * r3, gam + dt * g3, dl + dt * d3, k, g, xp)
    c = dt / 6
    return (rho + c * (r1 + 2 * r2 + 2 * r3 + r4), gam + c * (g1 + 2 * g2 + 2 * g3 + g4),
            dl + c * (d1 + 2 * d2 + 2 * d3 + d4))


def step(s: Polar, k: float, g: UnicycleGains, dt: float) -> Polar:
    """Advance the polar state by dt with the gain held (classical RK4)."""
    return Polar(*unicycle_step(s.rho_m, s.gamma_rad, s.delta_rad, k, g, dt))


def unicycle_reference(rho: float, gam: float, dl: float, k: float, g: UnicycleGains, goal_x: float,
                       goal_y: float, k_dot: float = 0.0, xp: Any = SCALAR) -> tuple[float, ...]:
    """(px, py, vx, vy, ax, ay): the Cartesian reference of the unicycle (`reference`)."""
    h = dl - gam
    ch, sh = xp.cos(h), xp.sin(h)
    cg, sg = xp.cos(gam), xp.sin(gam)
    v = k * g.k1 * rho * cg
    omega = k * (g.k2 * gam + g.k1 * sincos_over(gam, xp) * (gam + g.k3 * dl))
    rho_dot, gamma_dot, _ = unicycle_rates(rho, gam, dl, k, g, xp)
    v_dot = k * g.k1 * (rho_dot * cg - rho * sg * gamma_dot)
    v_dot = xp.where(k_dot != 0.0, v_dot + k_dot * g.k1 * rho * cg, v_dot)
    return (goal_x - rho * xp.cos(dl), goal_y - rho * xp.sin(dl), v * ch, v * sh,
            v_dot * ch - v * omega * sh, v_dot * sh + v * omega * ch)


def reference(s: Polar, k: float, g: UnicycleGains, goal_xy_m: tuple[float, float], k_dot: float = 0.0) -> Reference:
    """Cartesian reference of the unicycle: p = goal - rho (cos delta, sin delta), heading h = delta - gamma.

    Acceleration from v = K k1 rho cos(gamma): v' = k1 (K' rho cos(gamma) + K (rho' cos(gamma) - rho sin(gamma)
    gamma')), a = v' e_h + v omega n_h. `k_dot` is K' (0: the gain taken as constant, eq 38 as printed).
    """
    px, py, vx, vy, ax, ay = unicycle_reference(s.rho_m, s.gamma_rad, s.delta_rad, k, g, goal_xy_m[0],
                                                goal_xy_m[1], k_dot)
    return Reference((px, py), (vx, vy), (ax, ay))


def paper_gain_of(rho_m: float, others_mean_m: float, biggest_m: float, has_peers: bool, xp: Any = SCALAR
                  ) -> float:
    """K_i = 1 + (rho_i - mean_j rho_j) / max(all rho), from the peers' mean and the biggest distance of all;
    1 without peers or with every agent at the goal (max rho = 0)."""
    ok = has_peers & (biggest_m > 0.0)
    return xp.where(ok, 1.0 + (rho_m - others_mean_m) / xp.where(ok, biggest_m, 1.0), 1.0)


def paper_gain(rho_self_m: float, rho_peers_m: Iterable[float]) -> float:
    """Rendezvous gain: K_i = 1 + (rho_i - mean_j rho_j) / max(all rho); eq 37 for two agents.

    No peers, or every agent at the goal (max rho = 0), gives K = 1 (plain regulation).
    """
    peers = list(rho_peers_m)
    if not peers:
        return 1.0
    return paper_gain_of(rho_self_m, sum(peers) / len(peers), max(rho_self_m, *peers), True)


@dataclass(frozen=True)
class LognParams:
    """Rate-normalised log-distance consensus: gain c, clip range, guards, and peer-value aging."""

    c: float = 5.0
    k_min: float = 0.5
    k_max: float = 1.6
    cos2_min: float = 1e-3  # below this cos^2(gamma) the gain sits at its clip
    rho_min_m: float = 1e-3  # ln guard at the goal
    aging: bool = True


def logn_disagreement_of(ln_rho: float, ln_others_mean: float, has_peers: bool, xp: Any = SCALAR) -> float:
    """e_i = ln rho_i - mean_j ln rho_j (the logs guarded: `filters.log_guarded`); 0 without peers."""
    return xp.where(has_peers, ln_rho - ln_others_mean, 0.0)


def logn_disagreement(rho_self_m: float, rho_peers_m: Iterable[float], p: LognParams) -> float:
    """e_i = ln rho_i - mean_j ln rho_j (ln guarded at rho_min_m); 0 without peers."""
    peers = [log_guarded(r, p.rho_min_m) for r in rho_peers_m]
    if not peers:
        return 0.0
    return logn_disagreement_of(log_guarded(rho_self_m, p.rho_min_m), sum(peers) / len(peers), True)


def logn_gain_of(e: float, gamma_self_rad: float, p: LognParams, xp: Any = SCALAR) -> float:
    """K = clip((1 + c e) / cos^2(gamma), K_min, K_max), at its clip where cos^2(gamma) < cos2_min."""
    cg = xp.cos(gamma_self_rad)
    cos2 = cg * cg
    num = 1.0 + p.c * e
    low = cos2 < p.cos2_min
    k = xp.clip(num / xp.where(low, 1.0, cos2), p.k_min, p.k_max)
    return xp.where(low, xp.where(num > 0, p.k_max, p.k_min), k)


def logn_gain(rho_self_m: float, rho_peers_m: Iterable[float], gamma_self_rad: float, p: LognParams) -> float:
    """K_i = clip((1 + c (ln rho_i - mean_j ln rho_j)) / cos^2(gamma_i), K_min, K_max).

    On the unicycle d(ln rho_i)/dt = -k1 K_i cos^2(gamma_i), so while no clip is active the disagreement
    e_i = ln rho_i - mean_j ln rho_j obeys de/dt = -k1 c N/(N-1) e on any path: the distance ratios go to 1
    and every radius is reached at the same instant. No peers: K = 1 / cos^2(gamma) (clipped), i.e. the agent
    keeps the nominal log-rate -k1.
    """
    return logn_gain_of(logn_disagreement(rho_self_m, rho_peers_m, p), gamma_self_rad, p)


def logn_gain_rate(k: float, e: float, e_rate: float, gamma_prev_rad: float, dt: float, p: LognParams,
                   xp: Any = SCALAR) -> float:
    """dK/dt over the last tick: (K - K_prev) / dt, K_prev the gain at the previous tick's gamma and at the
    disagreement e - e_rate dt (e_rate from the distances' own successive stamped values).

    With every distance fresh at both ticks this is exactly the backward difference of the gains the agent
    flew; with lost or late values the rates still come from each distance's own stamps, and a peer joining or
    leaving the mean moves e but not e_rate, so it adds no spike."""
    return (k - logn_gain_of(e - e_rate * dt, gamma_prev_rad, p, xp)) / dt


def log_rate(rho_m: float, rho_prev_m: float, dt_s: float, rho_min_m: float, xp: Any = SCALAR) -> float:
    """d ln(rho) / dt from two successive distances dt_s apart (ln guarded as the logn law's)."""
    return (log_guarded(rho_m, rho_min_m, xp) - log_guarded(rho_prev_m, rho_min_m, xp)) / dt_s


def aged(rho_m: float, age_s: float, k1: float, xp: Any = SCALAR) -> float:
    """A held peer distance moved forward by its age at the nominal rate: rho exp(-k1 age)."""
    return rho_m * xp.exp(-k1 * xp.maximum(0.0, age_s))
