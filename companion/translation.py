"""Translational feedback linearization (paper eqs 30-32, corrected) -> attitude + normalized thrust. Pure.

Paper frame (x north, y west, z up). Altitude: U1 = m (g + r_z'' - K11 e_z - K12 e_z') / (cos phi cos theta).
Horizontal: m x'' = Ux U1 with Ux, Uy from the PD-plus-feedforward law; the desired angles come from the exact
inversion of eq 4 (R e3 for ZYX angles) with the arcsine arguments clipped, then each angle is clipped to the
tilt limit. Thrust saturates to [0, U1_max].
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TranslationGains:
    """Pole pairs (rad/s) of the altitude and x-y loops and the limits; K1 = d1 d2, K2 = d1 + d2."""

    altitude_poles: tuple[float, float] = (2.0, 3.0)
    xy_poles: tuple[float, float] = (2.0, 2.0)
    max_tilt_rad: float = math.radians(30.0)


@dataclass(frozen=True)
class VehicleModel:
    """What the companion knows of its airframe: mass, gravity and the thrust at normalized thrust 1."""

    mass_kg: float = 0.65
    g_mps2: float = 9.81
    max_thrust_n: float = 2.0 * 0.65 * 9.81


@dataclass(frozen=True)
class AttitudeThrust:
    """Desired attitude (paper-frame ZYX angles) and normalized thrust in [0, 1]."""

    phi_rad: float
    theta_rad: float
    psi_rad: float
    thrust_norm: float


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def control(
    pos_m: tuple[float, float, float],
    vel_mps: tuple[float, float, float],
    phi_rad: float,
    theta_rad: float,
    ref_pos_xy_m: tuple[float, float],
    ref_vel_xy_mps: tuple[float, float],
    ref_acc_xy_mps2: tuple[float, float],
    altitude_m: float,
    psi_d_rad: float,
    gains: TranslationGains,
    model: VehicleModel,
) -> AttitudeThrust:
    """One evaluation of the outer loop for measured state (paper frame) and the reference."""
    m, g = model.mass_kg, model.g_mps2
    kz1 = gains.altitude_poles[0] * gains.altitude_poles[1]
    kz2 = gains.altitude_poles[0] + gains.altitude_poles[1]
    kx1 = gains.xy_poles[0] * gains.xy_poles[1]
    kx2 = gains.xy_poles[0] + gains.xy_poles[1]
    tilt = math.cos(phi_rad) * math.cos(theta_rad)
    u1 = m * (g - kz1 * (pos_m[2] - altitude_m) - kz2 * vel_mps[2]) / max(tilt, 0.1)
    u1 = _clip(u1, 0.0, model.max_thrust_n)
    ax = ref_acc_xy_mps2[0] - kx1 * (pos_m[0] - ref_pos_xy_m[0]) - kx2 * (vel_mps[0] - ref_vel_xy_mps[0])
    ay = ref_acc_xy_mps2[1] - kx1 * (pos_m[1] - ref_pos_xy_m[1]) - kx2 * (vel_mps[1] - ref_vel_xy_mps[1])
    if u1 > 1e-9:
        ux, uy = m * ax / u1, m * ay / u1
    else:
        ux = uy = 0.0
    sp, cp = math.sin(psi_d_rad), math.cos(psi_d_rad)
    phi_d = math.asin(_clip(ux * sp - uy * cp, -1.0, 1.0))
    theta_d = math.asin(_clip((ux * cp + uy * sp) / math.cos(phi_d), -1.0, 1.0))
    lim = gains.max_tilt_rad
    return AttitudeThrust(_clip(phi_d, -lim, lim), _clip(theta_d, -lim, lim), psi_d_rad, u1 / model.max_thrust_n)
