"""Bus messages → Foxglove's well-known messages (no I/O).

One conversion serves both places a flight is looked at: `panelnav view`
serves these messages live over the Foxglove SDK's WebSocket server, and the
recorder (`panelnav.record`) writes the very same messages into the MCAP beside
the bus's own channels, so one layout (configs/foxglove/) opens both.

Why JSON and not the SDK's protobuf channels: the recording must stay
readable by `panelnav plot` (its reader decodes every message as JSON) and
by Foxglove, which recognises the well-known schemas by name in either
encoding (schema encoding ``jsonschema``, message encoding ``json``). The
messages are the Structs of `panelnav.foxglove_types` (the part of Foxglove's
definitions panelnav fills in), encoded by msgspec (`encode`); every
channel's JSON Schema, a Foxglove one as a bus one, is msgspec's of its type
cut to what Foxglove's reader takes (`json_schema`).

Frames: ``world`` is the scenario's local ENU (x East, y North, z Up: the
3D panel's own right-handed z-up convention, so no axis swap), ``aircraft``
is the body frame (x forward, y left, z up) placed by a FrameTransform from
the state. Timestamps are the wall clock at reception (``stamp_ns``), the
clock the recording's log times use, so the 3D panel's transform look-ups
and the MCAP's time line agree; vehicle time is in the references channel.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import msgspec

from bridge.geodesy import LocalFrame
from bridge.messages import BoxSpec, Command, Event, Goal, Guidance, KnownBoxes, Message, State
from panelnav import foxglove_types as fx

if TYPE_CHECKING:
    from panelnav.scenario import Scenario

__all__ = ["AIRCRAFT_FRAME", "CHANNELS", "WORLD_FRAME", "BoxLike", "FlightScene", "SpecBox", "Viz", "VizChannel",
           "box_entity", "encode", "frame_transform", "json_schema", "location_fix", "log_entry", "quaternion",
           "references", "scene_for_scenario", "schema_bytes", "viz_topic"]


class BoxLike(Protocol):
    """What a box drawing needs: `planner.Box` has it (the true world), and
    `SpecBox` wraps a bus `BoxSpec` (the planner's map) without importing the
    planner, so a recorder or a view loads no solver."""

    @property
    def center(self) -> tuple[float, float]: ...
    @property
    def size(self) -> tuple[float, float]: ...
    @property
    def height(self) -> float: ...
    @property
    def yaw_deg(self) -> float: ...


class SpecBox(NamedTuple):
    """A `BoxSpec` from the bus in `planner.Box`'s terms (footprint centre,
    length and width, height, yaw counter-clockwise from East)."""

    center: tuple[float, float]
    size: tuple[float, float]
    height: float
    yaw_deg: float

    @classmethod
    def of(cls, spec: BoxSpec) -> SpecBox:
        return cls((spec.center_m[0], spec.center_m[1]), (spec.size_m[0], spec.size_m[1]), spec.height_m,
                   spec.yaw_deg)



WORLD_FRAME = "world"
AIRCRAFT_FRAME = "aircraft"

Json = dict[str, Any]

REFERENCES_SCHEMA: Json = {
    "title": "panelnav.References",
    "description": "The aircraft's heading, vertical rate and airspeed beside the planner's reference "
                   "(guidance) and the ground station's command, as plottable numbers; a field is absent "
                   "while there is none (no guidance or command yet).",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "vehicle time, s"},
        **{f"{who}{name}": {"type": "number", "description": f"{label} {name}"}
           for who, label in (("", "actual"), ("ref_", "planner reference"), ("cmd_", "ground-station command"))
           for name in ("heading_deg", "vrate_mps", "airspeed_mps")},
        "heading_error_deg": {"type": "number",
                              "description": "reference minus actual heading, wrapped to [-180, 180)"},
        "up_m": {"type": "number", "description": "height above home, m"},
        "cmd_source": {"type": "string", "description": "planner, pilot, hold or emergency"},
        "known_boxes": {"type": "integer", "description": "boxes in the planner's map"},
        "goal_index": {"type": "integer", "description": "the goal the planner flies to"},
        "emergency": {"type": "boolean", "description": "the planner's monitor flies an escape"},
    },
    "required": ["t_s", "heading_deg", "vrate_mps", "airspeed_mps", "up_m", "emergency"],
}
"""One plain type a field (no ``null``, no type lists): Foxglove's JSON Schema
reader takes ``boolean``, ``string``, ``number``, ``integer``, ``object`` and
``array`` only, so what is unknown is left out rather than null."""


_FOXGLOVE_TYPES = ("boolean", "string", "number", "integer", "object", "array")


def json_schema(kind: type) -> Json:
    """The JSON Schema of a msgspec type (a bus message, or a Foxglove type
    of `panelnav.foxglove_types`) in the subset Foxglove's reader takes, so
    every channel of a view or a recording opens typed there: references
    resolved, ``X | None`` as ``X`` (a null value is simply absent for a
    plot), an enum typed by its values, and a field Foxglove cannot type (an
    array of arrays: a scan's hit points; an array whose items are not
    declared: a primitive list panelnav leaves empty) left out of the schema
    (it stays in the message)."""
    root = msgspec.json.schema(kind)
    defs = root.get("$defs", {})

    def convert(node: Json) -> Json | None:
        if "$ref" in node:
            return convert(defs[node["$ref"].rsplit("/", 1)[-1]])
        if "anyOf" in node:
            alternatives = [a for a in node["anyOf"] if a.get("type") != "null"]
            return convert(alternatives[0]) if len(alternatives) == 1 else None
        if "enum" in node:
            values = node["enum"]
            typed = ("string" if all(isinstance(v, str) for v in values)
                     else "integer" if all(isinstance(v, int) for v in values) else "number")
            return {"type": typed, "enum": values}
        kind_name = node.get("type")
        if kind_name == "object":
            properties = {name: c for name, sub in node.get("properties", {}).items()
                          if (c := convert(sub)) is not None}
            out = {k: node[k] for k in ("title", "description") if k in node}
            return {**out, "type": "object", "properties": properties,
                    "required": [r for r in node.get("required", []) if r in properties]}
        if kind_name == "array":
            items = convert(node.get("items", {}))
            if items is None or items["type"] == "array":
                return None
            return {"type": "array", "items": items}
        return {k: v for k, v in node.items() if k != "default"} if kind_name in _FOXGLOVE_TYPES else None

    schema = convert(root)
    assert schema is not None
    return schema


@dataclass(frozen=True)
class VizChannel:
    """One Foxglove channel: its topic suffix, its schema's name and the type its messages are."""

    suffix: str
    schema_name: str
    kind: type | None  # a Struct of panelnav.foxglove_types; None: REFERENCES_SCHEMA's dict


