"""The autopilots' own inner loops flying the paper's scenario: PX4's and ArduCopter's attitude and rate loops,
mixers and rotors (simlink/physics/rotorcraft.py) behind the personalities; the fused PX4 path against its
reference ticks; their parameters by name in mission files and over MAVLink; the metrics they add."""

from __future__ import annotations

import json
import math
import random
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import fields, replace
from pathlib import Path

import pytest
from conftest import Gcs, SitlProcess, assert_clean_lockstep
from harness import mavproxy_on_gcs_port
from pymavlink.dialects.v20 import common as mavlink2

from companion.control.translation import TILT_ANGLES, TILT_ROLL_FIRST, TILT_VECTOR, TranslationGains
from companion.frames import quat_from_euler
from mission.analysis import metrics as mx
from mission.engines.fleet.engine import Fleet
from mission.engines.fleet.setup import build
from mission.spec import overrides, schema
from mission.spec.build import companion_config
from mission.spec.schema import MissionError, load
from mission.spec.simbuild import vehicle_configs
from simlink import config as simconfig
from simlink.autopilot.ardupilot_loops import ApParams
from simlink.autopilot.px4_loops import Px4Params
from simlink.endpoint import params as params_mod
from simlink.endpoint import vehicle as vehicle_mod
from simlink.endpoint.vehicle import VehicleConfig, VehicleCore
from simlink.environment.weather import WindSpec
from simlink.physics import motors as M
from simlink.physics import rotorcraft as R
from simlink.physics.attitude import AttitudeGains
from simlink.physics.drag import Drag
from simlink.physics.plant import Air, Plant

ROOT = Path(__file__).resolve().parents[1]


def paper(loop: str) -> schema.Mission:
    """The embedded paper scenario with every vehicle on `loop` (ArduCopter's loop on ArduCopter vehicles)."""
    m = load(None)
    if loop == "ardupilot":
        m = replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles))
    return overrides.apply(m, inner_loop=loop)


# ------------------------------------------------------------------ the fused PX4 path against its reference
def _plant_pair(cfg: VehicleConfig, s0: tuple[float, ...], air: bool) -> list[tuple[Plant, R.Px4Rotorcraft]]:
    out = []
    for _ in range(2):
        a = Air(WindSpec(4.0, 270.0, turbulence="light").at_vehicle(3, 0), Drag(), cfg.airframe.mass_kg) \
            if air else None
        pl = Plant(cfg.airframe, AttitudeGains(), (0.0, 0.0, 50.0), 0.0, 1000.0, 1000.0, a)
        pl.pinned = pl.landed = False
        pl.state = s0  # type: ignore[assignment]
        rc = R.Px4Rotorcraft(cfg.px4_params, cfg.rotors, cfg.airframe, 1000.0)
        rc.arm(pl)
        out.append((pl, rc))
    return out


