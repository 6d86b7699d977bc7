"""The fleet's plant: every vehicle's 12-state model (simlink/physics/dynamics.py, eq 2 with the errata) and the 500 Hz
attitude loop (simlink/physics/attitude.py, eqs 25-27) stepped together as numpy arrays, one column per vehicle.

The same integrator as the simulator's `_rk4` / `_rk4_air` (classical RK4 at the physics rate, inputs held over
the step, the wind held over the step, drag from each stage's air-relative velocity and thrust axis), the same
inner loop on ticks divisible by `inner_every`, the same ground contact (a landed vehicle rests until its thrust
lifts it; touching z <= 0 puts it on the ground). Written in the scalar code's order of operations; numpy's
sin/cos may differ from libm by an ulp, so the two agree to rounding, not bitwise (tests/test_fleet.py).

Row layout (this module's own, so each group is a contiguous slice): PHI, TH, PSI, P, Q, R, X, Y, Z, VX, VY, VZ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

PHI, TH, PSI, P, Q, R, X, Y, Z, VX, VY, VZ = range(12)
Param = float | np.ndarray  # one value for the whole fleet, or one per vehicle


def uniform(values: np.ndarray) -> Param:
    """A per-vehicle parameter as one float when every vehicle has the same value (cheaper, and zero terms can
    be skipped exactly), else the array."""
    v = np.asarray(values, dtype=float)
    return float(v[0]) if v.size and bool(np.all(v == v[0])) else v


@dataclass
class PlantParams:
    """Model coefficients (eq 3), attitude gains and the drag per unit mass, per vehicle or shared."""

    a1: Param
    a2: Param
    a3: Param
    a4: Param
    a5: Param
    b1: Param
    b2: Param
    b3: Param
    om: Param  # rotor inertia speed Omega_r
    inv_m: Param
    mass_g: Param  # m g: the thrust that lifts a landed vehicle
    g: Param
    k1: Param  # attitude loop K1 = d1 d2
    k2: Param  # K2 = d1 + d2
    max_thrust_n: Param
    k_lin: Param  # drag per unit mass (simlink/physics/plant.py Air): linear, quadratic xy, quadratic z - xy
    c_xy: Param
    c_dz: Param

    @property
    def drag(self) -> bool:
        return any(np.any(np.asarray(c) != 0.0) for c in (self.k_lin, self.c_xy, self.c_dz))


def _nonzero(c: Param) -> bool:
    return bool(np.any(np.asarray(c) != 0.0))


class Plant:
    """The state (12, N) and held inputs of every vehicle; `fly` advances one control period."""

    def __init__(self, prm: PlantParams, state: np.ndarray, landed: np.ndarray, dt: float, inner_every: int) -> None:
        self.prm = prm
        self.s = state
        self.landed = landed
        self.dt = dt
        self.inner_every = inner_every
        n = state.shape[1]
        self.f = np.zeros(n)  # U1 / m
        self.bu = np.zeros((3, n))  # b1 U2, b2 U3, b3 U4
        self.u1 = np.zeros(n)
        self._gyro = _nonzero(prm.om) and (_nonzero(prm.a2) or _nonzero(prm.a4))
        self._a5 = _nonzero(prm.a5)
        self._drag = prm.drag

    def select(self, keep: np.ndarray) -> None:
        """Keep only the vehicles `keep` (index array), in that order."""
        self.s = self.s[:, keep]
        self.landed = self.landed[keep]
        self.f, self.bu, self.u1 = self.f[keep], self.bu[:, keep], self.u1[keep]
        for name in ("a1", "a2", "a3", "a4", "a5", "b1", "b2", "b3", "om", "inv_m", "mass_g", "g", "k1", "k2",
                     "max_thrust_n", "k_lin", "c_xy", "c_dz"):
            v = getattr(self.prm, name)
            if isinstance(v, np.ndarray):
                setattr(self.prm, name, v[keep])

    def _inner(self, u1: np.ndarray, phi_d: np.ndarray, th_d: np.ndarray, psi_d: np.ndarray) -> None:
        """Eqs 25-27 on the current state (simlink.attitude.fly_attitude's inlined form)."""
        p_, s = self.prm, self.s
        p, q, r = s[P], s[Q], s[R]
        k1, k2 = p_.k1, p_.k2
        u2 = -p_.a1 * q * r
        u3 = -p_.a3 * p * r
        u4 = -p_.a5 * p * q
        if self._gyro:
            u2 = u2 + p_.a2 * q * p_.om
            u3 = u3 - p_.a4 * p * p_.om
        u2 = (u2 - k1 * (s[PHI] - phi_d) - k2 * p) / p_.b1
        u3 = (u3 - k1 * (s[TH] - th_d) - k2 * q) / p_.b2
        u4 = (u4 - k1 * ((s[PSI] - psi_d + math.pi) % (2.0 * math.pi) - math.pi) - k2 * r) / p_.b3
        self.bu[0], self.bu[1], self.bu[2] = p_.b1 * u2, p_.b2 * u3, p_.b3 * u4
        self.u1 = u1
        self.f = u1 * p_.inv_m

    def _deriv(self, s: np.ndarray, wind: np.ndarray | None) -> np.ndarray:
        """dX/dt of eq 2 (plus drag from the air-relative velocity when `wind` is given) in this module's rows."""
        p_ = self.prm
        d = np.empty_like(s)
        c = np.cos(s[PHI:PSI + 1])
        sn = np.sin(s[PHI:PSI + 1])
        cphi, cth, cpsi = c[0], c[1], c[2]
        sphi, sth, spsi = sn[0], sn[1], sn[2]
        p, q, r = s[P], s[Q], s[R]
        d[PHI:PSI + 1] = s[P:R + 1]
        dp = p_.a1 * q * r
        dq = p_.a3 * p * r
        if self._gyro:
            dp = dp - p_.a2 * q * p_.om
            dq = dq + p_.a4 * p * p_.om
        d[P] = dp + self.bu[0]
        d[Q] = dq + self.bu[1]
        d[R] = p_.a5 * p * q + self.bu[2] if self._a5 else self.bu[2]
        d[X:Z + 1] = s[VX:VZ + 1]
        cs = cphi * sth
        b = np.empty((3, s.shape[1]))  # the thrust axis R e3
        b[0] = cs * cpsi + sphi * spsi
        b[1] = cs * spsi - sphi * cpsi
        b[2] = cphi * cth
        if wind is None:
            d[VX:VZ + 1] = b * self.f
        else:  # simlink.dynamics._drag: -(k_lin + |a| c_xy) a - |a| c_dz (a . b) b, a = v - w
            a = s[VX:VZ + 1] - wind
            speed = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
            lin = p_.k_lin + speed * p_.c_xy
            along = speed * p_.c_dz * (a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
            d[VX:VZ + 1] = b * self.f + (-lin * a - along * b)
        d[VZ] -= p_.g
        return d

    def _rk4(self, wind: np.ndarray | None) -> None:
        s, dt = self.s, self.dt
        h = 0.5 * dt
        k1 = self._deriv(s, wind)
        k2 = self._deriv(s + h * k1, wind)
        k3 = self._deriv(s + h * k2, wind)
        k4 = self._deriv(s + dt * k3, wind)
        self.s = s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def fly(self, tick: int, steps: int, thrust_norm: np.ndarray, phi_d: np.ndarray, th_d: np.ndarray,
            psi_d: np.ndarray, air: object | None = None) -> int:
        """`steps` physics steps from physics tick `tick` tracking one setpoint per vehicle; returns the tick
        after. `air` (fleet.weather.FleetAir): the wind advanced at each step's start, drag in the RK4."""
        u1 = np.clip(thrust_norm, 0.0, 1.0) * self.prm.max_thrust_n
        drag = self._drag and air is not None
        for _ in range(steps):
            if tick % self.inner_every == 0:
                self._inner(u1, phi_d, th_d, psi_d)
            wind = None
            if air is not None:
                air.advance(tick * self.dt, self.dt, self.s)  # type: ignore[attr-defined]
                wind = air.wind_nwu if drag else None  # type: ignore[attr-defined]
            landed = self.landed
            if landed.any():
                self._step_with_ground(wind)
            else:
                self._rk4(wind)
                touched = self.s[Z] <= 0.0
                if touched.any():
                    self._ground(touched)
            tick += 1
        return tick

    def _step_with_ground(self, wind: np.ndarray | None) -> None:
        """A step where some vehicle rests on the ground: it stays (level, at rest) while its thrust's vertical
        part is at most m g; the others integrate (simlink/physics/plant.py `_integrate`)."""
        s0 = self.s
        resting = self.landed & (self.u1 * np.cos(s0[PHI]) * np.cos(s0[TH]) <= self.prm.mass_g)
        self.landed = resting.copy()
        self._rk4(wind)
        if resting.any():
            self.s[:, resting] = _on_ground(s0[:, resting])
        touched = (self.s[Z] <= 0.0) & ~resting
        if touched.any():
            self._ground(touched)

    def _ground(self, touched: np.ndarray) -> None:
        self.landed = self.landed | touched
        self.s[:, touched] = _on_ground(self.s[:, touched])


def _on_ground(s: np.ndarray) -> np.ndarray:
    """simlink.physics.dynamics.on_ground: level, at rest, z = 0; horizontal position and heading kept."""
    out = np.zeros_like(s)
    out[PSI], out[X], out[Y] = s[PSI], s[X], s[Y]
    return out


def at_rest(pos_m: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """The (12, N) state of vehicles at rest, level, at `pos_m` (3, N) with heading `yaw_rad`."""
    s = np.zeros((12, pos_m.shape[1]))
    s[X:Z + 1] = pos_m
    s[PSI] = yaw_rad
    return s
