"""The climb out of a dead end (`planner.dead_end`): the circle's tracking law,
where it is flown, what is in the way, and when it starts and ends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Box
from planner.dead_end import (
    CIRCLE_CLEAR_MARGINS,
    CIRCLE_TURN_RADII,
    ENTRY_STEP_M,
    FACING_RAD,
    DeadEndClimb,
    entry_path,
    in_the_way,
    loiter_centre,
    loiter_heading,
)

SOUTH = math.pi
WALL = Box((0.0, -1280.0), (600.0, 60.0), 300.0)  # paper-2's cross wall, met heading south


@pytest.mark.parametrize("sign", [1, -1])
@pytest.mark.parametrize("start", [(0.0, 0.0), (400.0, 0.0), (60.0, -30.0)])
def test_an_aircraft_steered_by_the_loiter_heading_settles_on_the_circle_turning_its_way(sign, start):
    """A point flown at 22 m/s, turning at most 15°/s towards the commanded heading,
    ends on the circle (within 5 m of its radius) and goes round it the commanded way."""
    centre, radius, v, dt = np.array([100.0, -100.0]), 150.0, 22.0, 0.1
    x, heading = np.array(start, dtype=float), 0.0
    turned = 0.0
    for k in range(4000):
        error = math.remainder(loiter_heading(x, centre, radius, sign) - heading, 2.0 * math.pi)
        step = max(-math.radians(15.0) * dt, min(math.radians(15.0) * dt, error))
        heading += step
        if k >= 2000:
            turned += step
        x = x + v * dt * np.array([math.sin(heading), math.cos(heading)])
    assert np.linalg.norm(x - centre) == pytest.approx(radius, abs=5.0)
    assert sign * turned > 2.0 * math.pi  # 200 s on the circle: more than a turn, the right way


def test_the_circle_is_flown_beside_the_aircraft_where_it_clears_the_walls():
    """Heading south at a wall 200 m ahead, with nothing else near, the nearest
    centre whose circle keeps clear is the aircraft's own position; with a wall
    close on its right, the centre moves left of it."""
    here = np.array([0.0, -1000.0])
    centre = loiter_centre([WALL], here, SOUTH, 100.0, 30.0)
    assert centre == pytest.approx(here)
    side = Box((-110.0, -900.0), (700.0, 40.0), 300.0, 90.0)  # a wall along the track, 110 m to the west (right)
    centre = loiter_centre([WALL, side], here, SOUTH, 100.0, 30.0)
    assert centre[0] > here[0] + 40.0  # moved east, away from it
    assert min(abs(centre[0] - (-110.0)) - 20.0, abs(centre[1] - (-1250.0))) - 100.0 >= 30.0


def test_the_circle_is_laid_over_ground_the_range_finder_has_swept_not_beside_it():
    """At a wall first met the map knows that wall only: the fan has swept the
    ground it looked at (here a band east of the aircraft's track), and what
    lies beyond is unknown (paper-2's side walls were not mapped yet). The
    circle goes where it lies all over swept ground, where the nearest clear
    centre alone reaches a quarter of its way over unknown ground."""
    here = np.array([2.0, -1071.0])

    def swept(points):
        return (points[..., 0] > -40.0) & (points[..., 0] < 300.0) & (points[..., 1] > -1200.0) \
            & (points[..., 1] < -700.0)

    around = np.linspace(0.0, 2.0 * math.pi, 72, endpoint=False)
    ring = 147.0 * np.column_stack((np.sin(around), np.cos(around)))
    centre = loiter_centre([WALL], here, SOUTH, 147.0, 64.0, swept)
    assert swept(centre + ring).all()
    assert centre[0] > here[0] + 100.0  # east, over the band
    nearest = loiter_centre([WALL], here, SOUTH, 147.0, 64.0)
    assert swept(nearest + ring).mean() < 0.8


def test_what_is_in_the_way_is_what_the_straight_way_to_the_goal_crosses():
    """The cross wall on the way is in it (its height, its far side 310 m on); a box
    200 m beside the way is not, nor one beyond the reach."""
    here, goal = np.array([0.0, -1000.0, 300.0]), np.array([0.0, -2000.0, 150.0])
    beside = Box((250.0, -1500.0), (100.0, 100.0), 600.0)
    far = Box((0.0, -1800.0), (100.0, 100.0), 700.0)
    tallest, farthest, _ = in_the_way([WALL, beside, far], here, goal, 30.0, 500.0)
    assert tallest == 300.0
    assert farthest == pytest.approx(310.0)
    assert in_the_way([beside], here, goal, 30.0, 500.0) == (0.0, 0.0, 0.0)


def _dead_end_climb() -> DeadEndClimb:
    return DeadEndClimb(ceiling_m=450.0, margin_m=32.0, max_s=300.0, reach_m=500.0)


def test_a_wall_whose_top_was_seen_is_climbed_and_one_whose_top_was_not_is_not():
    here = np.array([0.0, -1050.0, 175.0])
    seen = _dead_end_climb()
    assert seen.consider(50.0, [WALL], [WALL], {WALL: 312.0}, here, SOUTH, 1, 100.0)
    assert seen.active and seen.sign == 1
    unseen = _dead_end_climb()  # paper-3: a 1,000 m wall taller than the fan sees
    assert not unseen.consider(50.0, [WALL], [WALL], {}, here, SOUTH, 1, 100.0)
    assert not unseen.active and unseen.used
    too_tall = _dead_end_climb()  # a top seen, but above the ceiling
    assert not too_tall.consider(50.0, [WALL], [WALL], {WALL: 430.0}, here, SOUTH, 1, 100.0)


def test_a_wall_with_a_piece_of_unseen_top_or_below_the_aircraft_is_not_climbed():
    """Every piece of the wall must show a seen top: `panelnav eval` seed 24's
    wall ahead was one low box seen and three pieces held at the fan's top
    (500 m and more), and the circle climbed after them to 874 m. And a wall
    the aircraft is already above did not turn it back (seed 63: a 150 m box
    met at 219 m, with taller ones beyond)."""
    here = np.array([0.0, -1050.0, 175.0])
    piece = Box((400.0, -1280.0), (200.0, 60.0), 500.0)
    assert not _dead_end_climb().consider(50.0, [WALL, piece], [WALL, piece], {WALL: 312.0}, here, SOUTH, 1,
                                          100.0)
    low = Box((0.0, -1280.0), (600.0, 60.0), 150.0)
    above = np.array([0.0, -1050.0, 219.0])
    assert not _dead_end_climb().consider(50.0, [low], [low], {low: 150.0}, above, SOUTH, 1, 100.0)


def test_the_circle_is_left_at_once_where_something_in_the_way_stands_above_the_ceiling():
    """By its seen top where it has one (paper-2's pieces held at 466 m show 312
    m: climbed), by its height where none was seen (a 529 m box: not)."""
    goal = np.array([0.0, -2000.0, 150.0])
    here = np.array([0.0, -1050.0, 200.0])
    held = Box((0.0, -1280.0), (600.0, 60.0), 466.0)
    c = _dead_end_climb()
    assert c.consider(50.0, [held], [held], {held: 312.0}, here, SOUTH, 1, 100.0)
    assert c.step(51.0, here, SOUTH, goal, [held], 3.3, (0.0, 0.0), {held: 312.0}) is not None
    tall = Box((0.0, -1500.0), (100.0, 100.0), 529.0)
    assert c.step(52.0, here, SOUTH, goal, [held, tall], 3.3, (0.0, 0.0), {held: 312.0}) is None
    assert not c.active and c.crossing is None


def test_only_a_leg_s_first_reversal_starts_a_climb_and_a_new_leg_rearms_it():
    here = np.array([0.0, -1050.0, 175.0])
    c = _dead_end_climb()
    assert not c.consider(50.0, [WALL], [WALL], {}, here, SOUTH, 1, 100.0)  # its top not seen yet: not climbed
    assert c.used and not c.consider(51.0, [WALL], [WALL], {WALL: 312.0}, here, SOUTH, 1, 100.0)  # later: no
    c.rearm()
    assert c.consider(52.0, [WALL], [WALL], {WALL: 312.0}, here, SOUTH, 1, 100.0)


def test_the_circle_climbs_at_the_limit_until_above_the_wall_then_levels_off_until_facing_the_goal():
    """Above the wall by the margin it flies the rest of its lap level: climbing on
    until it faces the goal took the aircraft 70-150 m higher, as the lap fell
    (`fly` paper-2 from 17 of 18 starts), and that much more to lose at the goal."""
    goal = np.array([0.0, -2000.0, 150.0])
    c = _dead_end_climb()
    here = np.array([0.0, -1050.0, 175.0])
    assert c.consider(50.0, [WALL], [WALL], {WALL: 312.0}, here, SOUTH, 1, 100.0)
    field = (0.0, -1.0)  # the field turning back north and descending: overridden while circling
    heading, vrate = c.step(51.0, here, SOUTH, goal, [WALL], 3.3, field)
    assert vrate == 3.3
    # just below the wall's top plus the margin: climbing
    assert c.step(59.0, np.array([0.0, -1050.0, 330.0]), 0.0, goal, [WALL], 3.3, field)[1] == 3.3
    # high enough but facing away: still circling, level
    high = np.array([0.0, -1050.0, 340.0])
    assert c.step(60.0, high, 0.0, goal, [WALL], 3.3, field)[1] == 0.0
    assert c.active
    # high enough and facing the goal: the circle is left, straight at the goal, not descending
    heading, vrate = c.step(61.0, high, SOUTH + 0.5 * FACING_RAD, goal, [WALL], 3.3, field)
    assert not c.active
    assert heading == pytest.approx(SOUTH) and vrate == 0.0
    # still over the wall: on straight
    assert c.step(70.0, np.array([0.0, -1280.0, 340.0]), SOUTH, goal, [WALL], 3.3, field)[0] == pytest.approx(SOUTH)
    # past it, the field still pointing back: on to the goal at the field's vertical rate
    past = np.array([0.0, -1420.0, 340.0])
    assert c.step(75.0, past, SOUTH, goal, [WALL], 3.3, field) == (pytest.approx(SOUTH), -1.0)
    # past it and the field pointing on: handed back
    assert c.step(76.0, past, SOUTH, goal, [WALL], 3.3, (SOUTH + 0.3, -1.0)) is None
    assert c.step(77.0, past, SOUTH, goal, [WALL], 3.3, field) is None


def test_the_circle_is_left_after_its_longest_time_even_below_the_wall():
    goal = np.array([0.0, -2000.0, 150.0])
    c = _dead_end_climb()
    here = np.array([0.0, -1050.0, 175.0])
    assert c.consider(50.0, [WALL], [WALL], {WALL: 312.0}, here, SOUTH, 1, 100.0)
    assert c.step(349.0, here, SOUTH, goal, [WALL], 3.3, (0.0, 0.0)) is not None
    assert c.step(351.0, here, SOUTH, goal, [WALL], 3.3, (0.0, 0.0)) is None and not c.active


def _crossing(c: DeadEndClimb, goal: np.ndarray) -> None:
    here = np.array([0.0, -1050.0, 340.0])
    assert c.consider(50.0, [WALL], [WALL], {WALL: 312.0}, here, SOUTH, 1, 100.0)
    c.step(61.0, here, SOUTH, goal, [WALL], 3.3, (0.0, 0.0))
    assert c.crossing is not None


def test_the_straight_part_hands_back_to_the_field_where_a_box_taller_than_the_aircraft_is_in_the_way():
    goal = np.array([0.0, -2000.0, 150.0])
    c = _dead_end_climb()
    _crossing(c, goal)
    tower = Box((0.0, -1600.0), (80.0, 80.0), 600.0)  # found beyond the wall, taller than the aircraft
    assert c.step(65.0, np.array([0.0, -1200.0, 340.0]), SOUTH, goal, [WALL, tower], 3.3, (0.0, 0.0)) is None
    assert c.crossing is None


def test_the_straight_part_ends_at_most_its_reach_past_the_wall_whatever_the_field_says():
    goal = np.array([0.0, -3000.0, 150.0])
    c = _dead_end_climb()
    _crossing(c, goal)
    back = (0.0, -1.0)  # the field pointing north all along
    assert c.step(70.0, np.array([0.0, -1500.0, 340.0]), SOUTH, goal, [WALL], 3.3, back) is not None
    assert c.step(80.0, np.array([0.0, -1950.0, 340.0]), SOUTH, goal, [WALL], 3.3, back) is None


def test_a_taller_box_found_while_circling_level_makes_it_climb_again():
    goal = np.array([0.0, -2000.0, 150.0])
    c = _dead_end_climb()
    high = np.array([0.0, -1050.0, 340.0])
    assert c.consider(50.0, [WALL], [WALL], {WALL: 312.0}, np.array([0.0, -1050.0, 175.0]), SOUTH, 1, 100.0)
    assert c.step(60.0, high, 0.0, goal, [WALL], 3.3, (0.0, 0.0))[1] == 0.0
    behind = Box((0.0, -1400.0), (300.0, 40.0), 360.0)  # seen beyond the wall, within the ceiling
    _, vrate = c.step(61.0, high, 0.0, goal, [WALL, behind], 3.3, (0.0, 0.0), {WALL: 312.0, behind: 360.0})
    assert vrate == 3.3 and c.active


def test_past_the_wall_too_high_for_the_goal_it_descends_straight_at_it_at_the_limit():
    """Crossed at 340 m, 580 m short of a goal at 150 m: at 3.3 m/s and 22 m/s it
    cannot lose the 190 m on the way, so it flies on at the goal descending at
    the limit, also where the field already points on (in paper-2 the field,
    left to lose the height in the wall's lee, wandered back past the walls'
    ends: 6,659 m from one start, 8 emergencies); once the height can be lost
    on the way, the field flies again."""
    goal = np.array([0.0, -2000.0, 150.0])
    c = DeadEndClimb(ceiling_m=450.0, margin_m=32.0, max_s=300.0, reach_m=500.0, descent_slope=3.3 / 22.0)
    _crossing(c, goal)
    on = (SOUTH, -1.0)  # the field pointing at the goal
    past = np.array([0.0, -1420.0, 340.0])
    assert c.step(75.0, past, SOUTH, goal, [WALL], 3.3, on) == (pytest.approx(SOUTH), -3.3)
    # over the goal and beyond it, still too high: it turns back at the goal
    beyond = np.array([30.0, -2060.0, 200.0])
    heading, vrate = c.step(120.0, beyond, SOUTH, goal, [WALL], 3.3, on)
    assert vrate == -3.3 and math.cos(heading - math.atan2(-30.0, 60.0)) == pytest.approx(1.0)
    # low enough to reach it on the way: the field again
    assert c.step(121.0, np.array([0.0, -1700.0, 180.0]), SOUTH, goal, [WALL], 3.3, on) is None
    assert c.crossing is None


def test_the_descent_at_the_goal_ends_once_its_height_could_have_been_lost():
    """The straight part is bounded: at most the boxes' reach, plus ``reach_m``, plus
    the height to lose at the descent slope (a goal that cannot be reached, or an
    aircraft that does not descend, does not keep it turning there for ever)."""
    goal = np.array([0.0, -2000.0, 150.0])
    c = DeadEndClimb(ceiling_m=450.0, margin_m=32.0, max_s=300.0, reach_m=500.0, descent_slope=3.3 / 22.0)
    _crossing(c, goal)
    assert c.crossing is not None
    _, until, longest = c.crossing
    assert longest == pytest.approx(until + 500.0 + (340.0 - 150.0) / (3.3 / 22.0))
    near = np.array([0.0, -1050.0 - longest + 1.0, 340.0])  # nearly that far, still as high, 50 m from the goal
    goal = np.array([0.0, near[1] - 50.0, 150.0])
    assert c.step(199.0, near, SOUTH, goal, [WALL], 3.3, (SOUTH, -1.0)) == (pytest.approx(SOUTH), -3.3)
    stuck = np.array([0.0, -1050.0 - longest - 1.0, 340.0])  # flown that far: the field again
    assert c.step(200.0, stuck, SOUTH, goal, [WALL], 3.3, (SOUTH, -1.0)) is None


def test_the_circle_keeps_three_margins_from_the_known_walls():
    """ArduPlane SITL's heading loop flies up to 45 m outside the circle: at twice
    the margin a circle beside the track came within 30 m of the cross wall while
    climbing to its top, and the monitor's escapes took it over the side wall."""
    here = np.array([0.0, -1120.0, 175.0])  # 130 m from the wall's face
    c = _dead_end_climb()
    assert c.consider(50.0, [WALL], [WALL], {WALL: 312.0}, here, SOUTH, 1, 100.0)
    clearance = abs(c.centre[1] - (-1250.0)) - c.radius_m
    assert clearance >= CIRCLE_CLEAR_MARGINS * 32.0 - 1e-9
    assert c.notes and "circling right" in c.notes[0]


# `panelnav eval` seed 1593 (clutter) at its first reversal: a thin diagonal wall 137 m ahead
DIAGONAL = Box((-47.704, -1402.872), (20.312, 364.418), 284.091, 41.645)
SEED_1593 = np.array([117.62, -1366.4, 215.0]), math.radians(197.1)  # position, heading
TURN_RADIUS = 22.0 ** 2 / (9.81 * 0.7 * math.tan(math.radians(30.0)))  # the slow airframe's, at 22 m/s


def _nearest_distance(box: Box, points: np.ndarray) -> float:
    """Distance from the nearest of ``points`` to the box's footprint, in the
    box's own axes (independent of shapely, which the module uses)."""
    c, s = math.cos(math.radians(box.yaw_deg)), math.sin(math.radians(box.yaw_deg))
    d = points - np.asarray(box.center, dtype=float)
    along = np.maximum(np.abs(c * d[:, 0] + s * d[:, 1]) - box.size[0] / 2.0, 0.0)
    across = np.maximum(np.abs(c * d[:, 1] - s * d[:, 0]) - box.size[1] / 2.0, 0.0)
    return float(np.hypot(along, across).min())


@pytest.mark.parametrize("sign", [1, -1])
def test_the_way_onto_the_circle_turns_no_tighter_than_the_airframe_and_ends_going_round_it(sign):
    """From inside the circle facing away from its way, the entry's points are one
    step apart, its heading changes by at most step / turn radius, and its last
    lap is on the circle (within 10 m), flown the circle's way."""
    centre, radius = np.array([100.0, -100.0]), 150.0
    path = entry_path(np.array([60.0, -30.0]), 0.0, centre, radius, sign, 120.0)
    steps = np.diff(np.vstack(([60.0, -30.0], path)), axis=0)
    assert np.hypot(steps[:, 0], steps[:, 1]) == pytest.approx(ENTRY_STEP_M)
    headings = np.arctan2(steps[:, 0], steps[:, 1])
    turns = np.remainder(np.diff(headings) + math.pi, 2.0 * math.pi) - math.pi
    assert np.abs(turns).max() <= ENTRY_STEP_M / 120.0 + 1e-12
    last = path[-int(2.0 * math.pi * radius / ENTRY_STEP_M) // 2:]
    assert np.abs(np.hypot(*(last - centre).T) - radius).max() < 10.0
    assert sign * turns[-len(last):].sum() > math.pi / 2  # the last half lap goes round the sign's way


def test_no_circle_is_flown_whose_way_in_passes_near_the_wall_the_aircraft_is_flying_at():
    """Seed 1593: the circle chosen without looking at the way in (the nearest of
    those clearing the wall by three margins) lay 0.8 radii behind the aircraft,
    which, facing away from its way, turned onto it towards the wall: 137 m fell
    to 76 m, no escape was left, and the monitor's last one hit the wall. Its
    way in, flown at the slow airframe's turn, passes within the margin; with
    the entry checked no circle qualifies, so none is flown (the field alone
    reaches that goal), and the planner is told why."""
    here, heading = SEED_1593
    radius = CIRCLE_TURN_RADII * TURN_RADIUS
    blind = loiter_centre([DIAGONAL], here, heading, radius, CIRCLE_CLEAR_MARGINS * 32.0)
    assert blind is not None
    way_in = entry_path(here, heading, blind, radius, 1, TURN_RADIUS)
    assert _nearest_distance(DIAGONAL, way_in) < 32.0
    c = _dead_end_climb()
    assert not c.consider(82.4, [DIAGONAL], [DIAGONAL], {DIAGONAL: 295.0}, here, heading, 1, radius,
                          turn_radius_m=TURN_RADIUS)
    assert not c.active and c.used
    assert c.notes and c.notes[0].startswith("not circling")


def test_a_circle_whose_way_in_keeps_the_margin_is_flown():
    """The same wall met 300 m further back: the circle is flown, and its way in
    keeps the margin from the wall."""
    here, heading = SEED_1593
    back = here - np.array([math.sin(heading), math.cos(heading), 0.0]) * 300.0
    radius = CIRCLE_TURN_RADII * TURN_RADIUS
    c = _dead_end_climb()
    assert c.consider(82.4, [DIAGONAL], [DIAGONAL], {DIAGONAL: 295.0}, back, heading, 1, radius,
                      turn_radius_m=TURN_RADIUS)
    assert _nearest_distance(DIAGONAL, entry_path(back, heading, c.centre, radius, 1, TURN_RADIUS)) >= 32.0
