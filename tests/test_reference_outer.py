"""The companion's outer loop (companion/control/translation.py: eqs 30-32 corrected, the exact inversion of eq 4,
the clips) against tests/reference.py's, written afresh as a thrust vector (desired acceleration -> force ->
thrust along the measured axis -> the axis that carries the horizontal force, seen from the desired heading ->
roll and pitch), on seeded random states far beyond the paper's flights: any yaw, both saturated and unsaturated
demands. The closed-loop comparisons (tests/test_run.py, tests/test_laws.py) fly psi_d = 0 only."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from companion.control import translation as tr

sys.path.insert(0, str(Path(__file__).parent))
import reference as ref  # noqa: E402

# Both sides evaluate one real function in float64. Every desired acceleration is a sum of a few terms of at most
# ~300 m/s^2 (4 x 50 m + 4 x 16 m/s + 10 m/s^2 here): rounding ~10 ulp of that, 6e-13 m/s^2; the unit axis' sines
# are m a / U1 with U1 >= m g / 10 whenever a tilt can be unclipped (below, smaller U1 only saturates), so
# <= 6e-13 / 0.98 = 6e-13, and an arcsine below the 30 deg clip has slope <= 1 / cos 30 deg = 1.15: ~1e-12 rad.
# Measured over these draws: 1.5e-14 rad and 5.3e-15 N (the worst cases are far from the bound). A misreading
# (a sign, a swapped axis, the yaw rotated the wrong way, the thrust divided before its clip) moves some angle
# by > 1e-3 rad on these draws.
ANGLE_TOL_RAD = 1e-12
THRUST_TOL_N = 1e-12
DRAWS = 4000


def _draw(rng: np.random.Generator) -> tuple:
    """A measured state and a reference: the tracking errors at full size or 1/20 of it (unsaturated demands)."""
    scale = 1.0 if rng.random() < 0.5 else 0.05
    pos = tuple(rng.uniform(-30.0, 30.0, 3))
    vel = tuple(scale * rng.uniform(-8.0, 8.0, 3))
    att = (rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-math.pi, math.pi))
    ref_pos = tuple(np.asarray(pos[:2]) + scale * rng.uniform(-20.0, 20.0, 2))
    ref_vel = tuple(scale * rng.uniform(-8.0, 8.0, 2))
    ref_acc = tuple(scale * rng.uniform(-10.0, 10.0, 2))
    z_ref = pos[2] + scale * rng.uniform(-5.0, 5.0)
    return pos, vel, att, (ref_pos, ref_vel, ref_acc), z_ref, rng.uniform(-math.pi, math.pi)


def test_reference_outer_loop_is_the_companions() -> None:
    """Attitude (roll, pitch, yaw) and thrust of both within ANGLE_TOL_RAD / THRUST_TOL_N on every draw, with each
    regime exercised: roll and pitch clipped and free, thrust clipped at both ends and free."""
    p, gains, model = ref.RefParams(), tr.TranslationGains(), tr.VehicleModel()
    assert (p.m, p.g, 2.0 * p.m * p.g, p.tilt_max) == (model.mass_kg, model.g_mps2, model.max_thrust_n,
                                                       gains.max_tilt_rad)
    assert (p.alt_d, p.xy_d) == (gains.altitude_poles, gains.xy_poles)
    rng = np.random.default_rng(20261215)
    regimes = {"roll clipped": 0, "roll free": 0, "pitch clipped": 0, "pitch free": 0, "thrust 0": 0,
               "thrust max": 0, "thrust free": 0}
    for _ in range(DRAWS):
        pos, vel, att, reference, z_ref, psi_d = _draw(rng)
        ours = tr.control(pos, vel, att[0], att[1], *reference, z_ref, psi_d, gains, model)
        u1, phi, theta, psi = ref.outer_loop(pos, vel, att, reference, z_ref, psi_d, p)
        case = (pos, vel, att, reference, z_ref, psi_d)
        assert abs(ours.thrust_norm * model.max_thrust_n - u1) <= THRUST_TOL_N, case
        assert abs(ours.phi_rad - phi) <= ANGLE_TOL_RAD and abs(ours.theta_rad - theta) <= ANGLE_TOL_RAD, case
        assert ours.psi_rad == psi == psi_d
        regimes["roll clipped" if abs(phi) == p.tilt_max else "roll free"] += 1
        regimes["pitch clipped" if abs(theta) == p.tilt_max else "pitch free"] += 1
        regimes["thrust 0" if u1 == 0.0 else "thrust max" if u1 == 2.0 * p.m * p.g else "thrust free"] += 1
    assert min(regimes.values()) >= DRAWS // 50, regimes
