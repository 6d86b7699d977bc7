"""Weather in the simulator and the mission: wind and drag in the plant, the sensor model on the link, the truth
log the metrics read, the mission keys and CLI shortcuts, and runs that stay deterministic in lockstep.

Measured figures are quoted where a tolerance is set. The paper controller has no integral action, so in wind it
stalls short of the goal (about 0.75 m in 6 m/s); the runs here need no arrival inside 1 m.
"""

from __future__ import annotations

import json
import math
import statistics
import struct
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import SHORT, TAIL_DEPENDENT, Gcs, assert_clean_lockstep

from companion import frames
from companion.link.codec import MAV, Codec
from companion.link.tlog import read_tlog
from mission.analysis import metrics as mx
from mission.analysis.report import read_logs, report, sources_in
from mission.cli import commands
from mission.cli import main as cli
from mission.engines.batch import Batch
from mission.spec.schema import (
    SENSOR_PRESETS,
    TURBULENCE_LEVELS,
    Environment,
    GustSpec,
    MissionError,
    Sensors,
    load,
    parse,
    to_toml,
)
from mission.spec.simbuild import drag_model, sensor_model, vehicle_configs, wind_spec
from mission.stack.rundir import RunDir, classify
from simlink.endpoint.telemetry import WIND_NAME
from simlink.endpoint.vehicle import MODE_HOLD, VehicleConfig, VehicleCore
from simlink.environment.sensors import PRESETS
from simlink.environment.weather import TURBULENCE_W20_MPS, Gust, WindSpec
from simlink.physics import dynamics as dyn
from simlink.physics.drag import Drag, body_z_ned

ARM, SET_MODE = 400, 176
STREAMED = {30, 31, 32, 33, 83, 82}  # ATTITUDE, _QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, targets


# ------------------------------------------------------------------------------------------------ helpers
def offboard(v: VehicleCore, gcs: Gcs, roll_rad: float = 0.1, pitch_rad: float = -0.05, thrust: float = 0.52) -> None:
    """Arm `v` and fly it OFFBOARD on one tilted attitude setpoint."""
    for frame in (gcs.setpoint(roll_rad, pitch_rad, 0.0, thrust), gcs.command(ARM, 1, 0),
                  gcs.command(SET_MODE, 129, 6, 0)):
        v.receive(frame, "gcs", v.time_s)


def fly(v: VehicleCore, seconds: float) -> None:
    """Advance in control periods, the setpoint kept fresh (no offboard-loss failsafe)."""
    for _ in range(round(seconds / 0.02)):
        v.last_setpoint_s = v.time_s
        v.advance(0.02)


def write_mission(path: Path, **changes: object) -> Path:
    """The paper mission with `changes`, as a file."""
    path.write_text(to_toml(replace(load(), **changes)))
    return path


def run_stack(out: Path, *args: str, expect: int) -> dict:
    """`rendezvous run --quiet ARGS --out OUT` as a subprocess, which must exit `expect` (0: every UAV arrived;
    1: a failure, e.g. the time limit); its metrics.json."""
    argv = [sys.executable, "-m", "mission.cli", "run", "--quiet", "--out", str(out), *args]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=180)
    assert proc.returncode == expect, proc.stdout + proc.stderr
    return json.loads((out / "metrics.json").read_text())


def streamed(path: Path, last_ms: int) -> list[tuple[int, bytes]]:
    """(msgid, payload) of the simulation-time-paced messages with 0 < t <= last_ms: telemetry in order, then
    the received setpoints in order (how the two interleave in one log is a race; t = 0 is wall-paced)."""
    out = []
    for _, frame in read_tlog(path)[0]:
        msgid = frame[7] | frame[8] << 8 | frame[9] << 16
        if msgid not in STREAMED:
            continue
        payload = frame[10:10 + frame[1]]
        payload += bytes(max(0, 4 - len(payload)))
        t_ms = struct.unpack_from("<I", payload)[0]
        if 0 < t_ms <= last_ms:
            out.append((msgid, payload))
    return [x for x in out if x[0] != 82] + [x for x in out if x[0] == 82]


