"""The project's unicycle (companion/control/rendezvous.py, polar form) against the independent Cartesian one of
tests/reference.py, alone and with a held gain: the reference each UAV tracks, on paths the full-loop tests do not
fly (initial headings away from the goal, delta crossing +-pi, the gain's whole range)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.control import rendezvous as rv

sys.path.insert(0, str(Path(__file__).parent))
import reference as ref  # noqa: E402

# Measured 2026-12-15, worst case over the cases below (-10, 12 at 45 deg, K = 1.6): position 7.0e-8 m, velocity
# 3.1e-8 m/s, acceleration 4.8e-8 m/s^2, i.e. the project's RK4 at 20 ms (local error ~ (omega dt)^5 / 120 with
# omega up to ~3 rad/s) against an adaptive RK 5(4) at rtol 1e-10. Tolerances ~3x.
POS_TOL_M = 2e-7
VEL_TOL_MPS = 1e-7
ACC_TOL_MPS2 = 1.5e-7

CASES = [
    ((4.0, -20.0), None, 1.0),  # paper UAV 1, heading at the goal
    ((8.0, 20.0), None, 1.3),  # paper UAV 2, amplified
    ((15.0, -0.5), 0.0, 1.0),  # heading away from the goal (gamma0 = 3.11): delta runs past pi (continuous lift)
    ((-10.0, 12.0), math.radians(45.0), 1.6),  # gamma0 = -1.66 at the upper clip: accelerations up to 13 m/s^2
    ((-3.0, -4.0), math.radians(180.0), 0.7),  # gamma0 = -2.21, attenuated
]


@pytest.mark.parametrize(("start", "heading", "k"), CASES)
def test_unicycle_reference_matches_cartesian_integration(start: tuple[float, float], heading: float | None,
                                                         k: float) -> None:
    """rv.step + rv.reference over 30 s at 50 Hz give the position, velocity and acceleration of the Cartesian
    unicycle of eq 38 (tests/reference.py) within POS_TOL_M, VEL_TOL_MPS, ACC_TOL_MPS2 at every sample."""
    g = rv.UnicycleGains()
    ts, pos, vel, acc = ref.unicycle(start, heading, k, 30.0)
    s = rv.polar_from_start(start, (0.0, 0.0), heading)
    worst = np.zeros(3)
    deltas = []
    for i in range(len(ts)):
        r = rv.reference(s, k, g, (0.0, 0.0))
        worst = np.maximum(worst, [math.dist(r.pos_xy_m, pos[i]), math.dist(r.vel_xy_mps, vel[i]),
                                   math.dist(r.acc_xy_mps2, acc[i])])
        deltas.append(s.delta_rad)
        s = rv.step(s, k, g, ts[1] - ts[0])
    assert worst[0] <= POS_TOL_M and worst[1] <= VEL_TOL_MPS and worst[2] <= ACC_TOL_MPS2, worst
    assert math.hypot(*pos[-1]) < 0.1 * math.hypot(*start)  # it did regulate towards the goal
    if start == (15.0, -0.5):
        assert max(deltas) > math.pi  # the case exercises delta beyond the atan2 branch
