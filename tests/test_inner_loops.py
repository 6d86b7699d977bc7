"""PX4's and ArduCopter's inner loops, the allocators, thrust curves and the rotor model: step responses against
their closed forms, the allocator's priorities as properties, round trips of the thrust curves, vectorized ==
scalar, and the PX4 and ArduCopter chains closing the loop on the paper's rigid body."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.arrays import SCALAR
from companion.frames import euler_from_quat, euler_nwu_to_ned, quat_from_euler
from simlink.autopilot import allocation as AL
from simlink.autopilot import ardupilot_loops as A
from simlink.autopilot import px4_loops as X
from simlink.physics import motors as M
from simlink.physics.dynamics import Airframe, Model, at_rest

AF = Airframe()
ROT = M.Rotors()
P4 = X.os4_params(M.hover_command(ROT, AF.mass_kg, AF.g_mps2))
AP = A.ApParams(MOT_THST_HOVER=A.ap_hover_thrust(M.hover_command(ROT, AF.mass_kg, AF.g_mps2), A.ApParams()))
DT = 0.001  # physics step
RATE_DT = 1.0 / X.RATE_LOOP_HZ
ATT_DT = 1.0 / X.ATTITUDE_LOOP_HZ
AP_DT = 1.0 / A.LOOP_HZ
rad = math.radians
unit = st.floats(0.0, 1.0)


def angle_of(q: tuple[float, float, float, float]) -> float:
    """Rotation angle of a unit quaternion [rad]."""
    return 2.0 * math.atan2(math.sqrt(q[1] ** 2 + q[2] ** 2 + q[3] ** 2), abs(q[0]))


def t_cross(ts: list[float], ys: list[float], level: float) -> float:
    """First time ys reaches `level` (rising), linearly interpolated."""
    for i in range(1, len(ys)):
        if ys[i] >= level > ys[i - 1]:
            return ts[i - 1] + (level - ys[i - 1]) / (ys[i] - ys[i - 1]) * (ts[i] - ts[i - 1])
    raise AssertionError("never reached")


# ------------------------------------------------------------------ rotors
def test_os4_rotors_hover_command_and_thrust_to_weight():
    s_h = M.hover_command(ROT, AF.mass_kg, AF.g_mps2)
    assert not 0.45 <= s_h <= 0.55  # thrust is quadratic in the rotor speed: not half the command
    assert 0.6 <= s_h <= 0.7 and s_h == pytest.approx(0.6532, abs=1e-4)
    assert M.thrust_to_weight(ROT, AF.mass_kg, AF.g_mps2) == pytest.approx(2.01, abs=0.01)
    assert M.hover_omega_radps(ROT, AF.mass_kg, AF.g_mps2) == pytest.approx(225.68, abs=0.01)
    # hover at the commanded speed carries the weight exactly, with no torque
    w = M.omega_command(ROT, s_h)
    thrust, tx, ty, tz = M.x_quad_wrench(ROT, AF.arm_m, (w, w, w, w))
    assert thrust == pytest.approx(AF.mass_kg * AF.g_mps2, rel=1e-12)
    assert (tx, ty, tz) == (0.0, 0.0, 0.0)
    # the airframe keeps the paper's mass and inertia
    assert (AF.mass_kg, AF.arm_m, AF.ix_kgm2, AF.iz_kgm2) == (0.65, 0.23, 7.5e-3, 1.3e-2)
    assert 0.5 < M.thr_mdl_fac_fit(ROT) < 0.8
    assert M.thr_mdl_fac_fit(M.Rotors(omega_min_radps=0.0)) == pytest.approx(1.0)  # T = k (w_max s)^2 exactly
    assert A.ap_hover_thrust(s_h, A.ApParams()) == pytest.approx(0.477, abs=1e-3)
    with pytest.raises(ValueError):
        M.Rotors(omega_min_radps=400.0)


def test_motor_lag_is_the_exact_discrete_solution():
    w0, s_cmd = 100.0, 0.9
    w_cmd = M.omega_command(ROT, s_cmd)
    w = (w0,) * 4
    for n in range(1, 41):
        w = M.motor_step(ROT, w, (s_cmd,) * 4, DT)
        exact = w_cmd + (w0 - w_cmd) * math.exp(-n * DT / ROT.tau_up_s)
        assert w[0] == pytest.approx(exact, rel=1e-13)
    # exact for any step: ten steps of 1 ms are one step of 10 ms
    ten = (w0,) * 4
    for _ in range(10):
        ten = M.motor_step(ROT, ten, (s_cmd,) * 4, DT)
    assert M.motor_step(ROT, (w0,) * 4, (s_cmd,) * 4, 10 * DT)[0] == pytest.approx(ten[0], rel=1e-13)
    # slowing down uses tau_down (Gazebo: 25 ms)
    down = M.motor_step(ROT, (300.0,) * 4, (0.0,) * 4, DT)[0]
    assert down == pytest.approx(ROT.omega_min_radps + (300.0 - 48.0) * math.exp(-DT / 0.025), rel=1e-13)
    # 63 % of a step in one time constant
    w = (w0,) * 4
    for _ in range(25):
        w = M.motor_step(ROT, w, (s_cmd,) * 4, ROT.tau_up_s / 25)
    assert (w[0] - w0) / (w_cmd - w0) == pytest.approx(1.0 - math.exp(-1.0), rel=1e-9)


def test_ardupilot_sitl_slew_alternative():
    s = (0.0, 1.0, 0.5, 0.5)
    out = M.slew_step(s, (1.0, 0.0, 0.5, 0.52), DT, ROT.slew_per_s)
    assert out == pytest.approx((0.15, 0.85, 0.5, 0.52))
    n = 0
    while s[0] < 1.0:
        s = M.slew_step(s, (1.0, 0.0, 0.5, 0.5), DT, ROT.slew_per_s)
        n += 1
    assert n == 7  # the full range in 6.7 ms at 150/s


def test_x_geometry_matches_the_allocators_sign_conventions():
    """A small torque command through PX4's mix gives, at steady rotor speeds, a torque about that axis only."""
    c = M.hover_command(ROT, AF.mass_kg, AF.g_mps2)
    _, base_x, base_y, base_z = M.x_quad_wrench(ROT, AF.arm_m, (M.omega_command(ROT, c),) * 4)
    for axis in range(3):
        tau = [0.0, 0.0, 0.0]
        tau[axis] = 0.05
        u, unalloc = AL.px4_allocate(c, tuple(tau))  # type: ignore[arg-type]
        assert unalloc == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)
        w = tuple(M.omega_command(ROT, ui) for ui in u)
        wrench = M.x_quad_wrench(ROT, AF.arm_m, w)  # type: ignore[arg-type]
        assert wrench[1 + axis] > 0.0
        others = [wrench[1 + j] for j in range(3) if j != axis]
        assert others == pytest.approx([0.0, 0.0], abs=1e-12)
    # ArduCopter's factors are PX4's, scaled: the same motor order and directions
    for ap_f, px_f, k in ((AL.AP_ROLL, AL.PX4_ROLL, 0.5 / AL.S), (AL.AP_PITCH, AL.PX4_PITCH, 0.5 / AL.S),
                          (AL.AP_YAW, AL.PX4_YAW, 0.5)):
        assert ap_f == pytest.approx(tuple(k * v for v in px_f))
    assert M.frd_to_flu((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)
    assert M.net_rotor_speed((1.0, 2.0, 3.0, 4.0)) == -4.0


# ------------------------------------------------------------------ thrust models
@given(u=unit, f=unit)
def test_px4_thrust_model_round_trip(u: float, f: float):
    s = AL.px4_thrust_to_command(u, f)
    assert 0.0 <= s <= 1.0 + 1e-12
    assert AL.px4_command_to_thrust(s, f) == pytest.approx(u, abs=1e-12)
    assert AL.px4_thrust_to_command(AL.px4_command_to_thrust(u, f), f) == pytest.approx(u, abs=1e-9)
    assert AL.px4_thrust_to_command(-u, f) == -s  # odd, as PX4's for reversible motors


def test_px4_thrust_model_matches_px4s_formula():
    for f in (0.0, 0.3, 0.65, 1.0):
        for u in (0.0, 0.1, 0.5, 0.9, 1.0):
            s = AL.px4_thrust_to_command(u, f)
            if f == 0.0:
                assert s == u
            elif u > 0.0:
                a, b = f, 1.0 - f
                assert s == pytest.approx(-b / (2 * a) + math.sqrt(b * b / (4 * a * a) + u / a), rel=1e-12)


@given(t=unit, e=st.floats(0.05, 1.0))
def test_ardupilot_thrust_linearization_round_trip(t: float, e: float):
    act = AL.ap_thrust_to_actuator(t, e, 0.15, 0.95)
    assert 0.15 <= act <= 0.95 + 1e-12
    assert AL.ap_actuator_to_thrust(act, e, 0.15, 0.95) == pytest.approx(t, abs=1e-12)
    r = (act - 0.15) / 0.8
    assert (1.0 - e) * r + e * r * r == pytest.approx(t, abs=1e-12)  # the curve it linearizes


def test_ardupilot_thrust_linearization_defaults():
    assert AL.ap_thrust_to_actuator(0.0) == 0.15 and AL.ap_thrust_to_actuator(1.0) == pytest.approx(0.95)
    assert AL.ap_thrust_to_actuator(0.5, expo=0.0) == pytest.approx(0.55)
    # expo 0.65: half thrust needs 64.8 % of the spin range, the root of 0.35 r + 0.65 r^2 = 0.5
    assert (AL.ap_thrust_to_actuator(0.5) - 0.15) / 0.8 == pytest.approx(0.6482, abs=1e-4)


# ------------------------------------------------------------------ PX4 allocator
torques = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5))


