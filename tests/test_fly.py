"""`panelnav fly` on the paper's three obstacle sets: the behaviour the paper
reports (Sec. 4.2), checked on the summary and the log."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from panelnav.fly import fly
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS


@pytest.fixture(scope="module")
def flights():
    return {name: fly(load_scenario(SCENARIOS / f"{name}.yaml")) for name in ("paper-1", "paper-2", "paper-3")}


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_paper_set_reaches_the_goal_without_collision_above_stall(flights, name):
    result = flights[name]
    s = result.summary
    wingspan = result.scenario.aircraft_params.wingspan_m
    assert s["reached_goal"] is True
    assert s["collisions"] == 0
    assert s["min_clearance_m"] >= wingspan / 2
    assert s["min_airspeed_mps"] > s["stall_speed_mps"]
    assert s["max_abs_vrate_mps"] <= 3.3 + 1e-9
    for key in ("time_s", "path_length_m", "vrate_saturated_s"):
        assert s[key] > 0


@pytest.mark.parametrize(("name", "cross_wall_north"), [("paper-2", -1250.0), ("paper-3", -1270.0)])
def test_blocked_corridor_makes_the_uav_turn_back_before_crossing(flights, name, cross_wall_north):
    """Sets 2 and 3: while the UAV is still north of the cross wall the
    planner's reference reverses (points within 60° of North) and the UAV turns
    away from the wall (at least 90° off South), as in paper Figs. 15 and 17.
    On set 3 the paper's UAV finds the gap during that turn ("in this
    maneuver ... detects a free space ... and is directed through it"), so
    its heading need not come round to North itself."""
    r = flights[name]
    north, heading, ref = r.column("north_m"), r.column("heading_deg"), r.column("ref_heading_deg")
    before = north > cross_wall_north

    def off_north(deg):
        return np.abs(((deg + 180.0) % 360.0) - 180.0)

    first_south = int(np.argmax(north < cross_wall_north - 60.0))
    assert first_south > 0
    assert np.any((off_north(ref) < 60.0)[:first_south] & before[:first_south])
    assert np.any((off_north(heading) <= 90.0)[:first_south] & before[:first_south])


def test_set_one_passes_beside_the_tall_obstacle_and_over_the_wide_one(flights):
    r = flights["paper-1"]
    east, north, up = r.column("east_m"), r.column("north_m"), r.column("up_m")
    tall, wide = r.scenario.boxes()[0], r.scenario.boxes()[1]
    near_tall = np.abs(north - tall.center[1]) < 60
    assert np.all(up[near_tall] < tall.height)  # did not overfly the 500 m one
    over_wide = wide.contains(np.column_stack((east, north, np.zeros_like(up) + 1.0)))
    assert over_wide.any() and np.all(up[over_wide] > wide.height)  # flew over the wide one


def test_heading_and_vrate_lag_their_references(flights):
    """Fig. 14: the actual values follow the references with a delay."""
    r = flights["paper-1"]
    ref, actual = r.column("ref_vrate_mps"), r.column("vrate_mps")
    lags = range(0, 40)
    scores = [np.corrcoef(ref[: len(ref) - k], actual[k:])[0, 1] for k in lags]
    assert int(np.argmax(scores)) > 0


def test_same_seed_same_flight_and_turbulence_changes_it():
    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    a, b, c = fly(sc, seed=5), fly(sc, seed=5), fly(sc, seed=6)
    assert a.summary == b.summary
    assert a.summary["path_length_m"] != c.summary["path_length_m"]


def test_fly_cli_writes_log_summary_and_figures(tmp_path):
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "panelnav.cli", "fly", str(SCENARIOS / "paper-3.yaml"),
                             "--out", str(out)], capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in ("reached_goal", "time_s", "path_length_m", "min_clearance_m", "min_airspeed_mps",
                "max_abs_vrate_mps", "collisions", "vrate_saturated_s"):
        assert key in summary
    header = (out / "flight.csv").read_text().splitlines()[0].split(",")
    assert {"t_s", "east_m", "north_m", "up_m", "ref_heading_deg", "heading_deg"} <= set(header)
    for png in ("top.png", "side.png", "references.png"):
        assert (out / png).stat().st_size > 1000
    (out / "top.png").unlink()
    replot = subprocess.run([sys.executable, "-m", "panelnav.cli", "plot", str(out)], capture_output=True,
                            text=True, timeout=120, check=False)
    assert replot.returncode == 0 and (out / "top.png").exists()
    missing = subprocess.run([sys.executable, "-m", "panelnav.cli", "plot", str(tmp_path / "none")],
                             capture_output=True, text=True, timeout=60, check=False)
    assert missing.returncode == 2 and "Traceback" not in missing.stderr
    assert math.isfinite(summary["time_s"])


def _wall_ahead(distance_m: float):
    """paper-1's aircraft heading south at 180 m, a 1,000 m tall wall 2 km wide
    ``distance_m`` ahead of it, the goal behind the wall."""
    import msgspec

    from panelnav.scenario import ObstacleSpec

    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    wall = ObstacleSpec(center=[0.0, -distance_m - 10.0], size=[2000.0, 20.0], height=1000.0, yaw_deg=0.0)
    return msgspec.structs.replace(sc, obstacles=[wall], time_limit_s=120.0,
                                   turbulence=msgspec.structs.replace(sc.turbulence, w20_mps=0.0))


def test_a_flight_into_a_wall_ends_at_first_contact_as_a_collision():
    """Too close to turn away (40 m, half a turn radius): the flight ends at the
    wall's face, the goal is not reached, and the outcome says so."""
    result = fly(_wall_ahead(40.0))
    s = result.summary
    assert s["outcome"] == "collision" and s["reached_goal"] is False and s["collisions"] == 1
    north = result.column("north_m")
    # it stopped at the north face (within one 50 Hz step, ~0.5 m), not behind the wall (-40 … -60 m)
    assert result.column("clearance_m")[-1] == 0.0
    assert -41.0 <= north[-1] <= -40.0 + 1e-6
    assert s["time_s"] < 10.0


