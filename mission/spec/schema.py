"""Mission files: TOML read into validated, frozen dataclasses. The paper scenario is embedded as the default.

Every problem is reported as one `MissionError` line naming the field (`vehicles[1].altitude_m: ...`).
Frames: the paper's (x north, y west, z up), as in the article.

Each key is declared once, on its dataclass field: its default, its TOML table and name, and its rule (how it
is checked and written). `parse` and `to_toml` are both driven by those declarations.
"""

from __future__ import annotations

import math
import random
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import MISSING, Field, dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from companion.clock import SIM_EPOCH_UTC_MS
from companion.control.airframe import Airframe  # one airframe type for the mission, the companion and the simulator
from mission.spec.tomlkeys import (
    Axes,
    Bool,
    Int,
    MissionError,
    Num,
    Optional,
    Params,
    Radii,
    Rule,
    SecondsOrNever,
    Str,
    SubTable,
    TableList,
    Unset,
    UtcInstant,
    Vec,
    _quoted,
    toml_key,
    toml_value,
)

DEFAULT_MISSION = "paper.toml"
AUTOPILOTS = ("px4", "ardupilot")
# The simulated vehicle's inner loop ([airframe] inner_loop, per vehicle too): "ideal" the paper's attitude feedback
# linearization on U1..U4 (the default); "px4" / "ardupilot" that autopilot's own attitude and rate loops, mixer and
# thrust curve in front of the rotors of [airframe.rotors] (simlink/physics/rotorcraft.py), for a vehicle with that
# autopilot only. simlink.config.INNER_LOOPS has the same names (tests/test_inner_loop_flights.py keeps them equal).
INNER_LOOPS = ("ideal", "px4", "ardupilot")


# ------------------------------------------------------------------------------------ the mission
@dataclass(frozen=True)
class VehicleSpec:
    """One [[vehicles]] table: a UAV, its start, assigned altitude, initial heading and, simulated, how long
    before the mission epoch its autopilot booted (its time_boot_ms = simulation time + boot_offset_s)."""

    id: int
    start_m: tuple[float, float, float]
    altitude_m: float
    heading_deg: float | None  # None: pointing at the goal
    autopilot: str = "px4"  # the simulated vehicle's personality: "px4" or "ardupilot" (ArduCopter)
    boot_offset_s: float = 0.0
    inner_loop: str | None = None  # None: the mission's ([airframe] inner_loop)


_AUTO_OBSERVER = "auto, 4 rad/s when [environment] has wind, 0 (off) otherwise"
_AUTO_RHO_FILTER = "auto, 5 rad/s when [sensors] adds position noise, 0 (off) otherwise"
_AUTO_LATENCY = "auto, the [sensors] latency (latency_s as given, else its preset's)"
_AUTO_ATTITUDE_K = "auto, the inner loop's: ideal from attitude_poles, px4 and ardupilot as fitted"
_AUTO_THRUST_MAX = "auto, by the inner loop: 1 for ideal (the paper's clip), 0.9 for px4, 0.85 for ardupilot"
# where the tilt limit acts (companion/control/translation.py): "angles" each of roll and pitch (the paper's),
# "vector" the thrust direction's tilt, "roll_first" each angle with the pitch inverted with the clipped roll (no
# bang-bang pitch); "auto" by the inner loop (angles for ideal, vector for px4, roll_first for ardupilot)
TILT_LIMITS = ("auto", "angles", "vector", "roll_first")


