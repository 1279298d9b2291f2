"""`panelnav health`: is a process of the chain up and on the bus? The
container image's healthcheck.

A service is healthy when its liveliness token (``<vehicle>/alive/<role>``)
answers a query made through the endpoint the service itself uses: where it
listens (0.0.0.0 asked on 127.0.0.1) or where it connects. A router is
healthy when a client session opens on it."""

from __future__ import annotations

import time

from bridge.bus import BusConfig, BusOpenError, loopback, open_session
from bridge.keys import ROLES, Keys

__all__ = ["check_health", "health_endpoint"]


def health_endpoint(listen: str | None, connect: str | None, port: int) -> str:
    """Where to ask: the process's own listening endpoint if it has one (a
    wildcard address asked on loopback), else the one it connects to; the
    embedded default (a bus host listens on 127.0.0.1:port) otherwise."""
    if listen:
        proto, _, rest = listen.partition("/")
        host, _, p = rest.rpartition(":")
        return f"{proto}/{'127.0.0.1' if host in ('0.0.0.0', '[::]', '') else host}:{p}"
    if connect:
        return connect
    return loopback(port)


def check_health(role: str, vehicle: str, endpoint: str, timeout_s: float = 5.0,
                 secure: str | None = None) -> tuple[bool, str]:
    """(healthy, one line that says why)."""
    deadline = time.monotonic() + timeout_s
    identity = role if role in ROLES else "recorder"
    config = BusConfig(mode="client", connect=(endpoint,), secure_dir=secure, role=identity)
    try:
        with open_session(config, wait_s=timeout_s) as session:
            if role not in ROLES:
                return True, f"{role}: a session opens on {endpoint}"
            key = Keys(vehicle).alive(role)
            while True:
                left = deadline - time.monotonic()
                replies = list(session.liveliness().get(key, timeout=max(0.1, min(1.0, left))))
                if any(r.ok is not None for r in replies):
                    return True, f"{role} of {vehicle} is on the bus at {endpoint}"
                if time.monotonic() >= deadline:
                    return False, f"no liveliness token {key} on {endpoint} within {timeout_s:g} s"
    except BusOpenError as exc:
        return False, f"{role}: {exc}"
