"""A vectorised numpy variant of the simulator's physics: N vehicles stepped as arrays (bench only).

The same closed loop as VehicleCore in OFFBOARD (attitude inner loop eqs 25-27 every `inner_every` steps,
RK4 of eq 2 at dt), with the state as a (12, N) array, so bench/run.py can choose the implementation by
measurement. It agrees with the scalar path to float rounding (numpy's sin/cos may differ from libm
by an ulp).
"""

from __future__ import annotations

import math

import numpy as np

from simlink.physics.attitude import AttitudeGains
from simlink.physics.dynamics import Model


class VectorFleet:
    """N vehicles of one airframe tracking per-vehicle attitude setpoints with per-vehicle thrust."""

    def __init__(self, model: Model, gains: AttitudeGains, state: np.ndarray) -> None:
        self.m = model
        self.k1, self.k2 = gains.k1, gains.k2
        self.s = np.array(state, dtype=float).reshape(12, -1)
        n = self.s.shape[1]
        self.u = np.zeros((4, n))
        self.tick = 0

    def _deriv(self, s: np.ndarray, f: np.ndarray, bu: np.ndarray) -> np.ndarray:
        m = self.m
        phi, p, th, q, psi, r = s[0], s[1], s[2], s[3], s[4], s[5]
        cphi, sphi, cth, sth, cpsi, spsi = (
            np.cos(phi),
            np.sin(phi),
            np.cos(th),
            np.sin(th),
            np.cos(psi),
            np.sin(psi),
        )
        om = m.omega_r
        d = np.empty_like(s)
        d[0], d[2], d[4] = p, q, r
        d[1] = m.a1 * q * r - m.a2 * q * om + bu[0]
        d[3] = m.a3 * p * r + m.a4 * p * om + bu[1]
        d[5] = m.a5 * p * q + bu[2]
        d[6], d[8], d[10] = s[7], s[9], s[11]
        d[7] = -m.g + cphi * cth * f
        d[9] = (cphi * sth * cpsi + sphi * spsi) * f
        d[11] = (cphi * sth * spsi - sphi * cpsi) * f
        return d

    def advance(
        self,
        steps: int,
        dt: float,
        inner_every: int,
        u1: np.ndarray,
        phi_d: np.ndarray,
        theta_d: np.ndarray,
        psi_d: np.ndarray,
    ) -> None:
        m, k1, k2 = self.m, self.k1, self.k2
        for _ in range(steps):
            s = self.s
            if self.tick % inner_every == 0:
                p, q, r = s[1], s[3], s[5]
                om = m.omega_r
                wrap = (s[4] - psi_d + math.pi) % (2.0 * math.pi) - math.pi
                self.u[0] = u1
                self.u[1] = (-m.a1 * q * r + m.a2 * q * om - k1 * (s[0] - phi_d) - k2 * p) / m.b1
                self.u[2] = (-m.a3 * p * r - m.a4 * p * om - k1 * (s[2] - theta_d) - k2 * q) / m.b2
                self.u[3] = (-m.a5 * p * q - k1 * wrap - k2 * r) / m.b3
            f = self.u[0] * m.inv_m
            bu = np.array([m.b1 * self.u[1], m.b2 * self.u[2], m.b3 * self.u[3]])
            h = 0.5 * dt
            k_1 = self._deriv(s, f, bu)
            k_2 = self._deriv(s + h * k_1, f, bu)
            k_3 = self._deriv(s + h * k_2, f, bu)
            k_4 = self._deriv(s + dt * k_3, f, bu)
            self.s = s + (dt / 6.0) * (k_1 + 2.0 * k_2 + 2.0 * k_3 + k_4)
            self.tick += 1
