"""The UDP side of every shell (simulator, companion, the launcher's relays): the one socket helper and the one
event loop. I/O."""

from __future__ import annotations

import errno
import math
import select
import selectors
import socket
import time
from collections.abc import Callable
from typing import Any

RCVBUF_BYTES = 4 << 20  # datagram bursts are dropped by the kernel with the default buffer (docs/architecture.md)


def bind_udp(host: str = "127.0.0.1", port: int = 0, what: str = "socket", fd: int | None = None) -> socket.socket:
    """A non-blocking UDP socket bound to host:port (or adopted from an inherited `fd`) with a large receive
    buffer; a busy port is one clear line naming what wanted it."""
    if fd is not None:
        sock = socket.socket(fileno=fd)
        sock.setblocking(False)
        return sock
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise SystemExit(f"error: {what}: UDP port {host}:{port} is already in use") from None
        raise SystemExit(f"error: {what}: cannot bind UDP {host}:{port}: {exc.strerror}") from None
    sock.setblocking(False)
    return sock


Handler = Callable[[bytes, Any, float], None]  # (datagram, sender address, now_s)


class UdpLoop:
    """The one event loop of every shell (companion, simulator, peer hub, vehicle-link relay): non-blocking
    sockets + epoll (selectors where there is no epoll), no asyncio (a loopback round trip costs ~30 us this
    way against 75-150 us, docs/architecture.md).

    `run(service)` repeats: `service(now_s)` does the shell's due work (feed its sans-IO core, send what it
    returns) and returns the time it next wants to run; the loop then sleeps in epoll until then (at most
    `max_sleep_s`, so `stop()` from a signal handler or another thread is seen promptly) and hands every
    datagram of every readable socket (at most `burst` per socket per pass, lower `priority` first) to that
    socket's handler. Time is `clock()` (monotonic by default)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, max_sleep_s: float = 0.05,
                 burst: int = 512) -> None:
        self.clock = clock
        self.max_sleep_s = max_sleep_s
        self.burst = burst
        self.running = True
        # epoll straight (Linux), else selectors: one syscall and no key objects per pass (the per-tick hot path)
        self._ep = select.epoll() if hasattr(select, "epoll") else None
        self._sel = selectors.DefaultSelector() if self._ep is None else None
        self._by_fd: dict[int, tuple[int, socket.socket, Handler]] = {}  # fd -> (priority, socket, handler)

    def add(self, sock: socket.socket, handler: Handler, priority: int = 0) -> None:
        """Deliver `sock`'s datagrams to `handler`; sockets with a lower `priority` are drained first."""
        self._by_fd[sock.fileno()] = (priority, sock, handler)
        if self._ep is not None:
            self._ep.register(sock.fileno(), select.EPOLLIN)
        else:
            assert self._sel is not None
            self._sel.register(sock, selectors.EVENT_READ)

    def remove(self, sock: socket.socket) -> None:
        """Stop delivering `sock`'s datagrams (before its owner closes it; the loop serves the others on)."""
        if self._by_fd.pop(sock.fileno(), None) is None:
            return
        if self._ep is not None:
            self._ep.unregister(sock.fileno())
        else:
            assert self._sel is not None
            self._sel.unregister(sock)

    def stop(self, *_: Any) -> None:
        """End `run` at its next pass (safe from a signal handler or another thread)."""
        self.running = False

    def _ready(self, timeout_s: float) -> list[int]:
        """The readable sockets' fds after waiting at most `timeout_s`, lowest priority first."""
        if self._ep is not None:
            # rounded up to the millisecond epoll counts in, as selectors does (no busy loop just before a wake)
            events = self._ep.poll(math.ceil(timeout_s * 1e3) * 1e-3)
            fds = [fd for fd, _ in events]
        else:
            assert self._sel is not None
            fds = [key.fd for key, _ in self._sel.select(timeout_s)]
        if len(fds) > 1:
            fds.sort(key=lambda fd: self._by_fd[fd][0])
        return fds

    def run(self, service: Callable[[float], float], duration_s: float | None = None) -> None:
        """Serve until `stop()` (or for `duration_s` of loop time)."""
        clock, by_fd = self.clock, self._by_fd
        t_end = clock() + duration_s if duration_s else None
        while self.running:
            now = clock()
            if t_end is not None and now >= t_end:
                break
            wake = service(now)
            for fd in self._ready(max(0.0, min(wake - clock(), self.max_sleep_s))):
                entry = by_fd.get(fd)
                if entry is not None:
                    self._drain(entry[1], entry[2])

    def _drain(self, sock: socket.socket, handler: Handler) -> None:
        recv, clock = sock.recvfrom, self.clock
        for _ in range(self.burst):
            try:
                data, addr = recv(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # ICMP errors (a closed peer port) surface here on Linux: never fatal
            handler(data, addr, clock())

    def close(self) -> None:
        """Forget the sockets (their owner closes them)."""
        self._by_fd.clear()
        if self._ep is not None:
            self._ep.close()
        if self._sel is not None:
            self._sel.close()
