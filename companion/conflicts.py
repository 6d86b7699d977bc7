"""Duplicate system ids on the companion's two links (vehicle and peers), for its event log and its start
refusal. Pure.

Who holds which id on a link is `companion.link.claims` (each link's `SystemClaims`); this reads them: each new
conflict (a second system using a held id) and each transient sender (a burst from an address that never got the
id: forged frames) becomes one line of the event log, once. Before the flight has started, any conflict refuses
the start (the shell exits 2); after it, conflicts are logged and counted, the owner kept.
"""

from __future__ import annotations

from companion.link.claims import SystemClaims


class ConflictLog:
    """What of `claims` (one per link) has been logged already."""

    def __init__(self, *claims: SystemClaims) -> None:
        self.claims = claims
        self.logged = [(0, 0)] * len(claims)  # (conflicts, transients) logged, per link

    def new_lines(self) -> list[str]:
        """The event lines of every conflict and transient sender since the last call, link by link."""
        lines = []
        for i, claims in enumerate(self.claims):
            conflicts, transients = self.logged[i]
            if conflicts == len(claims.conflicts) and transients == len(claims.transients):
                continue  # nothing new (the common case: read on every poll)
            lines += [f"duplicate system id: {line}" for line in claims.conflicts[conflicts:]]
            lines += [f"transient sender: {line}" for line in claims.transients[transients:]]
            self.logged[i] = (len(claims.conflicts), len(claims.transients))
        return lines

    def first_conflict(self) -> str | None:
        """The first conflict on any link (the vehicle's first), None if there is none."""
        return next((line for claims in self.claims for line in claims.conflicts), None)
