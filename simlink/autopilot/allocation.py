"""Control allocation and thrust curves of an X quad: PX4's normalized allocator with its sequential
desaturation, ArduCopter's AP_MotorsMatrix mixer, PX4's THR_MDL_FAC model, ArduCopter's MOT_THST_EXPO
linearization, each with its inverse. Pure.

Written once against the array namespace `xp` (companion.control.arrays): floats for one vehicle, numpy arrays of
N vehicles; four motors are a tuple of four, three axes a tuple of three (roll, pitch, yaw; FRD body). PX4's
allocator computes on arrays on one (4, N) array of the four outputs (simlink.physics.motors `per_motor`: each
per-output formula one numpy call for the four, its min and max over the outputs one reduction), the saturated
vehicles only through its passes. Parameters (airmode, factors, expo, spin range) are scalars shared by the
vehicles. Only + - * / sqrt min max and selections per vehicle: a numpy call gives the scalar call's bits.

Motor order, positions and spin directions: PX4's and ArduCopter's quad X (simlink.physics.motors): 0 front right
CCW, 1 rear left CCW, 2 front left CW, 3 rear right CW.

PX4 (sources: ControlAllocationPseudoInverse.cpp,
ControlAllocationSequentialDesaturation.cpp, FunctionMotors.hpp):
- the normalized pseudo-inverse of an X quad: u_i = c + r_i tau_r + p_i tau_p + y_i tau_y, with
  r = (-1, 1, 1, -1)/sqrt2, p = (1, -1, 1, -1)/sqrt2, y = (1, 1, -1, -1): a collective c gives c on every motor, a
  unit roll/pitch torque +-1/sqrt2, a unit yaw torque +-1;
- desaturation by priority (MC_AIRMODE 0, PX4's default): mix roll, pitch and thrust; desaturate with the
  collective, which may only be lowered (a high thrust gives way to roll/pitch; a low one does not rise); then
  roll, then pitch give way; yaw is added last and gives way alone (allowed 15 % above the top, MINIMUM_YAW_MARGIN),
  then the collective is lowered once more. Each desaturation is PX4's two passes (the full gain, then half of
  what is left, which balances a violation of both bounds). MC_AIRMODE 1 lets the collective rise for roll/pitch,
  2 for yaw too. Then the outputs are clipped to [0, 1]. As in PX4, modes 0 and 1 mix roll/pitch without yaw
  first, so a motor out of range before yaw is added is desaturated even where yaw would bring it back (the full
  mix may fit and still not be delivered exactly; the shortfall is reported);
- the unallocated torque (commanded minus what the clipped outputs give, the mix's left inverse) reports
  saturation per axis, `saturation` (> FLT_EPSILON, as MulticopterRateControl) for the rate integrators;
- thrust model: rel_thrust = f s^2 + (1 - f) s (f = THR_MDL_FAC, 0 = linear); the allocator's output is a
  relative thrust, inverted to the motor command s. PX4 writes the root as -b/2a + sqrt(b^2/4a^2 + u/a); here it is
  the same number as 2u / (b + sqrt(b^2 + 4au)), which does not cancel when f is small.

ArduCopter (AP_MotorsMatrix::output_armed_stabilizing, AP_Motors_Thrust_Linearization.cpp):
- factors normalized to +-0.5 per axis (normalise_rpy_factors): roll (-0.5, 0.5, 0.5, -0.5), pitch (0.5, -0.5, 0.5,
  -0.5), yaw (0.5, 0.5, -0.5, -0.5); roll/pitch first, yaw limited to the room they leave (at least
  MOT_YAW_HEADROOM/1000), everything scaled down if it does not fit, throttle moved within the room; the limit
  flags (roll, pitch, yaw, throttle low/high) hold the rate integrators (AC_PID's I only shrinks while limited);
- thrust linearization: actuator = spin_min + (spin_max - spin_min) r, r the root of (1 - e) r + e r^2 = thrust
  (MOT_THST_EXPO e 0.65, MOT_SPIN_MIN/MAX 0.15/0.95, no battery compensation).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

from companion.control.arrays import SCALAR
from simlink.physics.motors import as_given, per_motor, stacked

Quad = tuple[Any, Any, Any, Any]
Vec3 = tuple[Any, Any, Any]

FLT_EPSILON = 1.1920929e-07  # float32 epsilon: PX4's threshold for a saturated axis
S = math.sqrt(0.5)
PX4_ROLL = (-S, S, S, -S)
PX4_PITCH = (S, -S, S, -S)
PX4_YAW = (1.0, 1.0, -1.0, -1.0)
PX4_THRUST = (1.0, 1.0, 1.0, 1.0)
MINIMUM_YAW_MARGIN = 0.15  # PX4: yaw may push the top output 15 % of the range above the maximum
# saturated vehicles up to this many are allocated on floats: numpy's passes cost ~60 us of calls however few the
# vehicles (the four outputs of all of them in each call), the float ones ~20 us a vehicle
SCALAR_BELOW = 2
AP_ROLL = (-0.5, 0.5, 0.5, -0.5)
AP_PITCH = (0.5, -0.5, 0.5, -0.5)
AP_YAW = (0.5, 0.5, -0.5, -0.5)


# ------------------------------------------------------------------ PX4 allocator
# On arrays the four outputs are one (4, N) array (simlink.physics.motors `per_motor`: each per-output formula one
# numpy call for the four outputs), the vehicles' collective and torques (N,) arrays.
def _bound_gain(ui: Any, vi: Any, hi: float, xp: Any) -> Any:
    """The gain along vi that puts output ui back on the bound of [0, hi] it violates: (bound - ui) / vi, the
    bound the clip of ui to [0, hi] (exactly 0 or hi outside, ui itself inside, where the gain is then a zero,
    +-0); on arrays of a (4, N) stack at once."""
    return (xp.minimum(xp.maximum(ui, 0.0), hi) - ui) / vi


def _desaturation_gain(u: Quad, v: Quad, hi: float, xp: Any) -> Any:
    """PX4's computeDesaturationGain on [0, hi]: k_min + k_max over the saturated outputs (|v_i| >= 0.2 only),
    k_min <= 0 <= k_max, both folded from 0 (a zero or NaN gain of an output inside leaves them: the scalar
    minimum/maximum keep their first argument on a tie or a NaN second one). On arrays the four outputs' gains in
    one call, then the min and max over the (4, N) rows folded from 0, ignoring NaN (fmin/fmax; min and max are
    exact: the scalar fold's numbers, but for the sign of a zero gain, which moves no output)."""
    if xp is SCALAR:
        k_min: Any = 0.0
        k_max: Any = 0.0
        for ui, vi in zip(u, v):
            if abs(vi) < 0.2:
                continue  # a weak actuator would need a large gain (never on an X quad)
            k = _bound_gain(ui, vi, hi, xp)
            k_min, k_max = xp.minimum(k_min, k), xp.maximum(k_max, k)
        return k_min + k_max
    k = _bound_gain(u, stacked(v, xp), hi, xp)
    weak = _weak(v)
    if weak is not None:
        k = xp.where(stacked(weak, xp) > 0.0, 0.0, k)
    return xp.fmin.reduce(k, axis=0, initial=0.0) + xp.fmax.reduce(k, axis=0, initial=0.0)


@lru_cache(maxsize=16)
def _weak(v: Quad) -> Quad | None:
    """1.0 for the outputs with |v_i| < 0.2 (no gain of theirs counts), None if there is none (an X quad)."""
    return tuple(float(abs(vi) < 0.2) for vi in v) if min(abs(vi) for vi in v) < 0.2 else None


def _moved(u: Quad, g: Any, v: Quad, xp: Any) -> Quad:
    """u_i + g v_i of every output (on arrays a (4, N) array)."""
    return per_motor(lambda ui, vi: ui + g * vi, xp, u, v)


def _desaturate(u: Quad, v: Quad, xp: Any, lower_only: bool = False, hi: float = 1.0) -> Quad:
    """PX4's desaturateActuators along v: the full gain, then half of the remaining one. `lower_only` (the
    collective that may only fall): a gain that would raise the outputs skips both passes. On arrays, where no
    vehicle has a gain the outputs are returned as they are (both passes would add exact zeros: u + 0 v = u)."""
    g = _desaturation_gain(u, v, hi, xp)
    if lower_only:
        skip = g > 0.0
        g = xp.where(skip, 0.0, g)
    if xp is not SCALAR and not g.any():
        return u
    u1 = _moved(u, g, v, xp)
    g2 = 0.5 * _desaturation_gain(u1, v, hi, xp)
    if lower_only:
        g2 = xp.where(skip, 0.0, g2)
    return _moved(u1, g2, v, xp)


def _mix_yaw(u: Quad, tau_y: Any, xp: Any) -> Quad:
    """PX4's mixYaw: add yaw, let yaw give way (15 % headroom above the top), then lower the collective."""
    u = _moved(u, tau_y, PX4_YAW, xp)
    u = _desaturate(u, PX4_YAW, xp, hi=1.0 + MINIMUM_YAW_MARGIN)
    return _desaturate(u, PX4_THRUST, xp, lower_only=True)


def _roll_pitch_mix(c: Any, tr: Any, tp: Any, xp: Any) -> Quad:
    """c + r_i tau_r + p_i tau_p of every output: the mix before yaw."""
    return per_motor(lambda r, p: c + tr * r + tp * p, xp, PX4_ROLL, PX4_PITCH)


def px4_mix(c: Any, torque: Vec3, xp: Any = SCALAR) -> Quad:
    """The plain normalized mix u_i = c + r_i tau_r + p_i tau_p + y_i tau_y (no desaturation, no clip)."""
    tr, tp, ty = torque
    return tuple(c + tr * r + tp * p + ty * y for r, p, y in zip(PX4_ROLL, PX4_PITCH, PX4_YAW))  # type: ignore


def px4_allocated(u: Quad) -> tuple[Any, Vec3]:
    """(collective, (roll, pitch, yaw) torque) that outputs u deliver: the normalized mix's left inverse (on arrays
    over the rows of a (4, N) stack: four rows added cost less than numpy's sum over an axis)."""
    c = (u[0] + u[1] + u[2] + u[3]) * 0.25
    tr = (PX4_ROLL[0] * u[0] + PX4_ROLL[1] * u[1] + PX4_ROLL[2] * u[2] + PX4_ROLL[3] * u[3]) * 0.5
    tp = (PX4_PITCH[0] * u[0] + PX4_PITCH[1] * u[1] + PX4_PITCH[2] * u[2] + PX4_PITCH[3] * u[3]) * 0.5
    ty = (u[0] + u[1] - u[2] - u[3]) * 0.25
    return c, (tr, tp, ty)


def _desaturated(u: Quad, ty: Any, airmode: int, xp: Any) -> Quad:
    """PX4's desaturation by priority (MC_AIRMODE) of the roll/pitch mix u with the yaw torque ty, clipped."""
    if airmode == 0:
        u = _desaturate(u, PX4_THRUST, xp, lower_only=True)
        u = _desaturate(u, PX4_ROLL, xp)
        u = _desaturate(u, PX4_PITCH, xp)
        u = _mix_yaw(u, ty, xp)
    elif airmode == 1:
        u = _desaturate(u, PX4_THRUST, xp)
        u = _mix_yaw(u, ty, xp)
    elif airmode == 2:
        u = _moved(u, ty, PX4_YAW, xp)
        u = _desaturate(u, PX4_THRUST, xp)
        u = _desaturate(u, PX4_YAW, xp)
    else:
        raise ValueError(f"MC_AIRMODE must be 0, 1 or 2, got {airmode!r}")
    return per_motor(lambda ui: xp.minimum(xp.maximum(ui, 0.0), 1.0), xp, u)  # the clip, a third of np.clip's cost


def px4_allocate_outputs(c: Any, torque: Vec3, airmode: int = 0, xp: Any = SCALAR, shortcut: bool = True
                         ) -> tuple[Quad, Vec3]:
    """`px4_allocate` with the outputs in the namespace's form (on arrays a (4, N) array: its rows the motors). On
    arrays with airmode 0 (`shortcut`), the vehicles whose every output is inside [0, 1] before and after yaw is
    mixed in take the plain mix: there every desaturation gain is an exact 0 (u + 0 v = u) and the clip the
    identity, so the mix is the result, its bits; the passes run on the others only, as one (4, M) stack
    (saturated vehicles are few: a fraction of a fleet), or on floats for one or two (`SCALAR_BELOW`). On floats
    the same shortcut for outputs in (0, 1] (the generic path's every rate-loop step skips ten passes)."""
    tr, tp, ty = torque
    pre = _roll_pitch_mix(c, tr, tp, xp)
    if not (shortcut and airmode == 0):
        u = _desaturated(pre, ty, airmode, xp)
    elif xp is SCALAR:  # one vehicle: the same shortcut, every output in (0, 1] (a -0.0 would come back +0.0)
        u = _moved(pre, ty, PX4_YAW, xp)
        p0, p1, p2, p3 = pre
        u0, u1, u2, u3 = u
        if not (0.0 < p0 <= 1.0 and 0.0 < p1 <= 1.0 and 0.0 < p2 <= 1.0 and 0.0 < p3 <= 1.0 and 0.0 < u0 <= 1.0
                and 0.0 < u1 <= 1.0 and 0.0 < u2 <= 1.0 and 0.0 < u3 <= 1.0):
            u = _desaturated(pre, ty, 0, xp)
    else:
        both = xp.concatenate((pre, _moved(pre, ty, PX4_YAW, xp)))  # the mix before and after yaw: (8, N)
        ok = (both.min(axis=0) >= 0.0) & (both.max(axis=0) <= 1.0)
        u = both[4:]
        if not ok.all():
            bad = xp.flatnonzero(~ok)
            ty_bad = xp.broadcast_to(ty, ok.shape)[bad]
            if bad.size <= SCALAR_BELOW:  # one or two: the same passes on floats, cheaper than numpy's calls
                for i, ty_i in zip(bad.tolist(), ty_bad.tolist()):
                    u[:, i] = _desaturated(tuple(pre[:, i].tolist()), ty_i, 0, SCALAR)
            else:
                u[:, bad] = _desaturated(pre[:, bad], ty_bad, 0, xp)
    _, (ar, ap, ay) = px4_allocated(u)
    return u, (tr - ar, tp - ap, ty - ay)


def px4_allocate(c: Any, torque: Vec3, airmode: int = 0, xp: Any = SCALAR, shortcut: bool = True
                 ) -> tuple[Quad, Vec3]:
    """PX4's X-quad allocation of a collective c in [0, 1] and normalized torques: (outputs in [0, 1] = relative
    thrusts, unallocated torque = commanded - delivered, per axis). `airmode` is MC_AIRMODE (0, 1, 2); with
    airmode 0 the unsaturated vehicles skip the desaturation passes that change nothing of theirs (`shortcut`).
    On arrays the outputs are a tuple of four arrays (the rows of one (4, N) array)."""
    u, unallocated = px4_allocate_outputs(c, torque, airmode, xp, shortcut)
    return as_given(u, (), xp), unallocated


def saturation(unallocated: Vec3, xp: Any = SCALAR) -> tuple[Vec3, Vec3]:
    """(positive, negative) saturation per axis from the unallocated torque, as MulticopterRateControl reads
    control_allocator_status: more (less) torque was asked than delivered by more than FLT_EPSILON (on arrays the
    three axes in one call each: (3, N) arrays)."""
    return (per_motor(lambda u: u > FLT_EPSILON, xp, unallocated),
            per_motor(lambda u: u < -FLT_EPSILON, xp, unallocated))


# ------------------------------------------------------------------ PX4 thrust model
def px4_command_to_thrust(s: Any, thr_mdl_fac: float, xp: Any = SCALAR) -> Any:
    """PX4's thrust model: relative thrust f s^2 + (1 - f) s of a motor command s (odd for reversible motors)."""
    return thr_mdl_fac * s * xp.abs(s) + (1.0 - thr_mdl_fac) * s


def px4_thrust_to_command(u: Any, thr_mdl_fac: float, xp: Any = SCALAR) -> Any:
    """The motor command giving relative thrust u (FunctionMotors::updateValues): u itself for f = 0 (or f outside
    (0, 1], as PX4), else the positive root of f s^2 + (1 - f) s = |u|, with u's sign."""
    if not 0.0 < thr_mdl_fac <= 1.0:
        return u
    a, b = thr_mdl_fac, 1.0 - thr_mdl_fac
    m = xp.abs(u)
    den = b + xp.sqrt(b * b + 4.0 * a * m)
    mag = xp.where(den > 0.0, 2.0 * m / xp.where(den > 0.0, den, 1.0), 0.0)
    return xp.where(u < 0.0, -mag, mag)


# ------------------------------------------------------------------ ArduCopter mixer and linearization
def ap_thrust_to_actuator(thrust: Any, expo: float = 0.65, spin_min: float = 0.15, spin_max: float = 0.95,
                          xp: Any = SCALAR) -> Any:
    """Thrust_Linearization::thrust_to_actuator: spin_min + (spin_max - spin_min) r(thrust), r the root of
    (1 - e) r + e r^2 = thrust (apply_thrust_curve_and_volt_scaling, lift_max 1, no battery scaling)."""
    t = xp.clip(thrust, 0.0, 1.0)
    e = min(max(expo, -1.0), 1.0)
    if e == 0.0:
        r = t
    else:
        r = ((e - 1.0) + xp.sqrt(xp.maximum((1.0 - e) * (1.0 - e) + 4.0 * e * t, 0.0))) / (2.0 * e)
        r = xp.clip(r, 0.0, 1.0)
    return spin_min + (spin_max - spin_min) * r


def ap_actuator_to_thrust(actuator: Any, expo: float = 0.65, spin_min: float = 0.15, spin_max: float = 0.95,
                          xp: Any = SCALAR) -> Any:
    """Thrust_Linearization::actuator_to_thrust, the inverse: (1 - e) r + e r^2 of r = the actuator's place in
    [spin_min, spin_max] (remove_thrust_curve_and_volt_scaling), clipped to [0, 1]."""
    r = (actuator - spin_min) / (spin_max - spin_min)
    e = min(max(expo, -1.0), 1.0)
    if e == 0.0:
        return xp.clip(r, 0.0, 1.0)
    t = r * (2.0 * e) - (e - 1.0)
    t = t * t - (1.0 - e) * (1.0 - e)
    t = t / (4.0 * e)
    return xp.clip(t, 0.0, 1.0)


def ap_throttle_avg_max(throttle: Any, throttle_hover: float, rpy_mix: float, xp: Any = SCALAR) -> Any:
    """AC_AttitudeControl_Multi::get_throttle_avg_max: the most average throttle the mixer may use to make room for
    attitude control, max(t, t (1 - mix) + hover mix) (ATC_THR_MIX_MAX 0.5 in flight)."""
    t = xp.clip(throttle, 0.0, 1.0)
    return xp.maximum(t, t * max(0.0, 1.0 - rpy_mix) + throttle_hover * rpy_mix)


def ap_mix(roll: Any, pitch: Any, yaw: Any, throttle: Any, throttle_avg_max: Any, yaw_headroom: int = 200,
           xp: Any = SCALAR) -> tuple[Quad, tuple[Any, Any, Any, Any, Any]]:
    """AP_MotorsMatrix::output_armed_stabilizing for a quad X (no thrust boost, no lost motor, compensation gain
    1, throttle_thrust_max 1): (motor thrusts in [0, 1], (limit roll, pitch, yaw, throttle_lower,
    throttle_upper)). Inputs are the rate controllers' outputs plus their feedforward, and the throttle."""
    thr_lower = throttle <= 0.0
    thr = xp.maximum(throttle, 0.0)
    thr_upper = thr >= 1.0
    thr = xp.minimum(thr, 1.0)
    avg_max = xp.minimum(xp.maximum(throttle_avg_max, thr), 1.0)

    rp = [roll * rf + pitch * pf for rf, pf in zip(AP_ROLL, AP_PITCH)]
    rp_low: Any = 1.0
    rp_high: Any = -1.0
    for v in rp:
        rp_low, rp_high = xp.minimum(rp_low, v), xp.maximum(rp_high, v)
    lim_rp = (rp_high - rp_low > 1.0) | (avg_max < -rp_low)

    best = xp.minimum(0.5, avg_max)
    yaw_allowed = xp.maximum(xp.minimum(best + rp_low, 1.0 - (best + rp_high)), yaw_headroom * 0.001)
    lim_yaw = xp.abs(yaw) > yaw_allowed
    yaw_c = xp.where(lim_yaw, xp.clip(yaw, -yaw_allowed, yaw_allowed), yaw)

    rpy = [v + yaw_c * yf for v, yf in zip(rp, AP_YAW)]
    rpy_low: Any = 1.0
    rpy_high: Any = -1.0
    for v in rpy:
        rpy_low, rpy_high = xp.minimum(rpy_low, v), xp.maximum(rpy_high, v)
    spread = rpy_high - rpy_low
    scale = xp.where(spread > 1.0, 1.0 / xp.where(spread > 1.0, spread, 1.0), 1.0)
    low_safe = xp.where(rpy_low < 0.0, rpy_low, -1.0)
    scale = xp.where(avg_max + rpy_low < 0.0, xp.minimum(scale, -avg_max / low_safe), scale)

    rpy_high = rpy_high * scale
    rpy_low = rpy_low * scale
    best = -rpy_low
    thr_adj = thr - best
    scaled = scale < 1.0
    room = 1.0 - (best + rpy_high)
    lim_rp = lim_rp | scaled
    lim_yaw = lim_yaw | scaled
    thr_upper = thr_upper | (scaled & (thr_adj > 0.0)) | ((scale >= 1.0) & (thr_adj >= 0.0) & (thr_adj > room))
    thr_adj = xp.where(scaled | (thr_adj < 0.0), 0.0, xp.minimum(thr_adj, room))
    base = best + thr_adj
    out = [base + scale * v for v in rpy]
    return (out[0], out[1], out[2], out[3]), (lim_rp, lim_rp, lim_yaw, thr_lower, thr_upper)
