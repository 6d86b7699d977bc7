"""The fleet engine against batch: the same missions flown both ways give the same flights; and the fleet is
deterministic (same inputs, same outputs; a mission's flight does not depend on its fleet mates).

Tolerances. The required bounds are 1 ms in every arrival time and 1 cm in position. Both engines run the same
closed loop in float64; batch also passes every value through MAVLink's float32 fields (telemetry, setpoint
quaternion, distances), the fleet does not. That rounding (relative 6e-8, i.e. ~1.5e-6 m at 25 m, ~4e-9 m near
the goal) is the whole expected difference: measured up to 2.2e-7 s in arrival and 5.2e-7 m in position in still
air, 4.7e-7 s and 2.4e-6 m in the weather mission. So besides the required bounds the test holds them to
SAME_LOOP_S / SAME_LOOP_M, 20x the measured gap:
tight enough to catch a dropped term (logn without dK_r/dt moves the paper scenario's arrivals by 1.2 ms and an
N = 5 mission's by 11 ms; a one-tick shift of the start moves them by ~20 ms).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import pytest

from mission.engines.batch import Batch
from mission.engines.fleet import fly_fleet
from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.setup import build
from mission.spec.schema import Environment, GustSpec, MissionError, Sensors, load, random_mission
from mission.sweep.engine import SweepJob
from mission.sweep.runner import add_sweep_parser, plan_sweep

ISSUE_S, ISSUE_M = 1e-3, 1e-2
SAME_LOOP_S, SAME_LOOP_M = 1e-5, 5e-5

BASE = load(None)


def _headings(m, degs: tuple[float, ...]):  # noqa: ANN001, ANN202
    """`m` with initial unicycle headings away from the goal (gamma0 != 0)."""
    return replace(m, vehicles=tuple(replace(v, heading_deg=d) for v, d in zip(m.vehicles, degs)))


STILL = [(replace(BASE, law="paper"), True), (replace(BASE, law="logn"), True), (replace(BASE, law="paper"), False),
         (replace(random_mission(BASE, 2, 11), law="paper"), True),
         (replace(_headings(random_mission(BASE, 3, 12), (40.0, -120.0, 170.0)), law="logn"), True),
         (replace(random_mission(BASE, 4, 13), law="logn"), True),
         (replace(random_mission(BASE, 5, 14), law="paper"), False)]
WINDY = Environment(wind_mps=6.0, wind_dir_deg=270.0, turbulence="light", gusts=(GustSpec(5.0, 4.0, 2.0, 200.0),),
                    seed=3)
WEATHER = [(replace(BASE, law="logn", environment=WINDY, sensors=Sensors(preset="rtk")), True),
           # gps: 5 Hz error redraws, 100 ms latency; UAV 1 (spawned at 0.1 m) meets the ground; time limit
           (replace(BASE, law="logn", sensors=Sensors(preset="gps"), time_limit_s=40.0), True),
           # mocap: redraws faster than the samples, 10 ms latency; 3 UAVs, no protocol, in the wind
           (replace(random_mission(BASE, 3, 7), law="logn", environment=WINDY, sensors=Sensors(preset="mocap")),
            False)]


def _fly_both(cases: list, batch_flight) -> list[tuple[dict, dict, dict, dict]]:  # noqa: ANN001
    """(batch metrics, fleet metrics, batch traces, fleet traces) per case; the fleet flies all cases at once, batch
    each once per session (the paper scenario's flights are shared with the tests that read them)."""
    fleet = Fleet(build([m for m, _ in cases], [p for _, p in cases]))
    rows = fleet.run()
    out = []
    for i, (m, protocol) in enumerate(cases):
        b, metrics = batch_flight(m, protocol)
        out.append((metrics, rows[i], b.traces, fleet.traces(i)))
    return out


def _compare(b: dict, f: dict, bt: dict, ft: dict) -> tuple[float, float]:
    """Worst arrival gap [s] and position gap [m]; everything else that must be equal, asserted."""
    assert f.keys() == b.keys()
    for key in ("uavs", "arrived_all", "failures", "sim_time_s", "start_s", "radii_m", "law", "protocol"):
        assert f[key] == b[key], key
    dt = 0.0
    for r, per in b["arrival_s"].items():
        for vid, t in per.items():
            assert (t is None) == (f["arrival_s"][r][vid] is None), (r, vid)
            if t is not None:
                dt = max(dt, abs(t - f["arrival_s"][r][vid]))
    dp = 0.0
    for vid, tr in ft.items():
        ref = {round(t * 1000): p for t, p in zip(bt[vid].t_s, bt[vid].pos_m)}
        assert len(tr.t_s) > 1000
        for t, p in zip(tr.t_s, tr.pos_m):
            dp = max(dp, math.dist(p, ref[round(t * 1000)]))  # every fleet sample has batch's twin
    return dt, dp


@pytest.mark.parametrize("cases", [STILL, WEATHER], ids=["still", "weather"])
def test_fleet_flies_the_missions_batch_flies(cases: list, batch_flight) -> None:  # noqa: ANN001
    """Paper scenario (paper, logn, no protocol), random N = 2..5 missions (one with headings away from the
    goal), and in weather: windy (6 m/s, light Dryden, a gust) + rtk, gps (ground contact, time limit), windy +
    mocap N = 3 without the protocol: arrivals within 1 ms and positions within 1 cm of batch, sample for sample."""
    for b, f, bt, ft in _fly_both(cases, batch_flight):
        dt, dp = _compare(b, f, bt, ft)
        assert dt <= ISSUE_S and dp <= ISSUE_M
        assert dt <= SAME_LOOP_S and dp <= SAME_LOOP_M, (b["mission"], dt, dp)


def test_fleet_is_deterministic_and_missions_do_not_interact() -> None:
    """Same inputs, same outputs (bit for bit but the wall time); a mission flown alone or among others: the same.
    The first 6, 10 and 8 s of three flights (a row's bits need no arrival; the missions end at different steps,
    so one that ended must not move the others)."""
    cases = [(replace(m, time_limit_s=t), p) for (m, p), t in zip((STILL[1], STILL[5], WEATHER[0]), (6.0, 10.0, 8.0))]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows]  # noqa: E731
    once = strip(Fleet(build([m for m, _ in cases], [p for _, p in cases])).run())
    again = strip(Fleet(build([m for m, _ in cases], [p for _, p in cases])).run())
    assert once == again
    alone = strip(Fleet(build([cases[1][0]], [cases[1][1]])).run())
    assert alone == [once[1]]