@dataclass(frozen=True)
class Gains:
    """[gains]: the control poles, the tilt clip, the unicycle gains, and the flight software's weather gains:
    the disturbance observer's and the distance filter's double poles (rad/s; 0 off, None = -1 in TOML auto,
    resolved by mission/spec/build.py) and the logn reference's dK_r/dt term."""

    attitude_poles: tuple[float, float] = toml_key("gains", Vec(2, positive=True), default=(10.0, 15.0))
    altitude_poles: tuple[float, float] = toml_key("gains", Vec(2, positive=True), default=(2.0, 3.0))
    xy_poles: tuple[float, float] = toml_key("gains", Vec(2, positive=True), default=(2.0, 2.0))
    max_tilt_deg: float = toml_key("gains", Num(0.0, 80.0, strict_lo=True), default=30.0)
    k1: float = toml_key("gains", Num(0.0, strict_lo=True), default=0.2)
    k2: float = toml_key("gains", Num(0.0, strict_lo=True), default=1.0)
    k3: float = toml_key("gains", Num(0.0, strict_lo=True), default=1.0)
    observer_pole: float | None = toml_key("gains", Unset(Num(0.0, 100.0), _AUTO_OBSERVER), default=None)
    rho_filter_pole: float | None = toml_key("gains", Unset(Num(0.0, 100.0), _AUTO_RHO_FILTER), default=None)
    reference_kdot: bool = toml_key("gains", Bool(), default=True)
    # late telemetry (companion/control/predict.py): the estimate's age the companion predicts its state over (0:
    # no prediction), and its model of the vehicle's attitude loop, [K1 1/s^2, K2 1/s] of phi'' = K1 (phi_d - phi)
    # - K2 phi': the user's statement of the autopilot's response (the companion is not told its internals)
    telemetry_latency_s: float | None = toml_key("gains", Unset(Num(0.0, 10.0), _AUTO_LATENCY), default=None)
    predictor_attitude_k: tuple[float, float] | None = toml_key("gains", Unset(Vec(2, positive=True), _AUTO_ATTITUDE_K),
                                                                 default=None)
    # the outer loop's limits for a vehicle with motors (companion/control/translation.py): the collective ceiling
    # (a share of the thrust at command 1) and where max_tilt_deg acts; None / "auto": by the inner loop
    thrust_max: float | None = toml_key("gains", Unset(Num(0.5, 1.0), _AUTO_THRUST_MAX), default=None)
    tilt_limit: str = toml_key("gains", Str(TILT_LIMITS), default="auto")


@dataclass(frozen=True)
class Rates:
    """[rates]: physics, attitude loop and control (= telemetry) rates."""

    physics_hz: float = toml_key("rates", Num(1.0, 100000.0, strict_lo=True), default=1000.0)
    attitude_hz: float = toml_key("rates", Num(1.0, 100000.0), default=500.0)
    control_hz: float = toml_key("rates", Num(1.0, 1000.0), default=50.0)


# The names simlink knows them by (simlink.weather.TURBULENCE_W20_MPS, simlink.sensors.PRESETS; the mission may
# not import simlink: `rendezvous companion` loads no simulator; tests/test_weather_run.py keeps them equal).
TURBULENCE_LEVELS = ("none", "light", "moderate", "severe")
SENSOR_PRESETS = ("perfect", "mocap", "rtk", "gps")
# their latency [s] (simlink.environment.sensors.PRESETS' latency_s; tests/test_latency.py keeps them equal): what
# the companion predicts over by default ([gains] telemetry_latency_s auto)
SENSOR_PRESET_LATENCY_S = {"perfect": 0.0, "mocap": 0.010, "rtk": 0.050, "gps": 0.100}


@dataclass(frozen=True)
class GustSpec:
    """One gust of [environment] gusts: a full 1-cosine pulse up to `peak_mps` and back over `duration_s`,
    starting `start_s` after the mission start, blowing FROM `dir_deg` (clockwise from north)."""

    start_s: float
    duration_s: float
    peak_mps: float
    dir_deg: float


GUST_RULES = (("start_s", Num(0.0, 86400.0)), ("duration_s", Num(0.0, 3600.0, strict_lo=True)),
              ("peak_mps", Num(0.0, 100.0)), ("dir_deg", Num(-360.0, 360.0)))


@dataclass(frozen=True)
class Environment:
    """[environment]: the air (steady wind FROM wind_dir_deg, updraft, Dryden turbulence, gusts) and the seed of
    every vehicle's turbulence and sensor streams (with its instance: the same seed, the same weather)."""

    wind_mps: float = toml_key("environment", Num(0.0, 100.0), default=0.0)
    wind_dir_deg: float = toml_key("environment", Num(-360.0, 360.0), default=0.0)
    wind_up_mps: float = toml_key("environment", Num(-20.0, 20.0), default=0.0)
    turbulence: str = toml_key("environment", Str(TURBULENCE_LEVELS), default="none")
    gusts: tuple[GustSpec, ...] = toml_key("environment", TableList(GustSpec, GUST_RULES), default=())
    seed: int = toml_key("environment", Int(0, 2**31 - 1), default=0)

    @property
    def windy(self) -> bool:
        """Any wind: steady, vertical, turbulent or a gust."""
        return self.wind_mps > 0.0 or self.wind_up_mps != 0.0 or self.turbulence != "none" or bool(self.gusts)


