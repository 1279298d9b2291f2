"""The bus: Zenoh sessions from configuration, typed publishers and
subscribers that count what they reject.

Topology (the embedded default, and every chain unless told otherwise): a
star. The bus host — the simulated vehicle, or the MAVLink bridge — is a
Zenoh *router* listening on exactly the endpoint it is given
(``tcp/127.0.0.1:<port>`` by default); every other process is a Zenoh
*client* that opens no listening socket at all and connects to the host
only. Multicast scouting and gossip are off everywhere, so a chain never
discovers, meshes with or accepts peers it was not pointed at, and it works
on a host whose only interface is loopback. Going beyond one host is an
explicit ``--listen`` / ``--connect`` (or ``--secure``, which adds TLS and
access rules to the same star). ``mode="peer"`` is Zenoh's own mesh, for
users who ask for it by name.

Reliability: commands, guidance and events are published reliable with
congestion control BLOCK (never silently dropped); state and detections use
DROP, since only the freshest matters.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import zenoh

from bridge.messages import Message, MessageError, decode, encode
from bridge.params import Params

log = logging.getLogger("panelnav.bus")

DEFAULT_PORT = 7447
LOOPBACK = "127.0.0.1"
OPEN_ATTEMPT_MS = 1000
"""A client's one attempt to reach its host; `open_session` retries it."""

Mode = Literal["auto", "router", "client", "peer"]


class BusOpenError(RuntimeError):
    """The session cannot be opened: the endpoint is taken, malformed, or the
    host never answered. The message says which and what to do."""


def loopback(port: int) -> str:
    """The embedded default endpoint."""
    return f"tcp/{LOOPBACK}:{port}"