@settings(max_examples=400)
@given(c=unit, tau=torques, airmode=st.sampled_from((0, 1, 2)))
def test_px4_allocator_outputs_in_range_and_saturation_reported(c: float, tau: tuple[float, float, float],
                                                                airmode: int):
    u, un = AL.px4_allocate(c, tau, airmode)
    assert all(0.0 <= ui <= 1.0 for ui in u)
    _, delivered = AL.px4_allocated(u)
    assert un == pytest.approx(tuple(t - d for t, d in zip(tau, delivered)), abs=1e-15)
    pos, neg = AL.saturation(un)
    for i in range(3):
        assert pos[i] == (un[i] > AL.FLT_EPSILON) and neg[i] == (un[i] < -AL.FLT_EPSILON)
        assert not (pos[i] and neg[i])


@settings(max_examples=400)
@given(c=unit, tau=torques)
def test_px4_allocator_is_exact_when_nothing_saturates(c: float, tau: tuple[float, float, float]):
    """No saturation at any stage: the outputs are the plain mix, bit for bit. PX4 mixes roll/pitch without yaw
    first (MC_AIRMODE 0 and 1), so that intermediate must fit too (below: it is desaturated even if yaw would
    have brought it back)."""
    mix = AL.px4_mix(c, tau)
    rp = AL.px4_mix(c, (tau[0], tau[1], 0.0))
    fits = all(0.0 <= m <= 1.0 for m in mix)
    for airmode in (0, 1, 2):
        if not (fits and (airmode == 2 or all(0.0 <= m <= 1.0 for m in rp))):
            continue
        u, un = AL.px4_allocate(c, tau, airmode)
        assert u == mix  # every desaturation gain is zero
        pos, neg = AL.saturation(un)
        assert not any(pos) and not any(neg)


def test_px4_allocator_desaturates_roll_pitch_before_yaw_is_added():
    """PX4's sequential order: roll/pitch/thrust first, yaw after. Here motor 4 is at -0.10 without yaw and
    +0.02 with it: airmode 0 still gives up roll/pitch (and reports it); airmode 2 mixes all at once."""
    c, tau = 0.25, (0.25, 0.25, -0.125)
    assert all(0.0 <= m <= 1.0 for m in AL.px4_mix(c, tau)) and min(AL.px4_mix(c, (0.25, 0.25, 0.0))) < 0.0
    _, un = AL.px4_allocate(c, tau, 0)
    assert un[0] > 0.01 and AL.saturation(un)[0][0]
    u, un = AL.px4_allocate(c, tau, 2)
    assert u == AL.px4_mix(c, tau) and max(abs(e) for e in un) < 1e-12