_PRESETS = "the preset's value"


@dataclass(frozen=True)
class Sensors:
    """[sensors]: what the vehicle's telemetry carries, a `preset` (perfect = the exact state) and any of its
    values set explicitly (-1 = the preset's); sigmas per axis, N E D / roll pitch yaw, one number for all."""

    preset: str = toml_key("sensors", Str(SENSOR_PRESETS), default="perfect")
    pos_white_m: tuple[float, float, float] | None = toml_key("sensors", Unset(Axes(), _PRESETS), default=None)
    pos_bias_m: tuple[float, float, float] | None = toml_key("sensors", Unset(Axes(), _PRESETS), default=None)
    bias_tau_s: float | None = toml_key("sensors", Unset(Num(0.0, 1e6, strict_lo=True), _PRESETS), default=None)
    vel_white_mps: tuple[float, float, float] | None = toml_key("sensors", Unset(Axes(), _PRESETS), default=None)
    att_white_deg: tuple[float, float, float] | None = toml_key("sensors", Unset(Axes(), _PRESETS), default=None)
    latency_s: float | None = toml_key("sensors", Unset(Num(0.0, 10.0), _PRESETS), default=None)
    update_hz: float | None = toml_key("sensors", Unset(Num(0.0, 1000.0), _PRESETS), default=None)


_AUTO_DRAG = "auto, the reference airframe's value in wind, 0 in still air"


@dataclass(frozen=True)
class RotorsSpec:
    """[airframe.rotors]: the four rotors behind an autopilot's own inner loop (simlink.physics.motors.Rotors, whose
    defaults these are: the paper's OS4 with real rotors, T/W 2.01, PX4 hover command 0.653; tests keep them equal):
    speed range for motor commands 0..1 [rad/s], thrust and drag factors (T = k w^2, Q = k_m w^2), the speed lag's
    time constants (up, down) and ArduPilot SITL's command slew [1/s]."""

    omega_min_radps: float = 48.0
    omega_max_radps: float = 320.0
    k_thrust: float = 3.13e-5
    k_moment: float = 7.5e-7
    tau_up_s: float = 0.0125
    tau_down_s: float = 0.025
    slew_per_s: float = 150.0


ROTOR_RULES = (("omega_min_radps", Num(0.0)), ("omega_max_radps", Num(0.0, strict_lo=True)),
               ("k_thrust", Num(0.0, strict_lo=True)), ("k_moment", Num(0.0, strict_lo=True)),
               ("tau_up_s", Num(0.0, strict_lo=True)), ("tau_down_s", Num(0.0, strict_lo=True)),
               ("slew_per_s", Num(0.0, strict_lo=True)))


def _param_rules(names: str, special: dict[str, Rule]) -> tuple[tuple[str, Rule], ...]:
    """Each parameter's rule: a finite number unless `special` has its range."""
    return tuple((n, special.get(n, Num())) for n in names.split())


# The autopilots' inner-loop parameters by their own names, with the ranges they refuse outside (the names are
# simlink.autopilot.px4_loops.Px4Params's and ardupilot_loops.ApParams's fields: the mission may not import simlink,
# tests/test_inner_loop_flights.py keeps them equal). MPC_THR_HOVER defaults to the plant's true hover command;
# MOT_THST_HOVER is learned in flight (the plant's), not set.
PX4_PARAMS = _param_rules(
    "MC_ROLL_P MC_PITCH_P MC_YAW_P MC_YAW_WEIGHT MC_ROLLRATE_MAX MC_PITCHRATE_MAX MC_YAWRATE_MAX MC_ROLLRATE_P "
    "MC_ROLLRATE_I MC_ROLLRATE_D MC_ROLLRATE_FF MC_ROLLRATE_K MC_PITCHRATE_P MC_PITCHRATE_I MC_PITCHRATE_D "
    "MC_PITCHRATE_FF MC_PITCHRATE_K MC_YAWRATE_P MC_YAWRATE_I MC_YAWRATE_D MC_YAWRATE_FF MC_YAWRATE_K MC_RR_INT_LIM "
    "MC_PR_INT_LIM MC_YR_INT_LIM MC_YAW_TQ_CUTOFF MC_AIRMODE IMU_GYRO_CUTOFF IMU_DGYRO_CUTOFF MPC_THR_HOVER "
    "THR_MDL_FAC",
    {"MC_AIRMODE": Int(0, 2), "THR_MDL_FAC": Num(0.0, 1.0), "MPC_THR_HOVER": Num(0.0, 1.0, strict_lo=True)})
