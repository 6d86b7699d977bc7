"""Rotors of an X quadrotor: command -> rotor speed (first-order lag or ArduPilot SITL's slew), speed -> thrust
and drag torque, and the X geometry mapping four rotors to the collective thrust and the body torques. Pure.

Every function is written once against the array namespace `xp` (companion.control.arrays): Python floats for
one vehicle (`xp = SCALAR`, the default), numpy arrays of N vehicles (`xp = numpy`); four rotors are a tuple of
four floats, or on arrays a tuple of four arrays or one (4, N) array (its rows the rotors), a 3-vector a tuple
of three. A per-rotor formula is written once, as a function of one rotor's values, and `per_motor` applies it:
on floats to each rotor in turn, on arrays once to the (4, N) stack (one numpy call for the four rotors, not
four: numpy's cost is per call), sums over the rotors as row arithmetic, in rotor order. Parameters
(`Rotors`, dt) are scalars shared by the vehicles; what depends on them alone (the lag's e^{-dt/tau}) is
computed with `math`, so a numpy call does the same floating-point operations as the scalar one and gives the
same bits.

Frames: PX4's and ArduPilot's body frame FRD (x forward, y right, z down). `frd_to_flu` converts a body vector to
the paper's FLU body frame (a 180 deg rotation about x: y and z flip).

Rotor order and directions are PX4's (and ArduCopter's) quad X, motor 1..4 = index 0..3:

    index  position      spin (seen from above)  roll  pitch  yaw   (sign of its effect, FRD)
      0    front right   CCW                      -     +      +
      1    rear left     CCW                      +     -      +
      2    front left    CW                       +     +      -
      3    rear right    CW                       -     -      -

A rotor at (x, y) pushing T up (-z) gives the torque r x F = (-y T, x T, 0); a CCW rotor's drag torque, felt by
the body, is +k_m w^2 about +z (FRD: nose right), a CW rotor's -k_m w^2.

Rotor model (after PX4's Gazebo motor model and ArduPilot's SITL motors, named below):
- speed command w_cmd = w_min + (w_max - w_min) s for a motor command s in [0, 1] (the gz bridge's linear map,
  as `SIM_GZ_EC_MIN/MAX`, and Gazebo Classic's `input_scaling`/`zero_position_armed`);
- first-order lag on the speed, Gazebo's motor model: integrated exactly for a command held over the step (zero
  order hold), w+ = e^{-dt/tau} w + (1 - e^{-dt/tau}) w_cmd, tau = tau_up 12.5 ms when the command is above the
  speed, tau_down 25 ms otherwise (gazebo_motor_model.cpp; PX4 x500 and iris);
- or ArduPilot SITL's alternative: no lag, the command slewed at `slew_per_s` (SIM_Motor.cpp, 150/s by default,
  the full range in 6.7 ms), the speed following the slewed command at once;
- thrust T = k w^2, drag torque Q = k_m w^2 (RotorPy's and Bouabdallah's model; static, no inflow).

`Rotors()` is the paper's OS4 (Bouabdallah) with real rotors: k = 3.13e-5 N s^2 and k_m = 7.5e-7 N m s^2 are
Bouabdallah's OS4 thrust and drag factors (the same model's m 0.65 kg, l 0.23 m, I, J_r 6e-5), so mass and inertia
are the airframe's. The speed range gives a real quad's thrust-to-weight, derived for m = 0.65 kg, g = 9.81:
- hover: 4 k w_h^2 = m g  ->  w_h = sqrt(6.3765 / (4 * 3.13e-5)) = 225.7 rad/s;
- w_max = 320 rad/s: thrust-to-weight 4 k w_max^2 / (m g) = 12.82 N / 6.38 N = 2.01;
- w_min = 48 rad/s = 0.15 w_max (gz x500's 150/1000 rad/s): idle thrust 0.29 N, 4.5 % of the weight;
- PX4 hover command with THR_MDL_FAC = 0: s_h = (225.7 - 48) / (320 - 48) = 0.653 (not 0.5: thrust is quadratic
  in w, so the linear map of a 2:1 thrust-to-weight is not half the command), see `hover_command`.
- yaw/thrust moment ratio k_m / k = 0.024 m (x500 0.016 m, iris 0.06 m).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from companion.control.arrays import SCALAR

Quad = tuple[Any, Any, Any, Any]  # one value per rotor, PX4's order
Vec3 = tuple[Any, Any, Any]

SQRT1_2 = math.sqrt(0.5)
ROTOR_X = (SQRT1_2, -SQRT1_2, SQRT1_2, -SQRT1_2)  # forward position per unit arm length
ROTOR_Y = (SQRT1_2, -SQRT1_2, -SQRT1_2, SQRT1_2)  # rightward position per unit arm length
ROTOR_DIR = (1.0, 1.0, -1.0, -1.0)  # +1: CCW seen from above (its drag torque yaws the body +z, FRD)


# ------------------------------------------------------------------ four rotors at once
@lru_cache(maxsize=64)
def _column(values: tuple[float, ...], xp: Any) -> Any:
    """A constant per-rotor tuple as a (K, 1) array: it broadcasts over the vehicles of a (K, N) stack."""
    return xp.array(values, dtype=float).reshape(len(values), 1)


def stacked(q: Any, xp: Any = SCALAR) -> Any:
    """Per-rotor (or per-axis: the autopilot's loops use it for three axes) values as `per_motor` computes on them:
    on floats the tuple itself; on arrays one (K, N) array, its rows the rotors (a (K, N) array as is, a tuple of
    arrays stacked, floats a constant (K, 1) column that broadcasts over the vehicles)."""
    if xp is SCALAR or isinstance(q, xp.ndarray):
        return q
    if type(q) is tuple and type(q[0]) is float:
        try:
            return _column(q, xp)  # constants: made once
        except TypeError:  # arrays of vehicles among the floats (unhashable): the floats broadcast over them
            return xp.array(xp.broadcast_arrays(*q))
    try:
        a = xp.array(q)
    except ValueError:  # arrays of vehicles and floats mixed: the floats broadcast over the vehicles
        a = xp.array(xp.broadcast_arrays(*q))
    return a.reshape(len(q), 1) if a.ndim == 1 else a


def per_motor(f: Callable[..., Any], xp: Any, *quads: Any) -> Any:
    """`f`, one rotor's (or axis's) formula of one value per quad, of every rotor: on floats f of each rotor's
    values in turn (a tuple), on arrays f once of the (K, N) stacks (`stacked`; a (K, N) array back). The formula
    is f, written once; numpy's element-wise call does the scalar call's operations, so it gives the same bits
    (on floats it costs a call per rotor: used where the fleet gains from it)."""
    if xp is SCALAR:
        return tuple(map(f, *quads))
    return f(*[stacked(q, xp) for q in quads])


def as_given(out: Any, like: Any, xp: Any) -> Any:
    """A (K, N) result in the form its input `like` came: a (K, N) array for one, else a tuple of its rows."""
    return out if xp is SCALAR or isinstance(like, xp.ndarray) else tuple(out)


def motor_any(q: Quad) -> Any:
    """Any of four per-rotor flags (a bool, or one per vehicle: over the rows of a (4, N) stack, cheaper than
    numpy's reduction over the axis)."""
    return q[0] | q[1] | q[2] | q[3]


@dataclass(frozen=True)
class Rotors:
    """The rotors of one X quad (all four alike); defaults: the paper's OS4 with T/W 2.01 (module docstring)."""

    omega_min_radps: float = 48.0
    omega_max_radps: float = 320.0
    k_thrust: float = 3.13e-5  # N / (rad/s)^2
    k_moment: float = 7.5e-7  # N m / (rad/s)^2
    tau_up_s: float = 0.0125
    tau_down_s: float = 0.025
    slew_per_s: float = 150.0  # ArduPilot SITL's command slew (full range per second)

    def __post_init__(self) -> None:
        for name in ("omega_max_radps", "k_thrust", "k_moment", "tau_up_s", "tau_down_s", "slew_per_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"rotors.{name} must be a positive finite number, got {v!r}")
        if not (math.isfinite(self.omega_min_radps) and 0.0 <= self.omega_min_radps < self.omega_max_radps):
            raise ValueError(f"rotors.omega_min_radps must be in [0, omega_max), got {self.omega_min_radps!r}")

    @property
    def max_thrust_n(self) -> float:
        """Collective thrust with all four rotors at full speed [N]."""
        return 4.0 * self.k_thrust * self.omega_max_radps * self.omega_max_radps


def frd_to_flu(v: Vec3) -> Vec3:
    """A body vector from FRD (PX4, ArduPilot) to FLU (the paper's body frame); its own inverse."""
    return v[0], -v[1], -v[2]


# ------------------------------------------------------------------ static curves
def omega_command(rotors: Rotors, s: Any, xp: Any = SCALAR) -> Any:
    """Rotor speed commanded by a motor command s (clipped to [0, 1]): w_min + (w_max - w_min) s. The clip as
    minimum(maximum()), the same numbers (np.clip's wrapper costs three ufunc calls)."""
    return rotors.omega_min_radps + (rotors.omega_max_radps - rotors.omega_min_radps) * xp.minimum(
        xp.maximum(s, 0.0), 1.0)


def command_for_omega(rotors: Rotors, omega: Any) -> Any:
    """The motor command whose speed is `omega` (inverse of `omega_command` on [w_min, w_max])."""
    return (omega - rotors.omega_min_radps) / (rotors.omega_max_radps - rotors.omega_min_radps)


def hover_omega_radps(rotors: Rotors, mass_kg: float, g_mps2: float) -> float:
    """Rotor speed at which four rotors carry the weight."""
    return math.sqrt(mass_kg * g_mps2 / (4.0 * rotors.k_thrust))


def thrust_to_weight(rotors: Rotors, mass_kg: float, g_mps2: float) -> float:
    """Full collective thrust over the weight."""
    return rotors.max_thrust_n / (mass_kg * g_mps2)


def hover_command(rotors: Rotors, mass_kg: float, g_mps2: float, thr_mdl_fac: float = 0.0) -> float:
    """PX4's normalized collective thrust that hovers (what `MPC_THR_HOVER` should be): the motor command s_h of
    the hover speed, put through PX4's thrust model rel_thrust = f s^2 + (1 - f) s (f = THR_MDL_FAC)."""
    s = command_for_omega(rotors, hover_omega_radps(rotors, mass_kg, g_mps2))
    if not 0.0 <= s <= 1.0:
        raise ValueError(f"the rotors cannot hover {mass_kg} kg (hover command {s:.3f})")
    return thr_mdl_fac * s * s + (1.0 - thr_mdl_fac) * s


def thr_mdl_fac_fit(rotors: Rotors) -> float:
    """The THR_MDL_FAC that best fits these rotors: least squares over s in [0, 1] of f s^2 + (1 - f) s against
    the true relative thrust (a + b s)^2, a = w_min / w_max, b = 1 - a (closed form of the integrals)."""
    a = rotors.omega_min_radps / rotors.omega_max_radps
    b = 1.0 - a
    # f = int (s^2 - s)((a + b s)^2 - s) ds / int (s^2 - s)^2 ds, the latter 1/30
    num = -a * a / 6.0 - (2.0 * a * b - 1.0) / 12.0 - b * b / 20.0
    return 30.0 * num


# ------------------------------------------------------------------ dynamics
def lag_coefficients(rotors: Rotors, dt_s: float) -> tuple[float, float]:
    """(e^{-dt/tau_up}, e^{-dt/tau_down}): the exact discrete poles of the speed lag for a step dt_s."""
    return math.exp(-dt_s / rotors.tau_up_s), math.exp(-dt_s / rotors.tau_down_s)


def motor_step(rotors: Rotors, omega: Quad, s_cmd: Quad, dt_s: float, xp: Any = SCALAR) -> Quad:
    """Rotor speeds after dt_s with the commands held (exact ZOH solution of the first-order lag):
    w+ = a w + (1 - a) w_cmd, a = e^{-dt/tau_up} if w_cmd > w else e^{-dt/tau_down} (Gazebo's choice): `motor_lag`
    toward the speeds commanded (`omega_command`). On arrays the four rotors in one call each (`per_motor`), in
    the form omega came (a (4, N) array or a tuple)."""
    return motor_lag(rotors, omega, per_motor(lambda s: omega_command(rotors, s, xp), xp, s_cmd), dt_s, xp)


def motor_lag(rotors: Rotors, omega: Quad, w_cmd: Quad, dt_s: float, xp: Any = SCALAR) -> Quad:
    """`motor_step` from the speed commands w_cmd themselves (a caller holding commands over many steps computes
    them once)."""
    a_up, a_down = lag_coefficients(rotors, dt_s)

    def lag(w: Any, wc: Any) -> Any:
        a = xp.where(wc > w, a_up, a_down)
        return a * w + (1.0 - a) * wc

    return as_given(per_motor(lag, xp, omega, w_cmd), omega, xp)


def slew_step(s_prev: Quad, s_cmd: Quad, dt_s: float, slew_per_s: float, xp: Any = SCALAR) -> Quad:
    """ArduPilot SITL's motor: each command moves toward its target by at most slew_per_s * dt_s (SIM_Motor.cpp);
    the rotor speed is then `omega_command` of the slewed command, with no lag."""
    d = slew_per_s * dt_s
    out = [p + xp.clip(c - p, -d, d) for p, c in zip(s_prev, s_cmd)]
    return out[0], out[1], out[2], out[3]


def rotor_thrusts(rotors: Rotors, omega: Quad) -> Quad:
    """Thrust of each rotor, k w^2 [N]."""
    k = rotors.k_thrust
    return k * omega[0] * omega[0], k * omega[1] * omega[1], k * omega[2] * omega[2], k * omega[3] * omega[3]


def x_quad_wrench(rotors: Rotors, arm_m: float, omega: Quad) -> tuple[Any, Any, Any, Any]:
    """(collective thrust [N, along -z], roll, pitch, yaw torque [N m], FRD body) of four rotor speeds, the rotors
    at arm_m from the centre on the diagonals (+-arm/sqrt2, +-arm/sqrt2)."""
    t0, t1, t2, t3 = rotor_thrusts(rotors, omega)
    d = arm_m * SQRT1_2
    km = rotors.k_moment
    w0, w1, w2, w3 = omega
    thrust = t0 + t1 + t2 + t3
    roll = d * (-t0 + t1 + t2 - t3)  # sum of -y_i T_i
    pitch = d * (t0 - t1 + t2 - t3)  # sum of x_i T_i
    yaw = km * (w0 * w0 + w1 * w1 - w2 * w2 - w3 * w3)
    return thrust, roll, pitch, yaw


def net_rotor_speed(omega: Quad) -> Any:
    """Signed sum of the rotor speeds, CCW (seen from above) positive [rad/s]: the rotors' angular momentum is
    J_r times this about body up (-z FRD), the paper's Omega_r for its gyroscopic term (sign per the plant)."""
    return omega[0] + omega[1] - omega[2] - omega[3]