@settings(max_examples=400)
@given(c=unit, tr=st.floats(-1.5, 1.5), tp=st.floats(-1.5, 1.5))
def test_px4_allocator_keeps_roll_pitch_by_lowering_the_collective(c: float, tr: float, tp: float):
    """MC_AIRMODE 0: when some collective c' <= c fits roll and pitch in [0, 1], they are delivered exactly."""
    rp = AL.px4_mix(0.0, (tr, tp, 0.0))
    lo, hi = min(rp), max(rp)
    feasible = -lo <= min(c, 1.0 - hi) - 1e-12
    u, un = AL.px4_allocate(c, (tr, tp, 0.0), 0)
    if feasible:
        assert abs(un[0]) < 1e-12 and abs(un[1]) < 1e-12
        coll, _ = AL.px4_allocated(u)
        assert coll <= c + 1e-12  # the collective only fell
    if c + hi <= 1.0 and c + lo >= 0.0:
        assert AL.px4_allocated(u)[0] == pytest.approx(c, abs=1e-12)


@settings(max_examples=600)
@given(c=unit, tau=torques)
def test_px4_allocator_gives_up_yaw_before_roll_pitch(c: float, tau: tuple[float, float, float]):
    """Roll/pitch are never cut while yaw is delivered in full, whenever roll/pitch alone fit; yaw only shrinks."""
    rp = AL.px4_mix(0.0, (tau[0], tau[1], 0.0))
    if not -min(rp) <= min(c, 1.0 - max(rp)) - 1e-12:
        return
    u, un = AL.px4_allocate(c, tau, 0)
    _, (_, _, dy) = AL.px4_allocated(u)
    if abs(un[0]) > 1e-12 or abs(un[1]) > 1e-12:
        assert abs(un[2]) > 1e-12
    assert abs(dy) <= abs(tau[2]) + 1e-12 and dy * tau[2] >= -1e-15  # yaw shrinks toward zero, keeps its sign
    # roll/pitch fitting at this collective and yaw within reach (the 15 % yaw margin above the top, the
    # collective then lowered): everything is delivered
    full = AL.px4_mix(c, tau)
    rp_c = AL.px4_mix(c, (tau[0], tau[1], 0.0))
    if (0.0 <= min(rp_c) and max(rp_c) <= 1.0 and max(full) <= 1.0 + AL.MINIMUM_YAW_MARGIN and min(full) >= 0.0
            and max(full) - min(full) <= 1.0):
        assert max(abs(e) for e in un) < 1e-12


def _px4_literal(c: float, tau: tuple[float, float, float], airmode: int) -> list[float]:
    """ControlAllocationSequentialDesaturation, transcribed loop for loop with PX4's own signs (thrust_z column
    -1, control -c, `increase_only` returning on a negative gain), as a reference for the vectorized version."""
    mix = {"r": list(AL.PX4_ROLL), "p": list(AL.PX4_PITCH), "y": list(AL.PX4_YAW), "t": [-1.0] * 4}
    sp = {"r": tau[0], "p": tau[1], "y": tau[2], "t": -c}
    amin, amax = [0.0] * 4, [1.0] * 4

    def gain(v: list[float], u: list[float]) -> float:
        k_min = k_max = 0.0
        for i in range(4):
            if abs(v[i]) < 0.2:
                continue
            if u[i] < amin[i]:
                k = (amin[i] - u[i]) / v[i]
                k_min, k_max = min(k_min, k), max(k_max, k)
            if u[i] > amax[i]:
                k = (amax[i] - u[i]) / v[i]
                k_min, k_max = min(k_min, k), max(k_max, k)
        return k_min + k_max

    def desat(u: list[float], v: list[float], increase_only: bool = False) -> None:
        g = gain(v, u)
        if increase_only and g < 0.0:
            return
        for i in range(4):
            u[i] += g * v[i]
        g = 0.5 * gain(v, u)
        for i in range(4):
            u[i] += g * v[i]

    def mix_yaw(u: list[float]) -> None:
        for i in range(4):
            u[i] += mix["y"][i] * sp["y"]
        prev = amax[:]
        for i in range(4):
            amax[i] += (amax[i] - amin[i]) * 0.15
        desat(u, mix["y"])
        amax[:] = prev
        desat(u, mix["t"], True)

    axes = ("r", "p", "t") if airmode in (0, 1) else ("r", "p", "y", "t")
    u = [sum(mix[a][i] * sp[a] for a in axes) for i in range(4)]
    if airmode == 0:
        desat(u, mix["t"], True)
        desat(u, mix["r"])
        desat(u, mix["p"])
        mix_yaw(u)
    elif airmode == 1:
        desat(u, mix["t"])
        mix_yaw(u)
    else:
        desat(u, mix["t"])
        desat(u, mix["y"])
    return [min(max(x, 0.0), 1.0) for x in u]


@settings(max_examples=400)
@given(c=unit, tau=torques, airmode=st.sampled_from((0, 1, 2)))
def test_px4_allocator_matches_a_literal_port(c: float, tau: tuple[float, float, float], airmode: int):
    u, _ = AL.px4_allocate(c, tau, airmode)
    assert list(u) == pytest.approx(_px4_literal(c, tau, airmode), abs=1e-12)


def test_px4_allocator_priorities_examples():
    # high collective: thrust gives way to roll (airmode 0 lowers it)
    u, un = AL.px4_allocate(0.9, (0.3, 0.0, 0.0), 0)
    assert max(abs(e) for e in un) < 1e-12 and max(u) == pytest.approx(1.0)
    # low collective: airmode 0 does not raise it, roll gives way
    u, un = AL.px4_allocate(0.05, (0.3, 0.0, 0.0), 0)
    assert un[0] > 0.1 and min(u) >= 0.0
    # airmode 1 raises it and keeps roll
    u, un = AL.px4_allocate(0.05, (0.3, 0.0, 0.0), 1)
    assert abs(un[0]) < 1e-12 and AL.px4_allocated(u)[0] > 0.05
    # yaw gives way to roll/pitch
    u, un = AL.px4_allocate(0.5, (0.6, 0.0, 0.4), 0)
    assert abs(un[0]) < 1e-12 and un[2] > 0.1
    with pytest.raises(ValueError):
        AL.px4_allocate(0.5, (0.0, 0.0, 0.0), 3)


