"""Listening sockets of a process, for the tests that check the viewer binds where it should."""

from __future__ import annotations

import psutil


def listening_sockets(pid: int) -> list[tuple[str, int]]:
    """``(address, port)`` of every socket process ``pid`` listens on."""
    return [
        (c.laddr.ip, c.laddr.port)
        for c in psutil.Process(pid).net_connections(kind="inet")
        if c.status == psutil.CONN_LISTEN
    ]


def port_is_listening(port: int) -> bool:
    """Whether any local process listens on ``port``."""
    return any(c.laddr.port == port and c.status == psutil.CONN_LISTEN for c in psutil.net_connections(kind="inet"))
