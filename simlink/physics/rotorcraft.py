"""The rotorcraft below an autopilot's own inner loops: PX4's or ArduCopter's attitude and rate controllers, mixer
and thrust curve, and four rotors (simlink.physics.motors), driving the paper's rigid body (dynamics.py) through
its U1..U4. Pure: the plant's state and clock come in, nothing of I/O or time.

Per physics tick k (the global tick, so the schedules survive any control period; 1 kHz by default):
- PX4 (`Px4Rotorcraft`): every 4th tick (ATTITUDE_LOOP_HZ 250) the attitude controller turns the setpoint
  quaternion into a body-rate setpoint, held; every 2nd tick (RATE_LOOP_HZ 500) the gyro filters, the rate PID
  (with the saturation flags of the previous allocation), the allocator and the thrust model give the four motor
  commands, held; every tick the rotors' speeds at the start of the step give the wrench (x_quad_wrench, FRD ->
  the paper's FLU: U1 = thrust, U2 = tau_x / l, U3 = tau_y / l, U4 = tau_z) the RK4 step holds, then the speeds
  follow the held commands through the first-order lag (motor_step, exact for the held command).
- ArduCopter (`ApRotorcraft`): every 2nd tick (500 Hz) the gyro low-pass, the rate PIDs on the previous step's
  rate target and the mixer's previous limit flags, angle boost, the mixer (ap_mix with get_throttle_avg_max),
  the thrust linearization per motor, then input shaping and the angle controller for the next rate target (the
  desired attitude is the setpoint's, as mode_guided keeps it); every tick the wrench of the speeds at the start
  of the step, then ArduPilot SITL's motor: the commands slewed at `Rotors.slew_per_s`, the speed following the
  slewed command at once.

Frames: the loops work in PX4's and ArduPilot's (NED world, FRD body). The paper's state gives the attitude
quaternion through companion.frames (euler_nwu_to_ned, then quat_from_euler) and the gyro as its Euler rates in
FRD, (phi', -theta', -psi') (the model integrates Euler rates: body rates to first order).

The loops are the pure functions of simlink.autopilot.px4_loops, ardupilot_loops and allocation, called once per
tick by `step` (the generic path: every tick the vehicle does not fly a live setpoint, and the reference).
`Px4Rotorcraft.fly` is the OFFBOARD hot path, the same per-tick arithmetic inlined on local floats, equal to `step`
to rounding (tests/test_inner_loop_flights.py: 1e-12 over 1.2 s of random flight, measured 3e-15), to stay within
1.5x the ideal loop's cost: the setpoint quaternion normalized once per call; the attitude controller written in
the body frame (the error E = q^-1 q_sp, the desired thrust axis dcm_z(E), the reduced rotation (1 + d_z, -d_y,
d_x, 0) / n: PX4's reduced attitude and yaw blend, reassociated), with PX4's fallback (nearly opposite thrust
axes) through `px4_attitude`; the Butterworth outputs as b0 (d0 + 2 d1 + d2); the integrator's and the wrench's
constants folded; the unsaturated allocation (every output inside (AT_BOUND, 1 - AT_BOUND) before yaw is mixed in
and after it, compared as computed, airmode 0, linear thrust model: PX4's desaturation passes then add exact zeros)
without its passes, every other mix through `px4_motor_commands`. The choice of path is the same in the stack and
batch, so both fly the same bits (and either path gives the allocation's bits). `step` keeps the held commands'
rotor speeds between rate-loop steps (`_held_speeds`), as the fleet keeps its `w_cmd`.

State per vehicle: rotor speeds, held motor commands, held rate setpoint / rate target, saturation or limit flags,
the filters' and integrators' states; reset when the vehicle arms (`arm`): the rotors at the hover speed when the
crane lets go in the air (at idle on the ground), the filters at the current gyro. Counters for the metrics:
rate-loop steps and those with any motor at 0 or 1 (PX4: a motor command at a bound; ArduCopter: a motor thrust),
and `hover`, the true hover command of this plant (PX4: the collective; ArduCopter: MOT_THST_HOVER's throttle).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from companion.control.arrays import SCALAR
from companion.frames import euler_nwu_to_ned, quat_from_euler
from simlink.autopilot.allocation import (
    PX4_PITCH,
    ap_mix,
    ap_throttle_avg_max,
    ap_thrust_to_actuator,
    px4_thrust_to_command,
    saturation,
)
from simlink.autopilot.ardupilot_loops import (
    LOOP_HZ,
    ApParams,
    ApPidState,
    ap_attitude_init,
    ap_gyro_init,
    ap_gyro_step,
    ap_hover_thrust,
    ap_input_quaternion,
    ap_rate_step,
    ap_throttle_boosted,
)
from simlink.autopilot.px4_loops import (
    ATTITUDE_LOOP_HZ,
    FLT_EPSILON,
    I_FACTOR_RATE_RADPS,
    RATE_LOOP_HZ,
    Px4GyroState,
    Px4Params,
    Px4RateState,
    biquad_lowpass,
    px4_attitude,
    px4_gyro_init,
    px4_gyro_step,
    px4_motor_commands,
    px4_rate_step,
)
from simlink.physics import dynamics
from simlink.physics.attitude import _loss_tick
from simlink.physics.dynamics import PHI, PSI, THETA, Airframe, Model, P, Q, R, Z, _rk4
from simlink.physics.motors import (
    SQRT1_2,
    Rotors,
    command_for_omega,
    frd_to_flu,
    hover_command,
    hover_omega_radps,
    lag_coefficients,
    motor_any,
    motor_lag,
    motor_step,
    omega_command,
    per_motor,
    slew_step,
    x_quad_wrench,
)

if TYPE_CHECKING:
    from simlink.physics.plant import Plant

Inputs = tuple[float, float, float, float]
Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
Quad = tuple[float, float, float, float]
AT_BOUND = 1e-9  # a motor within this of 0 or 1 counts as saturated (the mixers' outputs land there to rounding)


# ------------------------------------------------------------------ the plant's side, per tick
def rotor_inputs(rotors: Rotors, arm_m: float, omega: Quad) -> Inputs:
    """U1..U4 of the paper's model from four rotor speeds: the X quad's wrench (FRD) in the FLU body frame, the
    roll and pitch torques over the arm (U2 = tau_x / l, U3 = tau_y / l, as eq 2 has them), the yaw torque as is."""
    thrust, tx, ty, tz = x_quad_wrench(rotors, arm_m, omega)
    fx, fy, fz = frd_to_flu((tx, ty, tz))
    return thrust, fx / arm_m, fy / arm_m, fz


def quat_ned(phi_rad: Any, theta_rad: Any, psi_rad: Any, xp: Any = SCALAR) -> Quat:
    """The attitude quaternion (FRD -> NED) of paper-frame Euler angles: companion.frames' quat_from_euler of
    euler_nwu_to_ned, written against `xp` in its order of operations (the same bits on floats)."""
    roll, pitch, yaw = euler_nwu_to_ned(phi_rad, theta_rad, psi_rad)
    cr, sr = xp.cos(roll * 0.5), xp.sin(roll * 0.5)
    cp, sp = xp.cos(pitch * 0.5), xp.sin(pitch * 0.5)
    cy, sy = xp.cos(yaw * 0.5), xp.sin(yaw * 0.5)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def attitude_ned(s: dynamics.State, xp: Any = SCALAR) -> Quat:
    """The attitude quaternion (FRD -> NED) of a paper-frame state (a tuple, or (12, N) rows)."""
    return quat_ned(s[PHI], s[THETA], s[PSI], xp)


def gyro_frd(s: dynamics.State) -> Vec3:
    """What the gyro reads, FRD: the model's Euler rates with y and z flipped (body rates to first order)."""
    return s[P], -s[Q], -s[R]


