"""The fleet engine on the autopilots' own inner loops (PX4's, ArduCopter's: simlink/physics/rotorcraft.py's tick
functions called with numpy) against batch, the pieces the fleet adds pinned to their scalar originals, and what
the fleet refuses rather than fly as something else.

Tolerances. The fleet flies the simulator's loops with numpy; batch flies them on floats behind MAVLink's
float32 fields (setpoint quaternion and thrust, telemetry, MPC_THR_HOVER). The loops' arithmetic is the same
(+ - * / sqrt min max and selections give numpy the scalar bits); the attitude controllers' and the plant's
acos/asin/sin/cos may differ by an ulp, and float32 rounds at 6e-8 relative, as for the ideal loop: so the
ideal loop's bounds of tests/test_fleet.py hold (SAME_LOOP_S 1e-5 s, SAME_LOOP_M 5e-5 m; measured here at most
1.6e-7 s and 1.1e-6 m, px4 and ardupilot, paper scenario and N = 4). The saturation counts are integers of the
same decisions: equal. The attitude error and tilt are within 1e-3 deg (measured 6e-6 and 3e-5 deg: float32
telemetry against the fleet's float32 record of its float64 state).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.frames import quat_from_euler
from mission.analysis import metrics as mx
from mission.engines.batch import Batch
from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.hover import FIRST_GATED_MS
from mission.engines.fleet.setup import build, loop_key
from mission.spec import overrides
from mission.spec.schema import MissionError, load, random_mission
from mission.spec.simbuild import vehicle_configs
from simlink.autopilot import allocation as AL
from simlink.physics import rotorcraft as R

SAME_LOOP_S, SAME_LOOP_M = 1e-5, 5e-5  # tests/test_fleet.py's bounds for the ideal loop
HOVER_SAME = 1e-6  # the companions' hover reports (float32 of the estimate) fleet against batch
ANGLE_DEG = 1e-3
BASE = load(None)


def _on(m, loop: str):  # noqa: ANN001, ANN202
    """Mission m with every vehicle on `loop` (ArduCopter vehicles for ArduCopter's loop)."""
    if loop == "ardupilot":
        m = replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles))
    return overrides.apply(m, inner_loop=loop)


@pytest.mark.parametrize("loop", ["px4", "ardupilot"])
def test_fleet_flies_the_inner_loops_batch_flies(loop: str, batch_flight) -> None:  # noqa: ANN001
    """Paper scenario and a random N = 4 logn mission on each autopilot's own loop, flown as one fleet: arrivals
    and every position sample as batch's (the ideal loop's bounds), the inner-loop metrics batch reports."""
    cases = [_on(BASE, loop), _on(replace(random_mission(BASE, 4, 13), law="logn"), loop)]
    fleet = Fleet(build(cases, [True, True]))
    rows = fleet.run()
    for i, m in enumerate(cases):
        b, br = batch_flight(m)  # the paper flight on each loop is shared with test_inner_loop_flights
        f = rows[i]
        assert f.keys() == br.keys() and f["arrived_all"] and br["arrived_all"]
        dt = max(abs(t - f["arrival_s"][r][v]) for r, per in br["arrival_s"].items() for v, t in per.items())
        dp = 0.0
        for vid, tr in fleet.traces(i).items():
            ref = {round(t * 1000): p for t, p in zip(b.traces[vid].t_s, b.traces[vid].pos_m)}
            dp = max(dp, *(math.dist(p, ref[round(t * 1000)]) for t, p in zip(tr.t_s, tr.pos_m)))
        assert dt <= SAME_LOOP_S and dp <= SAME_LOOP_M, (m.name, dt, dp)
        assert f["motor_saturation_fraction"] == br["motor_saturation_fraction"]
        assert {v: h["vehicle"] for v, h in f["hover_thrust"].items()} == \
            {v: h["vehicle"] for v, h in br["hover_thrust"].items()}
        _same_hover_estimates(fleet, i, b, f, br)
        # batch's companions fuse from the tick after the fleet's FIRST_GATED_MS (the hold replayed at rest)
        assert {c.est.hover.first_ms for c in b.companions} == {FIRST_GATED_MS[loop] + 20}
        for key in ("attitude_error_rms_deg", "max_tilt_deg"):
            for vid, x in br[key].items():
                assert f[key][vid] == pytest.approx(x, abs=ANGLE_DEG), (key, vid)


