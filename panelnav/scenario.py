"""Scenario files (`configs/scenarios/*.yaml`): obstacles, leg and planner tuning.

Decoded and validated in one pass with msgspec: a wrong type, a missing key,
an unknown key or a value out of bounds is a `ConfigError` naming the file,
the key path and what was expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import msgspec

from panelnav.errors import ConfigError
from planner import Box, FieldParams

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], msgspec.Meta(min_length=2, max_length=2)]


class Home(msgspec.Struct, forbid_unknown_fields=True):
    """Geodetic origin of the local ENU frame."""

    lat_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)]
    alt_m: float = 0.0


class Start(msgspec.Struct, forbid_unknown_fields=True):
    """Initial state: position (ENU, m), heading (deg clockwise from North), IAS."""

    position_m: Vec3
    heading_deg: Annotated[float, msgspec.Meta(ge=0.0, lt=360.0)] = 0.0
    airspeed_mps: Positive = 22.0


class ObstacleSpec(msgspec.Struct, forbid_unknown_fields=True):
    """A box as in the planner API: footprint centre (E, N), (length, width), height, yaw."""

    center: Vec2
    size: Annotated[list[Positive], msgspec.Meta(min_length=2, max_length=2)]
    height: Positive
    yaw_deg: float = 0.0


class PlannerSpec(msgspec.Struct, forbid_unknown_fields=True):
    """Potential-field tuning (paper Sec. 3.3); see `planner.FieldParams`."""

    U: NonNegative = 900.0
    alpha: Positive = 100.0
    safety_ratio: Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)] = 0.5
    wingspan: NonNegative = 2.415
    subdivide: Annotated[list[Annotated[int, msgspec.Meta(ge=1, le=50)]],
                         msgspec.Meta(min_length=2, max_length=2)] = msgspec.field(
        default_factory=lambda: [1, 1])
    lambda_g_empty: Positive = 1000.0
    vrate_limit_mps: NonNegative = 3.3

    def field_params(self) -> FieldParams:
        return FieldParams(U=self.U, alpha=self.alpha, safety_ratio=self.safety_ratio,
                           wingspan=self.wingspan, subdivide=(self.subdivide[0], self.subdivide[1]),
                           lambda_g_empty=self.lambda_g_empty)


class Scenario(msgspec.Struct, forbid_unknown_fields=True):
    """One mission: where, what is in the way, where to go, how to plan."""

    name: str
    home: Home
    start: Start
    goals: Annotated[list[Vec3], msgspec.Meta(min_length=1)]
    obstacles: list[ObstacleSpec] = msgspec.field(default_factory=list)
    planner: PlannerSpec = msgspec.field(default_factory=PlannerSpec)
    description: str = ""

    def boxes(self) -> list[Box]:
        return [Box(tuple(o.center), tuple(o.size), o.height, o.yaw_deg) for o in self.obstacles]


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file.

    Raises:
        ConfigError: unreadable file, invalid YAML, or a value that does not
            fit the schema (the message names file and key).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read scenario file ({exc.strerror})") from None
    try:
        scenario = msgspec.yaml.decode(raw, type=Scenario)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{path}: {_explain(str(exc))}") from None
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    try:
        scenario.boxes()
        scenario.planner.field_params()
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return scenario


def _explain(message: str) -> str:
    """msgspec says 'Expected `float`, got `str` - at `$.obstacles[0].height`';
    put the key first, as a person reads it."""
    if " - at `$" in message:
        what, _, where = message.partition(" - at `$")
        key = where.rstrip("`").lstrip(".") or "(top level)"
        return f"key '{key}': {what}"
    return message
