"""Where a lockstep tick's wall time goes: perf_counter stamps the shells take per control tick, only when asked.

`RENDEZVOUS_TICK_PROFILE=DIR` in a shell's environment (bench/run.py sets it) makes the simulator and every
companion stamp each tick's events (keyed by the tick's vehicle time in ms) and write them to
`DIR/tickprof_<role>.json` when they close. Unset, the shells hold `None` and pay one `if` per event. I/O.
perf_counter is CLOCK_MONOTONIC on Linux, one clock for every process of the machine, so stamps of different
processes subtract.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

PROFILE_ENV = "RENDEZVOUS_TICK_PROFILE"
now = time.perf_counter


class TickStamps:
    """First stamp per (event, tick ms); dumped as {event: {tick_ms: seconds}}."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.events: dict[str, dict[int, float]] = {}

    def mark(self, event: str, tick_ms: int, t: float | None = None) -> None:
        """Stamp `event` of tick `tick_ms` (now, or at `t`) unless it was stamped already."""
        d = self.events.setdefault(event, {})
        if tick_ms not in d:
            d[tick_ms] = now() if t is None else t

    def dump(self) -> None:
        """Write the stamps (best effort: a profile must never break a shutdown)."""
        try:
            self.path.write_text(json.dumps(self.events))
        except OSError:
            pass


def from_env(role: str) -> TickStamps | None:
    """The stamps of this process (`role`: sitl, companion_v1, ...) when profiling is asked for, else None."""
    d = os.environ.get(PROFILE_ENV)
    return TickStamps(Path(d) / f"tickprof_{role}.json") if d else None
