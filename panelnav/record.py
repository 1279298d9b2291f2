"""Recording the bus to MCAP (which Foxglove opens) and reading it back.

Every message of a vehicle (``panelnav/<vehicle>/**``) is written as JSON on a
channel named by its key, with the message type's JSON Schema (from msgspec,
in the subset Foxglove reads: `panelnav.foxglove_scene.json_schema`)
registered once, so Foxglove shows typed fields. Log time is the wall clock
at reception; publish time is the message's vehicle time ``t``.

`record` finishes its file on SIGTERM, SIGINT and SIGHUP alike. A file that
was not finished (its recorder killed with SIGKILL, a power cut) has no
summary or footer; `read_mcap_columns` then reads it front to back and keeps
every message up to the cut, and says so.
"""

from __future__ import annotations

import collections
import json
import logging
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer

from bridge.bus import BusConfig, BusOpenError, open_session
from bridge.keys import Keys
from bridge.messages import Message, MessageError, decode
from bridge.stop_signals import stop_on_signals
from panelnav.errors import UserError
from panelnav.foxglove_scene import CHANNELS, FlightScene, encode, json_schema, schema_bytes, viz_topic

log = logging.getLogger(__name__)

CHUNK_BYTES = 128 * 1024
"""MCAP chunk size (mcap's default is 1 MiB: some 30 s of a flight's bus traffic)."""


