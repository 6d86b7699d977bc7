"""How the companion's own flight goes, pure: its distance to the goal, the radii it crossed, its arrival, and
which peers it hears.

The distance rho is measured from each position sample (horizontal, to the goal) and, with a pole set
([gains] rho_filter_pole), filtered: the filtered value is what K_r uses and the peers get. Each radius of the
mission (and the arrival radius) is reported once, at its first crossing, largest first; the UAV arrives at the
first flight tick inside the arrival radius (`arrival.within`, the rule the launcher, batch and the metrics
share). A peer whose distance goes stale leaves the gain ("lost"), and one that is fresh again comes "back":
both are events for the console log, and notes for the monitor link that the progress line and the metrics
read. Vehicle time comes in as arguments; nothing here encodes a frame.
"""

from __future__ import annotations

import math

from companion.arrival import within
from companion.control.filters import RhoFilter, filter_rho
from companion.peers import PeerTable

PEER_LOST_NAME, PEER_BACK_NAME = b"peer_lost", b"peer_back"  # monitor link: a peer's distance went stale / back
Events = list[tuple[float, str]]  # the companion's event log: (vehicle time [s], text)


class Progress:
    """Our distance to the goal, the radii still to report, the arrival, the peers heard at the last tick."""

    def __init__(self, goal_xy_m: tuple[float, float], rho_filter_pole_radps: float,
                 report_radii_m: tuple[float, ...], arrival_radius_m: float) -> None:
        self.goal_xy_m = goal_xy_m
        self.pole_radps = rho_filter_pole_radps  # the distance filter's double pole; 0: off, rho as measured
        self.report_radii_m = report_radii_m
        self.arrival_radius_m = arrival_radius_m
        self.rho_m = math.nan  # our distance to the goal: as measured, or filtered
        self.rho_filter = RhoFilter()
        self.radii_left = self._all_radii()
        self.arrived_ms: int | None = None
        self.peers_heard: set[int] = set()  # peers with a fresh distance at the last control tick

    def _all_radii(self) -> list[float]:
        """The radii still to be reported, largest first."""
        return sorted(set(self.report_radii_m) | {self.arrival_radius_m}, reverse=True)

    def restart(self) -> None:
        """The vehicle restarted: its clock, and so the mission, start over."""
        self.arrived_ms = None
        self.rho_filter = RhoFilter()
        self.radii_left = self._all_radii()

    def measure(self, pos_m: tuple[float, float, float], stamp_ms: int) -> float:
        """rho of a position sample stamped `stamp_ms` (filtered when the pole is set)."""
        gx, gy = self.goal_xy_m
        self.rho_m = math.hypot(pos_m[0] - gx, pos_m[1] - gy)
        if self.pole_radps > 0.0:  # what K_r uses and the peers get: the filtered distance
            self.rho_filter = filter_rho(self.rho_filter, self.rho_m, stamp_ms, self.pole_radps)
            self.rho_m = self.rho_filter.rho_m
        return self.rho_m

    @property
    def rho_log_rate(self) -> float | None:
        """d ln(rho)/dt from the filter (the logn law's dK_r/dt), None with the filter off."""
        return self.rho_filter.log_rate if self.pole_radps > 0.0 else None

    def crossed(self, now_ms: int, start_ms: int, events: Events) -> None:
        """The radii rho crossed first at this flight tick, as events."""
        while self.radii_left and within(self.rho_m, self.radii_left[0]):
            r = self.radii_left.pop(0)
            events.append((now_ms / 1000.0, f"within {r:g} m of the goal, "
                           f"{(now_ms - start_ms) / 1000.0:.2f} s after the start"))

    def arrives(self, now_ms: int) -> bool:
        """True (and the arrival time kept) when rho is inside the arrival radius at this tick."""
        if within(self.rho_m, self.arrival_radius_m):
            self.arrived_ms = now_ms
            return True
        return False

    def landing_due(self, now_ms: int, land_after_s: float | None) -> bool:
        """`land_after_s` have passed since the arrival (None: hold forever)."""
        return (land_after_s is not None and self.arrived_ms is not None
                and now_ms - self.arrived_ms >= land_after_s * 1000)

    def peers(self, now_ms: int, table: PeerTable, utc_ms: int, started: bool,
              events: Events) -> list[tuple[bytes, int]]:
        """The peers with a fresh distance at this tick (stamped `now_ms`, UTC `utc_ms`): events when one goes
        stale (lost: it leaves the gain) or becomes fresh again; returns the monitor link's notes (name, peer id),
        in order (a peer first heard before the start is no note)."""
        heard = set(table.fresh(utc_ms))
        timeout_s = table.timeout_ms / 1000.0
        notes = []
        for i in sorted(self.peers_heard - heard):
            events.append((now_ms / 1000.0, f"peer {i} lost (no distance for {timeout_s:g} s)"))
            notes.append((PEER_LOST_NAME, i))
        for i in sorted(heard - self.peers_heard):
            events.append((now_ms / 1000.0, f"peer {i} back" if started else f"peer {i} heard"))
            if started:
                notes.append((PEER_BACK_NAME, i))
        self.peers_heard = heard
        return notes
