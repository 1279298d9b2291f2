"""Scenario files (`configs/scenarios/*.yaml`): obstacles, leg and planner tuning.

Decoded and validated in one pass with msgspec: a wrong type, a missing key,
an unknown key or a value out of bounds is a `ConfigError` naming the file,
the key path and what was expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import msgspec

from bridge.bus import BusParams
from bridge.params import check_bounds
from ground_station.station import StationParams
from panelnav.config_io import decode_yaml_file
from panelnav.errors import ConfigError
from planner import Box, FieldParams
from planner.local_map import MapParams
from planner.mission import MissionParams
from planner.safety import FixedWingModel
from sim_vehicle.aircraft import AircraftParams
from sim_vehicle.range_finder import SensorParams
from sim_vehicle.simulation import VehicleParams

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
    """A box as in the planner API: footprint centre (E, N), (length, width), height, yaw.

    The file form of a box: scenario files, and the flight's ``boxes.jsonl``
    (so a box the map held can be pasted into a scenario). In memory a box
    is a `planner.Box`; on the bus a `bridge.messages.BoxSpec`."""

    center: Vec2
    size: Annotated[list[Positive], msgspec.Meta(min_length=2, max_length=2)]
    height: Positive
    yaw_deg: float = 0.0

    def box(self) -> Box:
        return Box(tuple(self.center), tuple(self.size), self.height, self.yaw_deg)

    @classmethod
    def of(cls, box: Box, ndigits: int = 2) -> ObstacleSpec:
        """``box`` in file form, rounded to ``ndigits`` decimals (centimetres: what a log needs)."""
        return cls([round(v, ndigits) for v in box.center], [round(v, ndigits) for v in box.size],
                   round(box.height, ndigits), round(box.yaw_deg, ndigits))


class PlannerSpec(FieldParams, frozen=True, forbid_unknown_fields=True):
    """The ``planner`` section: `planner.FieldParams` (its fields, bounds and
    sentences), the wingspan taken from the aircraft file, and the vertical-rate limit."""

    wingspan: Annotated[float, msgspec.Meta(ge=0.0)] | None = None
    """Obstacle expansion b (m, Eq. 23); leave it out: the loader sets the aircraft's ``wingspan_m``."""
    vrate_limit_mps: Annotated[float, msgspec.Meta(
        ge=0.0, description="limit of the reference's vertical rate (Eq. 26; the aircraft's may be lower)")] = 3.3

    def __post_init__(self) -> None:
        if self.wingspan is not None:
            check_bounds(self)

    def field_params(self) -> FieldParams:
        return FieldParams(**{name: getattr(self, name) for name in FieldParams.__struct_fields__})


class WindSpec(msgspec.Struct, forbid_unknown_fields=True):
    """Mean wind, the vector the air moves along (ENU, m/s)."""

    mean_mps: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])


class TurbulenceSpec(msgspec.Struct, forbid_unknown_fields=True):
    """Dryden turbulence (MIL-F-8785C low altitude); w20 = wind speed at 20 ft."""

    w20_mps: NonNegative = 0.0