class BusParams(Params, frozen=True):
    """The ``bus`` section of a scenario (every process of the chain reads it)."""

    lease_s: Annotated[float, msgspec.Meta(
        ge=0.5, le=60.0, description="a silent (hung) process's liveliness ends after this, wall time "
                                     "(Zenoh's own default is 10 s)")] = 2.0


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus."""

    mode: Mode = "auto"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    lease_ms: int = 2000
    secure_dir: str | None = None  # mutual TLS with the certificates of `panelnav certs` (bridge.security)
    role: str = "recorder"  # whose certificate, with secure_dir

    def __post_init__(self) -> None:
        if self.mode == "client" and self.listen:
            raise BusOpenError(f"a Zenoh client opens no listening socket: drop --listen {self.listen[0]} "
                               "or choose --mode router")
        if self.zenoh_mode == "client" and not self.connect:
            raise BusOpenError("a Zenoh client needs an endpoint to connect to (--connect or --port)")

    @classmethod
    def embedded_listener(cls, port: int = DEFAULT_PORT) -> BusConfig:
        """The bus host of a loopback chain: a router on 127.0.0.1:port only."""
        return cls(listen=(loopback(port),))

    @classmethod
    def embedded_connector(cls, port: int = DEFAULT_PORT) -> BusConfig:
        """Any other process of a loopback chain: a client of 127.0.0.1:port, no socket of its own."""
        return cls(connect=(loopback(port),))

    @property
    def zenoh_mode(self) -> str:
        """``auto``: a router where the process listens (the bus host), a client elsewhere."""
        if self.mode == "auto" or (self.mode == "peer" and self.secure_dir):  # TLS keeps the star
            return "router" if self.listen else "client"
        return self.mode

    def zenoh_config(self) -> zenoh.Config:
        conf = zenoh.Config()
        mode = self.zenoh_mode
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(False))
        # gossip would hand out every locator a process has (all interfaces):
        # only Zenoh's own peer mesh, asked for by name, keeps it
        conf.insert_json5("scouting/gossip/enabled", json.dumps(mode == "peer" and not self.secure_dir))
        listen = list(self.listen) or ([f"tcp/{LOOPBACK}:0"] if mode == "peer" else [])
        conf.insert_json5("listen/endpoints", json.dumps(listen))  # never Zenoh's "every interface" default
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.connect:
            # re-connect quickly to a restarted host; a client's first attempt is bounded
            # and `open_session` repeats it, so a host that starts later is found
            conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 200}))
            conf.insert_json5("connect/timeout_ms", json.dumps(OPEN_ATTEMPT_MS if mode == "client" else -1))
            conf.insert_json5("connect/exit_on_failure", json.dumps(mode == "client"))
        conf.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        if self.secure_dir:
            self._secure(conf)
        return conf


    def _secure(self, conf: zenoh.Config) -> None:
        """TLS on every endpoint (tcp/ becomes tls/) of the same star: the
        listening host is the router, so everything crosses it, and it
        enforces the access rules."""
        from bridge.security import access_control, tls_settings

        def tls(endpoints: tuple[str, ...]) -> list[str]:
            return [("tls/" + e[4:]) if e.startswith("tcp/") else e for e in endpoints]

        if self.listen:  # the bus host routes for everyone (it is the one place the rules apply)
            conf.insert_json5("listen/endpoints", json.dumps(tls(self.listen)))
            conf.insert_json5("access_control", json.dumps(access_control()))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(tls(self.connect)))
        conf.insert_json5("transport/link/tls", json.dumps(tls_settings(self.secure_dir, self.role)))


def open_session(config: BusConfig, wait_s: float = 60.0, stop: threading.Event | None = None) -> zenoh.Session:
    """Open a Zenoh session (use it as a context manager: ``with open_session(c) as s``).

    A client waits up to ``wait_s`` (or until ``stop`` is set) for its host,
    one bounded attempt at a time, so processes may start in any order. A
    listener that cannot bind (another chain holds the port) fails at once.
    Every failure is a `BusOpenError` that says what to do."""
    conf = config.zenoh_config()
    client = config.zenoh_mode == "client"
    deadline = time.monotonic() + wait_s
    announced = False
    while True:
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            text = str(exc)
            if "Address already in use" in text:
                endpoint = next((e for e in config.listen if e.rsplit(":", 1)[-1] in text), ", ".join(config.listen))
                raise BusOpenError(f"cannot listen on {endpoint}: the address is in use (another chain holds "
                                   "this port?); pick another with --port or --listen") from None
            if not client or "Unable to connect" not in text:
                raise BusOpenError(f"cannot open the bus ({config.zenoh_mode} "
                                   f"{', '.join(config.listen or config.connect)}): {text.split(' at /')[0]}") from None
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                raise BusOpenError(f"no bus host answered on {', '.join(config.connect)} within {wait_s:.0f} s "
                                   "(is the vehicle or the bridge running there?)") from None
            if not announced:
                log.info("waiting for the bus host on %s", ", ".join(config.connect))
                announced = True
            if stop is not None:
                stop.wait(0.1)
            else:
                time.sleep(0.1)


class BusClosedError(RuntimeError):
    """A publish on a session that is closing (a process on its way out)."""


class Publisher:
    """Publishes messages on one key; ``reliable`` selects BLOCK over DROP."""

    def __init__(self, session: zenoh.Session, key: str, reliable: bool) -> None:
        self.key = key
        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT,
        )
        self.sent = 0

    def publish(self, message: Message) -> None:
        payload = encode(message)
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise BusClosedError(f"{self.key}: {exc}") from None
        self.sent += 1

    def undeclare(self) -> None:
        self._pub.undeclare()


class Subscriber:
    """Decodes every sample on ``key`` as ``kind`` and hands valid ones to
    ``handler``; rejects are counted and logged, never raised. ``remote_only``:
    not what this very session publishes on the key (a process that also
    publishes there already knows its own messages)."""

    def __init__(self, session: zenoh.Session, key: str, kind: type, handler: Callable[[Message], None],
                 vehicle: str | None = None, remote_only: bool = False) -> None:
        self.key = key
        self.kind = kind
        self.vehicle = vehicle
        self.received = 0
        self.rejected = 0
        self.last_reject = ""
        self._handler = handler
        self._lock = threading.Lock()
        origin = zenoh.Locality.REMOTE if remote_only else None
        self._sub = session.declare_subscriber(key, self._on_sample, allowed_origin=origin)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            message = decode(sample.payload.to_bytes(), self.kind)
            if self.vehicle is not None and message.vehicle != self.vehicle:
                raise MessageError(f"vehicle {message.vehicle!r} on {self.vehicle!r}'s key")
        except MessageError as exc:
            with self._lock:
                self.rejected += 1
                self.last_reject = exc.reason
            log.warning("rejected on %s: %s", self.key, exc.reason)
            return
        with self._lock:
            self.received += 1
        try:
            self._handler(message)
        except BusClosedError as exc:  # a reply after shutdown began: nothing to tell
            log.debug("dropped during shutdown: %s", exc)
        except Exception:  # a handler bug must not kill the subscriber thread; it is logged with its trace
            log.exception("handler for %s failed", self.key)

    def undeclare(self) -> None:
        self._sub.undeclare()
