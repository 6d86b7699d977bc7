"""The fleet's peer exchange: each vehicle's gain from its mission's distances of the same tick. The laws are
companion/control/rendezvous.py's (`paper_gain_of`, `logn_disagreement_of`, `logn_gain_of`, ...), called with
numpy; this module only forms the peers' means and maxima they take.

Peers: the fleet keeps the vehicles of one mission contiguous; `Groups` sums and maximises over each mission's
vehicles, so "the mean over my peers" is (mission sum - mine) / (N - 1), what every companion of the mission
computes from the same tick's distances (mission/engines/batch.py's lockstep exchange; the scalar law sums its
peers' values one by one, so the two agree to rounding).
"""

from __future__ import annotations

import numpy as np

from companion.control import rendezvous as rv


class Groups:
    """Missions as contiguous runs of vehicles: per-vehicle sums and maxima over the vehicle's own mission."""

    def __init__(self, sizes: np.ndarray) -> None:
        self.sizes = np.asarray(sizes, dtype=np.int64)
        self.starts = np.concatenate(([0], np.cumsum(self.sizes)[:-1])).astype(np.int64)
        self.of_vehicle = np.repeat(np.arange(len(self.sizes)), self.sizes)
        self.peers = (self.sizes - 1)[self.of_vehicle].astype(float)  # N - 1 per vehicle
        self.has_peers = self.peers > 0

    def total(self, x: np.ndarray) -> np.ndarray:
        """Per vehicle: the sum of x over its mission."""
        return np.add.reduceat(x, self.starts)[self.of_vehicle]

    def maximum(self, x: np.ndarray) -> np.ndarray:
        """Per vehicle: the max of x over its mission."""
        return np.maximum.reduceat(x, self.starts)[self.of_vehicle]

    def others_mean(self, x: np.ndarray) -> np.ndarray:
        """Per vehicle: the mean of x over the other vehicles of its mission (0 without peers)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.has_peers, (self.total(x) - x) / self.peers, 0.0)


def paper_gain(rho: np.ndarray, grp: Groups) -> np.ndarray:
    """Eq 37 for N agents (companion.rendezvous.paper_gain) from the mission's distances."""
    return rv.paper_gain_of(rho, grp.others_mean(rho), grp.maximum(rho), grp.has_peers, np)


def logn_disagreement(ln_rho: np.ndarray, grp: Groups) -> np.ndarray:
    """logn's disagreement e (companion.rendezvous.logn_disagreement) from the mission's guarded logs; the peers'
    values are this tick's (age 0: no aging)."""
    return rv.logn_disagreement_of(ln_rho, grp.others_mean(ln_rho), grp.has_peers, np)
