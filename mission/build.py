"""Turn a Mission into the simulator's vehicle configs and clock, and each companion's config (the only place that
knows both). The mission's [clock] table owns both lockstep bounds: the simulator's barrier timeout and the
companions' peer wait, built here from the same validated pair."""

from __future__ import annotations

import math

from companion.autopilot import CompanionConfig
from companion.link.keys import load_key
from companion.rendezvous import LognParams, UnicycleGains
from companion.translation import TranslationGains, VehicleModel
from simlink.attitude import AttitudeGains
from simlink.vehicle import VehicleConfig
from simlink.world import ClockConfig

from .spec import Mission


def signing_key(m: Mission) -> bytes | None:
    """The mission's signing key (None: signing off). Raises KeyFileError with one line."""
    return load_key(m.key_file) if m.key_file else None


def _stamp_file(m: Mission, role: str) -> str | None:
    """Where a signer of the mission persists its signing clock (next to the key), None without signing."""
    return f"{m.key_file}.{role}.stamp" if m.key_file else None


def vehicle_configs(m: Mission) -> list[VehicleConfig]:
    """One simulated vehicle per mission vehicle, instance = id - 1 (system id = id), spawned at its start."""
    af = m.airframe
    key = signing_key(m)
    gains = AttitudeGains(*m.gains.attitude_poles)
    return [
        VehicleConfig(instance=v.id - 1, airframe=af, attitude_gains=gains, spawn_pos_nwu_m=v.start_m,
                      physics_rate_hz=m.rates.physics_hz, attitude_rate_hz=m.rates.attitude_hz,
                      telemetry_rate_hz=m.rates.control_hz, signing_key=key,
                      signing_stamp_file=_stamp_file(m, f"sitl-v{v.id}"))
        for v in m.vehicles
    ]


def clock_config(m: Mission, *, expect: int = 0) -> ClockConfig:
    """The simulator's clock of mission `m` (its mode, speedup, control period and lockstep timeout, checked
    against the companions' peer wait); `expect`: companions to wait for before time starts."""
    return ClockConfig(mode=m.clock, speedup=m.speedup, period_s=1.0 / m.rates.control_hz, expect=expect,
                       lockstep_timeout_s=m.lockstep_timeout_s, peer_wait_s=m.peer_wait_s)


def companion_config(m: Mission, vehicle_id: int, *, protocol: bool | None = None,
                     lockstep: bool | None = None) -> CompanionConfig:
    """The companion config of vehicle `vehicle_id` in mission `m`."""
    v = next((v for v in m.vehicles if v.id == vehicle_id), None)
    if v is None:
        raise ValueError(f"--id {vehicle_id}: not a vehicle of mission {m.name!r} (ids {m.ids})")
    a = m.airframe
    return CompanionConfig(
        vehicle_id=v.id,
        peer_ids=tuple(i for i in m.ids if i != v.id),
        goal_xy_m=m.goal_xy_m,
        altitude_m=v.altitude_m,
        heading_rad=None if v.heading_deg is None else math.radians(v.heading_deg),
        start_s=m.start_s,
        control_rate_hz=m.rates.control_hz,
        unicycle=UnicycleGains(m.gains.k1, m.gains.k2, m.gains.k3),
        translation=TranslationGains(m.gains.altitude_poles, m.gains.xy_poles, math.radians(m.gains.max_tilt_deg)),
        model=VehicleModel(a.mass_kg, a.g_mps2, a.max_thrust_n),
        protocol=m.protocol if protocol is None else protocol,
        law=m.law,
        logn=LognParams(c=m.logn_c, k_min=m.logn_k_min, k_max=m.logn_k_max, aging=m.logn_aging),
        peer_timeout_s=m.peer_timeout_s,
        lockstep=(m.clock == "lockstep") if lockstep is None else lockstep,
        peer_wait_s=m.peer_wait_s,
        arrival_radius_m=min(m.radii_m),
        report_radii_m=tuple(m.radii_m),
        land_after_s=m.land_after_s,
        signing_key=signing_key(m),
        signing_stamp_file=_stamp_file(m, f"companion-v{v.id}"),
    )
