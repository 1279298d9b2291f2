"""Parameters declared once (bridge.params): the bounds a file is decoded
with are the bounds a struct built in code is checked against."""

from __future__ import annotations

import msgspec
import pytest

from bridge.params import describe
from panelnav.errors import ConfigError
from panelnav.scenario import PlannerSpec, load_scenario
from planner import FieldParams
from tests.conftest import SCENARIOS


def test_field_params_decoded_and_built_share_one_set_of_bounds():
    with pytest.raises(msgspec.ValidationError, match="safety_ratio"):
        msgspec.convert({"safety_ratio": 1.0}, FieldParams)
    with pytest.raises(ValueError, match=r"FieldParams.safety_ratio must be a finite number > 0.0 and < 1.0"):
        FieldParams(safety_ratio=1.0)
    with pytest.raises(ValueError, match=r"subdivide must be 2 values, each an integer >= 1 and <= 50"):
        FieldParams(subdivide=(51, 1))
    assert msgspec.convert({"subdivide": [3, 2]}, FieldParams).subdivide == (3, 2)


def test_every_field_parameter_has_a_sentence():
    rows = {name: (bounds, sentence) for name, bounds, sentence, _ in describe(FieldParams)}
    assert rows["U"] == ("a finite number >= 0.0", "uniform-flow strength (paper: 900)")
    assert all(sentence for name, (_, sentence) in rows.items() if name != "subdivide")


def test_the_wingspan_comes_from_the_aircraft_file(tmp_path):
    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    assert sc.planner.wingspan == sc.aircraft_params.wingspan_m == sc.planner.field_params().wingspan
    assert PlannerSpec().wingspan is None  # until a loader knows the aircraft
    text = (SCENARIOS / "paper-1.yaml").read_text().replace("safety_ratio: 0.9", "safety_ratio: 1.5")
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(ConfigError, match=r"planner\.safety_ratio"):
        load_scenario(tmp_path / "bad.yaml")


def test_safety_timings_are_scenario_sections_with_bounds(tmp_path):
    from panelnav.processes import scenario_bus

    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    assert (sc.gs.watchdog_s, sc.gs.command_period_s, sc.vehicle.lost_link_s, sc.bus.lease_s) == (1.0, 0.1, 3.0, 2.0)
    assert scenario_bus(sc, None, "planner", 7447).lease_ms == 2000
    text = (SCENARIOS / "paper-1.yaml").read_text()
    sections = "gs: {watchdog_s: 2.5}\nvehicle: {lost_link_s: 5}\nbus: {lease_s: 4}\n"
    (tmp_path / "timings.yaml").write_text(text + sections)
    sc = load_scenario(tmp_path / "timings.yaml")
    assert (sc.gs.watchdog_s, sc.vehicle.lost_link_s) == (2.5, 5.0)
    assert scenario_bus(sc, None, "gs", 7447).lease_ms == 4000
    for bad, key in (("gs: {watchdog_s: 0}", "gs.watchdog_s"), ("vehicle: {lost_link_s: 100}", "vehicle.lost_link_s"),
                     ("bus: {lease_s: 0.1}", "bus.lease_s")):
        (tmp_path / "bad.yaml").write_text(text + bad + "\n")
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load_scenario(tmp_path / "bad.yaml")


@pytest.mark.parametrize(("section", "field", "bad"), [
    ("ground_station.station:StationParams", "watchdog_s", 0.0),
    ("ground_station.station:StationParams", "command_period_s", 2.0),
    ("sim_vehicle.simulation:VehicleParams", "lost_link_s", 100.0),
    ("bridge.bus:BusParams", "lease_s", 0.1),
    ("planner.mission:MissionParams", "guidance_rate_hz", 0.0),
    ("planner.safety:SafetyParams", "margin_m", 1.0),
    ("planner.local_map:MapParams", "min_fill", float("nan")),
    ("sim_vehicle.range_finder:SensorParams", "dropout", 1.0),
])
def test_a_section_built_in_code_is_held_to_the_bounds_its_file_is_decoded_with(section, field, bad):
    import importlib

    module, name = section.split(":")
    cls = getattr(importlib.import_module(module), name)
    with pytest.raises(msgspec.ValidationError, match=field):  # from a file
        msgspec.convert({field: bad}, cls)
    with pytest.raises(ValueError, match=rf"{name}\.{field} must be"):  # built in code: the same bounds
        cls(**{field: bad})
    cls()  # the defaults are inside them
