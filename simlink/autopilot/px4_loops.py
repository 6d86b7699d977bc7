"""PX4's multicopter inner loops below an attitude + thrust setpoint: the attitude controller (mc_att_control's
AttitudeControl), the gyro filtering (vehicle_angular_velocity), the rate controller (mc_rate_control's
RateControl) and the chain down to the motor commands. Pure: time comes in as dt, state goes in and comes back
as small frozen dataclasses; no clock, no I/O.

Every function is written once against the array namespace `xp` (companion.control.arrays): Python floats for one
vehicle (`xp = SCALAR`, the default), numpy arrays of N vehicles (`xp = numpy`, the fleet engine), with no loop
over vehicles. A 3-vector is a tuple of three floats or arrays (roll, pitch, yaw axes), a quaternion a tuple
(w, x, y, z), four motors a tuple of four. On arrays the gyro filters and the rate law compute the three axes
at once, the motors' four at once (one numpy call each, not three or four: numpy's cost is per call at a fleet's
sizes): the law of one axis is written once and applied to each axis's floats, or to (3, N) / (4, N) stacks
(simlink.physics.motors `per_motor`, `stacked`). Parameters (`Px4Params`, dt) are scalars shared by the vehicles;
coefficients that depend on them alone are computed with `math`. The rate loop and the filters use + - * / sqrt
min max and selections only, so a numpy call gives the scalar call's bits; the attitude controller also needs
acos/asin/sin/cos per vehicle (numpy's may differ from libm's in the last bit).

Frames: PX4's, a quaternion rotates body (FRD) vectors into the world (NED) frame; body rates and torques FRD. The
laws are frame-covariant (any right-handed world/body pair with the thrust along body -z works), but the plant
must hand them PX4's frames: the paper's NWU/FLU frames are a 180 deg rotation about x away
(companion.frames.euler_nwu_to_ned, simlink.physics.motors.frd_to_flu).

Sources (PX4-Autopilot: AttitudeControl.cpp, rate_control.cpp, MulticopterRateControl.cpp,
vehicle_angular_velocity.cpp, LowPassFilter2p.hpp, AlphaFilter.hpp):
- attitude: reduced attitude first (the shortest rotation of the thrust axis), the yaw part blended in with
  MC_YAW_WEIGHT (the yaw gain divided by the weight so the effective yaw gain stays MC_YAW_P), the error
  2 imag(canonical(q^-1 q_d)) (sin(a/2)-scaled), times the gains (MC_ROLL_P/PITCH_P/YAW_P 6.5/6.5/2.8), plus the
  yaw-rate feedforward about world z, clamped per axis to MC_*RATE_MAX 220/220/200 deg/s. A degenerate reduced
  attitude (thrust axes opposite) falls back to the full attitude, as PX4 does for the axis-aligned case (PX4's
  Quaternion(v1, v2) picks an arbitrary perpendicular axis first; for opposite tilted axes the two can differ);
- gyro: a 2-pole Butterworth low-pass (PX4's LowPassFilter2p) at IMU_GYRO_CUTOFF 30 Hz for P and I; the angular
  acceleration, the difference of successive raw samples times the sample rate, through its own 2-pole low-pass
  at IMU_DGYRO_CUTOFF 20 Hz for D;
- rate PID per axis: tau = P e + I - D w_dot + FF w_sp, gains K times MC_*RATE_P/I/D (FF not scaled), e = w_sp - w,
  D on the measured (filtered) angular acceleration, output a normalized torque; the integrator (computed after the
  output, as PX4) uses an error clipped at zero on an axis the allocator reports saturated that way, PX4's I-factor
  max(0, 1 - (e / 400 deg/s)^2), forward Euler, clamp +-MC_*R_INT_LIM 0.3, frozen while landed; the yaw torque
  through the first-order MC_YAW_TQ_CUTOFF 2 Hz low-pass (AlphaFilter, alpha = dt / (dt + 1/(2 pi fc)));
- allocation and thrust model: simlink.autopilot.allocation (px4_allocate, px4_thrust_to_command).

Rates (this module takes dt; the plant's schedule decides). PX4 runs the rate loop on every gyro sample,
IMU_GYRO_RATEMAX 400 Hz by default, and the attitude loop on every attitude estimate, IMU_INTEG_RATE 200 Hz, a
2:1 ratio; the gz x500 runs its IMU at 250 Hz. At the simulator's 1 kHz physics step 400 Hz is not a whole number
of steps (2.5), and an uneven 2/3 ms schedule would put a +-20 % ripple on the differentiated gyro (PX4
multiplies by the nominal sample rate). Chosen: **rate loop 500 Hz (every 2nd physics step), attitude loop
250 Hz (every 4th)**, the nearest whole divisors of 1 kHz to PX4's defaults, keeping their 2:1 ratio (and the
attitude loop at gz SITL's 250 Hz); filters and the derivative are designed at the rate loop's rate. A 1 ms
faster rate loop than 400 Hz shortens its sample-and-hold delay by 0.25 ms; the attitude loop's dynamics (time
constant 1/6.5 = 154 ms) do not see the difference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import cached_property, lru_cache
from typing import Any

from companion.control.arrays import SCALAR
from simlink.autopilot.allocation import Quad, px4_allocate_outputs, px4_thrust_to_command, saturation
from simlink.physics.motors import as_given, per_motor, stacked

Vec3 = tuple[Any, Any, Any]
Quat = tuple[Any, Any, Any, Any]

FLT_EPSILON = 1.1920929e-07
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
RATE_LOOP_HZ = 500.0  # chosen schedule at the 1 kHz physics step (module docstring)
ATTITUDE_LOOP_HZ = 250.0
I_FACTOR_RATE_RADPS = math.radians(400.0)


@dataclass(frozen=True)
class Px4Params:
    """PX4's parameters of these loops, named as PX4 names them, with PX4's defaults (mc_att_control_params,
    mc_rate_control_params.yaml, imu_gyro_parameters.c, motor_params.yaml, mpc_*). MPC_THR_HOVER is PX4's generic
    0.5; an airframe sets its own (`os4_params`), as 4001_gz_x500 sets 0.60."""

    MC_ROLL_P: float = 6.5
    MC_PITCH_P: float = 6.5
    MC_YAW_P: float = 2.8
    MC_YAW_WEIGHT: float = 0.4
    MC_ROLLRATE_MAX: float = 220.0  # deg/s
    MC_PITCHRATE_MAX: float = 220.0
    MC_YAWRATE_MAX: float = 200.0
    MC_ROLLRATE_P: float = 0.15
    MC_ROLLRATE_I: float = 0.2
    MC_ROLLRATE_D: float = 0.003
    MC_ROLLRATE_FF: float = 0.0
    MC_ROLLRATE_K: float = 1.0
    MC_PITCHRATE_P: float = 0.15
    MC_PITCHRATE_I: float = 0.2
    MC_PITCHRATE_D: float = 0.003
    MC_PITCHRATE_FF: float = 0.0
    MC_PITCHRATE_K: float = 1.0
    MC_YAWRATE_P: float = 0.2
    MC_YAWRATE_I: float = 0.1
    MC_YAWRATE_D: float = 0.0
    MC_YAWRATE_FF: float = 0.0
    MC_YAWRATE_K: float = 1.0
    MC_RR_INT_LIM: float = 0.3
    MC_PR_INT_LIM: float = 0.3
    MC_YR_INT_LIM: float = 0.3
    MC_YAW_TQ_CUTOFF: float = 2.0  # Hz, 0 = off
    MC_AIRMODE: int = 0
    IMU_GYRO_CUTOFF: float = 30.0  # Hz
    IMU_DGYRO_CUTOFF: float = 20.0  # Hz
    MPC_THR_HOVER: float = 0.5
    THR_MDL_FAC: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v):
                raise ValueError(f"{f.name} must be finite, got {v!r}")
        if self.MC_AIRMODE not in (0, 1, 2):
            raise ValueError(f"MC_AIRMODE must be 0, 1 or 2, got {self.MC_AIRMODE!r}")
        if not 0.0 <= self.THR_MDL_FAC <= 1.0:
            raise ValueError(f"THR_MDL_FAC must be in [0, 1], got {self.THR_MDL_FAC!r}")

    @cached_property
    def _rate_gains(self) -> tuple[tuple[float, ...], ...]:
        """The rate law's gains per axis (roll, pitch, yaw) as six triples: K P, K D, FF, K I, the integrator's
        limit and its negative; computed once per parameter set (frozen: a PARAM_SET makes a new set), as
        ApParams keeps its own."""
        axes = ((self.MC_ROLLRATE_P, self.MC_ROLLRATE_I, self.MC_ROLLRATE_D, self.MC_ROLLRATE_FF, self.MC_ROLLRATE_K,
                 self.MC_RR_INT_LIM),
                (self.MC_PITCHRATE_P, self.MC_PITCHRATE_I, self.MC_PITCHRATE_D, self.MC_PITCHRATE_FF,
                 self.MC_PITCHRATE_K, self.MC_PR_INT_LIM),
                (self.MC_YAWRATE_P, self.MC_YAWRATE_I, self.MC_YAWRATE_D, self.MC_YAWRATE_FF, self.MC_YAWRATE_K,
                 self.MC_YR_INT_LIM))
        return tuple(zip(*((k * kp, k * kd, kff, k * ki, lim, -lim) for kp, ki, kd, kff, k, lim in axes)))


def os4_params(hover: float = 0.65) -> Px4Params:
    """PX4's defaults with the paper's OS4 airframe's hover thrust (simlink.physics.motors.hover_command of the
    default rotors: 0.653 with THR_MDL_FAC 0), as an airframe file would set MPC_THR_HOVER."""
    return Px4Params(MPC_THR_HOVER=hover)


def px4_param_table(p: Px4Params) -> dict[str, tuple[float, int]]:
    """name -> (value, MAV_PARAM_TYPE) for a PARAM_* protocol: INT32 for PX4's integer parameters, REAL32 else."""
    return {f.name: (float(getattr(p, f.name)), MAV_PARAM_TYPE_INT32 if f.type in (int, "int")
                     else MAV_PARAM_TYPE_REAL32) for f in fields(p)}


