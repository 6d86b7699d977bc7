"""ArduCopter's inner loops below an attitude setpoint: AC_AttitudeControl's input shaping and square-root angle
controller (input_quaternion, attitude_controller_run_quat), AC_PID's rate controllers, the INS gyro low-pass and
angle boost. Pure: time comes in as dt, state goes in and comes back as small frozen dataclasses.

Every function is written once against the array namespace `xp` (companion.control.arrays): floats for one vehicle,
numpy arrays of N vehicles, no loop over vehicles; a 3-vector is a tuple of three (roll, pitch, yaw), a
quaternion (w, x, y, z) rotating body FRD vectors into NED. Parameters (`ApParams`, dt) are scalars shared by the
vehicles. The rate PIDs, filters and the square-root controller use + - * / sqrt min max and selections only (a
numpy call gives the scalar call's bits); the attitude controller needs atan2/acos/sin/cos per vehicle.

Sources (ArduPilot: AC_AttitudeControl.cpp/.h and AC_AttitudeControl_Multi.h of
ArduCopter 4.5 (4.5.4 read), AC_PID.cpp, AP_Math/control.cpp):
- input shaping (ATC_RATE_FF_ENAB 1): the error from the *target* attitude to the desired one, per body axis
  (to_axis_angle), gives the target rate input_shaping_angle: desired rate + sqrt_controller(err, 1/ATC_INPUT_TC,
  accel_max), its change per step limited to accel_max dt (ATC_ACCEL_R/P/Y_MAX 110000/110000/27000 cdeg/s^2).
  Inside the linear region (|err| < accel_max TC^2: 24.8 deg roll/pitch) that is a first-order target with time
  constant TC 0.15 s after an acceleration-limited start; beyond it the rate comes from sqrt(2 a (err - lin/2)), so
  the target stops at the setpoint with the acceleration limit. The target integrates its rate, and the rate
  goes to the rate loop as feedforward (rotated into the body frame). (ArduPilot master replaced this by the
  jerk-limited attitude_command_model; 4.5 is the stable release this follows.)
- the angle controller: thrust vector first (thrust_vector_rotation_angles), heading error clipped to what the yaw
  rate loop can use (at most 45 deg); per axis sqrt_controller(err, ATC_ANG_*_P 4.5, clamp(accel_max/2, 40..720
  deg/s^2; yaw 10..120), dt); feedforward faded out between 30 and 60 deg of thrust error (above it yaw holds its
  gyro rate); rates clamped by ATC_RATE_*_MAX (0 = no limit);
- AC_PID per axis: target low-pass FLTT, error low-pass FLTE, derivative of the filtered error low-passed by FLTD
  (first-order, alpha = dt / (dt + 1/(2 pi f)), 0 Hz = off); out = P e + I + D e_dot, plus FF target separately;
  I += ki e dt clamped +-IMAX, only allowed to shrink while the mixer reports that axis limited; the first update
  after a reset takes the target and error as they are. Defaults (AC_AttitudeControl_Multi.h): roll/pitch P 0.135,
  I 0.135, D 0.0036, IMAX 0.5, FLTT 20, FLTE 0 (off: the sourced default; older ArduCopter filtered the error at
  20 Hz), FLTD 20 Hz; yaw P 0.18, I 0.018, D 0, FLTT 20, FLTE 2.5, FLTD 20. SMAX and PDMX off (their defaults);
- the gyro the rate loop sees: INS_GYRO_FILTER 20 Hz, a 2-pole low-pass (the same biquad as PX4's);
- mixer and thrust linearization: simlink.autopilot.allocation (ap_mix, ap_thrust_to_actuator).

Rates: ArduCopter runs attitude and rate loops together in its fast loop, SCHED_LOOP_RATE 400 Hz; at the 1 kHz
physics step the whole divisor nearest is **500 Hz (every 2nd physics step) for both** (AC runs the rate loop
first, on the previous attitude step's target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any

from companion.control.arrays import SCALAR
from simlink.autopilot.allocation import ap_actuator_to_thrust
from simlink.autopilot.px4_loops import (
    Quat,
    Vec3,
    biquad_apply,
    biquad_lowpass,
    biquad_reset,
    q_conj,
    q_mul,
    q_normalized,
    q_rotate,
)

FLT_EPSILON = 1.1920929e-07
MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_REAL32 = 9
LOOP_HZ = 500.0  # chosen schedule at the 1 kHz physics step (module docstring)
THRUST_ERROR_ANGLE = math.radians(30.0)  # AC_ATTITUDE_THRUST_ERROR_ANGLE
YAW_MAX_ERROR_ANGLE = math.radians(45.0)  # AC_ATTITUDE_YAW_MAX_ERROR_ANGLE
ACCEL_RP_CONTROLLER = (math.radians(40.0), math.radians(720.0))
ACCEL_Y_CONTROLLER = (math.radians(10.0), math.radians(120.0))
_INT8 = ("ATC_RATE_FF_ENAB", "ATC_ANGLE_BOOST")
_INT16 = ("MOT_YAW_HEADROOM",)


@dataclass(frozen=True)
class ApParams:
    """ArduCopter's parameters of these loops, named as ArduPilot names them, with ArduCopter's defaults (units
    as ArduPilot's: cdeg/s^2, deg/s, Hz, s). MOT_THST_HOVER is the default 0.35 that ArduCopter learns in flight;
    the OS4 rotors hover at 0.48 (`ap_hover_thrust`)."""

    ATC_INPUT_TC: float = 0.15
    ATC_ACCEL_R_MAX: float = 110000.0
    ATC_ACCEL_P_MAX: float = 110000.0
    ATC_ACCEL_Y_MAX: float = 27000.0
    ATC_ANG_RLL_P: float = 4.5
    ATC_ANG_PIT_P: float = 4.5
    ATC_ANG_YAW_P: float = 4.5
    ATC_RATE_R_MAX: float = 0.0
    ATC_RATE_P_MAX: float = 0.0
    ATC_RATE_Y_MAX: float = 0.0
    ATC_RATE_FF_ENAB: int = 1
    ATC_ANGLE_BOOST: int = 1
    ATC_THR_MIX_MAX: float = 0.5
    ATC_RAT_RLL_P: float = 0.135
    ATC_RAT_RLL_I: float = 0.135
    ATC_RAT_RLL_D: float = 0.0036
    ATC_RAT_RLL_FF: float = 0.0
    ATC_RAT_RLL_IMAX: float = 0.5
    ATC_RAT_RLL_FLTT: float = 20.0
    ATC_RAT_RLL_FLTE: float = 0.0
    ATC_RAT_RLL_FLTD: float = 20.0
    ATC_RAT_PIT_P: float = 0.135
    ATC_RAT_PIT_I: float = 0.135
    ATC_RAT_PIT_D: float = 0.0036
    ATC_RAT_PIT_FF: float = 0.0
    ATC_RAT_PIT_IMAX: float = 0.5
    ATC_RAT_PIT_FLTT: float = 20.0
    ATC_RAT_PIT_FLTE: float = 0.0
    ATC_RAT_PIT_FLTD: float = 20.0
    ATC_RAT_YAW_P: float = 0.18
    ATC_RAT_YAW_I: float = 0.018
    ATC_RAT_YAW_D: float = 0.0
    ATC_RAT_YAW_FF: float = 0.0
    ATC_RAT_YAW_IMAX: float = 0.5
    ATC_RAT_YAW_FLTT: float = 20.0
    ATC_RAT_YAW_FLTE: float = 2.5
    ATC_RAT_YAW_FLTD: float = 20.0
    INS_GYRO_FILTER: float = 20.0
    MOT_THST_EXPO: float = 0.65
    MOT_SPIN_MIN: float = 0.15
    MOT_SPIN_MAX: float = 0.95
    MOT_THST_HOVER: float = 0.35
    MOT_YAW_HEADROOM: int = 200

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"{f.name} must be finite, got {v!r}")
        if not 0.0 <= self.MOT_SPIN_MIN < self.MOT_SPIN_MAX <= 1.0:
            raise ValueError(f"MOT_SPIN_MIN/MAX must satisfy 0 <= min < max <= 1, got "
                             f"{self.MOT_SPIN_MIN!r}/{self.MOT_SPIN_MAX!r}")

    def rate_gains(self, axis: int) -> tuple[float, float, float, float, float, float, float, float]:
        """(P, I, D, FF, IMAX, FLTT, FLTE, FLTD) of one rate PID (0 roll, 1 pitch, 2 yaw)."""
        return self._rate_gains[axis]

    @cached_property
    def _rate_gains(self) -> tuple[tuple[float, ...], ...]:
        """Every axis's rate gains, looked up by name once per parameter set (the rate loop reads them at 400 Hz;
        the parameters are frozen: a PARAM_SET makes a new set)."""
        return tuple(tuple(getattr(self, f"ATC_RAT_{n}_{k}") for k in ("P", "I", "D", "FF", "IMAX", "FLTT", "FLTE",
                                                                          "FLTD")) for n in ("RLL", "PIT", "YAW"))

    @cached_property
    def accel_max_radss(self) -> Vec3:
        """ATC_ACCEL_R/P/Y_MAX in rad/s^2 (0 = no limit)."""
        return (math.radians(self.ATC_ACCEL_R_MAX * 0.01), math.radians(self.ATC_ACCEL_P_MAX * 0.01),
                math.radians(self.ATC_ACCEL_Y_MAX * 0.01))


def ap_param_table(p: ApParams) -> dict[str, tuple[float, int]]:
    """name -> (value, MAV_PARAM_TYPE) for a PARAM_* protocol (ArduPilot's AP_Int8/AP_Int16/AP_Float types)."""
    def kind(name: str) -> int:
        return MAV_PARAM_TYPE_INT8 if name in _INT8 else MAV_PARAM_TYPE_INT16 if name in _INT16 \
            else MAV_PARAM_TYPE_REAL32
    return {f.name: (float(getattr(p, f.name)), kind(f.name)) for f in fields(p)}


def ap_hover_thrust(hover_command: float, p: ApParams) -> float:
    """What MOT_THST_HOVER learns for a plant that hovers at motor command (actuator) `hover_command`."""
    return ap_actuator_to_thrust(hover_command, p.MOT_THST_EXPO, p.MOT_SPIN_MIN, p.MOT_SPIN_MAX)


# ------------------------------------------------------------------ AP_Math
def sqrt_controller(error: Any, p: float, second_ord_lim: float, dt_s: float, xp: Any = SCALAR) -> Any:
    """AP_Math's sqrt_controller: p error near zero, sqrt(2 a (|error| - a/2p^2)) beyond a/p^2, and never more
    than |error|/dt (no overshoot in one step)."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = xp.sign(error) * xp.sqrt(2.0 * second_ord_lim * xp.abs(error))
    else:
        lin = second_ord_lim / (p * p)
        beyond = xp.sqrt(xp.maximum(2.0 * second_ord_lim * (xp.abs(error) - lin / 2.0), 0.0))
        rate = xp.where(error > lin, beyond, xp.where(error < -lin, -beyond, error * p))
    if dt_s > 0.0:
        m = xp.abs(error) / dt_s
        rate = xp.clip(rate, -m, m)
    return rate


def inv_sqrt_controller(output: float, p: float, d_max: float) -> float:
    """AP_Math's inv_sqrt_controller: the error at which sqrt_controller gives `output` (scalar parameters)."""
    if d_max > 0.0 and p == 0.0:
        return output * output / (2.0 * d_max)
    if d_max <= 0.0 and p != 0.0:
        return output / p
    if d_max <= 0.0 and p == 0.0:
        return 0.0
    if abs(output) < d_max / p:
        return output / p
    stopping = 0.5 * d_max / (p * p) + output * output / (2.0 * d_max)
    return stopping if output > 0.0 else -stopping


def input_shaping_ang_vel(target_ang_vel: Any, desired_ang_vel: Any, accel_max: float, dt_s: float,
                          input_tc: float = 0.0, xp: Any = SCALAR) -> Any:
    """AC_AttitudeControl::input_shaping_ang_vel: move toward the desired rate (first order with input_tc if
    positive), the change limited to accel_max dt."""
    if input_tc > 0.0:
        acc = sqrt_controller(desired_ang_vel - target_ang_vel, 1.0 / max(input_tc, 0.01), 0.0, 0.0, xp)
        desired_ang_vel = target_ang_vel + acc * dt_s
    if accel_max > 0.0:
        d = accel_max * dt_s
        return xp.clip(desired_ang_vel, target_ang_vel - d, target_ang_vel + d)
    return desired_ang_vel


def input_shaping_angle(error_angle: Any, input_tc: float, accel_max: float, target_ang_vel: Any,
                        desired_ang_vel: Any, max_ang_vel: float, dt_s: float, xp: Any = SCALAR) -> Any:
    """AC_AttitudeControl::input_shaping_angle (4.5): the target rate that closes error_angle with time constant
    input_tc and acceleration limit accel_max, plus the desired rate, clamped to max_ang_vel (0 = none)."""
    desired = desired_ang_vel + sqrt_controller(error_angle, 1.0 / max(input_tc, 0.01), accel_max, dt_s, xp)
    if max_ang_vel > 0.0:
        desired = xp.clip(desired, -max_ang_vel, max_ang_vel)
    return input_shaping_ang_vel(target_ang_vel, desired, accel_max, dt_s, 0.0, xp)


def ang_vel_limit(v: Vec3, roll_max: float, pitch_max: float, yaw_max: float, xp: Any = SCALAR) -> Vec3:
    """AC_AttitudeControl::ang_vel_limit [rad/s]: roll and pitch on an ellipse when both are set, each alone
    otherwise, yaw alone; 0 = no limit."""
    x, y, z = v
    if roll_max == 0.0 or pitch_max == 0.0:
        if roll_max != 0.0:
            x = xp.clip(x, -roll_max, roll_max)
        if pitch_max != 0.0:
            y = xp.clip(y, -pitch_max, pitch_max)
    else:
        nx, ny = x / roll_max, y / pitch_max
        n = xp.sqrt(nx * nx + ny * ny)
        k = xp.where(n > 1.0, 1.0 / xp.where(n > 1.0, n, 1.0), 1.0)
        x = xp.where(n > 1.0, nx * roll_max * k, x)
        y = xp.where(n > 1.0, ny * pitch_max * k, y)
    if yaw_max != 0.0:
        z = xp.clip(z, -yaw_max, yaw_max)
    return x, y, z


# ------------------------------------------------------------------ ArduPilot quaternion helpers
def _wrap_pi(a: Any, xp: Any) -> Any:
    """An angle in [0, 2 pi] (as 2 atan2(l, w) gives) or [-pi, pi] brought into [-pi, pi]."""
    return xp.where(a > math.pi, a - 2.0 * math.pi, xp.where(a < -math.pi, a + 2.0 * math.pi, a))


def to_axis_angle(q: Quat, xp: Any = SCALAR) -> Vec3:
    """Quaternion::to_axis_angle: the rotation vector (axis times the angle wrapped to [-pi, pi])."""
    w, x, y, z = q
    n = xp.sqrt(x * x + y * y + z * z)
    ok = n > FLT_EPSILON
    k = xp.where(ok, _wrap_pi(2.0 * xp.arctan2(n, w), xp) / xp.where(ok, n, 1.0), 1.0)
    return x * k, y * k, z * k


def from_axis_angle(v: Vec3, xp: Any = SCALAR) -> Quat:
    """Quaternion::from_axis_angle(Vector3f): the rotation by the rotation vector v (identity for |v| ~ 0)."""
    x, y, z = v
    th = xp.sqrt(x * x + y * y + z * z)
    ok = th > FLT_EPSILON
    k = xp.where(ok, xp.sin(0.5 * th) / xp.where(ok, th, 1.0), 0.0)
    return xp.where(ok, xp.cos(0.5 * th), 1.0), x * k, y * k, z * k


def _axis_angle_quat(axis: Vec3, angle: Any, xp: Any) -> Quat:
    """Quaternion::from_axis_angle(axis, theta) for a unit axis (identity for theta ~ 0)."""
    ok = xp.abs(angle) > FLT_EPSILON
    s = xp.where(ok, xp.sin(0.5 * angle), 0.0)
    return xp.where(ok, xp.cos(0.5 * angle), 1.0), axis[0] * s, axis[1] * s, axis[2] * s


def thrust_vector_rotation_angles(target: Quat, body: Quat, xp: Any = SCALAR
                                  ) -> tuple[Quat, Vec3, Any, Any]:
    """AC_AttitudeControl::thrust_vector_rotation_angles: (thrust correction quaternion (body frame), attitude
    error (x, y from the thrust correction, z the remaining heading), thrust angle, thrust error angle)."""
    up = (0.0, 0.0, -1.0)
    tx, ty, tz = q_rotate(target, up)
    bx, by, bz = q_rotate(body, up)
    thrust_angle = xp.arccos(xp.clip(-bz, -1.0, 1.0))
    cx, cy, cz = by * tz - bz * ty, bz * tx - bx * tz, bx * ty - by * tx
    err_angle = xp.arccos(xp.clip(bx * tx + by * ty + bz * tz, -1.0, 1.0))
    n = xp.sqrt(cx * cx + cy * cy + cz * cz)
    ok = (n > FLT_EPSILON) & (err_angle > FLT_EPSILON)
    n_safe = xp.where(ok, n, 1.0)
    axis = (xp.where(ok, cx / n_safe, 0.0), xp.where(ok, cy / n_safe, 0.0), xp.where(ok, cz / n_safe, -1.0))
    axis = q_rotate(q_conj(body), axis)
    correction = _axis_angle_quat(axis, err_angle, xp)
    rx, ry, _ = to_axis_angle(correction, xp)
    heading = q_mul(q_mul(q_conj(correction), q_conj(body)), target)
    _, _, rz = to_axis_angle(heading, xp)
    return correction, (rx, ry, rz), thrust_angle, err_angle


# ------------------------------------------------------------------ attitude controller
@dataclass(frozen=True)
class ApAttitudeState:
    """AC_AttitudeControl's shaped target: its attitude (FRD -> NED) and body rate [rad/s]."""

    target: Quat
    ang_vel_target: Vec3


def ap_attitude_init(q_body: Quat, gyro: Vec3 = (0.0, 0.0, 0.0)) -> ApAttitudeState:
    """relax_attitude_controllers: the target at the current attitude and rate."""
    return ApAttitudeState(q_body, gyro)


def ap_input_quaternion(p: ApParams, s: ApAttitudeState, q_desired: Quat, ang_vel_desired: Vec3, q_body: Quat,
                        gyro_z: Any, dt_s: float, xp: Any = SCALAR
                        ) -> tuple[ApAttitudeState, Quat, Vec3, Any]:
    """input_quaternion + attitude_controller_run_quat (ArduCopter 4.5): (state, the desired attitude moved on by
    its rate (the caller keeps it, as mode_guided keeps its setpoint), the body rate target for the rate loop
    [rad/s], the thrust angle for angle boost). `gyro_z` is the measured yaw rate (used above 30 deg of thrust
    error)."""
    acc_r, acc_p, acc_y = p.accel_max_radss
    rmax = (math.radians(p.ATC_RATE_R_MAX), math.radians(p.ATC_RATE_P_MAX), math.radians(p.ATC_RATE_Y_MAX))
    target, avt = s.target, s.ang_vel_target
    err = to_axis_angle(q_mul(q_conj(target), q_desired), xp)
    vin = ang_vel_limit(ang_vel_desired, rmax[0], rmax[1], rmax[2], xp)
    if p.ATC_RATE_FF_ENAB:
        tc = p.ATC_INPUT_TC
        avt = (input_shaping_angle(_wrap_pi(err[0], xp), tc, acc_r, avt[0], vin[0], rmax[0], dt_s, xp),
               input_shaping_angle(_wrap_pi(err[1], xp), tc, acc_p, avt[1], vin[1], rmax[1], dt_s, xp),
               input_shaping_angle(_wrap_pi(err[2], xp), tc, acc_y, avt[2], vin[2], rmax[2], dt_s, xp))
    else:
        target, avt = q_desired, vin
    q_desired = q_normalized(q_mul(q_desired, from_axis_angle((vin[0] * dt_s, vin[1] * dt_s, vin[2] * dt_s),
                                                              xp)), xp)

    # attitude_controller_run_quat
    correction, e, thrust_angle, thrust_err = thrust_vector_rotation_angles(target, q_body, xp)
    heading_acc = min(max(acc_y / 2.0, ACCEL_Y_CONTROLLER[0]), ACCEL_Y_CONTROLLER[1])
    kp_yaw_rate = p.ATC_RAT_YAW_P
    ex, ey, ez = e
    if kp_yaw_rate != 0.0 and p.ATC_ANG_YAW_P != 0.0:
        e_max = min(inv_sqrt_controller(1.0 / kp_yaw_rate, p.ATC_ANG_YAW_P, heading_acc), YAW_MAX_ERROR_ANGLE)
        over = xp.abs(ez) > e_max
        ez_c = xp.clip(_wrap_pi(ez, xp), -e_max, e_max)
        limited = q_mul(q_mul(q_body, correction), _axis_angle_quat((0.0, 0.0, 1.0), ez_c, xp))
        ez = xp.where(over, ez_c, ez)
        target = tuple(xp.where(over, a, b) for a, b in zip(limited, target))  # type: ignore[assignment]

    def angle_p(err_: Any, kp: float, acc: float, lim: tuple[float, float]) -> Any:
        if acc != 0.0:
            return sqrt_controller(err_, kp, min(max(acc / 2.0, lim[0]), lim[1]), dt_s, xp)
        return kp * err_

    vb = (angle_p(ex, p.ATC_ANG_RLL_P, acc_r, ACCEL_RP_CONTROLLER),
          angle_p(ey, p.ATC_ANG_PIT_P, acc_p, ACCEL_RP_CONTROLLER),
          angle_p(ez, p.ATC_ANG_YAW_P, acc_y, ACCEL_Y_CONTROLLER))
    vb = ang_vel_limit(vb, rmax[0], rmax[1], rmax[2], xp)
    ff = q_rotate(q_mul(q_conj(q_body), target), avt)
    sc = xp.clip(1.0 - (thrust_err - THRUST_ERROR_ANGLE) / THRUST_ERROR_ANGLE, 0.0, 1.0)
    vb = (vb[0] + ff[0] * sc, vb[1] + ff[1] * sc, gyro_z * (1.0 - sc) + (vb[2] + ff[2]) * sc)
    if p.ATC_RATE_FF_ENAB:
        target = q_mul(target, from_axis_angle((avt[0] * dt_s, avt[1] * dt_s, avt[2] * dt_s), xp))
    target = q_normalized(target, xp)
    return ApAttitudeState(target, avt), q_desired, vb, thrust_angle


def ap_throttle_boosted(p: ApParams, throttle: Any, cos_tilt: Any, thrust_angle: Any, xp: Any = SCALAR) -> Any:
    """AC_AttitudeControl_Multi::get_throttle_boosted: throttle / cos(thrust angle), faded out between 60 and
    90 deg of tilt (cos_tilt = cos(roll) cos(pitch) of the vehicle)."""
    if not p.ATC_ANGLE_BOOST:
        return throttle
    inverted = xp.clip(10.0 * cos_tilt, 0.0, 1.0)
    return throttle * inverted / xp.clip(xp.cos(thrust_angle), 0.1, 1.0)


# ------------------------------------------------------------------ gyro filter and rate PIDs
def ap_gyro_init(p: ApParams, gyro: Vec3, dt_s: float) -> tuple[tuple[Any, Any], tuple[Any, Any], tuple[Any, Any]]:
    """INS_GYRO_FILTER's low-pass reset to a first sample (DigitalBiquadFilter initialises on its first one)."""
    f = biquad_lowpass(1.0 / dt_s, p.INS_GYRO_FILTER)
    return biquad_reset(f, gyro[0]), biquad_reset(f, gyro[1]), biquad_reset(f, gyro[2])


def ap_gyro_step(p: ApParams, state: tuple[Any, Any, Any], gyro: Vec3, dt_s: float) -> tuple[Any, Vec3]:
    """One raw gyro sample through INS_GYRO_FILTER: (state, filtered rate)."""
    f = biquad_lowpass(1.0 / dt_s, p.INS_GYRO_FILTER)
    out = [biquad_apply(f, state[i], gyro[i]) for i in range(3)]
    return (out[0][0], out[1][0], out[2][0]), (out[0][1], out[1][1], out[2][1])


@dataclass(frozen=True)
class ApPidState:
    """Three AC_PIDs' state per axis: filtered target, filtered error, filtered derivative, integrator; `fresh`
    (a reset filter: the next update takes target and error as they are)."""

    target: Vec3 = (0.0, 0.0, 0.0)
    error: Vec3 = (0.0, 0.0, 0.0)
    derivative: Vec3 = (0.0, 0.0, 0.0)
    integrator: Vec3 = (0.0, 0.0, 0.0)
    fresh: Any = True


def _alpha(dt_s: float, cutoff_hz: float) -> float:
    """calc_lowpass_alpha_dt: dt / (dt + 1/(2 pi f)); 1 (no filter) for f = 0."""
    if dt_s < 0.0 or cutoff_hz == 0.0:
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


def ap_rate_step(p: ApParams, s: ApPidState, target: Vec3, gyro: Vec3, limit: Vec3, dt_s: float,
                 xp: Any = SCALAR) -> tuple[ApPidState, Vec3]:
    """AC_PID::update_all per axis (rate_controller_run_dt): (state, output P + I + D + FF per axis, the mixer's
    roll/pitch/yaw input). `limit` is the mixer's last report per axis (ap_mix)."""
    tf, ef, df, integ, out = [], [], [], [], []
    fresh = s.fresh
    for i in range(3):
        kp, ki, kd, kff, imax, fltt, flte, fltd = p.rate_gains(i)
        t_f = s.target[i] + _alpha(dt_s, fltt) * (target[i] - s.target[i])
        e_f = s.error[i] + _alpha(dt_s, flte) * ((t_f - gyro[i]) - s.error[i])
        d_f = s.derivative[i]
        if dt_s > 0.0:
            d_f = d_f + _alpha(dt_s, fltd) * ((e_f - s.error[i]) / dt_s - d_f)
        t_f = xp.where(fresh, target[i], t_f)
        e_f = xp.where(fresh, target[i] - gyro[i], e_f)
        d_f = xp.where(fresh, 0.0, d_f)
        it = s.integrator[i]
        if ki != 0.0 and dt_s > 0.0:
            shrinking = ((it > 0.0) & (e_f < 0.0)) | ((it < 0.0) & (e_f > 0.0))
            grown = xp.clip(it + e_f * ki * dt_s, -imax, imax)
            hold = xp.where(shrinking, False, limit[i])  # limited: the integrator may only shrink
            it = xp.where(hold, it, grown)
        else:
            it = 0.0 * it
        tf.append(t_f)
        ef.append(e_f)
        df.append(d_f)
        integ.append(it)
        out.append(e_f * kp + d_f * kd + it + t_f * kff)
    return (ApPidState((tf[0], tf[1], tf[2]), (ef[0], ef[1], ef[2]), (df[0], df[1], df[2]),
                       (integ[0], integ[1], integ[2]), False), (out[0], out[1], out[2]))


__all__ = ["LOOP_HZ", "ApAttitudeState", "ApParams", "ApPidState", "ang_vel_limit", "ap_attitude_init",
           "ap_gyro_init", "ap_gyro_step", "ap_hover_thrust", "ap_input_quaternion", "ap_param_table",
           "ap_rate_step", "ap_throttle_boosted", "from_axis_angle", "input_shaping_ang_vel", "input_shaping_angle",
           "inv_sqrt_controller", "sqrt_controller", "thrust_vector_rotation_angles", "to_axis_angle"]
