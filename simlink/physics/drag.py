"""Aerodynamic drag of the airframe from the air-relative velocity v_a = v - w (docs/weather.md, Drag).

    F = -m k_lin v_a - |v_a| C v_a,    C = diag(c_xy, c_xy, c_z) in the body frame (c = 0.5 rho CdA)

The linear term is the rotors' momentum (H-force) drag, isotropic; the quadratic term is the frame's drag, with
its own coefficient along the body z axis (the rotor discs' normal). Frames: inputs and output are NED (m/s, N);
the body frame enters only through its z axis b3, since C is isotropic about it (yaw does not matter):
C v_a = c_xy v_a + (c_z - c_xy)(v_a . b3) b3. The sign of b3 cancels, so FRD's z-down (`body_z_ned`) or the
paper frame's z-up thrust axis converted with `companion.frames.nwu_to_ned` give the same force. The plant's
state is in the paper frame (north, west, up): convert v and w with `nwu_to_ned` and the force back with
`ned_to_nwu`, or the Euler angles with `euler_nwu_to_ned` before `body_z_ned`.

Quadratic form: RotorPy's |v_a| C v_a (drag magnitude follows the airspeed; a diagonal flow is not favoured).
ArduPilot's SIM_Frame uses per-axis v_i|v_i| instead, which gives a flow at 45 deg in the xy plane 0.71x the
drag; with the flow along a body axis (the terminal-speed check) both agree.

Defaults, reference airframe 0.65 kg, ~10 in props: k_lin = 0.2 sqrt(rho A m g)/m = 0.39 1/s with A = 0.20 m^2
(ArduPilot's mdrag_coef 0.2; RotorPy's Hummingbird has 0.45 1/s); c_xy = 0.012 N/(m/s)^2, c_z ~ 2 c_xy as in
RotorPy's c_Dz/c_Dx. Check: terminal speed 9.89 m/s at 30 deg tilt, 14.8 m/s at 45 deg (`terminal_speed_mps`).
The vertical drag component along b3 is carried by the thrust, so c_z does not change those speeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
LEVEL_BODY_Z_NED: Vec3 = (0.0, 0.0, 1.0)


def body_z_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Vec3:
    """The FRD body z axis (down through the rotor discs) in NED, for ZYX Euler angles of the NED/FRD frames:
    the third column of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr


@dataclass(frozen=True)
class Drag:
    """Drag coefficients of one airframe (overridable per mission); `force_ned_n` is the force on it."""

    mass_kg: float = 0.65
    k_lin_per_s: float = 0.39  # linear (rotor) drag per unit mass; docs/weather.md range 0.3-0.5 1/s
    quad_xy_n_per_mps2: float = 0.012  # 0.5 rho CdA along body x and y; range 0.005-0.015
    quad_z_n_per_mps2: float = 0.024  # along body z, about 2x (RotorPy c_Dz = 2 c_Dx)

    def __post_init__(self) -> None:
        for name in ("mass_kg", "k_lin_per_s", "quad_xy_n_per_mps2", "quad_z_n_per_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"drag.{name} must be a finite number >= 0, got {v!r}")

    @classmethod
    def none(cls, mass_kg: float = 0.65) -> Drag:
        """No drag (the paper's model)."""
        return cls(mass_kg, 0.0, 0.0, 0.0)

    @property
    def active(self) -> bool:
        """Any drag at all (the plant skips the call when not)."""
        return self.k_lin_per_s > 0.0 or self.quad_xy_n_per_mps2 > 0.0 or self.quad_z_n_per_mps2 > 0.0

    def force_ned_n(self, vel_ned_mps: Vec3, wind_ned_mps: Vec3, body_z: Vec3 = LEVEL_BODY_Z_NED) -> Vec3:
        """Drag force [N, NED] at ground velocity `vel_ned_mps` in wind `wind_ned_mps`, body z axis `body_z`
        (unit, NED; level by default). Opposes v_a: F . v_a < 0 for any v_a != 0 (positive coefficients)."""
        vn, ve, vd = vel_ned_mps
        wn, we, wd = wind_ned_mps
        an, ae, ad = vn - wn, ve - we, vd - wd
        speed = math.sqrt(an * an + ae * ae + ad * ad)
        bn, be, bd = body_z
        along = (self.quad_z_n_per_mps2 - self.quad_xy_n_per_mps2) * (an * bn + ae * be + ad * bd)
        lin = self.mass_kg * self.k_lin_per_s + speed * self.quad_xy_n_per_mps2
        return (-lin * an - speed * along * bn, -lin * ae - speed * along * be, -lin * ad - speed * along * bd)

    def accel_ned_mps2(self, vel_ned_mps: Vec3, wind_ned_mps: Vec3, body_z: Vec3 = LEVEL_BODY_Z_NED) -> Vec3:
        """The drag force divided by the mass (what the plant adds to the translational derivative)."""
        fn, fe, fd = self.force_ned_n(vel_ned_mps, wind_ned_mps, body_z)
        inv_m = 1.0 / self.mass_kg
        return fn * inv_m, fe * inv_m, fd * inv_m


def terminal_speed_mps(drag: Drag, tilt_rad: float, g_mps2: float = 9.81) -> float:
    """Level-flight speed in still air at a constant tilt: the thrust's horizontal part m g tan(tilt) equals the
    horizontal drag m k v + c_xy v^2 (the body-z drag is along the thrust and changes only the thrust needed)."""
    a, b, c = drag.quad_xy_n_per_mps2, drag.mass_kg * drag.k_lin_per_s, drag.mass_kg * g_mps2 * math.tan(tilt_rad)
    if a == 0.0:
        return c / b if b > 0.0 else math.inf
    return 2.0 * c / (b + math.sqrt(b * b + 4.0 * a * c))
