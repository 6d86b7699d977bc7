"""The hover thrust, learned in flight: the normalized thrust that holds the vehicle's weight. Pure.

The translational controller maps a desired collective acceleration to a normalized thrust through its thrust model
(translation.VehicleModel), linear in the command: thrust_norm = U1 / max_thrust_n, so with a hover thrust h
(max_thrust_n = m g / h) the command is h (g + a_z,des) / (g cos phi cos theta). The paper's OS4 hovers at 0.5 (max
thrust 2 m g); another vehicle does not, and with the wrong h the altitude loop, a PD without an integral, settles
(h_true / h - 1) g / K1 below its altitude for good ((sqrt 2 - 1) g / K1 = 0.677 m for thrust quadratic in the
command at thrust-to-weight 2, hover 1 / sqrt 2, flown as linear through 0.5; 0.39 m for a vehicle hovering at
0.62). Two sources of h, as PX4's own position controller has them: the vehicle's hover parameter when it offers
one (MPC_THR_HOVER, MOT_THST_HOVER: companion/vehicle/dialect.py), and this estimator, which learns h from the vehicle's
response to our own setpoints. Near hover a linear model through h is exact whatever the thrust curve (PX4 with
THR_MDL_FAC 0 is linear in the command, its rotors quadratic): the estimator absorbs the mismatch there.

The estimator is PX4's mc_hover_thrust_estimator (ZeroOrderHoverThrustEkf, its HTE_* defaults), a one-state
Kalman filter on h. Measurement: the vertical acceleration a_z (up) over one control interval, from the
difference of two LOCAL_POSITION_NED velocities, against the thrust sent after the first of them along the
mean vertical component of R e3 at both ends, T_z = T (e3z_0 + e3z_1) / 2 (as the disturbance observer reads
the applied acceleration, translation.observer_update):

  a_z = g T_z / h - g + w,  w ~ N(0, R s^2)        H = d a_z / d h = -g T_z / h^2
  predict   P += Q dt^2                             (Q = HTE_HT_NOISE^2 = 0.0036^2 /s^2, PX4's form)
  innov     nu = a_z - (g T_z / h - g),  S = max(H^2 P + R s^2, R s^2)
  test      r = nu^2 / (3^2 S)                      (HTE_ACC_GATE 3 sigma)
  r < 1:    K = P H / S,  h = clip(h + K nu, lo, hi),  P = clip((1 - K H) P, 1e-10, 1)
  else      if |lpf(sign(nu) min(r, 1))| > 0.2 (rejected for about a second): P += 1e3 Q dt^2
  lpf       alpha = dt / (1 s + dt) of the residual (nu after the update) and of the signed test ratio
  R         R = clip((1 - b) R + b ((res - lpf(res))^2 + H^2 P), 1, 400) m^2/s^4, b = dt / (2 s + dt)
  scale     s = max(|v_z| - 2 + 1, |v_xy| - 10 + 1, 1)  (HTE_VZ_THR 2 m/s, HTE_VXY_THR 10 m/s: drag)
  start     h = prior, P = 0.1^2 (HTE_HT_ERR_INIT), R = 5; range [prior - 0.2, prior + 0.2] (HTE_THR_RANGE)
            within [0.1, 0.9]

An interval is fused only while the vehicle flies our setpoints in the air (armed, in control, holding or flying,
not on the ground nor landing by its EXTENDED_SYS_STATE: the caller's `gated`) at both of its ends, 1 ms < dt <=
0.25 s, a setpoint sent after its first sample with 0 < T < 1 (not clipped), and both ends tilted at most 20 deg
(the attitude loop's lag and the interval's mean R e3 matter less there; PX4 fuses any tilt but has the allocated
thrust vector itself).

What the controller flies (`Learner.in_use`): the mode (`CompanionConfig.hover_estimator`) decides.
- "off": never the estimate (the prior: the hover parameter, or the model's).
- "on": the estimate, from the first fused interval (it starts at the prior; ramped in over 1 s all the same).
- "auto" (default): the estimate once it says the prior is wrong: within 3 s of vehicle time from its first
  fused interval it departs from the prior by more than max(1 % of it, 4 sigma), and stays so for 0.5 s (every
  fused interval meanwhile); then it is blended in over 1 s (a linear ramp from the prior) and followed from
  then on (latched). Why: a vehicle whose hover is the prior (the paper's ideal OS4 simulator, an ArduCopter
  reporting its MOT_THST_HOVER, a PX4 whose MPC_THR_HOVER is right) is flown bit for bit as without the
  estimator (the pinned paper runs; its estimate stays within 5e-5 of 0.5 there), and a vehicle whose thrust
  curve the companion does not know is flown at its own hover. A wrong prior shows at once (0.5 against a
  vehicle hovering at 0.62: 4 sigma away within 1 s of hold). Later departures are the weather's: a vertical
  gust through the drag is a vertical force the filter cannot tell from thrust, and PX4's small process noise
  lets sigma fall to 0.4 % of the hover, so in Dryden turbulence the ideal OS4's estimate leaves a 1 % / 4 sigma
  band after 5 to 20 s of flight (by up to 7 % in moderate turbulence), never flown: the altitude loop and the
  disturbance observer are there for those. Within the first 3 s the worst we measured is 0.74 of the band
  (GNSS-grade sensors, 8 m/s wind, severe turbulence, 5 UAVs x 6 seeds); mocap and RTK-grade sensors in light
  or moderate turbulence stay below 0.1. 1 % of the hover left uncorrected is 0.01 g / K1 = 1.6 cm of altitude
  (K1 = 6).

Converged (an event, once per learner): sigma < 1 % of h and the estimate within 0.25 % of where it stood
1 s of vehicle time before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from companion.control.arrays import SCALAR

MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class HoverParams:
    """The estimator's constants: PX4's HTE_* defaults (hover_thrust_estimator_params.yaml) and its EKF's, plus
    the companion's own gates and the rule of "auto"."""

    process_noise: float = 0.0036  # HTE_HT_NOISE [normalized thrust / s]
    initial_std: float = 0.1  # HTE_HT_ERR_INIT
    gate_sd: float = 3.0  # HTE_ACC_GATE
    thrust_range: float = 0.2  # HTE_THR_RANGE: the estimate stays within the prior +- this
    vz_threshold_mps: float = 2.0  # HTE_VZ_THR
    vxy_threshold_mps: float = 10.0  # HTE_VXY_THR
    acc_var_init: float = 5.0  # ZeroOrderHoverThrustEkf: resetAccelNoise [m^2/s^4]
    acc_var_min: float = 1.0
    acc_var_max: float = 400.0
    noise_tau_s: float = 2.0  # _noise_learning_time_constant
    lpf_tau_s: float = 1.0  # _lpf_time_constant
    recovery_ratio: float = 0.2  # isLargeOffsetDetected
    max_tilt_rad: float = math.radians(20.0)
    max_gap_s: float = 0.25  # as translation.OBSERVER_MAX_GAP_S
    engage_rel: float = 0.01  # "auto": the estimate departs from the prior by more than this fraction ...
    engage_sd: float = 4.0  # ... and this many sigma (PX4's innovation gate is 3: flying it asks for more),
    engage_hold_ms: int = 500  # without a break this long,
    engage_window_ms: int = 3000  # ... a departure that begins this soon after the first fused interval
    blend_ms: int = 1000  # then it is ramped in over this long
    converged_rel_sd: float = 0.01  # converged: sigma below this fraction of h ...
    converged_rel_drift: float = 0.0025  # ... and the estimate within this fraction of it ...
    converged_ms: int = 1000  # ... for this long
    cos_max_tilt: float = field(init=False)  # cos(max_tilt_rad), once

    def __post_init__(self) -> None:
        object.__setattr__(self, "cos_max_tilt", math.cos(self.max_tilt_rad))