# ------------------------------------------------------------------ ArduCopter mixer
@settings(max_examples=300)
@given(tau=torques, thr=unit)
def test_ardupilot_mixer_bounds_limits_and_exact_when_unsaturated(tau: tuple[float, float, float], thr: float):
    avg_max = AL.ap_throttle_avg_max(thr, 0.48, 0.5)
    out, (lr, lp, ly, _, _) = AL.ap_mix(tau[0], tau[1], tau[2], thr, avg_max)
    assert all(-1e-12 <= o <= 1.0 + 1e-12 for o in out)
    plain = [thr + tau[0] * r + tau[1] * p + tau[2] * y for r, p, y in zip(AL.AP_ROLL, AL.AP_PITCH, AL.AP_YAW)]
    if not (lr or lp or ly):
        # roll, pitch and yaw delivered exactly; only the throttle may have moved
        shift = out[0] - plain[0]
        assert [o - pl for o, pl in zip(out, plain)] == pytest.approx([shift] * 4, abs=1e-12)
    if all(0.0 <= pl <= 1.0 for pl in plain) and abs(tau[2]) <= 0.2 and thr <= 0.5:
        assert list(out) == pytest.approx(plain, abs=1e-12)


def _ap_literal(roll: float, pitch: float, yaw: float, thr: float, avg_max: float) -> list[float]:
    """AP_MotorsMatrix::output_armed_stabilizing for a quad X, transcribed branch for branch (no boost)."""
    limit = {"rp": False, "y": False}
    if thr <= 0.0:
        thr = 0.0
    if thr >= 1.0:
        thr = 1.0
    avg_max = min(max(avg_max, thr), 1.0)
    out = [roll * r + pitch * p for r, p in zip(AL.AP_ROLL, AL.AP_PITCH)]
    rp_low, rp_high = min([1.0, *out]), max([-1.0, *out])
    best = min(0.5, avg_max)
    yaw_allowed = max(min(best + rp_low, 1.0 - (best + rp_high)), 0.2)
    if abs(yaw) > yaw_allowed:
        yaw = min(max(yaw, -yaw_allowed), yaw_allowed)
        limit["y"] = True
    out = [o + yaw * y for o, y in zip(out, AL.AP_YAW)]
    rpy_low, rpy_high = min([1.0, *out]), max([-1.0, *out])
    scale = 1.0
    if rpy_high - rpy_low > 1.0:
        scale = 1.0 / (rpy_high - rpy_low)
    if avg_max + rpy_low < 0:
        scale = min(scale, -avg_max / rpy_low)
    rpy_high *= scale
    rpy_low *= scale
    best = -rpy_low
    adj = thr - best
    if scale < 1.0:
        adj = 0.0
    elif adj < 0.0:
        adj = 0.0
    elif adj > 1.0 - (best + rpy_high):
        adj = 1.0 - (best + rpy_high)
    return [best + adj + scale * o for o in out]


@settings(max_examples=300)
@given(tau=torques, thr=unit)
def test_ardupilot_mixer_matches_a_literal_port(tau: tuple[float, float, float], thr: float):
    avg_max = AL.ap_throttle_avg_max(thr, 0.48, 0.5)
    out, _ = AL.ap_mix(tau[0], tau[1], tau[2], thr, avg_max)
    assert list(out) == pytest.approx(_ap_literal(tau[0], tau[1], tau[2], thr, avg_max), abs=1e-12)


# ------------------------------------------------------------------ PX4 attitude controller
def _ideal_rate_loop(q0: tuple[float, ...], q_sp: tuple[float, ...], t_end: float, dt: float,
                     p: X.Px4Params = P4) -> tuple[list[float], list[tuple[float, float, float, float]]]:
    """The attitude loop at 1/dt with a perfect rate loop: the body turns at the setpoint, held over each step."""
    q = q0
    ts, qs = [0.0], [q0]
    for k in range(round(t_end / dt)):
        q = X.q_integrate(q, X.px4_attitude(p, q, q_sp), dt)  # type: ignore[arg-type]
        ts.append((k + 1) * dt)
        qs.append(q)  # type: ignore[arg-type]
    return ts, qs  # type: ignore[return-value]


@pytest.mark.parametrize("axis,gain", [(0, 6.5), (1, 6.5), (2, 2.8)])
def test_px4_attitude_loop_time_constant_is_one_over_p(axis: int, gain: float):
    step = [0.0, 0.0, 0.0]
    step[axis] = rad(2.0)
    q_sp = quat_from_euler(*step)
    ts, qs = _ideal_rate_loop((1.0, 0.0, 0.0, 0.0), q_sp, 6.0 / gain, ATT_DT)
    moved = [angle_of(q) / rad(2.0) for q in qs]
    assert t_cross(ts, moved, 1.0 - math.exp(-1.0)) == pytest.approx(1.0 / gain, rel=0.05)
    assert moved[-1] == pytest.approx(1.0, abs=0.01)
    for q in qs:  # a single-axis step stays on its axis
        e = euler_from_quat(q)
        assert [e[j] for j in range(3) if j != axis] == pytest.approx([0.0, 0.0], abs=1e-9)


def test_px4_attitude_large_step_follows_the_nonlinear_closed_form():
    """30 deg roll (193 deg/s at first, under the 220 deg/s limit): the error e obeys de/dt = -2 P sin(e/2),
    tan(e/4) = tan(e0/4) exp(-P t)."""
    e0 = rad(30.0)
    ts, qs = _ideal_rate_loop((1.0, 0.0, 0.0, 0.0), quat_from_euler(e0, 0.0, 0.0), 1.0, DT)
    for t, q in zip(ts, qs):
        exact = 4.0 * math.atan(math.tan(e0 / 4.0) * math.exp(-6.5 * t))
        assert e0 - angle_of(q) == pytest.approx(exact, abs=0.005 * e0)


