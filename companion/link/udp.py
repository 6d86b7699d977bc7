"""The one UDP socket helper both shells (simulator, companion) and the launcher's relays use."""

from __future__ import annotations

import errno
import socket

RCVBUF_BYTES = 4 << 20  # datagram bursts are dropped by the kernel with the default buffer (design.md)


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
