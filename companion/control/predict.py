"""The vehicle's state predicted over the telemetry's latency, from the setpoints the companion sent. Pure.

Why (docs/laws.md, "Late telemetry"): with the estimate L control periods old, logn's loop (the consensus closed
through the vehicle: K_r -> reference -> x-y tracking -> measured distance -> K_r) falls into a limit cycle of
K_r between its clips (381 ms of spread at 1 m at 50 ms of latency, where it had 0.00). The delay that matters is
in the velocity (damping) feedback and in the distance the consensus reads; a model of our own commands restores
both, as a Smith predictor in state form: the delay leaves the loop's characteristic equation for what the model
gets right.

The model, per axis: the attitude loop as the second-order response phi'' = K1 (phi_d - phi) - K2 phi' (the
`ideal` loop's feedback linearization exactly, K1 = d1 d2, K2 = d1 + d2 of its poles; PX4's and ArduCopter's loops
as fitted, mission/spec/build.py), and the translation a = (U1 / m) R e3 - g e3 + d (d the disturbance observer's
estimate). Per control period one RK4 step under the setpoint that flew over it, from the model's own attitude and
rate, velocity and position from 0, gives the period's increments dv, dp; the last L periods are kept with the
model's attitude at their start. From the measured state (age tau, the stored periods' total duration):
  v^ = v_m + sum_j dv_j + d tau
  p^ = p_m + tau v_m + sum_j (dp_j + dv_j s_j) + d tau^2 / 2     (s_j: from the end of period j to now)
  att^ = att_model(now) + (att_m - att_model(now - tau))          (the measured attitude corrects the model)
With no latency the companion holds no predictor (None): every run without latency is bit for bit what it was.

Written once over the array namespace (companion/control/arrays.py): the companion calls it on floats (SCALAR),
the fleet engine on arrays of vehicles (numpy), the same `Predictor` holding floats or arrays; a fleet's vehicles
advance together (one clock) and `ticks` may differ per vehicle (the window then the longest, masked per vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from companion.control.arrays import SCALAR
from companion.control.flight import VehicleState
from companion.control.translation import AttitudeThrust, VehicleModel, thrust_axis

Vec3 = tuple[Any, Any, Any]  # floats (one vehicle) or arrays (a fleet)
ZERO3: Vec3 = (0.0, 0.0, 0.0)
MAX_GAP_S = 0.25  # a longer silence (link loss, a failsafe flown by the vehicle) restarts the model
LATENCY_EPS_S = 1e-9  # as simlink.environment.sensors: a sample due at tick * period to float rounding


def latency_ticks(latency_s: float, period_s: float) -> int:
    """The latency in control periods, rounded up: the simulator samples its estimate once per period and delivers
    the newest one at least `latency` old (50 ms at 50 Hz: 3 periods, 60 ms); 0 for no latency."""
    n = 0
    while n * period_s < latency_s - LATENCY_EPS_S:
        n += 1
    return n


@dataclass(frozen=True)
class Period:
    """One control period of the model: velocity and position increments (paper frame, from rest), its duration,
    and the model's attitude at its start."""

    dv: Vec3
    dp: Vec3
    h_s: float
    att: Vec3


@dataclass(frozen=True)
class Predictor:
    """The model's state: attitude and rate now (paper frame ZYX), the setpoint flying since `stamp_ms` (phi_d,
    theta_d, psi_d, U1 / m; None: none sent yet), and the last `size` periods, oldest first; each vehicle uses its
    own newest `ticks` of them."""

    ticks: Any  # the latency in periods (int; per vehicle in a fleet)
    size: int  # the window's length: the largest ticks
    k1: Any  # the attitude model phi'' = K1 (phi_d - phi) - K2 phi' [1/s^2, 1/s]
    k2: Any
    att: Vec3 = ZERO3
    rate: Vec3 = ZERO3
    stamp_ms: int = -1  # -1: not started
    setpoint: tuple[Any, Any, Any, Any] | None = None
    periods: tuple[Period, ...] = ()


