"""Translational feedback linearization (paper eqs 30-32, corrected) -> attitude + normalized thrust, and the
disturbance observer that lets it hold a point in steady wind. Pure.

Paper frame (x north, y west, z up). Altitude: U1 = m (g + r_z'' - K11 e_z - K12 e_z' - d_z) / (cos phi cos theta).
Horizontal: m x'' = Ux U1 with Ux, Uy from the PD-plus-feedforward law minus the disturbance estimate d; the
desired angles come from the exact inversion of eq 4 (R e3 for ZYX angles) with the arcsine arguments clipped,
then each angle is clipped to the tilt limit. Thrust saturates to [0, U1_max].

Disturbance observer (`TranslationGains.observer_pole_radps` > 0; 0 = the paper's PD controller, d = 0). The PD
loop alone leaves a constant disturbance acceleration a_d (wind drag: about 3 m/s^2 in a 6 m/s wind) as a steady
offset a_d / K1 (0.75 m for the x-y loops' K1 = 4). Per axis the observer runs an alpha-beta tracker
(`filters.py`) on the measured velocity with the model v' = a + d, where a is the acceleration the vehicle was
actually given over the last interval: the thrust U1 it was sent (after the thrust clip) along R e3 of the
*measured* attitude (the mean of both ends of the interval, so the tilt clip and the attitude loop's lag are in
the model) minus g. Both observer poles sit at -pole; the estimation error d - d_hat obeys its own dynamics, so
the closed loop keeps the PD poles of the paper ((2, 2) x-y, (2, 3) altitude) and gains the observer's double
pole: a step disturbance is rejected with no steady offset, settling as the slower of the two pole sets.
Why an observer rather than an integral of the tracking error: an integrator of e would wind up on the large
start-up tracking error (the reference leaves at several m/s while the UAV is at rest, the tilt clip active),
and a third pole would move the paper's two; the observer integrates only the model residual.
Anti-windup: nothing integrates the tracking error, and the residual is computed from the acceleration after
every clip (thrust clip in U1, tilt clip through the measured attitude), so a saturated command cannot wind the
estimate up: during saturation d_hat keeps converging to the true disturbance and only its compensation is cut
by the clips. The estimate is bounded to what the vehicle can compensate at all (per horizontal axis
U1_max sin(tilt limit) / m, vertically [-g, U1_max / m - g]), so a glitch cannot hold it beyond that.
The observer runs only while the vehicle flies our setpoints (armed, OFFBOARD): on the ground, on a crane or
under another controller its model does not hold; it starts again from d_hat = 0 whenever that ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.control.filters import alpha_beta_gains

Vec3 = tuple[float, float, float]
OBSERVER_MAX_GAP_S = 0.25  # a longer silence restarts the velocity estimate (the disturbance estimate is kept)


@dataclass(frozen=True)
class TranslationGains:
    """Pole pairs (rad/s) of the altitude and x-y loops, the tilt limit, and the disturbance observer's double pole
    (0: no observer, the paper's controller); K1 = d1 d2, K2 = d1 + d2."""

    altitude_poles: tuple[float, float] = (2.0, 3.0)
    xy_poles: tuple[float, float] = (2.0, 2.0)
    max_tilt_rad: float = math.radians(30.0)
    observer_pole_radps: float = 0.0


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


@dataclass(frozen=True)
class Observer:
    """Disturbance observer state (paper frame): velocity and disturbance-acceleration estimates, the thrust sent
    after the last update (nan until a setpoint went out) and the measured thrust direction R e3 then."""

    stamp_ms: int
    vel_mps: Vec3
    dist_mps2: Vec3
    thrust_n: float
    e3: Vec3


def thrust_axis(phi_rad: float, theta_rad: float, psi_rad: float) -> Vec3:
    """R e3 for ZYX angles (eq 4 corrected, and cos phi cos theta): the direction of the thrust."""
    cf, sf = math.cos(phi_rad), math.sin(phi_rad)
    ct, st = math.cos(theta_rad), math.sin(theta_rad)
    cp, sp = math.cos(psi_rad), math.sin(psi_rad)
    return (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)


def observe(obs: Observer | None, vel_mps: Vec3, att_rad: Vec3, now_ms: int, gains: TranslationGains,
            model: VehicleModel) -> Observer:
    """One velocity sample (with the measured attitude) through the disturbance observer: predict with the
    applied acceleration plus d_hat, correct both by the alpha-beta gains of the observer pole."""
    e3 = thrust_axis(*att_rad)
    if obs is None:
        return Observer(now_ms, vel_mps, (0.0, 0.0, 0.0), math.nan, e3)
    h = (now_ms - obs.stamp_ms) / 1000.0
    if h <= 0.0:
        return obs
    if h > OBSERVER_MAX_GAP_S or math.isnan(obs.thrust_n):
        return Observer(now_ms, vel_mps, obs.dist_mps2, math.nan, e3)
    alpha, beta = alpha_beta_gains(gains.observer_pole_radps, h)
    k = obs.thrust_n / model.mass_kg / 2.0
    a_xy_max = model.max_thrust_n * math.sin(gains.max_tilt_rad) / model.mass_kg
    lo = (-a_xy_max, -a_xy_max, -model.g_mps2)
    hi = (a_xy_max, a_xy_max, model.max_thrust_n / model.mass_kg - model.g_mps2)
    vel, dist = [], []
    for i in range(3):
        a = k * (obs.e3[i] + e3[i]) - (model.g_mps2 if i == 2 else 0.0)
        pred = obs.vel_mps[i] + h * (a + obs.dist_mps2[i])
        r = vel_mps[i] - pred
        vel.append(pred + alpha * r)
        dist.append(_clip(obs.dist_mps2[i] + beta / h * r, lo[i], hi[i]))
    return Observer(now_ms, (vel[0], vel[1], vel[2]), (dist[0], dist[1], dist[2]), math.nan, e3)


def sent(obs: Observer, att: AttitudeThrust, model: VehicleModel) -> Observer:
    """The observer after setpoint `att` went out: the thrust the vehicle applies until the next sample."""
    return Observer(obs.stamp_ms, obs.vel_mps, obs.dist_mps2, att.thrust_norm * model.max_thrust_n, obs.e3)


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
    dist_mps2: Vec3 = (0.0, 0.0, 0.0),
) -> AttitudeThrust:
    """One evaluation of the outer loop for measured state (paper frame) and the reference; `dist_mps2` is the
    disturbance estimate it cancels (the default zeros leave every operation bitwise as without it)."""
    m, g = model.mass_kg, model.g_mps2
    dx, dy, dz = dist_mps2
    kz1 = gains.altitude_poles[0] * gains.altitude_poles[1]
    kz2 = gains.altitude_poles[0] + gains.altitude_poles[1]
    kx1 = gains.xy_poles[0] * gains.xy_poles[1]
    kx2 = gains.xy_poles[0] + gains.xy_poles[1]
    tilt = math.cos(phi_rad) * math.cos(theta_rad)
    u1 = m * (g - kz1 * (pos_m[2] - altitude_m) - kz2 * vel_mps[2] - dz) / max(tilt, 0.1)
    u1 = _clip(u1, 0.0, model.max_thrust_n)
    ax = ref_acc_xy_mps2[0] - kx1 * (pos_m[0] - ref_pos_xy_m[0]) - kx2 * (vel_mps[0] - ref_vel_xy_mps[0]) - dx
    ay = ref_acc_xy_mps2[1] - kx1 * (pos_m[1] - ref_pos_xy_m[1]) - kx2 * (vel_mps[1] - ref_vel_xy_mps[1]) - dy
    if u1 > 1e-9:
        ux, uy = m * ax / u1, m * ay / u1
    else:
        ux = uy = 0.0
    sp, cp = math.sin(psi_d_rad), math.cos(psi_d_rad)
    phi_d = math.asin(_clip(ux * sp - uy * cp, -1.0, 1.0))
    theta_d = math.asin(_clip((ux * cp + uy * sp) / math.cos(phi_d), -1.0, 1.0))
    lim = gains.max_tilt_rad
    return AttitudeThrust(_clip(phi_d, -lim, lim), _clip(theta_d, -lim, lim), psi_d_rad, u1 / model.max_thrust_n)
