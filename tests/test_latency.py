"""Late telemetry: the companion predicts its vehicle's state over the telemetry's latency from the setpoints it
sent (companion/control/predict.py; docs/laws.md "Late telemetry"). The fleet runs the same functions on arrays
(tests/test_fleet_laws.py pins it), and batch and fleet fly the same rtk / gps / mocap missions
(tests/test_fleet.py). Without latency there is no predictor: every zero-latency run is bit for bit as before.

Measured (paper scenario, lockstep, spread at 1 m): logn with `[sensors] latency_s = 0.05` and exact values had
381 ms (a limit cycle of K_r between its clips) and has 0.0001 ms with the prediction (fleet, ideal loop); with
the px4 loop at 100 ms (batch) 403 ms before, 0.0002 ms with it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from companion.control import predict as pr
from companion.control.flight import VehicleState
from companion.control.translation import AttitudeThrust, VehicleModel
from companion.core import Companion
from mission.engines.batch import Batch
from mission.engines.fleet import fly_missions
from mission.spec import overrides
from mission.spec.build import PREDICTOR_ATTITUDE_K, companion_config, predictor_attitude_k, telemetry_latency
from mission.spec.schema import SENSOR_PRESET_LATENCY_S, Sensors, load
from simlink.environment import sensors as simsensors

BASE = load(None)


def test_preset_latencies_are_simlinks() -> None:
    assert SENSOR_PRESET_LATENCY_S == {name: spec.latency_s for name, spec in simsensors.PRESETS.items()}


def test_latency_is_auto_from_the_sensors_and_off_without_latency() -> None:
    assert telemetry_latency(BASE) == 0.0 and Companion(companion_config(BASE, 1)).est.predictor is None
    rtk = replace(BASE, sensors=Sensors(preset="rtk"))
    assert telemetry_latency(rtk) == 0.05
    assert telemetry_latency(replace(rtk, sensors=Sensors(preset="rtk", latency_s=0.02))) == 0.02
    off = replace(rtk, gains=replace(rtk.gains, telemetry_latency_s=0.0))
    assert telemetry_latency(off) == 0.0 and Companion(companion_config(off, 1)).est.predictor is None
    p = Companion(companion_config(rtk, 1)).est.predictor
    assert p is not None and p.ticks == 3 and (p.k1, p.k2) == (150.0, 25.0)  # the ideal loop's poles 10, 15


def test_attitude_model_follows_the_inner_loop_unless_given() -> None:
    px4 = overrides.apply(BASE, inner_loop="px4")
    v = px4.vehicles[0]
    assert predictor_attitude_k(px4, v) == PREDICTOR_ATTITUDE_K["px4"]
    ap = replace(BASE, vehicles=tuple(replace(u, autopilot="ardupilot") for u in BASE.vehicles))
    ap = overrides.apply(ap, inner_loop="ardupilot")
    assert predictor_attitude_k(ap, ap.vehicles[1]) == PREDICTOR_ATTITUDE_K["ardupilot"]
    poles = replace(BASE, gains=replace(BASE.gains, attitude_poles=(8.0, 12.0)))
    assert predictor_attitude_k(poles, v) == (96.0, 20.0)
    given = replace(px4, gains=replace(px4.gains, predictor_attitude_k=(90.0, 14.0)))
    assert companion_config(given, v.id).attitude_k == (90.0, 14.0)


@pytest.mark.parametrize("latency_s", [0.0, 0.001, 0.005, 0.02, 0.0200000001, 0.05, 0.06, 0.1, 0.15, 1.0])
def test_latency_in_ticks_is_the_simulators_age(latency_s: float) -> None:
    """Rounded up, as simlink.environment.sensors delivers its once-per-period samples (50 ms at 50 Hz: 60 ms)."""
    assert pr.latency_ticks(latency_s, 0.02) == simsensors.latency_ticks(latency_s, 0.02)


def _truth(k1: float, k2: float, model: VehicleModel, dist: tuple[float, float, float],
           setpoints: list[AttitudeThrust], h: float) -> list[np.ndarray]:
    """A vehicle that flies the model exactly (scipy, tight tolerances): each period's setpoint held over it; the
    state [phi, theta, psi, their rates, v, p] at every period's end, from rest at the origin, level."""
    def f(_t: float, y: np.ndarray, sp: AttitudeThrust) -> np.ndarray:
        phi, th, psi = y[0:3]
        acc_att = [k1 * (sp.phi_rad - phi) - k2 * y[3], k1 * (sp.theta_rad - th) - k2 * y[4],
                   k1 * (sp.psi_rad - psi) - k2 * y[5]]
        u = sp.thrust_norm * model.max_thrust_n / model.mass_kg
        e3 = (math.cos(phi) * math.sin(th) * math.cos(psi) + math.sin(phi) * math.sin(psi),
              math.cos(phi) * math.sin(th) * math.sin(psi) - math.sin(phi) * math.cos(psi),
              math.cos(phi) * math.cos(th))
        acc = [u * e3[0] + dist[0], u * e3[1] + dist[1], u * e3[2] - model.g_mps2 + dist[2]]
        return np.array([*y[3:6], *acc_att, *acc, *y[6:9]])

    y = np.zeros(12)
    out = [y]
    for sp in setpoints:
        y = solve_ivp(f, (0.0, h), y, args=(sp,), rtol=1e-12, atol=1e-13, method="DOP853").y[:, -1]
        out.append(y)
    return out


