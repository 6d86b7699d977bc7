"""Taking off from the ground: while the vehicle says it is on the ground (EXTENDED_SYS_STATE ON_GROUND) the
setpoint's tilt is limited to PX4's MPC_TILTMAX_LND (12 deg; companion/core.py, translation.py `landed_tilt`),
else PX4's rate loop fights the ground contact with full torque, the allocator cuts the collective below the
weight and the vehicle never leaves. The fleet does the same from the same landed state."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from companion.control.translation import LANDED_TILT_RAD, landed_tilt, thrust_axis
from mission.engines.batch import Batch
from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.setup import build
from mission.spec import overrides
from mission.spec.schema import MissionError, load, random_mission

SAME_LOOP_S, SAME_LOOP_M = 1e-5, 5e-5  # tests/test_fleet.py's bounds


def _ground(loop: str, hover: float | None = None):  # noqa: ANN202
    """The reproduction: random N = 4 (seed 13), logn, every UAV spawned on the ground."""
    m = random_mission(load(None), 4, 13)
    m = replace(m, vehicles=tuple(replace(v, start_m=(v.start_m[0], v.start_m[1], 0.0)) for v in m.vehicles),
                law="logn", time_limit_s=40.0)
    if hover is not None:
        m = replace(m, px4_params=(("MPC_THR_HOVER", hover),))
    return overrides.apply(m, inner_loop=loop)


def test_the_tilt_is_limited_on_the_ground_only() -> None:
    """Beyond the limit: the thrust direction's tilt at the limit, its azimuth kept; within it: the same bits."""
    phi, theta, psi = math.radians(25.0), math.radians(-20.0), 0.7
    p, t = landed_tilt(phi, theta, psi)
    e, e0 = thrust_axis(p, t, psi), thrust_axis(phi, theta, psi)
    assert math.acos(e[2]) == pytest.approx(LANDED_TILT_RAD, abs=1e-12)
    assert math.atan2(e[1], e[0]) == pytest.approx(math.atan2(e0[1], e0[0]), abs=1e-12)
    small = (math.radians(5.0), math.radians(-6.0), 0.7)
    assert landed_tilt(*small) == small[:2]


@pytest.mark.parametrize("loop", ["px4", "ideal"])
def test_every_uav_takes_off_and_arrives(loop: str) -> None:
    """PX4's loop: without the limit UAVs 1 and 2 stay at z = 0 for good; with it every UAV is up (5 cm) by
    2.2 s (start 2 s) and all arrive. The ideal loop flies it as well."""
    b = Batch(_ground(loop))
    r = b.run()
    assert r["arrived_all"], r["arrival_s"]
    for tr in b.traces.values():
        up = next(t for t, p in zip(tr.t_s, tr.pos_m) if p[2] > 0.05)
        assert up <= 2.25


@pytest.mark.parametrize("loop, hover", [("px4", 0.5), ("ideal", None)])
def test_the_fleet_takes_off_as_batch(loop: str, hover: float | None) -> None:
    """The fleet from the ground (PX4's rotors spun up by the hold, the tilt limited where the plant is landed,
    which batch's EXTENDED_SYS_STATE says at the same sample) within the ideal loop's bounds."""
    m = _ground(loop, hover)
    b = Batch(m)
    br = b.run()
    fleet = Fleet(build([m], [True]))
    (f,) = fleet.run()
    assert f["arrived_all"] and br["arrived_all"]
    dt = max(abs(t - f["arrival_s"][r][v]) for r, per in br["arrival_s"].items() for v, t in per.items())
    dp = 0.0
    for vid, tr in fleet.traces(0).items():
        ref = {round(t * 1000): p for t, p in zip(b.traces[vid].t_s, b.traces[vid].pos_m)}
        dp = max(dp, *(math.dist(p, ref[round(t * 1000)]) for t, p in zip(tr.t_s, tr.pos_m)))
    assert dt <= SAME_LOOP_S and dp <= SAME_LOOP_M, (dt, dp)


def test_the_fleet_refuses_a_takeoff_it_does_not_fly() -> None:
    """At the true hover batch's hold lifts PX4 vehicles a hair before the start; ArduCopter's rotors spin up in
    it: the fleet refuses both rather than fly something else."""
    with pytest.raises(MissionError, match="MPC_THR_HOVER"):
        build([_ground("px4")], [True])
    m = _ground("ideal")
    m = overrides.apply(replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles)),
                        inner_loop="ardupilot")
    with pytest.raises(MissionError, match="ArduCopter"):
        build([m], [True])
