"""How each role of the chain joins the bus (the topology is `bridge.bus`'s).

Embedded default (no external router): the vehicle (or the bridge) hosts the
bus on tcp/127.0.0.1:PORT, the planner, the ground station, `up` and the CLI
are its clients.
"""

from __future__ import annotations

import dataclasses

from bridge.bus import BusConfig, BusOpenError, loopback
from panelnav.errors import UserError

__all__ = ["HOST_ROLES", "bus_for"]

HOST_ROLES = ("vehicle", "bridge")
"""Who hosts the bus by default: the process that owns the aircraft's state."""


def bus_for(role: str, port: int, connect: str | None = None, listen: str | None = None,
            mode: str = "auto", secure: str | None = None) -> BusConfig:
    """How ``role`` joins the bus (see `bridge.bus` for the topology).

    Embedded default: the vehicle or the bridge is the host, a router on
    tcp/127.0.0.1:port only; every other role is its client (no socket of
    its own). ``listen`` / ``connect`` replace the default endpoints
    (containers, several hosts, an external router); a host given only
    ``connect`` becomes a client of that endpoint. ``secure`` (a `panelnav
    certs` folder): mutual TLS as ``role``, and the access rules at the host."""
    listen, connect = listen or None, connect or None  # compose passes "" for "not set"
    if listen is None and connect is None:
        if role in HOST_ROLES and mode != "client":
            listen = loopback(port)
        else:
            connect = loopback(port)
    try:
        config = BusConfig(mode=mode, connect=(connect,) if connect else (),  # type: ignore[arg-type]
                           listen=(listen,) if listen else ())
    except BusOpenError as exc:
        raise UserError(str(exc)) from None
    return dataclasses.replace(config, secure_dir=secure, role=role) if secure else config
