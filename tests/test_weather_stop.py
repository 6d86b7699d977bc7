"""A noisy run stops on the simulator's truth, and reports what each companion believed beside it.

With a position bias the companion flies its *estimate* to the goal: its own distance crosses a radius seconds
before (or after) the true one. `rendezvous run` must stop on the truth (as `--batch` does), or the metrics, read
from the truth, would report a UAV that has not arrived yet as never arriving.
"""

from __future__ import annotations

import struct
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import assert_clean_lockstep
from test_weather_run import run_stack, write_mission

from companion.arrival import TAIL_MS
from companion.link.codec import Codec
from mission.analysis import metrics as mx
from mission.engines.batch import Batch
from mission.spec.schema import Environment, Sensors, load
from mission.stack.logtail import PositionTail, distances_estimated, truth_tails
from mission.stack.rundir import RunDir
from simlink.endpoint.telemetry import WIND_NAME

RADII = (5.0, 2.0, 1.0, 0.5, 0.1)
# mocap noise and a constant 7 cm horizontal bias: each companion regulates its estimate to the goal, so its true
# distance settles near |bias| = 7 cm, and crosses 0.1 m whenever its bias direction lets it. Seed 2 (found with
# batch): UAV 1's estimate crosses 0.1 m at 26.58 s, the truth at 31.88 s, 5.3 s later, far beyond the 0.5 s tail:
# a launcher that stopped on the companions' own distances stopped at ~27.4 s with UAV 1 "never arrived".
BIASED = dict(radii_m=RADII, time_limit_s=45.0, environment=Environment(seed=2),
              sensors=Sensors(preset="mocap", pos_bias_m=(0.05, 0.05, 0.0), bias_tau_s=1000.0))


def test_noisy_full_stack_run_stops_on_the_truth_and_reports_both_arrivals(tmp_path: Path) -> None:
    mission = write_mission(tmp_path / "biased.toml", **BIASED)
    m = run_stack(tmp_path / "r", str(mission), expect=0)
    assert_clean_lockstep(m)
    assert m["arrived_all"] and m["failures"] == []
    truth, est = m["arrival_s"], m["estimates"]["arrival_s"]
    assert list(truth) == list(est) == ["5", "2", "1", "0.5", "0.1"]
    # the case the old stop rule got wrong: some UAV's truth crossed the smallest radius more than the tail after
    # its estimate did (else this mission would not test the rule)
    assert any(truth["0.1"][v] > est["0.1"][v] + TAIL_MS / 1000.0 for v in ("1", "2"))
    # the run lasted until the last true arrival plus the tail (sampled at 50 Hz: one period of slack)
    assert m["sim_time_s"] >= max(truth["0.1"].values()) + TAIL_MS / 1000.0 - 0.02
    # same cores, same lockstep rule: the batch flight gives the same arrivals, truth and estimate (float32 on
    # the wire either way: the monitor's rho is the companion's float32, the stack's positions float32)
    b = Batch(load(mission)).run()
    for key in truth:
        for v in ("1", "2"):
            assert truth[key][v] == pytest.approx(b["arrival_s"][key][v], abs=1e-6)
            assert est[key][v] == pytest.approx(b["estimates"]["arrival_s"][key][v], abs=1e-6)
        assert m["estimates"]["spread_s"][key] == pytest.approx(max(est[key].values()) - min(est[key].values()))
    table = mx.table(m)
    assert "t(rho<0.1 m) [s]" in table and "t(rho<5 m) [s]" in table
    assert "as each companion estimated it" in table
    assert (tmp_path / "r" / "separation.png").stat().st_size > 10_000


def test_exact_telemetry_has_no_estimate_columns_and_the_launcher_reads_the_monitor() -> None:
    """Perfect sensors and no filter: the companion's distance is the exact state, metrics.json and the table
    stay as they were (the README's output), and the stop rule reads the monitor link as before."""
    m = load()
    assert not distances_estimated(m) and truth_tails(m, RunDir(Path("/nonexistent"))) == {}
    res = Batch(replace(m, time_limit_s=1.0)).run()
    assert "estimates" not in res and "as each companion" not in mx.table(res)
    # wind alone: the telemetry is still exact; a distance filter makes it an estimate (read from the link log)
    windy = replace(m, environment=Environment(wind_mps=6.0))
    assert not distances_estimated(windy)
    filtered = replace(m, gains=replace(m.gains, rho_filter_pole=5.0))
    tails = truth_tails(filtered, RunDir(Path("/r")))
    assert distances_estimated(filtered) and [t.path.name for t in tails.values()] == ["sitl_v1.tlog", "sitl_v2.tlog"]
    noisy = truth_tails(replace(m, sensors=Sensors(preset="rtk")), RunDir(Path("/r")))
    assert [t.path.name for t in noisy.values()] == ["sitl_v1_truth.tlog", "sitl_v2_truth.tlog"]


def _record(codec: Codec, t_ms: int, x_n: float, y_e: float) -> bytes:
    msg = codec.mav.local_position_ned_encode(t_ms, x_n, y_e, -1.0, 0.0, 0.0, 0.0)
    return struct.pack(">Q", 1_700_000_000_000_000 + t_ms) + codec.pack(msg)


def test_position_tail_reads_a_growing_log_cut_anywhere(tmp_path: Path) -> None:
    """Records flushed in pieces (the writer flushes at any byte): every sample comes out once, in order, with
    rho = the horizontal distance to the goal; another vehicle's samples, a wind record and junk are ignored."""
    own, other = Codec(1, 1), Codec(2, 1)
    goal = (3.0, -4.0)  # paper frame: x north, y west
    data = b"".join([_record(own, 20 * k, 3.0 + 0.5 * k, 4.0) for k in range(6)]  # NED y east = -y west
                    + [_record(other, 500, 0.0, 0.0), b"\x00junk\xfd"]
                    + [struct.pack(">Q", 1) + own.pack(own.mav.debug_vect_encode(WIND_NAME, 0, 1.0, 2.0, 3.0))]
                    + [_record(own, 200, 3.0, 4.0)])
    path = tmp_path / "sitl_v1_truth.tlog"
    tail = PositionTail(path, 1, goal)
    assert tail.new_samples() == []  # not written yet
    got = []
    for cut in (1, 7, 9, 30, 31, 80, 200, len(data)):
        path.write_bytes(data[:cut])
        got += tail.new_samples()
    assert [t for t, _ in got] == [0, 20, 40, 60, 80, 100, 200]
    assert [r for _, r in got] == pytest.approx([0.5 * k for k in range(6)] + [0.0])
    assert tail.last_ms == 200
