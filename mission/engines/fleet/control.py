"""The companion's estimators on arrays (one column per vehicle): the state of the disturbance observer and of
the distance filter between ticks. Their formulas are the flight code's, called with numpy:
companion/control/translation.py (`observer_update`, `thrust_axis`; the controller itself, `attitude_thrust`, the
engine calls directly) and companion/control/filters.py (`track_update` on ln(rho), `log_guarded`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.control import translation as tr
from companion.control.filters import RHO_MIN_M, log_guarded, track_update
from mission.engines.fleet.plant import Param


@dataclass
class Observer:
    """Disturbance observer state of every vehicle (companion.translation.Observer): velocity and disturbance
    estimates (3, N), the thrust sent after the last update and the measured thrust axis then."""

    vel: np.ndarray
    dist: np.ndarray
    thrust_n: np.ndarray
    e3: np.ndarray

    def select(self, keep: np.ndarray) -> None:
        self.vel, self.dist = self.vel[:, keep], self.dist[:, keep]
        self.thrust_n, self.e3 = self.thrust_n[keep], self.e3[:, keep]


def thrust_axis(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """R e3 (3, N) for ZYX angles."""
    return np.array(tr.thrust_axis(phi, theta, psi, np))


def observe(o: Observer, vel: tuple, e3: np.ndarray, h: float, gains: tr.TranslationGains,
            model: tr.VehicleModel) -> None:
    """One velocity sample, h s after the last, through the observer (companion.translation.observe, in place)."""
    v, d = tr.observer_update(o.vel, o.dist, o.thrust_n, o.e3, vel, e3, h, gains, model, np)
    o.vel, o.dist, o.e3 = np.array(v), np.array(d), e3


@dataclass
class LogTrack:
    """The distance filter (companion.filters.RhoFilter): the alpha-beta tracker of ln(rho), value and rate."""

    value: np.ndarray
    rate: np.ndarray

    def select(self, keep: np.ndarray) -> None:
        self.value, self.rate = self.value[keep], self.rate[keep]


def filter_rho(f: LogTrack, rho: np.ndarray, h: float, pole: Param) -> np.ndarray:
    """One measured distance per vehicle through the filter (in place); returns the filtered distance."""
    f.value, f.rate = track_update(f.value, f.rate, log_guarded(rho, RHO_MIN_M, np), h, pole, np)
    return np.exp(f.value)
