"""Sampled estimators of the flight software: the critically damped alpha-beta tracker, and the distance filter
built on it. Pure.

Alpha-beta (g-h) tracker of a value and its rate from samples z_k at irregular stamps: predict x = x + h v,
innovation r = z - x, correct x += alpha r, v += (beta / h) r. Its error dynamics have the characteristic
polynomial z^2 - (2 - alpha - beta) z + (1 - alpha); with alpha = 1 - theta^2, beta = (1 - theta)^2 and
theta = exp(-pole h) both roots sit at theta: a double pole at -pole rad/s (critically damped, no overshoot),
recomputed from each sample's own interval h. It tracks a ramp with no steady lag (type 2), and its continuous
equivalent from input to estimate is (2 pole s + pole^2) / (s + pole)^2.

Distance filter (`[gains] rho_filter_pole`): the tracker runs on ln(rho). On the unicycle ln(rho) is a ramp
wherever K cos^2(gamma) is steady (d ln rho / dt = -k1 K cos^2 gamma), so the filter adds no lag to the nominal
approach; with perfect sensors it is off (the identity, bitwise). Bandwidth against the consensus: the logn
disagreement decays at lambda = k1 c N/(N-1) = 2 rad/s for N = 2 (1.1 rad/s for N = 10); a double pole at
5 rad/s costs the consensus loop 4.9 deg of phase at 2 rad/s (gain 1.10), and sits 31x below the 50 Hz tick's
Nyquist rate (157 rad/s). On white noise sampled at 50 Hz it keeps 0.12 of the variance of ln(rho) (std x 0.35)
and gives its rate with std 0.79 sigma per second (a difference of successive raw samples: 70.7 sigma).

`alpha_beta_gains`, `track_update` and `log_guarded` take floats (SCALAR) or arrays of vehicles (numpy: the fleet
engine), companion/control/arrays.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from companion.control.arrays import SCALAR


def alpha_beta_gains(pole_radps: float, h_s: float, xp: Any = SCALAR) -> tuple[float, float]:
    """(alpha, beta) placing both poles of the sampled tracker at -pole_radps for a sample interval h_s."""
    theta = xp.exp(-pole_radps * h_s)
    return 1.0 - theta * theta, (1.0 - theta) * (1.0 - theta)


def track_update(value: float, rate: float, z: float, h_s: float, pole_radps: float, xp: Any = SCALAR
                 ) -> tuple[float, float]:
    """(value, rate) after sample z, h_s after the last: predict, then correct by the innovation."""
    alpha, beta = alpha_beta_gains(pole_radps, h_s, xp)
    x = value + h_s * rate
    r = z - x
    return x + alpha * r, rate + beta / h_s * r


def variance_ratios(alpha: float, beta: float) -> tuple[float, float]:
    """Steady-state variance of the estimate and of (rate x h) over the variance of white input noise."""
    d = alpha * (4.0 - 2.0 * alpha - beta)
    return (2.0 * alpha * alpha + 2.0 * beta - 3.0 * alpha * beta) / d, 2.0 * beta * beta / d


@dataclass(frozen=True)
class Track:
    """Alpha-beta tracker state: the estimate, its rate (per second) and the stamp of the last sample."""

    value: float
    rate: float
    stamp_ms: int


def track(t: Track | None, z: float, now_ms: int, pole_radps: float, rate0: float = 0.0) -> Track:
    """One sample z at now_ms through the tracker (None: start at z with rate rate0; a stamp not newer: unchanged)."""
    if t is None:
        return Track(z, rate0, now_ms)
    h = (now_ms - t.stamp_ms) / 1000.0
    if h <= 0.0:
        return t
    value, rate = track_update(t.value, t.rate, z, h, pole_radps)
    return Track(value, rate, now_ms)


RHO_MIN_M = 1e-3  # ln guard at the goal (as the logn law's)


def log_guarded(rho_m: float, rho_min_m: float = RHO_MIN_M, xp: Any = SCALAR) -> float:
    """ln max(rho, rho_min): the log of a distance, guarded at the goal (the filter's and the logn law's)."""
    if xp is SCALAR:  # the same bits as xp.maximum on floats, without its call (a few per peer per tick)
        return math.log(rho_min_m if rho_min_m > rho_m else rho_m)
    return xp.log(xp.maximum(rho_m, rho_min_m))


@dataclass(frozen=True)
class RhoFilter:
    """The distance filter's state: the tracker of ln(rho); None inside means no sample yet."""

    log: Track | None = None

    @property
    def rho_m(self) -> float:
        """The filtered distance (nan before the first sample)."""
        return math.exp(self.log.value) if self.log else math.nan

    @property
    def log_rate(self) -> float | None:
        """d ln(rho) / dt as the tracker estimates it (1/s), None before the first sample."""
        return self.log.rate if self.log else None


def filter_rho(f: RhoFilter, rho_m: float, now_ms: int, pole_radps: float) -> RhoFilter:
    """One measured distance through the filter (pole_radps > 0; with the filter off the companion skips it)."""
    return RhoFilter(track(f.log, log_guarded(rho_m), now_ms, pole_radps))