AP_PARAMS = _param_rules(
    "ATC_INPUT_TC ATC_ACCEL_R_MAX ATC_ACCEL_P_MAX ATC_ACCEL_Y_MAX ATC_ANG_RLL_P ATC_ANG_PIT_P ATC_ANG_YAW_P "
    "ATC_RATE_R_MAX ATC_RATE_P_MAX ATC_RATE_Y_MAX ATC_RATE_FF_ENAB ATC_ANGLE_BOOST ATC_THR_MIX_MAX ATC_RAT_RLL_P "
    "ATC_RAT_RLL_I ATC_RAT_RLL_D ATC_RAT_RLL_FF ATC_RAT_RLL_IMAX ATC_RAT_RLL_FLTT ATC_RAT_RLL_FLTE ATC_RAT_RLL_FLTD "
    "ATC_RAT_PIT_P ATC_RAT_PIT_I ATC_RAT_PIT_D ATC_RAT_PIT_FF ATC_RAT_PIT_IMAX ATC_RAT_PIT_FLTT ATC_RAT_PIT_FLTE "
    "ATC_RAT_PIT_FLTD ATC_RAT_YAW_P ATC_RAT_YAW_I ATC_RAT_YAW_D ATC_RAT_YAW_FF ATC_RAT_YAW_IMAX ATC_RAT_YAW_FLTT "
    "ATC_RAT_YAW_FLTE ATC_RAT_YAW_FLTD INS_GYRO_FILTER MOT_THST_EXPO MOT_SPIN_MIN MOT_SPIN_MAX MOT_YAW_HEADROOM",
    {"ATC_RATE_FF_ENAB": Int(0, 1), "ATC_ANGLE_BOOST": Int(0, 1), "MOT_YAW_HEADROOM": Int(0, 1000),
     "MOT_THST_EXPO": Num(-1.0, 1.0), "MOT_SPIN_MIN": Num(0.0, 1.0), "MOT_SPIN_MAX": Num(0.0, 1.0)})
AP_REFUSED = (("MOT_THST_HOVER", "learned in flight (the vehicle reports the plant's true hover throttle), "
                                  "not set here"),)
_ZERO_ALLOWED = {"jr_kgm2", "omega_r_radps", "max_thrust_n"}  # Jr, Omega_r may be 0; max_thrust_n 0 means 2 m g


def _airframe_rule(name: str) -> Rule:
    """Every airframe parameter is overridable: >= 0 for those that may be zero, > 0 otherwise."""
    return Num(0.0, strict_lo=name not in _ZERO_ALLOWED)