def samples(path: Path, system_id: int) -> dict[str, dict[int, tuple[float, ...]]]:
    """Per message kind, {time_boot_ms: values} of a tlog: "pos" and "vel" (LOCAL_POSITION_NED, NED), "att"
    (ATTITUDE roll, pitch, yaw) and "wind" (DEBUG_VECT wind_ned, keyed by ms)."""
    out: dict[str, dict[int, tuple[float, ...]]] = {"pos": {}, "vel": {}, "att": {}, "wind": {}}
    codec = Codec(255, 0)
    for _, frame in read_tlog(path)[0]:
        for m in codec.parse(frame):
            if m.get_srcSystem() != system_id:
                continue
            mid = m.get_msgId()
            if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                out["pos"][m.time_boot_ms] = (m.x, m.y, m.z)
                out["vel"][m.time_boot_ms] = (m.vx, m.vy, m.vz)
            elif mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
                out["att"][m.time_boot_ms] = (m.roll, m.pitch, m.yaw)
            elif mid == MAV.MAVLINK_MSG_ID_DEBUG_VECT and mx._name(m) == WIND_NAME.decode():
                out["wind"][round(m.time_usec / 1000)] = (m.x, m.y, m.z)
    return out


# ------------------------------------------------------------------------------------------------ the plant
def test_steady_wind_pushes_a_holding_vehicle_downwind_at_the_drag_balance(gcs: Gcs) -> None:
    """HOLD brakes the velocity (a = -1.5 v, no position term), so in steady wind the vehicle drifts downwind
    at the speed where the braking balances the drag: 1.5 v = k (w - v) + c_xy/m (w - v)^2, 1.441 m/s in
    6 m/s from the west (level approximation; the tilt (12 deg) adds < 1 % through the body-z term)."""
    drag = Drag()
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 10.0), wind=WindSpec(6.0, 270.0), drag=drag))
    v.receive(gcs.command(ARM, 1, 0), "gcs", 0.0)
    assert v.armed and v.mode == MODE_HOLD
    v.advance(8.0)
    x, y, z = dyn.position_m(v.state)
    vx, vy, vz = dyn.velocity_mps(v.state)
    c, k, w = drag.quad_xy_n_per_mps2 / drag.mass_kg, drag.k_lin_per_s, 6.0
    u = (-(k + 1.5) + math.sqrt((k + 1.5) ** 2 + 4.0 * c * 1.5 * w)) / (2.0 * c)  # air speed w - v
    assert w - u == pytest.approx(1.441, abs=1e-3)
    assert -vy == pytest.approx(w - u, rel=0.02)  # drifting east (NWU y < 0), downwind; measured 0.6 % off
    assert y < -10.0 and abs(x) < 0.01 and abs(vx) < 1e-3  # nothing across the wind
    assert z == pytest.approx(10.0, abs=0.1) and abs(vz) < 1e-3
    assert v.wind_ned_mps == pytest.approx((0.0, 6.0, 0.0), abs=1e-12)  # from 270 deg: towards the east


