"""What "arrived" means, in one place: for the companion's phase, the launcher's and batch's stop rule, and the
metrics. Pure.

A UAV has arrived at radius R at the first sample, at or after the mission start, whose horizontal distance to
the goal is below R; its arrival time is that crossing linearly interpolated between the 50 Hz samples (without
interpolation the sampling alone would add 10-20 ms of error). A run stops `TAIL_MS` after the last arrival,
so the logs show every UAV settled past the smallest radius. Sample times are vehicle-clock milliseconds
(integers, as on the wire), so the stop rule is exact.
"""

from __future__ import annotations

from collections.abc import Sequence

TAIL_MS = 500


def within(rho_m: float, radius_m: float) -> bool:
    """A distance sample inside the radius."""
    return rho_m < radius_m


def first_crossing(t_s: Sequence[float], rho_m: Sequence[float], radius_m: float, t_from_s: float) -> float | None:
    """First time at or after `t_from_s` where rho drops below `radius_m`, linearly interpolated; None if never."""
    prev_t = prev_r = None
    for t, r in zip(t_s, rho_m):
        if t < t_from_s:
            continue
        if within(r, radius_m):
            if prev_t is None or prev_r is None:
                return t
            return prev_t + (prev_r - radius_m) / (prev_r - r) * (t - prev_t)
        prev_t, prev_r = t, r
    return None


class ArrivalWatch:
    """The stop rule of a run: which UAVs are inside the smallest radius since the start, and whether every one
    that still flies has been for `TAIL_MS`."""

    def __init__(self, start_ms: int, radius_m: float) -> None:
        self.start_ms = start_ms
        self.radius_m = radius_m
        self.arrived_ms: dict[int, int] = {}

    def sample(self, vehicle_id: int, t_ms: int, rho_m: float) -> None:
        if vehicle_id not in self.arrived_ms and t_ms >= self.start_ms and within(rho_m, self.radius_m):
            self.arrived_ms[vehicle_id] = t_ms

    def done(self, flying: set[int], now_ms: int) -> bool:
        """Every UAV in `flying` (non-empty) arrived, the last at least TAIL_MS before `now_ms`."""
        return (bool(flying) and flying <= set(self.arrived_ms)
                and now_ms >= max(self.arrived_ms[i] for i in flying) + TAIL_MS)
