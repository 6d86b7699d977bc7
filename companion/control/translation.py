"""Translational feedback linearization (paper eqs 30-32, corrected) -> attitude + normalized thrust, and the
disturbance observer that lets it hold a point in steady wind. Pure.

Paper frame (x north, y west, z up). Altitude: U1 = m (g + r_z'' - K11 e_z - K12 e_z' - d_z) / (cos phi cos theta).
Horizontal: m x'' = Ux U1 with Ux, Uy from the PD-plus-feedforward law minus the disturbance estimate d; the
desired angles come from the exact inversion of eq 4 (R e3 for ZYX angles) with the arcsine arguments clipped,
then each angle is clipped to the tilt limit. Thrust saturates to [0, U1_max]. (The paper's clips; on a vehicle with
motors the outer-loop limits below replace them.)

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

Outer-loop limits for a vehicle with motors (`TranslationGains.thrust_max`, `tilt_mode`). The paper's clips
(thrust in [0, U1_max], each of phi_d and theta_d at the tilt limit: the defaults, bit for bit) suit its inner loop,
a feedback linearization that delivers any torque at any thrust. An autopilot's own inner loop (PX4's, ArduCopter's)
mixes thrust and torque into four motors each in [0, 1], and the paper's clips ask more of them than they have at
the start of a rendezvous, where the reference leaves at several m/s and the altitude may step by metres: a
collective of 1 leaves the mixer no room for any roll or pitch torque (every motor at the top), and the per-angle
clips make the pitch setpoint bang-bang: theta_d is the arcsine of (ux cos psi + uy sin psi) / cos(phi_d) with the
*unclipped* phi_d, so once the roll demand saturates (|phi_d| -> 90 deg, its cosine -> 0) theta_d sits at +-30 deg
by the sign of a small pitch demand and flips with it (+-30 deg in 20 ms, pitch rates of 200 deg/s: a motor at 0
and one at 1). Measured on ten UAVs (seeds 1-5, PX4's loop): a motor at a bound in 1.1 % of the rate-loop steps
(3.9 % for the worst UAV), all within 1.5 s of the start, 81 % of them at thrust_norm 1. The limits a real
autopilot's position controller applies instead (PX4's MPC_THR_MAX and ControlMath::limitTilt with MPC_TILTMAX_AIR):
- `thrust_max`: the collective ceiling, a share of the model's thrust at command 1 (1: the paper's clip), which
  leaves the mixer a margin for torque at full demand;
- `tilt_mode` TILT_VECTOR: the tilt limit acts on the thrust direction R e3 as a whole (its horizontal part,
  the sine of the tilt, scaled down, its azimuth kept), then the inversion is exact: no angle is clipped on its
  own and the setpoint points where the demand points. The vector's limit is the tilt the per-angle clips allow
  together, arccos(cos^2 max tilt) (41.4 deg for 30): the same authority against wind (a limit of 30 deg on the
  vector costs it: 6 m/s light turbulence rtk, logn, seeds 1-5, 436 ms at 1 m on PX4's loop against 298 ms);
- `tilt_mode` TILT_ROLL_FIRST: each angle at the limit as the paper's, the pitch inverted with the clipped roll
  (no bang-bang pitch; each angle still stops at the limit, 30 deg, where the vector allows 41.4 on one axis).
mission/spec/build.py sets them by the vehicle's inner loop (the paper's clips for "ideal", ceiling 0.9 and the
vector for PX4's, ceiling 0.85 and roll-first for ArduCopter's): the worst UAV above at 0.34 % (PX4), 0.26 %
(ArduCopter; docs/laws.md "Outer-loop limits").

`thrust_axis`, `observer_update` and `attitude_thrust` are written over an array namespace `xp`
(companion/control/arrays.py): floats here (SCALAR), arrays of vehicles in the fleet engine (numpy), with the
gains and the model holding one value or one per vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from companion.control.arrays import SCALAR
from companion.control.filters import alpha_beta_gains

Vec3 = tuple[float, float, float]
OBSERVER_MAX_GAP_S = 0.25  # a longer silence restarts the velocity estimate (the disturbance estimate is kept)
TILT_ANGLES, TILT_VECTOR, TILT_ROLL_FIRST = 0, 1, 2  # `TranslationGains.tilt_mode`: where the tilt limit acts


@dataclass(frozen=True)
class TranslationGains:
    """Pole pairs (rad/s) of the altitude and x-y loops, the tilt limit, and the disturbance observer's double pole
    (0: no observer, the paper's controller); K1 = d1 d2, K2 = d1 + d2. The outer-loop limits (module docstring):
    the collective ceiling as a share of the model's max thrust (1: the paper's), and where the tilt limit acts:
    `tilt_mode` TILT_ANGLES (each angle, the paper's), TILT_VECTOR (the thrust vector) or TILT_ROLL_FIRST (each
    angle, the pitch inverted with the clipped roll); an array of codes in the fleet."""

    altitude_poles: tuple[float, float] = (2.0, 3.0)
    xy_poles: tuple[float, float] = (2.0, 2.0)
    max_tilt_rad: float = math.radians(30.0)
    observer_pole_radps: float = 0.0
    thrust_max: float = 1.0
    tilt_mode: int = TILT_ANGLES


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


@dataclass(frozen=True)
class Observer:
    """Disturbance observer state (paper frame): velocity and disturbance-acceleration estimates, the thrust sent
    after the last update (nan until a setpoint went out) and the measured thrust direction R e3 then."""

    stamp_ms: int
    vel_mps: Vec3
    dist_mps2: Vec3
    thrust_n: float
    e3: Vec3


def thrust_axis(phi_rad: float, theta_rad: float, psi_rad: float, xp: Any = SCALAR) -> Vec3:
    """R e3 for ZYX angles (eq 4 corrected, and cos phi cos theta): the direction of the thrust."""
    cf, sf = xp.cos(phi_rad), xp.sin(phi_rad)
    ct, st = xp.cos(theta_rad), xp.sin(theta_rad)
    cp, sp = xp.cos(psi_rad), xp.sin(psi_rad)
    return (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)


def observer_update(vel_mps: Vec3, dist_mps2: Vec3, thrust_n: float, e3_prev: Vec3, vel_meas_mps: Vec3, e3: Vec3,
                    h_s: float, gains: TranslationGains, model: VehicleModel, xp: Any = SCALAR
                    ) -> tuple[Vec3, Vec3]:
    """The observer's (velocity, disturbance) estimates after one measured velocity, h_s after the last: predict
    with the applied acceleration (thrust_n along the mean of both ends' R e3, minus g) plus d_hat, correct both
    by the alpha-beta gains of the observer pole, d_hat bounded to what the vehicle can compensate."""
    alpha, beta = alpha_beta_gains(gains.observer_pole_radps, h_s, xp)
    m, g = model.mass_kg, model.g_mps2
    k = thrust_n / m / 2.0
    u1_max = gains.thrust_max * model.max_thrust_n  # the ceiling the controller commands (1 x: the model's, exactly)
    a_xy_max = u1_max * xp.sin(gains.max_tilt_rad) / m
    lo = (-a_xy_max, -a_xy_max, -g)
    hi = (a_xy_max, a_xy_max, u1_max / m - g)
    vel, dist = [], []
    for i in range(3):
        a = k * (e3_prev[i] + e3[i])
        if i == 2:
            a = a - g
        pred = vel_mps[i] + h_s * (a + dist_mps2[i])
        r = vel_meas_mps[i] - pred
        vel.append(pred + alpha * r)
        dist.append(xp.clip(dist_mps2[i] + beta / h_s * r, lo[i], hi[i]))
    return (vel[0], vel[1], vel[2]), (dist[0], dist[1], dist[2])


def observe(obs: Observer | None, vel_mps: Vec3, att_rad: Vec3, now_ms: int, gains: TranslationGains,
            model: VehicleModel) -> Observer:
    """One velocity sample (with the measured attitude) through the disturbance observer (`observer_update`);
    None starts it, a stamp not newer leaves it, a gap or no setpoint sent since restarts its velocity."""
    e3 = thrust_axis(*att_rad)
    if obs is None:
        return Observer(now_ms, vel_mps, (0.0, 0.0, 0.0), math.nan, e3)
    h = (now_ms - obs.stamp_ms) / 1000.0
    if h <= 0.0:
        return obs
    if h > OBSERVER_MAX_GAP_S or math.isnan(obs.thrust_n):
        return Observer(now_ms, vel_mps, obs.dist_mps2, math.nan, e3)
    vel, dist = observer_update(obs.vel_mps, obs.dist_mps2, obs.thrust_n, obs.e3, vel_mps, e3, h, gains, model)
    return Observer(now_ms, vel, dist, math.nan, e3)


def sent(obs: Observer, att: AttitudeThrust, model: VehicleModel) -> Observer:
    """The observer after setpoint `att` went out: the thrust the vehicle applies until the next sample."""
    return Observer(obs.stamp_ms, obs.vel_mps, obs.dist_mps2, att.thrust_norm * model.max_thrust_n, obs.e3)


def attitude_thrust(
    pos_m: Vec3, vel_mps: Vec3, phi_rad: float, theta_rad: float, ref_pos_xy_m: tuple[float, float],
    ref_vel_xy_mps: tuple[float, float], ref_acc_xy_mps2: tuple[float, float], altitude_m: float, psi_d_rad: float,
    gains: TranslationGains, model: VehicleModel, dist_mps2: Vec3 = (0.0, 0.0, 0.0), xp: Any = SCALAR,
) -> tuple[float, float, float, float]:
    """(phi_d, theta_d, psi_d, thrust_norm) of `control`, on floats or on arrays of vehicles."""
    m, g = model.mass_kg, model.g_mps2
    dx, dy, dz = dist_mps2
    kz1 = gains.altitude_poles[0] * gains.altitude_poles[1]
    kz2 = gains.altitude_poles[0] + gains.altitude_poles[1]
    kx1 = gains.xy_poles[0] * gains.xy_poles[1]
    kx2 = gains.xy_poles[0] + gains.xy_poles[1]
    tilt = xp.cos(phi_rad) * xp.cos(theta_rad)
    u1 = m * (g - kz1 * (pos_m[2] - altitude_m) - kz2 * vel_mps[2] - dz) / xp.maximum(tilt, 0.1)
    u1 = xp.clip(u1, 0.0, gains.thrust_max * model.max_thrust_n)
    ax = ref_acc_xy_mps2[0] - kx1 * (pos_m[0] - ref_pos_xy_m[0]) - kx2 * (vel_mps[0] - ref_vel_xy_mps[0]) - dx
    ay = ref_acc_xy_mps2[1] - kx1 * (pos_m[1] - ref_pos_xy_m[1]) - kx2 * (vel_mps[1] - ref_vel_xy_mps[1]) - dy
    lift = u1 > 1e-9
    safe = xp.where(lift, u1, 1.0)
    ux, uy = xp.where(lift, m * ax / safe, 0.0), xp.where(lift, m * ay / safe, 0.0)
    sp, cp = xp.sin(psi_d_rad), xp.cos(psi_d_rad)
    lim = gains.max_tilt_rad
    mode = gains.tilt_mode
    if isinstance(mode, (bool, int, float)):  # one mode for every vehicle (a parameter, not a state): one branch
        phi_d, theta_d = _TILT_MODES[int(mode)](ux, uy, sp, cp, lim, xp)
    else:  # a fleet mixing modes
        pa, ta = _tilt_angles(ux, uy, sp, cp, lim, xp)
        pv, tv = _tilt_vector(ux, uy, sp, cp, lim, xp)
        pr, tr = _tilt_roll_first(ux, uy, sp, cp, lim, xp)
        vec, first = mode == TILT_VECTOR, mode == TILT_ROLL_FIRST
        phi_d, theta_d = xp.where(vec, pv, xp.where(first, pr, pa)), xp.where(vec, tv, xp.where(first, tr, ta))
    return phi_d, theta_d, psi_d_rad, u1 / model.max_thrust_n


def _tilt_angles(ux: Any, uy: Any, sp: Any, cp: Any, lim: Any, xp: Any) -> tuple[Any, Any]:
    """The paper's: the exact inversion with its arcsine arguments clipped, then each angle clipped to the limit."""
    phi_d = xp.arcsin(xp.clip(ux * sp - uy * cp, -1.0, 1.0))
    theta_d = xp.arcsin(xp.clip((ux * cp + uy * sp) / xp.cos(phi_d), -1.0, 1.0))
    return xp.clip(phi_d, -lim, lim), xp.clip(theta_d, -lim, lim)


def _tilt_vector(ux: Any, uy: Any, sp: Any, cp: Any, lim: Any, xp: Any) -> tuple[Any, Any]:
    """The tilt limit on the thrust direction: (ux, uy), the horizontal part of the desired R e3 (the sine of its
    tilt), scaled to at most the sine of the tilt the per-angle clips allow together (arccos cos^2 lim: 41.4 deg for
    30 deg, the same authority against wind) with its azimuth kept, then inverted exactly (the clips only guard
    rounding)."""
    c2 = xp.cos(lim) * xp.cos(lim)
    phi_d, theta_d, _ = _horizontal_limited(ux, uy, xp.sqrt(1.0 - c2 * c2), sp, cp, xp)
    return phi_d, theta_d


def _horizontal_limited(ux: Any, uy: Any, s_max: Any, sp: Any, cp: Any, xp: Any) -> tuple[Any, Any, Any]:
    """(phi_d, theta_d, over): (ux, uy), the horizontal part of R e3, scaled to at most `s_max` with its azimuth
    kept, inverted exactly (the clips only guard rounding); `over` where it was scaled."""
    n = xp.hypot(ux, uy)
    over = n > s_max
    scale = xp.where(over, s_max / xp.where(over, n, 1.0), 1.0)
    ux, uy = ux * scale, uy * scale
    phi_d = xp.arcsin(xp.clip(ux * sp - uy * cp, -1.0, 1.0))
    theta_d = xp.arcsin(xp.clip((ux * cp + uy * sp) / xp.cos(phi_d), -1.0, 1.0))
    return phi_d, theta_d, over


def _tilt_roll_first(ux: Any, uy: Any, sp: Any, cp: Any, lim: Any, xp: Any) -> tuple[Any, Any]:
    """Each angle clipped to the limit as the paper's, but the pitch inverted with the *clipped* roll: once the roll
    demand saturates, the paper's divides by the cosine of the unclipped roll (-> 0) and theta_d is bang-bang at
    +-lim by the sign of a small pitch demand; here cos(phi_d) sin(theta_d) is the pitch demand until theta_d is at
    the limit, continuous. The angles stay within the per-angle limit; inside it they are the paper's, bit for bit."""
    phi_d = xp.clip(xp.arcsin(xp.clip(ux * sp - uy * cp, -1.0, 1.0)), -lim, lim)
    theta_d = xp.arcsin(xp.clip((ux * cp + uy * sp) / xp.cos(phi_d), -1.0, 1.0))
    return phi_d, xp.clip(theta_d, -lim, lim)


_TILT_MODES = (_tilt_angles, _tilt_vector, _tilt_roll_first)  # by TILT_ANGLES, TILT_VECTOR, TILT_ROLL_FIRST


LANDED_TILT_RAD = math.radians(12.0)  # PX4's MPC_TILTMAX_LND: the tilt allowed until the vehicle is in the air


def landed_tilt(phi_rad: Any, theta_rad: Any, psi_rad: Any, lim: Any = LANDED_TILT_RAD, xp: Any = SCALAR
                ) -> tuple[Any, Any]:
    """(phi_d, theta_d) with the tilt of the thrust direction R e3 limited to `lim`, its azimuth kept (as
    `_tilt_vector`): what goes on the wire while the vehicle says it is on the ground (PX4's position controller
    limits the tilt to MPC_TILTMAX_LND until it has taken off). The ground holds the vehicle level, so a larger
    tilt only makes the rate loop demand full torque, and the mixer (airmode off) cuts the collective for it
    below the weight: the vehicle never leaves. Within the limit the angles are returned untouched, bit for bit."""
    ux, uy, _ = thrust_axis(phi_rad, theta_rad, psi_rad, xp)
    phi_d, theta_d, over = _horizontal_limited(ux, uy, xp.sin(lim), xp.sin(psi_rad), xp.cos(psi_rad), xp)
    return xp.where(over, phi_d, phi_rad), xp.where(over, theta_d, theta_rad)


def on_ground(att: AttitudeThrust) -> AttitudeThrust:
    """The setpoint to send while the vehicle says it is on the ground: its tilt limited (`landed_tilt`), the
    thrust as computed."""
    phi_rad, theta_rad = landed_tilt(att.phi_rad, att.theta_rad, att.psi_rad)
    return replace(att, phi_rad=phi_rad, theta_rad=theta_rad)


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
    return AttitudeThrust(*attitude_thrust(pos_m, vel_mps, phi_rad, theta_rad, ref_pos_xy_m, ref_vel_xy_mps,
                                           ref_acc_xy_mps2, altitude_m, psi_d_rad, gains, model, dist_mps2))
