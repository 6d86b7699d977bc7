"""Two small pieces of acquiring a vehicle, pure: ordering the vehicle's frames by their 8-bit sequence number, and
one COMMAND_LONG retried until its ACK. The phase machine that uses them is `autopilot.Companion`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class StreamOrder:
    """The vehicle's frames share one 8-bit sequence counter: ~250 telemetry frames lie between two 1 Hz
    heartbeats, so heartbeats alone cannot be ordered modulo 256. Each frame's number is placed in the whole
    stream relative to the newest frame seen (up to 127 ahead, else behind); mode information is taken only from
    a frame newer than the one it last came from. `StreamOrder()` anew after a silence (the counter may have
    wrapped any number of times)."""

    newest: int | None = None  # stream position of the newest vehicle frame
    mode_from: int | None = None  # stream position of the frame our mode information came from

    def position(self, seq: int) -> int:
        """The stream position of a frame with sequence number `seq` (and the newest position, updated)."""
        if self.newest is None:
            self.newest = seq
            return seq
        delta = (seq - self.newest) % 256
        pos = self.newest + delta if delta < 128 else self.newest + delta - 256
        self.newest = max(self.newest, pos)
        return pos

    def newer_mode(self, pos: int) -> bool:
        """True (and remembered) if a frame at stream position `pos` is newer than the one our mode information
        came from."""
        if self.mode_from is None or pos > self.mode_from:
            self.mode_from = pos
            return True
        return False


@dataclass
class PendingCommand:
    """At most one command in flight: sent at once, then again every `retry_s` of wall time until `done()`."""

    retry_s: float
    command: int | None = None
    params: tuple[float, ...] = field(default_factory=tuple)
    next_wall: float = math.inf

    def ask(self, command: int, params: tuple[float, ...]) -> None:
        """Send `command` with `params` at the next `due` (replacing whatever was pending)."""
        self.command, self.params, self.next_wall = command, params, -math.inf

    def done(self) -> None:
        """Nothing pending any more (its ACK came, or the vehicle's state shows it took effect)."""
        self.command, self.next_wall = None, math.inf

    def due(self, now_wall: float) -> tuple[int, tuple[float, ...]] | None:
        """(command, its 7 params) to send now, or None; a send sets the next retry time."""
        if self.command is None or now_wall < self.next_wall:
            return None
        self.next_wall = now_wall + self.retry_s
        return self.command, tuple(self.params) + (0.0,) * (7 - len(self.params))
