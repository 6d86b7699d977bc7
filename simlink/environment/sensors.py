"""What the companion sees: an estimator-like state with noise, bias and latency (docs/weather.md, Sensors).

Per axis: y = x + b + sigma_w N, with b a first-order Gauss-Markov bias of stationary std sigma_b and time
constant tau, advanced exactly over any interval: b+ = e^{-dt/tau} b + sigma_b sqrt(1 - e^{-2 dt/tau}) N
(PX4's gazebo GPS plugin integrates the same process with a rate-dependent decay; this form is rate-free).
Velocity and attitude get white noise. The error is redrawn at `update_hz` (a GNSS fix rate; 0 = at every
sample) and held between, while the truth keeps moving: an EKF between fixes follows the IMU, its error changes
at the fixes. The whole estimate is late by `latency_s` (a FIFO in simulation time). Pure: time comes in as
`t_s`, randomness as a seeded numpy Generator (`weather.vehicle_rng(seed, vehicle, STREAM_SENSORS)`).

The error model is written once, against companion/control/arrays.py's namespace (`stationary_bias`,
`gauss_markov`, `estimate_error`, `redraw_due`, `next_redraw_s`, `sample_due`, `latency_ticks`): `Sensors` calls it
on floats for one vehicle, mission/engines/fleet/weather.py's `FleetSensors` with numpy for N; each keeps only
its own delay line and its vehicles' streams.

Frames: NED position [m] and velocity [m/s], attitude as roll, pitch, yaw [rad] of the NED/FRD frames (what
LOCAL_POSITION_NED and ATTITUDE carry); the telemetry converts the plant's paper-frame state with
`companion.frames`. White-noise sigmas are per output sample (discrete), not densities.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:  # numpy is loaded by the first generator made (a still-air run never needs it)
    import numpy as np

from companion.control.arrays import SCALAR
from companion.frames import wrap_pi
from simlink.environment.weather import STREAM_SENSORS, vehicle_rng

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
LATENCY_EPS_S = 1e-9  # a sample stamped t is due at t + latency, within float rounding of tick * dt
NORMALS_PER_DRAW = 12  # one redraw: white noise of the 9 outputs, then the 3 bias increments


@dataclass(frozen=True)
class SensorSpec:
    """Error model of the state estimate; every sigma is per axis (N, E, D or roll, pitch, yaw)."""

    pos_white_m: Vec3 = ZERO3
    pos_bias_m: Vec3 = ZERO3  # stationary std of the Gauss-Markov bias
    bias_tau_s: float = 60.0
    vel_white_mps: Vec3 = ZERO3
    att_white_rad: Vec3 = ZERO3
    latency_s: float = 0.0
    update_hz: float = 0.0  # error redraw rate; 0 = a fresh error at every sample

    def __post_init__(self) -> None:
        values = (*self.pos_white_m, *self.pos_bias_m, *self.vel_white_mps, *self.att_white_rad,
                  self.latency_s, self.update_hz)
        if not all(math.isfinite(v) and v >= 0.0 for v in values) or not self.bias_tau_s > 0.0:
            raise ValueError(f"sensor sigmas, latency and rate must be finite and >= 0, tau > 0: {self}")

    @property
    def noisy(self) -> bool:
        """Any random error (then a generator is needed)."""
        return any(v > 0.0 for v in (*self.pos_white_m, *self.pos_bias_m, *self.vel_white_mps, *self.att_white_rad))

    @property
    def perfect(self) -> bool:
        """No error and no latency: the estimate is the truth, bit for bit."""
        return not self.noisy and self.latency_s == 0.0


def _axes(xy: float, z: float) -> Vec3:
    return xy, xy, z


# docs/weather.md, Sensors (presets built on the sources named below); attitude sigmas are our estimates.
# Attitude: a mocap rigid body, 0.5 mm markers over a ~0.2 m arm, gives ~2.5 mrad; an EKF's IMU attitude
# (rtk and gps alike) ~0.2 deg in roll and pitch and ~1 deg in yaw (magnetometer).
EKF_ATTITUDE_RAD: Vec3 = (math.radians(0.2), math.radians(0.2), math.radians(1.0))
PRESETS: dict[str, SensorSpec] = {
    "perfect": SensorSpec(),
    # Vicon: 0.15 mm static, < 2 mm dynamic (Merriaux 2017); 100 Hz, 10 ms; tau not given: 10 s (our choice)
    "mocap": SensorSpec(pos_white_m=_axes(0.5e-3, 0.5e-3), pos_bias_m=_axes(0.5e-3, 0.5e-3), bias_tau_s=10.0,
                        vel_white_mps=_axes(5e-3, 5e-3), att_white_rad=(2.5e-3, 2.5e-3, 2.5e-3),
                        latency_s=0.010, update_hz=100.0),
    # RTK ~1 cm (ZED-F9P), 2.5 cm + 1 ppm (NEO-M8P): white 1 cm, bias 2 cm, tau 60 s, 0.02 m/s, 50 ms
    "rtk": SensorSpec(pos_white_m=_axes(0.01, 0.01), pos_bias_m=_axes(0.02, 0.02), bias_tau_s=60.0,
                      vel_white_mps=_axes(0.02, 0.02), att_white_rad=EKF_ATTITUDE_RAD, latency_s=0.050),
    # meter-level GNSS (NEO-M9N); PX4 gazebo GPS: sigma_b ~1 m xy / 2 m z, 0.12 s delay; ArduPilot lag 100 ms,
    # 5 Hz fixes streamed at up to 30 Hz (PX4 Onboard LOCAL_POSITION_NED)
    "gps": SensorSpec(pos_white_m=_axes(0.1, 0.1), pos_bias_m=_axes(1.0, 2.0), bias_tau_s=30.0,
                      vel_white_mps=_axes(0.1, 0.1), att_white_rad=EKF_ATTITUDE_RAD, latency_s=0.100,
                      update_hz=5.0),
}


def sensor_spec(preset: str) -> SensorSpec:
    """A preset by name."""
    if preset not in PRESETS:
        raise ValueError(f"sensors preset must be one of {sorted(PRESETS)}, got {preset!r}")
    return PRESETS[preset]


# ---------------------------------------------------------------------------------------------- the error model
# Written once: floats for one vehicle (xp = SCALAR), numpy arrays of N vehicles (a (3, N) bias, (N,) times).
def stationary_bias(sigma_b: Sequence, normals: Sequence) -> tuple:
    """The bias drawn from its stationary law, sigma_b N per axis: the estimator ran long before the simulation."""
    return tuple(s * x for s, x in zip(sigma_b, normals))


def gauss_markov(bias: Sequence, sigma_b: Sequence, tau_s: Any, t_s: Any, last_s: Any, normals: Sequence,
                 xp: Any = SCALAR) -> tuple:
    """The bias advanced exactly from its draw at last_s (NaN: none yet, dt = 0) to t_s:
    b+ = e^{-dt/tau} b + sigma_b sqrt(1 - e^{-2 dt/tau}) N, per axis (normals: the draw's 3 bias increments)."""
    dt = xp.where(xp.isnan(last_s), 0.0, t_s - last_s)
    a = xp.exp(-dt / tau_s)
    k = xp.sqrt(-xp.expm1(-2.0 * dt / tau_s))
    return tuple(a * b + k * s * x for b, s, x in zip(bias, sigma_b, normals))


def estimate_error(bias: Sequence, white: Sequence, normals: Sequence) -> tuple:
    """The 9 errors of one redraw: position bias + white noise, velocity and attitude white noise (white: the 9
    sigmas, position, velocity, attitude; normals: the draw's first 9)."""
    return (*(b + s * x for b, s, x in zip(bias, white[0:3], normals[0:3])),
            *(s * x for s, x in zip(white[3:9], normals[3:9])))


def redraw_due(t_s: Any, next_redraw_s: Any, update_hz: Any) -> Any:
    """Whether the error is redrawn at t_s: at every sample at update_hz 0, else from the next fix on."""
    return (update_hz == 0.0) | (t_s >= next_redraw_s - LATENCY_EPS_S)


def next_redraw_s(t_s: Any, update_hz: Any, xp: Any = SCALAR) -> Any:
    """The fix after a redraw at t_s: the next multiple of 1 / update_hz (any value at update_hz 0, never read)."""
    period = 1.0 / xp.where(update_hz > 0.0, update_hz, 1.0)
    return (xp.floor(t_s / period + LATENCY_EPS_S) + 1) * period


def sample_due(stamp_s: Any, t_s: Any, latency_s: Any) -> Any:
    """Whether the sample stamped stamp_s has arrived at t_s, latency_s later (to float rounding of tick * dt)."""
    return stamp_s <= t_s - latency_s + LATENCY_EPS_S


def latency_ticks(latency_s: float, period_s: float) -> int:
    """The latency on a fixed sample period: how many samples old the newest one that has arrived is (the least
    m whose sample, m periods old, is due)."""
    m = max(0, math.ceil((latency_s - LATENCY_EPS_S) / period_s))  # within one of it: settle by the predicate
    while m > 0 and sample_due(-(m - 1) * period_s, 0.0, latency_s):
        m -= 1
    while not sample_due(-m * period_s, 0.0, latency_s):
        m += 1
    return m


class Reading(NamedTuple):
    """An estimate as the companion receives it: the truth of `stamp_s` plus error, delivered latency later."""

    stamp_s: float
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    att_rad: Vec3  # roll, pitch, yaw (NED/FRD), yaw wrapped to [-pi, pi)


class Sensors:
    """The estimate of one vehicle: `measure(t, truth...)` records the truth at t and returns what is due."""

    def __init__(self, spec: SensorSpec, rng: np.random.Generator | None = None) -> None:
        if spec.noisy and rng is None:
            raise ValueError("a noisy sensor needs a seeded generator (vehicle_rng(..., STREAM_SENSORS))")
        self.spec = spec
        self._rng = rng
        self._white = (*spec.pos_white_m, *spec.vel_white_mps, *spec.att_white_rad)
        self._fifo: deque[Reading] = deque()
        self._last_t = math.nan
        self._next_update_s = -math.inf
        self._error: tuple[float, ...] = (0.0,) * 9
        self.bias_m: Vec3 = ZERO3 if rng is None else stationary_bias(spec.pos_bias_m, rng.standard_normal(3).tolist())

    @classmethod
    def preset(cls, name: str, seed: int = 0, instance: int = 0) -> Sensors:
        """A preset with the vehicle's own sensor stream (independent of its wind stream)."""
        return cls(sensor_spec(name), vehicle_rng(seed, instance, STREAM_SENSORS))

    def _redraw(self, t_s: float) -> None:
        """New white noise and the bias advanced from the previous draw (NORMALS_PER_DRAW normals always, whatever
        the spec, so streams stay aligned when a sigma changes)."""
        sp = self.spec
        n = self._rng.standard_normal(NORMALS_PER_DRAW).tolist() if self._rng is not None else [0.0] * NORMALS_PER_DRAW
        self.bias_m = gauss_markov(self.bias_m, sp.pos_bias_m, sp.bias_tau_s, t_s, self._last_t, n[9:12])
        self._error = estimate_error(self.bias_m, self._white, n)
        self._last_t = t_s
        self._next_update_s = next_redraw_s(t_s, sp.update_hz)

    def measure(self, t_s: float, pos_ned_m: Vec3, vel_ned_mps: Vec3, att_rad: Vec3) -> Reading:
        """Record the truth at simulation time t_s (non-decreasing) and return the newest estimate stamped at
        or before t_s - latency (before the first one is due, the oldest). `perfect`: the inputs themselves."""
        sp = self.spec
        if sp.perfect:
            return Reading(t_s, pos_ned_m, vel_ned_mps, att_rad)
        if redraw_due(t_s, self._next_update_s, sp.update_hz):
            self._redraw(t_s)
        e = self._error
        self._fifo.append(Reading(
            t_s,
            (pos_ned_m[0] + e[0], pos_ned_m[1] + e[1], pos_ned_m[2] + e[2]),
            (vel_ned_mps[0] + e[3], vel_ned_mps[1] + e[4], vel_ned_mps[2] + e[5]),
            (att_rad[0] + e[6], att_rad[1] + e[7], wrap_pi(att_rad[2] + e[8]))))
        fifo = self._fifo
        while len(fifo) > 1 and sample_due(fifo[1].stamp_s, t_s, sp.latency_s):
            fifo.popleft()
        return fifo[0]
