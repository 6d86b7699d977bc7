"""12-state Bouabdallah quadrotor model (paper eq 2 with the errata), integrated by RK4.

Frame: the paper's, x north, y west, z up. State order (paper): phi, phi', theta, theta', psi, psi',
z, z', x, x', y, y'. Inputs: U1 total thrust [N], U2..U4 the roll/pitch/yaw inputs of eq 2.

Implementation chosen by measurement (see bench/ and the README): scalar Python floats with the derivative
inlined cost ~20 us per RK4 step, small numpy arrays ~25x more for one vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

State = tuple[float, float, float, float, float, float, float, float, float, float, float, float]


@dataclass(frozen=True)
class Airframe:
    """Physical parameters; defaults are Bouabdallah's OS4 (the paper's reference parameter set)."""

    mass_kg: float = 0.65
    arm_m: float = 0.23
    ix_kgm2: float = 7.5e-3
    iy_kgm2: float = 7.5e-3
    iz_kgm2: float = 1.3e-2
    jr_kgm2: float = 6e-5
    g_mps2: float = 9.81
    omega_r_radps: float = 0.0
    max_thrust_n: float = field(default=0.0)  # 0 means 2 m g (so hover is normalized thrust 0.5)

    def __post_init__(self) -> None:
        for name in ("mass_kg", "arm_m", "ix_kgm2", "iy_kgm2", "iz_kgm2", "g_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"airframe.{name} must be a positive finite number, got {v!r}")
        if self.max_thrust_n == 0.0:
            object.__setattr__(self, "max_thrust_n", 2.0 * self.mass_kg * self.g_mps2)
        if not (math.isfinite(self.max_thrust_n) and self.max_thrust_n > 0):
            raise ValueError(f"airframe.max_thrust_n must be positive, got {self.max_thrust_n!r}")

    @property
    def coefficients(self) -> tuple[float, ...]:
        """(a1..a5, b1..b3) of eq 3, corrected per the errata."""
        ix, iy, iz, jr, l = self.ix_kgm2, self.iy_kgm2, self.iz_kgm2, self.jr_kgm2, self.arm_m
        return ((iy - iz) / ix, jr / ix, (iz - ix) / iy, jr / iy, (ix - iy) / iz, l / ix, l / iy, 1.0 / iz)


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
        """One classical Runge-Kutta step with the inputs held over the step."""
        d = self.derivative
        k1 = d(s, u1, u2, u3, u4)
        h = 0.5 * dt
        k2 = d(tuple(a + h * b for a, b in zip(s, k1, strict=False)), u1, u2, u3, u4)  # type: ignore[arg-type]
        k3 = d(tuple(a + h * b for a, b in zip(s, k2, strict=False)), u1, u2, u3, u4)  # type: ignore[arg-type]
        k4 = d(tuple(a + dt * b for a, b in zip(s, k3, strict=False)), u1, u2, u3, u4)  # type: ignore[arg-type]
        c = dt / 6.0
        return tuple(  # type: ignore[return-value]
            a + c * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=False)
        )
