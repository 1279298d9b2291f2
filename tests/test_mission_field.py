"""Mission logic above the field (planner/mission.py): a field is only ever
flown for the boxes that are known, with parameters adapted by a documented
rule when the paper's have no positive outflow, and an event says so."""

from __future__ import annotations

import numpy as np
import pytest

from planner import Box, FieldParams, InfeasibleFieldError, PotentialField
from planner.mission import AvoidancePlanner, MissionParams

START, GOAL = np.array([0.0, 0.0, 180.0]), np.array([0.0, -2000.0, 150.0])
PARAMS = FieldParams(safety_ratio=0.9)


def _boxes(specs):
    return [Box(c, s, h, y) for c, s, h, y in specs]


# two random fields (seeded search) where the paper's alpha = 100 leaves a_max < 0
NEEDS_OTHER_ALPHA = _boxes([((269.7, -760.2), (25.8, 183.1), 545.6, 64.1),
                            ((280.9, -611.1), (277.8, 165.2), 361.2, 32.4),
                            ((173.0, -485.6), (98.5, 31.2), 380.3, 81.3), ((-36.5, -1168.6), (22.4, 88.1), 326.7, 21.6),
                            ((-70.8, -1148.5), (23.3, 116.5), 490.4, 51.0)])
NO_ALPHA = _boxes([((96.0, -635.1), (23.4, 247.1), 271.8, 39.2), ((37.4, -1163.8), (268.3, 79.4), 334.8, 15.1),
                   ((69.7, -417.7), (267.1, 57.7), 382.4, 80.3), ((-179.8, -1002.3), (219.7, 226.7), 281.7, 57.5),
                   ((101.4, -1076.3), (202.6, 181.7), 424.5, 46.0)])


def _planner_with(boxes):
    planner = AvoidancePlanner([GOAL], PARAMS)
    planner._boxes, planner._leg_start = list(boxes), START.copy()
    planner._ensure_field(START)
    return planner


def test_an_infeasible_field_is_re_solved_for_the_same_boxes_with_an_adapted_sink():
    with pytest.raises(InfeasibleFieldError):
        PotentialField.solve(NEEDS_OTHER_ALPHA, START, GOAL, PARAMS)
    planner = _planner_with(NEEDS_OTHER_ALPHA)
    events = planner.pop_events()
    assert planner.field_valid and planner.field.boxes == tuple(NEEDS_OTHER_ALPHA)
    assert planner.field.params.alpha != PARAMS.alpha and planner.field.a > 0
    assert np.all(planner.field.normal_outflow() > 0)  # the flow leaves every panel of every known box
    assert [e.kind for e in events] == ["field_adapted"] and "alpha" in events[0].detail


def test_when_no_sink_strength_works_the_farthest_box_is_left_out_and_said_so():
    planner = _planner_with(NO_ALPHA)
    events = planner.pop_events()
    assert planner.field_valid and planner.field.a > 0 and np.all(planner.field.normal_outflow() > 0)
    left_out = set(NO_ALPHA) - set(planner.field.boxes)
    assert len(left_out) >= 1
    distance = [np.hypot(*(np.array(b.center) - START[:2])) for b in NO_ALPHA]
    assert min(np.hypot(*(np.array(b.center) - START[:2])) for b in left_out) >= np.median(distance)
    assert events and events[0].kind == "field_adapted" and "left out" in events[0].detail


def test_with_adaptation_off_the_old_rule_keeps_the_last_field_and_counts_the_failure():
    import msgspec

    from planner.mission import MissionParams

    planner = AvoidancePlanner([GOAL], PARAMS, mission=msgspec.structs.replace(MissionParams(), adapt_field=False))
    planner._boxes, planner._leg_start = list(NEEDS_OTHER_ALPHA), START.copy()
    planner._ensure_field(START)
    assert planner.solve_failures == 1 and planner.field.boxes == ()


