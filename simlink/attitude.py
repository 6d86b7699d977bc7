"""Attitude feedback linearization inner loop (paper eqs 25-27) and the thrust mapping.

Runs in the vehicle at 500 Hz, tracking the latest accepted attitude setpoint with zero desired rates and
accelerations (the outer loop produces angles only). Poles at -d1, -d2 per axis: K1 = d1 d2, K2 = d1 + d2.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.frames import wrap_pi

from .dynamics import Model, State


@dataclass(frozen=True)
class AttitudeGains:
    """Pole locations of the attitude loops [rad/s]; defaults d = (10, 15): K1 = 150, K2 = 25."""

    d1: float = 10.0
    d2: float = 15.0

    @property
    def k1(self) -> float:
        return self.d1 * self.d2

    @property
    def k2(self) -> float:
        return self.d1 + self.d2


def attitude_control(
    model: Model, s: State, phi_d: float, theta_d: float, psi_d: float, gains: AttitudeGains
) -> tuple[float, float, float]:
    """U2, U3, U4 of eqs 25-27 for desired angles (paper frame), desired rates and accelerations zero."""
    k1, k2 = gains.k1, gains.k2
    p, q, r = s[1], s[3], s[5]
    om = model.omega_r
    u2 = (-model.a1 * q * r + model.a2 * q * om - k1 * (s[0] - phi_d) - k2 * p) / model.b1
    u3 = (-model.a3 * p * r - model.a4 * p * om - k1 * (s[2] - theta_d) - k2 * q) / model.b2
    u4 = (-model.a5 * p * q - k1 * wrap_pi(s[4] - psi_d) - k2 * r) / model.b3
    return u2, u3, u4
