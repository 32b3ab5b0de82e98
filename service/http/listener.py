"""The service's listening socket, made so that small answers go out at once.

asyncio sets ``TCP_NODELAY`` on the connections a server accepts only when the listening
socket was created with ``IPPROTO_TCP`` as its protocol; one created with protocol 0 leaves
Nagle's algorithm on, and every small HTTP answer then waits for the client's delayed
acknowledgement.
"""

from __future__ import annotations

import socket

__all__ = ["listening_socket"]


def listening_socket(host: str, port: int, *, backlog: int = 128) -> socket.socket:
    """A TCP socket bound to ``(host, port)`` and listening (port 0: a free one).

    Raises:
        OSError: the address cannot be bound (in use, not local, not allowed).
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    listener = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind((host, port))
        # Listening before anyone is told the address: connections queue until accepted.
        listener.listen(backlog)
    except BaseException:
        listener.close()
        raise
    return listener
