"""One control tick of the rendezvous flight, as a pure function: (flight state, vehicle state, peer distances,
config) -> (new flight state, attitude setpoint). The phase machine around it lives in `autopilot.py`.

Per tick: advance the unicycle reference with the previous tick's gain (zero-order hold, as the paper's
sampled loop), compute this tick's K_r from the live distances, then the reference (p, v, a) and the
translational feedback linearization with the exact inversion of eq 4.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from . import rendezvous as rv
from .translation import AttitudeThrust, TranslationGains, VehicleModel, control


@dataclass(frozen=True)
class FlightLaw:
    """What the flight tick needs of the companion's configuration."""

    goal_xy_m: tuple[float, float]
    altitude_m: float
    psi_d_rad: float
    unicycle: rv.UnicycleGains
    translation: TranslationGains
    model: VehicleModel
    protocol: bool
    law: str  # "paper" (eq 37) or "logn"
    logn: rv.LognParams


@dataclass(frozen=True)
class Flight:
    """The rendezvous flight between two ticks: the unicycle state, the gain it holds, and when."""

    polar: rv.Polar
    gain: float
    last_ms: int
    start_ms: int


@dataclass(frozen=True)
class VehicleState:
    """The measured vehicle state in the paper frame (x north, y west, z up)."""

    pos_m: tuple[float, float, float]
    vel_mps: tuple[float, float, float]
    phi_rad: float
    theta_rad: float


def start(pos_xy_m: tuple[float, float], goal_xy_m: tuple[float, float], heading_rad: float | None,
          now_ms: int) -> Flight:
    """The flight at the mission start: the unicycle at the UAV's measured position, K held at 1."""
    return Flight(rv.polar_from_start(pos_xy_m, goal_xy_m, heading_rad), 1.0, now_ms, now_ms)


def gain(law: FlightLaw, rho_m: float, gamma_rad: float, peers: Mapping[int, tuple[float, float]]) -> float:
    """K_r of this tick from the fresh peer distances {id: (rho, age s)} (1 without the protocol)."""
    if not law.protocol:
        return 1.0
    if law.law == "logn":
        if law.logn.aging:
            rhos = [rv.aged(r, age, law.unicycle.k1) for r, age in peers.values()]
        else:
            rhos = [r for r, _ in peers.values()]
        return rv.logn_gain(rho_m, rhos, gamma_rad, law.logn)
    return rv.paper_gain(rho_m, [r for r, _ in peers.values()])


def tick(f: Flight, law: FlightLaw, v: VehicleState, rho_m: float, peers: Mapping[int, tuple[float, float]],
         now_ms: int) -> tuple[Flight, AttitudeThrust]:
    """One control tick of the flight: the new flight state and the attitude + thrust setpoint."""
    dt = (now_ms - f.last_ms) / 1000.0
    polar = rv.step(f.polar, f.gain, law.unicycle, dt) if dt > 0 else f.polar  # ZOH: the last tick's gain
    k = gain(law, rho_m, polar.gamma_rad, peers)
    ref = rv.reference(polar, k, law.unicycle, law.goal_xy_m)
    att = control(v.pos_m, v.vel_mps, v.phi_rad, v.theta_rad, ref.pos_xy_m, ref.vel_xy_mps, ref.acc_xy_mps2,
                  law.altitude_m, law.psi_d_rad, law.translation, law.model)
    return Flight(polar, k, now_ms, f.start_ms), att


def hold(law: FlightLaw, v: VehicleState, hold_m: tuple[float, float, float]) -> AttitudeThrust:
    """Hold a position (before the start, and whenever the flight is not running)."""
    hx, hy, hz = hold_m
    return control(v.pos_m, v.vel_mps, v.phi_rad, v.theta_rad, (hx, hy), (0.0, 0.0), (0.0, 0.0), hz,
                   law.psi_d_rad, law.translation, law.model)