def test_outcome_is_reached_for_a_clean_flight(flights):
    assert flights["paper-3"].summary["outcome"] == "reached"


@pytest.mark.parametrize("name", ["paper-2", "paper-3"])
def test_an_aircraft_that_turns_wider_than_its_bank_says_is_learned_and_still_flown_clear(name):
    """An airframe turning at 0.70 of g tan(bank)/V (what ArduPlane SITL's plane
    flies): the safety monitor measures that ratio in flight and predicts with
    it, and the paper's corridor sets are still reached without contact."""
    import msgspec

    sc = load_scenario(str(SCENARIOS / f"{name}.yaml"))
    assert sc.aircraft_params is not None
    slipping = msgspec.structs.replace(sc, aircraft_params=msgspec.structs.replace(sc.aircraft_params,
                                                                                  turn_efficiency=0.70))
    summary = fly(slipping).summary
    assert summary["outcome"] == "reached" and summary["collisions"] == 0
    # learned by a smoother that starts at 1.0: set 3 through its gap banks for less time (0.724 measured)
    assert summary["safety"]["turn_factor"] == pytest.approx(0.70, abs=0.03)


def test_an_aircraft_on_the_stagnation_line_of_a_wall_met_dead_ahead_turns_the_tie_s_way():
    """Issue 14: set 3's cross wall is first seen as far to either side of the
    track, so the flow reverses on a stagnation line, and an aircraft flying
    exactly on it (the simulator's, on the start's track) turned the way
    round-off said: west, into the closed end and a loop back (3,491 m). It
    now turns the reversal's tie side (`planner.reversal`, left), the way the
    flow swings an aircraft a metre or three east of the line (ArduPlane SITL
    met it 6 m east), through the gap: the same path to within 5 %. With the
    rule off (``mission.reversal_deg: 0``) the start on the line loops
    (3,491 m) where the ones 1 m and 3 m east take the gap (2,244 / 2,235 m)."""
    import msgspec

    sc = load_scenario(str(SCENARIOS / "paper-3.yaml"))
    paths = []
    for east in (0.0, 1.0, 3.0):
        start = msgspec.structs.replace(sc.start, position_m=[east, 0.0, sc.start.position_m[2]])
        summary = fly(msgspec.structs.replace(sc, start=start)).summary
        assert summary["outcome"] == "reached" and summary["collisions"] == 0
        paths.append(summary["path_length_m"])
    assert max(paths) / min(paths) < 1.05, paths


def test_set_two_s_dead_end_is_left_over_the_cross_wall_from_starts_that_used_to_leave_it_every_way():
    """Issue 14: in set 2's pocket the field climbs in turns and leaves over whichever
    wall it faces when high enough, so starts 30 m and 6° apart, and an airframe
    turning at 0.70 of its bank's rate (ArduPlane SITL's), left it over box 0, box
    1, round or over box 2 (measured with ``mission.dead_end_ceiling_m: 0``, in
    this order). The climb out (`planner.dead_end`) circles climbing until above the
    wall, level until it faces the goal, crosses it there and descends at the goal:
    box 2, the cross wall, from each, as the paper's aircraft (Figs. 15-16); and
    from the two starts 30 m apart of the same airframe, paths within 5 % of each
    other (they were 4,566 and 5,089 m when the circle climbed on to the end of
    its lap and the field lost the height)."""
    import msgspec

    from tests.sitl import choices

    sc = load_scenario(str(SCENARIOS / "paper-2.yaml"))
    assert sc.aircraft_params is not None
    paths = []
    for east, turn, efficiency in ((0.0, 0.0, 1.0), (-30.0, 0.0, 1.0), (0.0, 6.0, 0.70), (0.0, 0.0, 0.70)):
        start = msgspec.structs.replace(sc.start, position_m=[east, 0.0, sc.start.position_m[2]],
                                        heading_deg=sc.start.heading_deg + turn)
        aircraft = msgspec.structs.replace(sc.aircraft_params, turn_efficiency=efficiency)
        result = fly(msgspec.structs.replace(sc, start=start, aircraft_params=aircraft))
        assert result.summary["outcome"] == "reached" and result.summary["collisions"] == 0
        track = np.column_stack([result.column(k) for k in ("east_m", "north_m", "up_m")])
        assert choices(result.scenario, track) == {2}, (east, turn, efficiency)
        if efficiency == 1.0:
            paths.append(result.summary["path_length_m"])
    assert max(paths) / min(paths) < 1.05, paths
