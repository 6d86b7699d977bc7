"""The airframe's physical parameters: one type for the mission file, the simulator's model and the companion's
feedback linearization (it needs the mass, g and the thrust range), so it lives with the flight software.
Pure."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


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