def test_climb_aware_mission_sends_boxes_too_high_to_climb_over_to_the_field_taller():
    """At 3.3 m/s and 22 m/s the aircraft gains 15 m per 100 m: a 300 m ridge
    500 m ahead of an aircraft at 180 m cannot be overflown (needs 142 m, has 75 m),
    a 220 m box 1,500 m ahead can (needs 62 m, has 225 m)."""
    import msgspec

    from planner.mission import CLIMB_TALL_M, MissionParams

    planner = AvoidancePlanner([GOAL], PARAMS, mission=msgspec.structs.replace(MissionParams(), climb_aware=True),
                               airspeed_mps=22.0, vrate_limit_mps=3.3)
    ridge = Box((0.0, -530.0), (1400.0, 60.0), 300.0)
    low = Box((0.0, -1550.0), (300.0, 100.0), 220.0)
    out = planner.climb_limited([ridge, low], START)
    assert out[0].height == ridge.height + CLIMB_TALL_M and out[1] == low
    assert planner.climb_limited([ridge], np.array([0.0, 0.0, 330.0]))[0] == ridge  # already high enough


def test_blend_turns_the_reference_from_the_old_field_to_the_new_over_blend_s():
    import msgspec

    from planner.mission import MissionParams

    planner = AvoidancePlanner([GOAL], PARAMS, mission=msgspec.structs.replace(MissionParams(), blend_s=1.0))
    x = np.array([0.0, -300.0, 180.0])
    old = PotentialField.solve([], START, GOAL, PARAMS)
    new = PotentialField.solve([Box((30.0, -420.0), (200.0, 60.0), 400.0)], START, GOAL, PARAMS)
    planner.field = old
    planner._blended(0.0, x, old.velocity(x)[0])
    planner.field = new
    u_old, u_new = old.velocity(x)[0], new.velocity(x)[0]
    angle = lambda a, b: np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))  # noqa: E731
    swing = angle(u_old, u_new)
    assert swing > 10.0
    first = planner._blended(10.0, x, u_new)
    half = planner._blended(10.5, x, u_new)
    done = planner._blended(11.0, x, u_new)
    assert angle(first, u_old) < 1e-6 and 0.2 * swing < angle(half, u_old) < 0.8 * swing
    assert np.allclose(done, u_new)


WALL = Box((0.0, -900.0), (300.0, 20.0), 400.0, 0.0)


def test_the_same_boxes_cost_no_solve_and_with_a_tolerance_neither_do_boxes_changed_within_it():
    """Exactly the same boxes never re-solve (the default, tolerance 0, re-solves any change)."""
    planner = _planner_with([WALL])
    field, solves = planner.field, planner.solves
    planner._boxes = [Box(WALL.center, WALL.size, WALL.height, WALL.yaw_deg)]
    planner._ensure_field(START)
    assert planner.field is field and planner.solves == solves
    planner._boxes = [Box(WALL.center, WALL.size, WALL.height + 0.01, WALL.yaw_deg)]
    planner._ensure_field(START)
    assert planner.solves == solves + 1


def test_a_map_update_that_changes_no_box_beyond_the_tolerance_costs_no_solve():
    """The same boxes, or boxes moved, grown, raised or turned by less than
    `resolve_tolerance_m`, keep the solved field (no solve); beyond it, or a
    box added, the field is solved again."""
    tol = 0.05
    planner = AvoidancePlanner([GOAL], PARAMS, mission=MissionParams(resolve_tolerance_m=tol))
    planner._boxes, planner._leg_start = [WALL], START.copy()
    planner._ensure_field(START)
    field, solves = planner.field, planner.solves
    small = [Box((WALL.center[0] + 0.8 * tol, WALL.center[1] - 0.8 * tol), (WALL.size[0] + 0.8 * tol, WALL.size[1]),
                 WALL.height + 0.8 * tol, WALL.yaw_deg + np.degrees(0.8 * tol / (WALL.size[0] / 2)))]
    for boxes in ([WALL], small):
        planner._boxes = boxes
        planner._ensure_field(START)
        assert planner.field is field and planner.solves == solves
    for boxes in ([Box(WALL.center, WALL.size, WALL.height + 2 * tol, 0.0)],
                  [Box(WALL.center, WALL.size, WALL.height, np.degrees(2 * tol / (WALL.size[0] / 2)))],
                  [WALL, Box((200.0, -500.0), (30.0, 30.0), 200.0, 0.0)]):
        planner._boxes = boxes
        planner._ensure_field(START)
        assert planner.field is not field and planner.solves == solves + 1
        field, solves = planner.field, planner.solves


