"""The one flight-log builder of `fly` and `up` (panelnav.fly.FlightLog)."""

from __future__ import annotations

import math

import pytest

from panelnav.fly import LOG_COLUMNS, FlightLog, FlightResult, guidance_step_s
from panelnav.scenario import load_scenario
from planner import Box
from tests.conftest import SCENARIOS


def test_rows_follow_the_columns_and_saturation_counts_against_the_given_limit():
    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    result = FlightResult(sc)
    log = FlightLog(result, vrate_limit_mps=2.0, step_s=guidance_step_s(sc))
    assert guidance_step_s(sc) == pytest.approx(0.1)
    for vrate in (2.0, -2.0, 1.99, 3.3):
        log.row(1.0, (1.0, 2.0, 3.0), math.pi / 2, 22.0, 0.5, 0.1, (math.pi, vrate, 22.0), (0.0, 1.0, 23.0), 7, 2, 1,
                55.0, "GUIDED")
    assert log.vrate_saturated_s == pytest.approx(0.3)  # 2.0, -2.0 and 3.3 sit at the 2 m/s limit, 1.99 does not
    row = dict(zip(LOG_COLUMNS, result.rows[0], strict=True))
    assert row["heading_deg"] == pytest.approx(90.0) and row["ref_heading_deg"] == pytest.approx(180.0)
    assert (row["scan_hits"], row["known_boxes"], row["goal_index"], row["autopilot_mode"]) == (7, 2, 1, "GUIDED")
    assert row["cmd_airspeed_mps"] == 23.0 and row["up_m"] == 3.0


def test_the_box_history_records_changes_only():
    result = FlightResult(load_scenario(SCENARIOS / "paper-1.yaml"))
    log = FlightLog(result, 3.3, 0.1)
    a = [Box((0.0, 0.0), (10.0, 20.0), 30.0)]
    log.boxes(0.0, [])
    log.boxes(0.1, [])
    log.boxes(0.2, a)
    log.boxes(0.3, list(a))
    assert [e["t_s"] for e in result.box_history] == [0.0, 0.2]
    assert result.box_history[1]["boxes"] == a


def test_the_boxes_a_flight_log_writes_are_scenario_obstacles_and_the_bus_form_round_trips(tmp_path):
    import json

    import msgspec

    from bridge.messages import KnownBoxes, decode, encode
    from panelnav.flight_io import write_flight
    from panelnav.scenario import ObstacleSpec
    from planner.obstacles import box_from_spec, box_spec

    box = Box((12.3456, -800.004), (200.0, 40.5), 301.25, 17.5)
    result = FlightResult(load_scenario(SCENARIOS / "paper-1.yaml"))
    FlightLog(result, 3.3, 0.1).boxes(1.0, [box])
    result.summary = {}
    out = write_flight(result, tmp_path / "flight")
    entry = json.loads((out / "boxes.jsonl").read_text().splitlines()[0])
    written = msgspec.convert(entry["boxes"], list[ObstacleSpec])[0]  # what a scenario file accepts
    assert written.box() == Box((12.35, -800.0), (200.0, 40.5), 301.25, 17.5)
    wire = decode(encode(KnownBoxes(vehicle="uav1", seq=1, t=1.0, boxes=[box_spec(box)])), KnownBoxes)
    assert [box_from_spec(b) for b in wire.boxes] == [box]
