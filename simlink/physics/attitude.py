"""Attitude feedback linearization inner loop (paper eqs 25-27) and the thrust mapping.

Runs in the vehicle at 500 Hz, tracking the latest accepted attitude setpoint with zero desired rates and
accelerations (the outer loop produces angles only). Poles at -d1, -d2 per axis: K1 = d1 d2, K2 = d1 + d2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion.frames import wrap_pi
from simlink.physics.dynamics import Model, State, Z, _rk4, _rk4_air, euler_rad, euler_rates_radps

if TYPE_CHECKING:
    from simlink.physics.plant import Air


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
    phi, theta, psi = euler_rad(s)
    p, q, r = euler_rates_radps(s)
    om = model.omega_r
    u2 = (-model.a1 * q * r + model.a2 * q * om - k1 * (phi - phi_d) - k2 * p) / model.b1
    u3 = (-model.a3 * p * r - model.a4 * p * om - k1 * (theta - theta_d) - k2 * q) / model.b2
    u4 = (-model.a5 * p * q - k1 * wrap_pi(psi - psi_d) - k2 * r) / model.b3
    return u2, u3, u4


def fly_attitude(
    model: Model, gains: AttitudeGains, s: State, inputs: tuple[float, float, float, float], u1: float,
    phi_d: float, theta_d: float, psi_d: float, tick: int, steps: int, inner_every: int, dt: float,
    last_setpoint_s: float, loss_timeout_s: float, air: Air | None = None,
) -> tuple[State, tuple[float, float, float, float], int, bool]:
    """Fused OFFBOARD loop: up to `steps` physics steps tracking one attitude setpoint (the hot path).

    Per step, exactly as VehicleCore's generic path: the offboard-loss check at the step's start
    time (tick * dt), the inner loop on ticks divisible by `inner_every` (eqs 25-27 with the thrust `u1`),
    then RK4. Stops early before a step whose supervisor would act (offboard loss) and after a step that
    touches the ground (z <= 0), so the caller's generic path handles both.
    Returns (state, inputs, tick, touched ground). With weather (`air`): `_fly_attitude_air`.
    """
    if air is not None:
        return _fly_attitude_air(model, gains, s, inputs, u1, phi_d, theta_d, psi_d, tick, steps, inner_every, dt,
                                 last_setpoint_s, loss_timeout_s, air)
    a1, a2, a3, a4, a5 = model.a1, model.a2, model.a3, model.a4, model.a5
    b1, b2, b3 = model.b1, model.b2, model.b3
    om, inv_m, g = model.omega_r, model.inv_m, model.g
    k1, k2 = gains.k1, gains.k2
    na1, na3, na5 = -a1, -a3, -a5
    pi, two_pi = math.pi, 2.0 * math.pi
    u1_, u2, u3, u4 = inputs
    bu2, bu3, bu4, f = b1 * u2, b2 * u3, b3 * u4, u1_ * inv_m
    rk4 = _rk4
    iz = Z
    end = tick + steps
    while tick < end:
        if tick * dt - last_setpoint_s > loss_timeout_s:
            break  # the supervisor fails safe at this step: the generic path runs it
        phi, p, th, q, psi, r, z, vz, x, vx, y, vy = s
        if tick % inner_every == 0:
            # attitude_control(), inlined: same operations, same order
            u2 = (na1 * q * r + a2 * q * om - k1 * (phi - phi_d) - k2 * p) / b1
            u3 = (na3 * p * r - a4 * p * om - k1 * (th - theta_d) - k2 * q) / b2
            u4 = (na5 * p * q - k1 * ((psi - psi_d + pi) % two_pi - pi) - k2 * r) / b3
            u1_ = u1
            bu2, bu3, bu4, f = b1 * u2, b2 * u3, b3 * u4, u1 * inv_m
        s = rk4(phi, p, th, q, psi, r, z, vz, x, vx, y, vy, a1, a2, a3, a4, a5, om, bu2, bu3, bu4, f, g, dt)
        tick += 1
        if s[iz] <= 0.0:
            return s, (u1_, u2, u3, u4), tick, True
    return s, (u1_, u2, u3, u4), tick, False


def _fly_attitude_air(
    model: Model, gains: AttitudeGains, s: State, inputs: tuple[float, float, float, float], u1: float,
    phi_d: float, theta_d: float, psi_d: float, tick: int, steps: int, inner_every: int, dt: float,
    last_setpoint_s: float, loss_timeout_s: float, air: Air,
) -> tuple[State, tuple[float, float, float, float], int, bool]:
    """`fly_attitude` in weather: per step as the generic path, the offboard-loss check, the inner loop, the wind
    advanced at the step's start (`Air.advance`), then RK4 with drag (`_rk4_air`; plain `_rk4` without drag)."""
    a1, a2, a3, a4, a5 = model.a1, model.a2, model.a3, model.a4, model.a5
    b1, b2, b3 = model.b1, model.b2, model.b3
    om, inv_m, g = model.omega_r, model.inv_m, model.g
    k1, k2 = gains.k1, gains.k2
    na1, na3, na5 = -a1, -a3, -a5
    pi, two_pi = math.pi, 2.0 * math.pi
    u1_, u2, u3, u4 = inputs
    bu2, bu3, bu4, f = b1 * u2, b2 * u3, b3 * u4, u1_ * inv_m
    k_lin, c_xy, c_dz, drag = air.k_lin_per_s, air.c_xy_per_m, air.c_dz_per_m, air.drag.active
    stepping = air.stepping
    wx, wy, wz = air.wind_nwu_mps
    iz = Z
    end = tick + steps
    while tick < end:
        if tick * dt - last_setpoint_s > loss_timeout_s:
            break
        phi, p, th, q, psi, r, z, vz, x, vx, y, vy = s
        if tick % inner_every == 0:
            u2 = (na1 * q * r + a2 * q * om - k1 * (phi - phi_d) - k2 * p) / b1
            u3 = (na3 * p * r - a4 * p * om - k1 * (th - theta_d) - k2 * q) / b2
            u4 = (na5 * p * q - k1 * ((psi - psi_d + pi) % two_pi - pi) - k2 * r) / b3
            u1_ = u1
            bu2, bu3, bu4, f = b1 * u2, b2 * u3, b3 * u4, u1 * inv_m
        if stepping:
            air.advance(tick * dt, dt, s)
            wx, wy, wz = air.wind_nwu_mps
            stepping = air.stepping
        if drag:
            s = _rk4_air(phi, p, th, q, psi, r, z, vz, x, vx, y, vy, a1, a2, a3, a4, a5, om, bu2, bu3, bu4, f, g, dt,
                         wx, wy, wz, k_lin, c_xy, c_dz)
        else:
            s = _rk4(phi, p, th, q, psi, r, z, vz, x, vx, y, vy, a1, a2, a3, a4, a5, om, bu2, bu3, bu4, f, g, dt)
        tick += 1
        if s[iz] <= 0.0:
            return s, (u1_, u2, u3, u4), tick, True
    return s, (u1_, u2, u3, u4), tick, False