CHANNELS: dict[str, VizChannel] = {
    "scene": VizChannel("viz/scene", "foxglove.SceneUpdate", fx.SceneUpdate),
    "tf": VizChannel("viz/tf", "foxglove.FrameTransform", fx.FrameTransform),
    "path": VizChannel("viz/path", "foxglove.PosesInFrame", fx.PosesInFrame),
    "fix": VizChannel("viz/fix", "foxglove.LocationFix", fx.LocationFix),
    "log": VizChannel("viz/log", "foxglove.Log", fx.Log),
    "references": VizChannel("viz/references", "panelnav.References", None),
}
"""What the view serves and the recorder adds, by short name. Topics are
``panelnav/<vehicle>/viz/<name>``: beside the bus's own channels in a
recording, and never ending in a bus topic's name (the MCAP reader keys on
that last segment)."""


def viz_topic(vehicle: str, name: str) -> str:
    """The Foxglove topic of channel ``name`` for ``vehicle``."""
    return f"panelnav/{vehicle}/{CHANNELS[name].suffix}"


@functools.cache
def schema_bytes(name: str) -> bytes:
    """The JSON Schema of channel ``name``, as a channel registers it: its
    type's, titled with the well-known name (Foxglove matches the channel's
    schema name)."""
    spec = CHANNELS[name]
    if spec.kind is None:
        return json.dumps(REFERENCES_SCHEMA).encode()
    return json.dumps({**json_schema(spec.kind), "title": spec.schema_name}).encode()


