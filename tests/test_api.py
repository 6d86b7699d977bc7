"""The Python API (mission/api.py): `fly` with each engine gives what the command line gives, `FlightResult`'s
views (arrivals by float radius and int UAV id, trajectories as numpy arrays in NED and SI units, the plots), the
overrides checked as the mission file's keys, and `sweep` returns the rows `rendezvous sweep` writes."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_clean_lockstep

from mission.api import FlightResult, fly, load_mission, sweep
from mission.spec.schema import MissionError

# what differs between two runs of the same deterministic mission: how long it took
RUN_DEPENDENT = ("wall_time_s",)


def cli(*args: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "mission.cli", *args], capture_output=True, text=True,
                          timeout=timeout_s, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def same(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in RUN_DEPENDENT}


@pytest.fixture(scope="module")
def paper_batch() -> FlightResult:
    return fly("paper", law="paper")


@pytest.mark.parametrize("flags, overrides", [
    (["--law", "paper"], {"law": "paper"}),
    (["--uavs", "3", "--seed", "2", "--wind", "3@90", "--time-limit", "60"],
     {"uavs": 3, "seed": 2, "wind": "3@90", "time_limit_s": 60}),
])
def test_batch_is_rendezvous_run_batch_key_for_key(flight, flags: list[str], overrides: dict) -> None:
    """Batch is deterministic: the API's metrics are metrics.json of `run --batch` with the same flags (flown once
    per session, tests/conftest.py), every key and value but the wall time (the overrides mean what the flags
    mean)."""
    theirs = flight("--batch", *flags).expect(0).metrics()
    ours = fly(load_mission("paper"), **overrides)
    assert ours.engine == "batch" and ours.metrics["clock"] == "batch"
    assert same(ours.metrics) == same(theirs)
    assert list(ours.metrics) == list(theirs)


def test_fleet_is_the_fleet_engine_and_within_its_bound_of_batch(paper_batch: FlightResult) -> None:
    """engine="fleet" is mission/engines/fleet's flight of the mission (its sweep engine's metrics, key for key)
    and within tests/test_fleet.py's 1 ms of batch at every radius."""
    from mission.engines.fleet import fly_missions

    ours = fly("paper", law="paper", engine="fleet")
    m = ours.mission
    assert same(ours.metrics) == same(fly_missions([m], [m.protocol])[0])
    assert ours.metrics["clock"] == "fleet" and ours.arrived_all
    for r, per in paper_batch.arrival_s.items():
        for uav, t in per.items():
            assert abs(ours.arrival_s[r][uav] - t) <= 1e-3, (r, uav)
    tf, tb = ours.trajectory(1), paper_batch.trajectory(1)
    i0 = int(np.searchsorted(tb["t_s"], tf["t_s"][0]))  # the fleet begins at the start
    assert tf["t_s"][0] == 0.0 and tb["t_s"][i0] == 0.0
    n = len(tf["t_s"])
    assert np.abs(tf["pos_ned_m"] - tb["pos_ned_m"][i0:i0 + n]).max() <= 0.01  # test_fleet's 1 cm
    # the fleet keeps no velocity: central differences of its 50 Hz positions (measured 2.8e-3 m/s)
    assert np.abs(tf["vel_ned_mps"][1:-1] - tb["vel_ned_mps"][i0 + 1:i0 + n - 1]).max() <= 0.02
    assert np.isnan(tf["k_r"]).all()


def test_stack_is_the_same_run_as_batch(paper_batch: FlightResult, tmp_path: Path) -> None:
    """engine="stack" is `rendezvous run` (processes, UDP, tlogs in `out`); against batch with
    tests/test_cli_runs.py's bounds (float32 telemetry in the tlogs against float64 states in memory)."""
    ours = fly("paper", law="paper", engine="stack", out=tmp_path / "run")
    stack, batch = ours.metrics, paper_batch.metrics
    assert_clean_lockstep(stack)
    assert stack["clock"] == "lockstep" and ours.run_dir == tmp_path / "run"
    assert (tmp_path / "run" / "metrics.json").exists() and list((tmp_path / "run").glob("sitl_v*.tlog"))
    for r in stack["arrival_s"]:
        assert batch["arrival_s"][r] == pytest.approx(stack["arrival_s"][r], abs=1e-6)
        assert batch["spread_s"][r] == pytest.approx(stack["spread_s"][r], abs=2e-6)
    assert batch["peak_tilt_deg"] == pytest.approx(stack["peak_tilt_deg"], abs=1e-4)
    assert batch["time_at_tilt_limit_s"] == pytest.approx(stack["time_at_tilt_limit_s"], abs=1e-9)
    for uav in (1, 2):
        ts, tb = ours.trajectory(uav), paper_batch.trajectory(uav)
        n = min(len(ts["t_s"]), len(tb["t_s"]))  # the stack stops some ticks later (tests/test_batch.py)
        assert n > 1000 and np.array_equal(ts["t_s"][:n], tb["t_s"][:n])
        # LOCAL_POSITION_NED's float32 (ulp 2e-6 m at 20 m): measured 9.5e-7 m, 2.4e-7 m/s
        assert np.abs(ts["pos_ned_m"][:n] - tb["pos_ned_m"][:n]).max() <= 1e-5
        assert np.abs(ts["vel_ned_mps"][:n] - tb["vel_ned_mps"][:n]).max() <= 1e-5
        assert np.nanmax(np.abs(ts["k_r"][:n] - tb["k_r"][:n])) <= 1e-5


