"""The rendezvous laws of the fleet, on arrays (one entry per vehicle): companion/control/rendezvous.py's unicycle in
polar
form (RK4, gain held), its Cartesian reference, the paper law (eq 37 for N agents), logn with its clip and
guards, and logn's dK_r/dt (companion/control/flight.py `gain_rate`). Same formulas in the same order as the scalar
flight code; tests/test_fleet_laws.py pins each function to its scalar original.

Peers: the fleet keeps the vehicles of one mission contiguous; `Groups` sums and maximises over each mission's
vehicles, so "the mean over my peers" is (mission sum - mine) / (N - 1), what every companion of the mission
computes from the same tick's distances (mission/engines/batch.py's lockstep exchange).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission.engines.fleet.plant import Param


class Groups:
    """Missions as contiguous runs of vehicles: per-vehicle sums and maxima over the vehicle's own mission."""

    def __init__(self, sizes: np.ndarray) -> None:
        self.sizes = np.asarray(sizes, dtype=np.int64)
        self.starts = np.concatenate(([0], np.cumsum(self.sizes)[:-1])).astype(np.int64)
        self.of_vehicle = np.repeat(np.arange(len(self.sizes)), self.sizes)
        self.peers = (self.sizes - 1)[self.of_vehicle].astype(float)  # N - 1 per vehicle

    def total(self, x: np.ndarray) -> np.ndarray:
        """Per vehicle: the sum of x over its mission."""
        return np.add.reduceat(x, self.starts)[self.of_vehicle]

    def maximum(self, x: np.ndarray) -> np.ndarray:
        """Per vehicle: the max of x over its mission."""
        return np.maximum.reduceat(x, self.starts)[self.of_vehicle]

    def others_mean(self, x: np.ndarray) -> np.ndarray:
        """Per vehicle: the mean of x over the other vehicles of its mission (0 without peers)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.peers > 0, (self.total(x) - x) / self.peers, 0.0)


def sincos_over(g: np.ndarray) -> np.ndarray:
    """sin(g) cos(g) / g with its series 1 - 2 g^2 / 3 near 0."""
    small = np.abs(g) < 1e-4
    safe = np.where(small, 1.0, g)
    return np.where(small, 1.0 - 2.0 * g * g / 3.0, np.sin(safe) * np.cos(safe) / safe)


@dataclass
class Unicycle:
    """Gains of eq 36, per vehicle or shared."""

    k1: Param
    k2: Param
    k3: Param


def polar_from_start(x: np.ndarray, y: np.ndarray, gx: Param, gy: Param, heading: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The initial polar state (companion.rendezvous.polar_from_start); heading nan: pointing at the goal."""
    dx, dy = gx - x, gy - y
    delta = np.arctan2(dy, dx)
    at_goal = np.isnan(heading)
    gam = np.where(at_goal, 0.0, (delta - np.where(at_goal, 0.0, heading) + math.pi) % (2.0 * math.pi) - math.pi)
    return np.hypot(dx, dy), gam, delta