def test_fused_px4_path_equals_its_reference_ticks():
    """Px4Rotorcraft.fly (the OFFBOARD hot path) against `step` + Plant.step (the pure functions, tick by tick):
    random attitudes, rates, setpoints (to 46 deg and any yaw), thrusts that saturate, PX4's thrust model and
    airmode, yaw D and feedforward gains, filters off, wind and drag, flown in uneven chunks: the state, rotor
    speeds, commands, filters and integrators
    agree to 1e-12 (measured: 3.4e-15; the fused path reassociates the attitude controller, the Butterworth
    outputs and the integrator's constants, and folds the wrench's), the filters' delay elements to 1e-9 (measured
    1.2e-12), the saturation counts exactly."""
    rng = random.Random(20260101)
    worst = 0.0
    saturated = 0
    for trial in range(24):
        px4_set = (("THR_MDL_FAC", rng.choice([0.0, 0.0, 0.45])), ("MC_AIRMODE", float(rng.choice([0, 0, 1]))))
        if trial % 3 == 2:  # the fused loop's other branches: yaw D, feedforward, no yaw low-pass, a filter off
            px4_set += (("MC_YAWRATE_D", 0.002), ("MC_ROLLRATE_FF", 0.05), ("MC_YAW_TQ_CUTOFF", 0.0),
                        ("IMU_DGYRO_CUTOFF", rng.choice([20.0, 0.0])))
        cfg = VehicleConfig(inner_loop="px4", px4_set=px4_set)
        q = quat_from_euler(rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-3.1, 3.1))
        s0 = (rng.uniform(-0.3, 0.3), rng.uniform(-1, 1), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1),
              rng.uniform(-3, 3), rng.uniform(-1, 1), 50.0, rng.uniform(-1, 1), 0.0, rng.uniform(-2, 2), 0.0, 0.0)
        thrust = rng.uniform(0.2, 1.0)
        (p1, r1), (p2, r2) = _plant_pair(cfg, s0, air=trial % 4 == 3)
        k = 0
        while k < 1200:
            m = min(rng.randint(1, 40), 1200 - k)
            assert r1.fly(p1, q, thrust, m, 1e9, 1e9) == m
            for _ in range(m):
                p2.inputs = r2.step(p2, q, thrust)
                p2.step()
            k += m
        assert p1.tick == p2.tick == 1200
        pairs = [*zip(p1.state, p2.state), *zip(r1.omega, r2.omega), *zip(r1.cmd, r2.cmd),
                 *zip(r1.rate_sp, r2.rate_sp), *zip(r1.rates.integral, r2.rates.integral),
                 (r1.rates.yaw_torque, r2.rates.yaw_torque), *zip(r1.gyro.prev, r2.gyro.prev)]
        worst = max(worst, *(abs(a - b) / max(1.0, abs(b)) for a, b in pairs))
        # the filters' delay elements (direct form II: large and cancelling, x / (1 + a1 + a2) ~ 20 x): looser
        delays = [(a, b) for x, y in zip(r1.gyro.rate_lpf + r1.gyro.accel_lpf, r2.gyro.rate_lpf + r2.gyro.accel_lpf)
                  for a, b in zip(x, y)]
        assert all(abs(a - b) <= 1e-9 * max(1.0, abs(b)) for a, b in delays)
        assert (r1.rate_steps, r1.saturated_steps) == (r2.rate_steps, r2.saturated_steps) == (600, r2.saturated_steps)
        saturated += r1.saturated_steps > 0
    assert worst < 1e-12, worst
    assert saturated >= 5  # the saturated mixes (the general allocator inside the fused loop) are exercised


def test_fused_px4_path_stops_where_the_generic_path_must_act():
    """As Plant.fly: before the offboard-loss tick, and after touching the ground (landed, level, booked then)."""
    cfg = VehicleConfig(inner_loop="px4")
    (pl, rc), _ = _plant_pair(cfg, (0.0,) * 6 + (0.05, -1.0, 0.0, 0.0, 0.0, 0.0), air=False)
    done = rc.fly(pl, (1.0, 0.0, 0.0, 0.0), 0.1, 500, 1e9, 1e9)
    assert 0 < done < 500 and pl.landed and pl.state[6] == 0.0 and pl.landed_since_s == (pl.tick - 1) * pl.dt
    (pl, rc), _ = _plant_pair(cfg, (0.0,) * 6 + (5.0, 0.0, 0.0, 0.0, 0.0, 0.0), air=False)
    assert rc.fly(pl, (1.0, 0.0, 0.0, 0.0), 0.65, 500, last_setpoint_s=0.0, loss_timeout_s=0.1) == 101


def test_rotor_inputs_are_the_x_quad_wrench_in_the_papers_frame():
    rot, af = M.Rotors(), VehicleConfig().airframe
    rng = random.Random(5)
    for _ in range(50):
        w = tuple(rng.uniform(0.0, 320.0) for _ in range(4))
        thrust, tx, ty, tz = M.x_quad_wrench(rot, af.arm_m, w)  # type: ignore[arg-type]
        u1, u2, u3, u4 = R.rotor_inputs(rot, af.arm_m, w)  # type: ignore[arg-type]
        assert (u1, u2 * af.arm_m, u3 * af.arm_m, u4) == pytest.approx((thrust, tx, -ty, -tz), rel=1e-14, abs=1e-15)


# ------------------------------------------------------------------ the paper's flight on each inner loop
@pytest.fixture(scope="module")
def flights(batch_flight) -> dict[str, dict]:  # noqa: ANN001
    """The paper scenario in batch, still air, perfect sensors, on each inner loop (the session's shared flights:
    tests/test_fleet_inner_loops.py reads them too)."""
    return {loop: batch_flight(paper(loop))[1] for loop in ("ideal", "px4", "ardupilot")}


