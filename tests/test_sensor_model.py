"""The sensor model written once (simlink/environment/sensors.py's error model): the simulator's `Sensors` on
floats and the fleet's `FleetSensors` on arrays read the same estimate from the same streams, and the scalar path
keeps the bits of the formulas as the model states them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.engines.fleet.plant import PHI, PSI, THETA, VX, VY, VZ, X, Y, Z
from mission.engines.fleet.weather import FleetSensors
from simlink.environment.sensors import LATENCY_EPS_S, PRESETS, Sensors, SensorSpec, latency_ticks
from simlink.environment.weather import STREAM_SENSORS, vehicle_rng

DT_S, STEPS = 0.001, 20  # the fleet's clock: control tick k is at (k * STEPS) * DT_S, 50 Hz
PERIOD_S = STEPS * DT_S
SEED = 11
# noisy presets with and without an update rate, latencies on and off the tick grid, a fast bias (tau 2 s) so
# it moves visibly, a perfect vehicle and a latency-only one among them
SPECS = [PRESETS["mocap"], PRESETS["perfect"], PRESETS["rtk"], PRESETS["gps"],
         SensorSpec(pos_white_m=(0.1, 0.2, 0.3), pos_bias_m=(0.5, 0.4, 0.3), bias_tau_s=2.0,
                    vel_white_mps=(0.1, 0.05, 0.02), att_white_rad=(0.01, 0.02, 0.5), latency_s=0.033, update_hz=7.0),
         SensorSpec(latency_s=0.06),
         SensorSpec(pos_bias_m=(1.0, 1.0, 1.0), bias_tau_s=1.0, update_hz=50.0, latency_s=0.04)]
# Tolerance: the two paths do the same arithmetic on the same normals; numpy's exp/expm1/sqrt may differ from
# libm by 1 ulp, which enters the bias once per redraw and decays with it (|a| < 1): after 600 redraws of a bias
# of a few sigma (~3 m) at most 600 * 2.2e-16 * 3 m ~ 4e-13, below 1e-12; readings of ~20 m add ~4e-15. A
# stream misaligned by one normal would be off by ~sigma (>= 5e-4). Measured: at most 3.6e-15.
TOL = 1e-12


def _truth(k: int) -> np.ndarray:
    """A moving state of every vehicle at tick k, in the plant's rows (paper frame); yaws cross +-pi."""
    t = (k * STEPS) * DT_S
    s = np.zeros((12, len(SPECS)))
    for i in range(len(SPECS)):
        s[X, i], s[Y, i], s[Z, i] = 3.0 * math.sin(0.4 * t + i), -2.0 + 0.5 * t, 5.0 + 0.1 * i * t
        s[VX, i], s[VY, i], s[VZ, i] = 1.2 * math.cos(0.4 * t + i), 0.5, 0.1 * i
        s[PHI, i], s[THETA, i], s[PSI, i] = 0.05 * math.sin(t), -0.03 * i, math.pi - 0.3 * (i + 1) * t
    return s


def _scalar_reading(sensors: Sensors, t_s: float, c: np.ndarray) -> np.ndarray:
    """The simulator's reading of one vehicle's plant column c, as NED/FRD (pos, vel, att)."""
    r = sensors.measure(t_s, (c[X], -c[Y], -c[Z]), (c[VX], -c[VY], -c[VZ]), (c[PHI], -c[THETA], -c[PSI]))
    return np.array([*r.pos_ned_m, *r.vel_ned_mps, *r.att_rad])


def _fleet_reading(out: np.ndarray) -> np.ndarray:
    """The fleet's readings (plant rows) as NED/FRD, (9, N)."""
    return np.stack((out[X], -out[Y], -out[Z], out[VX], -out[VY], -out[VZ], out[PHI], -out[THETA], -out[PSI]))