def saturated(motors: Quad, xp: Any = SCALAR) -> Any:
    """Any of four motor outputs in [0, 1] at a bound (a bool, or one per vehicle; on arrays the four at once)."""
    lo, hi = AT_BOUND, 1.0 - AT_BOUND
    return motor_any(per_motor(lambda m: (m <= lo) | (m >= hi), xp, motors))


# ------------------------------------------------------------------ one tick of each chain, against xp
def rotor_tick(rotors: Rotors, arm_m: float, omega: Quad, cmd: Quad, dt_s: float, xp: Any = SCALAR,
               w_cmd: Quad | None = None) -> tuple[Inputs, Quad]:
    """PX4's rotors over one physics tick: (U1..U4 of the speeds at the start of the step, the speeds after it
    through the first-order lag toward the held commands). `w_cmd`: the commands' speeds (`omega_command`) if the
    caller keeps them while the commands are held (the same numbers)."""
    inputs = rotor_inputs(rotors, arm_m, omega)
    if w_cmd is None:
        return inputs, motor_step(rotors, omega, cmd, dt_s, xp)
    return inputs, motor_lag(rotors, omega, w_cmd, dt_s, xp)


def px4_rate_tick(p: Px4Params, gyro: Px4GyroState, rates: Px4RateState, rate_sp: Vec3, s: dynamics.State,
                  thrust: Any, sat_pos: Any, sat_neg: Any, landed: Any, rate_dt: float, xp: Any = SCALAR
                  ) -> tuple[Px4GyroState, Px4RateState, Quad, Any, Any, Any]:
    """One rate-loop step of PX4's chain: gyro filters, rate PID (with the last allocation's saturation), the
    allocator and thrust model: (gyro, rates, motor commands, sat_pos, sat_neg, a motor at a bound)."""
    gyro, rate, acc = px4_gyro_step(p, gyro, gyro_frd(s), rate_dt, xp)
    rates, torque = px4_rate_step(p, rates, rate_sp, rate, acc, rate_dt, sat_pos, sat_neg, landed, xp)
    cmd, unallocated = px4_motor_commands(p, thrust, torque, xp)
    sat_pos, sat_neg = saturation(unallocated, xp)
    return gyro, rates, cmd, sat_pos, sat_neg, saturated(cmd, xp)


def ap_loop_tick(p: ApParams, gyro_state: Any, pid: ApPidState, target: Vec3, limit: Any, att: Any,
                 s: dynamics.State, q_sp: Quat, throttle: Any, boost: bool, hover: Any, thrust_angle: Any,
                 loop_dt: float, xp: Any = SCALAR) -> tuple[Any, ...]:
    """One 500 Hz step of ArduCopter's chain: gyro low-pass, rate PIDs on the last target, angle boost, mixer,
    thrust linearization, then input shaping and the angle controller for the next target: (gyro state, pid,
    actuator commands, limit flags, a motor thrust at a bound, attitude state, rate target, thrust angle)."""
    gyro_state, gyro = ap_gyro_step(p, gyro_state, gyro_frd(s), loop_dt)
    pid, out = ap_rate_step(p, pid, target, gyro, limit, loop_dt, xp)  # the rate loop first
    thr = xp.clip(throttle, 0.0, 1.0)
    if boost:
        thr_out = ap_throttle_boosted(p, thr, xp.cos(s[PHI]) * xp.cos(s[THETA]), thrust_angle, xp)
    else:
        thr_out = thr
    avg_max = ap_throttle_avg_max(xp.maximum(thr_out, thr), hover, p.ATC_THR_MIX_MAX, xp)
    thrusts, lims = ap_mix(out[0], out[1], out[2], thr_out, avg_max, p.MOT_YAW_HEADROOM, xp)
    cmd = tuple(ap_thrust_to_actuator(t, p.MOT_THST_EXPO, p.MOT_SPIN_MIN, p.MOT_SPIN_MAX, xp) for t in thrusts)
    att, _, target, thrust_angle = ap_input_quaternion(p, att, q_sp, (0.0, 0.0, 0.0), attitude_ned(s, xp), gyro[2],
                                                       loop_dt, xp)
    return gyro_state, pid, cmd, (lims[0], lims[1], lims[2]), saturated(thrusts, xp), att, target, thrust_angle