Viz = msgspec.Struct | Json
"""What a channel carries: a Struct of `panelnav.foxglove_types`, or the references' dict."""


def encode(message: Viz) -> bytes:
    """A channel's message as the JSON it is sent and recorded as."""
    return msgspec.json.encode(message)


def stamp(ns: int) -> fx.Timestamp:
    """Foxglove's time: seconds and nanoseconds."""
    return fx.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def quaternion(yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> fx.Quaternion:
    """Rotation z-y'-x'' (yaw about Up, then pitch about the new y, then roll about the new x)."""
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    return fx.Quaternion(sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
                         cr * cp * cy + sr * sp * sy)


def _vec(x: float, y: float, z: float) -> fx.Vector3:
    return fx.Vector3(float(x), float(y), float(z))


def _point(x: float, y: float, z: float) -> fx.Point3:
    return fx.Point3(float(x), float(y), float(z))


def _color(r: float, g: float, b: float, a: float = 1.0) -> fx.Color:
    return fx.Color(float(r), float(g), float(b), float(a))


def _pose(position: Sequence[float], orientation: fx.Quaternion | None = None) -> fx.Pose:
    return fx.Pose(_vec(*position), orientation or quaternion(0.0))


def direction_quaternion(east: float, north: float, up: float) -> fx.Quaternion:
    """The rotation taking +x (where an arrow points) onto (east, north, up)."""
    return quaternion(math.atan2(north, east), -math.atan2(up, math.hypot(east, north)))


def attitude(state: State) -> fx.Quaternion:
    """The aircraft's orientation in ENU: heading (clockwise from North) as
    yaw, the flight-path angle as pitch (the bus carries no body pitch), bank
    as roll (positive: right wing down)."""
    vx, vy, vz = state.velocity_mps
    gamma = math.atan2(vz, math.hypot(vx, vy)) if (vx or vy or vz) else 0.0
    return quaternion(math.pi / 2 - state.heading_rad, -gamma, state.bank_rad)


def frame_transform(state: State, stamp_ns: int) -> fx.FrameTransform:
    """world → aircraft, from the state's position and attitude."""
    return fx.FrameTransform(stamp(stamp_ns), WORLD_FRAME, AIRCRAFT_FRAME, _vec(*state.position_m), attitude(state))


def location_fix(state: State, home: LocalFrame, stamp_ns: int) -> fx.LocationFix:
    """The position on WGS-84 for the Map panel (altitude AMSL, as home's)."""
    lat, lon, alt = home.to_geodetic(*state.position_m)
    return fx.LocationFix(stamp(stamp_ns), AIRCRAFT_FRAME, float(lat), float(lon), float(alt), [0.0] * 9,
                          fx.PositionCovarianceType.UNKNOWN, float(state.heading_rad), _vec(*state.velocity_mps))


_EPS_S = 1e-6
"""Slack on the vehicle-time periods (states come at multiples of a float step)."""

_LOG_LEVEL = {"info": fx.LogLevel.INFO, "warning": fx.LogLevel.WARNING, "alarm": fx.LogLevel.ERROR}


def log_entry(event: Event, stamp_ns: int) -> fx.Log:
    """A bus event as a foxglove.Log line (the Log panel filters by level)."""
    text = f"{event.kind}: {event.detail}" if event.detail else event.kind
    return fx.Log(stamp(stamp_ns), _LOG_LEVEL.get(event.level, fx.LogLevel.UNKNOWN), f"t {event.t:.1f} s  {text}",
                  event.vehicle, "", 0)


def _wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


def references(state: State, guidance: Guidance | None, command: Command | None, emergency: bool) -> Json:
    """Actual, reference and command side by side, in degrees and m/s (plottable;
    what there is none of yet is left out)."""
    out: Json = {"t_s": state.t, "heading_deg": math.degrees(state.heading_rad), "vrate_mps": state.vrate_mps,
                 "airspeed_mps": state.airspeed_mps, "up_m": state.position_m[2], "emergency": emergency}
    for prefix, m in (("ref_", guidance), ("cmd_", command)):
        out[f"{prefix}heading_deg"] = None if m is None else math.degrees(m.heading_rad)
        out[f"{prefix}vrate_mps"] = None if m is None else m.vrate_mps
        out[f"{prefix}airspeed_mps"] = None if m is None else m.airspeed_mps
    out["heading_error_deg"] = None if guidance is None else _wrap_deg(out["ref_heading_deg"] - out["heading_deg"])
    out["cmd_source"] = None if command is None else command.source
    out["known_boxes"] = None if guidance is None else guidance.known_boxes
    out["goal_index"] = None if guidance is None else guidance.goal_index
    return {key: value for key, value in out.items() if value is not None}


def _entity(entity_id: str, stamp_ns: int, frame: str = WORLD_FRAME, **primitives: Any) -> fx.SceneEntity:
    """A scene entity (lifetime 0: until replaced or deleted; locked to its frame
    unless in the world's). Every primitive list is sent, the unused ones empty."""
    return fx.SceneEntity(stamp(stamp_ns), frame, entity_id, fx.Duration(0, 0), frame != WORLD_FRAME, **primitives)


def box_entity(box: BoxLike, entity_id: str, stamp_ns: int, color: fx.Color, grow_m: float = 0.0) -> fx.SceneEntity:
    """A box standing on the ground as a cube; ``grow_m`` moves every face
    out by that much and the top up (the planner's expansion by the
    wingspan, Eq. 23, drawn above ground only: its mirror below is not shown)."""
    length, width = box.size[0] + 2 * grow_m, box.size[1] + 2 * grow_m
    height = box.height + grow_m
    cube = fx.CubePrimitive(_pose((box.center[0], box.center[1], height / 2), quaternion(math.radians(box.yaw_deg))),
                            _vec(length, width, height), color)
    return _entity(entity_id, stamp_ns, cubes=[cube])


TRUE_COLOR = _color(0.55, 0.55, 0.6, 0.45)
KNOWN_COLOR = _color(1.0, 0.5, 0.0, 0.7)
EXPANDED_COLOR = _color(1.0, 0.5, 0.0, 0.15)
AIRCRAFT_COLOR = _color(0.1, 0.4, 1.0, 1.0)
PATH_COLOR = _color(0.0, 0.8, 1.0, 1.0)
FLOW_COLOR = _color(0.1, 0.9, 0.2, 1.0)
EMERGENCY_COLOR = _color(1.0, 0.0, 0.0, 0.35)
GOAL_COLOR = _color(0.1, 0.8, 0.2, 0.6)
GLYPH_M = 40.0
"""Size of the aircraft and flow glyphs: far larger than the airframe, so
they show on a map of a few kilometres."""


def aircraft_entity(stamp_ns: int) -> fx.SceneEntity:
    """An arrow and a wing (to show bank) in the aircraft's frame, locked to it."""
    arrow = fx.ArrowPrimitive(_pose((-GLYPH_M / 2, 0.0, 0.0)), shaft_length=GLYPH_M * 0.6,
                              shaft_diameter=GLYPH_M * 0.08, head_length=GLYPH_M * 0.4, head_diameter=GLYPH_M * 0.25,
                              color=AIRCRAFT_COLOR)
    wing = fx.CubePrimitive(_pose((0.0, 0.0, 0.0)), _vec(GLYPH_M * 0.15, GLYPH_M, GLYPH_M * 0.03), AIRCRAFT_COLOR)
    return _entity("aircraft", stamp_ns, AIRCRAFT_FRAME, arrows=[arrow], cubes=[wing])


def flow_entity(state: State, guidance: Guidance, stamp_ns: int) -> fx.SceneEntity:
    """The guidance reference (the field's flow direction, Eq. 25–26) as an arrow from the aircraft."""
    psi, v = guidance.heading_rad, guidance.airspeed_mps
    gamma = math.asin(max(-1.0, min(1.0, guidance.vrate_mps / v)))
    direction = (math.sin(psi) * math.cos(gamma), math.cos(psi) * math.cos(gamma), math.sin(gamma))
    arrow = fx.ArrowPrimitive(_pose(state.position_m, direction_quaternion(*direction)), shaft_length=GLYPH_M * 1.2,
                              shaft_diameter=GLYPH_M * 0.05, head_length=GLYPH_M * 0.3, head_diameter=GLYPH_M * 0.15,
                              color=FLOW_COLOR)
    return _entity("flow", stamp_ns, arrows=[arrow])


def path_entity(points: Sequence[Sequence[float]], stamp_ns: int) -> fx.SceneEntity:
    """The flown path as a line strip."""
    line = fx.LinePrimitive(fx.LineType.LINE_STRIP, _pose((0.0, 0.0, 0.0)), thickness=3.0, scale_invariant=True,
                            points=[_point(*p) for p in points], color=PATH_COLOR)
    return _entity("path", stamp_ns, lines=[line])


def emergency_entity(detail: str, stamp_ns: int) -> fx.SceneEntity:
    """A red sphere and a label on the aircraft while the monitor flies an escape."""
    sphere = fx.SpherePrimitive(_pose((0.0, 0.0, 0.0)), _vec(*(GLYPH_M * 2.5,) * 3), EMERGENCY_COLOR)
    text = fx.TextPrimitive(_pose((0.0, 0.0, GLYPH_M * 1.5)), billboard=True, font_size=14.0, scale_invariant=True,
                            color=_color(1.0, 0.1, 0.1), text=f"EMERGENCY {detail}".strip())
    return _entity("emergency", stamp_ns, AIRCRAFT_FRAME, spheres=[sphere], texts=[text])


def goal_entity(index: int, position: Sequence[float], stamp_ns: int) -> fx.SceneEntity:
    sphere = fx.SpherePrimitive(_pose(position), _vec(30.0, 30.0, 30.0), GOAL_COLOR)
    return _entity(f"goal/{index}", stamp_ns, spheres=[sphere])


def poses_in_frame(poses: Sequence[tuple[Sequence[float], fx.Quaternion]], stamp_ns: int) -> fx.PosesInFrame:
    """The path as foxglove.PosesInFrame (the 3D panel draws it as a line with headings)."""
    return fx.PosesInFrame(stamp(stamp_ns), WORLD_FRAME, [_pose(p, q) for p, q in poses])


@dataclass
class FlightScene:
    """The view of one vehicle's flight, fed bus messages in arrival order.

    `feed` returns what to publish now as (channel name, message) pairs. The
    pose channels (tf, fix, references) go out every ``pose_period_s`` of
    vehicle time, the scene and the path every ``scene_period_s`` and at
    once when the map or the emergency changes; rates are in vehicle time so
    a recording at ``--speedup 10`` holds the same samples as one in real time.
    """

    vehicle: str
    home: LocalFrame
    true_boxes: Sequence[BoxLike] = ()
    goals: Sequence[Sequence[float]] = ()
    wingspan_m: float = 0.0
    pose_period_s: float = 0.1
    scene_period_s: float = 0.5
    path_step_s: float = 1.0
    max_path_points: int = 2000
    known: list[BoxLike] = field(default_factory=list)
    emergency: str | None = None
    guidance: Guidance | None = None
    command: Command | None = None
    path: list[tuple[list[float], fx.Quaternion]] = field(default_factory=list)
    _sent_ids: set[str] = field(default_factory=set)
    _last_pose_t: float = -math.inf
    _last_scene_t: float = -math.inf
    _last_path_t: float = -math.inf
    _dirty: bool = True
    _last_state: State | None = None

    def feed(self, message: Message, stamp_ns: int) -> list[tuple[str, Viz]]:
        """Take one bus message; return the Foxglove messages it makes due."""
        out: list[tuple[str, Viz]] = []
        if isinstance(message, State):
            out.extend(self._on_state(message, stamp_ns))
        elif isinstance(message, Guidance):
            self.guidance = message
        elif isinstance(message, Command):
            self.command = message
        elif isinstance(message, KnownBoxes):
            self.known = [SpecBox.of(b) for b in message.boxes]
            self._dirty = True
        elif isinstance(message, Goal):
            self.goals = [list(message.position_m)]
            self._dirty = True
        elif isinstance(message, Event):
            out.append(("log", log_entry(message, stamp_ns)))
            if message.kind == "emergency":
                self.emergency = message.detail.split(":", 1)[0]
                self._dirty = True
            elif message.kind == "emergency_cleared":
                self.emergency = None
                self._dirty = True
        return out

    def _on_state(self, state: State, stamp_ns: int) -> Iterable[tuple[str, Viz]]:
        self._last_state = state
        if state.t < self._last_pose_t - 1.0:  # vehicle time went back: a new flight on this bus
            self.path.clear()
            self._last_pose_t = self._last_scene_t = self._last_path_t = -math.inf
        if state.t - self._last_path_t >= self.path_step_s - _EPS_S:
            self._last_path_t = state.t
            self.path.append((list(state.position_m), attitude(state)))
            del self.path[:-self.max_path_points]
        if state.t - self._last_pose_t >= self.pose_period_s - _EPS_S:
            self._last_pose_t = state.t
            yield "tf", frame_transform(state, stamp_ns)
            yield "fix", location_fix(state, self.home, stamp_ns)
            yield "references", references(state, self.guidance, self.command, self.emergency is not None)
        if self._dirty or state.t - self._last_scene_t >= self.scene_period_s - _EPS_S:
            self._last_scene_t, self._dirty = state.t, False
            yield "scene", self.scene_update(state, stamp_ns)
            yield "path", poses_in_frame([*self.path, (list(state.position_m), attitude(state))], stamp_ns)

    def refresh(self, stamp_ns: int) -> list[tuple[str, Viz]]:
        """The scene and the path again, at the newest state (none yet: nothing).
        For a live view while vehicle time stands still (a lockstep vehicle
        waiting for its planner, a paused simulation): a client that has just
        connected sees the flight within the view's refresh period all the same."""
        if self._last_state is None:
            return []
        state = self._last_state
        return [("scene", self.scene_update(state, stamp_ns)),
                ("path", poses_in_frame([*self.path, (list(state.position_m), attitude(state))], stamp_ns))]

    def scene_update(self, state: State, stamp_ns: int) -> fx.SceneUpdate:
        """Every entity of the scene now; entities gone since the last update are deleted by id."""
        entities = [box_entity(b, f"true/{i}", stamp_ns, TRUE_COLOR) for i, b in enumerate(self.true_boxes)]
        entities += [box_entity(b, f"known/{i}", stamp_ns, KNOWN_COLOR) for i, b in enumerate(self.known)]
        if self.wingspan_m > 0.0:  # unknown (no scenario): the expansion is not drawn
            entities += [box_entity(b, f"expanded/{i}", stamp_ns, EXPANDED_COLOR, self.wingspan_m)
                         for i, b in enumerate(self.known)]
        entities += [goal_entity(i, g, stamp_ns) for i, g in enumerate(self.goals)]
        entities.append(aircraft_entity(stamp_ns))
        entities.append(path_entity([p for p, _ in self.path] + [list(state.position_m)], stamp_ns))
        if self.guidance is not None:
            entities.append(flow_entity(state, self.guidance, stamp_ns))
        if self.emergency is not None:
            entities.append(emergency_entity(self.emergency, stamp_ns))
        ids = {e.id for e in entities}
        deletions = [fx.SceneEntityDeletion(stamp(stamp_ns), fx.SceneEntityDeletionType.MATCHING_ID, gone)
                     for gone in sorted(self._sent_ids - ids)]
        self._sent_ids = ids
        return fx.SceneUpdate(deletions, entities)


def scene_for_scenario(scenario: Scenario, vehicle: str) -> FlightScene:
    """The view of a simulated flight of ``scenario``:
    its home for the map, its true obstacles and goals, its planner's wingspan."""
    home = LocalFrame(scenario.home.lat_deg, scenario.home.lon_deg, scenario.home.alt_m)
    return FlightScene(vehicle, home, scenario.boxes(), [list(g) for g in scenario.goals],
                       float(scenario.planner.wingspan or 0.0))
