"""Every mission that collided before the safety monitor (issue 12) is flown
again: it no longer collides. The seeds are the collisions of `panelnav eval
--n 200` on the code before issue 12 (74.0 % reached, 52 collisions; the
generator is deterministic, so `random_mission(seed)` is the very mission the
eval wrote under `failures/`). All 52: seeds 25 and 167, which still collided
with the monitor, no longer do since the map's height fix (a roof looked
down on, and the face below a roof's edge, are seen tops: 167's 202 m box
was raised to 598 m beside the aircraft).

Then the floors' own evaluation, `panelnav eval --n 1000`: the 5 missions
that collided with escapes flown at cruise speed (96.7 % reached) no longer
collide with the slow escapes (97.2 %, 0 collisions); and the 9 missions
that eval leaves unfinished in seeds 0-499 (the floor's `--n 500`
`failures/`: time-outs, every one) are flown to their time limit without a
collision."""

from __future__ import annotations

from pathlib import Path

import pytest

from panelnav.eval_fields import random_mission
from panelnav.fly import fly
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS

COLLIDED_BEFORE = (1, 11, 15, 25, 26, 27, 29, 33, 35, 37, 42, 44, 47, 54, 66, 70, 77, 80, 81, 88, 94, 99, 111, 118,
                   120, 128, 130, 131, 136, 142, 149, 152, 155, 156, 158, 160, 164, 165, 167, 175, 177, 178, 180, 181,
                   185, 186, 187, 188, 189, 192, 193, 199)
COLLIDED_AT_CRUISE_ESCAPES = (339, 403, 421, 696, 867)
UNFINISHED_IN_500 = (35, 160, 199, 213, 254, 408, 412, 469, 471)
BASE = load_scenario(SCENARIOS / "paper-1.yaml")


@pytest.mark.slow
@pytest.mark.parametrize("seed", COLLIDED_BEFORE)
def test_a_mission_that_collided_before_the_monitor_no_longer_collides(seed):
    summary = fly(random_mission(seed, BASE).scenario, seed=seed).summary
    assert summary["outcome"] != "collision" and summary["collisions"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", COLLIDED_AT_CRUISE_ESCAPES)
def test_a_mission_that_collided_with_escapes_at_cruise_speed_no_longer_collides(seed):
    summary = fly(random_mission(seed, BASE).scenario, seed=seed).summary
    assert summary["outcome"] != "collision" and summary["collisions"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", UNFINISHED_IN_500)
def test_a_mission_the_evaluation_leaves_unfinished_flies_its_time_without_a_collision(seed):
    summary = fly(random_mission(seed, BASE).scenario, seed=seed).summary
    assert summary["outcome"] in ("reached", "timeout") and summary["collisions"] == 0


@pytest.mark.slow
def test_the_mission_the_dead_end_climb_flew_into_a_wall_now_reaches_its_goal():
    """`panelnav eval --n 2000` seed 1593: the climb's circle was started 137 m
    short of a thin diagonal wall, and the turn onto it left no escape. The
    circle's way in is now checked (`planner.dead_end.entry_path`): none is
    flown there, and the field reaches the goal, as it did without the climb."""
    summary = fly(random_mission(1593, BASE).scenario, seed=1593).summary
    assert summary["outcome"] == "reached" and summary["collisions"] == 0


@pytest.mark.slow
def test_the_mission_whose_map_merged_a_roof_with_the_wall_beside_it_no_longer_collides():
    """`panelnav eval --n 2000` seed 1880: the aircraft flying 45 m above a 316 m
    roof, the map closed the 40 m gap to the wall beside it and made one box
    657 m tall round the aircraft; no escape was left. With the height split
    (`map.split_height_m`) the roof stays its own box."""
    summary = fly(random_mission(1880, BASE).scenario, seed=1880).summary
    assert summary["outcome"] in ("reached", "timeout") and summary["collisions"] == 0


@pytest.mark.slow
def test_a_waypoint_mission_carried_past_its_goal_by_the_flow_turns_back_and_reaches_every_goal():
    """An independent waypoint mission (`tests/scenarios/waypoints-past-goal.yaml`):
    on the leg to the third goal the flow carried the aircraft 2 km past it
    while a box stayed known, and the time ran out. With the leg restarted
    once the aircraft is 100 m beyond the goal and the field carries it
    farther (`mission.restart_past_goal_m`) every goal is reached, with the
    rule off the mission times out."""
    import msgspec

    scenario = load_scenario(Path(__file__).parent / "scenarios" / "waypoints-past-goal.yaml")
    result = fly(scenario, seed=scenario.seed)
    assert result.summary["outcome"] == "reached" and result.summary["collisions"] == 0
    assert any(e["kind"] == "leg_restarted" for e in result.events)
    off = msgspec.structs.replace(scenario, mission=msgspec.structs.replace(scenario.mission, restart_past_goal_m=None))
    summary = fly(off, seed=scenario.seed).summary
    assert summary["outcome"] == "timeout" and summary["collisions"] == 0