def test_drag_in_the_core_is_the_drag_model(gcs: Gcs) -> None:
    """One physics step of the core in turbulent wind equals a textbook RK4 of eq 2 plus simlink.drag's force
    (NED, body z from the Euler angles) with the step's wind held: the plant's inlined drag is the model."""
    wind = WindSpec(6.0, 200.0, 0.5, "moderate", (Gust(0.5, 2.0, 3.0, 90.0),))
    v = VehicleCore(VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 10.0), wind=wind, drag=Drag()))
    offboard(v, gcs)
    fly(v, 1.0)
    plant, model, drag = v.plant, v.plant.model, Drag(v.cfg.airframe.mass_kg)
    s0, (u1, u2, u3, u4) = plant.state, plant.inputs
    plant.step()
    w_ned = v.wind_ned_mps  # the wind held over that step
    assert math.dist(w_ned, wind.at_vehicle(0, 0).steady_ned_mps) > 0.05  # turbulence and the gust are in it

    def deriv(s: tuple[float, ...]) -> list[float]:
        d = list(model.derivative(s, u1, u2, u3, u4))  # type: ignore[arg-type]
        vel_ned = frames.nwu_to_ned(s[dyn.VX], s[dyn.VY], s[dyn.VZ])
        b = body_z_ned(*frames.euler_nwu_to_ned(s[dyn.PHI], s[dyn.THETA], s[dyn.PSI]))
        ax, ay, az = frames.ned_to_nwu(*drag.accel_ned_mps2(vel_ned, w_ned, b))
        d[dyn.VX] += ax
        d[dyn.VY] += ay
        d[dyn.VZ] += az
        return d

    dt = plant.dt
    k1 = deriv(s0)
    k2 = deriv(tuple(a + 0.5 * dt * b for a, b in zip(s0, k1)))
    k3 = deriv(tuple(a + 0.5 * dt * b for a, b in zip(s0, k2)))
    k4 = deriv(tuple(a + dt * b for a, b in zip(s0, k3)))
    ref = [a + dt / 6.0 * (p + 2 * q + 2 * r + t) for a, p, q, r, t in zip(s0, k1, k2, k3, k4)]
    assert plant.state == pytest.approx(ref, abs=1e-13)  # measured: equal to the last bit
    no_drag = model.derivative(s0, u1, u2, u3, u4)
    assert math.dist(k1[dyn.VX:dyn.VX + 3:2], no_drag[dyn.VX:dyn.VX + 3:2]) > 0.5  # the drag is there (m/s^2)


def test_fused_and_generic_paths_fly_the_same_weather(gcs: Gcs) -> None:
    """The OFFBOARD hot path (`fly_attitude` with its Air) and the generic per-step path give the same bits."""
    cfg = VehicleConfig(spawn_pos_nwu_m=(0.0, 0.0, 10.0), drag=Drag(), weather_seed=7,
                        wind=WindSpec(5.0, 30.0, 0.0, "severe", (Gust(0.3, 1.0, 4.0, 120.0),)))
    fast, slow = VehicleCore(cfg), VehicleCore(cfg)
    slow.personality.offboard_flying = lambda *_: False  # type: ignore[method-assign]
    for v in (fast, slow):
        offboard(v, gcs)
        fly(v, 1.5)
    assert fast.state == slow.state and fast.wind_ned_mps == slow.wind_ned_mps
    assert fast.plant.air is not None and fast.plant.air.wind.time_s == pytest.approx(1.5)


def test_still_air_has_no_air_model_and_perfect_sensors_none() -> None:
    """The defaults build no Air and no sensor model: the flight and the telemetry are today's code path."""
    for cfg in [VehicleConfig(), *vehicle_configs(load())]:
        v = VehicleCore(cfg)
        assert not cfg.weather and v.plant.air is None and v.telemetry.sensors is None


# ------------------------------------------------------------------------------------------------ mission keys
def test_turbulence_levels_and_sensor_presets_are_simlinks_names() -> None:
    assert set(TURBULENCE_LEVELS) == set(TURBULENCE_W20_MPS) and set(SENSOR_PRESETS) == set(PRESETS)


