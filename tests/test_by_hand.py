"""The by-hand recipe (README): `rendezvous sitl --vehicles 2` in one terminal and one `rendezvous companion` per
UAV in its own, every flag at its default but the ports (here ephemeral where the commands allow it), the embedded
paper mission: the simulator spawns the vehicles at that mission's starts, and the flight is the paper scenario
in real time. A companion whose vehicle is elsewhere says so in one line."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import wait_json
from realtime import events_of, stop

from mission.cli.companion import START_TOLERANCE_M, far_from_start
from mission.cli.main import _sitl_standalone, build_parser
from mission.spec.schema import load

PY = [sys.executable, "-m", "mission.cli"]
WITHIN = re.compile(r"within (?P<r>[\d.]+) m of the goal, (?P<after>[\d.]+) s after the start")


def test_standalone_sitl_spawns_where_the_companions_default_mission_starts() -> None:
    parser = build_parser()
    paper = load(None)
    two = _sitl_standalone(parser.parse_args(["sitl", "--vehicles", "2"]))
    assert [c.spawn_pos_nwu_m for c in two.cfgs] == [v.start_m for v in paper.vehicles]
    assert [c.system_id for c in two.cfgs] == paper.ids
    three = _sitl_standalone(parser.parse_args(["sitl", "--vehicles", "3"]))  # not the paper's count: a line
    assert [c.spawn_pos_nwu_m for c in three.cfgs] == [(0.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 4.0, 0.0)]
    given = _sitl_standalone(parser.parse_args(["sitl", "--vehicles", "2", "--spawn", "1,2,0", "--spawn", "3,4,0"]))
    assert [c.spawn_pos_nwu_m for c in given.cfgs] == [(1.0, 2.0, 0.0), (3.0, 4.0, 0.0)]  # --spawn wins
    assert [c.spawn_pos_nwu_m for c in _sitl_standalone(parser.parse_args(["sitl"])).cfgs] == [(0.0, 0.0, 0.0)]


def test_far_from_start_is_horizontal_and_beyond_the_tolerance() -> None:
    assert far_from_start((4.5, -20.5, 0.0), (4.0, -20.0, 3.0), 1) is None  # 0.71 m, and altitude is not counted
    line = far_from_start((0.0, 0.0, 0.0), (4.0, -20.0, 0.1), 1)
    assert line is not None and "\n" not in line and line.startswith("warning: vehicle 1 is at x=0.00 y=0.00 m")
    assert "20.40 m from its mission start x=4 y=-20 m" in line
    assert far_from_start((START_TOLERANCE_M + 0.01, 0.0, 0.0), (0.0, 0.0, 0.0), 2) is not None


def test_the_by_hand_recipe_flies_the_paper_scenario_in_real_time(batch_flight, realtime_flights) -> None:
    """`sitl --vehicles 2` + `companion --id 1` + `companion --id 2` (each its own process, real time, the
    embedded mission; flown by tests/realtime.py beside the other real-time flights) arrive as the lockstep paper
    run does. The tolerance: the embedded mission's start instant (2026-01-01T00:00:02Z) is in the past on the
    real-time simulator's clock (UTC), so each companion starts as soon as its vehicle is armed, its readiness
    skew d (their start events' vehicle times; one simulator, one clock) apart; the consensus shares d out between
    the two (logn: they still arrive together), so each one's time from its own start differs from the lockstep
    run's by at most d, plus real-time jitter: a datagram late by a 20 ms tick here and there, and the events'
    10 ms resolution: d + 0.1 s. Measured: d 0.22 s, +0.13 and -0.09 s at 0.1 m, both UAVs within 0.1 m on the
    same tick."""
    _, ref = batch_flight(load(None))  # the lockstep paper run (batch is the stack's lockstep run to 1e-6 s)
    assert ref["arrived_all"]
    events, sitl_log = realtime_flights.get("by_hand")
    logs = {i: "\n".join(e[2] for e in ev) for i, ev in events.items()}
    for i, ev in events.items():
        assert any("arrived" in text for _, _, text in ev), (i, logs, sitl_log)
        assert not any("warning" in text for _, _, text in ev), logs[i]  # its vehicle is at its mission start
    starts = {i: next(t for t, _, text in ev if text.startswith("started")) for i, ev in events.items()}
    skew_s = abs(starts[1] - starts[2])
    assert skew_s < 2.0, starts  # both companions were up within a couple of seconds of each other
    within = {(i, float(m["r"])): (t, float(m["after"])) for i, ev in events.items() for t, _, text in ev
              if (m := WITHIN.search(text))}
    for r in (1.0, 0.5, 0.1):
        for i in (1, 2):
            expected = ref["arrival_s"][f"{r:g}"][str(i)]
            assert within[(i, r)][1] == pytest.approx(expected, abs=skew_s + 0.1), (i, r, within, starts)
        # logn: together, as in the lockstep run (0.0 ms there), within a few real-time ticks
        assert abs(within[(1, r)][0] - within[(2, r)][0]) <= 0.1, within
    print(json.dumps({"starts": starts, "within": {f"v{i}@{r:g}": v for (i, r), v in within.items()}}))


def test_a_companion_says_in_one_line_that_its_vehicle_is_far_from_its_mission_start(tmp_path: Path) -> None:
    """`sitl` with one vehicle spawns it at the origin; the paper mission's UAV 1 starts at (4, -20): the
    companion flies all the same (it flies from where it is) but says so in one event line."""
    ports_file = tmp_path / "sitl_ports.json"
    procs: list[subprocess.Popen] = []
    try:
        sim = subprocess.Popen([*PY, "sitl", "--local-port", "0", "--base-port", "0", "--gcs-port", "0",
                                "--ports-file", str(ports_file)], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
        procs.append(sim)
        port = wait_json(ports_file, sim)["vehicles"][0]["port"]
        out = tmp_path / "companion.out"
        with open(out, "wb") as fh:
            procs.insert(0, subprocess.Popen([*PY, "companion", "--vehicle", f"udpout://127.0.0.1:{port}", "--id",
                                              "1"], stdout=fh, stderr=subprocess.DEVNULL,
                                             stdin=subprocess.DEVNULL))
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not any("warning" in e[2] for e in events_of(out)):
            assert all(p.poll() is None for p in procs)
            time.sleep(0.1)
    finally:
        stop(procs)
    warnings = [e for e in events_of(out) if "warning" in e[2]]
    assert len(warnings) == 1, out.read_text()
    assert warnings[0][2].startswith("warning: vehicle 1 is at x=0.00 y=0.00 m, 20.40 m from its mission start "
                                     "x=4 y=-20 m (paper frame)"), warnings
