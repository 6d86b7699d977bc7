"""The fleet's translational loop on arrays: companion/control/translation.py's feedback linearization (altitude, x-y PD
plus feedforward, exact inversion of eq 4, tilt and thrust clips), its disturbance observer, and
companion/control/filters.py's alpha-beta tracker (the ln(rho) filter). Same formulas in the same order as the scalar
code; tests/test_fleet_laws.py pins each to its scalar original.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.engines.fleet.plant import Param


@dataclass
class Translation:
    """Gains and the companion's model of its airframe, per vehicle or shared (TranslationGains, VehicleModel)."""

    kz1: Param
    kz2: Param
    kx1: Param
    kx2: Param
    max_tilt: Param
    mass: Param
    g: Param
    max_thrust_n: Param
    observer_pole: Param  # 0: off (the paper's PD controller)


def control(pos: np.ndarray, vel: np.ndarray, phi: np.ndarray, theta: np.ndarray, ref: tuple[np.ndarray, ...],
            alt: Param, psi_d: Param, t: Translation, dist: np.ndarray) -> tuple[np.ndarray, ...]:
    """(phi_d, theta_d, psi_d, thrust_norm) of companion.translation.control; `dist` (3, N) the disturbance
    estimate (zeros without the observer: subtracting 0.0 changes nothing)."""
    px, py, vx, vy, ax_ref, ay_ref = ref
    tilt = np.cos(phi) * np.cos(theta)
    u1 = t.mass * (t.g - t.kz1 * (pos[2] - alt) - t.kz2 * vel[2] - dist[2]) / np.maximum(tilt, 0.1)
    u1 = np.clip(u1, 0.0, t.max_thrust_n)
    ax = ax_ref - t.kx1 * (pos[0] - px) - t.kx2 * (vel[0] - vx) - dist[0]
    ay = ay_ref - t.kx1 * (pos[1] - py) - t.kx2 * (vel[1] - vy) - dist[1]
    lift = u1 > 1e-9
    safe = np.where(lift, u1, 1.0)
    ux = np.where(lift, t.mass * ax / safe, 0.0)
    uy = np.where(lift, t.mass * ay / safe, 0.0)
    sp, cp = np.sin(psi_d), np.cos(psi_d)
    phi_d = np.arcsin(np.clip(ux * sp - uy * cp, -1.0, 1.0))
    theta_d = np.arcsin(np.clip((ux * cp + uy * sp) / np.cos(phi_d), -1.0, 1.0))
    lim = t.max_tilt
    return (np.clip(phi_d, -lim, lim), np.clip(theta_d, -lim, lim), np.broadcast_to(psi_d, u1.shape),
            u1 / t.max_thrust_n)


def thrust_axis(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """R e3 (3, N) for ZYX angles."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack((cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct))


def alpha_beta_gains(pole: Param, h: float) -> tuple[Param, Param]:
    """companion.control.filters.alpha_beta_gains on arrays: both poles of the sampled tracker at -pole."""
    theta = np.exp(-np.asarray(pole, dtype=float) * h)
    return 1.0 - theta * theta, (1.0 - theta) * (1.0 - theta)


@dataclass
class Observer:
    """Disturbance observer state of every vehicle (companion.translation.Observer): velocity and disturbance
    estimates (3, N), the thrust sent after the last update and the measured thrust axis then."""

    vel: np.ndarray
    dist: np.ndarray
    thrust_n: np.ndarray
    e3: np.ndarray

    def select(self, keep: np.ndarray) -> None:
        self.vel, self.dist = self.vel[:, keep], self.dist[:, keep]
        self.thrust_n, self.e3 = self.thrust_n[keep], self.e3[:, keep]


def observe(o: Observer, vel: np.ndarray, e3: np.ndarray, h: float, t: Translation) -> None:
    """One velocity sample, h s after the last, through the observer (companion.translation.observe, in place)."""
    alpha, beta = alpha_beta_gains(t.observer_pole, h)
    k = o.thrust_n / t.mass / 2.0
    a_xy_max = t.max_thrust_n * np.sin(t.max_tilt) / t.mass
    lo = (-a_xy_max, -a_xy_max, -t.g)
    hi = (a_xy_max, a_xy_max, t.max_thrust_n / t.mass - t.g)
    for i in range(3):
        a = k * (o.e3[i] + e3[i])
        if i == 2:
            a = a - t.g
        pred = o.vel[i] + h * (a + o.dist[i])
        r = vel[i] - pred
        o.vel[i] = pred + alpha * r
        o.dist[i] = np.clip(o.dist[i] + beta / h * r, lo[i], hi[i])
    o.e3 = e3


@dataclass
class LogTrack:
    """The distance filter (companion.filters.RhoFilter): the alpha-beta tracker of ln(rho), value and rate."""

    value: np.ndarray
    rate: np.ndarray

    def select(self, keep: np.ndarray) -> None:
        self.value, self.rate = self.value[keep], self.rate[keep]


RHO_MIN_M = 1e-3  # companion.filters.RHO_MIN_M


def filter_rho(f: LogTrack, rho: np.ndarray, h: float, pole: Param) -> np.ndarray:
    """One measured distance per vehicle through the filter (in place); returns the filtered distance."""
    alpha, beta = alpha_beta_gains(pole, h)
    z = np.log(np.maximum(rho, RHO_MIN_M))
    x = f.value + h * f.rate
    r = z - x
    f.value = x + alpha * r
    f.rate = f.rate + beta / h * r
    return np.exp(f.value)