def _clip(x: Any, lo: float, hi: float, xp: Any) -> Any:
    """x clipped to [lo, hi] as minimum(maximum(x, lo), hi): on floats the bits of `xp.clip` (NaN and a signed zero
    kept as it keeps them), on arrays two ufunc calls, a third of np.clip's cost (its Python wrapper)."""
    return xp.minimum(xp.maximum(x, lo), hi)


# ------------------------------------------------------------------ quaternions (w, x, y, z), Hamilton
def q_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def q_conj(q: Quat) -> Quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return q[0], -q[1], -q[2], -q[3]


def q_normalized(q: Quat, xp: Any = SCALAR) -> Quat:
    """q / |q|."""
    n = xp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q[0] / n, q[1] / n, q[2] / n, q[3] / n


def q_canonical(q: Quat, xp: Any = SCALAR) -> Quat:
    """PX4's canonical(): q times the sign of its first component larger than FLT_EPSILON in magnitude (+1 if
    none is): that component picked, then its sign (below -FLT_EPSILON: negative, as it is larger in magnitude)."""
    w, x, y, z = q
    lead = xp.where(xp.abs(w) > FLT_EPSILON, w,
                    xp.where(xp.abs(x) > FLT_EPSILON, x, xp.where(xp.abs(y) > FLT_EPSILON, y, z)))
    s = xp.where(lead < -FLT_EPSILON, -1.0, 1.0)
    return w * s, x * s, y * s, z * s


