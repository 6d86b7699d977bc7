"""Turn a Mission into the simulator's vehicle configs and clock. The mission's [clock] table owns both lockstep
bounds: the simulator's barrier timeout here and the companions' peer wait in `build.py`, from the same
validated pair. The weather ([environment], [sensors], the drag keys of [airframe]) becomes each vehicle's
wind, drag and sensor model here: the simulator's defaults (simlink/physics/drag.py,
    simlink/environment/sensors.py) are written
there once and only picked here."""

from __future__ import annotations

import math
from dataclasses import replace

from mission.spec.build import signing_key, stamp_file
from mission.spec.schema import Mission, inner_loop_of
from simlink.endpoint.vehicle import VehicleConfig
from simlink.environment.sensors import SensorSpec, sensor_spec
from simlink.environment.weather import Gust, WindSpec
from simlink.physics.attitude import AttitudeGains
from simlink.physics.drag import Drag
from simlink.physics.motors import Rotors
from simlink.world import ClockConfig


def wind_spec(m: Mission) -> WindSpec:
    """The mission's wind; gust times are mission time (after `start_s`), the simulator's are vehicle time."""
    env = m.environment
    gusts = tuple(Gust(m.start_s + g.start_s, g.duration_s, g.peak_mps, g.dir_deg) for g in env.gusts)
    return WindSpec(env.wind_mps, env.wind_dir_deg, env.wind_up_mps, env.turbulence, gusts)


def drag_model(m: Mission) -> Drag:
    """The airframe's drag: each coefficient as given, or auto (None): the reference airframe's (Drag's
    defaults) when the mission has wind, none in still air, so a mission without weather flies the paper's model."""
    ref = Drag(m.airframe.mass_kg) if m.environment.windy else Drag.none(m.airframe.mass_kg)
    pick = lambda given, auto: auto if given is None else given  # noqa: E731
    return Drag(m.airframe.mass_kg, pick(m.drag_k_lin_per_s, ref.k_lin_per_s),
                pick(m.drag_quad_xy_n_per_mps2, ref.quad_xy_n_per_mps2),
                pick(m.drag_quad_z_n_per_mps2, ref.quad_z_n_per_mps2))


def sensor_model(m: Mission) -> SensorSpec:
    """The sensor preset with the values the mission sets explicitly (attitude given in degrees)."""
    s = m.sensors
    changes = {k: v for k, v in (("pos_white_m", s.pos_white_m), ("pos_bias_m", s.pos_bias_m),
                                 ("bias_tau_s", s.bias_tau_s), ("vel_white_mps", s.vel_white_mps),
                                 ("latency_s", s.latency_s), ("update_hz", s.update_hz)) if v is not None}
    if s.att_white_deg is not None:
        changes["att_white_rad"] = tuple(math.radians(a) for a in s.att_white_deg)
    return replace(sensor_spec(s.preset), **changes)


def rotors(m: Mission) -> Rotors:
    """The rotors of [airframe.rotors] (the mission's spec of simlink.physics.motors.Rotors, field for field)."""
    r = m.rotors
    return Rotors(r.omega_min_radps, r.omega_max_radps, r.k_thrust, r.k_moment, r.tau_up_s, r.tau_down_s,
                  r.slew_per_s)


def vehicle_configs(m: Mission) -> list[VehicleConfig]:
    """One simulated vehicle per mission vehicle, instance = id - 1 (system id = id), spawned at its start, with
    its inner loop ([airframe] inner_loop or its own), the rotors and the autopilots' parameters set by name."""
    af = m.airframe
    key = signing_key(m)
    gains = AttitudeGains(*m.gains.attitude_poles)
    wind, drag, sensors = wind_spec(m), drag_model(m), sensor_model(m)
    rot = rotors(m)
    return [
        VehicleConfig(instance=v.id - 1, airframe=af, attitude_gains=gains, spawn_pos_nwu_m=v.start_m,
                      physics_rate_hz=m.rates.physics_hz, attitude_rate_hz=m.rates.attitude_hz,
                      telemetry_rate_hz=m.rates.control_hz, signing_key=key,
                      signing_stamp_file=stamp_file(m, f"sitl-v{v.id}"), wind=wind, drag=drag, sensors=sensors,
                      weather_seed=m.environment.seed, weather_from_s=m.start_s, autopilot=v.autopilot,
                      boot_offset_s=v.boot_offset_s, utc_epoch_us=m.epoch_utc_ms * 1000,
                      inner_loop=inner_loop_of(m, v), rotors=rot, px4_set=m.px4_params, ap_set=m.ap_params)
        for v in m.vehicles
    ]


def clock_config(m: Mission, *, expect: int = 0) -> ClockConfig:
    """The simulator's clock of mission `m` (its mode, speedup, control period and lockstep timeout, checked
    against the companions' peer wait); `expect`: companions to wait for before time starts."""
    return ClockConfig(mode=m.clock, speedup=m.speedup, period_s=1.0 / m.rates.control_hz, expect=expect,
                       lockstep_timeout_s=m.lockstep_timeout_s, peer_wait_s=m.peer_wait_s)