def ap_rotor_tick(rotors: Rotors, arm_m: float, omega: Quad, slewed: Quad, cmd: Quad, dt_s: float,
                  xp: Any = SCALAR) -> tuple[Inputs, Quad, Quad]:
    """ArduPilot SITL's rotors over one tick: (U1..U4 of the speeds at the start, the slewed commands, the
    speeds following them at once)."""
    inputs = rotor_inputs(rotors, arm_m, omega)
    slewed = slew_step(slewed, cmd, dt_s, rotors.slew_per_s, xp)
    return inputs, slewed, (omega_command(rotors, slewed[0], xp), omega_command(rotors, slewed[1], xp),
                            omega_command(rotors, slewed[2], xp), omega_command(rotors, slewed[3], xp))


def _arming_speed(rotors: Rotors, airframe: Airframe, landed: bool) -> float:
    """The rotor speed at arming: idle on the ground, the hover speed (within the range) in the air (the crane
    lets go of a vehicle whose rotors carry it)."""
    if landed:
        return rotors.omega_min_radps
    w = hover_omega_radps(rotors, airframe.mass_kg, airframe.g_mps2)
    return min(max(w, rotors.omega_min_radps), rotors.omega_max_radps)


# ------------------------------------------------------------------ PX4
class Px4Rotorcraft:
    """PX4's attitude and rate loops, allocator and thrust model, and the four rotors, of one vehicle.

    The loops' state is kept in two forms: the attributes (`omega`, `cmd`, `rate_sp`, `sat_pos`, `sat_neg`, `gyro`,
    `rates`, the counters), which `step` and every reader use, or after the fused loop one flat tuple of floats
    (`_hot`: what `fly` unpacks into locals and packs back, with no dataclass built per call), turned back into
    the attributes the first time anything reads them."""

    _STATE = ("_omega", "_cmd", "_rate_sp", "_sat_pos", "_sat_neg", "_gyro", "_rates", "_rate_steps",
              "_saturated_steps")

    def __init__(self, params: Px4Params, rotors: Rotors, airframe: Airframe, physics_rate_hz: float) -> None:
        self.dt = 1.0 / physics_rate_hz
        self.rate_every = max(1, round(physics_rate_hz / RATE_LOOP_HZ))
        self.att_every = max(1, round(physics_rate_hz / ATTITUDE_LOOP_HZ))
        self.rate_dt = self.rate_every * self.dt
        self.active = False  # armed and reset (`arm`); the personality resets it when it arms again
        self._hot: tuple[Any, ...] | None = None
        self.omega: Quad = (0.0, 0.0, 0.0, 0.0)
        self.cmd: Quad = (0.0, 0.0, 0.0, 0.0)  # motor commands, held between rate-loop steps
        self.rate_sp: Vec3 = (0.0, 0.0, 0.0)  # held between attitude-loop steps
        self.sat_pos: tuple[bool, bool, bool] = (False, False, False)
        self.sat_neg: tuple[bool, bool, bool] = (False, False, False)
        self.rates = Px4RateState()
        self.rate_steps = 0  # rate-loop steps flown, and those with a motor at 0 or 1 (the metrics' counters)
        self.saturated_steps = 0
        self.configure(params, rotors, airframe)
        self.gyro: Px4GyroState = px4_gyro_init(params, (0.0, 0.0, 0.0), self.rate_dt)

    def configure(self, params: Px4Params, rotors: Rotors, airframe: Airframe) -> None:
        """New parameters (a PARAM_SET, a new mass); the loops' state is kept."""
        self.p, self.rotors, self.airframe = params, rotors, airframe
        # the true hover command of this plant: the collective that holds the weight (what MPC_THR_HOVER should be)
        self.hover = hover_command(rotors, airframe.mass_kg, airframe.g_mps2, params.THR_MDL_FAC)
        self._fused = _px4_constants(params, rotors, airframe, self.dt, self.rate_dt)
        self._held: tuple[Quad, Quad] | None = None  # (motor commands, their speeds): `_held_speeds`

    def _held_speeds(self, cmd: Quad) -> Quad:
        """The speeds the motor commands `cmd` command (motor_step's omega_command per motor), kept while the same
        commands are held: the generic tick's rotors lag toward them every tick, they change at the rate loop's."""
        held = self._held
        if held is None or held[0] is not cmd:
            rotors = self.rotors
            held = self._held = (cmd, per_motor(lambda s: omega_command(rotors, s), SCALAR, cmd))
        return held[1]

    def _unpack(self) -> None:
        """The attributes from the fused loop's tuple."""
        h, self._hot = self._hot, None
        assert h is not None
        (w0, w1, w2, w3, m0, m1, m2, m3, rsx, rsy, rsz, spx, spy, spz, snx, sny, snz, r0a, r0b, r1a, r1b, r2a, r2b,
         c0a, c0b, c1a, c1b, c2a, c2b, pgx, pgy, pgz, ig0, ig1, ig2, ytq, n_rate, n_sat) = h
        self._omega, self._cmd, self._rate_sp = (w0, w1, w2, w3), (m0, m1, m2, m3), (rsx, rsy, rsz)
        self._sat_pos, self._sat_neg = (spx, spy, spz), (snx, sny, snz)
        self._gyro = Px4GyroState(((r0a, r0b), (r1a, r1b), (r2a, r2b)), ((c0a, c0b), (c1a, c1b), (c2a, c2b)),
                                  (pgx, pgy, pgz))
        self._rates = Px4RateState((ig0, ig1, ig2), ytq)
        self._rate_steps, self._saturated_steps = n_rate, n_sat

    def _packed(self) -> tuple[Any, ...]:
        """The fused loop's tuple of the state."""
        if self._hot is not None:
            return self._hot
        g, r = self.gyro, self.rates
        return (*self.omega, *self.cmd, *self.rate_sp, *self.sat_pos, *self.sat_neg, *g.rate_lpf[0], *g.rate_lpf[1],
                *g.rate_lpf[2], *g.accel_lpf[0], *g.accel_lpf[1], *g.accel_lpf[2], *g.prev, *r.integral,
                r.yaw_torque, self.rate_steps, self.saturated_steps)

    @property
    def counters(self) -> tuple[int, int]:
        """(rate-loop steps with a motor at 0 or 1, rate-loop steps), read without unpacking the fused state."""
        h = self._hot
        return (h[-1], h[-2]) if h is not None else (self._saturated_steps, self._rate_steps)

    def arm(self, plant: Plant) -> None:
        """Reset on arming: rotors at the arming speed, commands holding it, filters at the current gyro."""
        if self._hot is not None:
            self._unpack()
        w = _arming_speed(self.rotors, self.airframe, plant.landed)
        self.omega = (w, w, w, w)
        c = command_for_omega(self.rotors, w)
        self.cmd = (c, c, c, c)
        self.rate_sp = (0.0, 0.0, 0.0)
        self.sat_pos = self.sat_neg = (False, False, False)
        self.gyro = px4_gyro_init(self.p, gyro_frd(plant.state), self.rate_dt)
        self.rates = Px4RateState()
        self.active = True

    def step(self, plant: Plant, q_sp: Quat, thrust: float) -> Inputs:
        """One physics tick of the chain (the generic path, the reference of `fly`): the loops due at the plant's
        tick, then U1..U4 of the rotor speeds at the start of the step; the speeds advance over the step."""
        if self._hot is not None:
            self._unpack()
        p, s, tick = self.p, plant.state, plant.tick
        if tick % self.att_every == 0:
            self._rate_sp = px4_attitude(p, attitude_ned(s), q_sp)
        if tick % self.rate_every == 0:
            self._gyro, self._rates, self._cmd, self._sat_pos, self._sat_neg, sat = px4_rate_tick(
                p, self._gyro, self._rates, self._rate_sp, s, thrust, self._sat_pos, self._sat_neg, plant.landed,
                self.rate_dt)
            self._rate_steps += 1
            self._saturated_steps += sat
        inputs, self._omega = rotor_tick(self.rotors, self.airframe.arm_m, self._omega, self._cmd, self.dt, SCALAR,
                                         self._held_speeds(self._cmd))
        return inputs

    def fly(self, plant: Plant, q_sp: Quat, thrust: float, steps: int, last_setpoint_s: float,
            loss_timeout_s: float) -> int:
        """Up to `steps` fused OFFBOARD ticks (`step` inlined, then the plant's step); returns the ticks done.
        Stops before the tick where the offboard-loss failsafe would act and after touching the ground, as
        Plant.fly does (the caller's generic path takes both). None at an attitude schedule that is not a
        multiple of the rate loop's (a physics rate other than 1 kHz's multiples: the generic path flies it)."""
        if self.att_every % self.rate_every:
            return 0
        return _px4_fly(self, plant, q_sp, thrust, steps, last_setpoint_s, loss_timeout_s)


