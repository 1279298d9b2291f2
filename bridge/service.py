"""The lifecycle every process shares (as DUNE's Task base class does):
open the session, hold a liveliness token for the role, set up, loop until
SIGINT/SIGTERM or the work is done, tear down. Subclasses implement `setup`
and `tick`; every wait in `tick` is bounded."""

from __future__ import annotations

import logging
import signal
import threading
import time

import zenoh

from bridge.bus import BusConfig, open_session
from bridge.keys import Keys

log = logging.getLogger("panelnav.service")


class Service:
    role = "service"

    def __init__(self, bus: BusConfig, vehicle: str) -> None:
        self.bus = bus
        self.keys = Keys(vehicle)
        self.vehicle = vehicle
        self.stopping = threading.Event()
        self.session: zenoh.Session | None = None

    def setup(self, session: zenoh.Session) -> None:
        """Declare publishers, subscribers and queryables."""

    def tick(self) -> bool:
        """One bounded slice of work; return False when finished."""
        return not self.stopping.wait(0.1)

    def teardown(self) -> None:
        """Release what `setup` declared (the session closes after this)."""

    def stop(self, *_: object) -> None:
        self.stopping.set()

    def run(self, max_wall_s: float | None = None) -> int:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self.stop)
            signal.signal(signal.SIGTERM, self.stop)
        deadline = None if max_wall_s is None else time.monotonic() + max_wall_s
        with open_session(self.bus, stop=self.stopping) as session:
            self.session = session
            token = session.liveliness().declare_token(self.keys.alive(self.role))
            self.setup(session)
            try:
                while not self.stopping.is_set() and (deadline is None or time.monotonic() < deadline):
                    if not self.tick():
                        break
            finally:
                self.teardown()
                token.undeclare()
        return 0