def test_px4_attitude_rate_limits_yaw_weight_and_feedforward():
    level = (1.0, 0.0, 0.0, 0.0)
    r = X.px4_attitude(P4, level, quat_from_euler(rad(90.0), 0.0, 0.0))
    assert r == pytest.approx((rad(220.0), 0.0, 0.0))
    r = X.px4_attitude(P4, level, quat_from_euler(0.0, 0.0, rad(170.0)))
    assert r == pytest.approx((0.0, 0.0, rad(200.0)))
    # the yaw gain divided by the weight: the effective small-angle yaw gain is MC_YAW_P
    r = X.px4_attitude(P4, level, quat_from_euler(0.0, 0.0, rad(1.0)))
    assert r[2] / rad(1.0) == pytest.approx(2.8, rel=1e-4)
    # yaw-rate feedforward about world z, expressed in the body frame
    assert X.px4_attitude(P4, level, level, 0.5) == pytest.approx((0.0, 0.0, 0.5))
    phi = rad(20.0)
    q = quat_from_euler(phi, 0.0, 0.0)
    assert X.px4_attitude(P4, q, q, 0.5) == pytest.approx((0.0, 0.5 * math.sin(phi), 0.5 * math.cos(phi)))
    # reduced attitude: with a large yaw error the tilt still converges as fast as alone
    both = quat_from_euler(rad(20.0), 0.0, rad(60.0))
    ts, qs = _ideal_rate_loop(level, both, 0.3, ATT_DT)
    _, qs_roll = _ideal_rate_loop(level, quat_from_euler(rad(20.0), 0.0, 0.0), 0.3, ATT_DT)
    k = round(1.0 / 6.5 / ATT_DT)
    tilt = math.acos(X.q_dcm_z(qs[k])[2])
    assert tilt == pytest.approx(angle_of(qs_roll[k]), rel=0.05)
    # the degenerate case (desired thrust axis opposite) falls back to the full attitude
    r = X.px4_attitude(P4, level, (0.0, 1.0, 0.0, 0.0))
    assert all(math.isfinite(v) for v in r) and r[0] == pytest.approx(rad(220.0))


# ------------------------------------------------------------------ PX4 gyro filters and rate PID
def test_px4_biquad_is_butterworth_and_resets_to_steady_state():
    f = X.biquad_lowpass(X.RATE_LOOP_HZ, 30.0)
    z = np.exp(1j * 2 * np.pi * np.array([0.0, 30.0]) / X.RATE_LOOP_HZ)
    h = (f.b0 + f.b1 / z + f.b2 / z**2) / (1 + f.a1 / z + f.a2 / z**2)
    assert abs(h[0]) == pytest.approx(1.0, abs=1e-12) and abs(h[1]) == pytest.approx(math.sqrt(0.5), abs=1e-12)
    st_ = X.biquad_reset(f, 2.0)
    _, y = X.biquad_apply(f, st_, 2.0)
    assert y == pytest.approx(2.0, abs=1e-14)
    assert X.biquad_lowpass(X.RATE_LOOP_HZ, 300.0) == X.Biquad(1.0, 0.0, 0.0, 0.0, 0.0)  # above Nyquist: off


def test_px4_gyro_pipeline_rate_and_acceleration():
    g = X.px4_gyro_init(P4, (0.0, 0.0, 0.0), RATE_DT)
    slope = 2.0  # rad/s^2 ramp on roll
    for k in range(1, 200):
        g, rate, acc = X.px4_gyro_step(P4, g, (slope * k * RATE_DT, 0.0, 0.0), RATE_DT)
    assert acc[0] == pytest.approx(slope, rel=1e-6)
    # a 2-pole Butterworth at 30 Hz lags a ramp by sqrt(2) / (2 pi 30) s
    lag = math.sqrt(2.0) / (2.0 * math.pi * 30.0)
    assert rate[0] == pytest.approx(slope * (199 * RATE_DT - lag), rel=2e-3)


def test_px4_rate_pid_closed_form_integrator_and_saturation():
    p = X.Px4Params(MC_YAW_TQ_CUTOFF=0.0)
    s = X.Px4RateState()
    e = (0.5, -0.2, 0.3)
    s1, tq = X.px4_rate_step(p, s, e, (0.0, 0.0, 0.0), (1.0, 2.0, 3.0), RATE_DT)
    # P e + I (zero before the first update) - D w_dot
    assert tq == pytest.approx((0.15 * 0.5 - 0.003, 0.15 * -0.2 - 0.006, 0.2 * 0.3))
    i_factor = 1.0 - (0.5 / math.radians(400.0)) ** 2
    assert s1.integral[0] == pytest.approx(i_factor * 0.2 * 0.5 * RATE_DT, rel=1e-12)
    for _ in range(20000):
        s = X.px4_rate_step(p, s, e, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), RATE_DT)[0]
    assert s.integral == pytest.approx((0.3, -0.3, 0.3))  # MC_*R_INT_LIM
    # saturated positive on roll: a positive error no longer integrates, a negative one does
    s2, _ = X.px4_rate_step(p, s1, e, (0.0,) * 3, (0.0,) * 3, RATE_DT, sat_pos=(True, False, False))
    assert s2.integral[0] == s1.integral[0] and s2.integral[1] != s1.integral[1]
    s3, _ = X.px4_rate_step(p, s1, (-0.5, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, RATE_DT, sat_pos=(True, False, False))
    assert s3.integral[0] < s1.integral[0]
    # landed: frozen
    assert X.px4_rate_step(p, s1, e, (0.0,) * 3, (0.0,) * 3, RATE_DT, landed=True)[0].integral == s1.integral
    # the yaw torque low-pass: first order at MC_YAW_TQ_CUTOFF 2 Hz
    y = X.Px4RateState()
    n = round(1.0 / (2.0 * math.pi * 2.0) / RATE_DT)
    for _ in range(n):
        y, tq = X.px4_rate_step(X.Px4Params(MC_YAWRATE_I=0.0), y, (0.0, 0.0, 1.0), (0.0,) * 3, (0.0,) * 3, RATE_DT)
    assert tq[2] / 0.2 == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)


# ------------------------------------------------------------------ ArduCopter attitude controller and PID
def test_ardupilot_sqrt_controller_closed_form():
    p, a = 4.5, 9.6
    lin = a / p**2
    assert A.sqrt_controller(0.5 * lin, p, a, 0.0) == pytest.approx(0.5 * lin * p)
    assert A.sqrt_controller(3.0 * lin, p, a, 0.0) == pytest.approx(math.sqrt(2 * a * 2.5 * lin))
    assert A.sqrt_controller(-3.0 * lin, p, a, 0.0) == pytest.approx(-math.sqrt(2 * a * 2.5 * lin))
    assert A.sqrt_controller(lin * (1 + 1e-9), p, a, 0.0) == pytest.approx(lin * p, rel=1e-6)  # continuous
    assert A.sqrt_controller(0.01, 1000.0, 0.0, 0.002) == pytest.approx(5.0)  # never more than |e| / dt
    for out in (0.1, 1.0, 5.0, -3.0):
        e = A.inv_sqrt_controller(out, p, a)
        assert A.sqrt_controller(e, p, a, 0.0) == pytest.approx(out, rel=1e-9)


