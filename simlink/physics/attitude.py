"""Attitude feedback linearization inner loop (paper eqs 25-27) and the thrust mapping.

Runs in the vehicle at 500 Hz, tracking the latest accepted attitude setpoint with zero desired rates and
accelerations (the outer loop produces angles only). Poles at -d1, -d2 per axis: K1 = d1 d2, K2 = d1 + d2.

Eqs 25-27 are written twice: `attitude_inputs`, the general form over an array namespace (floats for the
simulator's generic step, numpy arrays of vehicles for the fleet engine and bench/npphysics.py), and inlined in
`fly_attitude`, the OFFBOARD hot path, with the same operations in the same order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from companion.control.arrays import SCALAR
from simlink.physics.dynamics import PHI, PSI, THETA, Model, P, Q, R, State, Z, _rk4


class Air(Protocol):
    """What the fused loop needs of the air around a vehicle (simlink.physics.plant.Air, which imports this
    module: named here by its members, not imported)."""

    k_lin_per_s: float
    c_xy_per_m: float
    c_dz_per_m: float
    drag: Any  # .active: any drag at all
    wind_nwu_mps: tuple[float, float, float]

    @property
    def stepping(self) -> bool: ...

    def advance(self, time_s: float, dt_s: float, s: State) -> None: ...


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


def attitude_inputs(s: Sequence[Any], phi_d: Any, theta_d: Any, psi_d: Any, m: Any, k1: Any, k2: Any,
                    xp: Any = SCALAR) -> tuple[Any, Any, Any]:
    """U2, U3, U4 of eqs 25-27 for state `s` (simlink.physics.dynamics's layout; floats, or rows of arrays) and
    desired angles (paper frame), desired rates and accelerations zero; `m` the model (a1..a5, b1..b3, omega_r;
    `gyro` False skips the Omega_r terms where they are zero)."""
    phi, p, th, q, psi, r = s[PHI], s[P], s[THETA], s[Q], s[PSI], s[R]
    u2 = -m.a1 * q * r
    u3 = -m.a3 * p * r
    if m.gyro:
        om = m.omega_r
        u2 = u2 + m.a2 * q * om
        u3 = u3 - m.a4 * p * om
    u2 = (u2 - k1 * (phi - phi_d) - k2 * p) / m.b1
    u3 = (u3 - k1 * (th - theta_d) - k2 * q) / m.b2
    u4 = (-m.a5 * p * q - k1 * ((psi - psi_d + xp.pi) % (2.0 * xp.pi) - xp.pi) - k2 * r) / m.b3
    return u2, u3, u4


def attitude_control(
    model: Model, s: State, phi_d: float, theta_d: float, psi_d: float, gains: AttitudeGains
) -> tuple[float, float, float]:
    """U2, U3, U4 of eqs 25-27 for desired angles (paper frame), desired rates and accelerations zero."""
    return attitude_inputs(s, phi_d, theta_d, psi_d, model, gains.k1, gains.k2)


def _loss_tick(tick: int, end: int, dt: float, last_setpoint_s: float, loss_timeout_s: float) -> int:
    """The first physics tick in [tick, end) at whose start the offboard-loss check fires,
    tick * dt - last_setpoint_s > loss_timeout_s (end if none). The check is monotone in the tick, so the fused
    loop evaluates it here, a few times per call, instead of at every step."""
    t0 = (last_setpoint_s + loss_timeout_s) / dt
    if not math.isfinite(t0):  # the check is the same at every tick
        return tick if tick * dt - last_setpoint_s > loss_timeout_s else end
    c = math.ceil(t0)
    c = tick if c < tick else end if c > end else c
    while c > tick and (c - 1) * dt - last_setpoint_s > loss_timeout_s:
        c -= 1
    while c < end and not c * dt - last_setpoint_s > loss_timeout_s:
        c += 1
    return c


def fly_attitude(
    model: Model, gains: AttitudeGains, s: State, inputs: tuple[float, float, float, float], u1: float,
    phi_d: float, theta_d: float, psi_d: float, tick: int, steps: int, inner_every: int, dt: float,
    last_setpoint_s: float, loss_timeout_s: float, air: Air | None = None,
) -> tuple[State, tuple[float, float, float, float], int, bool]:
    """Fused OFFBOARD loop: up to `steps` physics steps tracking one attitude setpoint (the hot path).

    Per step, exactly as VehicleCore's generic path: the offboard-loss check at the step's start
    time (tick * dt), the inner loop on ticks divisible by `inner_every` (eqs 25-27 with the thrust `u1`),
    with weather (`air`) the wind advanced at the step's start (`Air.advance`), then RK4 (with drag when the
    airframe has any). Stops early before a step whose supervisor would act (offboard loss) and after a step
    that touches the ground (z <= 0), so the caller's generic path handles both.
    Returns (state, inputs, tick, touched ground).
    """
    a1, a2, a3, a4, a5 = model.a1, model.a2, model.a3, model.a4, model.a5
    b1, b2, b3 = model.b1, model.b2, model.b3
    om, inv_m, g = model.omega_r, model.inv_m, model.g
    k1, k2 = gains.k1, gains.k2
    na1, na3, na5 = -a1, -a3, -a5
    pi, two_pi = math.pi, 2.0 * math.pi
    u1_, u2, u3, u4 = inputs
    bu2, bu3, bu4, f = b1 * u2, b2 * u3, b3 * u4, u1_ * inv_m
    f_sp = u1 * inv_m  # the setpoint's U1 / m, held from the first inner-loop tick on
    rk4 = _rk4
    iz = Z
    end = _loss_tick(tick, tick + steps, dt, last_setpoint_s, loss_timeout_s)
    stepping = drag = False
    wind: tuple[float, float, float, float, float, float] | None = None
    if air is not None:
        k_lin, c_xy, c_dz, drag = air.k_lin_per_s, air.c_xy_per_m, air.c_dz_per_m, air.drag.active
        stepping = air.stepping
        if drag:
            wx, wy, wz = air.wind_nwu_mps
            wind = (wx, wy, wz, k_lin, c_xy, c_dz)
    inner = tick + (-tick) % inner_every  # the next tick divisible by inner_every: the inner loop runs there
    while tick < end:
        phi, p, th, q, psi, r, z, vz, x, vx, y, vy = s
        if tick == inner:
            inner += inner_every
            # attitude_inputs(), inlined: same operations, same order
            u2 = (na1 * q * r + a2 * q * om - k1 * (phi - phi_d) - k2 * p) / b1
            u3 = (na3 * p * r - a4 * p * om - k1 * (th - theta_d) - k2 * q) / b2
            u4 = (na5 * p * q - k1 * ((psi - psi_d + pi) % two_pi - pi) - k2 * r) / b3
            u1_ = u1
            bu2 = b1 * u2
            bu3 = b2 * u3
            bu4 = b3 * u4
            f = f_sp
        if stepping:
            air.advance(tick * dt, dt, s)  # type: ignore[union-attr]
            stepping = air.stepping  # type: ignore[union-attr]
            if drag:
                wx, wy, wz = air.wind_nwu_mps  # type: ignore[union-attr]
                wind = (wx, wy, wz, k_lin, c_xy, c_dz)
        s = rk4(phi, p, th, q, psi, r, z, vz, x, vx, y, vy, a1, a2, a3, a4, a5, om, bu2, bu3, bu4, f, g, dt, wind)
        tick += 1
        if s[iz] <= 0.0:
            return s, (u1_, u2, u3, u4), tick, True
    return s, (u1_, u2, u3, u4), tick, False