@dataclass(frozen=True)
class Mission:
    """A whole mission, as every process of a run reads it."""

    name: str = toml_key("mission", Str(), default="mission")
    vehicles: tuple[VehicleSpec, ...] = ()
    goal_xy_m: tuple[float, float] = toml_key("mission", Vec(2), default=(0.0, 0.0))
    start_s: float = toml_key("mission", Num(0.0, 3600.0), default=2.0)
    # the time base (companion/clock.py): mission time = UTC - the epoch; start_utc (UTC ms) fixes the start's
    # instant (the epoch is then start_utc - start_s), start_after_ready_s replaces it by "every peer ready + S"
    start_utc_ms: int | None = toml_key("mission", UtcInstant(), "start_utc", default=None)
    start_after_ready_s: float | None = toml_key("mission", Optional(Num(0.0, 3600.0)), default=None)
    time_limit_s: float = toml_key("mission", Num(0.0, 86400.0, strict_lo=True), default=90.0)
    radii_m: tuple[float, ...] = toml_key("mission", Radii(), default=(1.0, 0.5, 0.1))
    land_after_s: float | None = toml_key("mission", SecondsOrNever(), default=None)
    out_dir: str = toml_key("mission", Str(), default="runs/latest")
    clock: str = toml_key("clock", Str(("lockstep", "realtime")), "mode", default="lockstep")
    speedup: float = toml_key("clock", Num(0.0, 1000.0, strict_lo=True), default=1.0)
    # the two lockstep bounds (wall clock), one rule: the companion's peer wait ends before the simulator's
    # barrier gives up on it, so a waiting companion is never dropped from the barrier
    lockstep_timeout_s: float = toml_key("clock", Num(0.0, 3600.0, strict_lo=True), default=2.0)
    peer_wait_s: float = toml_key("clock", Num(0.0, 3600.0, strict_lo=True), default=1.0)
    rates: Rates = toml_key("rates", default_factory=Rates)
    airframe: Airframe = toml_key("airframe", default_factory=Airframe)
    # drag from the air-relative velocity (simlink/physics/drag.py's model and reference values); None (-1 in TOML) =
    # auto: the reference airframe's value when [environment] has wind, 0 in still air (the paper's model)
    drag_k_lin_per_s: float | None = toml_key("airframe", Unset(Num(0.0, 100.0), _AUTO_DRAG), default=None)
    drag_quad_xy_n_per_mps2: float | None = toml_key("airframe", Unset(Num(0.0, 100.0), _AUTO_DRAG), default=None)
    drag_quad_z_n_per_mps2: float | None = toml_key("airframe", Unset(Num(0.0, 100.0), _AUTO_DRAG), default=None)
    # the inner loop (INNER_LOOPS) and the rotors behind the autopilots' own ones; their parameters by name
    inner_loop: str = toml_key("airframe", Str(INNER_LOOPS), default="ideal")
    rotors: RotorsSpec = toml_key("airframe", SubTable(RotorsSpec, ROTOR_RULES), default_factory=RotorsSpec)
    px4_params: tuple[tuple[str, float], ...] = toml_key("inner_loop", Params(PX4_PARAMS, "PX4"), "px4", default=())
    ap_params: tuple[tuple[str, float], ...] = toml_key("inner_loop", Params(AP_PARAMS, "ArduCopter", AP_REFUSED),
                                                        "ardupilot", default=())
    gains: Gains = toml_key("gains", default_factory=Gains)
    environment: Environment = toml_key("environment", default_factory=Environment)
    sensors: Sensors = toml_key("sensors", default_factory=Sensors)
    protocol: bool = toml_key("rendezvous", Bool(), default=True)
    law: str = toml_key("rendezvous", Str(("paper", "logn")), default="logn")
    logn_c: float = toml_key("rendezvous", Num(0.0, 1000.0, strict_lo=True), default=5.0)
    logn_k_min: float = toml_key("rendezvous", Num(0.0, 100.0, strict_lo=True), default=0.5)
    logn_k_max: float = toml_key("rendezvous", Num(0.0, 100.0, strict_lo=True), default=1.6)
    logn_aging: bool = toml_key("rendezvous", Bool(), default=True)
    peer_timeout_s: float = toml_key("rendezvous", Num(0.0, 3600.0, strict_lo=True), default=1.0)
    vehicle_base_port: int = toml_key("ports", Int(0, 65535), "vehicle_base", default=0)
    peer_base_port: int = toml_key("ports", Int(0, 65535), "peer_base", default=0)
    key_file: str | None = toml_key("security", Str(optional=True), default=None)  # MAVLink 2 signing when set

    @property
    def ids(self) -> list[int]:
        """The vehicles' ids (MAVLink system ids), in mission order."""
        return [v.id for v in self.vehicles]

    @property
    def epoch_utc_ms(self) -> int:
        """UTC of mission time 0: start_utc - start_s, else the simulator's lockstep epoch (2026-01-01Z)."""
        return SIM_EPOCH_UTC_MS if self.start_utc_ms is None else self.start_utc_ms - round(self.start_s * 1000)


TABLES = ("mission", "clock", "rates", "airframe", "gains", "environment", "sensors", "rendezvous", "ports",
          "security")