def _ap_target_roll(step_deg: float, t_end: float) -> tuple[list[float], list[float], list[float]]:
    """ArduCopter's shaped target for a roll step, the body following the target exactly."""
    s = A.ap_attitude_init((1.0, 0.0, 0.0, 0.0))
    qd = quat_from_euler(rad(step_deg), 0.0, 0.0)
    ts, angles, rates = [0.0], [0.0], [0.0]
    for k in range(round(t_end / AP_DT)):
        s, qd, _, _ = A.ap_input_quaternion(AP, s, qd, (0.0, 0.0, 0.0), s.target, 0.0, AP_DT)
        ts.append((k + 1) * AP_DT)
        angles.append(A.to_axis_angle(s.target)[0])
        rates.append(s.ang_vel_target[0])
    return ts, angles, rates


def test_ardupilot_shaped_response_is_first_order_with_input_tc():
    ts, ang, _ = _ap_target_roll(1.0, 1.0)
    y = [a / rad(1.0) for a in ang]
    assert t_cross(ts, y, 1.0 - math.exp(-1.0)) == pytest.approx(AP.ATC_INPUT_TC, rel=0.05)
    for t, v in zip(ts, y):
        assert v == pytest.approx(1.0 - math.exp(-t / AP.ATC_INPUT_TC), abs=0.03)
        assert v <= 1.0 + 1e-12


def test_ardupilot_shaped_response_respects_the_acceleration_limit():
    ts, ang, rates = _ap_target_roll(60.0, 2.0)
    acc = AP.accel_max_radss[0]
    assert acc == pytest.approx(rad(1100.0))
    steps = [abs(b - a) for a, b in zip(rates, rates[1:])]
    assert max(steps) <= acc * AP_DT * (1 + 1e-9)
    assert max(steps) == pytest.approx(acc * AP_DT)  # the start is acceleration limited
    assert max(ang) <= rad(60.0) + 1e-9 and ang[-1] == pytest.approx(rad(60.0), abs=rad(0.05))
    # far from the setpoint the rate is the square-root law's sqrt(2 a (e - lin/2)), lin = a TC^2
    lin = acc * AP.ATC_INPUT_TC**2
    k = max(range(len(rates)), key=lambda i: rates[i])
    assert rates[k] <= math.sqrt(2 * acc * (rad(60.0) - ang[k - 1] - lin / 2)) + 1e-9


def test_ardupilot_rate_pid_filters_and_integrator_hold():
    p = A.ApParams()
    s = A.ApPidState()
    s, out = A.ap_rate_step(p, s, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (False,) * 3, AP_DT)
    # fresh: target and error taken as they are, derivative zero, then I += ki e dt
    assert out[0] == pytest.approx(0.135 * 1.0 + 0.135 * 1.0 * AP_DT)
    # next: FLTT 20 Hz moves the target filter by alpha toward a new target
    a = AP_DT / (AP_DT + 1.0 / (2.0 * math.pi * 20.0))
    s2, _ = A.ap_rate_step(p, s, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), (False,) * 3, AP_DT)
    assert s2.target[0] == pytest.approx(1.0 + a * 1.0)
    assert s2.derivative[0] == pytest.approx(a * (a * 1.0) / AP_DT)  # D on the filtered error
    # limited: the integrator holds when it would grow, shrinks when it would shrink
    held, _ = A.ap_rate_step(p, s, (1.0, 0.0, 0.0), (0.0,) * 3, (True, False, False), AP_DT)
    assert held.integrator[0] == s.integrator[0]
    shrunk, _ = A.ap_rate_step(p, s, (-5.0, 0.0, 0.0), (0.0,) * 3, (True, False, False), AP_DT)
    assert shrunk.integrator[0] < s.integrator[0]
    for _ in range(5000):
        s, _ = A.ap_rate_step(p, s, (3.0, 0.0, 0.0), (0.0,) * 3, (False,) * 3, AP_DT)
    assert s.integrator[0] == pytest.approx(0.5)  # IMAX


# ------------------------------------------------------------------ closed loop on the rigid body
def _q_ned(s: tuple[float, ...]) -> tuple[float, float, float, float]:
    return quat_from_euler(*euler_nwu_to_ned(s[0], s[2], s[4]))


def _gyro_frd(s: tuple[float, ...]) -> tuple[float, float, float]:
    return s[1], -s[3], -s[5]  # the paper model's rates (Euler rates), FLU -> FRD


def _apply(model: Model, s: tuple[float, ...], omega: tuple[float, ...]) -> tuple[float, ...]:
    thrust, tx, ty, tz = M.x_quad_wrench(ROT, AF.arm_m, omega)  # type: ignore[arg-type]
    fx, fy, fz = M.frd_to_flu((tx, ty, tz))
    return model.rk4(s, thrust, fx / AF.arm_m, fy / AF.arm_m, fz, DT)  # type: ignore[arg-type]


def _px4_fly(step: tuple[float, float, float], t_end: float) -> tuple[list[float], list[float], dict[str, Any]]:
    model = Model(AF)
    s = at_rest((0.0, 0.0, 10.0), 0.0)
    omega = (M.hover_omega_radps(ROT, AF.mass_kg, AF.g_mps2),) * 4
    gyro = X.px4_gyro_init(P4, _gyro_frd(s), RATE_DT)
    rs = X.Px4RateState()
    q_sp = quat_from_euler(*step)
    rate_sp, cmd = (0.0, 0.0, 0.0), (P4.MPC_THR_HOVER,) * 4
    sat_p, sat_n = (False,) * 3, (False,) * 3
    ts, roll, info = [], [], {"saturated": False, "lo": 1.0, "hi": 0.0}
    for k in range(round(t_end / DT)):
        if k % round(ATT_DT / DT) == 0:
            rate_sp = X.px4_attitude(P4, _q_ned(s), q_sp)
        if k % round(RATE_DT / DT) == 0:
            gyro, rate, acc = X.px4_gyro_step(P4, gyro, _gyro_frd(s), RATE_DT)
            rs, torque = X.px4_rate_step(P4, rs, rate_sp, rate, acc, RATE_DT, sat_p, sat_n)
            cmd, unalloc = X.px4_motor_commands(P4, P4.MPC_THR_HOVER, torque)
            sat_p, sat_n = AL.saturation(unalloc)
            info["saturated"] |= any(sat_p) or any(sat_n)
            info["lo"], info["hi"] = min(info["lo"], *cmd), max(info["hi"], *cmd)
        s_next = _apply(model, s, omega)
        omega = M.motor_step(ROT, omega, cmd, DT)
        s = s_next
        ts.append((k + 1) * DT)
        roll.append(s[0])
    return ts, roll, info


