"""The in-memory network: the other implementation of the shells' UDP loop, for batch runs and tests. Pure.

Endpoints are names; `send(src, dst, data, now_s)` hands the datagram to `dst`'s handler at once (the order
of calls is the order of delivery, so a run is reproducible), or, on an impaired edge, through that edge's
seeded `Impairer` on whatever clock the caller passes (simulation time in batch: a 100 ms delay is 100 ms of
simulated time). `deliver_due(now_s)` hands over what the impaired edges release. A handler may send in turn.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

from mission.net.impair import Impairer, Impairment

Handler = Callable[[bytes, Hashable], None]  # (datagram, sender endpoint)


class MemoryNet:
    """Named endpoints and the edges between them."""

    def __init__(self) -> None:
        self._handlers: dict[Hashable, Handler] = {}
        self._edges: dict[tuple[Hashable, Hashable], Impairer] = {}

    def attach(self, name: Hashable, handler: Handler) -> None:
        """An endpoint: `handler(data, src)` receives what is sent to `name`."""
        self._handlers[name] = handler

    def impair(self, src: Hashable, dst: Hashable, spec: Impairment, stream: int) -> None:
        """Datagrams from `src` to `dst` go through a seeded impairment (`stream` picks its random sequence)."""
        self._edges[(src, dst)] = Impairer(spec, stream)

    def send(self, src: Hashable, dst: Hashable, data: bytes, now_s: float) -> None:
        if self._edges:  # (the per-tick hot path of batch runs: no lookup at all on an unimpaired network)
            edge = self._edges.get((src, dst))
            if edge is not None:
                edge.submit(data, now_s)
                return
        handler = self._handlers.get(dst)
        if handler is not None:  # an endpoint that is gone (a dead companion) receives nothing
            handler(data, src)

    def deliver_due(self, now_s: float) -> None:
        """Hand over every impaired datagram due by `now_s`, edge by edge in the order the edges were made."""
        for (src, dst), edge in self._edges.items():
            for data in edge.due(now_s):
                self._deliver(src, dst, data)

    def _deliver(self, src: Hashable, dst: Hashable, data: bytes) -> None:
        handler = self._handlers.get(dst)
        if handler is not None:
            handler(data, src)

    def detach(self, name: Hashable) -> None:
        """The endpoint is gone: what is sent to it from now on is lost."""
        self._handlers.pop(name, None)
