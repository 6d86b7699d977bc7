"""Several companions in one process (`rendezvous companion-host`, `run --companions-per-process K`). I/O shell.

Each hosted companion is still its own `Companion` core and `CompanionApp` (its sockets, tlogs, signing clock,
monitor stream and ports): what it sends and logs is what it would as a process of its own. What they share is
the process and its one `UdpLoop`: one epoll wait per pass for all of them, so K companions cost one wake-up
where they cost K (on a 2-core machine at N = 50 the N + 1 processes' wake-ups and cold caches were most of a
companion's CPU, docs/performance.md).

A pass serves only the apps that are due: a datagram came in for it, its core's next wake has come, or it was
last served `max_idle_s` ago (what the loop's bounded sleep gives a companion process of its own).
"""

from __future__ import annotations

import gc
import signal
from collections.abc import Callable
from typing import Any

from companion.app import CompanionApp
from companion.link.udp import UdpLoop


class CompanionHost:
    """Serves every hosted `CompanionApp` from one shared `UdpLoop` until stopped or until none is left."""

    def __init__(self, loop: UdpLoop, on_refused: Callable[[CompanionApp], None] | None = None) -> None:
        self.loop = loop
        self.apps: list[CompanionApp] = []  # every app, served or done
        self._active: list[CompanionApp] = []
        self._wake_s: dict[int, float] = {}  # id(app) -> the wall time its core wants to run next
        self._served_s: dict[int, float] = {}
        self.max_idle_s = loop.max_sleep_s
        self.on_refused = on_refused  # told at once when an app refuses to start (a duplicate system id)

    def add(self, app: CompanionApp) -> None:
        """Host `app` (built with `loop=self.loop`)."""
        if app.loop is not self.loop:
            raise ValueError("a hosted CompanionApp must be built on the host's loop")
        self.apps.append(app)
        self._active.append(app)

    def stop(self, *_: Any) -> None:
        """Stop every hosted app at the next pass (safe from a signal handler)."""
        self.loop.stop()

    @property
    def refused(self) -> list[CompanionApp]:
        return [a for a in self.apps if a.refused]

    def run(self) -> None:
        """Serve until `stop()` or until every app has refused; then close every app (tlogs flushed, closed)."""
        gc.freeze()  # as CompanionApp.run: start-up's objects out of the cyclic collector's passes
        try:
            if self._active:
                self.loop.run(self._service)
        finally:
            for app in self._active:
                app.close()
            self._active = []

    def _service(self, now_s: float) -> float:
        """Serve each due app; a refused one is taken off the loop (the others fly on); the earliest next wake."""
        wake_s = now_s + self.max_idle_s
        done = []
        for app in self._active:
            key = id(app)
            if app.pending or now_s >= self._wake_s.get(key, now_s) \
                    or now_s - self._served_s.get(key, now_s - self.max_idle_s) >= self.max_idle_s:
                self._wake_s[key] = app._service(now_s)
                self._served_s[key] = now_s
                if app.refused:
                    done.append(app)
                    continue
            wake_s = min(wake_s, self._wake_s[key])
        for app in done:
            self._active.remove(app)
            app.close()
            if self.on_refused:
                self.on_refused(app)
        if not self._active:
            self.loop.stop()
        return wake_s


def install_signals(host: CompanionHost) -> None:
    signal.signal(signal.SIGINT, host.stop)
    signal.signal(signal.SIGTERM, host.stop)