@pytest.mark.parametrize("loop", ["px4", "ardupilot"])
def test_the_paper_scenario_arrives_on_the_autopilots_own_inner_loop(flights: dict[str, dict], loop: str):
    """Every UAV inside 0.1 m, together (logn), far apart; the rotors rarely at a bound; the vehicle's true hover
    command is not the linear model's 0.5 (quadratic rotors: PX4's collective 0.653, ArduCopter's linearized
    throttle 0.477). Measured: arrival at 0.1 m 26.728 s (both), spread < 1 us, min separation 0.511 m,
    saturation 0.30 % (px4) / 0.12 % (ardupilot), attitude error rms 3.1-5.3 deg (ideal 3.0-4.4: the setpoint's
    steps at the start), max tilt 41 deg (the 30 deg roll and pitch clips together)."""
    res = flights[loop]
    assert res["arrived_all"] and not res["failures"]
    assert all(t is not None for t in res["arrival_s"]["0.1"].values())
    assert res["spread_s"]["0.1"] < 1e-3
    assert res["min_separation"]["m"] >= 0.45
    sat = res["motor_saturation_fraction"]
    assert set(sat) == {"1", "2"} and all(0.0 <= f <= 0.01 for f in sat.values()), sat
    hover = {h["vehicle"] for h in res["hover_thrust"].values()}
    assert len(hover) == 1
    (v,) = hover
    if loop == "px4":  # PX4's collective is the rotors' (quadratic) command; ArduCopter linearizes its throttle
        assert not 0.45 <= v <= 0.55
    assert v == pytest.approx(0.6532 if loop == "px4" else 0.4774, abs=1e-4)
    for h in res["hover_thrust"].values():  # the companion's estimate, when it reports one (its monitor's "hover")
        assert h["companion"] is None or h["companion"] == pytest.approx(v, abs=0.01), h
    for key in ("attitude_error_rms_deg", "max_tilt_deg"):
        assert all(x is not None and 0.0 < x < 60.0 for x in res[key].values()), (key, res[key])
    # the same rendezvous as the ideal loop's to the millisecond: the inner loops are fast against the outer one
    for vid, t in res["arrival_s"]["0.1"].items():
        assert t == pytest.approx(flights["ideal"]["arrival_s"]["0.1"][vid], abs=1e-3)
    for vid, z in res["final_altitude_m"].items():
        assert z == pytest.approx(flights["ideal"]["final_altitude_m"][vid], abs=0.01)
    assert "inner loop: attitude error rms" in mx.table(res)


@pytest.mark.parametrize("loop", ["px4", "ardupilot"])
def test_ten_uavs_keep_their_motors_off_the_bounds_with_the_outer_loop_limits(loop: str):
    """Ten UAVs (seed 5: the worst of seeds 1-5 on either loop), still air, exact values. With the paper's clips
    (thrust_max 1, tilt per angle) the start saturates the mixer: a motor at 0 or 1 in 3.86 % (px4) / 2.98 %
    (ardupilot) of the worst UAV's rate-loop steps, thrust_norm 1 and a bang-bang pitch for the first second
    (docs/laws.md "Outer-loop limits"). With each loop's auto limits, PX4's (the collective <= 0.9, the tilt limited
    on the thrust vector at the 41.4 deg the per-angle clips allow together) and ArduCopter's (the collective
    <= 0.85, each angle clipped with the pitch inverted from the clipped roll): 0.34 % / 0.26 % (seeds 1-5: at most
    the same), within the 1 % target, the same rendezvous (logn spread at 0.1 m < 0.01 ms, separation >= 0.45 m),
    the tilt flown below 45 deg (the limit plus the attitude loop's overshoot). Seeds 1 (ArduCopter's first
    attitude step at the ceiling: 1.03 % with roll-first at 0.9) and 2 (its bang-bang pitch: 2.67 % with its former
    auto, 0.9 and the clips) within the target too (measured 0.26 % / 0.25 %). All flown as one fleet (its
    saturation counts are batch's, equal: tests/test_fleet_inner_loops.py; 2.7x faster here on ArduCopter's loop,
    1.5x on PX4's)."""
    def on_loop(seed: int) -> schema.Mission:
        base = schema.random_mission(load(None), 10, seed)
        if loop == "ardupilot":
            base = replace(base, vehicles=tuple(replace(v, autopilot="ardupilot") for v in base.vehicles))
        return overrides.apply(base, inner_loop=loop)

    m = on_loop(5)
    auto = {"px4": (0.9, TILT_VECTOR), "ardupilot": (0.85, TILT_ROLL_FIRST)}[loop]
    assert {(companion_config(m, v.id).translation.thrust_max, companion_config(m, v.id).translation.tilt_mode)
            for v in m.vehicles} == {auto}
    clips, limited, *others = Fleet(build([overrides.apply(m, thrust_max=1.0, tilt_limit="angles"), m, on_loop(1),
                                           on_loop(2)], [True] * 4)).run()
    before = clips["motor_saturation_fraction"]
    assert max(before.values()) > 0.02, before  # what the limits are for
    for res in (limited, *others):
        assert max(res["motor_saturation_fraction"].values()) < 0.01, res  # the acceptance target
    for res in (clips, limited, *others):
        assert res["arrived_all"] and not res["failures"]
        assert res["spread_s"]["0.1"] < 1e-5 and res["min_separation"]["m"] >= 0.45
    assert max(limited["max_tilt_deg"].values()) < 45.0
    for vid, t in limited["arrival_s"]["0.1"].items():  # the rendezvous is the same within the first second's change
        assert t == pytest.approx(clips["arrival_s"]["0.1"][vid], abs=0.02)