def test_weather_keys_round_trip_and_reach_the_simulator(tmp_path: Path) -> None:
    env = Environment(wind_mps=6.0, wind_dir_deg=270.0, wind_up_mps=0.5, turbulence="light",
                      gusts=(GustSpec(10.0, 4.0, 3.0, 250.0), GustSpec(20.0, 2.0, 1.0, 0.0)), seed=42)
    sensors = Sensors(preset="rtk", pos_white_m=(0.02, 0.02, 0.05), latency_s=0.02, att_white_deg=(1.0, 1.0, 2.0))
    m = replace(load(), environment=env, sensors=sensors, drag_quad_z_n_per_mps2=0.03)
    path = write_mission(tmp_path / "w.toml", environment=env, sensors=sensors, drag_quad_z_n_per_mps2=0.03)
    assert load(path) == m
    cfg = vehicle_configs(m)[1]
    assert cfg.weather_seed == 42 and cfg.instance == 1
    assert cfg.wind == WindSpec(6.0, 270.0, 0.5, "light", (Gust(12.0, 4.0, 3.0, 250.0), Gust(22.0, 2.0, 1.0, 0.0)))
    assert cfg.drag == Drag(0.65, 0.39, 0.012, 0.03)  # auto in wind: the reference values; z given
    assert cfg.sensors == replace(PRESETS["rtk"], pos_white_m=(0.02, 0.02, 0.05), latency_s=0.02,
                                  att_white_rad=(math.radians(1.0), math.radians(1.0), math.radians(2.0)))


def test_drag_is_auto_off_in_still_air_and_explicit_values_win() -> None:
    m = load()
    windy = replace(m, environment=Environment(wind_mps=3.0))
    assert not drag_model(m).active and drag_model(windy) == Drag()
    assert not drag_model(replace(windy, drag_k_lin_per_s=0.0, drag_quad_xy_n_per_mps2=0.0,
                                  drag_quad_z_n_per_mps2=0.0)).active  # 0 = no drag, even in wind
    assert drag_model(replace(m, drag_k_lin_per_s=0.3)) == Drag(0.65, 0.3, 0.0, 0.0)  # drag in still air
    assert drag_model(replace(m, environment=Environment(turbulence="light"))).active
    assert wind_spec(m).still and sensor_model(m).perfect


BASE = "[[vehicles]]\nid = 1\nstart_m = [0, 0, 0]\naltitude_m = 1.0\n"


@pytest.mark.parametrize("text, message", [
    ("[environment]\nwind_mps = -1\n", "environment.wind_mps: must be >= 0.0, got -1"),
    ("[environment]\nwind_dir_deg = 'west'\n", "environment.wind_dir_deg: must be a finite number"),
    ("[environment]\nturbulence = 'gale'\n", "environment.turbulence: must be one of none, light, moderate, severe"),
    ("[environment]\nseed = 1.5\n", "environment.seed: must be an integer"),
    ("[environment]\ngusts = {start_s = 1}\n", "environment.gusts: must be a list of tables"),
    ("[environment]\ngusts = [{start_s = 1.0, duration_s = 2.0, peak_mps = 3.0}]\n",
     "environment.gusts[0].dir_deg: missing"),
    ("[environment]\ngusts = [{start_s = 1.0, duration_s = 0.0, peak_mps = 3.0, dir_deg = 0.0}]\n",
     "environment.gusts[0].duration_s: must be > 0.0"),
    ("[environment]\ngusts = [{start_s = 1.0, duration_s = 2.0, peak_mps = 3.0, dir_deg = 0.0, ramp_s = 1}]\n",
     "environment.gusts[0].ramp_s: unknown key"),
    ("[environment]\ngusts = [3]\n", "environment.gusts[0]: must be a table"),
    ("[environment]\nbreeze = 1\n", "environment.breeze: unknown key"),
    ("[sensors]\npreset = 'lidar'\n", "sensors.preset: must be one of perfect, mocap, rtk, gps"),
    ("[sensors]\npos_white_m = [0.1, 0.1]\n", "sensors.pos_white_m: must be a number >= 0 or a list of 3"),
    ("[sensors]\nlatency_s = -0.5\n", "sensors.latency_s: must be >= 0.0, got -0.5 (or -1: the preset's value)"),
    ("[sensors]\nbias_tau_s = 0\n", "sensors.bias_tau_s: must be > 0.0"),
    ("[airframe]\ndrag_k_lin_per_s = -2\n", "airframe.drag_k_lin_per_s: must be >= 0.0, got -2 (or -1: auto"),
    ("[airframe]\ndrag_quad_xy_n_per_mps2 = 'x'\n", "airframe.drag_quad_xy_n_per_mps2: must be a finite number"),
])
def test_bad_weather_key_is_one_line_naming_the_field(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text + BASE)
    with pytest.raises(MissionError) as exc:
        load(p)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def _run_args(*argv: str) -> commands.Mission:
    """The mission `rendezvous run ARGV` would fly."""
    return commands._run_mission(cli.build_parser().parse_args(["run", *argv]))


