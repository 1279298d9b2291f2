"""`panelnav view`: the flight live in Foxglove, over the Foxglove SDK's WebSocket server.

A bus client like the recorder (it subscribes, never publishes, and joins
with the recorder's identity on a secured bus): every message of the vehicle
is forwarded on a JSON channel named by its key (as `panelnav record` writes
it), and `panelnav.foxglove_scene` turns them into Foxglove's well-known
messages (the 3D scene, the aircraft's frame, its path, its position on the
map, the events as a log, the references as numbers). A recording of `up`
holds the very same channels, so one layout (configs/foxglove/) opens both.

The server listens on 127.0.0.1 only (a flight's data is not for the
network: reach it from elsewhere through an SSH tunnel). The SDK speaks the
Foxglove WebSocket protocol under the subprotocol ``foxglove.sdk.v1``.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import msgspec

from bridge.bus import LOOPBACK, BusConfig
from bridge.geodesy import DEFAULT_HOME, LocalFrame
from bridge.messages import MessageError, decode
from bridge.service import Service
from panelnav.errors import UserError
from panelnav.foxglove_scene import (
    CHANNELS,
    FlightScene,
    Viz,
    encode,
    json_schema,
    scene_for_scenario,
    schema_bytes,
    viz_topic,
)

if TYPE_CHECKING:
    import foxglove
    import zenoh

__all__ = ["DEFAULT_FOXGLOVE_PORT", "ViewService", "run_view", "view_command"]

log = logging.getLogger("panelnav.view")

DEFAULT_FOXGLOVE_PORT = 8765
"""Foxglove's own default for a WebSocket data source."""
REFRESH_S = 0.5
"""Wall time after which the scene is sent again though vehicle time has not moved."""


class ViewService(Service):
    """Bus → Foxglove WebSocket server, for one vehicle.

    The Zenoh callback only queues the payload (as the recorder's does: a
    subscriber that works in the callback falls behind under load and state,
    sent with DROP, is lost for it); `tick` decodes, converts and logs."""

    role = "recorder"

    def __init__(self, bus: BusConfig, vehicle: str, scene: FlightScene, foxglove_port: int) -> None:
        super().__init__(bus, vehicle)
        self.scene = scene
        self.foxglove_port = foxglove_port
        self.received = 0
        self.rejected = 0
        self._queue: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self._ready = threading.Event()
        self._server: Any = None
        self._context: foxglove.Context | None = None
        self._viz: dict[str, foxglove.Channel] = {}
        self._bus_channels: dict[str, foxglove.Channel] = {}
        self._sub: zenoh.Subscriber | None = None
        self._last_scene = -math.inf

    def start_server(self) -> int:
        """Open the WebSocket server (before the bus, so a taken port fails at
        once); returns the port it listens on (``foxglove_port`` 0: any free one)."""
        import foxglove

        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=f"panelnav {self.vehicle}", host=LOOPBACK,
                                                 port=self.foxglove_port, context=self._context)
        except RuntimeError as exc:
            raise UserError(f"cannot serve Foxglove on {LOOPBACK}:{self.foxglove_port}: {exc} "
                            "(pick another with --foxglove-port)") from None
        for name, spec in CHANNELS.items():
            schema = foxglove.Schema(name=spec.schema_name, encoding="jsonschema", data=schema_bytes(name))
            self._viz[name] = foxglove.Channel(viz_topic(self.vehicle, name), schema=schema, message_encoding="json",
                                               context=self._context)
        return int(self._server.port)

    def run(self, max_wall_s: float | None = None) -> int:
        port = self.start_server() if self._server is None else self._server.port
        print(f"panelnav view: Foxglove on ws://{LOOPBACK}:{port} (vehicle {self.vehicle}; open it in the "
              "Foxglove app with the layout configs/foxglove/panelnav-layout.json)", file=sys.stderr, flush=True)
        try:
            return super().run(max_wall_s)
        finally:
            self._server.stop()

    def setup(self, session: zenoh.Session) -> None:
        self._sub = session.declare_subscriber(self.keys.everything, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.append((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        self._ready.set()

    def tick(self) -> bool:
        self._ready.wait(0.1)
        self._ready.clear()
        while self._queue:
            key, payload, wall_ns = self._queue.popleft()
            try:
                message = decode(payload)
                if message.vehicle != self.vehicle:
                    raise MessageError(f"vehicle {message.vehicle!r} on {self.vehicle!r}'s key")
            except MessageError as exc:
                self.rejected += 1
                log.debug("rejected on %s: %s", key, exc.reason)
                continue
            self.received += 1
            try:
                self._forward(key, message, wall_ns)
                self._log(self.scene.feed(message, wall_ns), wall_ns)
            except Exception:  # one message the view cannot show must not end the view
                log.exception("cannot show %s", key)
        if time.monotonic() - self._last_scene > REFRESH_S:  # vehicle time stands still: the scene all the same
            self._log(self.scene.refresh(time.time_ns()), time.time_ns())
        return not self.stopping.is_set()

    def _log(self, outputs: list[tuple[str, Viz]], wall_ns: int) -> None:
        for name, data in outputs:
            if name == "scene":
                self._last_scene = time.monotonic()
            channel = self._viz[name]
            if channel.has_sinks():  # nobody subscribed: skip the encoding
                channel.log(encode(data), log_time=wall_ns)

    def _forward(self, key: str, message: Any, wall_ns: int) -> None:
        """The bus message itself on a JSON channel named by its key (as the recording has it)."""
        import foxglove

        channel = self._bus_channels.get(key)
        if channel is None:
            kind = type(message)
            schema = foxglove.Schema(name=kind.__name__, encoding="jsonschema",
                                     data=json.dumps(json_schema(kind)).encode())
            channel = self._bus_channels[key] = foxglove.Channel(key, schema=schema, message_encoding="json",
                                                                 context=self._context)
        if channel.has_sinks():
            channel.log(msgspec.json.encode(message), log_time=wall_ns)

    def teardown(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()


def run_view(scenario_path: str | None, vehicle: str, port: int, foxglove_port: int, bus: BusConfig | None = None,
             home: str | None = None) -> int:
    """`panelnav view`: the scenario gives the map's home, the true obstacles
    and the wingspan; without one (a real aircraft behind the bridge) only
    what the bus says is drawn, on ``home`` (default: SITL's)."""
    from panelnav.processes import scenario_bus
    from panelnav.scenario import load_scenario

    if not 0 <= foxglove_port <= 65535:
        raise UserError(f"--foxglove-port must be in 0..65535, got {foxglove_port}")
    sc = load_scenario(scenario_path) if scenario_path else None
    try:
        frame = LocalFrame.parse(home) if home else None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if sc is not None:
        scene = scene_for_scenario(sc, vehicle)
        if frame is not None:
            scene.home = frame
    else:
        scene = FlightScene(vehicle, frame or LocalFrame(*DEFAULT_HOME))
    return ViewService(scenario_bus(sc, bus, "recorder", port), vehicle, scene, foxglove_port).run()


def view_command(scenario_path: str, vehicle: str, port: int, foxglove_port: int,
                 secure: str | None = None) -> list[str]:
    """The `panelnav view` command line `up --view` starts beside the chain."""
    return [sys.executable, "-m", "panelnav.cli", "view", "--scenario", scenario_path, "--vehicle", vehicle,
            "--port", str(port), "--foxglove-port", str(foxglove_port), *(["--secure", secure] if secure else [])]