HOVER = HoverParams()


class HoverEkf(NamedTuple):
    """The filter's state: the estimate, its variance, the learned acceleration noise variance, the low-passed
    residual and signed test ratio, and the last innovation test ratio. (Immutable; a tuple, as `Learner`.)"""

    hover: float
    var: float
    acc_var: float
    residual_lpf: float = 0.0
    ratio_lpf: float = 0.0
    ratio: float = 0.0


def ekf_start(prior: float, p: HoverParams = HOVER) -> HoverEkf:
    return HoverEkf(min(max(prior, 0.1), 0.9), p.initial_std * p.initial_std, p.acc_var_init)


def ekf_range(prior: float, p: HoverParams = HOVER) -> tuple[float, float]:
    """Where the estimate may go: the prior +- HTE_THR_RANGE, as PX4 bounds it (lo in [0, 0.8], hi in [0.2, 0.9])."""
    return min(max(prior - p.thrust_range, 0.0), 0.8), min(max(prior + p.thrust_range, 0.2), 0.9)


def noise_scale(vz_mps: float, vxy_mps: float, p: HoverParams = HOVER, xp: Any = SCALAR) -> float:
    """PX4's measurement-noise multiplier: 1, growing linearly past HTE_VZ_THR / HTE_VXY_THR (drag, prop wash)."""
    return xp.maximum(xp.maximum(xp.abs(vz_mps) - p.vz_threshold_mps + 1.0, vxy_mps - p.vxy_threshold_mps + 1.0),
                      1.0)