def test_cli_shortcuts_set_the_environment_and_sensors() -> None:
    m = _run_args("--wind", "6@270", "--turbulence", "light", "--sensors", "rtk")
    assert m.environment == Environment(wind_mps=6.0, wind_dir_deg=270.0, turbulence="light")
    assert m.sensors == Sensors(preset="rtk")
    assert _run_args("--wind", "0.5@-45").environment.wind_dir_deg == -45.0
    assert _run_args() == load()
    assert parse(__import__("tomllib").loads(to_toml(m))) == m  # what the run's mission.toml carries


def test_run_seed_is_a_sweep_jobs_seed() -> None:
    """`run --uavs N --seed S` plus weather flies the mission a sweep job of the same parameters flies (the seed
    places the UAVs and seeds the weather), so a sweep's row can be re-flown, with its logs, by `run`; without
    --seed the mission's own [environment] seed stays (every result printed before is unchanged)."""
    from mission.sweep.spec import PARAMS, job_mission

    params = dict.fromkeys(PARAMS) | {"uavs": 3, "seed": 7, "wind_mps": 6.0, "wind_dir_deg": 250.0,
                                      "turbulence": "light", "sensors": "rtk"}
    m = _run_args("--uavs", "3", "--seed", "7", "--wind", "6@250", "--turbulence", "light", "--sensors", "rtk")
    assert m.environment.seed == 7 and m == job_mission(to_toml(load()), params)
    assert _run_args("--uavs", "3").environment.seed == load().environment.seed
    assert _run_args("--uavs", "3").vehicles == _run_args("--uavs", "3", "--seed", "1").vehicles  # placement: 1


