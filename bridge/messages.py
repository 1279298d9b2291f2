"""Messages: the source of truth for what crosses the bus.

Every message carries ``schema`` (the version below), the ``vehicle`` id, a
sequence number ``seq`` and ``t``, vehicle time in seconds (services judge
freshness by it, so a sped-up run behaves as the same run in real time).
Fields that carry a unit say it in their name. The wire format is MessagePack
with the message type as a tag, decoded and validated in one pass by msgspec;
`decode` then checks what types cannot say (finite numbers, ranges) and
raises `MessageError` for anything unusable, so a subscriber can count the
reject and go on.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np

SCHEMA_VERSION = 1

NonNeg = Annotated[float, msgspec.Meta(ge=0.0)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]


class MessageError(ValueError):
    """A payload that is not a valid message: undecodable, wrong schema
    version, non-finite or out-of-range values. ``reason`` is short and loggable."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class Header(msgspec.Struct, tag_field="type", forbid_unknown_fields=True, kw_only=True):
    schema: int = SCHEMA_VERSION
    vehicle: str
    seq: Annotated[int, msgspec.Meta(ge=0)]
    t: NonNeg


class State(Header, tag="state"):
    """Vehicle state, the same from the simulator and the MAVLink bridge (ENU, SI)."""

    position_m: Vec3
    velocity_mps: Vec3
    heading_rad: Annotated[float, msgspec.Meta(ge=0.0, lt=2 * math.pi)]
    airspeed_mps: NonNeg
    vrate_mps: float
    bank_rad: float = 0.0
    mode: str = ""
    """The autopilot's own mode name, in the autopilot's vocabulary:
    ArduPilot's names ("GUIDED", "LOITER", ...; the simulator's emulator uses
    the same two for the same behaviour) or PX4's through the MAVLink bridge. Not the ground station's mode and not the
    planner's state (those are events). Free text on purpose: see the README
    (State.mode)."""
    armed: bool = True
    scan_t: float | None = None
    """Vehicle time of the newest `Detections` sent before this state (None:
    no range finder on this link); lets a lockstep planner know a scan is
    still in flight."""


class Detections(Header, tag="detections"):
    """One range-finder scan: per hit, beam azimuth/elevation (rad, relative to
    heading), range and hit point; with the sensor pose and fan geometry."""

    origin_m: Vec3
    heading_rad: float
    azimuth_rad: list[float]
    elevation_rad: list[float]
    range_m: list[NonNeg]
    points_m: list[Vec3]
    max_range_m: Annotated[float, msgspec.Meta(gt=0.0)]
    elevation_min_rad: float
    elevation_max_rad: float
    azimuth_min_rad: float
    resolution_rad: Annotated[float, msgspec.Meta(gt=0.0, le=math.pi / 6)]


class Guidance(Header, tag="guidance"):
    """The planner's reference (paper Eq. 25–26)."""

    heading_rad: Annotated[float, msgspec.Meta(ge=0.0, lt=2 * math.pi)]
    vrate_mps: float
    airspeed_mps: Annotated[float, msgspec.Meta(gt=0.0)]
    goal_index: int = 0
    known_boxes: int = 0
    complete: bool = False


CommandSource = Literal["planner", "pilot", "hold", "emergency"]
"""Who a command comes from: the planner's guidance, the pilot, the station's
watchdog hold, or an escape manoeuvre relayed in the station's EMERGENCY mode."""


class Command(Header, tag="command"):
    """What the ground station sends the autopilot; `ground_station.Station`
    decides it, the service only publishes it."""

    heading_rad: Annotated[float, msgspec.Meta(ge=0.0, lt=2 * math.pi)]
    vrate_mps: float
    airspeed_mps: Annotated[float, msgspec.Meta(gt=0.0)]
    source: CommandSource


class BoxSpec(msgspec.Struct, forbid_unknown_fields=True):
    center_m: Annotated[list[float], msgspec.Meta(min_length=2, max_length=2)]
    size_m: Annotated[list[Annotated[float, msgspec.Meta(gt=0.0)]], msgspec.Meta(min_length=2, max_length=2)]
    height_m: Annotated[float, msgspec.Meta(gt=0.0)]
    yaw_deg: float = 0.0


