"""`panelnav router`: a Zenoh router, what `zenohd` is, from the same Zenoh as
the chain (no `zenohd` comes from PyPI or Debian). Compose's ``router``
profile runs it; a chain across hosts may too. It routes and holds no role."""

from __future__ import annotations

import logging
import threading

from bridge.bus import BusConfig, open_session
from bridge.stop_signals import stop_on_signals

__all__ = ["run_router"]

log = logging.getLogger("panelnav.router")


def run_router(config: BusConfig, stop: threading.Event | None = None) -> int:
    """Route on ``config``'s endpoints (a router: it listens, and links to the
    routers it is told to connect to) until SIGTERM, SIGINT or SIGHUP, or
    until ``stop`` is set."""
    stop = stop or threading.Event()
    with stop_on_signals(stop, "the router"), open_session(config, stop=stop):
        where = ", ".join(config.listen) + (f"; linked to {', '.join(config.connect)}" if config.connect else "")
        log.info("routing on %s", where)
        while not stop.wait(1.0):
            pass
    log.info("stopped")
    return 0