def _state_property(name: str) -> property:
    """An attribute of the loops' state, turned back from the fused loop's tuple when read after it."""
    def get(self: Px4Rotorcraft) -> Any:
        if self._hot is not None:
            self._unpack()
        return getattr(self, name)

    def put(self: Px4Rotorcraft, value: Any) -> None:
        if self._hot is not None:
            self._unpack()
        setattr(self, name, value)

    return property(get, put)


for _name in Px4Rotorcraft._STATE:
    setattr(Px4Rotorcraft, _name[1:], _state_property(_name))


def _px4_constants(p: Px4Params, rot: Rotors, af: Airframe, dt: float, rate_dt: float) -> tuple[Any, ...]:
    """What the fused loop needs of the parameters and the airframe's model (its a1..a5, b1..b3, 1/m, g, Omega_r:
    `Model(airframe)`, the plant's own), computed once per configuration, as one flat tuple."""
    f_rate = biquad_lowpass(1.0 / rate_dt, p.IMU_GYRO_CUTOFF)
    f_acc = biquad_lowpass(1.0 / rate_dt, p.IMU_DGYRO_CUTOFF)
    w_yaw = min(max(p.MC_YAW_WEIGHT, 0.0), 1.0)
    k_yaw = p.MC_YAW_P / w_yaw if w_yaw > 1e-4 else p.MC_YAW_P
    axes = ((p.MC_ROLLRATE_P, p.MC_ROLLRATE_I, p.MC_ROLLRATE_D, p.MC_ROLLRATE_FF, p.MC_ROLLRATE_K, p.MC_RR_INT_LIM),
            (p.MC_PITCHRATE_P, p.MC_PITCHRATE_I, p.MC_PITCHRATE_D, p.MC_PITCHRATE_FF, p.MC_PITCHRATE_K,
             p.MC_PR_INT_LIM),
            (p.MC_YAWRATE_P, p.MC_YAWRATE_I, p.MC_YAWRATE_D, p.MC_YAWRATE_FF, p.MC_YAWRATE_K, p.MC_YR_INT_LIM))
    gains = tuple(x for kp, ki, kd, kff, k, lim in axes for x in (k * kp, k * ki * rate_dt, k * kd, kff, lim))
    yaw_alpha = (rate_dt / (1.0 / (2.0 * math.pi * p.MC_YAW_TQ_CUTOFF) + rate_dt)
                 if p.MC_YAW_TQ_CUTOFF > FLT_EPSILON else 1.0)  # off: y + 1 (t - y), t to rounding
    a_up, a_down = lag_coefficients(rot, dt)
    butter = all(f.b1 == 2.0 * f.b0 and f.b2 == f.b0 for f in (f_rate, f_acc))
    ff = any(kff != 0.0 for _, _, _, kff, _, _ in axes)
    m = Model(af)
    k_t, k_m = rot.k_thrust, rot.k_moment
    return (f_rate.b0, f_rate.a1, f_rate.a2, f_acc.b0, f_acc.a1, f_acc.a2, butter, w_yaw, k_yaw, p.MC_ROLL_P,
            p.MC_PITCH_P, math.radians(p.MC_ROLLRATE_MAX), math.radians(p.MC_PITCHRATE_MAX),
            math.radians(p.MC_YAWRATE_MAX), *gains, ff, 1.0 / I_FACTOR_RATE_RADPS, yaw_alpha, a_up, a_down,
            1.0 - a_up, 1.0 - a_down, rot.omega_min_radps, rot.omega_max_radps - rot.omega_min_radps,
            p.MC_AIRMODE == 0 and p.THR_MDL_FAC == 0.0,
            # U1..U4 (rotor_inputs) of the squared speeds, times b1, b2, b3 and 1/m as the RK4 takes them
            m.b1 * k_t * SQRT1_2, -m.b2 * k_t * SQRT1_2, -m.b3 * k_m, k_t * m.inv_m,
            m.a1, m.a2, m.a3, m.a4, m.a5, m.omega_r, m.g, dt, rate_dt, 1.0 / rate_dt, PX4_PITCH[0])