def ekf_update(hover: Any, var: Any, acc_var: Any, residual_lpf: Any, ratio_lpf: Any, acc_z: Any, thrust_z: Any,
               scale: Any, dt_s: Any, lo: Any, hi: Any, g: float, p: HoverParams = HOVER, xp: Any = SCALAR
               ) -> tuple[Any, Any, Any, Any, Any, Any]:
    """One predict + fuse of the module docstring: (hover, var, acc_var, residual_lpf, ratio_lpf, test ratio) after
    the vertical acceleration `acc_z` (up) under vertical normalized thrust `thrust_z`, dt_s after the last; on
    floats or arrays of vehicles."""
    q_dt2 = p.process_noise * p.process_noise * dt_s * dt_s
    var = var + q_dt2
    h_jac = -g * thrust_z / (hover * hover)
    r = acc_var * scale * scale
    s = xp.maximum(h_jac * var * h_jac + r, r)
    innov = acc_z - (g * thrust_z / hover - g)
    gain = var * h_jac / s
    ratio = innov * innov / (p.gate_sd * p.gate_sd * s)
    ok = ratio < 1.0
    new_hover = xp.where(ok, xp.clip(hover + gain * innov, lo, hi), hover)
    bumped = xp.where(xp.abs(ratio_lpf) > p.recovery_ratio, var + 1e3 * q_dt2, var)
    new_var = xp.where(ok, xp.clip((1.0 - gain * h_jac) * var, 1e-10, 1.0), bumped)
    residual = xp.where(ok, acc_z - (g * thrust_z / new_hover - g), innov)
    a = dt_s / (p.lpf_tau_s + dt_s)
    residual_lpf = (1.0 - a) * residual_lpf + a * residual
    signed = xp.where(innov > 0.0, ratio, xp.where(innov < 0.0, -ratio, 0.0))
    ratio_lpf = (1.0 - a) * ratio_lpf + a * xp.clip(signed, -1.0, 1.0)
    b = dt_s / (p.noise_tau_s + dt_s)
    e = residual - residual_lpf
    acc_var = xp.clip((1.0 - b) * acc_var + b * (e * e + h_jac * new_var * h_jac), p.acc_var_min, p.acc_var_max)
    return new_hover, new_var, acc_var, residual_lpf, ratio_lpf, ratio


def ekf_fuse(f: HoverEkf, acc_z: float, thrust_z: float, scale: float, dt_s: float, lo: float, hi: float,
             g: float, p: HoverParams = HOVER) -> HoverEkf:
    return HoverEkf(*ekf_update(f.hover, f.var, f.acc_var, f.residual_lpf, f.ratio_lpf, acc_z, thrust_z, scale,
                                dt_s, lo, hi, g, p))


# The per-sample formulas of `sample`, `_convergence`, `_rule` and `Learner.in_use`, on floats (SCALAR) or arrays of
# vehicles (numpy: the fleet engine, mission/engines/fleet/hover.py, which keeps the state machine on arrays).

def interval(gated: Any, last_gated: Any, dt_s: Any, vz_mps: Any, last_vz_mps: Any, vx_mps: Any, vy_mps: Any,
             thrust: Any, e3z: Any, last_e3z: Any, p: HoverParams = HOVER, xp: Any = SCALAR
             ) -> tuple[Any, Any, Any, Any]:
    """The interval of `dt_s` ending at this sample (module docstring): whether it qualifies (gated at both ends,
    1 ms < dt <= the gap, a thrust sent after its first sample in (0, 1), nan: none, both ends level enough; `&`,
    not `and`: no branch on a value), and its measurement for `ekf_update`: the vertical acceleration up [m/s^2],
    the vertical normalized thrust along the mean R e3 z, the noise scale."""
    cos_max = p.cos_max_tilt
    return (gated & last_gated & (dt_s > 0.001) & (dt_s <= p.max_gap_s) & (thrust > 0.0) & (thrust < 1.0)
            & (e3z >= cos_max) & (last_e3z >= cos_max), (vz_mps - last_vz_mps) / dt_s,
            thrust * (last_e3z + e3z) / 2.0, noise_scale(vz_mps, xp.hypot(vx_mps, vy_mps), p, xp))


