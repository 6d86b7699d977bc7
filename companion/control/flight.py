"""One control tick of the rendezvous flight, as a pure function: (flight state, vehicle state, peer distances,
config) -> (new flight state, attitude setpoint). The phase machine around it lives in `autopilot.py`.

Per tick: advance the unicycle reference with the previous tick's gain (zero-order hold, as the paper's
sampled loop), compute this tick's K_r from the live distances, then the reference (p, v, a) and the
translational feedback linearization with the exact inversion of eq 4, minus the disturbance estimate when the
mission runs the observer (`translation.py`).

The reference acceleration of the logn law includes dK_r/dt (`FlightLaw.kdot`): K_r is held over each tick, so
the reference velocity K k1 rho cos(gamma) steps at every tick by the change of K, and a tracker fed the
acceleration with K taken as constant lags those steps. dK/dt is the backward difference of the gain over the
last tick, with the disagreement's rate taken from each distance's own successive values: ours (the distance
filter's rate when it runs) and each peer's from its two newest stamped values (`peers.PeerTable.previous`);
no new wire content. The paper law keeps eq 38's reference as printed (K constant): that is the article's
closed loop, whose reproduction (28.202 / 28.212 s at 0.1 m) is the point of choosing it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from companion.control import rendezvous as rv
from companion.control.translation import (
    AttitudeThrust,
    Observer,
    TranslationGains,
    VehicleModel,
    control,
    observe,
    sent,
)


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
    kdot: bool = True  # logn: dK_r/dt in the reference acceleration (the paper law never)


@dataclass(frozen=True)
class Flight:
    """The rendezvous flight between two ticks: the unicycle state, the gain it holds, and when; our distance
    then (nan before the first tick) and the disturbance observer (None: off, or not flying our setpoints)."""

    polar: rv.Polar
    gain: float
    last_ms: int
    start_ms: int
    rho_m: float = math.nan
    observer: Observer | None = None


@dataclass(frozen=True)
class VehicleState:
    """The measured vehicle state in the paper frame (x north, y west, z up)."""

    pos_m: tuple[float, float, float]
    vel_mps: tuple[float, float, float]
    phi_rad: float
    theta_rad: float
    psi_rad: float = 0.0


def start(pos_xy_m: tuple[float, float], goal_xy_m: tuple[float, float], heading_rad: float | None,
          now_ms: int, observer: Observer | None = None) -> Flight:
    """The flight at the mission start: the unicycle at the UAV's measured position, K held at 1, the observer
    carried over from the hold."""
    return Flight(rv.polar_from_start(pos_xy_m, goal_xy_m, heading_rad), 1.0, now_ms, now_ms, observer=observer)


def gain(law: FlightLaw, rho_m: float, gamma_rad: float, peers: Mapping[int, tuple[float, float]]) -> float:
    """K_r of this tick from the fresh peer distances {id: (rho, age s)} (1 without the protocol)."""
    if not law.protocol:
        return 1.0
    if law.law == "logn":
        return rv.logn_gain(rho_m, _logn_rhos(law, peers), gamma_rad, law.logn)
    return rv.paper_gain(rho_m, [r for r, _ in peers.values()])


def _logn_rhos(law: FlightLaw, peers: Mapping[int, tuple[float, float]]) -> list[float]:
    """The peers' distances as the logn law uses them: aged to now at the nominal rate, if the law ages."""
    if law.logn.aging:
        return [rv.aged(r, age, law.unicycle.k1) for r, age in peers.values()]
    return [r for r, _ in peers.values()]