def q_dcm_z(q: Quat) -> Vec3:
    """Third column of the rotation matrix: the body z axis in the world frame (PX4's dcm_z)."""
    a, b, c, d = q
    return 2.0 * (a * c + b * d), 2.0 * (c * d - a * b), a * a - b * b - c * c + d * d


def q_rotate(q: Quat, v: Vec3) -> Vec3:
    """v rotated by q (q v q*): a body vector in the world frame for an attitude q."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_v x v); v' = v + w t + q_v x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def q_integrate(q: Quat, rate: Vec3, dt_s: float, xp: Any = SCALAR) -> Quat:
    """q after turning at the constant body rate `rate` for dt_s: q exp(rate dt / 2) (exact for a held rate)."""
    wx, wy, wz = rate
    n = xp.sqrt(wx * wx + wy * wy + wz * wz)
    h = 0.5 * dt_s * n
    k = xp.where(n > 0.0, xp.sin(h) / xp.where(n > 0.0, n, 1.0), 0.5 * dt_s)
    return q_normalized(q_mul(q, (xp.cos(h), wx * k, wy * k, wz * k)), xp)


# ------------------------------------------------------------------ attitude controller
def px4_attitude_setpoint(q_sp: Quat, xp: Any = SCALAR) -> tuple[Quat, Vec3, Any]:
    """What `px4_attitude` uses of the setpoint alone: (q_sp normalized, its thrust axis dcm_z, that axis's squared
    norm), computed once when one setpoint is flown over many attitude steps (the fleet's control period)."""
    qd = q_normalized(q_sp, xp)
    dx, dy, dz = q_dcm_z(qd)
    return qd, (dx, dy, dz), dx * dx + dy * dy + dz * dz


def px4_attitude(p: Px4Params, q: Quat, q_sp: Quat, yawspeed_sp: Any = 0.0, xp: Any = SCALAR,
                 setpoint: tuple[Quat, Vec3, Any] | None = None) -> Vec3:
    """AttitudeControl::update: the body rate setpoint [rad/s] (FRD) tracking attitude q_sp from attitude q, with
    the yaw-rate feedforward `yawspeed_sp` about world z [rad/s] (0 without one; PX4 skips a NaN). `setpoint`:
    `px4_attitude_setpoint(q_sp)` if the caller keeps it (the same numbers)."""
    w_yaw = min(max(p.MC_YAW_WEIGHT, 0.0), 1.0)
    k_yaw = p.MC_YAW_P / w_yaw if w_yaw > 1e-4 else p.MC_YAW_P
    qd, (dx, dy, dz), dd = px4_attitude_setpoint(q_sp, xp) if setpoint is None else setpoint
    # reduced attitude: the shortest rotation from the current to the desired thrust axis, applied to q
    ex, ey, ez = q_dcm_z(q)
    cx, cy, cz = ey * dz - ez * dy, ez * dx - ex * dz, ex * dy - ey * dx
    rw = ex * dx + ey * dy + ez * dz + xp.sqrt((ex * ex + ey * ey + ez * ez) * dd)
    n = xp.sqrt(rw * rw + cx * cx + cy * cy + cz * cz)
    ok = n > 1e-6
    n_safe = xp.where(ok, n, 1.0)
    red = (rw / n_safe, cx / n_safe, cy / n_safe, cz / n_safe)
    ok = ok & (xp.abs(red[1]) <= 1.0 - 1e-5) & (xp.abs(red[2]) <= 1.0 - 1e-5)
    red = q_mul(red, q)
    red = (xp.where(ok, red[0], qd[0]), xp.where(ok, red[1], qd[1]), xp.where(ok, red[2], qd[2]),
           xp.where(ok, red[3], qd[3]))
    # blend the yaw part in with the yaw weight
    mix = q_canonical(q_mul(q_conj(red), qd), xp)
    m0 = _clip(mix[0], -1.0, 1.0, xp)
    m3 = _clip(mix[3], -1.0, 1.0, xp)
    qd = q_mul(red, (xp.cos(w_yaw * xp.arccos(m0)), 0.0, 0.0, xp.sin(w_yaw * xp.arcsin(m3))))
    # error and proportional law
    qe = q_canonical(q_mul(q_conj(q), qd), xp)
    rx, ry, rz = 2.0 * qe[1] * p.MC_ROLL_P, 2.0 * qe[2] * p.MC_PITCH_P, 2.0 * qe[3] * k_yaw
    # yaw-rate feedforward: world z expressed in the body frame, times the yaw rate
    zx, zy, zz = q_dcm_z(q_conj(q))
    rx, ry, rz = rx + zx * yawspeed_sp, ry + zy * yawspeed_sp, rz + zz * yawspeed_sp
    lr, lp, ly = math.radians(p.MC_ROLLRATE_MAX), math.radians(p.MC_PITCHRATE_MAX), math.radians(p.MC_YAWRATE_MAX)
    return _clip(rx, -lr, lr, xp), _clip(ry, -lp, lp, xp), _clip(rz, -ly, ly, xp)


# ------------------------------------------------------------------ filters
@dataclass(frozen=True)
class Biquad:
    """Coefficients of a 2-pole Butterworth low-pass in direct form II (PX4's LowPassFilter2p, ArduPilot's
    DigitalBiquadFilter: the same design); the identity when disabled."""

    b0: float
    b1: float
    b2: float
    a1: float
    a2: float


@lru_cache(maxsize=64)
def biquad_lowpass(sample_hz: float, cutoff_hz: float) -> Biquad:
    """LowPassFilter2p::set_cutoff_frequency; disabled (the identity) for a cutoff <= 0 or >= half the rate."""
    if sample_hz <= 0.0 or cutoff_hz <= 0.0 or cutoff_hz >= sample_hz / 2.0:
        return Biquad(1.0, 0.0, 0.0, 0.0, 0.0)
    fr = sample_hz / cutoff_hz
    ohm = math.tan(math.pi / fr)
    k = 2.0 * math.cos(math.pi / 4.0) * ohm
    c = 1.0 + k + ohm * ohm
    b0 = ohm * ohm / c
    return Biquad(b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - k + ohm * ohm) / c)