def departs(hover: Any, var: Any, prior: Any, p: HoverParams = HOVER, xp: Any = SCALAR) -> Any:
    """"auto": the estimate is away from the prior by more than max(engage_rel of it, engage_sd sigma)."""
    return xp.abs(hover - prior) > xp.maximum(p.engage_rel * prior, p.engage_sd * xp.sqrt(var))


def drifted(hover: Any, anchor: Any, p: HoverParams = HOVER, xp: Any = SCALAR) -> Any:
    """The convergence test restarts: no anchor yet (nan), or the estimate moved off it by converged_rel_drift."""
    return xp.isnan(anchor) | (xp.abs(hover - anchor) > p.converged_rel_drift * hover)


def settled(hover: Any, var: Any, now_ms: Any, anchor_ms: Any, p: HoverParams = HOVER, xp: Any = SCALAR) -> Any:
    """Converged: at the anchor for converged_ms, sigma below converged_rel_sd of the estimate."""
    return (now_ms - anchor_ms >= p.converged_ms) & (xp.sqrt(var) < p.converged_rel_sd * hover)


def blend(base: Any, hover: Any, now_ms: Any, engaged_ms: Any, p: HoverParams = HOVER, xp: Any = SCALAR) -> Any:
    """The hover thrust flown `now_ms` after engaging at `engaged_ms`: ramped from `base` to the estimate over
    blend_ms, then the estimate."""
    w = (now_ms - engaged_ms) / p.blend_ms
    return xp.where(w >= 1.0, hover, base + xp.maximum(w, 0.0) * (hover - base))


class Learner(NamedTuple):
    """The hover thrust the companion flies, and what it learned (module docstring): the mode, the prior (the
    vehicle's hover parameter, else the model's), the filter (None until its first fused interval), the previous
    sample (stamp, vertical velocity up, vertical component of R e3, gated) and the thrust sent after it, and the
    rule's state: when the estimate began to depart from the prior, when it was engaged (and from which hover
    the blend starts), where the convergence test stands. Immutable; a tuple, not a frozen dataclass, because it
    is rebuilt twice per control tick (`sample`, `sent`): a tuple is built positionally in a fraction of the time
    `dataclasses.replace` takes (bench/run.py --quick, N = 10)."""

    mode: str
    prior: float
    ekf: HoverEkf | None = None
    last_ms: int = -1
    last_vz: float = 0.0
    last_e3z: float = 1.0
    last_gated: bool = False
    thrust: float = math.nan  # sent after the previous sample (nan: none since)
    first_ms: int = -1  # stamp of the first fused interval's end (-1: none yet)
    departed_ms: int | None = None
    engaged_ms: int | None = None
    base: float = math.nan
    anchor: float = math.nan
    anchor_ms: int = 0
    converged: bool = False

    @property
    def estimate(self) -> float | None:
        """The estimator's hover thrust (None before its first fused interval, or "off")."""
        return None if self.ekf is None else self.ekf.hover

    @property
    def sigma(self) -> float:
        return math.nan if self.ekf is None else math.sqrt(self.ekf.var)

    @property
    def current(self) -> float:
        """The hover thrust to report: the estimate while there is one, else the prior."""
        return self.prior if self.ekf is None else self.ekf.hover

    def in_use(self, now_ms: int, p: HoverParams = HOVER) -> float | None:
        """The hover thrust the controller flies at `now_ms` in place of the prior; None: the prior itself (the
        thrust model stays as it is, bit for bit)."""
        if self.engaged_ms is None or self.ekf is None:
            return None
        return blend(self.base, self.ekf.hover, now_ms, self.engaged_ms, p)


def start(mode: str, prior: float) -> Learner:
    if mode not in MODES:
        raise ValueError(f"hover_estimator must be one of {', '.join(MODES)}, got {mode!r}")
    return Learner(mode, prior)