def polar_rates(rho: np.ndarray, gam: np.ndarray, dl: np.ndarray, k: np.ndarray, g: Unicycle
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """d/dt (rho, gamma, delta) of eq 35 under eq 38 with gain k."""
    cg = np.cos(gam)
    sc = np.sin(gam) * cg
    rho_dot = -k * g.k1 * rho * cg * cg
    delta_dot = k * g.k1 * sc
    gamma_dot = -k * (g.k2 * gam + g.k1 * g.k3 * dl * sincos_over(gam))
    return rho_dot, gamma_dot, delta_dot


def step(rho: np.ndarray, gam: np.ndarray, dl: np.ndarray, k: np.ndarray, g: Unicycle, dt: float
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The polar state advanced by dt with the gain held (classical RK4)."""
    h = dt / 2
    r1, g1, d1 = polar_rates(rho, gam, dl, k, g)
    r2, g2, d2 = polar_rates(rho + h * r1, gam + h * g1, dl + h * d1, k, g)
    r3, g3, d3 = polar_rates(rho + h * r2, gam + h * g2, dl + h * d2, k, g)
    r4, g4, d4 = polar_rates(rho + dt * r3, gam + dt * g3, dl + dt * d3, k, g)
    c = dt / 6
    return (rho + c * (r1 + 2 * r2 + 2 * r3 + r4), gam + c * (g1 + 2 * g2 + 2 * g3 + g4),
            dl + c * (d1 + 2 * d2 + 2 * d3 + d4))


def reference(rho: np.ndarray, gam: np.ndarray, dl: np.ndarray, k: np.ndarray, g: Unicycle, gx: Param, gy: Param,
              k_dot: np.ndarray) -> tuple[np.ndarray, ...]:
    """(px, py, vx, vy, ax, ay) of the unicycle reference (companion.rendezvous.reference)."""
    h = dl - gam
    ch, sh = np.cos(h), np.sin(h)
    cg, sg = np.cos(gam), np.sin(gam)
    v = k * g.k1 * rho * cg
    omega = k * (g.k2 * gam + g.k1 * sincos_over(gam) * (gam + g.k3 * dl))
    rho_dot, gamma_dot, _ = polar_rates(rho, gam, dl, k, g)
    v_dot = k * g.k1 * (rho_dot * cg - rho * sg * gamma_dot)
    v_dot = v_dot + k_dot * g.k1 * rho * cg  # k_dot = 0 where the term is off: adding 0.0 changes nothing
    return (gx - rho * np.cos(dl), gy - rho * np.sin(dl), v * ch, v * sh,
            v_dot * ch - v * omega * sh, v_dot * sh + v * omega * ch)


@dataclass
class Logn:
    """logn's parameters (companion.rendezvous.LognParams), per vehicle or shared."""

    c: Param
    k_min: Param
    k_max: Param
    cos2_min: Param
    rho_min_m: Param


def paper_gain(rho: np.ndarray, grp: Groups) -> np.ndarray:
    """K_i = 1 + (rho_i - mean_j rho_j) / max(all rho); 1 without peers or with every rho 0."""
    biggest = grp.maximum(rho)
    ok = (grp.peers > 0) & (biggest > 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, 1.0 + (rho - grp.others_mean(rho)) / np.where(ok, biggest, 1.0), 1.0)


def log_guarded(rho: np.ndarray, p: Logn) -> np.ndarray:
    """ln max(rho, rho_min)."""
    return np.log(np.maximum(rho, p.rho_min_m))


def logn_disagreement(ln_rho: np.ndarray, grp: Groups) -> np.ndarray:
    """e_i = ln rho_i - mean_j ln rho_j (0 without peers); peers' values are this tick's (age 0: no aging)."""
    return np.where(grp.peers > 0, ln_rho - grp.others_mean(ln_rho), 0.0)


def logn_gain_of(e: np.ndarray, gam: np.ndarray, p: Logn) -> np.ndarray:
    """K = clip((1 + c e) / cos^2(gamma), K_min, K_max), at its clip where cos^2(gamma) < cos2_min."""
    cg = np.cos(gam)
    cos2 = cg * cg
    num = 1.0 + p.c * e
    low = cos2 < p.cos2_min
    k = np.clip(num / np.where(low, 1.0, cos2), p.k_min, p.k_max)
    return np.where(low, np.where(num > 0, p.k_max, p.k_min), k)


def logn_gain_rate(k: np.ndarray, e: np.ndarray, e_rate: np.ndarray, gamma_prev: np.ndarray, dt: float,
                   p: Logn) -> np.ndarray:
    """dK/dt over the last tick: (K - K_prev) / dt with K_prev at the previous gamma and at e - e_rate dt."""
    return (k - logn_gain_of(e - e_rate * dt, gamma_prev, p)) / dt
