"""Turn a Mission into the simulator's vehicle configs and clock. The mission's [clock] table owns both lockstep
bounds: the simulator's barrier timeout here and the companions' peer wait in `build.py`, from the same
validated pair."""

from __future__ import annotations

from simlink.attitude import AttitudeGains
from simlink.vehicle import VehicleConfig
from simlink.world import ClockConfig

from .build import signing_key, stamp_file
from .spec import Mission


def vehicle_configs(m: Mission) -> list[VehicleConfig]:
    """One simulated vehicle per mission vehicle, instance = id - 1 (system id = id), spawned at its start."""
    af = m.airframe
    key = signing_key(m)
    gains = AttitudeGains(*m.gains.attitude_poles)
    return [
        VehicleConfig(instance=v.id - 1, airframe=af, attitude_gains=gains, spawn_pos_nwu_m=v.start_m,
                      physics_rate_hz=m.rates.physics_hz, attitude_rate_hz=m.rates.attitude_hz,
                      telemetry_rate_hz=m.rates.control_hz, signing_key=key,
                      signing_stamp_file=stamp_file(m, f"sitl-v{v.id}"))
        for v in m.vehicles
    ]


def clock_config(m: Mission, *, expect: int = 0) -> ClockConfig:
    """The simulator's clock of mission `m` (its mode, speedup, control period and lockstep timeout, checked
    against the companions' peer wait); `expect`: companions to wait for before time starts."""
    return ClockConfig(mode=m.clock, speedup=m.speedup, period_s=1.0 / m.rates.control_hz, expect=expect,
                       lockstep_timeout_s=m.lockstep_timeout_s, peer_wait_s=m.peer_wait_s)