def biquad_reset(f: Biquad, x: Any) -> tuple[Any, Any]:
    """Delay elements (d1, d2) of the steady state at input x (LowPassFilter2p::reset)."""
    d = x / (f.b0 + f.b1 + f.b2)
    return d, d


def biquad_apply(f: Biquad, state: tuple[Any, Any], x: Any) -> tuple[tuple[Any, Any], Any]:
    """One sample through the filter: (new delay elements, output)."""
    d1, d2 = state
    d0 = x - d1 * f.a1 - d2 * f.a2
    return (d0, d1), d0 * f.b0 + d1 * f.b1 + d2 * f.b2


# ------------------------------------------------------------------ gyro pipeline
@dataclass(frozen=True)
class Px4GyroState:
    """vehicle_angular_velocity's state per axis: the rate and acceleration low-passes, the last raw sample."""

    rate_lpf: tuple[tuple[Any, Any], tuple[Any, Any], tuple[Any, Any]]
    accel_lpf: tuple[tuple[Any, Any], tuple[Any, Any], tuple[Any, Any]]
    prev: Vec3


def _gyro_filters(p: Px4Params, dt_s: float) -> tuple[Biquad, Biquad]:
    rate_hz = 1.0 / dt_s
    return biquad_lowpass(rate_hz, p.IMU_GYRO_CUTOFF), biquad_lowpass(rate_hz, p.IMU_DGYRO_CUTOFF)


