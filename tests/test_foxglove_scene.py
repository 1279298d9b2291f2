"""The Foxglove conversions (panelnav.foxglove_scene): every message they make
is valid against its channel's JSON Schema (made from panelnav.foxglove_types),
and the geometry (frames, attitudes, boxes, the map position) is the flight's.
That our types are Foxglove's is checked against the Foxglove SDK's own
messages (test_every_kind_emitted_builds_the_sdks_own_message_field_for_field)."""

from __future__ import annotations

import json
import math

import jsonschema
import pytest

from bridge.geodesy import LocalFrame
from bridge.messages import BoxSpec, Command, Event, Guidance, KnownBoxes, State
from panelnav import foxglove_types as fx
from panelnav.foxglove_scene import (
    CHANNELS,
    FlightScene,
    box_entity,
    encode,
    frame_transform,
    location_fix,
    quaternion,
    references,
    scene_for_scenario,
    schema_bytes,
    viz_topic,
)
from panelnav.scenario import load_scenario
from planner.obstacles import Box
from tests.conftest import SCENARIOS

HOME = LocalFrame(39.0917, -8.9606, 40.0)
NS = 1_700_000_000_123_456_789


def state(t: float, position=(0.0, 0.0, 180.0), heading_deg: float = 180.0, vz: float = 0.0,
          bank_rad: float = 0.0) -> State:
    psi = math.radians(heading_deg)
    return State(vehicle="uav1", seq=int(t * 10), t=t, position_m=list(position),
                 velocity_mps=[22.0 * math.sin(psi), 22.0 * math.cos(psi), vz], heading_rad=psi % (2 * math.pi),
                 airspeed_mps=22.0, vrate_mps=vz, bank_rad=bank_rad)


def rotate(q: dict, v: tuple[float, float, float]) -> tuple[float, float, float]:
    """v rotated by the unit quaternion q."""
    w, x, y, z = q["w"], q["x"], q["y"], q["z"]
    r = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    return tuple(sum(r[i][j] * v[j] for j in range(3)) for i in range(3))  # type: ignore[return-value]


def js(message: object) -> dict:
    """A channel's message as the JSON it is sent as."""
    return json.loads(encode(message))


def validate(name: str, message: object) -> dict:
    """The message as sent, checked against its channel's schema; returned as JSON."""
    data = js(message)
    jsonschema.validate(data, json.loads(schema_bytes(name)))
    json.dumps(data, allow_nan=False)  # what goes on the wire is strict JSON
    return data


def test_every_channel_declares_a_well_known_schema_name_and_a_json_schema():
    assert {c.schema_name for c in CHANNELS.values()} >= {
        "foxglove.SceneUpdate", "foxglove.FrameTransform", "foxglove.PosesInFrame", "foxglove.LocationFix",
        "foxglove.Log"}
    for name, spec in CHANNELS.items():
        schema = json.loads(schema_bytes(name))
        assert schema["type"] == "object"
        assert schema["title"] == spec.schema_name  # titled with the well-known name
    assert viz_topic("uav7", "scene") == "panelnav/uav7/viz/scene"


