"""The recorder's Foxglove hook (panelnav.record.McapRecorder.scene), without
processes: the view's channels land beside the bus's with their well-known
schema names, `panelnav plot`'s reader still reads the file, and a fault in
the scene never costs the bus's recording."""

from __future__ import annotations

import json
import logging
import math
from types import SimpleNamespace

from mcap.reader import make_reader

from bridge.geodesy import LocalFrame
from bridge.messages import Guidance, Message, State, encode
from panelnav.foxglove_scene import FlightScene
from panelnav.record import McapRecorder, read_mcap_columns


def sample(key: str, message: Message) -> SimpleNamespace:
    """What the recorder reads of a Zenoh sample."""
    payload = encode(message)
    return SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda: payload))


def flight(n: int) -> list[tuple[str, Message]]:
    out: list[tuple[str, Message]] = []
    for k in range(n):
        t = k * 0.1
        out.append(("panelnav/uav1/guidance", Guidance(vehicle="uav1", seq=k, t=t, heading_rad=math.pi,
                                                       vrate_mps=0.0, airspeed_mps=22.0)))
        out.append(("panelnav/uav1/state", State(vehicle="uav1", seq=k, t=t, position_m=[0.0, -2.2 * k, 180.0],
                                                 velocity_mps=[0.0, -22.0, 0.0], heading_rad=math.pi,
                                                 airspeed_mps=22.0, vrate_mps=0.0)))
    return out


def test_the_scene_is_recorded_beside_the_bus_and_the_file_still_plots(tmp_path):
    recorder = McapRecorder(tmp_path / "r.mcap")
    recorder.scene = FlightScene("uav1", LocalFrame(39.0917, -8.9606, 40.0))
    for key, message in flight(30):
        recorder.on_sample(sample(key, message))  # type: ignore[arg-type]
    recorder.close()
    assert recorder.written == 60
    with (tmp_path / "r.mcap").open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        scene_updates = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["panelnav/uav1/viz/scene"])]
    assert names["panelnav/uav1/viz/scene"] == "foxglove.SceneUpdate"
    assert names["panelnav/uav1/viz/tf"] == "foxglove.FrameTransform"
    assert names["panelnav/uav1/state"] == "State"
    assert len(scene_updates) >= 6 and all("entities" in u for u in scene_updates)  # 2.9 s at one per 0.5 s
    assert len(read_mcap_columns(tmp_path / "r.mcap")["t_s"]) == 30


class BrokenScene:
    vehicle = "uav1"

    def feed(self, message: Message, stamp_ns: int) -> list:
        raise RuntimeError("a bug in the view")


def test_a_fault_in_the_scene_never_costs_the_bus_recording(tmp_path, caplog):
    recorder = McapRecorder(tmp_path / "r.mcap")
    recorder.scene = BrokenScene()  # type: ignore[assignment]
    with caplog.at_level(logging.ERROR, logger="panelnav.record"):
        for key, message in flight(5):
            recorder.on_sample(sample(key, message))  # type: ignore[arg-type]
        recorder.close()
    assert recorder.written == 10
    assert len(read_mcap_columns(tmp_path / "r.mcap")["t_s"]) == 5
    assert "Foxglove scene not recorded" in caplog.text