def test_prediction_is_the_state_now_for_a_vehicle_that_flies_the_model() -> None:
    """Random setpoints (up to 20 deg, thrust about hover) and a constant disturbance the observer knows: from the
    state three periods old, the prediction is the state now, to the RK4 step's error (h * pole = 0.02 * 15 = 0.3:
    a local error ~ 0.3^5 / 120 = 2e-5 of each period's change of up to 0.35 rad, over 9 periods: < 1e-4; measured
    3.9e-7 m, 9.4e-6 m/s, 1.4e-5 rad); the late state is off by 1.9 mm, 0.024 m/s, 0.052 rad (over 100x more)."""
    rng = np.random.default_rng(3)
    model, h, ticks, dist = VehicleModel(), 0.02, 3, (0.4, -0.3, 0.2)
    hover = model.mass_kg * model.g_mps2 / model.max_thrust_n
    sps = [AttitudeThrust(*rng.uniform(-0.35, 0.35, 3), hover * rng.uniform(0.9, 1.1)) for _ in range(9)]
    truth = _truth(150.0, 25.0, model, dist, sps, h)
    p = pr.restart(pr.Predictor(ticks, ticks, 150.0, 25.0), (0.0, 0.0, 0.0), 0)
    for k, sp in enumerate(sps):
        p = pr.advance(pr.sent(p, sp, model), 20 * (k + 1), (0.0, 0.0, 0.0), model)
    late, now = truth[-1 - ticks], truth[-1]
    meas = VehicleState(tuple(late[9:12]), tuple(late[6:9]), *late[0:3])
    got = pr.predict(p, meas, dist)
    errs = (np.abs(np.array(got.pos_m) - now[9:12]).max(), np.abs(np.array(got.vel_mps) - now[6:9]).max(),
            np.abs(np.array([got.phi_rad, got.theta_rad, got.psi_rad]) - now[0:3]).max())
    assert errs[0] < 1e-5 and errs[1] < 1e-4 and errs[2] < 1e-4
    late_errs = (np.abs(late[9:12] - now[9:12]).max(), np.abs(late[6:9] - now[6:9]).max(),
                 np.abs(late[0:3] - now[0:3]).max())
    assert all(e * 100.0 < le for e, le in zip(errs, late_errs))
    # an offset of the measured attitude from the model's carries over; nothing stored: the measurement
    off = pr.predict(p, replace(meas, phi_rad=meas.phi_rad + 0.01), dist)
    assert off.phi_rad - got.phi_rad == pytest.approx(0.01, abs=1e-15)
    assert pr.predict(pr.restart(p, (0.0, 0.0, 0.0), 200), meas) == meas


def test_a_gap_or_a_first_sample_restarts_the_model() -> None:
    model = VehicleModel()
    p = pr.restart(pr.Predictor(3, 3, 150.0, 25.0), (0.0, 0.0, 0.0), 1000)
    p = pr.sent(p, AttitudeThrust(0.2, 0.0, 0.0, 0.5), model)
    p = pr.advance(p, 1020, (0.0, 0.0, 0.0), model)
    assert len(p.periods) == 1 and p.att[0] > 0.0
    gap = pr.advance(p, 1020 + round(1000 * pr.MAX_GAP_S) + 20, (0.1, 0.2, 0.3), model)
    assert gap.periods == () and gap.att == (0.1, 0.2, 0.3) and gap.rate == (0.0, 0.0, 0.0)
    assert pr.advance(p, 1020, (0.0, 0.0, 0.0), model) is p  # a stamp not newer: unchanged


def _spread_ms(metrics: dict) -> float:
    return metrics["spread_s"]["1"] * 1000.0


@pytest.mark.parametrize("law", ["paper", "logn"])
def test_fifty_ms_of_latency_costs_nothing(law: str) -> None:
    """Fleet, ideal loop, exact values: logn's limit cycle at 50 ms (381 ms at 1 m without the prediction) is gone
    (the target: <= 5 ms; flown 0.0001 ms), the paper law keeps its zero-latency 24.698 ms (the predicted state is
    within 1e-5 m of the truth: its arrival times move by less than 1e-5 s); with the prediction switched off
    ([gains] telemetry_latency_s = 0) logn's cycle is back."""
    m = replace(BASE, law=law, sensors=Sensors(latency_s=0.05))
    off = replace(m, gains=replace(m.gains, telemetry_latency_s=0.0))
    zero, got, unpredicted = fly_missions([replace(m, sensors=Sensors()), m, off], [True] * 3)  # one fleet
    if law == "logn":
        assert _spread_ms(got) < 5.0
        assert _spread_ms(unpredicted) > 300.0
    else:
        assert abs(_spread_ms(got) - _spread_ms(zero)) < 1e-2


@pytest.mark.parametrize("loop", ["px4", "ardupilot"])
def test_autopilot_loops_hold_logn_at_a_hundred_ms(loop: str) -> None:
    """Batch, the autopilots' own inner loops with the fitted attitude models, exact values, 100 ms late: logn
    within the target (25 ms; flown px4 0.0002 ms, ardupilot 0.054 ms; without the prediction 403 and 354 ms)."""
    m = BASE
    if loop == "ardupilot":
        m = replace(m, vehicles=tuple(replace(v, autopilot="ardupilot") for v in m.vehicles))
    m = replace(overrides.apply(m, inner_loop=loop), sensors=Sensors(latency_s=0.1))
    assert _spread_ms(Batch(m).run()) < 25.0