class McapRecorder:
    """Thread-safe MCAP writer for bus messages.

    The Zenoh callback only queues the payload with its arrival time; a
    writer thread decodes and writes. A recorder that decoded in the callback
    fell behind under load, its link's queue filled at the publisher, and
    state (sent with congestion control DROP) was dropped for it.
    """

    scene: FlightScene | None = None
    """Set before the first sample: the live view's Foxglove channels
    (`panelnav.foxglove_scene`) are then written beside the bus's."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("wb")
        except OSError as exc:
            raise UserError(f"cannot write recording {self.path}: {exc.strerror}") from None
        # small chunks: a recorder killed outright (SIGKILL) loses only its open chunk, a few seconds of flight
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES)
        self._writer.start(profile="", library="panelnav")
        self._schemas: dict[type, int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self.written = 0
        self.rejected = 0
        self._queue: collections.deque[tuple[str, bytes, int]] = collections.deque()
        self._ready = threading.Event()
        self._closing = False
        self._worker = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._worker.start()

    def write(self, key: str, message: Message, wall_ns: int | None = None) -> None:
        kind = type(message)
        with self._lock:
            schema_id = self._schemas.get(kind)
            if schema_id is None:
                schema = json.dumps(json_schema(kind)).encode()  # msgspec's, in the subset Foxglove reads
                schema_id = self._schemas[kind] = self._writer.register_schema(kind.__name__, "jsonschema", schema)
            channel_id = self._channels.get(key)
            if channel_id is None:
                channel_id = self._channels[key] = self._writer.register_channel(key, "json", schema_id)
            self._writer.add_message(channel_id, wall_ns or time.time_ns(), msgspec.json.encode(message),
                                     int(message.t * 1e9), sequence=message.seq)
            self.written += 1

    def on_sample(self, sample: zenoh.Sample) -> None:
        """A Zenoh callback: queue the payload (decoded, validated and written
        by the writer thread; rejects are counted, not written)."""
        self._queue.append((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        self._ready.set()

    def _drain(self) -> None:
        while True:
            self._ready.wait(0.2)
            self._ready.clear()
            while self._queue:
                key, payload, wall_ns = self._queue.popleft()
                try:
                    message = decode(payload)
                except MessageError:
                    with self._lock:
                        self.rejected += 1
                    continue
                self.write(key, message, wall_ns)
                if self.scene is not None:
                    try:
                        self._write_scene(message, wall_ns)
                    except Exception:  # a fault of the view must never cost the bus's recording
                        logging.getLogger("panelnav.record").exception("Foxglove scene not recorded for %s", key)
            if self._closing:
                return

    def _write_scene(self, message: Message, wall_ns: int) -> None:
        """What `scene` makes of ``message``: Foxglove's well-known types as
        JSON, so `read_mcap_columns` reads the file as it always did."""
        assert self.scene is not None
        for name, data in self.scene.feed(message, wall_ns):
            topic = viz_topic(self.scene.vehicle, name)
            with self._lock:
                channel_id = self._channels.get(topic)
                if channel_id is None:
                    schema_id = self._writer.register_schema(CHANNELS[name].schema_name, "jsonschema",
                                                             schema_bytes(name))
                    channel_id = self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
                self._writer.add_message(channel_id, wall_ns, encode(data),
                                         int(message.t * 1e9))

    def close(self) -> None:
        self._closing = True
        self._ready.set()
        self._worker.join(30.0)
        with self._lock:
            self._writer.finish()
            self._file.close()


def record(out: str | Path, vehicle: str, bus: BusConfig, duration_s: float | None = None,
           stop: threading.Event | None = None, scene: FlightScene | None = None) -> dict[str, Any]:
    """Record until ``duration_s`` of wall time passes, ``stop`` is set or a stop signal arrives
    (with ``scene``: the Foxglove view's channels too)."""
    recorder = McapRecorder(out)
    recorder.scene = scene
    stop = stop or threading.Event()
    deadline = None if duration_s is None else time.monotonic() + duration_s
    try:
        with stop_on_signals(stop, "the recording"):
            try:
                session = open_session(bus, stop=stop)
            except BusOpenError:
                if not stop.is_set():
                    raise
                session = None  # stopped before the bus host answered: an empty, finished file
            if session is not None:
                with session:
                    sub = session.declare_subscriber(Keys(vehicle).everything, recorder.on_sample)
                    log.info("started: recording vehicle %s (bus %s) to %s", vehicle,
                             ", ".join(bus.connect or bus.listen), recorder.path)
                    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                        stop.wait(0.1)
                    sub.undeclare()
    finally:
        recorder.close()
        log.info("stopped: %s finished, %d messages (%d rejected)", recorder.path, recorder.written,
                 recorder.rejected)
    return {"out": str(recorder.path), "messages": recorder.written, "rejected": recorder.rejected}


def iter_recording(path: str | Path, notes: list[str] | None = None) -> Iterator[tuple[str, bytes]]:
    """(topic, data) of every message in log-time order; an unfinished file is
    read front to back up to its cut, and ``notes`` gets one line saying so."""
    with Path(path).open("rb") as fh:
        try:
            messages = [(m.log_time, c.topic, m.data) for _, c, m in make_reader(fh).iter_messages()]
        except (McapError, EOFError, ValueError, struct.error):
            fh.seek(0)
            messages = []
            try:
                for _, c, m in NonSeekingReader(fh, record_size_limit=1 << 28).iter_messages(log_time_order=False):
                    messages.append((m.log_time, c.topic, m.data))
            except (McapError, EOFError, ValueError, struct.error):
                pass  # the cut: everything before it is kept
            if notes is not None:
                notes.append(f"{path} was not finished (its recorder was killed?): read the {len(messages)} "
                             "messages written before the cut")
    messages.sort(key=lambda entry: entry[0])
    for _, topic, data in messages:
        yield topic, data


def read_mcap_columns(path: str | Path, notes: list[str] | None = None) -> dict[str, np.ndarray]:
    """The flight-log columns `panelnav plot` needs, rebuilt from a recording's
    state, guidance and command channels (an unfinished recording up to its
    cut, with a line in ``notes``)."""
    states: list[dict[str, Any]] = []
    latest: dict[str, dict[str, Any]] = {}
    rows: list[dict[str, float]] = []
    try:
        for topic, raw in iter_recording(path, notes):
            topic = topic.rsplit("/", 1)[-1]
            data = json.loads(raw)
            if topic in ("guidance", "command"):
                latest[topic] = data
            elif topic == "state":
                states.append(data)
                g = latest.get("guidance")
                if g is not None:
                    rows.append({
                        "t_s": data["t"], "east_m": data["position_m"][0], "north_m": data["position_m"][1],
                        "up_m": data["position_m"][2], "heading_deg": np.degrees(data["heading_rad"]),
                        "airspeed_mps": data["airspeed_mps"], "vrate_mps": data["vrate_mps"],
                        "ref_heading_deg": np.degrees(g["heading_rad"]), "ref_vrate_mps": g["vrate_mps"]})
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"cannot read recording {path}: {exc}") from None
    if not rows:
        raise UserError(f"recording {path} holds no state with guidance to plot"
                        + (" (it was not finished: cut before any)" if notes else ""))
    return {key: np.array([r[key] for r in rows], dtype=float) for key in rows[0]}