def test_with_no_box_known_the_field_follows_the_leg_start_as_a_solve_would():
    """With no box the leg start follows the aircraft; the field is re-pointed
    rather than solved, and it is the field `PotentialField.solve` gives for
    that start: the same flow everywhere."""
    planner = _planner_with([])
    solves = planner.solves
    rng = np.random.default_rng(3)
    points = np.column_stack((rng.uniform(-500, 500, 50), rng.uniform(-2500, 500, 50), rng.uniform(50, 300, 50)))
    for start in (np.array([30.0, -100.0, 175.0]), np.array([-80.0, -400.0, 160.0])):
        planner._leg_start = start
        planner._ensure_field(start)
        reference = PotentialField.solve([], start, GOAL, PARAMS)
        np.testing.assert_array_equal(planner.field.flow_direction, reference.flow_direction)
        np.testing.assert_array_equal(planner.field.velocity(points), reference.velocity(points))
        assert planner.field.lambda_g == reference.lambda_g
    assert planner.solves == solves


def test_an_aircraft_behind_the_start_line_is_flown_onto_the_start_track_and_the_field_begins_at_the_line():
    """A real autopilot's take-off ends behind the scenario's start: the planner flies it onto the start's
    track at the start's altitude first (a kinematic aircraft here: 22 m/s, turn rate within 12°/s,
    vertical rate lagging), solves no field before the line, and flies the field from the line on."""
    import math


    start, heading0 = np.array([0.0, 0.0, 180.0]), math.pi  # south, as paper-1
    planner = AvoidancePlanner([[0.0, -2000.0, 150.0]], start=(start, heading0))
    x = np.array([150.0, 1200.0, 150.0])  # 1.2 km behind the line, 150 m to its east, 30 m low
    psi, vz, dt = math.radians(200.0), 0.0, 0.1
    crossed = None
    for k in range(2000):
        g = planner.guidance(k * dt, x)
        if crossed is None and x[1] <= 0.0:
            crossed = x.copy()
            assert planner.field is not None  # the first leg starts at the line
            break
        assert planner.field is None  # no field before the line
        err = (g.heading_rad - psi + math.pi) % (2 * math.pi) - math.pi
        psi += max(-math.radians(12.0) * dt, min(math.radians(12.0) * dt, err))
        vz += (g.vrate_mps - vz) * dt / 1.5
        x = x + dt * np.array([22.0 * math.sin(psi), 22.0 * math.cos(psi), vz])
    assert crossed is not None
    print("crossed the start line at", crossed.round(1))
    assert abs(crossed[0]) < 15.0 and abs(crossed[2] - 180.0) < 5.0, crossed
    assert not planner.approaching(x + np.array([0.0, 500.0, 0.0]))  # once past, never again


def _fly_kinematic(planner: AvoidancePlanner, x, heading_rad: float, seconds: float):
    """A kinematic aircraft (22 m/s, turn rate within 12°/s, vertical rate lagging 1.5 s, within 3.3 m/s)
    flying the planner's guidance at 10 Hz until the mission completes; returns (time, track)."""
    import math

    x, psi, vz, dt = np.asarray(x, dtype=float), heading_rad, 0.0, 0.1
    track = [x.copy()]
    for k in range(round(seconds / dt)):
        g = planner.guidance(k * dt, x)
        if g.complete:
            return k * dt, np.array(track)
        err = (g.heading_rad - psi + math.pi) % (2 * math.pi) - math.pi
        psi += max(-math.radians(12.0) * dt, min(math.radians(12.0) * dt, err))
        vz += (max(-3.3, min(3.3, g.vrate_mps)) - vz) * dt / 1.5
        x = x + dt * np.array([22.0 * math.sin(psi), 22.0 * math.cos(psi), vz])
        track.append(x.copy())
    return math.inf, np.array(track)