def px4_gyro_init(p: Px4Params, gyro: Vec3, dt_s: float) -> Px4GyroState:
    """Filters reset to a first sample `gyro` (rate steady at it, angular acceleration zero), as PX4 resets them."""
    f_rate, f_acc = _gyro_filters(p, dt_s)
    return Px4GyroState(rate_lpf=(biquad_reset(f_rate, gyro[0]), biquad_reset(f_rate, gyro[1]),
                                  biquad_reset(f_rate, gyro[2])),
                        accel_lpf=(biquad_reset(f_acc, 0.0 * gyro[0]), biquad_reset(f_acc, 0.0 * gyro[1]),
                                   biquad_reset(f_acc, 0.0 * gyro[2])),
                        prev=gyro)


def _gyro_axis(f_rate: Biquad, f_acc: Biquad, rate_hz: float, rate_lpf: tuple[Any, Any], accel_lpf: tuple[Any, Any],
               g: Any, prev: Any) -> tuple[Any, ...]:
    """The filters of one axis (or of the three, stacked): (rate low-pass state, acceleration low-pass state,
    filtered rate, filtered angular acceleration)."""
    rl, rate = biquad_apply(f_rate, rate_lpf, g)
    al, acc = biquad_apply(f_acc, accel_lpf, (g - prev) * rate_hz)
    return rl, al, rate, acc