def _jobs(*argv: str) -> list[SweepJob]:
    """The jobs of `rendezvous sweep ARGV` (mission/sweep/runner.py's plan)."""
    ap = argparse.ArgumentParser()
    add_sweep_parser(ap.add_subparsers())
    return plan_sweep(ap.parse_args(["sweep", *argv])).jobs


def test_fly_fleet_gives_one_batch_row_per_job_in_order() -> None:
    """fly_fleet (the sweep engine): a result per job in job order, batch's keys; chunks do not change a row; a
    job the fleet cannot fly is its exception (refused before flying, or failing while the fleet is built), the
    others fly. The chunks and the failures on the first 8 s of the flights (a row's bits need no arrival)."""
    rows = fly_fleet(_jobs("--uavs", "2", "--seeds", "1-2", "--time-limit", "40"))  # paper s1, s2, logn s1, s2
    assert [(r["mission"], r["law"]) for r in rows] == [("random-n2-s1", "paper"), ("random-n2-s2", "paper"),
                                                          ("random-n2-s1", "logn"), ("random-n2-s2", "logn")]
    assert all(r["arrived_all"] and r["clock"] == "fleet" for r in rows)
    jobs = _jobs("--uavs", "2", "--seeds", "1-2", "--time-limit", "8")
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_time_s"} for r in rs]  # noqa: E731
    whole = fly_fleet(jobs)
    assert strip(whole) == strip(fly_fleet(jobs, chunk_vehicles=2))
    batch = Batch(jobs[0].mission()).run()
    assert rows[0].keys() == whole[0].keys() == batch.keys()

    class Landing(SweepJob):
        def mission(self):  # noqa: ANN202
            return replace(super().mission(), land_after_s=1.0)

    class Unkeyed(SweepJob):
        def mission(self):  # noqa: ANN202
            return replace(super().mission(), key_file="/nonexistent/rendezvous.key")

    impaired = _jobs("--uavs", "2", "--seeds", "3", "--law", "logn", "--impair", "loss=0.3")[0]
    out = fly_fleet([Landing(*jobs[0].__dict__.values()), jobs[1], Unkeyed(*jobs[2].__dict__.values()), impaired])
    assert isinstance(out[0], MissionError) and "land_after_s" in str(out[0])
    assert isinstance(out[2], OSError | ValueError) and "rendezvous.key" in str(out[2])
    assert isinstance(out[3], ValueError) and "impair" in str(out[3])
    assert strip([out[1]]) == strip([whole[1]])


def test_fleet_refuses_what_it_does_not_model() -> None:
    with pytest.raises(MissionError, match="land_after_s"):
        build([replace(BASE, land_after_s=2.0)], [True])
    with pytest.raises(MissionError, match="start_s"):
        build([replace(BASE, start_s=0.1)], [True])
    ardu = replace(BASE, vehicles=(BASE.vehicles[0], replace(BASE.vehicles[1], autopilot="ardupilot")))
    with pytest.raises(MissionError, match="PX4 vehicles only"):
        build([ardu], [True])