def test_an_aircraft_far_above_its_goal_descends_on_the_glide_cone_and_reaches_it_in_one_pass():
    """The leg began level at 180 m, with a box known far aside; an escape then climbed the aircraft to
    550 m, 3.7 km from the goal at 150 m (the steepest descent, 3.3 m/s at 22 m/s, needs 2.7 km). With
    the glide it arrives in about the
    straight-line time; the field alone (its uniform flow still along the level leg) pulls down only near
    the sink, so the aircraft passes over the goal high (here it has not reached it after 600 s). The
    descent stays within the limit."""
    goal = [0.0, -4000.0, 150.0]
    x = np.array([0.0, -300.0, 550.0])
    straight_s = np.linalg.norm(np.subtract(goal, x)) / 22.0
    times = {}
    for fraction in (0.8, 0.0):
        planner = AvoidancePlanner([goal], mission=MissionParams(glide_fraction=fraction))
        side_box = [Box((600.0, -2000.0), (60.0, 60.0), 100.0)]  # known all along, far aside: the leg stays
        planner.map.boxes = lambda b=side_box: list(b)  # the map's output, as a range finder would have given it
        planner.guidance(0.0, np.array([0.0, 0.0, 180.0]))  # the leg starts here
        times[fraction], track = _fly_kinematic(planner, x, np.pi, 600.0)
        if fraction:
            gradient = -np.diff(track[:, 2]) / np.linalg.norm(np.diff(track[:, :2], axis=0), axis=1)
            assert gradient.max() <= 3.3 / 22.0 + 1e-9
    print(f"straight {straight_s:.0f} s, with glide {times[0.8]:.0f} s, field alone {times[0.0]:.0f} s")
    assert times[0.8] < 1.1 * straight_s
    assert times[0.0] > times[0.8] + 30.0


def test_the_glide_never_descends_towards_a_known_box_below():
    """Above the cone but over a known 500 m box: the glide keeps the field's vertical rate until the
    aircraft is clear of the box's top by the climb margin, and descends no faster than that height allows.
    A box taller than the aircraft beside it is no floor, unless the field asks for a climb."""
    from planner.guidance import glide_limited_vrate

    box = Box((0.0, -1000.0), (400.0, 400.0), 500.0)
    planner = AvoidancePlanner([[0.0, -3000.0, 150.0]])
    planner.refresh(np.array([0.0, -1000.0, 560.0]))
    floor = 500.0 + planner.field_params.wingspan + planner.mission.climb_margin_m
    assert planner._glide(np.array([0.0, -1000.0, floor - 1.0]), 0.0, [box]) == 0.0
    just_above = planner._glide(np.array([0.0, -1000.0, floor + 5.0]), 0.0, [box])
    assert just_above == pytest.approx(-5.0 / 10.0)
    assert planner._glide(np.array([0.0, -1000.0, 900.0]), 0.0, [box]) == pytest.approx(-3.3)
    far = planner._glide(np.array([0.0, -1000.0, floor - 1.0]), 0.0, [Box((0.0, 2000.0), (40.0, 40.0), 800.0)])
    assert far < 0.0  # a box beyond glide_clear_radius_m does not hold it up
    wall_aside = [Box((150.0, -1000.0), (40.0, 400.0), 800.0)]  # 130 m aside and taller than the aircraft
    assert planner._glide(np.array([0.0, -1000.0, 600.0]), 0.0, wall_aside) < 0.0  # a wall, not a floor
    assert planner._glide(np.array([0.0, -1000.0, 600.0]), 2.0, wall_aside) == 2.0  # unless the field climbs
    # below the cone, or climbing anyway: the field's rate as it is
    assert glide_limited_vrate([0.0, 0.0, 200.0], [0.0, -3000.0, 150.0], 1.2, 0.12, -np.inf) == 1.2
    assert glide_limited_vrate([0.0, 0.0, 900.0], [0.0, -100.0, 150.0], -3.3, 0.12, -np.inf) == -3.3


