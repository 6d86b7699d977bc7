"""12-state Bouabdallah quadrotor model (paper eq 2 with the errata), integrated by RK4.

Frame: the paper's, x north, y west, z up. State order (paper): phi, phi', theta, theta', psi, psi',
z, z', x, x', y, y'. Inputs: U1 total thrust [N], U2..U4 the roll/pitch/yaw inputs of eq 2.

Implementation chosen by measurement (bench/, docs/performance.md): scalar Python floats with the derivative
inlined cost ~20 us per RK4 step, small numpy arrays ~25x more for one vehicle; the hand-inlined `_rk4` on
local floats ~5 us (bench/run.py measures all three).

Eq 2 is written twice: `derivative`, the general form over an array namespace (`companion.control.arrays`:
floats for `Model.derivative`, numpy arrays of vehicles for the fleet engine and bench/npphysics.py), and `_rk4`,
the hot path hand-inlined on local floats, the same operations in the same order (bitwise equal to a textbook
RK4 of `Model.derivative`). Weather (wind and drag, `simlink.drag`'s model): `air` adds to each stage's
translational derivative the drag of that stage's air-relative velocity, the wind held over the step; without
it every operation is the still-air step's, so a mission without weather flies bit for bit as before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from companion.control.airframe import Airframe
from companion.control.arrays import SCALAR

# Airframe re-exported: the simulator's model is bound to one
__all__ = ["Airframe", "Model", "State", "derivative", "drag_accel"]

State = tuple[float, float, float, float, float, float, float, float, float, float, float, float]

# The state's layout is known here only; other modules use these names or the accessors below.
PHI, P, THETA, Q, PSI, R, Z, VZ, X, VX, Y, VY = range(12)


def at_rest(pos_nwu_m: tuple[float, float, float], yaw_rad: float) -> State:
    """The state of a vehicle at rest, level, at `pos_nwu_m` with heading `yaw_rad` (paper frame)."""
    x, y, z = pos_nwu_m
    return (0.0, 0.0, 0.0, 0.0, yaw_rad, 0.0, z, 0.0, x, 0.0, y, 0.0)


def on_ground(s: State) -> State:
    """`s` put on the ground: level, at rest, z = 0; horizontal position and heading kept."""
    return (0.0, 0.0, 0.0, 0.0, s[PSI], 0.0, 0.0, 0.0, s[X], 0.0, s[Y], 0.0)


def altitude_m(s: State) -> float:
    """Height z above the ground (up positive)."""
    return s[Z]


def position_m(s: State) -> tuple[float, float, float]:
    """(x, y, z) in the paper frame (north, west, up)."""
    return s[X], s[Y], s[Z]


def velocity_mps(s: State) -> tuple[float, float, float]:
    """(x', y', z') in the paper frame."""
    return s[VX], s[VY], s[VZ]


def euler_rad(s: State) -> tuple[float, float, float]:
    """(phi, theta, psi), ZYX Euler angles in the paper frame."""
    return s[PHI], s[THETA], s[PSI]


def euler_rates_radps(s: State) -> tuple[float, float, float]:
    """(phi', theta', psi')."""
    return s[P], s[Q], s[R]


def drag_accel(ax: float, ay: float, az: float, bx: float, by: float, bz: float, k_lin: float, c_xy: float,
               c_dz: float, xp: Any = SCALAR) -> tuple[float, float, float]:
    """Drag acceleration [m/s^2] for the air-relative velocity a and the thrust axis b (unit), in one frame:
    -(k_lin + |a| c_xy) a - |a| c_dz (a . b) b, with c_xy = quad_xy / m and c_dz = (quad_z - quad_xy) / m
    (simlink.drag's model; rotation-invariant, so the paper frame needs no conversion, and b's sign cancels)."""
    speed = xp.sqrt(ax * ax + ay * ay + az * az)
    lin = k_lin + speed * c_xy
    along = speed * c_dz * (ax * bx + ay * by + az * bz)
    return -lin * ax - along * bx, -lin * ay - along * by, -lin * az - along * bz


def derivative(s: Sequence[Any], bu2: Any, bu3: Any, bu4: Any, f: Any, m: Any, air: Sequence[Any] | None = None,
               xp: Any = SCALAR) -> tuple[Any, ...]:
    """dX/dt of eq 2 (errata applied, z up) for state `s` (this module's layout; floats, or rows of arrays):
    bu2..bu4 = b1 U2, b2 U3, b3 U4 and f = U1 / m, `m` the model (a1..a5, omega_r, g; `gyro` and `yaw_coupling`
    False skip the terms a2, a4 and a5 where they are zero: the fleet's economy, exact but for the sign of a zero).
    `air` (wind x, y, z in the paper frame, k_lin, c_xy, c_dz): plus the drag of the air-relative velocity."""
    phi, p, th, q, psi, r, _z, vz, _x, vx, _y, vy = s
    cphi, sphi = xp.cos(phi), xp.sin(phi)
    cth, sth = xp.cos(th), xp.sin(th)
    cpsi, spsi = xp.cos(psi), xp.sin(psi)
    om = m.omega_r
    dp = m.a1 * q * r
    dq = m.a3 * p * r
    if m.gyro:
        dp = dp - m.a2 * q * om
        dq = dq + m.a4 * p * om
    dr = m.a5 * p * q + bu4 if m.yaw_coupling else bu4
    cs = cphi * sth
    bx, by, bz = cs * cpsi + sphi * spsi, cs * spsi - sphi * cpsi, cphi * cth
    dvz, dvx, dvy = -m.g + bz * f, bx * f, by * f
    if air is not None:
        wx, wy, wz, k_lin, c_xy, c_dz = air
        ex, ey, ez = drag_accel(vx - wx, vy - wy, vz - wz, bx, by, bz, k_lin, c_xy, c_dz, xp)
        dvz, dvx, dvy = dvz + ez, dvx + ex, dvy + ey
    return (p, dp + bu2, q, dq + bu3, r, dr, vz, dvz, vx, dvx, vy, dvy)


class Model:
    """The vehicle model bound to one airframe: `derivative` and the `rk4` step (pure functions of state)."""

    def __init__(self, airframe: Airframe) -> None:
        self.airframe = airframe
        self.a1, self.a2, self.a3, self.a4, self.a5, self.b1, self.b2, self.b3 = airframe.coefficients
        self.inv_m = 1.0 / airframe.mass_kg
        self.g = airframe.g_mps2
        self.omega_r = airframe.omega_r_radps

    gyro = yaw_coupling = True  # every term of eq 2, zero or not: bitwise the inlined `_rk4`

    def derivative(self, s: State, u1: float, u2: float, u3: float, u4: float) -> State:
        """dX/dt of eq 2 (errata applied, z up)."""
        return derivative(s, self.b1 * u2, self.b2 * u3, self.b3 * u4, u1 * self.inv_m, self)  # type: ignore

    def rk4(self, s: State, u1: float, u2: float, u3: float, u4: float, dt: float) -> State:
        """One classical Runge-Kutta step with the inputs held over the step.

        Hand-inlined on local floats (no tuples, zips or calls per stage): the same operations in the same
        order as four `derivative` calls, so the result is bit-identical to the textbook form, ~2.5x faster.
        """
        phi, p, th, q, psi, r, z, vz, x, vx, y, vy = s
        return _rk4(phi, p, th, q, psi, r, z, vz, x, vx, y, vy, self.a1, self.a2, self.a3, self.a4, self.a5,
                    self.omega_r, self.b1 * u2, self.b2 * u3, self.b3 * u4, u1 * self.inv_m, self.g, dt)

    def rk4_air(self, s: State, u1: float, u2: float, u3: float, u4: float, dt: float,
                wind_nwu_mps: tuple[float, float, float], k_lin_per_s: float, c_xy_per_m: float,
                c_dz_per_m: float) -> State:
        """`rk4` with drag from the air-relative velocity (wind in the paper frame, held over the step;
        coefficients per unit mass: `drag_accel`)."""
        phi, p, th, q, psi, r, z, vz, x, vx, y, vy = s
        wx, wy, wz = wind_nwu_mps
        return _rk4(phi, p, th, q, psi, r, z, vz, x, vx, y, vy, self.a1, self.a2, self.a3, self.a4, self.a5,
                    self.omega_r, self.b1 * u2, self.b2 * u3, self.b3 * u4, u1 * self.inv_m, self.g, dt,
                    (wx, wy, wz, k_lin_per_s, c_xy_per_m, c_dz_per_m))


def _rk4(phi: float, p: float, th: float, q: float, psi: float, r: float, z: float, vz: float, x: float,
         vx: float, y: float, vy: float, a1: float, a2: float, a3: float, a4: float, a5: float, om: float,
         bu2: float, bu3: float, bu4: float, f: float, g: float, dt: float,
         air: tuple[float, float, float, float, float, float] | None = None, cos: Any = math.cos,
         sin: Any = math.sin) -> State:
    """RK4 of eq 2 on scalars: bu2..bu4 = b1 U2, b2 U3, b3 U4 and f = U1 / m (held over the step); `air`
    (wind x, y, z in the paper frame, k_lin, c_xy, c_dz; held over the step): each stage's translational
    derivative plus the drag of that stage's air-relative velocity and thrust axis (`drag_accel`). `cos` and
    `sin` are math's, bound once (arguments: no lookup per call); one assignment per name where more than three
    would be assigned together (CPython builds and unpacks a tuple for those: 5 % of the step)."""
    h = 0.5 * dt
    if air:
        wx, wy, wz, k_lin, c_xy, c_dz = air
        drag = drag_accel
    # k1 = derivative(s)
    cphi = cos(phi)
    sphi = sin(phi)
    cth = cos(th)
    sth = sin(th)
    cpsi = cos(psi)
    spsi = sin(psi)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    k1p = a1 * q * r - a2 * q * om + bu2
    k1q = a3 * p * r + a4 * p * om + bu3
    k1r = a5 * p * q + bu4
    k1vz, k1vx, k1vy = -g + bz * f, bx * f, by * f
    if air:
        ex, ey, ez = drag(vx - wx, vy - wy, vz - wz, bx, by, bz, k_lin, c_xy, c_dz)
        k1vz, k1vx, k1vy = k1vz + ez, k1vx + ex, k1vy + ey
    # k2 = derivative(s + h k1)
    phi2 = phi + h * p
    p2 = p + h * k1p
    th2 = th + h * q
    q2 = q + h * k1q
    psi2 = psi + h * r
    r2 = r + h * k1r
    vz2, vx2, vy2 = vz + h * k1vz, vx + h * k1vx, vy + h * k1vy
    cphi = cos(phi2)
    sphi = sin(phi2)
    cth = cos(th2)
    sth = sin(th2)
    cpsi = cos(psi2)
    spsi = sin(psi2)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    k2p = a1 * q2 * r2 - a2 * q2 * om + bu2
    k2q = a3 * p2 * r2 + a4 * p2 * om + bu3
    k2r = a5 * p2 * q2 + bu4
    k2vz, k2vx, k2vy = -g + bz * f, bx * f, by * f
    if air:
        ex, ey, ez = drag(vx2 - wx, vy2 - wy, vz2 - wz, bx, by, bz, k_lin, c_xy, c_dz)
        k2vz, k2vx, k2vy = k2vz + ez, k2vx + ex, k2vy + ey
    # k3 = derivative(s + h k2)
    phi3 = phi + h * p2
    p3 = p + h * k2p
    th3 = th + h * q2
    q3 = q + h * k2q
    psi3 = psi + h * r2
    r3 = r + h * k2r
    vz3, vx3, vy3 = vz + h * k2vz, vx + h * k2vx, vy + h * k2vy
    cphi = cos(phi3)
    sphi = sin(phi3)
    cth = cos(th3)
    sth = sin(th3)
    cpsi = cos(psi3)
    spsi = sin(psi3)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    k3p = a1 * q3 * r3 - a2 * q3 * om + bu2
    k3q = a3 * p3 * r3 + a4 * p3 * om + bu3
    k3r = a5 * p3 * q3 + bu4
    k3vz, k3vx, k3vy = -g + bz * f, bx * f, by * f
    if air:
        ex, ey, ez = drag(vx3 - wx, vy3 - wy, vz3 - wz, bx, by, bz, k_lin, c_xy, c_dz)
        k3vz, k3vx, k3vy = k3vz + ez, k3vx + ex, k3vy + ey
    # k4 = derivative(s + dt k3)
    phi4 = phi + dt * p3
    p4 = p + dt * k3p
    th4 = th + dt * q3
    q4 = q + dt * k3q
    psi4 = psi + dt * r3
    r4 = r + dt * k3r
    vz4, vx4, vy4 = vz + dt * k3vz, vx + dt * k3vx, vy + dt * k3vy
    cphi = cos(phi4)
    sphi = sin(phi4)
    cth = cos(th4)
    sth = sin(th4)
    cpsi = cos(psi4)
    spsi = sin(psi4)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    k4p = a1 * q4 * r4 - a2 * q4 * om + bu2
    k4q = a3 * p4 * r4 + a4 * p4 * om + bu3
    k4r = a5 * p4 * q4 + bu4
    k4vz, k4vx, k4vy = -g + bz * f, bx * f, by * f
    if air:
        ex, ey, ez = drag(vx4 - wx, vy4 - wy, vz4 - wz, bx, by, bz, k_lin, c_xy, c_dz)
        k4vz, k4vx, k4vy = k4vz + ez, k4vx + ex, k4vy + ey
    c = dt / 6.0
    # (phi, p, th, q, psi, r, z, vz, x, vx, y, vy)' = (p, k.p, q, k.q, r, k.r, vz, k.vz, vx, k.vx, vy, k.vy)
    return (
        phi + c * (p + 2.0 * p2 + 2.0 * p3 + p4),
        p + c * (k1p + 2.0 * k2p + 2.0 * k3p + k4p),
        th + c * (q + 2.0 * q2 + 2.0 * q3 + q4),
        q + c * (k1q + 2.0 * k2q + 2.0 * k3q + k4q),
        psi + c * (r + 2.0 * r2 + 2.0 * r3 + r4),
        r + c * (k1r + 2.0 * k2r + 2.0 * k3r + k4r),
        z + c * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4),
        vz + c * (k1vz + 2.0 * k2vz + 2.0 * k3vz + k4vz),
        x + c * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4),
        vx + c * (k1vx + 2.0 * k2vx + 2.0 * k3vx + k4vx),
        y + c * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4),
        vy + c * (k1vy + 2.0 * k2vy + 2.0 * k3vy + k4vy),
    )