class KnownBoxes(Header, tag="map"):
    boxes: list[BoxSpec]


class Goal(Header, tag="goal"):
    position_m: Vec3


class Event(Header, tag="event"):
    """Something that happened: mode changes, alarms, rejects."""

    kind: str
    detail: str = ""
    level: Literal["info", "warning", "alarm"] = "info"


Message = State | Detections | Guidance | Command | KnownBoxes | Goal | Event

def _enc_hook(value: object) -> object:
    """numpy scalars and arrays (what the cores compute in) encode as plain numbers and lists."""
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return tolist()
    raise NotImplementedError(f"cannot encode {type(value).__name__}")  # msgspec's enc_hook protocol


_encoder = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_decoder = msgspec.msgpack.Decoder(Message)
_typed_decoders: dict[type, msgspec.msgpack.Decoder] = {}


def encode(message: Message) -> bytes:
    """Serialise, after the very checks a receiver applies (the bytes are
    decoded once more), so nothing invalid leaves.

    Raises:
        MessageError: the message would be rejected by `decode`.
    """
    _check(message)
    payload = _encoder.encode(message)
    decode(payload, type(message))
    return payload


def decode(payload: bytes, expected: type | None = None) -> Message:
    """Decode and validate one payload; ``expected`` narrows the accepted type.

    Raises:
        MessageError: undecodable, wrong type or schema version, non-finite or
            out-of-range values.
    """
    try:
        if expected is None:
            message = _decoder.decode(payload)
        else:
            decoder = _typed_decoders.get(expected)
            if decoder is None:
                decoder = _typed_decoders.setdefault(expected, msgspec.msgpack.Decoder(expected))
            message = decoder.decode(payload)
    except msgspec.ValidationError as exc:
        raise MessageError(f"invalid message: {exc}") from None
    except msgspec.DecodeError as exc:
        raise MessageError(f"undecodable payload: {exc}") from None
    _check(message)
    return message


def _check(message: Message) -> None:
    if message.schema != SCHEMA_VERSION:
        raise MessageError(f"schema version {message.schema}, expected {SCHEMA_VERSION}")
    for name in message.__struct_fields__:
        value = getattr(message, name)
        if not _finite(value):
            raise MessageError(f"{type(message).__name__}.{name} is not finite")
    if isinstance(message, Detections):
        _check_scan(message)


def _check_scan(m: Detections) -> None:
    """A scan's geometry must hold together: the map indexes its beams by it."""
    n = len(m.range_m)
    if not (len(m.azimuth_rad) == len(m.elevation_rad) == len(m.points_m) == n):
        raise MessageError("Detections: per-hit lists differ in length")
    if not (-math.pi / 2 <= m.elevation_min_rad < m.elevation_max_rad <= math.pi / 2
            and -math.pi <= m.azimuth_min_rad <= 0.0):
        raise MessageError("Detections: the fan's limits are not a fan (elevation within ±90°, min < max; "
                           "azimuth_min within [-180°, 0])")
    if n:
        slack = m.resolution_rad
        az, el = np.asarray(m.azimuth_rad), np.asarray(m.elevation_rad)
        if (az.min() < m.azimuth_min_rad - slack or az.max() > math.pi or el.min() < m.elevation_min_rad - slack
                or el.max() > m.elevation_max_rad + slack):
            raise MessageError("Detections: a hit's beam lies outside the fan it claims")


def _finite(value: object) -> bool:
    if isinstance(value, float | int) and not isinstance(value, bool):
        return math.isfinite(value)
    if hasattr(value, "dtype"):  # numpy scalar or array
        return bool(np.all(np.isfinite(value)))
    if isinstance(value, list):
        if not value:
            return True
        try:  # numeric lists (the bulk of a scan) are checked at C speed
            return bool(np.isfinite(np.asarray(value, dtype=float)).all())
        except (TypeError, ValueError):
            return all(_finite(v) for v in value)
    if isinstance(value, msgspec.Struct):
        return all(_finite(getattr(value, f)) for f in value.__struct_fields__)
    return True
