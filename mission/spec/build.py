"""Turn a Mission into each companion's config (and the signing material both sides share). The simulator's
side is `simbuild.py`, so the companion command never loads the simulator."""

from __future__ import annotations

import math

from companion.control.rendezvous import LognParams, UnicycleGains
from companion.control.translation import TILT_ANGLES, TILT_ROLL_FIRST, TILT_VECTOR, TranslationGains, VehicleModel
from companion.core import CompanionConfig
from companion.link.keys import load_key
from mission.spec.schema import SENSOR_PRESET_LATENCY_S, Mission, VehicleSpec, inner_loop_of

# What the auto (-1) weather gains of [gains] become (companion/control/translation.py,
# companion/control/filters.py): the
# observer's double pole at 2x the x-y loop's poles, so the disturbance estimate settles before the loop it feeds;
# the distance filter's at 2.5x the logn consensus rate of a pair (k1 c N/(N-1) = 2 rad/s).
OBSERVER_POLE_RADPS = 4.0
RHO_FILTER_POLE_RADPS = 5.0
# The predictor's attitude model per inner loop ([gains] predictor_attitude_k auto; docs/laws.md "Late telemetry"):
# phi'' = K1 (phi_d - phi) - K2 phi' fitted (least squares, 1 kHz, 0.8 s) to the simulated loops' roll step response
# at hover, 10 deg (PX4: t90 262 ms, no overshoot, 1 % short after 0.6 s; ArduCopter: t90 348 ms, 4.9 % overshoot,
# slower for larger steps: its acceleration limits). "ideal" is the feedback linearization's own (attitude_poles).
PREDICTOR_ATTITUDE_K = {"px4": (231.6, 31.0), "ardupilot": (76.2, 12.4)}
# The outer loop's limits on an autopilot's own inner loop ([gains] thrust_max, tilt_limit auto; translation.py): a
# collective ceiling below the thrust at command 1 (a margin for the mixer's torque at full demand, as PX4's
# MPC_THR_MAX below 1) and where the tilt limit acts. Measured on ten UAVs, seeds 1-5, the worst UAV's share of
# rate-loop steps with a motor at 0 or 1 (docs/laws.md "Outer-loop limits"): PX4 2.12-3.86 % with the paper's clips,
# 1.28-3.24 % with the ceiling 0.9 alone, 1.24-2.11 % with the vector limit alone, 0.19-0.34 % with both (PX4's
# MPC_TILTMAX_AIR); ArduCopter 1.35-2.98 % with the paper's clips, 0.82-2.67 % with the ceiling 0.9 alone, 0.25-0.26 %
# with the ceiling 0.85 and the per-angle clips inverted roll first (no bang-bang pitch; the vector limit costs its
# still-air rtk spread, the roll-first clips do not). The ideal loop (a feedback linearization, no motors) keeps the
# paper's clips: the pinned runs, bit for bit.
AUTOPILOT_THRUST_MAX = {"px4": 0.9, "ardupilot": 0.85}
AUTO_TILT_LIMIT = {"ideal": "angles", "px4": "vector", "ardupilot": "roll_first"}
TILT_MODES = {"angles": TILT_ANGLES, "vector": TILT_VECTOR, "roll_first": TILT_ROLL_FIRST}  # [gains] tilt_limit


def observer_pole(m: Mission) -> float:
    """The disturbance observer's pole: as given, or auto: on when [environment] has any wind (what it rejects),
    off otherwise, so a still-air mission flies the paper's PD controller bit for bit."""
    given = m.gains.observer_pole
    if given is not None:
        return given
    return OBSERVER_POLE_RADPS if m.environment.windy else 0.0


def noisy_position(m: Mission) -> bool:
    """The mission's telemetry carries position errors (a preset other than perfect, or explicit position noise or
    bias): the distances K_r is computed from are noisy."""
    s = m.sensors
    explicit = [v for v in (s.pos_white_m, s.pos_bias_m) if v is not None]
    return s.preset != "perfect" or any(x > 0.0 for v in explicit for x in v)