def test_a_trajectory_is_numpy_arrays_in_ned_and_seconds_after_the_start(paper_batch: FlightResult) -> None:
    m = paper_batch.mission
    for v in m.vehicles:
        tr = paper_batch.trajectory(v.id)
        n = len(tr["t_s"])
        assert n > 1000 and all(isinstance(a, np.ndarray) and len(a) == n for a in tr.values())
        assert tr["pos_ned_m"].shape == tr["vel_ned_mps"].shape == tr["pos_paper_m"].shape == (n, 3)
        t, p, vel = tr["t_s"], tr["pos_ned_m"], tr["vel_ned_mps"]
        assert t[0] == -m.start_s and np.all(np.diff(t) > 0)  # batch records from simulation time 0
        assert np.allclose(np.diff(t), 1.0 / m.rates.control_hz)  # 50 Hz, seconds
        x, y, z = v.start_m  # the paper frame's start (north, west, up) is NED (north, -west, -up)
        assert p[0] == pytest.approx((x, -y, -z), abs=1e-9) and tr["pos_paper_m"][0] == pytest.approx(v.start_m)
        assert p[-1, 2] == pytest.approx(-v.altitude_m, abs=0.01)  # holding its altitude: z down negative
        gx, gy = m.goal_xy_m
        assert tr["rho_m"] == pytest.approx(np.hypot(p[:, 0] - gx, p[:, 1] + gy), abs=1e-12)
        # the arrival times are on this time axis: rho there is the radius (both linear between samples)
        for r, per in paper_batch.arrival_s.items():
            assert np.interp(per[v.id], t, tr["rho_m"]) == pytest.approx(r, abs=1e-6)
        # velocity is the derivative of position (trapezoid over one 20 ms step: O(dt^2), measured < 1e-4 m)
        dt = np.diff(t)[:, None]
        assert np.abs(np.diff(p, axis=0) - 0.5 * (vel[1:] + vel[:-1]) * dt).max() <= 1e-3
        assert np.isnan(tr["k_r"][t < 0]).all() and np.isfinite(tr["k_r"][t >= 0.02]).all()
        assert 0.9 < np.nanmin(tr["k_r"]) and np.nanmax(tr["k_r"]) < 1.1  # the paper law's gain stays near 1
        assert np.isfinite(tr["tilt_deg"]).all() and tr["tilt_deg"].max() < 45.0


def test_arrivals_and_spreads_are_keyed_by_the_missions_float_radii_and_int_ids() -> None:
    r = fly("paper", radii_m=[2.0, 0.25], time_limit_s=40.0)
    assert list(r.spread_s) == [2.0, 0.25] and all(isinstance(k, float) for k in r.spread_s)
    assert list(r.metrics["spread_s"]) == ["2", "0.25"]  # metrics.json's own keys stay text
    assert set(r.arrival_s) == {2.0, 0.25} and all(list(per) == [1, 2] for per in r.arrival_s.values())
    assert r.spread_s[0.25] == r.metrics["spread_s"]["0.25"] and r.arrived_all
    assert r.mean_arrival_s[2.0] == pytest.approx(sum(r.arrival_s[2.0].values()) / 2, abs=1e-12)
    assert r.mission.radii_m == (2.0, 0.25) and r.uavs == [1, 2]


def test_overrides_are_checked_as_the_mission_files_keys(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match=r"^radii_m_typo: not a run option"):
        fly("paper", radii_m_typo=[1.0])
    with pytest.raises(MissionError, match=r"^mission\.start_s: "):  # a mission-file key: the file's rule
        fly("paper", start_s=-1.0)
    with pytest.raises(MissionError, match=r"^time_limit_s: must be > 0, got -1.0$"):  # a run option
        fly("paper", time_limit_s=-1.0)
    with pytest.raises(MissionError, match=r"^law: must be one of paper, logn, got 'fast'$"):
        fly("paper", law="fast")
    with pytest.raises(MissionError, match=r"^uavs: must be in \[2, 250\], got 1$"):
        fly("paper", uavs=1)
    with pytest.raises(ValueError, match="engine"):
        fly("paper", engine="warp")
    m = fly("paper", logn_c=3.0, k1=0.3, time_limit_s=1.0).mission  # two mission-file keys, and a run option
    assert (m.logn_c, m.gains.k1, m.time_limit_s) == (3.0, 0.3, 1.0)
    path = tmp_path / "m.toml"
    path.write_text((Path(__file__).resolve().parents[1] / "mission/spec/paper.toml").read_text()
                    .replace('name = "paper"', 'name = "mine"'))
    assert load_mission(path).name == "mine" and load_mission("paper").name == "paper"


def test_plot_gives_the_two_figures() -> None:
    r = fly("paper", time_limit_s=5.0)  # a short flight is enough to draw
    fig6, fig7 = r.plot()
    assert len(fig6.axes) == 2 and len(fig7.axes) == 3
    for fig in (fig6, fig7):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=40)
        assert buf.getvalue().startswith(b"\x89PNG")


def test_sweep_returns_the_rows_the_command_line_writes(tmp_path: Path) -> None:
    from mission.sweep.table import RUN_DEPENDENT as SWEEP_RUN_DEPENDENT

    cli("sweep", "--uavs", "2", "--seeds", "1-2", "--law", "logn", "--compare", "--engine", "batch",
        "--time-limit", "40", "--workers", "1", "--out", str(tmp_path / "cli"))
    theirs = [json.loads(line) for line in (tmp_path / "cli" / "sweep.jsonl").read_text().splitlines()]
    ours = sweep("paper", uavs=2, seeds=[1, 2], law="logn", compare=True, engine="batch", time_limit_s=40,
                 workers=1)

    def strip(rows: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in SWEEP_RUN_DEPENDENT} for r in rows]

    assert len(ours) == 4 and strip(ours) == strip(theirs)
    assert all(math.isfinite(r["spread_s@0.5"]) for r in ours)
