"""The part of Foxglove's well-known messages panelnav emits, as msgspec Structs.

Declared here from Foxglove's documented message definitions (the message
schema reference of its docs), field for field under Foxglove's own names,
and only what `panelnav.foxglove_scene` fills in: a field Foxglove defines
and panelnav never sets (a location fix's colour, a cylinder) is left out,
and Foxglove reads it as its default. The channels' JSON Schemas are made
from these Structs (`panelnav.foxglove_scene.json_schema`), so what a
message holds and what its channel declares cannot drift apart; a test
(tests/test_foxglove_scene.py) builds the Foxglove SDK's own message object
from every kind emitted, so a misspelled or mistyped field fails there.

JSON encoding as Foxglove reads it: a time or a duration is an object of
``sec`` and ``nsec``; an enum is its number; every number a float unless
Foxglove's definition says integer. The names keep Foxglove's (``Vector3``,
``Pose``, ...): a channel's schema name (``foxglove.SceneUpdate``) is what
Foxglove recognises a type by.
"""

from __future__ import annotations

import enum

import msgspec

__all__ = ["ArrowPrimitive", "Color", "CubePrimitive", "Duration", "FrameTransform", "KeyValuePair", "LinePrimitive",
           "LineType", "LocationFix", "Log", "LogLevel", "Point3", "Pose", "PosesInFrame", "PositionCovarianceType",
           "Quaternion", "SceneEntity", "SceneEntityDeletion", "SceneEntityDeletionType", "SceneUpdate",
           "SpherePrimitive", "TextPrimitive", "Timestamp", "Vector3"]


class LogLevel(enum.IntEnum):
    """foxglove.Log's level."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


class SceneEntityDeletionType(enum.IntEnum):
    """Which entities a deletion removes: those of its id, or all."""

    MATCHING_ID = 0
    ALL = 1


class LineType(enum.IntEnum):
    """How a line primitive joins its points."""

    LINE_STRIP = 0
    LINE_LOOP = 1
    LINE_LIST = 2


class PositionCovarianceType(enum.IntEnum):
    """What a location fix's covariance is."""

    UNKNOWN = 0
    APPROXIMATED = 1
    DIAGONAL_KNOWN = 2
    KNOWN = 3


class Timestamp(msgspec.Struct):
    """A time: whole seconds and the nanoseconds past them."""

    sec: int
    nsec: int


class Duration(msgspec.Struct):
    """A length of time: whole seconds and nanoseconds."""

    sec: int
    nsec: int


class Vector3(msgspec.Struct):
    """A direction or a size in 3D."""

    x: float
    y: float
    z: float


class Point3(msgspec.Struct):
    """A position in 3D."""

    x: float
    y: float
    z: float


class Quaternion(msgspec.Struct):
    """A rotation as a unit quaternion."""

    x: float
    y: float
    z: float
    w: float


class Pose(msgspec.Struct):
    """A position and an orientation."""

    position: Vector3
    orientation: Quaternion


class Color(msgspec.Struct):
    """RGBA, every channel in [0, 1]."""

    r: float
    g: float
    b: float
    a: float = 1.0


class KeyValuePair(msgspec.Struct):
    """One item of an entity's metadata."""

    key: str
    value: str


class ArrowPrimitive(msgspec.Struct):
    """An arrow from its pose's position along its pose's +x."""

    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class CubePrimitive(msgspec.Struct):
    """A box about its pose, ``size`` along each of the pose's axes."""

    pose: Pose
    size: Vector3
    color: Color


class SpherePrimitive(msgspec.Struct):
    """An ellipsoid about its pose, ``size`` its diameters."""

    pose: Pose
    size: Vector3
    color: Color


class LinePrimitive(msgspec.Struct):
    """Points joined by lines (``colors`` and ``indices`` empty: one colour, every point in order)."""

    type: LineType
    pose: Pose
    thickness: float
    scale_invariant: bool
    points: list[Point3]
    color: Color
    colors: list[Color] = []
    indices: list[int] = []


class TextPrimitive(msgspec.Struct):
    """A label."""

    pose: Pose
    billboard: bool
    font_size: float
    scale_invariant: bool
    color: Color
    text: str


class SceneEntity(msgspec.Struct):
    """One thing in the 3D scene, made of primitives sharing its frame. The
    primitive lists panelnav never fills (cylinders, triangles, models) are
    sent empty, untyped in the schema."""

    timestamp: Timestamp
    frame_id: str
    id: str
    lifetime: Duration
    frame_locked: bool
    metadata: list[KeyValuePair] = []
    arrows: list[ArrowPrimitive] = []
    cubes: list[CubePrimitive] = []
    spheres: list[SpherePrimitive] = []
    cylinders: tuple[()] = ()
    lines: list[LinePrimitive] = []
    triangles: tuple[()] = ()
    texts: list[TextPrimitive] = []
    models: tuple[()] = ()


class SceneEntityDeletion(msgspec.Struct):
    """Removes the entities (of ``id``, or all) older than its timestamp."""

    timestamp: Timestamp
    type: SceneEntityDeletionType
    id: str


class SceneUpdate(msgspec.Struct):
    """foxglove.SceneUpdate: deletions first, then entities added or replaced by id."""

    deletions: list[SceneEntityDeletion]
    entities: list[SceneEntity]


class FrameTransform(msgspec.Struct):
    """foxglove.FrameTransform: where the child frame is in the parent frame."""

    timestamp: Timestamp
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class PosesInFrame(msgspec.Struct):
    """foxglove.PosesInFrame: poses in one frame."""

    timestamp: Timestamp
    frame_id: str
    poses: list[Pose]


class LocationFix(msgspec.Struct):
    """foxglove.LocationFix: a position on WGS-84 (degrees, metres), with
    heading (radians clockwise from North) and velocity (ENU, m/s)."""

    timestamp: Timestamp
    frame_id: str
    latitude: float
    longitude: float
    altitude: float
    position_covariance: list[float]
    position_covariance_type: PositionCovarianceType
    heading: float
    velocity: Vector3


class Log(msgspec.Struct):
    """foxglove.Log: one log line."""

    timestamp: Timestamp
    level: LogLevel
    message: str
    name: str
    file: str
    line: int