def test_the_outer_limits_follow_the_inner_loop_unless_given():
    """[gains] thrust_max / tilt_limit auto: the paper's clips on the ideal loop (the embedded mission's companions
    are what they were), PX4's ceiling with the vector limit, ArduCopter's lower ceiling with the roll-first clips;
    given values win; bad ones are one line naming the key."""
    def limits(m: schema.Mission) -> set[tuple[float, int]]:
        return {(companion_config(m, v.id).translation.thrust_max, companion_config(m, v.id).translation.tilt_mode)
                for v in m.vehicles}

    assert limits(load(None)) == {(1.0, TILT_ANGLES)} == {(TranslationGains().thrust_max,
                                                           TranslationGains().tilt_mode)}
    assert limits(paper("px4")) == {(0.9, TILT_VECTOR)} and limits(paper("ardupilot")) == {(0.85, TILT_ROLL_FIRST)}
    assert limits(overrides.apply(paper("px4"), thrust_max=0.8, tilt_limit="angles")) == {(0.8, TILT_ANGLES)}
    assert limits(overrides.apply(load(None), tilt_limit="vector")) == {(1.0, TILT_VECTOR)}
    assert limits(overrides.apply(paper("px4"), tilt_limit="roll_first")) == {(0.9, TILT_ROLL_FIRST)}
    mixed = replace(load(None), vehicles=(replace(load(None).vehicles[0], inner_loop="px4"), load(None).vehicles[1]))
    assert [companion_config(mixed, i).translation.thrust_max for i in (1, 2)] == [0.9, 1.0]
    with pytest.raises(MissionError, match=r"^gains\.thrust_max: must be <= 1\.0, got 1\.5"):
        overrides.apply(load(None), thrust_max=1.5)
    with pytest.raises(MissionError, match=r"^gains\.tilt_limit: must be one of auto, angles, vector"):
        overrides.apply(load(None), tilt_limit="cone")


def test_the_ideal_loop_adds_no_saturation_and_keeps_its_table(flights: dict[str, dict]):
    res = flights["ideal"]
    assert "motor_saturation_fraction" not in res and "inner loop" not in mx.table(res)
    for h in res["hover_thrust"].values():  # nothing to report of a plant without rotors; the companion's model
        assert h["vehicle"] is None and (h["companion"] is None or h["companion"] == pytest.approx(0.5, abs=0.01))
    assert res["attitude_error_rms_deg"]["1"] > 0.0 and res["max_tilt_deg"] == {
        k: v for k, v in res["peak_tilt_deg"].items()}  # the peak is in the approach


def test_the_ideal_mission_builds_the_vehicles_it_built():
    """The embedded mission's vehicles: ideal loop, the plant's attitude loop every 2nd tick, no rotorcraft, no
    inner-loop parameters, no truth log (no weather): the paper's run, bit for bit (tests/test_cli_runs.py and the
    reference tests pin its numbers)."""
    for cfg in vehicle_configs(load(None)):
        assert cfg.inner_loop == "ideal" and not cfg.weather and cfg.plant_input_rate_hz == cfg.attitude_rate_hz
        v = VehicleCore(cfg)
        assert v.plant.inner_every == 2 and v.personality.motor_record is None
        assert getattr(v.personality, "rotorcraft", None) is None and v.personality.param_names[-1] == "SIM_THRUST_MAX"