# [inner_loop.px4] / [inner_loop.ardupilot]: the autopilots' parameters by name; written only when some are set (a
# mission that sets none reads as it did before the table existed)
PARAM_TABLES = ("inner_loop",)


@dataclass(frozen=True)
class _Key:
    """One declared key: where it lives, which field it fills, its rule and default."""

    table: str
    name: str
    attr: str
    rule: Rule
    default: Any
    nested: bool = False  # a field of the table's dataclass (else a Mission field that lives in this table)


def _default(f: Field) -> Any:
    """A field's declared default (its factory's product for a nested table)."""
    if f.default is not MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not MISSING else None


def _keys_of(cls: type, table: str) -> Iterator[_Key]:
    """The keys a dataclass declares for `table`, in field order (Airframe's all, under the airframe rule)."""
    for f in fields(cls):
        if cls is Airframe:
            yield _Key(table, f.name, f.name, _airframe_rule(f.name), _default(f), True)
        elif f.metadata.get("rule") is not None and f.metadata["table"] == table:
            yield _Key(table, f.metadata["name"] or f.name, f.name, f.metadata["rule"], _default(f), cls is not Mission)


def _nested(table: str) -> Field | None:
    """The Mission field holding `table` as a whole dataclass (rates, airframe, gains), if any."""
    return next((f for f in fields(Mission) if f.metadata.get("table") == table and f.metadata["rule"] is None),
                None)


def table_keys(table: str) -> list[_Key]:
    """Every key of one TOML table, in the order they are checked and written: its dataclass's, then the Mission
    fields declared in it (the drag keys of [airframe])."""
    nested = _nested(table)
    own = list(_keys_of(type(_default(nested)), table)) if nested is not None else []
    return own + list(_keys_of(Mission, table))