def _same_hover_estimates(fleet: Fleet, i: int, b, f: dict, br: dict) -> None:  # noqa: ANN001
    """The companions' last "hover" report (float32) as batch's within 1e-6 (measured: equal), and the metrics."""
    for vid, tr in fleet.traces(i).items():
        ref = b.traces[vid].hover_companion
        assert ref is not None and tr.hover_companion == pytest.approx(ref, abs=HOVER_SAME), vid
    assert f["hover_thrust"] == br["hover_thrust"]


def test_fleet_flies_the_hover_estimate_batch_flies() -> None:
    """The hover thrust estimator flown. "on" (PX4, the paper scenario and a random N = 4 mission): the estimate
    is flown from the first fused interval, the flights as batch's within the ideal loop's bounds (measured
    4.6e-8 s, 7.0e-7 m), the reports equal. A wrong MPC_THR_HOVER (0.5, PX4 hovering at 0.653) in "auto": in the
    air it would move the vehicles in the hold before the start, which the fleet does not fly (refused); on the
    ground (it stays there through the hold) the estimate engages once airborne and is flown: arrivals as batch's
    within 1e-4 s (measured 3.0e-6 s; the wrong prior flown instead moves them by 7.6 ms), the engaged estimate
    within 2 % of the true hover (measured 0.6532) and of batch's within 2e-5 (measured 2.1e-6), and the flights
    as batch's within the ideal loop's bounds, the take-off from the ground included (measured 1.6e-7 s,
    1.8e-7 m; tests/test_takeoff.py)."""
    from companion.control import hover as hv

    px4 = _on(BASE, "px4")
    cases = [px4, _on(replace(random_mission(BASE, 4, 13), law="logn"), "px4")]
    fs = build(cases, [True, True])
    fs.companions = [replace(c, hover_estimator="on") for c in fs.companions]
    fleet = Fleet(fs)
    rows = fleet.run()
    for i, m in enumerate(cases):
        b = Batch(m)
        for c in b.companions:
            c.est.hover_mode = "on"
            c.est.hover = hv.start("on", c.est.hover.prior)
        br = b.run()
        assert rows[i]["arrived_all"] and br["arrived_all"]
        dt, dp = _differences(fleet, i, b, rows[i], br)
        assert dt <= SAME_LOOP_S and dp <= SAME_LOOP_M, (m.name, dt, dp)
        _same_hover_estimates(fleet, i, b, rows[i], br)
        assert {c.est.hover.engaged_ms for c in b.companions} == {FIRST_GATED_MS["px4"] + 20}
    with pytest.raises(MissionError, match="MPC_THR_HOVER"):
        build([replace(px4, px4_params=(("MPC_THR_HOVER", 0.5),))], [True])
    r4 = cases[1]
    m = replace(r4, px4_params=(("MPC_THR_HOVER", 0.5),),
                vehicles=tuple(replace(v, start_m=(v.start_m[0], v.start_m[1], 0.0)) for v in r4.vehicles))
    fleet = Fleet(build([m], [True]))
    (f,) = fleet.run()
    b = Batch(m)
    br = b.run()
    engaged = [c.est.hover.engaged_ms is not None for c in b.companions]
    assert sum(engaged) >= 2, engaged
    traces = fleet.traces(0)
    for v, on in zip(m.vehicles, engaged):
        if on:
            true = br["hover_thrust"][str(v.id)]["vehicle"]  # the plant's (0.6532)
            assert traces[v.id].hover_companion == pytest.approx(true, rel=0.02)
            assert traces[v.id].hover_companion == pytest.approx(b.traces[v.id].hover_companion, abs=2e-5)
            for r, per in br["arrival_s"].items():
                assert f["arrival_s"][r][str(v.id)] == pytest.approx(per[str(v.id)], abs=1e-4)
    dt, dp = _differences(fleet, 0, b, f, br)
    assert dt <= SAME_LOOP_S and dp <= SAME_LOOP_M, (dt, dp)