def test_px4_chain_tracks_a_10_deg_roll_step_without_saturation():
    ts, roll, info = _px4_fly((rad(10.0), 0.0, 0.0), 1.5)
    y = [r / rad(10.0) for r in roll]
    assert not info["saturated"] and 0.0 < info["lo"] and info["hi"] < 1.0
    t63 = t_cross(ts, y, 1.0 - math.exp(-1.0))
    assert 1.0 / 6.5 * 0.9 < t63 < 1.0 / 6.5 * 1.25  # measured 0.152 s: the rate loop adds almost nothing
    assert max(y) < 1.02  # no overshoot to speak of
    settled = [v for t, v in zip(ts, y) if t >= 1.0]
    assert min(settled) > 0.95 and max(settled) < 1.05


def test_ardupilot_chain_tracks_a_10_deg_roll_step_without_limits():
    model = Model(AF)
    s = at_rest((0.0, 0.0, 10.0), 0.0)
    omega = (M.hover_omega_radps(ROT, AF.mass_kg, AF.g_mps2),) * 4
    gs = A.ap_gyro_init(AP, _gyro_frd(s), AP_DT)
    att, pid = A.ap_attitude_init(_q_ned(s)), A.ApPidState()
    qd = quat_from_euler(rad(10.0), 0.0, 0.0)
    target, cmd, lim = (0.0, 0.0, 0.0), (M.hover_command(ROT, AF.mass_kg, AF.g_mps2),) * 4, (False,) * 3
    thr = AP.MOT_THST_HOVER
    ts, y, limited = [], [], False
    for k in range(1500):
        if k % round(AP_DT / DT) == 0:
            gs, gyro = A.ap_gyro_step(AP, gs, _gyro_frd(s), AP_DT)
            pid, out = A.ap_rate_step(AP, pid, target, gyro, lim, AP_DT)  # the rate loop runs first
            thrusts, lims = AL.ap_mix(out[0], out[1], out[2], thr, AL.ap_throttle_avg_max(thr, thr, 0.5))
            lim = lims[:3]
            limited |= any(lims)
            cmd = tuple(AL.ap_thrust_to_actuator(t) for t in thrusts)
            att, qd, target, _ = A.ap_input_quaternion(AP, att, qd, (0.0, 0.0, 0.0), _q_ned(s), gyro[2], AP_DT)
        s_next = _apply(model, s, omega)
        omega = M.motor_step(ROT, omega, cmd, DT)  # type: ignore[arg-type]
        s = s_next
        ts.append((k + 1) * DT)
        y.append(s[0] / rad(10.0))
    assert not limited
    t63 = t_cross(ts, y, 1.0 - math.exp(-1.0))
    assert AP.ATC_INPUT_TC < t63 < AP.ATC_INPUT_TC + 0.08  # measured 0.204 s: shaper plus the loops' lag
    assert max(y) < 1.08
    settled = [v for t, v in zip(ts, y) if t >= 1.0]
    assert min(settled) > 0.95 and max(settled) < 1.05


# ------------------------------------------------------------------ vectorized == scalar
N = 64


def _rng() -> np.random.Generator:
    return np.random.default_rng(20240607)


def _each(fn: Any, *arrays: np.ndarray) -> list[Any]:
    """fn on each vehicle's floats."""
    return [fn(*(float(a[i]) if np.ndim(a) == 1 else tuple(float(v) for v in a[:, i]) for a in arrays))
            for i in range(N)]


def _col(a: np.ndarray, i: int) -> tuple[float, ...]:
    """Vehicle i's components as Python floats."""
    return tuple(float(v) for v in a[:, i])


def _flat(x: Any) -> list[Any]:
    if isinstance(x, tuple | list):
        return [v for item in x for v in _flat(item)]
    if hasattr(x, "__dataclass_fields__"):
        return [v for name in x.__dataclass_fields__ for v in _flat(getattr(x, name))]
    return [x]


def _same(vec: Any, scalars: list[Any], exact: bool = True) -> None:
    cols = np.array([np.broadcast_to(np.asarray(v, dtype=float), (N,)) for v in _flat(vec)])
    rows = np.array([[float(v) for v in _flat(s)] for s in scalars]).T
    if exact:
        assert np.array_equal(cols, rows)
    else:
        np.testing.assert_allclose(cols, rows, rtol=1e-12, atol=1e-12)


def test_vectorized_allocation_thrust_curves_and_motors_equal_scalar():
    r = _rng()
    c = r.uniform(0, 1, N)
    tau = r.uniform(-1.2, 1.2, (3, N))
    for airmode in (0, 1, 2):
        vec = AL.px4_allocate(c, tuple(tau), airmode, np)
        _same(vec, _each(lambda c_, t_: AL.px4_allocate(c_, t_, airmode), c, tau))  # noqa: B023
    u = r.uniform(-1, 1, N)
    _same(AL.px4_thrust_to_command(u, 0.4, np), _each(lambda u_: AL.px4_thrust_to_command(u_, 0.4), u))
    _same(AL.ap_thrust_to_actuator(c, xp=np), _each(AL.ap_thrust_to_actuator, c))
    _same(AL.ap_actuator_to_thrust(c, xp=np), _each(AL.ap_actuator_to_thrust, c))
    thr = r.uniform(0, 1, N)
    avg = AL.ap_throttle_avg_max(thr, 0.48, 0.5, np)
    _same(AL.ap_mix(tau[0], tau[1], tau[2], thr, avg, 200, np),
          _each(lambda a, b, c_, t_, m_: AL.ap_mix(a, b, c_, t_, m_), tau[0], tau[1], tau[2], thr, avg))
    w = r.uniform(40, 330, (4, N))
    s = r.uniform(-0.1, 1.1, (4, N))
    _same(M.motor_step(ROT, tuple(w), tuple(s), DT, np), _each(lambda w_, s_: M.motor_step(ROT, w_, s_, DT), w, s))
    _same(M.slew_step(tuple(s), tuple(w / 330), DT, 150.0, np),
          _each(lambda a, b: M.slew_step(a, b, DT, 150.0), s, w / 330))
    _same(M.x_quad_wrench(ROT, 0.23, tuple(w)), _each(lambda w_: M.x_quad_wrench(ROT, 0.23, w_), w))
    _same(A.sqrt_controller(u, 4.5, 9.6, AP_DT, np), _each(lambda e: A.sqrt_controller(e, 4.5, 9.6, AP_DT), u))


