"""The companion's phases toward its vehicle, and how each reads in its console log. Pure.

CONNECTING (no heartbeat yet) -> STREAMING (hold setpoints: PX4 wants a stream before OFFBOARD) -> OFFBOARD
(DO_SET_MODE until accepted) -> ARMING -> READY (hold until the mission start) -> FLYING -> ARRIVED (keeps
tracking the converged reference = holding at the goal) -> LANDING -> DONE. INTERRUPTED: the vehicle left
OFFBOARD by someone else's doing (a pilot); the companion keeps streaming but does not fight for it.
LINK_LOST: nothing from the vehicle for `link_timeout_s`; the autopilot's own failsafe is in charge.
"""

from __future__ import annotations

from enum import StrEnum


class Phase(StrEnum):
    """A phase; its value is the name sent on the monitor link ("v1 FLYING") and kept in the logs."""

    CONNECTING = "CONNECTING"
    STREAMING = "STREAMING"
    OFFBOARD = "OFFBOARD"
    ARMING = "ARMING"
    READY = "READY"
    FLYING = "FLYING"
    ARRIVED = "ARRIVED"
    LANDING = "LANDING"
    DONE = "DONE"
    INTERRUPTED = "INTERRUPTED"
    LINK_LOST = "LINK_LOST"

    @property
    def flying(self) -> bool:
        """The rendezvous flight runs (the unicycle reference and K_r are live)."""
        return self in (Phase.FLYING, Phase.ARRIVED)

    @property
    def text(self) -> str:
        """One line for a human."""
        return _TEXT[self]


_TEXT = {
    Phase.CONNECTING: "connecting",
    Phase.STREAMING: "connected: streaming hold setpoints",
    Phase.OFFBOARD: "requesting OFFBOARD",
    Phase.ARMING: "in OFFBOARD: arming",
    Phase.READY: "armed: holding until the mission start",
    Phase.FLYING: "started: flying the rendezvous",
    Phase.ARRIVED: "arrived: holding at the goal",
    Phase.LANDING: "landing",
    Phase.DONE: "landed and disarmed",
    Phase.INTERRUPTED: "interrupted: the vehicle left OFFBOARD (pilot); not fighting for it",
    Phase.LINK_LOST: "vehicle link lost: the autopilot's failsafe is in charge",
}
