"""The lifecycle every process shares (as DUNE's Task base class does):
open the session, prepare (work to finish before any message is taken),
freeze the start-up heap out of the garbage collector's passes
(`freeze_startup_heap`), hold a liveliness token for the role, set up, loop
until a stop signal (SIGTERM, SIGINT, SIGHUP: `bridge.stop_signals`) or the
work is done, tear down. Subclasses implement `setup` and `tick`; every wait in
`tick` is bounded.

It also logs, for every process alike, the facts a user reading its stderr
needs: started (role, vehicle, endpoints), each peer of the vehicle that comes
up or goes away (liveliness), and the shutdown with its reason."""

from __future__ import annotations

import gc
import logging
import threading
import time

import zenoh

from bridge.bus import BusConfig, BusOpenError, open_session
from bridge.keys import Keys
from bridge.messages import Event
from bridge.stop_signals import signal_name, stop_on_signals

EVENT_LOG_LEVELS = {"info": logging.INFO, "warning": logging.WARNING, "alarm": logging.ERROR}
"""An event's level as a log level: an alarm is what a user must not miss."""


def freeze_startup_heap() -> int:
    """Put everything start-up made (imports, compiled kernels, a planner's
    warm-up) out of the cyclic garbage collector's reach; returns how many
    objects. Why: a full collection visits every tracked object, the
    interpreter held meanwhile, and a planner holds 120,000 after its warm-up:
    37 ms a collection (measured), a stall in the answer to whatever state
    arrives then; after this, 0.02 ms. Frozen objects are still freed when
    their last reference goes; only a cycle among them would never be."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class Service:
    role = "service"

    def __init__(self, bus: BusConfig, vehicle: str) -> None:
        self.bus = bus
        self.keys = Keys(vehicle)
        self.vehicle = vehicle
        self.stopping = threading.Event()
        self.session: zenoh.Session | None = None
        self.log = logging.getLogger(type(self).__module__)  # the subclass's module: planner.service, ...

    def prepare(self) -> None:
        """Work to finish before the first message is taken (the planner's warm-up)."""

    def setup(self, session: zenoh.Session) -> None:
        """Declare publishers, subscribers and queryables."""

    def tick(self) -> bool:
        """One bounded slice of work; return False when finished."""
        return not self.stopping.wait(0.1)

    def teardown(self) -> None:
        """Release what `setup` declared (the session closes after this)."""

    def stop(self, *_: object) -> None:
        self.stopping.set()

    def log_event(self, event: Event) -> None:
        """One log line for an event this process publishes (mode changes, alarms, refusals)."""
        self.log.log(EVENT_LOG_LEVELS.get(event.level, logging.INFO), "%s%s: %s (t %.1f s)",
                     "ALARM " if event.level == "alarm" else "", event.kind, event.detail, event.t)

    def describe(self) -> str:
        """What the start-up line adds for this role (a subclass's settings)."""
        return ""

    def endpoints(self) -> str:
        bus = self.bus
        where = (f"listening on {', '.join(bus.listen)}" if bus.listen else "") + (
            f"{' and ' if bus.listen else ''}connecting to {', '.join(bus.connect)}" if bus.connect else "")
        return f"{bus.zenoh_mode} {where}".strip() + (" (TLS)" if bus.secure_dir else "")

    def _on_peer(self, sample: zenoh.Sample) -> None:
        role = str(sample.key_expr).rsplit("/", 1)[-1]
        if role != self.role:
            if sample.kind == zenoh.SampleKind.PUT:
                self.log.info("peer up: %s", role)
            else:
                self.log.warning("peer lost: %s", role)

    def run(self, max_wall_s: float | None = None) -> int:
        with stop_on_signals(self.stopping) as received:
            try:
                session = open_session(self.bus, stop=self.stopping)
            except BusOpenError:
                if not self.stopping.is_set():
                    raise
                self.log.info("stopped: role %s (%s before the bus host answered)", self.role,
                              signal_name(received[0]) if received else "stop requested")
                return 0
            with session:
                reason = self._serve(session, max_wall_s, received)
            # said while the handler still holds: a second stop signal (seen once in CI, 2 ms after the
            # first, when `up` was killed) must not turn the clean stop into an interrupted one
            self.log.info("stopped: role %s (%s)", self.role, reason)
        return 0

    def _serve(self, session: zenoh.Session, max_wall_s: float | None, received: list[int]) -> str:
        """Prepare, freeze the start-up heap, token, setup, the loop, teardown; returns why it ended."""
        deadline = None if max_wall_s is None else time.monotonic() + max_wall_s
        reason = "done"
        self.session = session
        self.prepare()
        frozen = freeze_startup_heap()  # before anything is subscribed: no message waits for the collection
        token = session.liveliness().declare_token(self.keys.alive(self.role))
        peers = session.liveliness().declare_subscriber(self.keys.alive_all, self._on_peer, history=True)
        self.setup(session)
        extra = self.describe()
        self.log.info("started: role %s, vehicle %s, bus %s%s", self.role, self.vehicle, self.endpoints(),
                      f"; {extra}" if extra else "")
        self.log.debug("%d start-up objects frozen out of the garbage collector's passes", frozen)
        try:
            while not self.stopping.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    reason = "wall-time limit"
                    break
                if not self.tick():
                    break
        finally:
            if received:
                reason = signal_name(received[0])
            elif self.stopping.is_set() and reason == "done":
                reason = "stop requested"
            self.teardown()
            peers.undeclare()
            token.undeclare()
        return reason