def _px4_fly(ch: Px4Rotorcraft, plant: Plant, q_sp: Quat, thrust: float, steps: int, last_setpoint_s: float,
             loss_timeout_s: float) -> int:
    """`Px4Rotorcraft.step` and `Plant.step` inlined over up to `steps` ticks (see the module docstring)."""
    p = ch.p
    (rb0, ra1, ra2, ab0, aa1, aa2, butter, w_yaw, k_yaw, roll_p, pitch_p, lim_r, lim_p, lim_y,
     kp0, kidt0, kd0, kff0, il0, kp1, kidt1, kd1, kff1, il1, kp2, kidt2, kd2, kff2, il2, ff, inv_ifac, yaw_alpha,
     a_up, a_down, na_up, na_down, w_min, w_span, fast_mix, c_roll, c_pitch, c_yaw, c_f,
     a1, a2, a3, a4, a5, om, g, dt, rate_dt, rate_hz, sq2) = ch._fused
    dt_rate = rate_dt
    sqrt, cos, sin, acos, asin = math.sqrt, math.cos, math.sin, math.acos, math.asin
    eps = FLT_EPSILON
    rk4, iz = _rk4, Z
    lo_b, hi_b = AT_BOUND, 1.0 - AT_BOUND
    # the setpoint, normalized once (px4_attitude's first step, the same every tick)
    qw, qx, qy, qz = q_sp
    n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    dw, dx_, dy_, dz_ = qw / n, qx / n, qy / n, qz / n
    c_thr = 0.0 if thrust < 0.0 else 1.0 if thrust > 1.0 else thrust  # xp.clip(thrust, 0, 1)
    # the chain's state as locals; the derivative filter's delay elements per unit of the sample rate (the filter
    # then runs on the raw gyro difference, its output scaled by the rate: ab0_hz)
    (w0, w1, w2, w3, m0, m1, m2, m3, rsx, rsy, rsz, spx, spy, spz, snx, sny, snz, r0a, r0b, r1a, r1b, r2a, r2b,
     c0a, c0b, c1a, c1b, c2a, c2b, pgx, pgy, pgz, ig0, ig1, ig2, ytq, n_rate, n_sat) = ch._packed()
    if butter:  # (the general function of a filter switched off keeps them as they are)
        c0a, c0b, c1a, c1b = c0a * dt_rate, c0b * dt_rate, c1a * dt_rate, c1b * dt_rate
        c2a, c2b = c2a * dt_rate, c2b * dt_rate
    sat_any = spx or spy or spz or snx or sny or snz
    nil0, nil1, nil2 = -il0, -il1, -il2
    ab0_hz = ab0 * rate_hz
    dyaw = kd2 != 0.0
    # speed commands of the held motor commands (omega_command), recomputed at each rate-loop step
    wc0 = w_min + w_span * (0.0 if m0 < 0.0 else 1.0 if m0 > 1.0 else m0)
    wc1 = w_min + w_span * (0.0 if m1 < 0.0 else 1.0 if m1 > 1.0 else m1)
    wc2 = w_min + w_span * (0.0 if m2 < 0.0 else 1.0 if m2 > 1.0 else m2)
    wc3 = w_min + w_span * (0.0 if m3 < 0.0 else 1.0 if m3 > 1.0 else m3)
    ka0, kb0 = (a_up, na_up * wc0) if wc0 > w0 else (a_down, na_down * wc0)
    ka1, kb1 = (a_up, na_up * wc1) if wc1 > w1 else (a_down, na_down * wc1)
    ka2, kb2 = (a_up, na_up * wc2) if wc2 > w2 else (a_down, na_down * wc2)
    ka3, kb3 = (a_up, na_up * wc3) if wc3 > w3 else (a_down, na_down * wc3)
    # the plant
    tick0 = tick = plant.tick
    end = _loss_tick(tick, tick + steps, dt, last_setpoint_s, loss_timeout_s)
    s = plant.state
    air = plant.air
    stepping = drag = False
    wind: tuple[float, float, float, float, float, float] | None = None
    if air is not None:
        k_lin, c_xy, c_dz, drag = air.k_lin_per_s, air.c_xy_per_m, air.c_dz_per_m, air.drag.active
        stepping = air.stepping
        if drag:
            wind = (*air.wind_nwu_mps, k_lin, c_xy, c_dz)
    att_every, rate_every = ch.att_every, ch.rate_every
    next_att = tick + (-tick) % att_every
    next_rate = tick + (-tick) % rate_every
    first_rate = next_rate  # (the rate-loop steps flown: counted from next_rate at the end)
    touched = False
    # (The tests below are written so that a short conditional jump follows each comparison: CPython 3.11
    # specializes a comparison to its fast int/float form only then, not before a jump over a long block.)
    while True:
        if tick >= end:
            break
        phi, pr, th, qr, psi, rr, z, vz, x, vx, y, vy = s
        if tick != next_rate:
            pass
        else:  # a rate-loop tick (the attitude loop's ticks are rate-loop ticks: att_every is a multiple)
            next_rate += rate_every
            if tick != next_att:
                pass
            else:
                next_att += att_every
                # px4_attitude(p, attitude_ned(s), q_sp) in the body frame (module docstring): the full error
                # E = q^-1 qd, q = qz(yaw) qy(pitch) qx(roll) of the NED Euler angles (phi, -theta, -psi), so
                # E = qx(-roll) (qy(-pitch) (qz(-yaw) qd)), one elementary rotation at a time; the desired thrust axis
                # in the body frame d = dcm_z(E); the reduced rotation is then (1 + d_z, -d_y, d_x, 0) / n, the yaw
                # part blended in as PX4 blends it
                hr = phi * 0.5
                hp = th * -0.5  # (-th * 0.5, the same number: a sign is exact)
                hy = psi * -0.5
                cr = cos(hr)
                sr = sin(hr)
                cp = cos(hp)
                sp_ = sin(hp)
                cy = cos(hy)
                sy_ = sin(hy)
                ew = cy * dw + sy_ * dz_  # qz(-yaw) qd: (cy, 0, 0, -sy)
                ex = cy * dx_ + sy_ * dy_
                ey = cy * dy_ - sy_ * dx_
                ez = cy * dz_ - sy_ * dw
                bw = cp * ew + sp_ * ey  # qy(-pitch) ...: (cp, 0, -sp, 0)
                bx = cp * ex - sp_ * ez
                by = cp * ey - sp_ * ew
                bz = cp * ez + sp_ * ex
                ew = cr * bw + sr * bx  # qx(-roll) ...: (cr, -sr, 0, 0)
                ex = cr * bx - sr * bw
                ey = cr * by + sr * bz
                ez = cr * bz - sr * by
                # (1 + d_z, -d_y, d_x), d = dcm_z(E); -d_y as 2 (ew ex - ey ez): -(2 (ey ez - ew ex)), the same number
                ra = 1.0 + (ew * ew - ex * ex - ey * ey + ez * ez)
                rb = 2.0 * (ew * ex - ey * ez)
                rc = 2.0 * (ew * ey + ex * ez)
                nn = sqrt(ra * ra + rb * rb + rc * rc)
                if ra > 0.01 * nn:  # far from opposite thrust axes: PX4's reduced attitude is well defined
                    mw = (ra * ew + rb * ex + rc * ey) / nn  # mix = conj(reduced) E: its w and z
                    mz = (ra * ez - rb * ey + rc * ex) / nn
                    if mw < -eps or (mw <= eps and _negative_lead(0.0, (ra * ex - rb * ew - rc * ez) / nn,
                                                                  (ra * ey + rb * ez - rc * ew) / nn, mz, eps)):
                        mw, mz = -mw, -mz
                    h0 = -1.0 if mw < -1.0 else 1.0 if mw > 1.0 else mw
                    h3 = -1.0 if mz < -1.0 else 1.0 if mz > 1.0 else mz
                    yw, yz = cos(w_yaw * acos(h0)), sin(w_yaw * asin(h3))
                    # qe = reduced (yw, 0, 0, yz): (ra yw, rb yw + rc yz, rc yw - rb yz, ra yz) / n, w > 0 already
                    k2n = 2.0 / nn
                    rx = (rb * yw + rc * yz) * k2n * roll_p
                    ry = (rc * yw - rb * yz) * k2n * pitch_p
                    rz = ra * yz * k2n * k_yaw
                else:  # nearly opposite: the general function (PX4's fallback to the full attitude)
                    rx, ry, rz = px4_attitude(p, attitude_ned(s), q_sp)
                rsx = -lim_r if rx < -lim_r else lim_r if rx > lim_r else rx
                rsy = -lim_p if ry < -lim_p else lim_p if ry > lim_p else ry
                rsz = -lim_y if rz < -lim_y else lim_y if rz > lim_y else rz
            # px4_gyro_step: the rate and angular-acceleration low-passes per axis (Butterworth: b1 = 2 b0 = 2 b2)
            gx = pr
            gy = -qr
            gz = -rr
            if butter:
                d0 = gx - r0a * ra1 - r0b * ra2
                fx = rb0 * (d0 + r0a + r0a + r0b)
                r0a, r0b = d0, r0a
                d0 = gx - pgx - c0a * aa1 - c0b * aa2
                ox = ab0_hz * (d0 + c0a + c0a + c0b)
                c0a, c0b = d0, c0a
                d0 = gy - r1a * ra1 - r1b * ra2
                fy = rb0 * (d0 + r1a + r1a + r1b)
                r1a, r1b = d0, r1a
                d0 = gy - pgy - c1a * aa1 - c1b * aa2
                oy = ab0_hz * (d0 + c1a + c1a + c1b)
                c1a, c1b = d0, c1a
                d0 = gz - r2a * ra1 - r2b * ra2
                fz = rb0 * (d0 + r2a + r2a + r2b)
                r2a, r2b = d0, r2a
                d0 = gz - pgz - c2a * aa1 - c2b * aa2
                oz = ab0_hz * (d0 + c2a + c2a + c2b) if dyaw else 0.0  # (the output only if the yaw D gain uses it)
                c2a, c2b = d0, c2a
            else:  # a filter switched off (the identity): the general function
                gs, (fx, fy, fz), (ox, oy, oz) = px4_gyro_step(p, Px4GyroState(
                    ((r0a, r0b), (r1a, r1b), (r2a, r2b)), ((c0a, c0b), (c1a, c1b), (c2a, c2b)), (pgx, pgy, pgz)),
                    (gx, gy, gz), rate_dt)
                (r0a, r0b), (r1a, r1b), (r2a, r2b) = gs.rate_lpf
                (c0a, c0b), (c1a, c1b), (c2a, c2b) = gs.accel_lpf
            pgx = gx
            pgy = gy
            pgz = gz
            # px4_rate_step: P + I - D (+ FF) per axis; the integrator after the output (not while landed: the
            # fused path flies in the air only)
            e = rsx - fx
            t0 = kp0 * e + ig0 - kd0 * ox + kff0 * rsx if ff else kp0 * e + ig0 - kd0 * ox
            if sat_any:
                ei = (0.0 if 0.0 < e else e) if spx else e
                ei = (0.0 if 0.0 > ei else ei) if snx else ei
            else:
                ei = e
            fi = ei * inv_ifac
            fi = 1.0 - fi * fi
            new = ig0 + (fi if fi > 0.0 else 0.0) * kidt0 * ei
            ig0 = nil0 if new < nil0 else il0 if new > il0 else new
            e = rsy - fy
            t1 = kp1 * e + ig1 - kd1 * oy + kff1 * rsy if ff else kp1 * e + ig1 - kd1 * oy
            if sat_any:
                ei = (0.0 if 0.0 < e else e) if spy else e
                ei = (0.0 if 0.0 > ei else ei) if sny else ei
            else:
                ei = e
            fi = ei * inv_ifac
            fi = 1.0 - fi * fi
            new = ig1 + (fi if fi > 0.0 else 0.0) * kidt1 * ei
            ig1 = nil1 if new < nil1 else il1 if new > il1 else new
            e = rsz - fz
            t2 = kp2 * e + ig2 - kd2 * oz + kff2 * rsz if ff else kp2 * e + ig2 - kd2 * oz if dyaw else kp2 * e + ig2
            if sat_any:
                ei = (0.0 if 0.0 < e else e) if spz else e
                ei = (0.0 if 0.0 > ei else ei) if snz else ei
            else:
                ei = e
            fi = ei * inv_ifac
            fi = 1.0 - fi * fi
            new = ig2 + (fi if fi > 0.0 else 0.0) * kidt2 * ei
            ig2 = nil2 if new < nil2 else il2 if new > il2 else new
            ytq = ytq + yaw_alpha * (t2 - ytq)
            # px4_motor_commands: the mix; inside (0, 1) everywhere the desaturation passes change nothing
            ra_, pa_ = t0 * sq2, t1 * sq2  # PX4_ROLL = (-S, S, S, -S), PX4_PITCH = (S, -S, S, -S), S = sqrt(1/2)
            cm_ = c_thr - ra_
            cp_ = c_thr + ra_
            u_0 = cm_ + pa_
            u_1 = cp_ - pa_
            u_2 = cp_ + pa_
            u_3 = cm_ - pa_
            # every output inside (AT_BOUND, 1 - AT_BOUND) before yaw is added and after it (airmode 0, linear thrust
            # model): PX4's desaturation passes then add exact zeros and the clip is the identity, so the mix is the
            # allocation's result, its bits; no motor at a bound, the unallocated torque rounding only (<< FLT_EPSILON)
            fast = False
            if (fast_mix and u_0 > lo_b and u_0 < hi_b and u_1 > lo_b and u_1 < hi_b and u_2 > lo_b and u_2 < hi_b
                    and u_3 > lo_b and u_3 < hi_b):
                m0 = u_0 + ytq  # + tau_y * (1, 1, -1, -1)
                m1 = u_1 + ytq
                m2 = u_2 - ytq
                m3 = u_3 - ytq
                if m0 > lo_b and m0 < hi_b and m1 > lo_b and m1 < hi_b and m2 > lo_b and m2 < hi_b and m3 > lo_b \
                        and m3 < hi_b:  # (an `if`, not a boolean value: see the loop's head)
                    fast = True
            if fast:
                if sat_any:  # no axis saturated
                    spx = spy = spz = snx = sny = snz = sat_any = False
                wc0 = w_min + w_span * m0
                wc1 = w_min + w_span * m1
                wc2 = w_min + w_span * m2
                wc3 = w_min + w_span * m3
            else:
                (m0, m1, m2, m3), unallocated = px4_motor_commands(p, thrust, (t0, t1, ytq))
                (spx, spy, spz), (snx, sny, snz) = saturation(unallocated)
                sat_any = spx or spy or spz or snx or sny or snz
                if (m0 <= AT_BOUND or m0 >= hi_b or m1 <= AT_BOUND or m1 >= hi_b or m2 <= AT_BOUND or m2 >= hi_b
                        or m3 <= AT_BOUND or m3 >= hi_b):
                    n_sat += 1
                wc0 = w_min + w_span * (0.0 if m0 < 0.0 else 1.0 if m0 > 1.0 else m0)
                wc1 = w_min + w_span * (0.0 if m1 < 0.0 else 1.0 if m1 > 1.0 else m1)
                wc2 = w_min + w_span * (0.0 if m2 < 0.0 else 1.0 if m2 > 1.0 else m2)
                wc3 = w_min + w_span * (0.0 if m3 < 0.0 else 1.0 if m3 > 1.0 else m3)
            # motor_step's lag per motor for the held command: up or down, decided where the command changes (the
            # speed moves toward it and does not cross it)
            if wc0 > w0:
                ka0, kb0 = a_up, na_up * wc0
            else:
                ka0, kb0 = a_down, na_down * wc0
            if wc1 > w1:
                ka1, kb1 = a_up, na_up * wc1
            else:
                ka1, kb1 = a_down, na_down * wc1
            if wc2 > w2:
                ka2, kb2 = a_up, na_up * wc2
            else:
                ka2, kb2 = a_down, na_down * wc2
            if wc3 > w3:
                ka3, kb3 = a_up, na_up * wc3
            else:
                ka3, kb3 = a_down, na_down * wc3
        # rotor_inputs of the speeds at the start of the step, times the model's b1..b3 and 1/m (constants folded)
        q0 = w0 * w0
        q1 = w1 * w1
        q2 = w2 * w2
        q3 = w3 * w3
        sa = q0 + q1
        sb = q2 + q3
        da = q1 - q0
        db = q2 - q3
        bu2 = c_roll * (da + db)
        bu3 = c_pitch * (db - da)
        bu4 = c_yaw * (sa - sb)
        f = c_f * (sa + sb)
        # motor_step: the exact first-order lag toward the held speed commands
        w0 = ka0 * w0 + kb0
        w1 = ka1 * w1 + kb1
        w2 = ka2 * w2 + kb2
        w3 = ka3 * w3 + kb3
        # Plant.step
        if stepping:
            air.advance(tick * dt, dt, s)  # type: ignore[union-attr]
            stepping = air.stepping  # type: ignore[union-attr]
            if drag:
                wind = (*air.wind_nwu_mps, k_lin, c_xy, c_dz)  # type: ignore[union-attr]
        s = rk4(phi, pr, th, qr, psi, rr, z, vz, x, vx, y, vy, a1, a2, a3, a4, a5, om, bu2, bu3, bu4, f, g, dt, wind)
        tick += 1
        if s[iz] <= 0.0:
            touched = True
            break
    # the state back, as one tuple (Px4Rotorcraft._unpack turns it into the attributes when they are read)
    n_rate += (next_rate - first_rate) // rate_every
    k = rate_hz if butter else 1.0
    ch._hot = (w0, w1, w2, w3, m0, m1, m2, m3, rsx, rsy, rsz, spx, spy, spz, snx, sny, snz, r0a, r0b, r1a, r1b,
               r2a, r2b, c0a * k, c0b * k, c1a * k, c1b * k, c2a * k, c2b * k, pgx, pgy, pgz, ig0, ig1, ig2, ytq,
               n_rate, n_sat)
    if touched:
        plant.landed = True
        plant.landed_since_s = (tick - 1) * dt
        s = dynamics.on_ground(s)
    plant.state = s
    plant.tick = tick
    return tick - tick0


