"""The live Foxglove view (`panelnav up --view`, `panelnav view`) as a Foxglove
client sees it: a WebSocket client on 127.0.0.1 follows the protocol
(serverInfo, advertise → subscribe → binary message frames) during a short
flight and decodes the scene at least once a second; the flight's recording
declares Foxglove's well-known schema names and still plots.

Every process is started here and stopped by PID in a finally; every wait is
bounded by a deadline on a condition."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed, InvalidHandshake
from websockets.sync.client import ClientConnection, connect

from panelnav.chain import stop_process
from panelnav.record import read_mcap_columns
from tests.conftest import SCENARIOS
from tests.netutil import free_port
from tests.test_bus_isolation import sockets_of

PAPER_1 = str(SCENARIOS / "paper-1.yaml")
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
"""What a Foxglove client offers: the SDK's server speaks ``foxglove.sdk.v1``
(the protocol once named ``foxglove.websocket.v1``)."""
MESSAGE_DATA = 0x01  # server → client binary opcode: subscription id u32, log time u64, payload


def children_of(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` (from /proc), to stop them by PID if `up` does not."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def kill_by_pid(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def connect_when_up(port: int, proc: subprocess.Popen, timeout_s: float) -> ClientConnection:
    """The first WebSocket connection the view accepts, within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:  # it has exited: its stderr, if piped, is complete
            why = proc.stderr.read() if proc.stderr is not None else ""
            raise AssertionError(f"exited ({proc.returncode}) before the view served: {why[-2000:]}")
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, proxy=None, open_timeout=2.0,
                           max_size=None)
        except (OSError, InvalidHandshake, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def subscribe(ws: ClientConnection, topics: dict[str, int], timeout_s: float) -> dict[int, dict]:
    """Read control messages until every topic is advertised; subscribe to each
    with the given subscription id; return the advertised channels by subscription id."""
    deadline = time.monotonic() + timeout_s
    info = json.loads(ws.recv(timeout=timeout_s))
    assert info["op"] == "serverInfo"
    channels: dict[str, dict] = {}
    while not set(topics) <= set(channels):
        frame = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        if isinstance(frame, str):
            message = json.loads(frame)
            if message["op"] == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": sid, "channelId": channels[topic]["id"]} for topic, sid in topics.items()]}))
    return {sid: channels[topic] for topic, sid in topics.items()}


@pytest.mark.slow
def test_up_with_view_serves_the_scene_live_and_records_it_with_well_known_schemas(tmp_path):
    zenoh_port, view_port = free_port(), free_port()
    out = tmp_path / "up"
    cmd = [sys.executable, "-m", "panelnav.cli", "up", PAPER_1, "--speedup", "10", "--port", str(zenoh_port),
           "--view", "--foxglove-port", str(view_port), "--out", str(out)]
    log = (tmp_path / "up.log").open("w")
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    chain_pids: set[int] = set()
    try:
        ws = connect_when_up(view_port, proc, 120.0)
        chain_pids.update(children_of(proc.pid))
        with ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            scene_topic, tf_topic = "panelnav/uav1/viz/scene", "panelnav/uav1/viz/tf"
            channels = subscribe(ws, {scene_topic: 1, tf_topic: 2, "panelnav/uav1/viz/references": 3}, 60.0)
            assert channels[1]["schemaName"] == "foxglove.SceneUpdate" and channels[1]["encoding"] == "json"
            assert channels[2]["schemaName"] == "foxglove.FrameTransform"
            assert json.loads(channels[1]["schema"])["title"] == "foxglove.SceneUpdate"
            scene_times: list[float] = []
            ids: set[str] = set()
            transforms = 0
            deadline = time.monotonic() + 120.0  # the first scene comes once the planner answers (cold caches)
            while time.monotonic() < deadline and (not scene_times or scene_times[-1] - scene_times[0] < 5.0):
                try:
                    frame = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
                except (ConnectionClosed, TimeoutError):
                    break
                if not isinstance(frame, bytes):
                    continue
                opcode, sid, log_ns = struct.unpack_from("<BIQ", frame)
                assert opcode == MESSAGE_DATA and log_ns > 0
                payload = json.loads(frame[13:])
                if sid == 1:
                    scene_times.append(time.monotonic())
                    ids |= {e["id"] for e in payload["entities"]}
                elif sid == 2:
                    assert payload["child_frame_id"] == "aircraft"
                    transforms += 1
        chain_pids.update(children_of(proc.pid))
        assert scene_times, "no scene message arrived"
        span = scene_times[-1] - scene_times[0]
        assert span >= 5.0, f"the scene stopped after {span:.1f} s"
        gaps = [b - a for a, b in itertools.pairwise(scene_times)]
        assert max(gaps) < 1.0 and len(scene_times) >= span  # at least one a second, never a second without
        assert {"aircraft", "path", "true/0", "true/3", "goal/0", "flow"} <= ids and transforms > 0
        proc.wait(300)
        assert proc.returncode == 0, (tmp_path / "up.log").read_text()[-2000:]
    finally:
        stop_process(proc)
        kill_by_pid(sorted(pid for pid in chain_pids if pid != proc.pid))
        log.close()

    from mcap.reader import make_reader

    with (out / "flight.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    by_topic = {c.topic: (c.message_encoding, summary.schemas[c.schema_id]) for c in summary.channels.values()}
    expected = {"viz/scene": "foxglove.SceneUpdate", "viz/tf": "foxglove.FrameTransform",
                "viz/path": "foxglove.PosesInFrame", "viz/fix": "foxglove.LocationFix", "viz/log": "foxglove.Log",
                "viz/references": "panelnav.References"}
    for suffix, schema_name in expected.items():
        encoding, schema = by_topic[f"panelnav/uav1/{suffix}"]
        assert (encoding, schema.name, schema.encoding) == ("json", schema_name, "jsonschema")
        assert json.loads(schema.data)["type"] == "object"
    counts = summary.statistics.channel_message_counts
    scene_id = next(i for i, c in summary.channels.items() if c.topic == "panelnav/uav1/viz/scene")
    assert counts[scene_id] > 100  # 0.5 s of vehicle time apart over a flight of about 170 s
    columns = read_mcap_columns(out / "flight.mcap")  # `panelnav plot` reads the same file
    assert len(columns["t_s"]) > 100


@pytest.mark.slow
def test_view_alone_forwards_the_bus_and_record_with_a_scenario_writes_the_scene(tmp_path):
    """`panelnav view` against a running chain serves the bus's own messages
    beside the scene and stops cleanly on SIGTERM; `panelnav record
    --scenario` writes the view's channels with their well-known schemas."""
    from panelnav.chain import ChainProcesses

    zenoh_port = free_port()
    # Real time: the flight lasts 150 s, so the vehicle still publishes states
    # however long a loaded machine takes to start the chain and the view (at x2
    # a slow start once left only the view's own scene refreshes to see).
    chain = ChainProcesses(PAPER_1, "uav1", zenoh_port, speedup=1.0, seed=None)
    view = None
    try:
        chain.start_all(timeout_s=60.0)
        view_port = free_port()  # chosen after the chain's own connections took their ephemeral ports
        view = subprocess.Popen([sys.executable, "-m", "panelnav.cli", "view", "--scenario", PAPER_1,
                                 "--port", str(zenoh_port), "--foxglove-port", str(view_port)],
                                stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
        with connect_when_up(view_port, view, 60.0) as ws:
            subscribe(ws, {"panelnav/uav1/state": 1, "panelnav/uav1/viz/fix": 2}, 60.0)
            seen: dict[int, dict] = {}
            deadline = time.monotonic() + 30.0
            while len(seen) < 2 and time.monotonic() < deadline:
                frame = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
                if isinstance(frame, bytes):
                    _, sid, _ = struct.unpack_from("<BIQ", frame)
                    seen[sid] = json.loads(frame[13:])
        assert set(seen) == {1, 2}, f"frames seen within 30 s on subscriptions {sorted(seen)}; exited: {chain.dead()}"
        assert seen[1]["type"] == "state" and len(seen[1]["position_m"]) == 3  # the bus message, as JSON
        held = sockets_of(view.pid)  # loopback only: it listens on its Foxglove port and nowhere else
        assert held and all(s[2].is_loopback for s in held), held
        assert [(s[2].compressed, s[3]) for s in held if s[1] == "LISTEN"] == [("127.0.0.1", view_port)]
        assert 38.9 < seen[2]["latitude"] < 39.2 and -9.1 < seen[2]["longitude"] < -8.8  # about paper-1's home

        out = tmp_path / "rec.mcap"
        rec = subprocess.run([sys.executable, "-m", "panelnav.cli", "record", "--out", str(out), "--duration", "4",
                              "--port", str(zenoh_port), "--scenario", PAPER_1],
                             capture_output=True, text=True, timeout=120)
        assert rec.returncode == 0, rec.stderr

        view.send_signal(signal.SIGTERM)
        _, stderr = view.communicate(timeout=20)
        assert view.returncode == 0, stderr
        assert f"ws://127.0.0.1:{view_port}" in stderr
    finally:
        if view is not None:
            stop_process(view)
            if view.stderr is not None:
                view.stderr.close()
        chain.stop_all()

    from mcap.reader import make_reader

    with out.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert names["panelnav/uav1/viz/scene"] == "foxglove.SceneUpdate"
    assert names["panelnav/uav1/viz/fix"] == "foxglove.LocationFix"
    assert names["panelnav/uav1/state"] == "State"
    assert len(read_mcap_columns(out)["t_s"]) > 10