def test_the_aircraft_frame_points_its_nose_along_the_heading_and_its_wing_down_in_a_right_bank():
    tf = validate("tf", frame_transform(state(1.0, (10.0, -20.0, 150.0), heading_deg=90.0,
                                           bank_rad=math.radians(30)), NS))
    assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "aircraft"
    assert (tf["translation"]["x"], tf["translation"]["y"], tf["translation"]["z"]) == (10.0, -20.0, 150.0)
    nose = rotate(tf["rotation"], (1.0, 0.0, 0.0))
    assert nose == pytest.approx((1.0, 0.0, 0.0), abs=1e-9)  # heading 90°: East
    left_wing = rotate(tf["rotation"], (0.0, 1.0, 0.0))
    assert left_wing[2] == pytest.approx(math.sin(math.radians(30)))  # left wing up = right wing down
    assert tf["timestamp"] == {"sec": NS // 10**9, "nsec": NS % 10**9}


def test_climbing_pitches_the_nose_up_by_the_flight_path_angle():
    tf = js(frame_transform(state(1.0, heading_deg=0.0, vz=22.0), NS))
    nose = rotate(tf["rotation"], (1.0, 0.0, 0.0))
    assert nose == pytest.approx((0.0, math.sqrt(0.5), math.sqrt(0.5)), abs=1e-9)  # North and up at 45°


def test_the_location_fix_is_home_at_the_origin_and_moves_north_with_north():
    at_home = validate("fix", location_fix(state(0.0, (0.0, 0.0, 0.0)), HOME, NS))
    assert (at_home["latitude"], at_home["longitude"], at_home["altitude"]) == pytest.approx((39.0917, -8.9606, 40.0))
    north = js(location_fix(state(0.0, (0.0, 1000.0, 100.0)), HOME, NS))
    assert north["latitude"] - 39.0917 == pytest.approx(1000.0 / 111_000.0, rel=0.01)
    assert north["longitude"] == pytest.approx(-8.9606, abs=1e-6)
    assert north["altitude"] == pytest.approx(140.0, abs=0.5)
    assert north["heading"] == pytest.approx(math.pi)


def test_a_box_is_a_cube_standing_on_the_ground_and_expansion_grows_every_face_by_the_wingspan():
    box = Box((100.0, -400.0), (160.0, 80.0), 300.0, yaw_deg=30.0)
    plain = js(box_entity(box, "known/0", NS, fx.Color(1.0, 0.0, 0.0)))
    grown = js(box_entity(box, "expanded/0", NS, fx.Color(1.0, 0.0, 0.0), grow_m=3.0))
    cube, big = plain["cubes"][0], grown["cubes"][0]
    assert cube["pose"]["position"] == {"x": 100.0, "y": -400.0, "z": 150.0}
    assert cube["size"] == {"x": 160.0, "y": 80.0, "z": 300.0}
    assert big["size"] == {"x": 166.0, "y": 86.0, "z": 303.0} and big["pose"]["position"]["z"] == 151.5
    assert rotate(cube["pose"]["orientation"], (1.0, 0.0, 0.0)) == pytest.approx(
        (math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0))  # length axis 30° CCW from East


def test_references_put_actual_reference_and_command_side_by_side():
    g = Guidance(vehicle="uav1", seq=1, t=1.0, heading_rad=math.radians(350.0), vrate_mps=-1.5, airspeed_mps=22.0,
                 known_boxes=2)
    c = Command(vehicle="uav1", seq=1, t=1.0, heading_rad=math.radians(345.0), vrate_mps=-1.0, airspeed_mps=22.0,
                source="planner")
    refs = references(state(1.0, heading_deg=10.0), g, c, emergency=False)
    jsonschema.validate(refs, json.loads(schema_bytes("references")))
    assert refs["ref_heading_deg"] == pytest.approx(350.0) and refs["cmd_vrate_mps"] == -1.0
    assert refs["heading_error_deg"] == pytest.approx(-20.0)  # wrapped across North
    assert refs["cmd_source"] == "planner" and refs["known_boxes"] == 2
    before = references(state(0.0), None, None, emergency=False)
    jsonschema.validate(before, json.loads(schema_bytes("references")))
    assert "ref_heading_deg" not in before and "cmd_source" not in before  # none yet: left out, never null


def check_foxglove_types(schema: dict, path: str) -> None:
    """Foxglove's JSON Schema reader takes one of boolean, string, number,
    integer, object or array per field (or a oneOf of numbered constants),
    arrays of anything but arrays; else it refuses the whole channel."""
    for name, field_schema in schema.get("properties", {}).items():
        where = f"{path}.{name}"
        if "oneOf" in field_schema:
            assert all(isinstance(alt.get("const"), int) for alt in field_schema["oneOf"]), where
            continue
        assert field_schema.get("type") in ("boolean", "string", "number", "integer", "object", "array"), where
        if field_schema["type"] == "object":
            check_foxglove_types(field_schema, where)
        elif field_schema["type"] == "array":
            items = field_schema["items"]
            assert items.get("type") in ("boolean", "string", "number", "integer", "object"), where
            if items["type"] == "object":
                check_foxglove_types(items, where)


def test_every_view_schema_uses_only_the_types_foxglove_reads():
    for name in CHANNELS:
        schema = json.loads(schema_bytes(name))
        assert schema["type"] == "object"
        check_foxglove_types(schema, name)


def test_a_flight_scene_shows_the_world_the_map_the_flow_and_the_emergency_and_deletes_what_is_gone():
    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    scene = scene_for_scenario(sc, "uav1")
    out = scene.feed(state(0.0), NS)
    names = [n for n, _ in out]
    assert names == ["tf", "fix", "references", "scene", "path"]
    first = {name: validate(name, message) for name, message in out}["scene"]
    ids = {e["id"] for e in first["entities"]}
    assert {f"true/{i}" for i in range(4)} <= ids and "aircraft" in ids and "goal/0" in ids
    assert "flow" not in ids and "emergency" not in ids  # no guidance yet, no escape

    scene.feed(Guidance(vehicle="uav1", seq=1, t=0.05, heading_rad=math.pi, vrate_mps=0.0, airspeed_mps=22.0), NS)
    spec = BoxSpec(center_m=[-70.0, -400.0], size_m=[160.0, 160.0], height_m=500.0, yaw_deg=10.0)
    assert scene.feed(KnownBoxes(vehicle="uav1", seq=1, t=0.06, boxes=[spec]), NS) == []
    log = scene.feed(Event(vehicle="uav1", seq=2, t=0.07, kind="emergency", detail="climb: ahead 40 m",
                           level="alarm"), NS)
    line = validate("log", log[0][1])
    assert log[0][0] == "log" and line["level"] == 4 and "climb" in line["message"]
    update = validate("scene", dict(scene.feed(state(0.08), NS + 1))["scene"])  # the map changed: a scene at once
    entities = {e["id"]: e for e in update["entities"]}
    assert {"known/0", "expanded/0", "flow", "emergency"} <= set(entities)
    assert entities["expanded/0"]["cubes"][0]["size"]["x"] == pytest.approx(160.0 + 2 * sc.planner.wingspan)
    assert entities["emergency"]["frame_id"] == "aircraft" and "climb" in entities["emergency"]["texts"][0]["text"]
    flow = entities["flow"]["arrows"][0]["pose"]["orientation"]
    assert rotate(flow, (1.0, 0.0, 0.0)) == pytest.approx((0.0, -1.0, 0.0), abs=1e-9)  # the reference: South

    scene.feed(Event(vehicle="uav1", seq=3, t=0.09, kind="emergency_cleared", detail="back"), NS)
    scene.feed(KnownBoxes(vehicle="uav1", seq=2, t=0.1, boxes=[]), NS)
    cleared = validate("scene", dict(scene.feed(state(0.12), NS + 2))["scene"])
    assert {d["id"] for d in cleared["deletions"]} == {"known/0", "expanded/0", "emergency"}
    assert all(d["type"] == 0 for d in cleared["deletions"])


def test_rates_are_in_vehicle_time_and_the_path_grows_by_its_step():
    scene = FlightScene("uav1", HOME, pose_period_s=0.1, scene_period_s=0.5, path_step_s=1.0)
    counts = {"tf": 0, "scene": 0}
    for k in range(1001):  # 10 s of states at 100 Hz: ten per pose period
        for name, _ in scene.feed(state(k * 0.01, (0.0, -0.22 * k, 180.0)), NS + k):
            counts[name] = counts.get(name, 0) + 1
    assert counts["tf"] == counts["fix"] == counts["references"] == 101
    assert 20 <= counts["scene"] <= 22 and counts["path"] == counts["scene"]
    assert len(scene.path) == 11  # one point per second of the 10 s
    last_path = scene.feed(state(10.6, (0.0, -233.0, 180.0)), NS)[-1]
    assert last_path[0] == "path"
    path = validate("path", last_path[1])
    assert len(path["poses"]) == 12 and path["poses"][-1]["position"]["y"] == -233.0


def test_time_going_back_starts_a_new_path():
    scene = FlightScene("uav1", HOME)
    for k in range(50):
        scene.feed(state(100.0 + k), NS)
    scene.feed(state(0.0), NS)
    assert len(scene.path) == 1


def test_quaternions_are_unit():
    q = quaternion(1.0, -0.3, 0.7)
    assert math.fsum(v * v for v in js(q).values()) == pytest.approx(1.0)


def test_refresh_repeats_the_scene_at_the_newest_state_and_nothing_before_one():
    scene = FlightScene("uav1", HOME)
    assert scene.refresh(NS) == []
    scene.feed(state(3.0, (5.0, -60.0, 170.0)), NS)
    again = dict(scene.refresh(NS + 10))
    validate("scene", again["scene"])
    assert js(again["path"])["poses"][-1]["position"] == {"x": 5.0, "y": -60.0, "z": 170.0}


def test_the_shipped_layout_shows_only_channels_the_view_serves():
    """configs/foxglove/panelnav-layout.json: every panel placed is configured,
    every topic it names is a view channel or a bus topic of uav1, and every
    plotted field is one the references channel carries."""
    from bridge.keys import TOPICS, Keys

    layout = json.loads((SCENARIOS.parent / "foxglove" / "panelnav-layout.json").read_text())
    placed: list[str] = []

    def walk(node: object) -> None:
        if isinstance(node, str):
            placed.append(node)
        else:
            assert isinstance(node, dict)
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert sorted(placed) == sorted(layout["configById"])
    served = {viz_topic("uav1", name) for name in CHANNELS} | {Keys("uav1").topic(t) for t in TOPICS}
    fields = set(json.loads(schema_bytes("references"))["properties"])
    named: set[str] = set()
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        if kind == "3D":
            named |= set(config["topics"])
            assert config["followTf"] == "aircraft"
        elif kind == "map":
            named.add(config["followTopic"])
        elif kind == "Plot":
            for series in config["paths"]:
                topic, field_name = series["value"].rsplit(".", 1)
                named.add(topic)
                assert topic == viz_topic("uav1", "references") and field_name in fields
        elif kind == "RosOut":
            named.add(config["topicToRender"])
        elif kind == "RawMessages":
            named.add(config["topicPath"])
    assert named <= served
    assert {viz_topic("uav1", n) for n in ("scene", "fix", "log", "references")} <= named


def test_the_shipped_layout_uses_only_settings_the_foxglove_layout_model_knows():
    """Every key of every panel's settings is one of the SDK's layout model
    (`foxglove.layouts`, generated from the app's panel schemas), so a typo
    cannot silently drop a setting. The model's key names come from its
    private ``_to_dict``: the one place the SDK spells them."""
    import foxglove.layouts as fl

    def keys(model: object) -> set[str]:
        return set(model._to_dict())  # type: ignore[attr-defined]

    models = {"3D": fl.ThreeDeeConfig(), "map": fl.MapConfig(), "Plot": fl.PlotConfig(), "RosOut": fl.LogConfig(),
              "RawMessages": fl.RawMessagesConfig()}
    layout = json.loads((SCENARIOS.parent / "foxglove" / "panelnav-layout.json").read_text())
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        assert set(config) - {"foxglovePanelTitle"} <= keys(models[kind]), panel_id
        for series in config.get("paths", []):
            assert set(series) <= keys(fl.PlotSeries(value=series["value"]))
    three_d = layout["configById"]["3D!panelnav"]
    assert set(three_d["layers"]["grid"]) <= keys(fl.BaseRendererGridLayerSettings())
    assert set(three_d["topics"][viz_topic("uav1", "path")]) <= keys(fl.BaseRendererPosesTopicSettings())
    assert set(three_d["scene"]) <= keys(fl.BaseRendererSceneSettings())
    assert set(three_d["cameraState"]) <= keys(fl.ThreeDeeCameraState())


def test_bus_schemas_are_in_the_subset_foxglove_reads_and_still_describe_the_messages():
    """The bus channels (a view's, a recording's) carry msgspec's schema made
    Foxglove-readable: no reference, no null, no array of arrays; each still
    validates the message it describes (``X | None`` typed as X: a null is
    read as absent; the scan's hit points, which Foxglove cannot type, are
    left out of the schema, not of the message)."""
    import typing

    import msgspec

    from bridge.messages import Message, encode
    from panelnav.foxglove_scene import json_schema

    g = Guidance(vehicle="uav1", seq=1, t=1.0, heading_rad=1.0, vrate_mps=0.5, airspeed_mps=22.0)
    samples = {
        State: state(1.0, bank_rad=0.2),
        Guidance: g,
        KnownBoxes: KnownBoxes(vehicle="uav1", seq=2, t=1.0, boxes=[BoxSpec(center_m=[1.0, 2.0], size_m=[3.0, 4.0],
                                                                            height_m=5.0)]),
        Event: Event(vehicle="uav1", seq=3, t=1.0, kind="emergency", detail="climb", level="alarm"),
    }
    for kind in typing.get_args(Message):
        schema = json_schema(kind)
        assert schema["title"] == kind.__name__ and schema["type"] == "object"
        assert "$ref" not in json.dumps(schema) and "null" not in json.dumps(schema)
        check_foxglove_types(schema, kind.__name__)
        if kind in samples:
            encode(samples[kind])  # a valid bus message
            present = {k: v for k, v in json.loads(msgspec.json.encode(samples[kind])).items() if v is not None}
            jsonschema.validate(present, schema)
    from bridge.messages import Detections

    assert "points_m" not in json_schema(Detections)["properties"]  # an array of arrays: left to the message


def test_a_box_from_the_bus_draws_as_the_planner_box_it_was_made_from():
    from panelnav.foxglove_scene import SpecBox
    from planner.obstacles import box_spec

    box = Box((-70.0, -400.0), (160.0, 120.0), 500.0, yaw_deg=10.0)
    color = fx.Color(1.0, 1.0, 1.0)
    assert box_entity(SpecBox.of(box_spec(box)), "b", NS, color, 3.0) == box_entity(box, "b", NS, color, 3.0)


# --- our Foxglove types against the Foxglove SDK's own messages --------------------------------------------------
# The SDK (`foxglove.messages`) is Foxglove's implementation of its message
# definitions: its classes take keyword arguments by Foxglove's field names and
# check their types, and `get_schema()` gives the protobuf descriptor it
# encodes with. Every message panelnav emits, as the JSON it sends, is built
# into the SDK's object of the same well-known type, encoded by the SDK and
# decoded again with the SDK's descriptor: a field we misspell is not one of
# the descriptor's, a value of the wrong type is refused by the SDK's class,
# and a value the SDK did not take as given differs after the round trip.

_SDK_TIMES = {"google.protobuf.Timestamp": "Timestamp", "google.protobuf.Duration": "Duration"}
"""Foxglove's time and duration: ``sec`` and ``nsec`` in JSON and in the SDK's classes."""
_SDK_ENUMS = {"foxglove.Log.Level": "LogLevel", "foxglove.SceneEntityDeletion.Type": "SceneEntityDeletionType",
              "foxglove.LinePrimitive.Type": "LinePrimitiveLineType",
              "foxglove.LocationFix.PositionCovarianceType": "LocationFixPositionCovarianceType"}
"""The SDK's Python enum of each protobuf enum panelnav sets."""


def _sdk_pool():
    """One descriptor pool holding the SDK's descriptors of every well-known type a channel carries."""
    import foxglove.messages as fm
    from google.protobuf import descriptor_pb2, descriptor_pool

    pool, added = descriptor_pool.DescriptorPool(), set()
    for spec in CHANNELS.values():
        if spec.kind is None:
            continue
        schema = getattr(fm, spec.schema_name.removeprefix("foxglove.")).get_schema()
        assert (schema.name, schema.encoding) == (spec.schema_name, "protobuf")
        for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            if file.name not in added:
                pool.Add(file)
                added.add(file.name)
    return pool


def _repeated(field) -> bool:
    return field.is_repeated if hasattr(field, "is_repeated") else field.label == field.LABEL_REPEATED


def _sdk_value(field, value):
    import foxglove.messages as fm

    if field.message_type is not None:
        if field.message_type.full_name in _SDK_TIMES:
            return getattr(fm, _SDK_TIMES[field.message_type.full_name])(**value)
        return to_sdk(field.message_type, value)
    if field.enum_type is not None:
        enum = getattr(fm, _SDK_ENUMS[field.enum_type.full_name])
        members = [getattr(enum, n) for n in dir(enum) if not n.startswith("_") and n not in ("name", "value")]
        (member,) = [m for m in members if m.value == value]  # not one of Foxglove's numbers: fails here
        return member
    return value


def to_sdk(descriptor, data: dict):
    """The SDK's message object of ``descriptor``'s type, built from our JSON
    (KeyError: a field Foxglove does not define; TypeError: a value the SDK's
    class does not take)."""
    import foxglove.messages as fm

    kwargs = {}
    for name, value in data.items():
        field_ = descriptor.fields_by_name[name]
        kwargs[name] = ([_sdk_value(field_, v) for v in value] if _repeated(field_)
                        else _sdk_value(field_, value))
    return getattr(fm, descriptor.name)(**kwargs)


def from_sdk(message) -> dict:
    """A decoded protobuf message as Foxglove's JSON would have it (every field; an unset message None)."""

    def one(field_, value):
        if field_.message_type is None:
            return value
        if field_.message_type.full_name in _SDK_TIMES:
            return {"sec": value.seconds, "nsec": value.nanos}
        return from_sdk(value)

    out = {}
    for field_ in message.DESCRIPTOR.fields:
        value = getattr(message, field_.name)
        if _repeated(field_):
            out[field_.name] = [one(field_, v) for v in value]
        elif field_.message_type is not None and not message.HasField(field_.name):
            out[field_.name] = None
        else:
            out[field_.name] = one(field_, value)
    return out


def assert_holds(ours, theirs, where: str) -> None:
    """``theirs`` (the SDK's, after the round trip) holds our value everywhere
    we set one, of the same kind, and only defaults where we set nothing."""
    if isinstance(ours, dict):
        assert isinstance(theirs, dict), where
        for key, value in ours.items():
            assert_holds(value, theirs[key], f"{where}.{key}")
        for key in theirs.keys() - ours.keys():
            assert theirs[key] in (None, [], 0, "", False), f"{where}.{key}: set though we never set it"
    elif isinstance(ours, list):
        assert isinstance(theirs, list) and len(theirs) == len(ours), where
        for k, (a, b) in enumerate(zip(ours, theirs, strict=True)):
            assert_holds(a, b, f"{where}[{k}]")
    else:
        assert type(theirs) is type(ours) and theirs == ours, (where, ours, theirs)


def emitted_kinds() -> list[tuple[str, object]]:
    """Every message a flight scene emits, with every primitive and a deletion among them."""
    scene = scene_for_scenario(load_scenario(SCENARIOS / "paper-1.yaml"), "uav1")
    out = scene.feed(state(0.0), NS)
    scene.feed(Guidance(vehicle="uav1", seq=1, t=0.05, heading_rad=math.pi, vrate_mps=1.0, airspeed_mps=22.0), NS)
    spec = BoxSpec(center_m=[-70.0, -400.0], size_m=[160.0, 160.0], height_m=500.0, yaw_deg=10.0)
    scene.feed(KnownBoxes(vehicle="uav1", seq=1, t=0.06, boxes=[spec]), NS)
    out += scene.feed(Event(vehicle="uav1", seq=2, t=0.07, kind="emergency", detail="climb: ahead", level="alarm"),
                      NS)
    out += scene.feed(state(0.08, (3.0, -2.0, 181.0), bank_rad=0.3), NS + 1)
    scene.feed(Event(vehicle="uav1", seq=3, t=0.09, kind="emergency_cleared", detail="back"), NS)
    scene.feed(KnownBoxes(vehicle="uav1", seq=2, t=0.1, boxes=[]), NS)
    out += scene.feed(state(0.12), NS + 2)
    return [(name, message) for name, message in out if CHANNELS[name].kind is not None]


def test_every_kind_emitted_builds_the_sdks_own_message_field_for_field():
    pool = _sdk_pool()
    emitted = emitted_kinds()
    assert {name for name, _ in emitted} == {name for name, spec in CHANNELS.items() if spec.kind is not None}
    set_lists: set[str] = set()
    for name, message in emitted:
        ours = json.loads(encode(message))
        descriptor = pool.FindMessageTypeByName(CHANNELS[name].schema_name)
        sdk_message = to_sdk(descriptor, ours)
        from google.protobuf import message_factory

        decoded = message_factory.GetMessageClass(descriptor).FromString(sdk_message.encode())
        assert_holds(ours, from_sdk(decoded), name)
        if name == "scene":
            set_lists |= {"deletions"} if ours["deletions"] else set()
            set_lists |= {kind for e in ours["entities"] for kind, v in e.items() if isinstance(v, list) and v}
    assert set_lists >= {"deletions", "arrows", "cubes", "spheres", "lines", "texts"}  # every primitive we draw


def test_the_sdk_check_fails_a_misspelled_or_mistyped_field():
    pool = _sdk_pool()
    log = json.loads(encode(fx.Log(fx.Timestamp(1, 2), fx.LogLevel.INFO, "m", "uav1", "", 0)))
    to_sdk(pool.FindMessageTypeByName("foxglove.Log"), log)  # as sent: fine
    with pytest.raises(KeyError):
        to_sdk(pool.FindMessageTypeByName("foxglove.Log"), {**log, "lvl": 2})
    with pytest.raises(TypeError):
        to_sdk(pool.FindMessageTypeByName("foxglove.Log"), {**log, "line": "0"})
    with pytest.raises(TypeError):
        to_sdk(pool.FindMessageTypeByName("foxglove.Log"), {**log, "timestamp": {"sec": 1.5, "nsec": 0}})
    with pytest.raises(ValueError):
        to_sdk(pool.FindMessageTypeByName("foxglove.Log"), {**log, "level": 9})  # no such level
    with pytest.raises(KeyError):
        to_sdk(pool.FindMessageTypeByName("foxglove.Vector3"), {"x": 1.0, "y": 2.0, "zz": 3.0})