def _angle_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| on the circle (a reading at the wrap may land on either side of -pi)."""
    d = np.abs(a - b) % (2.0 * math.pi)
    return np.minimum(d, 2.0 * math.pi - d)


def _scalars(specs: list[SensorSpec], instances: list[int]) -> list[Sensors]:
    return [Sensors(sp, vehicle_rng(SEED, i, STREAM_SENSORS) if sp.noisy else None) for sp, i in zip(specs, instances)]


def test_fleet_reads_what_each_vehicles_simulator_reads() -> None:
    """600 ticks (12 s) of every preset and rate: fleet and scalar within TOL at every tick and vehicle, perfect
    vehicles the truth bitwise, and the errors nonzero where noisy (the comparison is not of zeros)."""
    n = len(SPECS)
    fleet = FleetSensors(SPECS, [vehicle_rng(SEED, i, STREAM_SENSORS) for i in range(n)], PERIOD_S,
                         lambda k: (k * STEPS) * DT_S)
    scalars = _scalars(SPECS, list(range(n)))
    worst, moved = 0.0, np.zeros(n, dtype=bool)
    for k in range(50, 650):  # the fleet starts at the mission start's tick, not at 0
        s = _truth(k)
        out = fleet.measure(k, s)
        got = _fleet_reading(out)
        want = np.stack([_scalar_reading(sc, (k * STEPS) * DT_S, s[:, i]) for i, sc in enumerate(scalars)], axis=1)
        gap = np.abs(got - want)
        gap[8] = _angle_gap(got[8], want[8])
        worst = max(worst, float(gap.max()))
        moved |= np.abs(got[:3] - _fleet_reading(s)[:3]).max(axis=0) > 1e-4
        assert np.array_equal(out[:, 1], s[:, 1])  # perfect: the truth itself
    assert worst < TOL
    assert list(moved) == [sp.noisy or sp.latency_s > 0.0 for sp in SPECS]


def test_a_vehicle_leaving_the_fleet_keeps_the_others_streams() -> None:
    """select() drops vehicles mid-flight (a mission ends); the rest read on exactly as their simulators do."""
    n = len(SPECS)
    fleet = FleetSensors(SPECS, [vehicle_rng(SEED, i, STREAM_SENSORS) for i in range(n)], PERIOD_S,
                         lambda k: (k * STEPS) * DT_S)
    scalars = _scalars(SPECS, list(range(n)))
    keep = np.array([0, 3, 4, 6])
    for k in range(400):
        s = _truth(k)
        if k == 200:
            fleet.select(keep)
            scalars = [scalars[i] for i in keep]
        cols = np.arange(n) if k < 200 else keep
        got = _fleet_reading(fleet.measure(k, s[:, cols]))
        want = np.stack([_scalar_reading(sc, (k * STEPS) * DT_S, s[:, c]) for sc, c in zip(scalars, cols)], axis=1)
        gap = np.abs(got - want)
        gap[8] = _angle_gap(got[8], want[8])
        assert gap.max() < TOL


@pytest.mark.parametrize("latency_s", [0.0, 0.01, 0.02, 0.033, 0.04, 0.05, 0.1, 0.12, 0.3])
def test_latency_in_ticks_is_the_fifos_delay(latency_s: float) -> None:
    """On a fixed sample period the scalar FIFO delivers the sample latency_ticks old (once that many exist):
    on the grid (0.02, 0.04, 0.1 at 20 ms) exactly latency / period, off it the next whole tick."""
    m = latency_ticks(latency_s, PERIOD_S)
    assert m == math.ceil(latency_s / PERIOD_S - 1e-6)
    sensors = Sensors(SensorSpec(latency_s=latency_s))
    for k in range(40):
        r = sensors.measure((k * STEPS) * DT_S, (float(k), 0.0, 0.0), (0.0,) * 3, (0.0,) * 3)
        assert r.pos_ned_m[0] == max(k - m, 0)


def test_scalar_path_keeps_the_models_bits() -> None:
    """Sensors' readings equal, bit for bit, the model as its docstring states it, computed here with `math`
    from the same stream: b0 = sigma_b N; at each fix b+ = e^{-dt/tau} b + sigma_b sqrt(1 - e^{-2 dt/tau}) N
    (normals 9..11 of each draw of 12), error = b + sigma_w N (0..2), velocity and attitude sigma N (3..8)."""
    spec = SPECS[4]  # every sigma nonzero, 7 Hz fixes, 33 ms late
    sensors = Sensors(spec, vehicle_rng(SEED, 4, STREAM_SENSORS))
    rng = vehicle_rng(SEED, 4, STREAM_SENSORS)
    bias = [s * x for s, x in zip(spec.pos_bias_m, rng.standard_normal(3).tolist())]
    white = (*spec.pos_white_m, *spec.vel_white_mps, *spec.att_white_rad)
    err, last, next_fix, sent = [0.0] * 9, None, -math.inf, []  # sent: (stamp, reading) in order
    fixes = 0
    for k in range(300):
        t = (k * STEPS) * DT_S
        if t >= next_fix - LATENCY_EPS_S:
            x = rng.standard_normal(12).tolist()
            dt = 0.0 if last is None else t - last
            a, g = math.exp(-dt / spec.bias_tau_s), math.sqrt(-math.expm1(-2.0 * dt / spec.bias_tau_s))
            bias = [a * b + g * s * n for b, s, n in zip(bias, spec.pos_bias_m, x[9:12])]
            err = [b + s * n for b, s, n in zip(bias, white[0:3], x[0:3])] + [s * n for s, n in zip(white[3:], x[3:9])]
            last, fixes = t, fixes + 1
            next_fix = (math.floor(t * spec.update_hz + LATENCY_EPS_S) + 1) / spec.update_hz
        truth = (math.sin(t), 2.0 * t, -3.0, 0.5, -0.25 * t, 0.0, 0.1, -0.2, 3.0 - t)  # yaw + error crosses -pi
        reading = [v + e for v, e in zip(truth, err)]
        reading[8] = (reading[8] + math.pi) % (2.0 * math.pi) - math.pi
        sent.append((t, reading))
        r = sensors.measure(t, truth[0:3], truth[3:6], truth[6:9])
        arrived = [sample for sample in sent if sample[0] <= t - spec.latency_s + LATENCY_EPS_S]
        stamp, want = arrived[-1] if arrived else sent[0]  # before the first has arrived: the oldest
        assert r.stamp_s == stamp
        assert [*r.pos_ned_m, *r.vel_ned_mps, *r.att_rad] == want  # float ==: bit for bit
    assert fixes == math.floor(299 * PERIOD_S * spec.update_hz) + 1  # fixes on the 1/7 s grid up to 5.98 s