def _negative_lead(w: float, x: float, y: float, z: float, eps: float) -> bool:
    """q_canonical's sign: is the first component larger than FLT_EPSILON in magnitude negative?"""
    for c in (w, x, y, z):
        if c > eps:
            return False
        if c < -eps:
            return True
    return False


# ------------------------------------------------------------------ ArduCopter
class ApRotorcraft:
    """ArduCopter's attitude and rate loops, mixer and thrust linearization, and four rotors behind ArduPilot
    SITL's command slew, of one vehicle."""

    def __init__(self, params: ApParams, rotors: Rotors, airframe: Airframe, physics_rate_hz: float) -> None:
        self.dt = 1.0 / physics_rate_hz
        self.every = max(1, round(physics_rate_hz / LOOP_HZ))
        self.loop_dt = self.every * self.dt
        self.active = False
        self.slewed: Quad = (0.0, 0.0, 0.0, 0.0)  # the SITL motors' slewed commands; the speeds follow them
        self.omega: Quad = (0.0, 0.0, 0.0, 0.0)
        self.cmd: Quad = (0.0, 0.0, 0.0, 0.0)  # actuator outputs, held between loop steps
        self.target: Vec3 = (0.0, 0.0, 0.0)  # the rate target of the last attitude step
        self.limit: tuple[Any, Any, Any] = (False, False, False)
        self.thrust_angle = 0.0
        self.pid = ApPidState()
        self.rate_steps = 0
        self.saturated_steps = 0
        self.configure(params, rotors, airframe)
        self.gyro = ap_gyro_init(params, (0.0, 0.0, 0.0), self.loop_dt)
        self.att = ap_attitude_init((1.0, 0.0, 0.0, 0.0))

    def configure(self, params: ApParams, rotors: Rotors, airframe: Airframe) -> None:
        """New parameters; the loops' state is kept."""
        self.p, self.rotors, self.airframe = params, rotors, airframe
        self.hover_actuator = command_for_omega(rotors, hover_omega_radps(rotors, airframe.mass_kg, airframe.g_mps2))
        self.hover = ap_hover_thrust(self.hover_actuator, params)  # MOT_THST_HOVER, as ArduCopter learns it

    def arm(self, plant: Plant) -> None:
        """Reset on arming (relax_attitude_controllers, fresh PIDs): the motors at their arming command."""
        p, s = self.p, plant.state
        a = p.MOT_SPIN_MIN if plant.landed else min(max(self.hover_actuator, 0.0), 1.0)
        self.slewed = self.cmd = (a, a, a, a)
        w = omega_command(self.rotors, a)
        self.omega = (w, w, w, w)
        gyro = gyro_frd(s)
        self.gyro = ap_gyro_init(p, gyro, self.loop_dt)
        self.att = ap_attitude_init(attitude_ned(s), gyro)
        self.pid = ApPidState()
        self.target, self.limit, self.thrust_angle = (0.0, 0.0, 0.0), (False, False, False), 0.0
        self.active = True

    def step(self, plant: Plant, q_sp: Quat, throttle: float, boost: bool) -> Inputs:
        """One physics tick: the loops due at the plant's tick, U1..U4 of the speeds at the start of the step, the
        slew. `throttle` in thrust space (hover = MOT_THST_HOVER); `boost`: ArduCopter's angle boost applies (a
        GUIDED thrust setpoint, set_throttle_out(thrust, true)); the vehicle's own loops pass a thrust already
        divided by the tilt."""
        if plant.tick % self.every == 0:
            self.gyro, self.pid, self.cmd, self.limit, sat, self.att, self.target, self.thrust_angle = ap_loop_tick(
                self.p, self.gyro, self.pid, self.target, self.limit, self.att, plant.state, q_sp, throttle, boost,
                self.hover, self.thrust_angle, self.loop_dt)
            self.rate_steps += 1
            self.saturated_steps += sat
        inputs, self.slewed, self.omega = ap_rotor_tick(self.rotors, self.airframe.arm_m, self.omega, self.slewed,
                                                        self.cmd, self.dt)
        return inputs


InnerLoop = Px4Rotorcraft | ApRotorcraft


def level_attitude_ned(psi_rad: float) -> Quat:
    """The level attitude with heading `psi_rad` (paper frame) as a quaternion FRD -> NED."""
    return quat_from_euler(*euler_nwu_to_ned(0.0, 0.0, psi_rad))


def attitude_of(phi_rad: float, theta_rad: float, psi_rad: float) -> Quat:
    """Paper-frame Euler angles (a hold or land command) as the quaternion FRD -> NED the loops track."""
    return quat_from_euler(*euler_nwu_to_ned(phi_rad, theta_rad, psi_rad))


__all__ = ["AT_BOUND", "ApRotorcraft", "InnerLoop", "Px4Rotorcraft", "attitude_ned", "attitude_of", "gyro_frd",
           "level_attitude_ned", "px4_thrust_to_command", "rotor_inputs", "saturated"]
