"""Endpoint helpers: free loopback ports for tests and launchers (never assume a default port)."""

from __future__ import annotations

import socket

__all__ = ["free_port", "free_endpoint", "LOOPBACK"]

LOOPBACK = "127.0.0.1"


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port on ``host`` that was free a moment ago (bind to port 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_endpoint(host: str = LOOPBACK) -> str:
    """A zenoh TCP endpoint ``tcp/<host>:<free port>``."""
    return f"tcp/{host}:{free_port(host)}"