def px4_gyro_step(p: Px4Params, s: Px4GyroState, gyro: Vec3, dt_s: float, xp: Any = SCALAR
                  ) -> tuple[Px4GyroState, Vec3, Vec3]:
    """One raw gyro sample [rad/s] (FRD) -> (state, filtered rate for P and I, filtered angular acceleration for D).
    The filters of one axis are written once (`_gyro_axis`): on floats for each axis in turn; on arrays once for
    the three axes, the state's leaves as a (3, 2, N) array per filter and (3, N) arrays (tuples of rows are
    stacked; the result is stacked: its rows the axes)."""
    f_rate, f_acc = _gyro_filters(p, dt_s)
    rate_hz = 1.0 / dt_s
    if xp is SCALAR:  # the three axes in turn, called by hand (no map, zip or tuples of tuples per sample)
        rl, al, prev = s.rate_lpf, s.accel_lpf, s.prev
        r0, a0, f0, c0 = _gyro_axis(f_rate, f_acc, rate_hz, rl[0], al[0], gyro[0], prev[0])
        r1, a1, f1, c1 = _gyro_axis(f_rate, f_acc, rate_hz, rl[1], al[1], gyro[1], prev[1])
        r2, a2, f2, c2 = _gyro_axis(f_rate, f_acc, rate_hz, rl[2], al[2], gyro[2], prev[2])
        return Px4GyroState((r0, r1, r2), (a0, a1, a2), gyro), (f0, f1, f2), (c0, c1, c2)
    r, a, g, prev = (stacked(x, xp) for x in (s.rate_lpf, s.accel_lpf, gyro, s.prev))
    rl, al, rate, acc = _gyro_axis(f_rate, f_acc, rate_hz, (r[:, 0], r[:, 1]), (a[:, 0], a[:, 1]), g, prev)
    return Px4GyroState(xp.stack(rl, axis=1), xp.stack(al, axis=1), g), rate, acc


# ------------------------------------------------------------------ rate controller
@dataclass(frozen=True)
class Px4RateState:
    """RateControl's integrator per axis and the yaw torque low-pass's output."""

    integral: Vec3 = (0.0, 0.0, 0.0)
    yaw_torque: Any = 0.0


def _rate_axis(xp: Any, dt_s: float, landed: Any, sp: Any, r: Any, acc: Any, integ: Any, pos: Any, neg: Any, kp: Any,
               kd: Any, kff: Any, ki: Any, lim: Any, nlim: Any) -> tuple[Any, Any]:
    """The rate law of one axis (or of the three, stacked): (torque, integrator after the step)."""
    e = sp - r
    torque = kp * e + integ - kd * acc + kff * sp
    ei = xp.where(pos, xp.minimum(e, 0.0), e)
    ei = xp.where(neg, xp.maximum(ei, 0.0), ei)
    f = ei / I_FACTOR_RATE_RADPS
    i_factor = xp.maximum(0.0, 1.0 - f * f)
    new = _clip(integ + i_factor * ki * ei * dt_s, nlim, lim, xp)
    return torque, xp.where(landed, integ, new)