def gain_rate(law: FlightLaw, f: Flight, k: float, rho_m: float, peers: Mapping[int, tuple[float, float]],
              peer_previous: Mapping[int, tuple[float, float]], rho_log_rate: float | None, dt_s: float) -> float:
    """dK_r/dt of the logn law over the last tick (0 where it does not apply: other law, no protocol, switched
    off, the first tick). A peer without a previous value moves at the nominal log-rate -k1 (the aging model)."""
    if not (law.kdot and law.protocol and law.law == "logn") or dt_s <= 0.0 or math.isnan(f.rho_m):
        return 0.0
    p = law.logn
    own = rv.log_rate(rho_m, f.rho_m, dt_s, p.rho_min_m) if rho_log_rate is None else rho_log_rate
    rates = []
    for i, (r, _) in peers.items():
        prev = peer_previous.get(i)
        rates.append(rv.log_rate(r, prev[0], prev[1], p.rho_min_m) if prev and prev[1] > 0 else -law.unicycle.k1)
    e = rv.logn_disagreement(rho_m, _logn_rhos(law, peers), p)
    e_rate = own - sum(rates) / len(rates) if rates else 0.0
    return rv.logn_gain_rate(k, e, e_rate, f.polar.gamma_rad, dt_s, p)


def _translate(law: FlightLaw, v: VehicleState, obs: Observer | None, now_ms: int, actuated: bool,
               ref: tuple[tuple[float, float], tuple[float, float], tuple[float, float]], alt_m: float
               ) -> tuple[Observer | None, AttitudeThrust]:
    """The translational loop with the disturbance observer (when on and the vehicle flies our setpoints)."""
    if law.translation.observer_pole_radps > 0.0 and actuated:
        obs = observe(obs, v.vel_mps, (v.phi_rad, v.theta_rad, v.psi_rad), now_ms, law.translation, law.model)
        att = control(v.pos_m, v.vel_mps, v.phi_rad, v.theta_rad, ref[0], ref[1], ref[2], alt_m, law.psi_d_rad,
                      law.translation, law.model, obs.dist_mps2)
        return sent(obs, att, law.model), att
    att = control(v.pos_m, v.vel_mps, v.phi_rad, v.theta_rad, ref[0], ref[1], ref[2], alt_m, law.psi_d_rad,
                  law.translation, law.model)
    return None, att


def tick(f: Flight, law: FlightLaw, v: VehicleState, rho_m: float, peers: Mapping[int, tuple[float, float]],
         now_ms: int, *, peer_previous: Mapping[int, tuple[float, float]] | None = None,
         rho_log_rate: float | None = None, actuated: bool = True) -> tuple[Flight, AttitudeThrust]:
    """One control tick of the flight: the new flight state and the attitude + thrust setpoint.

    `peer_previous` {id: (previous distance, s from it to the newest)} feeds the peers' rates of dK_r/dt;
    `rho_log_rate` is our distance filter's d ln(rho)/dt (None: from our successive distances); `actuated`
    says the vehicle flies our setpoints (armed, OFFBOARD), the condition of the disturbance observer."""
    dt = (now_ms - f.last_ms) / 1000.0
    polar = rv.step(f.polar, f.gain, law.unicycle, dt) if dt > 0 else f.polar  # ZOH: the last tick's gain
    k = gain(law, rho_m, polar.gamma_rad, peers)
    k_dot = gain_rate(law, f, k, rho_m, peers, peer_previous or {}, rho_log_rate, dt)
    ref = rv.reference(polar, k, law.unicycle, law.goal_xy_m, k_dot)
    obs, att = _translate(law, v, f.observer, now_ms, actuated, (ref.pos_xy_m, ref.vel_xy_mps, ref.acc_xy_mps2),
                          law.altitude_m)
    return Flight(polar, k, now_ms, f.start_ms, rho_m, obs), att


def hold(law: FlightLaw, v: VehicleState, hold_m: tuple[float, float, float], obs: Observer | None = None,
         now_ms: int = 0, actuated: bool = False) -> tuple[Observer | None, AttitudeThrust]:
    """Hold a position (before the start, and whenever the flight is not running): the observer state and the
    setpoint (the observer runs only while `actuated`)."""
    hx, hy, hz = hold_m
    return _translate(law, v, obs, now_ms, actuated, ((hx, hy), (0.0, 0.0), (0.0, 0.0)), hz)