def _pass_by(planner: AvoidancePlanner, goal, offset_east: float, offset_up: float):
    """Feed the planner a straight track due south at 22 m/s that passes ``goal``
    ``offset_east`` m to its east and ``offset_up`` m above it, at 10 Hz; returns
    the along-track distance past the goal where the mission completed (None: never)."""
    for k in range(200):
        north = goal[1] + 200.0 - 2.2 * k
        g = planner.guidance(0.1 * k, np.array([goal[0] + offset_east, north, goal[2] + offset_up]))
        if g.complete:
            return goal[1] - north
    return None


def test_a_goal_passed_within_the_pass_radius_at_its_altitude_is_reached_just_after_the_closest_approach():
    """A fixed-wing that turns wider than the goal radius can orbit a goal for
    ever (ArduPlane SITL on paper-1: 53-180 m round it for 1,900 s): passing
    the goal 70 m aside at its altitude reaches it less than a second after
    the closest approach (once 1 m farther than it), as an autopilot's
    waypoint radius would; with the
    pass radius off only the 50 m sphere counts, so it is not reached; 120 m
    aside, or 70 m aside but 80 m above, it is not reached either."""
    goal = [0.0, -2000.0, 150.0]
    past = _pass_by(AvoidancePlanner([goal]), goal, 70.0, 0.0)
    assert past is not None and 0.0 <= past <= 20.0
    assert _pass_by(AvoidancePlanner([goal], mission=MissionParams(goal_pass_radius_m=0.0)), goal, 70.0, 0.0) is None
    assert _pass_by(AvoidancePlanner([goal]), goal, 120.0, 0.0) is None
    assert _pass_by(AvoidancePlanner([goal]), goal, 70.0, 80.0) is None
    inside = _pass_by(AvoidancePlanner([goal]), goal, 30.0, 0.0)  # inside the 50 m sphere: reached on entering it
    assert inside is not None and inside < -30.0


def test_the_glide_s_footprint_distance_is_box_distance_at_mid_height(rng):
    """`_horizontal_distance` (scalar, every glide step) is `Box.distance` of the
    point lowered to the box's mid-height, exactly, inside and outside footprints."""
    from planner.mission import _horizontal_distance

    for _ in range(2000):
        b = Box((rng.uniform(-500, 500), rng.uniform(-500, 500)), (rng.uniform(1, 300), rng.uniform(1, 300)),
                rng.uniform(1, 500), rng.uniform(-180, 180))
        x = np.array([rng.uniform(-800, 800), rng.uniform(-800, 800), rng.uniform(0, 600)])
        assert _horizontal_distance(b, x) == float(b.distance(np.array([[x[0], x[1], min(x[2], b.height / 2)]]))[0])


def test_the_glides_footprint_prefilter_answers_as_the_exact_distance_does(rng):
    """`_within_horizontally` (a scalar footprint-circle test before the exact
    distance) says a box is within the glide's clear radius exactly when
    `_horizontal_distance` does, also for points right at the radius."""
    from planner.mission import _horizontal_distance, _within_horizontally

    near = 0
    for _ in range(3000):
        box = Box(tuple(rng.uniform(-300, 300, 2)), tuple(rng.uniform(5, 200, 2)), rng.uniform(10, 500),
                  rng.uniform(0, 180))
        x = np.array([*rng.uniform(-600, 600, 2), rng.uniform(0, 600)])
        radius = float(rng.uniform(0, 400))
        if rng.uniform() < 0.2:  # exactly at the radius
            radius = _horizontal_distance(box, x)
        inside = _horizontal_distance(box, x) <= radius
        near += inside
        assert _within_horizontally(box, x, radius) == inside
    assert near > 300