@pytest.mark.parametrize("argv, message", [
    (["--wind", "6"], "error: --wind '6': expected SPEED@DIR"),
    (["--wind", "fast@270"], "error: --wind 'fast@270': expected SPEED@DIR"),
    (["--wind", "nan@0"], "error: --wind 'nan@0': expected SPEED@DIR"),
    (["--wind=-3@0"], "error: --wind '-3@0': speed must be in [0, 100] m/s"),
    (["--turbulence", "gale"], "error: --turbulence: must be one of none, light, moderate, severe, got 'gale'"),
    (["--sensors", "lidar"], "error: --sensors: must be one of perfect, mocap, rtk, gps, got 'lidar'"),
])
def test_bad_cli_shortcut_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 argv: list[str], message: str) -> None:
    assert cli.main(["run", "--quiet", "--out", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == 1
    assert not (tmp_path / "r").exists()  # nothing started


# ------------------------------------------------------------------------------------------------ batch runs
WEATHER = dict(environment=Environment(wind_mps=4.0, wind_dir_deg=200.0, turbulence="moderate",
                                       gusts=(GustSpec(1.0, 2.0, 3.0, 90.0),), seed=3),
               sensors=Sensors(preset="rtk"), time_limit_s=4.0)


def test_batch_flies_the_weather_deterministically_and_the_seed_matters() -> None:
    """`run --batch` builds its vehicles through simbuild.vehicle_configs: the mission's weather is flown."""
    m = replace(load(), **WEATHER)  # type: ignore[arg-type]
    batch = Batch(m)
    assert all(v.plant.air is not None and v.telemetry.sensors is not None for v in batch.vehicles)
    a, b = batch.run(), Batch(m).run()
    other = Batch(replace(m, environment=replace(m.environment, seed=4))).run()
    still = Batch(replace(load(), time_limit_s=4.0)).run()
    for r in (a, b, other, still):
        r.pop("wall_time_s")
    assert a == b
    assert a["final_altitude_m"] != other["final_altitude_m"] != still["final_altitude_m"]


# ------------------------------------------------------------------------------------------------ full stack
def test_perfect_sensors_and_still_air_fly_todays_telemetry_bit_for_bit(tmp_path: Path, flight) -> None:
    """A mission that spells out every weather default (still air, perfect sensors, auto drag) flies the very
    telemetry and setpoints of the unchanged default mission (the session's shared `run --time-limit 3`), and
    keeps no truth log. Both exit 1: the time limit, 3 s after the start, far from the goal."""
    explicit = write_mission(tmp_path / "explicit.toml", environment=Environment(seed=99),
                             sensors=Sensors(preset="perfect"))
    assert "[environment]" in explicit.read_text() and 'preset = "perfect"' in explicit.read_text()
    default = flight(*SHORT).expect(1)
    ma = default.metrics()
    mb = run_stack(tmp_path / "explicit", str(explicit), "--time-limit", "3", expect=1)
    for m in (ma, mb):
        assert_clean_lockstep(m)
    for vid in (1, 2):
        pa = streamed(default.out / f"sitl_v{vid}.tlog", 5000 - 20)
        pb = streamed(tmp_path / "explicit" / f"sitl_v{vid}.tlog", 5000 - 20)
        assert len(pa) > 500 and pa == pb
    assert not list(tmp_path.glob("*/*_truth.tlog")) and not list(default.out.glob("*_truth.tlog"))


def test_weather_lockstep_run_is_the_same_run_twice(tmp_path: Path) -> None:
    """Turbulence, a gust and rtk noise, full stack, twice: the same metrics, telemetry and truth."""
    mission = write_mission(tmp_path / "w.toml", **WEATHER)
    runs = [run_stack(tmp_path / name, str(mission), "--time-limit", "3", expect=1) for name in ("a", "b")]
    for m in runs:
        assert_clean_lockstep(m)
        m.pop("wall_time_s")
        for key in TAIL_DEPENDENT:
            m.pop(key, None)  # where the launcher stopped the processes is a race by design (tests/test_perf.py)
    assert runs[0] == runs[1]
    for vid in (1, 2):
        for name in (f"sitl_v{vid}.tlog", f"sitl_v{vid}_truth.tlog"):
            pa, pb = (streamed(tmp_path / r / name, 5000 - 20) for r in ("a", "b"))
            assert len(pa) > 300 and pa == pb, name
        truth = samples(tmp_path / "a" / f"sitl_v{vid}_truth.tlog", vid)
        assert len(set(truth["wind"].values())) > 100  # turbulent: a new wind every sample


def test_rtk_telemetry_is_the_truth_plus_noise_of_the_presets_size_and_metrics_use_the_truth(
        tmp_path: Path) -> None:
    """LOCAL_POSITION_NED and ATTITUDE minus the truth of the sample they were drawn for (50 ms latency: the
    newest sample at least that old, 60 ms on the 20 ms grid) is white noise + a slow bias. The white sigma,
    estimated from successive differences (the bias moves 0.05 mm per sample), is within 10 % of the preset's
    pooled over the axes of both UAVs (N ~ 2700: 5 standard errors; measured within 4 %), within 25 % per axis;
    the mean error (the bias, std 2 cm) within 4 std. The metrics are those of the truth, not of the link."""
    mission = write_mission(tmp_path / "rtk.toml", radii_m=(5.0, 4.0), time_limit_s=15.0,
                            sensors=Sensors(preset="rtk"))
    metrics = run_stack(tmp_path / "r", str(mission), expect=0)
    assert metrics["arrived_all"]
    assert_clean_lockstep(metrics)
    spec, lag_ms = PRESETS["rtk"], 60
    pooled: dict[str, list[float]] = {"pos": [], "att": []}
    run = RunDir(tmp_path / "r")
    for vid in (1, 2):
        link, truth = samples(run.sitl_tlog(vid), vid), samples(run.truth_tlog(vid), vid)
        for kind, sigma in (("pos", spec.pos_white_m), ("vel", spec.vel_white_mps), ("att", spec.att_white_rad)):
            times = [t for t in sorted(link[kind]) if t >= 2100 and t - lag_ms in truth[kind]]  # errors from 2 s
            assert len(times) > 250
            err = [[link[kind][t][i] - truth[kind][t - lag_ms][i] for t in times] for i in range(3)]
            for i in range(3):
                diffs = [b - a for a, b in zip(err[i], err[i][1:])]
                white = statistics.pstdev(diffs) / math.sqrt(2.0)
                assert white == pytest.approx(sigma[i], rel=0.25), (vid, kind, i)
                if kind in pooled:
                    pooled[kind] += [d / sigma[i] for d in diffs]
                if kind == "pos":
                    assert abs(statistics.fmean(err[i])) < 4 * spec.pos_bias_m[i] + 3 * sigma[i]
    for kind, ratios in pooled.items():
        assert statistics.pstdev(ratios) / math.sqrt(2.0) == pytest.approx(1.0, rel=0.10), kind
    # metrics.json = the metrics of the truth log; the link's estimate would give other numbers
    m = load(mission)
    logs = read_logs(m, sources_in(run.tlogs(), run))
    assert [classify(p).kind for p in sorted(run.path.glob("sitl_v1*.tlog"))] == ["sitl", "truth"]  # type: ignore
    link_traces = {}
    for vid in (1, 2):
        tr = link_traces[vid] = mx.Trace()
        mx.read_positions(run.sitl_tlog(vid), vid, m.goal_xy_m, tr)
        truth_pos = samples(run.truth_tlog(vid), vid)["pos"]
        assert logs.traces[vid].pos_m[-1] == frames.ned_to_nwu(*truth_pos[max(truth_pos)])
    kw = dict(start_s=m.start_s, radii_m=m.radii_m, protocol=True, law=m.law, clock=m.clock, mission=m.name)
    from_truth, from_link = mx.compute(logs.traces, **kw), mx.compute(link_traces, **kw)  # type: ignore[arg-type]
    assert metrics["arrival_s"] == from_truth["arrival_s"] != from_link["arrival_s"]
    assert metrics["final_altitude_m"] == from_truth["final_altitude_m"] != from_link["final_altitude_m"]
    again, _ = report([run.path], out=tmp_path / "again", plots=False)  # `rendezvous report` reads the same logs
    assert {k: v for k, v in again.items() if k != "wall_time_s"} == {k: v for k, v in metrics.items()
                                                                     if k not in ("wall_time_s", "plots")}


def test_realtime_clock_flies_a_windy_mission(tmp_path: Path) -> None:
    """`--clock realtime` with wind: the simulator paces by the wall clock, the vehicles fly in the wind and the
    truth log records it."""
    metrics = run_stack(tmp_path / "rt", "--clock", "realtime", "--speedup", "4", "--wind", "4@90",
                        "--time-limit", "3", expect=1)
    assert metrics["clock"] == "realtime" and metrics["sim_time_s"] >= 2.5
    assert metrics["failures"] == ["time limit of 3 s (simulated) reached"]
    for vid in (1, 2):
        truth = samples(tmp_path / "rt" / f"sitl_v{vid}_truth.tlog", vid)
        winds = {w for t, w in truth["wind"].items() if t > 2000}  # the steps after the mission start
        assert len(winds) == 1 and winds.pop() == pytest.approx((0.0, -4.0, 0.0), abs=1e-6)  # from the east
        assert {w for t, w in truth["wind"].items() if t <= 2000} == {(0.0, 0.0, 0.0)}  # calm before it
        assert len(truth["pos"]) > 100
