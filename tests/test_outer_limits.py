"""The outer-loop limits' roll-first tilt mode (companion/control/translation.py `_tilt_roll_first`, `[gains]
tilt_limit = "roll_first"`, ArduCopter's auto with the ceiling 0.85; docs/laws.md "Outer-loop limits"): no
bang-bang pitch, each angle at the per-angle limit, the paper's angles bit for bit inside it, the fleet's arrays
the companion's floats, and ten ArduCopter UAVs within the 1 % saturation target."""

from __future__ import annotations

import math
import random
from dataclasses import replace

import numpy as np
import pytest

from companion.control.translation import (
    TILT_ANGLES,
    TILT_ROLL_FIRST,
    TILT_VECTOR,
    TranslationGains,
    VehicleModel,
    attitude_thrust,
    control,
)
from mission.spec import overrides
from mission.spec.build import companion_config, outer_limits
from mission.spec.schema import MissionError, load

TG = TranslationGains()
MODEL = VehicleModel()
ROLL_FIRST = TranslationGains(thrust_max=0.85, tilt_mode=TILT_ROLL_FIRST)
LIM = math.radians(30.0)


def test_roll_first_has_no_bang_bang_pitch():
    """A saturated roll demand with a tiny pitch demand of either sign: the paper's clips put theta_d at +-30 deg
    by its sign, roll-first gives the tiny pitch (cos(phi_d) sin(theta_d) = the pitch demand), the roll at 30."""
    for psi in (0.0, 0.7, -2.0):
        c, s = math.cos(psi), math.sin(psi)
        for tiny in (-0.05, 0.05):
            acc = (25.0 * s + tiny * c, -25.0 * c + tiny * s)  # body y (roll) with a little of body x (pitch)
            args = ((0, 0, 1), (0, 0, 0), 0.0, 0.0, (0, 0), (0, 0), acc, 1.0, psi)
            paper = control(*args, TG, MODEL)
            att = control(*args, ROLL_FIRST, MODEL)
            assert abs(paper.theta_rad) == pytest.approx(LIM)
            assert abs(att.phi_rad) == pytest.approx(LIM) and abs(att.theta_rad) < math.radians(0.5)
            assert math.copysign(1, att.theta_rad) == math.copysign(1, tiny)
            u1 = att.thrust_norm * MODEL.max_thrust_n
            pitch_demand = MODEL.mass_kg * (acc[0] * c + acc[1] * s) / u1
            assert math.cos(att.phi_rad) * math.sin(att.theta_rad) == pytest.approx(pitch_demand, abs=1e-12)


def test_roll_first_keeps_the_per_angle_limit_and_the_paper_inside_it():
    rng = random.Random(5)
    for _ in range(300):
        args = ((0, 0, rng.uniform(0, 5)), (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3)),
                rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), (rng.uniform(-9, 9), rng.uniform(-9, 9)),
                (rng.uniform(-7, 7), rng.uniform(-7, 7)), (rng.uniform(-2, 2), rng.uniform(-2, 2)), 3.0,
                rng.uniform(-3, 3))
        att = control(*args, ROLL_FIRST, MODEL)
        assert abs(att.phi_rad) <= LIM and abs(att.theta_rad) <= LIM
        paper = control(*args, replace(TG, thrust_max=0.85), MODEL)
        if abs(paper.phi_rad) < LIM:  # the roll inside the limit: the paper's angles, bit for bit
            assert att == paper


def test_the_modes_on_arrays_of_vehicles_are_the_scalar_ones():
    """The fleet's form (numpy, a float mode code and a ceiling per vehicle, as fleet/setup.py's `uniform` gives
    them) agrees with the companion's floats vehicle by vehicle."""
    rng = np.random.default_rng(4)
    n = 96
    pos = (np.zeros(n), np.zeros(n), rng.uniform(0, 5, n))
    vel = tuple(rng.uniform(-3, 3, n) for _ in range(3))
    phi, theta, psi = rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-3, 3, n)
    ref = (rng.uniform(-9, 9, n), rng.uniform(-9, 9, n))
    vref = (rng.uniform(-7, 7, n), rng.uniform(-7, 7, n))
    aref = (rng.uniform(-2, 2, n), rng.uniform(-2, 2, n))
    mode = (np.arange(n) % 3).astype(float)
    ceiling = np.where(mode > 0, 0.9, 1.0)
    gains = replace(TG, thrust_max=ceiling, tilt_mode=mode)
    out = attitude_thrust(pos, vel, phi, theta, ref, vref, aref, 3.0, psi, gains, MODEL, xp=np)
    for i in range(n):
        g = replace(TG, thrust_max=float(ceiling[i]), tilt_mode=int(mode[i]))
        one = attitude_thrust(tuple(float(x[i]) for x in pos), tuple(float(x[i]) for x in vel), float(phi[i]),
                              float(theta[i]), (float(ref[0][i]), float(ref[1][i])),
                              (float(vref[0][i]), float(vref[1][i])), (float(aref[0][i]), float(aref[1][i])), 3.0,
                              float(psi[i]), g, MODEL)
        assert [float(o[i]) for o in out] == pytest.approx(list(one), abs=1e-12)
    for k in (TILT_ANGLES, TILT_VECTOR, TILT_ROLL_FIRST):  # one mode for all: its float code, as `uniform` gives
        one = attitude_thrust(pos, vel, phi, theta, ref, vref, aref, 3.0, psi,
                              replace(gains, tilt_mode=float(k)), MODEL, xp=np)
        sel = mode == k
        assert all(np.array_equal(np.asarray(a)[sel], np.asarray(b)[sel]) for a, b in zip(one, out))


def _ardupilot(m):  # noqa: ANN001, ANN202
    m = replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles))
    return overrides.apply(m, inner_loop="ardupilot")


def test_the_auto_limits_by_inner_loop():
    """ideal: the paper's clips (the pinned runs); px4: 0.9 and the vector; ardupilot: 0.85 and roll-first;
    roll_first as a mission value on any loop."""
    m = load(None)
    assert {outer_limits(m, v) for v in m.vehicles} == {(1.0, TILT_ANGLES)}
    px4 = overrides.apply(m, inner_loop="px4")
    assert {outer_limits(px4, v) for v in px4.vehicles} == {(0.9, TILT_VECTOR)}
    ap = _ardupilot(m)
    assert {(companion_config(ap, v.id).translation.thrust_max, companion_config(ap, v.id).translation.tilt_mode)
            for v in ap.vehicles} == {(0.85, TILT_ROLL_FIRST)}
    given = overrides.apply(m, tilt_limit="roll_first")
    assert {outer_limits(given, v) for v in given.vehicles} == {(1.0, TILT_ROLL_FIRST)}
    assert {outer_limits(overrides.apply(ap, tilt_limit="angles", thrust_max=0.9), v)
            for v in ap.vehicles} == {(0.9, TILT_ANGLES)}  # ArduCopter's former auto
    with pytest.raises(MissionError, match=r"^gains\.tilt_limit: must be one of auto, angles, vector, roll_first"):
        overrides.apply(m, tilt_limit="cone")
