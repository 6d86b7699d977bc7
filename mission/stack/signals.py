"""Ctrl-C and SIGTERM as a flag: long loops (the launcher's supervision, a replay) stop between steps and clean up."""

from __future__ import annotations

import signal
from collections.abc import Callable
from typing import Any


class StopOnSignal:
    """While inside: SIGINT/SIGTERM set `stopped` (and call `on_stop`) instead of raising; handlers restored on exit."""

    def __init__(self, on_stop: Callable[[], None] | None = None) -> None:
        self.stopped = False
        self._on_stop = on_stop
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopOnSignal:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._on)
        return self

    def _on(self, *_: Any) -> None:
        """The handler: note the request to stop."""
        self.stopped = True
        if self._on_stop is not None:
            self._on_stop()

    def __exit__(self, *_: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
