"""Unicycle regulation in polar form (paper eqs 34-36) re-timed by a rendezvous gain (eqs 37-38). Pure.

State (rho, gamma, delta): distance to the goal, angle from the heading to the goal direction, direction of the
goal seen from the agent. The gain K multiplies v and omega alike, so it re-times the motion along the same path.
Integrated in polar form: v sin(gamma)/rho = K k1 sin(gamma) cos(gamma) removes every 1/rho, and
sin(gamma)cos(gamma)/gamma uses its series near 0. No angle wrapping (delta is continuous).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable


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


def reference(s: Polar, k: float, g: UnicycleGains, goal_xy_m: tuple[float, float]) -> Reference:
    """Cartesian reference of the unicycle: p = goal - rho (cos delta, sin delta), heading h = delta - gamma."""
    rho, gam, dl = s.rho_m, s.gamma_rad, s.delta_rad
    h = dl - gam
    ch, sh = math.cos(h), math.sin(h)
    cg, sg = math.cos(gam), math.sin(gam)
    v = k * g.k1 * rho * cg
    omega = k * (g.k2 * gam + g.k1 * sincos_over(gam) * (gam + g.k3 * dl))
    rho_dot, gamma_dot, _ = polar_rates(s, k, g)
    v_dot = k * g.k1 * (rho_dot * cg - rho * sg * gamma_dot)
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