def with_prior(ln: Learner, prior: float, p: HoverParams = HOVER) -> Learner:
    """A new prior (the vehicle reported its hover parameter): an estimate not flown yet starts over from it; one
    flown is kept (it is evidence; the blend, if still running, starts from the hover in use)."""
    if prior == ln.prior:
        return ln
    if ln.engaged_ms is None:
        return ln._replace(prior=prior, ekf=None, first_ms=-1, departed_ms=None, anchor=math.nan, converged=False)
    return ln._replace(prior=prior)


def sample(ln: Learner, stamp_ms: int, vel_mps: tuple[float, float, float], e3z: float, gated: bool, g: float,
           p: HoverParams = HOVER) -> Learner:
    """One telemetry sample at a control tick (paper frame, z up; e3z = cos phi cos theta measured): the interval
    since the previous sample fused when it qualifies (module docstring), then the rule of the mode."""
    if ln.mode == "off" or stamp_ms <= ln.last_ms:
        return ln
    dt = (stamp_ms - ln.last_ms) / 1000.0
    vz = vel_mps[2]
    t = ln.thrust
    ok, acc_z, thrust_z, scale = interval(gated, ln.last_gated, dt, vz, ln.last_vz, vel_mps[0], vel_mps[1], t, e3z,
                                          ln.last_e3z, p)
    if not (ok and ln.last_ms >= 0):
        return Learner(ln.mode, ln.prior, ln.ekf, stamp_ms, vz, e3z, gated, math.nan, ln.first_ms, ln.departed_ms,
                       ln.engaged_ms, ln.base, ln.anchor, ln.anchor_ms, ln.converged)
    f = ln.ekf if ln.ekf is not None else ekf_start(ln.prior, p)
    lo, hi = ekf_range(ln.prior, p)
    f = ekf_fuse(f, acc_z, thrust_z, scale, dt, lo, hi, g, p)
    first_ms = stamp_ms if ln.first_ms < 0 else ln.first_ms
    departed_ms, engaged_ms, base = _rule(ln, f, first_ms, stamp_ms, p)
    return Learner(ln.mode, ln.prior, f, stamp_ms, vz, e3z, gated, math.nan, first_ms, departed_ms, engaged_ms, base,
                   *_convergence(ln, f, stamp_ms, p))


def _convergence(ln: Learner, f: HoverEkf, now_ms: int, p: HoverParams) -> tuple[float, int, bool]:
    """The convergence test's new (anchor, anchor_ms, converged) (module docstring)."""
    if ln.converged:
        return ln.anchor, ln.anchor_ms, True
    if drifted(f.hover, ln.anchor, p):
        return f.hover, now_ms, False
    if settled(f.hover, f.var, now_ms, ln.anchor_ms, p):
        return ln.anchor, ln.anchor_ms, True
    return ln.anchor, ln.anchor_ms, False


def _rule(ln: Learner, f: HoverEkf, first_ms: int, now_ms: int, p: HoverParams
          ) -> tuple[int | None, int | None, float]:
    """The mode's rule's new (departed_ms, engaged_ms, base): when the estimate departed from the prior, when it
    was engaged and the hover the blend starts from."""
    kept = ln.departed_ms, ln.engaged_ms, ln.base
    if ln.engaged_ms is not None:
        return kept
    if ln.mode == "on":
        return ln.departed_ms, now_ms, ln.prior
    if not departs(f.hover, f.var, ln.prior, p):
        return None, None, ln.base
    if ln.departed_ms is None:
        return (now_ms, None, ln.base) if now_ms - first_ms <= p.engage_window_ms else kept
    if now_ms - ln.departed_ms >= p.engage_hold_ms:
        return ln.departed_ms, now_ms, ln.prior
    return kept


def sent(ln: Learner, stamp_ms: int, thrust_norm: float) -> Learner:
    """A setpoint went out for the tick of the sample stamped `stamp_ms`: its thrust is flown until the next."""
    if ln.mode == "off" or stamp_ms != ln.last_ms:
        return ln
    return Learner(*ln[:7], thrust_norm, *ln[8:])  # `thrust` is field 7


def model_hover(mass_kg: float, g_mps2: float, max_thrust_n: float) -> float:
    """The hover thrust of a linear thrust model: m g / max thrust."""
    return mass_kg * g_mps2 / max_thrust_n
