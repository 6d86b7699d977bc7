"""Unicycle regulation in polar form (paper eqs 34-36) re-timed by a rendezvous gain (eqs 37-38). Pure.

State (rho, gamma, delta): distance to the goal, angle from the heading to the goal direction, direction of the
goal seen from the agent. The gain K multiplies v and omega alike, so it re-times the motion along the same path.
Integrated in polar form: v sin(gamma)/rho = K k1 sin(gamma) cos(gamma) removes every 1/rho, and
sin(gamma)cos(gamma)/gamma uses its series near 0. No angle wrapping (delta is continuous).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass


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


def sincos_over(gamma: float) -> float:
    """sin(gamma) cos(gamma) / gamma, with its series 1 - 2 gamma^2 / 3 near 0."""
    if abs(gamma) < 1e-4:
        return 1.0 - 2.0 * gamma * gamma / 3.0
    return math.sin(gamma) * math.cos(gamma) / gamma


def polar_from_start(
    pos_xy_m: tuple[float, float], goal_xy_m: tuple[float, float], heading_rad: float | None = None
) -> Polar:
    """Initial polar state of an agent at `pos_xy_m`; heading None means pointing at the goal (gamma = 0)."""
    dx, dy = goal_xy_m[0] - pos_xy_m[0], goal_xy_m[1] - pos_xy_m[1]
    rho = math.hypot(dx, dy)
    delta = math.atan2(dy, dx)
    if heading_rad is None:
        return Polar(rho, 0.0, delta)
    gamma = (delta - heading_rad + math.pi) % (2.0 * math.pi) - math.pi
    return Polar(rho, gamma, delta)


def polar_rates(s: Polar, k: float, g: UnicycleGains) -> tuple[float, float, float]:
    """d/dt (rho, gamma, delta) of eq 35 under the control of eq 38 with rendezvous gain k."""
    gam, dl = s.gamma_rad, s.delta_rad
    sc = math.sin(gam) * math.cos(gam)
    cg = math.cos(gam)
    rho_dot = -k * g.k1 * s.rho_m * cg * cg
    delta_dot = k * g.k1 * sc
    gamma_dot = -k * (g.k2 * gam + g.k1 * g.k3 * dl * sincos_over(gam))
    return rho_dot, gamma_dot, delta_dot


def step(s: Polar, k: float, g: UnicycleGains, dt: float) -> Polar:
    """Advance the polar state by dt with the gain held (classical RK4)."""

    def add(a: Polar, d: tuple[float, float, float], h: float) -> Polar:
        return Polar(a.rho_m + h * d[0], a.gamma_rad + h * d[1], a.delta_rad + h * d[2])

    k1 = polar_rates(s, k, g)
    k2 = polar_rates(add(s, k1, dt / 2), k, g)
    k3 = polar_rates(add(s, k2, dt / 2), k, g)
    k4 = polar_rates(add(s, k3, dt), k, g)
    return Polar(
        s.rho_m + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
        s.gamma_rad + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
        s.delta_rad + dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]),
    )


def reference(s: Polar, k: float, g: UnicycleGains, goal_xy_m: tuple[float, float], k_dot: float = 0.0) -> Reference:
    """Cartesian reference of the unicycle: p = goal - rho (cos delta, sin delta), heading h = delta - gamma.

    Acceleration from v = K k1 rho cos(gamma): v' = k1 (K' rho cos(gamma) + K (rho' cos(gamma) - rho sin(gamma)
    gamma')), a = v' e_h + v omega n_h. `k_dot` is K' (0: the gain taken as constant, eq 38 as printed).
    """
    rho, gam, dl = s.rho_m, s.gamma_rad, s.delta_rad
    h = dl - gam
    ch, sh = math.cos(h), math.sin(h)
    cg, sg = math.cos(gam), math.sin(gam)
    v = k * g.k1 * rho * cg
    omega = k * (g.k2 * gam + g.k1 * sincos_over(gam) * (gam + g.k3 * dl))
    rho_dot, gamma_dot, _ = polar_rates(s, k, g)
    v_dot = k * g.k1 * (rho_dot * cg - rho * sg * gamma_dot)
    if k_dot:
        v_dot += k_dot * g.k1 * rho * cg
    return Reference(
        (goal_xy_m[0] - rho * math.cos(dl), goal_xy_m[1] - rho * math.sin(dl)),
        (v * ch, v * sh),
        (v_dot * ch - v * omega * sh, v_dot * sh + v * omega * ch),
    )


def paper_gain(rho_self_m: float, rho_peers_m: Iterable[float]) -> float:
    """Rendezvous gain: K_i = 1 + (rho_i - mean_j rho_j) / max(all rho); eq 37 for two agents.

    No peers, or every agent at the goal (max rho = 0), gives K = 1 (plain regulation).
    """
    peers = list(rho_peers_m)
    if not peers:
        return 1.0
    biggest = max(rho_self_m, *peers)
    if not biggest > 0.0:
        return 1.0
    return 1.0 + (rho_self_m - sum(peers) / len(peers)) / biggest


@dataclass(frozen=True)
class LognParams:
    """Rate-normalised log-distance consensus: gain c, clip range, guards, and peer-value aging."""

    c: float = 5.0
    k_min: float = 0.5
    k_max: float = 1.6
    cos2_min: float = 1e-3  # below this cos^2(gamma) the gain sits at its clip
    rho_min_m: float = 1e-3  # ln guard at the goal
    aging: bool = True


def logn_disagreement(rho_self_m: float, rho_peers_m: Iterable[float], p: LognParams) -> float:
    """e_i = ln rho_i - mean_j ln rho_j (ln guarded at rho_min_m); 0 without peers."""
    peers = [math.log(max(r, p.rho_min_m)) for r in rho_peers_m]
    return math.log(max(rho_self_m, p.rho_min_m)) - sum(peers) / len(peers) if peers else 0.0


def logn_gain_of(e: float, gamma_self_rad: float, p: LognParams) -> float:
    """K = clip((1 + c e) / cos^2(gamma), K_min, K_max), at its clip where cos^2(gamma) < cos2_min."""
    cg = math.cos(gamma_self_rad)
    cos2 = cg * cg
    num = 1.0 + p.c * e
    if cos2 < p.cos2_min:
        return p.k_max if num > 0 else p.k_min
    k = num / cos2
    return p.k_min if k < p.k_min else p.k_max if k > p.k_max else k


def logn_gain(rho_self_m: float, rho_peers_m: Iterable[float], gamma_self_rad: float, p: LognParams) -> float:
    """K_i = clip((1 + c (ln rho_i - mean_j ln rho_j)) / cos^2(gamma_i), K_min, K_max).

    On the unicycle d(ln rho_i)/dt = -k1 K_i cos^2(gamma_i), so while no clip is active the disagreement
    e_i = ln rho_i - mean_j ln rho_j obeys de/dt = -k1 c N/(N-1) e on any path: the distance ratios go to 1
    and every radius is reached at the same instant. No peers: K = 1 / cos^2(gamma) (clipped), i.e. the agent
    keeps the nominal log-rate -k1.
    """
    return logn_gain_of(logn_disagreement(rho_self_m, rho_peers_m, p), gamma_self_rad, p)


def logn_gain_rate(k: float, e: float, e_rate: float, gamma_prev_rad: float, dt: float, p: LognParams) -> float:
    """dK/dt over the last tick: (K - K_prev) / dt, K_prev the gain at the previous tick's gamma and at the
    disagreement e - e_rate dt (e_rate from the distances' own successive stamped values).

    With every distance fresh at both ticks this is exactly the backward difference of the gains the agent
    flew; with lost or late values the rates still come from each distance's own stamps, and a peer joining or
    leaving the mean moves e but not e_rate, so it adds no spike."""
    return (k - logn_gain_of(e - e_rate * dt, gamma_prev_rad, p)) / dt


def aged(rho_m: float, age_s: float, k1: float) -> float:
    """A held peer distance moved forward by its age at the nominal rate: rho exp(-k1 age)."""
    return rho_m * math.exp(-k1 * max(0.0, age_s))