def predictor(latency_s: float, period_s: float, attitude_k: tuple[float, float]) -> Predictor | None:
    """The predictor for a telemetry latency and an attitude model (K1, K2); None: no latency, nothing to predict."""
    ticks = latency_ticks(latency_s, period_s)
    return Predictor(ticks, ticks, attitude_k[0], attitude_k[1]) if ticks else None


def restart(p: Predictor, att: Vec3, now_ms: int) -> Predictor:
    """The model at the measured attitude, at rest, nothing stored (the vehicle does not fly our setpoints, or a
    gap): the prediction is the measurement until periods are stored again; the last setpoint is kept."""
    return replace(p, att=att, rate=ZERO3, stamp_ms=now_ms, periods=())


def sent(p: Predictor, att: AttitudeThrust, model: VehicleModel) -> Predictor:
    """The setpoint that went out: the model flies it from now to the next sample."""
    return Predictor(p.ticks, p.size, p.k1, p.k2, p.att, p.rate, p.stamp_ms,
                     (att.phi_rad, att.theta_rad, att.psi_rad, att.thrust_norm * model.max_thrust_n / model.mass_kg),
                     p.periods)


def _wrap(a: Any) -> Any:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _acc(att: Vec3, f: Any, g: Any, xp: Any) -> Vec3:
    """a = f R e3 - g e3 (paper frame, ZYX angles)."""
    ex, ey, ez = thrust_axis(att[0], att[1], att[2], xp)
    return ex * f, ey * f, ez * f - g


def _ang_acc(att: Vec3, rate: Vec3, sp: tuple[Any, Any, Any, Any], k1: Any, k2: Any) -> Vec3:
    """The attitude model's angular acceleration (the yaw error wrapped)."""
    return (-k1 * (att[0] - sp[0]) - k2 * rate[0], -k1 * (att[1] - sp[1]) - k2 * rate[1],
            -k1 * _wrap(att[2] - sp[2]) - k2 * rate[2])


def _plus(a: Vec3, h: Any, b: Vec3) -> Vec3:
    return a[0] + h * b[0], a[1] + h * b[1], a[2] + h * b[2]


def model_step(att: Vec3, rate: Vec3, sp: tuple[Any, Any, Any, Any], k1: Any, k2: Any, g: Any, h: float,
               xp: Any = SCALAR) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """One RK4 step of h under setpoint sp: the model's attitude and rate after it, and the velocity and position
    increments from rest (position from the stages' velocities 0, h/2 a1, h/2 a2, h a3). Written out per axis:
    it runs every control period of every vehicle with latency (a comprehension over zip costs twice as much)."""
    hh = 0.5 * h
    f = sp[3]
    r1, a1 = _ang_acc(att, rate, sp, k1, k2), _acc(att, f, g, xp)
    att2, w2 = _plus(att, hh, rate), _plus(rate, hh, r1)
    r2, a2 = _ang_acc(att2, w2, sp, k1, k2), _acc(att2, f, g, xp)
    att3, w3 = _plus(att, hh, w2), _plus(rate, hh, r2)
    r3, a3 = _ang_acc(att3, w3, sp, k1, k2), _acc(att3, f, g, xp)
    att4, w4 = _plus(att, h, w3), _plus(rate, h, r3)
    r4, a4 = _ang_acc(att4, w4, sp, k1, k2), _acc(att4, f, g, xp)
    c = h / 6.0
    att_n = (_rk4(att[0], c, rate[0], w2[0], w3[0], w4[0]), _rk4(att[1], c, rate[1], w2[1], w3[1], w4[1]),
             _rk4(att[2], c, rate[2], w2[2], w3[2], w4[2]))
    rate_n = (_rk4(rate[0], c, r1[0], r2[0], r3[0], r4[0]), _rk4(rate[1], c, r1[1], r2[1], r3[1], r4[1]),
              _rk4(rate[2], c, r1[2], r2[2], r3[2], r4[2]))
    dv = (c * (a1[0] + 2.0 * a2[0] + 2.0 * a3[0] + a4[0]), c * (a1[1] + 2.0 * a2[1] + 2.0 * a3[1] + a4[1]),
          c * (a1[2] + 2.0 * a2[2] + 2.0 * a3[2] + a4[2]))
    dp = (c * (2.0 * (hh * a1[0]) + 2.0 * (hh * a2[0]) + h * a3[0]),
          c * (2.0 * (hh * a1[1]) + 2.0 * (hh * a2[1]) + h * a3[1]),
          c * (2.0 * (hh * a1[2]) + 2.0 * (hh * a2[2]) + h * a3[2]))
    return att_n, rate_n, dv, dp