def test_an_aircraft_pushed_out_of_the_sinks_capture_passes_the_goal_and_a_new_leg_brings_it_back():
    """Source panels can push the path out of the sink's capture tube; downstream
    of the sink the uniform flow (still along the old leg while a box is known)
    carries the aircraft away from the goal. Here an escape left it 500 m east
    of the leg, 1.2 km short of the goal, heading south, with a box known far
    aside all along. Once 100 m beyond the goal along the leg a new leg starts
    where it is (a ``leg_restarted`` event says so) and it reaches the goal;
    with the restart off it is still on its way out after 400 s."""
    goal = [0.0, -2000.0, 150.0]
    x = np.array([500.0, -800.0, 150.0])
    outcomes = {}
    for limit in (100.0, None):
        planner = AvoidancePlanner([goal], mission=MissionParams(restart_past_goal_m=limit))
        side_box = [Box((-900.0, -600.0), (60.0, 60.0), 100.0)]  # known all along, far aside: the leg stays
        planner.map.boxes = lambda b=side_box: list(b)  # the map's output, as a range finder would have given it
        planner.guidance(0.0, np.array([0.0, 0.0, 180.0]))  # the leg starts here
        seconds, track = _fly_kinematic(planner, x, np.pi, 400.0)
        restarts = [e for e in planner.events if e.kind == "leg_restarted"]
        outcomes[limit] = seconds, track, restarts
    seconds, track, restarts = outcomes[100.0]
    assert seconds < 200.0 and len(restarts) == 1
    assert "beyond goal 0" in restarts[0].detail
    turn_radius = 22.0 / np.radians(12.0)  # `_fly_kinematic`'s
    assert track[:, 1].min() > goal[1] - 100.0 - turn_radius - 10.0  # it turned back once 100 m beyond
    seconds, track, restarts = outcomes[None]
    assert seconds == np.inf and not restarts
    assert track[-1, 1] < goal[1] - 2000.0  # still carried away downstream


def test_a_leg_is_not_restarted_short_of_the_goal_or_within_the_distance_beyond_it():
    """Short of the goal, and up to ``restart_past_goal_m`` beyond it along the
    leg (however far aside), the leg keeps its start."""
    goal = [0.0, -2000.0, 150.0]
    planner = AvoidancePlanner([goal])
    planner.map.boxes = lambda: [Box((-900.0, -600.0), (60.0, 60.0), 100.0)]
    planner.guidance(0.0, np.array([0.0, 0.0, 180.0]))
    for k, north in enumerate((-1000.0, -1990.0, -2090.0)):
        planner.guidance(0.1 * (k + 1), np.array([700.0, north, 150.0]))
        np.testing.assert_array_equal(planner._leg_start, [0.0, 0.0, 180.0])
    planner.guidance(0.5, np.array([700.0, -2110.0, 150.0]))
    np.testing.assert_array_equal(planner._leg_start, [700.0, -2110.0, 150.0])


def test_a_path_coming_back_into_the_sink_from_beyond_the_goal_keeps_its_leg():
    """150 m beyond the goal along the leg, where the field flows back into the
    sink (inside its stagnation point: the sink's strength grows with the known
    boxes' panel area, and a 500 m box makes it strong), the leg keeps its
    start; at the same point with a weak sink (a 20 m box), which the flow
    carries away, a new leg starts. A path that swings round a box into the
    goal from beyond it is not cut short."""
    goal = [0.0, -2000.0, 150.0]
    x = np.array([0.0, -2150.0, 210.0])  # 60 m above: outside the goal's sphere and pass disc
    starts = {}
    for side, height in ((20.0, 30.0), (500.0, 300.0)):
        planner = AvoidancePlanner([goal])
        planner.map.boxes = lambda s=side, h=height: [Box((-2500.0, -600.0), (s, s), h)]
        planner.guidance(0.0, np.array([0.0, 0.0, 180.0]))
        back = float(planner.field.velocity(x[None])[0].dot(np.subtract(goal, x)))
        planner.guidance(0.1, x)
        starts[side] = back, planner._leg_start.copy()
    back, start = starts[500.0]
    assert back > 0.0  # the strong sink pulls it back in
    np.testing.assert_array_equal(start, [0.0, 0.0, 180.0])
    back, start = starts[20.0]
    assert back < 0.0  # the uniform flow carries it away
    np.testing.assert_array_equal(start, x)
