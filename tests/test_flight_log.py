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
                55.0, "track")
    assert log.vrate_saturated_s == pytest.approx(0.3)  # 2.0, -2.0 and 3.3 sit at the 2 m/s limit, 1.99 does not
    row = dict(zip(LOG_COLUMNS, result.rows[0], strict=True))
    assert row["heading_deg"] == pytest.approx(90.0) and row["ref_heading_deg"] == pytest.approx(180.0)
    assert (row["scan_hits"], row["known_boxes"], row["goal_index"], row["autopilot_mode"]) == (7, 2, 1, "track")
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
    assert result.box_history[1]["boxes"] == [{"center": [0.0, 0.0], "size": [10.0, 20.0], "height": 30.0,
                                               "yaw_deg": 0.0}]
