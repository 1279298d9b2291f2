"""The bus: Zenoh sessions from configuration, typed publishers and
subscribers that count what they reject.

The embedded default needs no router: one process listens on
``tcp/127.0.0.1:<port>``, the others connect to it, multicast scouting is
off. A config file (Zenoh's JSON5) can be given, and targeted overrides are
inserted on top, as zenoh-python's examples do.

Reliability: commands, guidance and events are published reliable with
congestion control BLOCK (never silently dropped); state and detections use
DROP, since only the freshest matters.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from bridge.messages import Message, MessageError, decode, encode

log = logging.getLogger("panelnav.bus")

DEFAULT_PORT = 7447


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus."""

    mode: Literal["peer", "client"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    lease_ms: int = 2000
    config_file: str | None = None
    overrides: dict[str, str] = field(default_factory=dict)
    secure_dir: str | None = None  # mutual TLS with the certificates of `panelnav certs` (bridge.security)
    role: str = "recorder"  # whose certificate, with secure_dir

    @classmethod
    def embedded_listener(cls, port: int = DEFAULT_PORT) -> BusConfig:
        return cls(listen=(f"tcp/127.0.0.1:{port}",))

    @classmethod
    def embedded_connector(cls, port: int = DEFAULT_PORT) -> BusConfig:
        return cls(connect=(f"tcp/127.0.0.1:{port}",))

    def zenoh_config(self) -> zenoh.Config:
        if self.config_file:
            if not Path(self.config_file).exists():
                raise FileNotFoundError(f"zenoh config file {self.config_file} does not exist")
            conf = zenoh.Config.from_file(self.config_file)
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            # re-connect quickly to a restarted listener
            conf.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 200}))
        conf.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        if self.secure_dir:
            self._secure(conf)
        for key, value in self.overrides.items():
            conf.insert_json5(key, value)
        return conf


    def _secure(self, conf: zenoh.Config) -> None:
        """TLS on every endpoint (tcp/ becomes tls/); the listening host is a
        router and everyone else its client, so everything crosses the host,
        and the host enforces the access rules."""
        from bridge.security import access_control, tls_settings

        def tls(endpoints: tuple[str, ...]) -> list[str]:
            return [("tls/" + e[4:]) if e.startswith("tcp/") else e for e in endpoints]

        if self.listen:  # the bus host routes for everyone (it is the one place the rules apply)
            conf.insert_json5("mode", json.dumps("router"))
            conf.insert_json5("listen/endpoints", json.dumps(tls(self.listen)))
            conf.insert_json5("access_control", json.dumps(access_control()))
        else:  # the others are its clients: no peer-to-peer links around it
            conf.insert_json5("mode", json.dumps("client"))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(tls(self.connect)))
        conf.insert_json5("transport/link/tls", json.dumps(tls_settings(self.secure_dir, self.role)))
        conf.insert_json5("scouting/gossip/enabled", "false")


def open_session(config: BusConfig) -> zenoh.Session:
    """Open a Zenoh session (use it as a context manager: ``with open_session(c) as s``)."""
    return zenoh.open(config.zenoh_config())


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
    ``handler``; rejects are counted and logged, never raised."""

    def __init__(self, session: zenoh.Session, key: str, kind: type, handler: Callable[[Message], None],
                 vehicle: str | None = None) -> None:
        self.key = key
        self.kind = kind
        self.vehicle = vehicle
        self.received = 0
        self.rejected = 0
        self.last_reject = ""
        self._handler = handler
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on_sample)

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