class Scenario(msgspec.Struct, forbid_unknown_fields=True):
    """One mission: where, what is in the way, where to go, how to plan and fly."""

    name: str
    home: Home
    start: Start
    goals: Annotated[list[Vec3], msgspec.Meta(min_length=1)]
    obstacles: list[ObstacleSpec] = msgspec.field(default_factory=list)
    planner: PlannerSpec = msgspec.field(default_factory=PlannerSpec)
    description: str = ""
    aircraft: str = "antex-x02"  # a name in configs/aircraft/, or a path relative to this file
    wind: WindSpec = msgspec.field(default_factory=WindSpec)
    turbulence: TurbulenceSpec = msgspec.field(default_factory=TurbulenceSpec)
    sensor: SensorParams = msgspec.field(default_factory=SensorParams)
    map: MapParams = msgspec.field(default_factory=MapParams)
    mission: MissionParams = msgspec.field(default_factory=MissionParams)
    gs: StationParams = msgspec.field(default_factory=StationParams)
    vehicle: VehicleParams = msgspec.field(default_factory=VehicleParams)
    bus: BusParams = msgspec.field(default_factory=BusParams)
    time_limit_s: Annotated[float, msgspec.Meta(gt=0.0, le=86400.0)] = 600.0
    seed: int = 0
    source: str = ""  # the file it was read from (set by the loader)
    aircraft_params: AircraftParams | None = None  # resolved by the loader

    def boxes(self) -> list[Box]:
        return [o.box() for o in self.obstacles]

    def vrate_limit_mps(self) -> float:
        """The vertical-rate limit references and commands are held to: the
        planner's or the aircraft's, whichever is lower."""
        assert self.aircraft_params is not None, "load scenarios with panelnav.scenario.load_scenario"
        return min(self.planner.vrate_limit_mps, self.aircraft_params.vrate_limit_mps)


AIRCRAFT_DIR = Path(__file__).resolve().parents[1] / "configs" / "aircraft"
"""The source tree's aircraft files (a checkout, or an editable install)."""


def resolve_aircraft(value: str, base: Path) -> Path:
    """An aircraft reference: a bare name is a file in configs/aircraft/ — the one
    beside the scenario's folder (configs/scenarios/ → configs/aircraft/, which is
    where an installed package, as in the container image, finds it), else the
    source tree's; anything else is a path relative to the scenario's folder."""
    if "/" not in value and not value.endswith((".yaml", ".yml")):
        beside = base.resolve().parent / "aircraft" / f"{value}.yaml"
        return beside if beside.exists() else AIRCRAFT_DIR / f"{value}.yaml"
    return (base / value).resolve()


def load_aircraft(path: str | Path) -> AircraftParams:
    """Read an aircraft file (`configs/aircraft/*.yaml`); errors name the file and the key."""
    params = decode_yaml_file(path, AircraftParams)
    if not params.stall_speed_mps < params.cruise_airspeed_mps <= params.max_speed_mps:
        raise ConfigError(f"{path}: key 'cruise_airspeed_mps': expected stall_speed_mps < cruise <= max_speed_mps")
    return params


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file and the aircraft file it names
    (relative to the scenario's folder).

    Raises:
        ConfigError: unreadable file, invalid YAML, or a value that does not
            fit the schema (the message names file and key).
    """
    path = Path(path)
    scenario = decode_yaml_file(path, Scenario)
    scenario.aircraft_params = load_aircraft(resolve_aircraft(scenario.aircraft, path.parent))
    if scenario.planner.wingspan is None:
        scenario.planner = msgspec.structs.replace(scenario.planner, wingspan=scenario.aircraft_params.wingspan_m)
    try:
        scenario.boxes()
        scenario.planner.field_params()
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    scenario.source = str(path)
    if scenario.mission.safety.model is None:  # the monitor predicts with the aircraft flown
        scenario.mission = msgspec.structs.replace(scenario.mission, safety=msgspec.structs.replace(
            scenario.mission.safety, model=safety_model(scenario.aircraft_params)))
    return scenario


def safety_model(ap: AircraftParams) -> FixedWingModel:
    """The safety monitor's prediction model for an aircraft file."""
    return FixedWingModel(wingspan_m=ap.wingspan_m, max_bank_deg=ap.max_bank_deg,
                          max_roll_rate_dps=ap.max_roll_rate_dps, bank_time_constant_s=ap.bank_time_constant_s,
                          heading_gain_per_s=ap.heading_gain_per_s, vrate_limit_mps=ap.vrate_limit_mps,
                          vrate_time_constant_s=ap.vrate_time_constant_s, stall_speed_mps=ap.stall_speed_mps,
                          min_airspeed_mps=ap.min_airspeed_mps,
                          airspeed_time_constant_s=ap.airspeed_time_constant_s,
                          turn_efficiency=ap.turn_efficiency)