@pytest.mark.parametrize("loop", ["px4", "ardupilot"])
def test_the_stack_records_what_batch_measures(tmp_path: Path, loop: str, flights: dict[str, dict]):
    """`rendezvous run` on each autopilot's loop (the full stack: simulator and companions over UDP): the truth log
    carries the inner loop's record (DEBUG_VECT "motors"), so the metrics from the logs alone are batch's
    (saturation exactly, the rest to float32 telemetry)."""
    out = tmp_path / "run"
    mission_file = tmp_path / "mission.toml"
    mission_file.write_text(schema.to_toml(paper(loop)))
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", str(mission_file), "--quiet", "--out",
                           str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "inner loop: attitude error rms" in proc.stdout
    stack = json.loads((out / "metrics.json").read_text())
    assert_clean_lockstep(stack)
    assert (out / "sitl_v1_truth.tlog").exists()
    batch = flights[loop]
    assert stack["motor_saturation_fraction"] == batch["motor_saturation_fraction"]
    assert stack["hover_thrust"] == batch["hover_thrust"]
    for key in ("attitude_error_rms_deg", "max_tilt_deg"):
        assert stack[key] == pytest.approx(batch[key], abs=1e-4)
    for vid, t in batch["arrival_s"]["0.1"].items():
        assert stack["arrival_s"]["0.1"][vid] == pytest.approx(t, abs=1e-5)


# ------------------------------------------------------------------ parameters by name
def _param(v: VehicleCore, gcs: Gcs, msg) -> list:
    v.receive(gcs.frame(msg), "gcs", v.time_s)
    return [m for frame, _ in v.take_outbox() for m in Gcs.parse(frame) if m.get_type() == "PARAM_VALUE"]


def test_px4_parameters_by_name_and_the_loop_uses_them(gcs: Gcs):
    """PARAM_REQUEST_READ / PARAM_SET of the inner loop's parameters by PX4's names; a new MC_ROLL_P is the
    attitude loop's gain at once (a roll step's time constant is 1 / MC_ROLL_P: 0.15 s, then 0.33 s)."""
    v = VehicleCore(VehicleConfig(inner_loop="px4", spawn_pos_nwu_m=(0.0, 0.0, 10.0)))
    names = v.personality.param_names
    assert names[:3] == ("COM_OF_LOSS_T", "SIM_MASS", "SIM_THRUST_MAX") and "MC_ROLL_P" in names and len(names) == 34
    (p,) = _param(v, gcs, gcs.mav.param_request_read_encode(1, 1, b"MC_ROLL_P", -1))
    assert p.param_value == pytest.approx(6.5) and p.param_type == mavlink2.MAV_PARAM_TYPE_REAL32
    assert p.param_count == 34 and p.param_index == names.index("MC_ROLL_P")
    (p,) = _param(v, gcs, gcs.mav.param_request_read_encode(1, 1, b"MPC_THR_HOVER", -1))
    assert p.param_value == pytest.approx(0.6532, abs=1e-4)  # the airframe's true hover command
    (p,) = _param(v, gcs, gcs.mav.param_request_read_encode(1, 1, b"MC_AIRMODE", -1))
    assert p.param_type == mavlink2.MAV_PARAM_TYPE_INT32 and p.param_value == 0.0
    (p,) = _param(v, gcs, gcs.mav.param_set_encode(1, 1, b"MC_AIRMODE", 3.0, mavlink2.MAV_PARAM_TYPE_INT32))
    assert p.param_value == 0.0 and v.dropped["bad_param_set"] == 1  # out of PX4's range: refused, the value kept

    def roll_t63(gain: float | None) -> float:
        if gain is not None:
            (p,) = _param(v, gcs, gcs.mav.param_set_encode(1, 1, b"MC_ROLL_P", gain, mavlink2.MAV_PARAM_TYPE_REAL32))
            assert p.param_value == pytest.approx(gain)
            assert v.personality.rotorcraft.p.MC_ROLL_P == pytest.approx(gain)  # type: ignore[attr-defined]
        w = VehicleCore(v.cfg)
        q = quat_from_euler(math.radians(10.0), 0.0, 0.0)
        for msg in (gcs.mav.set_attitude_target_encode(0, 1, 1, 0x07, q, 0, 0, 0, 0.6532),
                    gcs.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                    gcs.mav.command_long_encode(1, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0)):
            w.receive(gcs.frame(msg), "gcs", 0.0)
        for k in range(400):
            w.last_setpoint_s = w.time_s
            w.advance(0.002)
            if w.state[0] >= (1.0 - math.exp(-1.0)) * math.radians(10.0):
                return (k + 1) * 0.002
        raise AssertionError("no roll")

    assert roll_t63(None) == pytest.approx(1.0 / 6.5, rel=0.15)
    assert roll_t63(3.0) == pytest.approx(1.0 / 3.0, rel=0.15)