def _rk4(x: Any, c: Any, u1: Any, u2: Any, u3: Any, u4: Any) -> Any:
    return x + c * (u1 + 2.0 * u2 + 2.0 * u3 + u4)


def advance(p: Predictor, now_ms: int, att_meas: Vec3, model: VehicleModel, xp: Any = SCALAR) -> Predictor:
    """The model advanced to the sample at `now_ms` under the setpoint that flew since the last one, the period
    stored; a first sample, or a gap, restarts it at the measured attitude."""
    h = (now_ms - p.stamp_ms) / 1000.0
    if p.stamp_ms < 0 or h > MAX_GAP_S:
        return restart(p, att_meas, now_ms)
    if h <= 0.0:
        return p
    if p.setpoint is None:
        return replace(p, stamp_ms=now_ms)
    att, rate, dv, dp = model_step(p.att, p.rate, p.setpoint, p.k1, p.k2, model.g_mps2, h, xp)
    return Predictor(p.ticks, p.size, p.k1, p.k2, att, rate, now_ms, p.setpoint,
                     (*p.periods, Period(dv, dp, h, p.att))[-p.size:])  # the constructor: 3x dataclasses.replace


def predict(p: Predictor, v: VehicleState, dist_mps2: Vec3 = ZERO3, xp: Any = SCALAR) -> VehicleState:
    """The vehicle's state now from the measured one (its age: the vehicle's newest `ticks` stored periods) and
    the disturbance estimate; with nothing stored, the measurement."""
    if not p.periods:
        return v
    dpx = dpy = dpz = dvx = dvy = dvz = later = 0.0
    a0: Vec3 = p.att
    for j, per in enumerate(reversed(p.periods), 1):  # newest first
        use = j <= p.ticks
        dpx = xp.where(use, dpx + (per.dp[0] + per.dv[0] * later), dpx)
        dpy = xp.where(use, dpy + (per.dp[1] + per.dv[1] * later), dpy)
        dpz = xp.where(use, dpz + (per.dp[2] + per.dv[2] * later), dpz)
        dvx = xp.where(use, dvx + per.dv[0], dvx)
        dvy = xp.where(use, dvy + per.dv[1], dvy)
        dvz = xp.where(use, dvz + per.dv[2], dvz)
        later = xp.where(use, later + per.h_s, later)
        a0 = (xp.where(use, per.att[0], a0[0]), xp.where(use, per.att[1], a0[1]), xp.where(use, per.att[2], a0[2]))
    tau = later
    (px, py, pz), (vx, vy, vz), (dx, dy, dz) = v.pos_m, v.vel_mps, dist_mps2
    half = 0.5 * tau * tau
    pos = (px + vx * tau + dpx + dx * half, py + vy * tau + dpy + dy * half, pz + vz * tau + dpz + dz * half)
    vel = (vx + dvx + dx * tau, vy + dvy + dy * tau, vz + dvz + dz * tau)
    on = p.ticks > 0  # a fleet's vehicle without latency keeps its measurement (on floats: always on)
    return VehicleState(pos, vel, xp.where(on, p.att[0] + (v.phi_rad - a0[0]), v.phi_rad),
                        xp.where(on, p.att[1] + (v.theta_rad - a0[1]), v.theta_rad),
                        xp.where(on, p.att[2] + _wrap(v.psi_rad - a0[2]), v.psi_rad))