def test_vectorized_rate_loops_equal_scalar():
    r = _rng()
    gyro0 = r.normal(0, 1, (3, N))
    sp = r.normal(0, 2, (3, N))
    samples = [r.normal(0, 1, (3, N)) for _ in range(30)]
    sat = r.uniform(-0.01, 0.01, (3, N))
    landed = r.uniform(0, 1, N) < 0.2

    def px4_run(xp: Any, g0: Any, sp_: Any, smp: list[Any], un: Any, ld: Any) -> Any:
        g = X.px4_gyro_init(P4, tuple(g0), RATE_DT)
        rs = X.Px4RateState()
        pos, neg = AL.saturation(tuple(un))
        out = None
        for x in smp:
            g, rate, acc = X.px4_gyro_step(P4, g, tuple(x), RATE_DT)
            rs, out = X.px4_rate_step(P4, rs, tuple(sp_), rate, acc, RATE_DT, pos, neg, ld, xp)
        return rs, out, g

    vec = px4_run(np, gyro0, sp, samples, sat, landed)
    scal = [px4_run(SCALAR, _col(gyro0, i), _col(sp, i), [_col(x, i) for x in samples], _col(sat, i),
                    bool(landed[i])) for i in range(N)]
    _same(vec, scal)

    def ap_run(xp: Any, g0: Any, sp_: Any, smp: list[Any], lim: Any) -> Any:
        gs = A.ap_gyro_init(AP, tuple(g0), AP_DT)
        s = A.ApPidState()
        out = None
        for x in smp:
            gs, gyro = A.ap_gyro_step(AP, gs, tuple(x), AP_DT)
            s, out = A.ap_rate_step(AP, s, tuple(sp_), gyro, lim, AP_DT, xp)
        return s, out

    lim = tuple(r.uniform(0, 1, (3, N)) < 0.5)
    vec = ap_run(np, gyro0, sp, samples, lim)
    scal = [ap_run(SCALAR, _col(gyro0, i), _col(sp, i), [_col(x, i) for x in samples],
                   tuple(bool(v[i]) for v in lim)) for i in range(N)]
    _same(vec, scal)


def _random_quats(r: np.random.Generator, spread: float) -> np.ndarray:
    q = np.vstack([np.ones(N), r.normal(0, spread, (3, N))])
    return q / np.linalg.norm(q, axis=0)


def test_vectorized_attitude_controllers_equal_scalar():
    r = _rng()
    q, q_sp = _random_quats(r, 0.6), _random_quats(r, 0.6)
    q_sp[:, 0] = -q_sp[:, 0]  # the other sign of the same rotation
    q_sp[:, 1] = (0.0, 1.0, 0.0, 0.0)  # desired thrust axis opposite
    yaw_ff = r.normal(0, 1, N)
    vec = X.px4_attitude(P4, tuple(q), tuple(q_sp), yaw_ff, np)
    _same(vec, _each(lambda a, b, c: X.px4_attitude(P4, a, b, c), q, q_sp, yaw_ff), exact=False)
    assert np.all(np.isfinite(np.array(vec)))

    def ap_run(xp: Any, qb: Any, qd: Any, rate: Any) -> Any:
        s = A.ap_attitude_init(qb)
        outs = []
        for _ in range(5):
            s, qd, rt, ta = A.ap_input_quaternion(AP, s, qd, rate, qb, rate[2], AP_DT, xp)
            outs.append((rt, ta))
        return s, qd, outs

    rates = r.normal(0, 0.5, (3, N))
    vec = ap_run(np, tuple(q), tuple(q_sp), tuple(rates))
    scal = [ap_run(SCALAR, _col(q, i), _col(q_sp, i), _col(rates, i)) for i in range(N)]
    _same(vec, scal, exact=False)


# ------------------------------------------------------------------ parameters
def test_parameter_names_defaults_and_tables():
    t = X.px4_param_table(X.Px4Params())
    assert t["MC_ROLL_P"] == (6.5, X.MAV_PARAM_TYPE_REAL32) and t["MC_AIRMODE"] == (0.0, X.MAV_PARAM_TYPE_INT32)
    assert {"MC_ROLLRATE_P", "MC_PITCHRATE_D", "MC_YAWRATE_K", "MC_RR_INT_LIM", "IMU_GYRO_CUTOFF",
            "IMU_DGYRO_CUTOFF", "MPC_THR_HOVER", "THR_MDL_FAC", "MC_YAW_WEIGHT"} <= set(t)
    assert X.Px4Params().MPC_THR_HOVER == 0.5 and P4.MPC_THR_HOVER == pytest.approx(0.653, abs=1e-3)
    assert all(len(name) <= 16 for name in t)  # MAVLink's param_id
    a = A.ap_param_table(A.ApParams())
    assert a["ATC_INPUT_TC"] == (0.15, A.MAV_PARAM_TYPE_REAL32) and a["ATC_RATE_FF_ENAB"][1] == A.MAV_PARAM_TYPE_INT8
    assert a["MOT_YAW_HEADROOM"] == (200.0, A.MAV_PARAM_TYPE_INT16)
    assert all(len(name) <= 16 for name in a)
    with pytest.raises(ValueError):
        X.Px4Params(MC_AIRMODE=3)
    with pytest.raises(ValueError):
        A.ApParams(MOT_SPIN_MIN=0.96)
    with pytest.raises(AttributeError):
        X.Px4Params().MC_ROLL_P = 1.0  # type: ignore[misc]