def test_ardupilot_parameters_by_name_and_the_learned_hover(gcs: Gcs):
    v = VehicleCore(VehicleConfig(inner_loop="ardupilot", autopilot="ardupilot"))
    names = v.personality.param_names
    assert "ATC_ANG_RLL_P" in names and names.count("MOT_THST_HOVER") == 1 and len(names) == 7 + 42
    (p,) = _param(v, gcs, gcs.mav.param_request_read_encode(1, 1, b"ATC_ANG_RLL_P", -1))
    assert p.param_value == pytest.approx(4.5)
    (p,) = _param(v, gcs, gcs.mav.param_request_read_encode(1, 1, b"MOT_THST_HOVER", -1))
    assert p.param_value == pytest.approx(0.4774, abs=1e-4)  # the plant's, what ArduCopter learns
    (p,) = _param(v, gcs, gcs.mav.param_set_encode(1, 1, b"MOT_THST_HOVER", 0.3, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert p.param_value == pytest.approx(0.4774, abs=1e-4)  # learned, not set
    (p,) = _param(v, gcs, gcs.mav.param_set_encode(1, 1, b"ATC_ANG_RLL_P", 6.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert p.param_value == pytest.approx(6.0) and v.personality.rotorcraft.p.ATC_ANG_RLL_P == 6.0  # type: ignore
    (p,) = _param(v, gcs, gcs.mav.param_request_read_encode(1, 1, b"ATC_RATE_FF_ENAB", -1))
    assert p.param_type == mavlink2.MAV_PARAM_TYPE_INT8 and p.param_value == 1.0
    (p,) = _param(v, gcs, gcs.mav.param_set_encode(1, 1, b"SIM_MASS", 2.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert p.param_value == pytest.approx(0.65)  # the rotors cannot hover 2 kg: refused, not a crash


def test_sitl_process_serves_the_inner_loops_parameters(sitl: Callable[..., SitlProcess], gcs: Gcs):
    """`rendezvous sitl --inner-loop px4` over UDP: PARAM_REQUEST_READ MC_ROLL_P -> 6.5, PARAM_SET changes it (the
    echo, then a read), PARAM_REQUEST_LIST gives all 34 by index."""
    sim = sitl("--inner-loop", "px4")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    vehicle = ("127.0.0.1", sim.ports[0])

    def ask(msg, want: Callable[[list], bool], timeout_s: float = 5.0) -> list:
        seen: list = []
        deadline = time.monotonic() + timeout_s
        sock.sendto(gcs.frame(msg), vehicle)
        while time.monotonic() < deadline:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            seen += [m for m in Gcs.parse(data) if m.get_type() == "PARAM_VALUE"]
            if want(seen):
                return seen
        raise AssertionError(f"no answer: {[(m.param_id, m.param_value) for m in seen]}")

    try:
        def named(name: str) -> Callable[[list], bool]:
            return lambda seen: any(m.param_id == name for m in seen)

        got = ask(gcs.mav.param_request_read_encode(1, 1, b"MC_ROLL_P", -1), named("MC_ROLL_P"))
        assert [m.param_value for m in got if m.param_id == "MC_ROLL_P"][0] == pytest.approx(6.5)
        got = ask(gcs.mav.param_set_encode(1, 1, b"MC_ROLL_P", 5.25, mavlink2.MAV_PARAM_TYPE_REAL32),
                  named("MC_ROLL_P"))
        assert [m.param_value for m in got if m.param_id == "MC_ROLL_P"][0] == pytest.approx(5.25)
        got = ask(gcs.mav.param_request_read_encode(1, 1, b"MC_ROLL_P", -1), named("MC_ROLL_P"))
        assert [m.param_value for m in got if m.param_id == "MC_ROLL_P"][-1] == pytest.approx(5.25)
        got = ask(gcs.mav.param_request_list_encode(1, 1), lambda seen: len({m.param_index for m in seen}) >= 34)
        by_name = {m.param_id: m for m in got}
        assert len(by_name) == 34 and by_name["MPC_THR_HOVER"].param_value == pytest.approx(0.6532, abs=1e-4)
        assert by_name["MC_ROLL_P"].param_value == pytest.approx(5.25) and by_name["MC_ROLL_P"].param_count == 34
    finally:
        sock.close()


def test_mavproxy_param_show_mc_roll_p(sitl: Callable[..., SitlProcess], tmp_path: Path):
    """MAVProxy fetches the table (FTP NAKed, PARAM_REQUEST_LIST) and `param show MC_ROLL_P` prints 6.5."""
    with mavproxy_on_gcs_port(sitl, tmp_path, "--clock", "realtime", "--inner-loop", "px4") as (_sim, proc, out):
        out.wait_for("Received 34 parameters", 20.0)
        assert proc.stdin is not None
        proc.stdin.write(b"param show MC_ROLL_P\n")
        proc.stdin.flush()
        line = out.wait_for("MC_ROLL_P ", 5.0)
        assert float(line.split()[-1]) == pytest.approx(6.5), line


# ------------------------------------------------------------------ mission files
def params_value(v: VehicleCore, name: str) -> float:
    return params_mod.value(v.cfg, name)


MISSION_PX4 = """
[mission]
name = "px4-tuned"
[airframe]
inner_loop = "px4"
[airframe.rotors]
k_thrust = 3.2e-5
[inner_loop.px4]
MC_ROLL_P = 5.0
MC_AIRMODE = 1
MPC_THR_HOVER = 0.66
[[vehicles]]
id = 1
start_m = [4.0, -20.0, 1.0]
altitude_m = 1.0
[[vehicles]]
id = 2
start_m = [8.0, 20.0, 1.5]
altitude_m = 1.5
inner_loop = "ideal"
"""


def test_a_mission_file_sets_the_inner_loop_its_rotors_and_parameters(tmp_path: Path):
    path = tmp_path / "m.toml"
    path.write_text(MISSION_PX4)
    m = load(path)
    assert m.inner_loop == "px4" and m.rotors.k_thrust == 3.2e-5 and m.rotors.omega_max_radps == 320.0
    assert m.px4_params == (("MC_ROLL_P", 5.0), ("MC_AIRMODE", 1.0), ("MPC_THR_HOVER", 0.66))
    assert schema.parse(__import__("tomllib").loads(schema.to_toml(m))) == m  # what a run's mission.toml carries
    c1, c2 = vehicle_configs(m)
    assert (c1.inner_loop, c2.inner_loop) == ("px4", "ideal") and c1.rotors.k_thrust == 3.2e-5
    p = c1.px4_params
    assert (p.MC_ROLL_P, p.MC_AIRMODE, p.MPC_THR_HOVER, p.MC_PITCH_P) == (5.0, 1, 0.66, 6.5)
    v = VehicleCore(c1)
    assert v.personality.rotorcraft.p.MC_ROLL_P == 5.0  # type: ignore[attr-defined]
    assert params_value(v, "MPC_THR_HOVER") == pytest.approx(0.66)  # what companion/vehicle/dialect.py reads


@pytest.mark.parametrize(("text", "error"), [
    ("[inner_loop.px4]\nMC_ROLL_Q = 5.0\n", "inner_loop.px4.MC_ROLL_Q: not a PX4 inner-loop parameter (known: "),
    ("[inner_loop.ardupilot]\nMOT_THST_HOVER = 0.4\n", "inner_loop.ardupilot.MOT_THST_HOVER: learned in flight"),
    ("[inner_loop.px4]\nMC_AIRMODE = 3\n", "inner_loop.px4.MC_AIRMODE: must be an integer in [0, 2], got 3"),
    ("[airframe]\ninner_loop = \"betaflight\"\n", "airframe.inner_loop: must be one of ideal, px4, ardupilot"),
    ("[airframe]\ninner_loop = \"px4\"\nrotors = {k_thrust = 1e-6}\n", "airframe.rotors: full thrust"),
    ("[airframe]\ninner_loop = \"ardupilot\"\n", "airframe.inner_loop: 'ardupilot' is ArduCopter's inner loop, but "
                                                "vehicle 1 flies autopilot 'px4'"),
])
def test_a_bad_inner_loop_key_is_one_line_naming_it(tmp_path: Path, text: str, error: str):
    path = tmp_path / "bad.toml"
    path.write_text(text + "[[vehicles]]\nid = 1\nstart_m = [0.0, 0.0, 1.0]\naltitude_m = 1.0\n")
    with pytest.raises(MissionError) as exc:
        load(path)
    assert error in str(exc.value) and "\n" not in str(exc.value)
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "run", str(path), "--batch", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and error in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr


def test_a_mismatched_inner_loop_on_the_command_line_is_one_line():
    m = replace(load(None), vehicles=(replace(load(None).vehicles[0], autopilot="ardupilot"), load(None).vehicles[1]))
    with pytest.raises(MissionError, match=r"^--inner-loop px4: vehicle 1 flies autopilot 'ardupilot'"):
        overrides.apply(m, flags=True, inner_loop="px4")
    proc = subprocess.run([sys.executable, "-m", "mission.cli", "sitl", "--inner-loop", "px4", "--autopilot",
                           "ardupilot", "--local-port", "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "inner_loop 'px4'" in proc.stderr, proc.stderr


def test_the_sweep_axis_and_its_columns(tmp_path: Path):
    from mission.cli.main import build_parser
    from mission.sweep.runner import plan_sweep
    from mission.sweep.table import fields

    parser = build_parser()
    plan = plan_sweep(parser.parse_args(["sweep", "--inner-loop", "ideal,px4", "--law", "logn", "--out",
                                         str(tmp_path)]))
    assert [(j.params["inner_loop"], j.mission().inner_loop) for j in plan.jobs] == [("ideal", "ideal"),
                                                                                      ("px4", "px4")]
    assert plan.rows[1]["inner_loop"] == "px4" and plan.inner_loop and "inner_loop" in plan.sweep.cell_axes
    assert fields((0.1,), True)[-7:-4] == ["attitude_error_rms_deg", "max_tilt_deg", "motor_saturation_fraction"]
    assert "inner_loop" not in plan_sweep(parser.parse_args(["sweep", "--out", str(tmp_path)])).rows[0]
    with pytest.raises(MissionError, match="^--engine fleet: flies the ideal inner loop only"):
        plan_sweep(parser.parse_args(["sweep", "--inner-loop", "px4", "--engine", "fleet", "--out", str(tmp_path)]))


# ------------------------------------------------------------------ one name, one default, in each place
def test_the_mission_knows_the_simulators_names_and_defaults():
    """The mission may not import simlink (the companion loads no simulator): its copies agree."""
    assert schema.INNER_LOOPS == simconfig.INNER_LOOPS
    assert tuple(n for n, _ in schema.PX4_PARAMS) == simconfig.PX4_INNER_PARAMS == tuple(
        f.name for f in fields(Px4Params))
    assert tuple(n for n, _ in schema.AP_PARAMS) == simconfig.AP_INNER_PARAMS == tuple(
        f.name for f in fields(ApParams) if f.name != "MOT_THST_HOVER")
    ints = {n for n, r in (*schema.PX4_PARAMS, *schema.AP_PARAMS) if type(r).__name__ == "Int"}
    assert ints == simconfig._INT_PARAMS
    assert schema.RotorsSpec() == schema.RotorsSpec(**{f.name: getattr(M.Rotors(), f.name) for f in fields(M.Rotors)})
    assert mx.MOTORS_NAME.encode() == vehicle_mod.MOTORS_NAME
    for rotors, fac in ((schema.RotorsSpec(), 0.0), (schema.RotorsSpec(k_thrust=3.5e-5, omega_min_radps=30.0), 0.4)):
        m = replace(load(None), inner_loop="px4", rotors=rotors, px4_params=(("THR_MDL_FAC", fac),))
        cfg, af = vehicle_configs(m)[0], m.airframe
        assert cfg.rotors == M.Rotors(**{f.name: getattr(rotors, f.name) for f in fields(schema.RotorsSpec)})
        # MPC_THR_HOVER's default: the plant's true hover command, through the thrust model
        assert cfg.px4_params.MPC_THR_HOVER == M.hover_command(cfg.rotors, af.mass_kg, af.g_mps2, fac)