def _differences(fleet: Fleet, i: int, b, f: dict, br: dict) -> tuple[float, float]:  # noqa: ANN001
    """The largest arrival [s] and position [m] differences of fleet mission i against batch."""
    dt = max(abs(t - f["arrival_s"][r][v]) for r, per in br["arrival_s"].items() for v, t in per.items())
    dp = 0.0
    for vid, tr in fleet.traces(i).items():
        ref = {round(t * 1000): p for t, p in zip(b.traces[vid].t_s, b.traces[vid].pos_m)}
        dp = max(dp, *(math.dist(p, ref[round(t * 1000)]) for t, p in zip(tr.t_s, tr.pos_m)))
    return dt, dp


def test_the_fleets_attitude_error_is_the_metrics_one() -> None:
    """`Fleet._metrics` computes attitude_error_rms_deg on arrays; mission.analysis.metrics from the same traces
    (the per-sample Python) gives the same numbers to rounding."""
    m = replace(_on(random_mission(BASE, 2, 5), "px4"), time_limit_s=3.0)
    fleet = Fleet(build([m], [True]))
    (row,) = fleet.run()
    tr = fleet.traces(0)
    window = mx.flight_window(row["arrival_s"][mx.radius_key(min(m.radii_m))], m.start_s,
                              m.start_s + row["sim_time_s"])
    ref = mx.inner_loop_metrics(tr, window)["attitude_error_rms_deg"]
    assert set(ref) == set(row["attitude_error_rms_deg"])
    for vid, x in ref.items():
        assert x is not None and x > 0.0
        assert row["attitude_error_rms_deg"][vid] == pytest.approx(x, rel=1e-9)


def test_the_array_allocator_is_the_scalar_one() -> None:
    """px4_allocate on arrays (the unsaturated vehicles skip the passes, a few saturated ones on floats, many
    through numpy) gives every vehicle the scalar call's bits, outputs and unallocated torque."""
    rng = np.random.default_rng(7)
    for n, spread in ((300, 0.05), (300, 0.6), (5, 0.6)):  # mostly inside; many saturated; a few saturated
        c = rng.uniform(0.05, 0.98, n)
        tq = rng.normal(0.0, spread, (3, n))
        u, un = AL.px4_allocate(c, (tq[0], tq[1], tq[2]), 0, np)
        for i in range(n):
            su, sun = AL.px4_allocate(float(c[i]), (float(tq[0, i]), float(tq[1, i]), float(tq[2, i])))
            assert tuple(float(x[i]) for x in u) == su and tuple(float(x[i]) for x in un) == sun
    assert AL.SCALAR_BELOW < 300 * 0.2  # the many-saturated case took the numpy path (fraction saturated > 20 %)


def test_quat_ned_is_companion_frames_on_floats() -> None:
    rng = np.random.default_rng(3)
    for phi, th, psi in rng.uniform(-3.0, 3.0, (200, 3)):
        assert R.quat_ned(phi, th, psi) == quat_from_euler(phi, -th, -psi)


def test_fleet_refuses_what_it_cannot_fly_exactly() -> None:
    px4 = _on(BASE, "px4")
    mixed = replace(px4, vehicles=(px4.vehicles[0], replace(px4.vehicles[1], inner_loop="ideal")))
    with pytest.raises(MissionError, match="one inner loop"):
        build([mixed], [True])
    ardu_ideal = replace(BASE, vehicles=tuple(replace(v, autopilot="ardupilot") for v in BASE.vehicles))
    with pytest.raises(MissionError, match="PX4 vehicles only"):
        build([ardu_ideal], [True])
    with pytest.raises(MissionError, match="MPC_THR_HOVER"):  # it would move the vehicles in the hold
        build([replace(px4, px4_params=(("MPC_THR_HOVER", 0.5),))], [True])
    with pytest.raises(ValueError, match="one inner loop"):
        build([px4, BASE], [True, True])
    assert loop_key(px4) != loop_key(BASE) != loop_key(_on(BASE, "ardupilot"))
    assert loop_key(replace(px4, px4_params=(("MC_ROLL_P", 5.0),))) != loop_key(px4)
    # the true hover set by name is what the vehicle reports anyway: flown
    hover = vehicle_configs(px4)[0].px4_params.MPC_THR_HOVER
    build([replace(px4, px4_params=(("MPC_THR_HOVER", hover),))], [True])
