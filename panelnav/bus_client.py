"""Asking a running chain: the ground station's and the MAVLink bridge's
queryables, from a short-lived bus client (the CLI's `gs` and `bridge` verbs)."""

from __future__ import annotations

import json
import time
from typing import Any

import zenoh

from bridge.bus import BusConfig, open_session
from bridge.keys import Keys
from panelnav.errors import UserError
from panelnav.supervisor import port_open

__all__ = ["bridge_request", "gs_request", "pilot_client"]

def gs_request(verb: str, args: dict[str, Any], vehicle: str, port: int, timeout_s: float = 3.0,
               connect: str | None = None, secure: str | None = None, role: str = "pilot") -> dict[str, Any]:
    """Ask the running ground station; a clear UserError when nobody answers.
    On a secured bus the CLI is the "pilot" identity (the takeover verbs are
    refused to every other)."""
    return _query(Keys(vehicle).gs(verb), args, port, timeout_s, connect, "ground station", vehicle, secure, role)


def bridge_request(verb: str, vehicle: str, port: int, timeout_s: float = 3.0,
                   connect: str | None = None, secure: str | None = None) -> dict[str, Any]:
    """Ask the running MAVLink bridge (status, engage)."""
    return _query(Keys(vehicle).bridge(verb), {}, port, timeout_s, connect, "MAVLink bridge", vehicle, secure,
                  "pilot")


def pilot_client(port: int, connect: str | None = None, secure: str | None = None,
                 role: str = "pilot") -> BusConfig:
    """The bus configuration of a short-lived CLI client (the `gs` and `bridge`
    verbs, `gs watch`); a clear UserError when no chain listens on the default
    endpoint. A client talks through the host it connects to and links to no
    other process, so a hung one (SIGSTOP) cannot hold up its closing."""
    endpoint = connect or f"tcp/127.0.0.1:{port}"
    if not connect and not port_open(port):
        raise UserError(f"no chain is running: nothing listens on {endpoint} (start one with `panelnav up`)")
    return BusConfig(mode="client", connect=(endpoint,), secure_dir=secure, role=role)


def _query(key: str, args: dict[str, Any], port: int, timeout_s: float, connect: str | None, who: str,
           vehicle: str, secure: str | None = None, role: str = "pilot") -> dict[str, Any]:
    config = pilot_client(port, connect, secure, role)
    endpoint = config.connect[0]
    try:
        with open_session(config, wait_s=timeout_s) as session:  # a host that never answers: within the timeout
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                replies = list(session.get(key, payload=json.dumps(args).encode(),
                                           timeout=min(1.0, max(0.1, deadline - time.monotonic()))))
                for reply in replies:
                    if reply.ok is not None:
                        return json.loads(reply.ok.payload.to_bytes())
                time.sleep(0.1)
    except zenoh.ZError as exc:
        raise UserError(f"bus error talking to the {who} on {endpoint}: {exc}") from None
    raise UserError(f"no {who} answered for vehicle {vehicle!r} on {endpoint} within {timeout_s:.0f} s")