# ------------------------------------------------------------------------------------ checking
def _table(d: Any, path: str, allowed: set[str]) -> dict:
    """`d` as a table with only `allowed` keys."""
    if not isinstance(d, dict):
        raise MissionError(f"{path}: must be a table, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed, key=str)
    if unknown:
        raise MissionError(f"{path}.{_quoted(unknown[0])}: unknown key (allowed: {', '.join(sorted(allowed))})")
    return d


def _check_clock(v: dict[str, Any]) -> None:
    """The companion's lockstep peer wait must end before the simulator's lockstep timeout."""
    if not v["peer_wait_s"] < v["lockstep_timeout_s"]:
        raise MissionError(f"clock.peer_wait_s: must be < clock.lockstep_timeout_s ({v['lockstep_timeout_s']}), "
                           f"got {v['peer_wait_s']}")


def _check_rates(v: dict[str, Any]) -> None:
    """attitude <= physics, control <= attitude, and control divides physics."""
    physics, attitude, control = v["physics_hz"], v["attitude_hz"], v["control_hz"]
    if attitude > physics:
        raise MissionError(f"rates.attitude_hz: must be <= rates.physics_hz ({physics}), got {attitude}")
    if control > attitude:
        raise MissionError(f"rates.control_hz: must be <= rates.attitude_hz ({attitude}), got {control}")
    if abs(physics / control - round(physics / control)) > 1e-9:
        raise MissionError(f"rates.control_hz: must divide rates.physics_hz ({physics}), got {control}")


def _check_rendezvous(v: dict[str, Any]) -> None:
    """The logn clip is an interval."""
    if v["logn_k_max"] < v["logn_k_min"]:
        raise MissionError(f"rendezvous.logn_k_max: must be >= logn_k_min ({v['logn_k_min']}), got {v['logn_k_max']}")


def _check_ports(vbase: int, pbase: int, n: int) -> None:
    """The vehicle and peer port ranges of n vehicles do not overlap and fit below 65536."""
    if vbase and pbase and (vbase < pbase + n and pbase < vbase + n):
        raise MissionError(f"ports.peer_base: ports {pbase}..{pbase + n - 1} collide with "
                           f"ports.vehicle_base {vbase}..{vbase + n - 1}")
    if vbase + n > 65536 or pbase + n > 65536:
        raise MissionError("ports: base + number of vehicles exceeds 65535")


_CHECKS: dict[str, Callable[[dict[str, Any]], None]] = {
    "clock": _check_clock, "rates": _check_rates, "rendezvous": _check_rendezvous}


def _vehicle(v: Any, path: str) -> VehicleSpec:
    """One [[vehicles]] table (every key but heading_deg and autopilot is required)."""
    _table(v, path, {f.name for f in fields(VehicleSpec)})
    if "id" not in v:
        raise MissionError(f"{path}.id: missing (system id 1..250)")
    vid = Int(1, 250).read(v, "id", path, 0)
    start = Vec(3).read(v, "start_m", path, None)
    if start[2] < 0:
        raise MissionError(f"{path}.start_m: altitude (third value) must be >= 0, got {start[2]}")
    alt = Num(0.0, 1000.0, strict_lo=True).read(v, "altitude_m", path, None)
    if alt is None:
        raise MissionError(f"{path}.altitude_m: missing (the assigned altitude, m)")
    heading = None if v.get("heading_deg", "goal") == "goal" else Num(-360.0, 360.0).read(v, "heading_deg", path, 0.0)
    autopilot = Str(choices=AUTOPILOTS).read(v, "autopilot", path, "px4")
    boot = Num(0.0, 1e6).read(v, "boot_offset_s", path, 0.0)
    if abs(boot * 1000 - round(boot * 1000)) > 1e-6:
        raise MissionError(f"{path}.boot_offset_s: must be a whole number of milliseconds, got {boot!r}")
    inner = Str(choices=INNER_LOOPS).read(v, "inner_loop", path, None)
    return VehicleSpec(vid, start, alt, heading, autopilot, boot, inner)


def _vehicles(raw: Any) -> tuple[VehicleSpec, ...]:
    """Every [[vehicles]] table; at least one, ids unique."""
    if not isinstance(raw, list) or not raw:
        raise MissionError("vehicles: missing; give at least one [[vehicles]] table")
    vehicles = tuple(_vehicle(v, f"vehicles[{i}]") for i, v in enumerate(raw))
    ids = [v.id for v in vehicles]
    for i, vid in enumerate(ids):
        if vid in ids[:i]:
            raise MissionError(f"vehicles[{i}].id: {vid} is used twice; ids must be unique")
    return vehicles


# ----------------------------------------------------------------------------------- parse, write
def parse(doc: dict, source: str = "mission") -> Mission:
    """Validate a TOML document and build the Mission."""
    _table(doc, source, {*TABLES, *PARAM_TABLES, "vehicles"})
    raw = {t: _table(doc.get(t, {}), t, {k.name for k in table_keys(t)}) for t in (*TABLES, *PARAM_TABLES)}
    values: dict[str, Any] = {}
    for t in (*TABLES, *PARAM_TABLES):
        keys = table_keys(t)
        read = {k.attr: k.rule.read(raw[t], k.name, t, k.default) for k in keys}
        if t in _CHECKS:
            _CHECKS[t](read)
        nested = _nested(t)
        if nested is not None:
            values[nested.name] = type(_default(nested))(**{k.attr: read[k.attr] for k in keys if k.nested})
        values.update({k.attr: read[k.attr] for k in keys if not k.nested})
    vehicles = _vehicles(doc.get("vehicles"))
    _check_ports(values["vehicle_base_port"], values["peer_base_port"], len(vehicles))
    m = Mission(vehicles=vehicles, **values)
    check_inner_loops(m)
    return m


def inner_loop_of(m: Mission, v: VehicleSpec) -> str:
    """The inner loop vehicle `v` flies: its own, else the mission's."""
    return v.inner_loop if v.inner_loop is not None else m.inner_loop


def check_inner_loops(m: Mission) -> None:
    """Each vehicle's inner loop fits its autopilot (PX4's loops on the PX4 personality, ArduCopter's on
    ArduCopter's; "ideal" on either), the rotors can hover the airframe when any vehicle flies on them, and
    ArduCopter's spin range is an interval. Raises MissionError with one line naming the field."""
    for i, v in enumerate(m.vehicles):
        loop = inner_loop_of(m, v)
        if loop != "ideal" and loop != v.autopilot:
            where = f"vehicles[{i}].inner_loop" if v.inner_loop is not None else "airframe.inner_loop"
            raise MissionError(f"{where}: {loop!r} is {_AUTOPILOT_NAMES[loop]}'s inner loop, but vehicle {v.id} flies "
                               f"autopilot {v.autopilot!r}; give it inner_loop = {v.autopilot!r} or \"ideal\"")
    r = m.rotors
    if not r.omega_min_radps < r.omega_max_radps:
        raise MissionError(f"airframe.rotors.omega_min_radps: must be < omega_max_radps ({r.omega_max_radps}), got "
                           f"{r.omega_min_radps}")
    if any(inner_loop_of(m, v) != "ideal" for v in m.vehicles):
        a = m.airframe
        full_n, weight_n = 4.0 * r.k_thrust * r.omega_max_radps ** 2, a.mass_kg * a.g_mps2
        if full_n <= weight_n:
            raise MissionError(f"airframe.rotors: full thrust 4 k w_max^2 = {full_n:.3g} N cannot carry the weight "
                               f"m g = {weight_n:.3g} N")
    spin = dict(m.ap_params)
    lo, hi = spin.get("MOT_SPIN_MIN", 0.15), spin.get("MOT_SPIN_MAX", 0.95)
    if not lo < hi:
        raise MissionError(f"inner_loop.ardupilot.MOT_SPIN_MIN: must be < MOT_SPIN_MAX ({hi}), got {lo}")


_AUTOPILOT_NAMES = {"px4": "PX4", "ardupilot": "ArduCopter"}


def to_toml(m: Mission) -> str:
    """Serialise a Mission back to TOML (so companions read exactly what the launcher used)."""
    sections = []
    for t in (*TABLES, *PARAM_TABLES):
        nested = _nested(t)
        holder = getattr(m, nested.name) if nested is not None else m
        lines = [f"{k.name} = {text}" for k in table_keys(t)
                 if (text := k.rule.write(getattr(holder if k.nested else m, k.attr)))]
        if lines:
            sections.append("\n".join([f"[{t}]", *lines]))
    for v in m.vehicles:
        heading = "goal" if v.heading_deg is None else v.heading_deg
        sections.append("\n".join(["[[vehicles]]", f"id = {v.id}", f"start_m = {toml_value(v.start_m)}",
                                   f"altitude_m = {toml_value(v.altitude_m)}",
                                   f"heading_deg = {toml_value(heading)}"]
                                  + ([f"autopilot = {toml_value(v.autopilot)}"] if v.autopilot != "px4" else [])
                                  + ([f"boot_offset_s = {toml_value(v.boot_offset_s)}"] if v.boot_offset_s else [])
                                  + ([f"inner_loop = {toml_value(v.inner_loop)}"] if v.inner_loop else [])))
    return "\n\n".join(sections) + "\n"


def load(path: str | Path | None = None) -> Mission:
    """Read a mission file (None: the embedded paper scenario). Raises MissionError with one line."""
    if path is None:
        text = resources.files("mission.spec").joinpath(DEFAULT_MISSION).read_text()
        source = "paper.toml (embedded)"
    else:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise MissionError(f"{p}: cannot read: {exc.strerror}") from None
        source = str(p)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{source}: invalid TOML: {exc}") from None
    try:
        m = parse(doc, source)
    except MissionError as exc:
        raise MissionError(f"{source}: {exc}") from None
    if m.key_file and path is not None and not Path(m.key_file).is_absolute():
        m = replace(m, key_file=str((Path(path).parent / m.key_file).resolve()))  # relative to the mission file
    return m


def random_mission(base: Mission, n: int, seed: int) -> Mission:
    """N vehicles at seeded random places 10-25 m from the goal, distinct altitudes 1.0, 1.5, 2.0, ..."""
    rng = random.Random(seed)
    gx, gy = base.goal_xy_m
    vehicles = []
    for i in range(n):
        r = rng.uniform(10.0, 25.0)
        a = rng.uniform(-math.pi, math.pi)
        z0 = rng.uniform(0.1, 3.0)
        vehicles.append(VehicleSpec(i + 1, (gx + r * math.cos(a), gy + r * math.sin(a), z0), 1.0 + 0.5 * i, None))
    return replace(base, name=f"random-n{n}-s{seed}", vehicles=tuple(vehicles))