def px4_rate_step(p: Px4Params, s: Px4RateState, rate_sp: Vec3, rate: Vec3, accel: Vec3, dt_s: float,
                  sat_pos: Vec3 = (False, False, False), sat_neg: Vec3 = (False, False, False),
                  landed: Any = False, xp: Any = SCALAR) -> tuple[Px4RateState, Vec3]:
    """RateControl::update + the yaw torque low-pass: (state, normalized torque). `rate` and `accel` are the
    filtered gyro and angular acceleration (px4_gyro_step); sat_pos/neg the allocator's last report (saturation).
    The law of one axis is written once (`_rate_axis`): on floats for each axis in turn, on arrays once for the
    three axes ((3, N) stacks of the triples, the gains (3, 1) columns); the integrator comes back in the form it
    came (a (3, N) array or a tuple), the torque as a tuple."""
    kp, kd, kff, ki, lim, nlim = p._rate_gains
    if xp is SCALAR:  # the three axes in turn, called by hand (no map or zip per step)
        integ = s.integral
        t0, i0 = _rate_axis(xp, dt_s, landed, rate_sp[0], rate[0], accel[0], integ[0], sat_pos[0], sat_neg[0],
                            kp[0], kd[0], kff[0], ki[0], lim[0], nlim[0])
        t1, i1 = _rate_axis(xp, dt_s, landed, rate_sp[1], rate[1], accel[1], integ[1], sat_pos[1], sat_neg[1],
                            kp[1], kd[1], kff[1], ki[1], lim[1], nlim[1])
        t2, i2 = _rate_axis(xp, dt_s, landed, rate_sp[2], rate[2], accel[2], integ[2], sat_pos[2], sat_neg[2],
                            kp[2], kd[2], kff[2], ki[2], lim[2], nlim[2])
        torque: Any = (t0, t1, t2)
        integral: Any = (i0, i1, i2)
    else:
        torque, integral = _rate_axis(
            xp, dt_s, landed, *(stacked(x, xp) for x in (rate_sp, rate, accel, s.integral, sat_pos, sat_neg)),
            *(stacked(g, xp) for g in (kp, kd, kff, ki, lim, nlim)))
        integral = as_given(integral, s.integral, xp)
    y = s.yaw_torque
    if p.MC_YAW_TQ_CUTOFF > FLT_EPSILON:
        alpha = dt_s / (1.0 / (2.0 * math.pi * p.MC_YAW_TQ_CUTOFF) + dt_s)
        y = y + alpha * (torque[2] - y)
    else:
        y = torque[2] + 0.0 * y
    return Px4RateState(integral, y), (torque[0], torque[1], y)


def px4_motor_commands(p: Px4Params, thrust: Any, torque: Vec3, xp: Any = SCALAR) -> tuple[Quad, Vec3]:
    """Allocator + thrust model: the collective `thrust` in [0, 1] (SET_ATTITUDE_TARGET's, unchanged by PX4) and
    the normalized torque -> (motor commands s in [0, 1], unallocated torque for `saturation`). On arrays the
    commands are one (4, N) array, its rows the motors (simlink.physics.motors `per_motor`)."""
    u, unallocated = px4_allocate_outputs(_clip(thrust, 0.0, 1.0, xp), torque, p.MC_AIRMODE, xp)
    f = p.THR_MDL_FAC
    return per_motor(lambda ui: px4_thrust_to_command(ui, f, xp), xp, u), unallocated


__all__ = ["ATTITUDE_LOOP_HZ", "RATE_LOOP_HZ", "Biquad", "Px4GyroState", "Px4Params", "Px4RateState",
           "biquad_apply", "biquad_lowpass", "biquad_reset", "os4_params", "px4_attitude", "px4_attitude_setpoint",
           "px4_gyro_init", "px4_gyro_step", "px4_motor_commands", "px4_param_table", "px4_rate_step", "q_canonical",
           "q_conj", "q_dcm_z", "q_integrate", "q_mul", "q_normalized", "q_rotate", "saturation"]