def rho_filter_pole(m: Mission) -> float:
    """The distance filter's pole: as given, or auto: on when the positions are noisy, off (the distance as
    measured, bit for bit) with exact telemetry."""
    given = m.gains.rho_filter_pole
    if given is not None:
        return given
    return RHO_FILTER_POLE_RADPS if noisy_position(m) else 0.0


def telemetry_latency(m: Mission) -> float:
    """The telemetry latency the companions predict over: as given, or auto: the mission's [sensors] latency
    (latency_s as given, else its preset's), so a mission without latency has no predictor (bit for bit)."""
    given = m.gains.telemetry_latency_s
    if given is not None:
        return given
    s = m.sensors
    return s.latency_s if s.latency_s is not None else SENSOR_PRESET_LATENCY_S[s.preset]


def predictor_attitude_k(m: Mission, v: VehicleSpec) -> tuple[float, float]:
    """The predictor's model of vehicle v's attitude loop (K1, K2): as given, or auto from its inner loop (the
    mission's statement of what the autopilot flies; a real autopilot's companion is told nothing else)."""
    given = m.gains.predictor_attitude_k
    if given is not None:
        return given
    loop = inner_loop_of(m, v)
    if loop in PREDICTOR_ATTITUDE_K:
        return PREDICTOR_ATTITUDE_K[loop]
    d1, d2 = m.gains.attitude_poles
    return d1 * d2, d1 + d2


def outer_limits(m: Mission, v: VehicleSpec) -> tuple[float, int]:
    """Vehicle v's outer-loop limits (collective ceiling, tilt mode: `TranslationGains.tilt_mode`): as given, or
    auto by its inner loop: the paper's clips (1, per angle) for "ideal", whose attitude loop has no motors to
    saturate; for an autopilot's own (its mixer's motors are bounded) a ceiling and PX4's the vector limit (0.9),
    ArduCopter's the per-angle clips inverted roll first (0.85): the vector limit costs its still-air rtk spread at
    1 m 47 +- 10 ms over 60 paired seeds, the roll-first clips gain 11 +- 1 ms (docs/laws.md "Outer-loop limits")."""
    loop = inner_loop_of(m, v)
    g = m.gains
    thrust_max = g.thrust_max if g.thrust_max is not None else AUTOPILOT_THRUST_MAX.get(loop, 1.0)
    return thrust_max, TILT_MODES[AUTO_TILT_LIMIT[loop] if g.tilt_limit == "auto" else g.tilt_limit]


def signing_key(m: Mission) -> bytes | None:
    """The mission's signing key (None: signing off). Raises KeyFileError with one line."""
    return load_key(m.key_file) if m.key_file else None


def stamp_file(m: Mission, role: str) -> str | None:
    """Where a signer of the mission persists its signing clock (next to the key), None without signing."""
    return f"{m.key_file}.{role}.stamp" if m.key_file else None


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
        epoch_utc_ms=m.epoch_utc_ms,
        start_after_ready_s=m.start_after_ready_s,
        control_rate_hz=m.rates.control_hz,
        unicycle=UnicycleGains(m.gains.k1, m.gains.k2, m.gains.k3),
        translation=TranslationGains(m.gains.altitude_poles, m.gains.xy_poles, math.radians(m.gains.max_tilt_deg),
                                     observer_pole(m), *outer_limits(m, v)),
        model=VehicleModel(a.mass_kg, a.g_mps2, a.max_thrust_n),
        protocol=m.protocol if protocol is None else protocol,
        law=m.law,
        logn=LognParams(c=m.logn_c, k_min=m.logn_k_min, k_max=m.logn_k_max, aging=m.logn_aging),
        kdot=m.gains.reference_kdot,
        rho_filter_pole_radps=rho_filter_pole(m),
        telemetry_latency_s=telemetry_latency(m),
        attitude_k=predictor_attitude_k(m, v),
        peer_timeout_s=m.peer_timeout_s,
        lockstep=(m.clock == "lockstep") if lockstep is None else lockstep,
        peer_wait_s=m.peer_wait_s,
        arrival_radius_m=min(m.radii_m),
        report_radii_m=tuple(m.radii_m),
        land_after_s=m.land_after_s,
        signing_key=signing_key(m),
        signing_stamp_file=stamp_file(m, f"companion-v{v.id}"),
    )
