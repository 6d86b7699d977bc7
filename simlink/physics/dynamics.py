"""12-state Bouabdallah quadrotor model (paper eq 2 with the errata), integrated by RK4.

Frame: the paper's, x north, y west, z up. State order (paper): phi, phi', theta, theta', psi, psi',
z, z', x, x', y, y'. Inputs: U1 total thrust [N], U2..U4 the roll/pitch/yaw inputs of eq 2.

Implementation chosen by measurement (see bench/ and the README): scalar Python floats with the derivative
inlined cost ~20 us per RK4 step, small numpy arrays ~25x more for one vehicle; the hand-inlined `_rk4` on
local floats ~5 us (bench/run.py measures all three).

Weather (wind and drag, `simlink.drag`'s model) has its own step, `_rk4_air`: the same RK4 with each stage's
translational derivative plus the drag of that stage's air-relative velocity, the wind held over the step. The
still-air step `_rk4` is untouched, so a mission without weather flies bit for bit as before.
"""

from __future__ import annotations

import math

from companion.control.airframe import Airframe

__all__ = ["Airframe", "Model", "State"]  # Airframe re-exported: the simulator's model is bound to one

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


class Model:
    """The vehicle model bound to one airframe: `derivative` and the `rk4` step (pure functions of state)."""

    def __init__(self, airframe: Airframe) -> None:
        self.airframe = airframe
        self.a1, self.a2, self.a3, self.a4, self.a5, self.b1, self.b2, self.b3 = airframe.coefficients
        self.inv_m = 1.0 / airframe.mass_kg
        self.g = airframe.g_mps2
        self.omega_r = airframe.omega_r_radps

    def derivative(self, s: State, u1: float, u2: float, u3: float, u4: float) -> State:
        """dX/dt of eq 2 (errata applied, z up)."""
        phi, p, th, q, psi, r = s[0], s[1], s[2], s[3], s[4], s[5]
        cphi, sphi = math.cos(phi), math.sin(phi)
        cth, sth = math.cos(th), math.sin(th)
        cpsi, spsi = math.cos(psi), math.sin(psi)
        f = u1 * self.inv_m
        om = self.omega_r
        return (
            p,
            self.a1 * q * r - self.a2 * q * om + self.b1 * u2,
            q,
            self.a3 * p * r + self.a4 * p * om + self.b2 * u3,
            r,
            self.a5 * p * q + self.b3 * u4,
            s[7],
            -self.g + cphi * cth * f,
            s[9],
            (cphi * sth * cpsi + sphi * spsi) * f,
            s[11],
            (cphi * sth * spsi - sphi * cpsi) * f,
        )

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
        coefficients per unit mass: `_drag`)."""
        phi, p, th, q, psi, r, z, vz, x, vx, y, vy = s
        wx, wy, wz = wind_nwu_mps
        return _rk4_air(phi, p, th, q, psi, r, z, vz, x, vx, y, vy, self.a1, self.a2, self.a3, self.a4, self.a5,
                        self.omega_r, self.b1 * u2, self.b2 * u3, self.b3 * u4, u1 * self.inv_m, self.g, dt,
                        wx, wy, wz, k_lin_per_s, c_xy_per_m, c_dz_per_m)


def _rk4(phi: float, p: float, th: float, q: float, psi: float, r: float, z: float, vz: float, x: float,
         vx: float, y: float, vy: float, a1: float, a2: float, a3: float, a4: float, a5: float, om: float,
         bu2: float, bu3: float, bu4: float, f: float, g: float, dt: float) -> State:
    """RK4 of eq 2 on scalars: bu2..bu4 = b1 U2, b2 U3, b3 U4 and f = U1 / m (held over the step)."""
    cos, sin = math.cos, math.sin
    h = 0.5 * dt
    # k1 = derivative(s)
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi), sin(phi), cos(th), sin(th), cos(psi), sin(psi)
    k1p = a1 * q * r - a2 * q * om + bu2
    k1q = a3 * p * r + a4 * p * om + bu3
    k1r = a5 * p * q + bu4
    k1vz = -g + cphi * cth * f
    k1vx = (cphi * sth * cpsi + sphi * spsi) * f
    k1vy = (cphi * sth * spsi - sphi * cpsi) * f
    # k2 = derivative(s + h k1)
    phi2, p2, th2, q2, psi2, r2 = phi + h * p, p + h * k1p, th + h * q, q + h * k1q, psi + h * r, r + h * k1r
    vz2, vx2, vy2 = vz + h * k1vz, vx + h * k1vx, vy + h * k1vy
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi2), sin(phi2), cos(th2), sin(th2), cos(psi2), sin(psi2)
    k2p = a1 * q2 * r2 - a2 * q2 * om + bu2
    k2q = a3 * p2 * r2 + a4 * p2 * om + bu3
    k2r = a5 * p2 * q2 + bu4
    k2vz = -g + cphi * cth * f
    k2vx = (cphi * sth * cpsi + sphi * spsi) * f
    k2vy = (cphi * sth * spsi - sphi * cpsi) * f
    # k3 = derivative(s + h k2)
    phi3, p3, th3, q3, psi3, r3 = (phi + h * p2, p + h * k2p, th + h * q2, q + h * k2q, psi + h * r2,
                                   r + h * k2r)
    vz3, vx3, vy3 = vz + h * k2vz, vx + h * k2vx, vy + h * k2vy
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi3), sin(phi3), cos(th3), sin(th3), cos(psi3), sin(psi3)
    k3p = a1 * q3 * r3 - a2 * q3 * om + bu2
    k3q = a3 * p3 * r3 + a4 * p3 * om + bu3
    k3r = a5 * p3 * q3 + bu4
    k3vz = -g + cphi * cth * f
    k3vx = (cphi * sth * cpsi + sphi * spsi) * f
    k3vy = (cphi * sth * spsi - sphi * cpsi) * f
    # k4 = derivative(s + dt k3)
    phi4, p4, th4, q4, psi4, r4 = (phi + dt * p3, p + dt * k3p, th + dt * q3, q + dt * k3q, psi + dt * r3,
                                   r + dt * k3r)
    vz4, vx4, vy4 = vz + dt * k3vz, vx + dt * k3vx, vy + dt * k3vy
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi4), sin(phi4), cos(th4), sin(th4), cos(psi4), sin(psi4)
    k4p = a1 * q4 * r4 - a2 * q4 * om + bu2
    k4q = a3 * p4 * r4 + a4 * p4 * om + bu3
    k4r = a5 * p4 * q4 + bu4
    k4vz = -g + cphi * cth * f
    k4vx = (cphi * sth * cpsi + sphi * spsi) * f
    k4vy = (cphi * sth * spsi - sphi * cpsi) * f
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


def _drag(ax: float, ay: float, az: float, bx: float, by: float, bz: float, k_lin: float, c_xy: float,
          c_dz: float) -> tuple[float, float, float]:
    """Drag acceleration [m/s^2] for the air-relative velocity a and the thrust axis b (unit), in one frame:
    -(k_lin + |a| c_xy) a - |a| c_dz (a . b) b, with c_xy = quad_xy / m and c_dz = (quad_z - quad_xy) / m
    (simlink.drag's model; rotation-invariant, so the paper frame needs no conversion, and b's sign cancels)."""
    speed = math.sqrt(ax * ax + ay * ay + az * az)
    lin = k_lin + speed * c_xy
    along = speed * c_dz * (ax * bx + ay * by + az * bz)
    return -lin * ax - along * bx, -lin * ay - along * by, -lin * az - along * bz


def _rk4_air(phi: float, p: float, th: float, q: float, psi: float, r: float, z: float, vz: float, x: float,
             vx: float, y: float, vy: float, a1: float, a2: float, a3: float, a4: float, a5: float, om: float,
             bu2: float, bu3: float, bu4: float, f: float, g: float, dt: float, wx: float, wy: float, wz: float,
             k_lin: float, c_xy: float, c_dz: float) -> State:
    """`_rk4` plus drag from the air-relative velocity v - w: wind (wx, wy, wz) in the paper frame, held over
    the step; the drag of each stage uses that stage's velocity and thrust axis."""
    cos, sin, drag = math.cos, math.sin, _drag
    h = 0.5 * dt
    # k1
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi), sin(phi), cos(th), sin(th), cos(psi), sin(psi)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    dx, dy, dz = drag(vx - wx, vy - wy, vz - wz, bx, by, bz, k_lin, c_xy, c_dz)
    k1p = a1 * q * r - a2 * q * om + bu2
    k1q = a3 * p * r + a4 * p * om + bu3
    k1r = a5 * p * q + bu4
    k1vz, k1vx, k1vy = -g + bz * f + dz, bx * f + dx, by * f + dy
    # k2
    phi2, p2, th2, q2, psi2, r2 = phi + h * p, p + h * k1p, th + h * q, q + h * k1q, psi + h * r, r + h * k1r
    vz2, vx2, vy2 = vz + h * k1vz, vx + h * k1vx, vy + h * k1vy
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi2), sin(phi2), cos(th2), sin(th2), cos(psi2), sin(psi2)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    dx, dy, dz = drag(vx2 - wx, vy2 - wy, vz2 - wz, bx, by, bz, k_lin, c_xy, c_dz)
    k2p = a1 * q2 * r2 - a2 * q2 * om + bu2
    k2q = a3 * p2 * r2 + a4 * p2 * om + bu3
    k2r = a5 * p2 * q2 + bu4
    k2vz, k2vx, k2vy = -g + bz * f + dz, bx * f + dx, by * f + dy
    # k3
    phi3, p3, th3, q3, psi3, r3 = (phi + h * p2, p + h * k2p, th + h * q2, q + h * k2q, psi + h * r2,
                                   r + h * k2r)
    vz3, vx3, vy3 = vz + h * k2vz, vx + h * k2vx, vy + h * k2vy
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi3), sin(phi3), cos(th3), sin(th3), cos(psi3), sin(psi3)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    dx, dy, dz = drag(vx3 - wx, vy3 - wy, vz3 - wz, bx, by, bz, k_lin, c_xy, c_dz)
    k3p = a1 * q3 * r3 - a2 * q3 * om + bu2
    k3q = a3 * p3 * r3 + a4 * p3 * om + bu3
    k3r = a5 * p3 * q3 + bu4
    k3vz, k3vx, k3vy = -g + bz * f + dz, bx * f + dx, by * f + dy
    # k4
    phi4, p4, th4, q4, psi4, r4 = (phi + dt * p3, p + dt * k3p, th + dt * q3, q + dt * k3q, psi + dt * r3,
                                   r + dt * k3r)
    vz4, vx4, vy4 = vz + dt * k3vz, vx + dt * k3vx, vy + dt * k3vy
    cphi, sphi, cth, sth, cpsi, spsi = cos(phi4), sin(phi4), cos(th4), sin(th4), cos(psi4), sin(psi4)
    bx, by, bz = cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth
    dx, dy, dz = drag(vx4 - wx, vy4 - wy, vz4 - wz, bx, by, bz, k_lin, c_xy, c_dz)
    k4p = a1 * q4 * r4 - a2 * q4 * om + bu2
    k4q = a3 * p4 * r4 + a4 * p4 * om + bu3
    k4r = a5 * p4 * q4 + bu4
    k4vz, k4vx, k4vy = -g + bz * f + dz, bx * f + dx, by * f + dy
    c = dt / 6.0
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
