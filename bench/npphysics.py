"""A vectorised numpy variant of the simulator's physics: N vehicles stepped as arrays (bench only).

The same closed loop as VehicleCore in OFFBOARD (attitude inner loop eqs 25-27 every `inner_every` steps,
RK4 of eq 2 at dt), with the state as a (12, N) array in the simulator's layout, so bench/run.py can choose
the implementation by measurement. The formulas are the simulator's own general forms called with numpy
(simlink.physics.dynamics `derivative`, simlink.physics.attitude `attitude_inputs`); it agrees with the scalar
path to float rounding (numpy's sin/cos may differ from libm by an ulp).
"""

from __future__ import annotations

import numpy as np

from simlink.physics.attitude import AttitudeGains, attitude_inputs
from simlink.physics.dynamics import Model, derivative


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
        return np.array(derivative(s, bu[0], bu[1], bu[2], f, self.m, None, np))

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
        m = self.m
        for _ in range(steps):
            s = self.s
            if self.tick % inner_every == 0:
                self.u[0] = u1
                self.u[1], self.u[2], self.u[3] = attitude_inputs(s, phi_d, theta_d, psi_d, m, self.k1, self.k2, np)
            f = self.u[0] * m.inv_m
            bu = np.array([m.b1 * self.u[1], m.b2 * self.u[2], m.b3 * self.u[3]])
            h = 0.5 * dt
            k_1 = self._deriv(s, f, bu)
            k_2 = self._deriv(s + h * k_1, f, bu)
            k_3 = self._deriv(s + h * k_2, f, bu)
            k_4 = self._deriv(s + dt * k_3, f, bu)
            self.s = s + (dt / 6.0) * (k_1 + 2.0 * k_2 + 2.0 * k_3 + k_4)
            self.tick += 1
