"""The turn through a reversal of the reference (`planner.reversal`): decided
by the wall ahead, not by which side of 180° round-off puts the reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import Box
from planner.reversal import ReversalTurn, nearer_end

SOUTH = math.pi
WALL_Y = -300.0


def _wall(x0: float, x1: float, y: float = WALL_Y) -> Box:
    """An east-west wall from x0 to x1, 20 m deep."""
    return Box((0.5 * (x0 + x1), y), (x1 - x0, 20.0), 300.0, 0.0)


HERE = np.array([0.0, 0.0, 150.0])


@pytest.mark.parametrize(("wall", "side"), [((-400.0, 100.0), -1), ((-100.0, 400.0), 1)])
def test_flying_south_at_a_wall_the_turn_goes_round_its_nearer_end(wall, side):
    # flying south, the right hand is west: a wall that ends sooner to the east is gone round to the left
    assert nearer_end([_wall(*wall)], HERE, SOUTH, 2.4, 500.0, tie_m=30.0) == side


@pytest.mark.parametrize("tie_side", [-1, 1])
def test_a_wall_seen_as_far_to_either_side_is_a_tie_and_a_tie_turns_to_the_convention_s_side(tie_side):
    for offset in (-5.0, 0.0, 5.0):  # the aircraft a few metres either side of the wall's middle
        wall = [_wall(-150.0 + offset, 150.0 + offset)]
        assert nearer_end(wall, HERE, SOUTH, 2.4, 500.0, tie_m=30.0, tie_side=tie_side) == tie_side


def test_pieces_of_one_face_count_as_one_wall():
    # the piece straight ahead ends sooner to the west, but another piece carries the face on 300 m further west
    pieces = [_wall(-60.0, 200.0), _wall(-400.0, -55.0, WALL_Y + 5.0)]
    assert nearer_end(pieces[:1], HERE, SOUTH, 2.4, 500.0) == 1
    assert nearer_end(pieces, HERE, SOUTH, 2.4, 500.0) == -1


def test_no_wall_on_the_track_ahead_leaves_the_choice_to_the_field():
    beside = [_wall(100.0, 400.0)]  # to the east, not across the track
    behind = [_wall(-200.0, 200.0, y=300.0)]
    far = [_wall(-200.0, 200.0, y=-900.0)]
    for boxes in (beside, behind, far, []):
        assert nearer_end(boxes, HERE, SOUTH, 2.4, 500.0) == 0


def test_two_aircraft_either_side_of_the_reversal_by_round_off_are_turned_the_same_way():
    """The reference swings to north, 0.1° either side of dead astern: an
    autopilot alone would turn one aircraft left and the other right."""
    wall = [_wall(-150.0, 150.0)]
    commands = []
    for reference in (math.radians(-0.1) % (2 * math.pi), math.radians(0.1)):
        turn = ReversalTurn(math.radians(135.0), tie_m=30.0, margin_m=2.4)
        commanded = turn.heading(reference, SOUTH, wall, HERE)
        commands.append(commanded)
        assert turn.sign == -1
    # both commanded a quarter turn to the left of south (the default tie): east
    assert commands == pytest.approx([0.5 * math.pi, 0.5 * math.pi])


def test_the_turn_is_held_through_the_reversal_and_released_within_a_quarter_turn():
    turn = ReversalTurn(math.radians(135.0), tie_m=30.0, tie_side=1, margin_m=2.4)
    wall = [_wall(-150.0, 150.0)]
    north = 0.0
    assert turn.heading(north, SOUTH, wall, HERE) == pytest.approx(1.5 * math.pi)
    # half way round to the right (heading west), the reference drifts to the other side of north: still right
    west = 1.5 * math.pi
    drifted = math.radians(-20.0) % (2 * math.pi)
    assert turn.heading(drifted, west + math.radians(-30.0), wall, HERE) == pytest.approx(
        west + math.radians(60.0))
    # within a quarter turn on the latched side: the field's reference again, and the latch is gone
    assert turn.heading(north, math.radians(300.0), wall, HERE) == north
    assert turn.sign == 0


def test_without_a_wall_ahead_or_switched_off_the_field_s_reference_is_flown():
    north = 0.0
    assert ReversalTurn(math.radians(135.0), margin_m=2.4).heading(north, SOUTH, [], HERE) == north
    assert ReversalTurn(0.0, margin_m=2.4).heading(north, SOUTH, [_wall(-150.0, 150.0)], HERE) == north


def test_a_tie_side_other_than_left_or_right_is_refused():
    with pytest.raises(ValueError, match="tie_side"):
        ReversalTurn(math.radians(135.0), tie_side=0)


def test_only_a_leg_s_first_reversal_is_latched_until_rearmed():
    turn = ReversalTurn(math.radians(135.0), tie_m=30.0, margin_m=2.4)
    wall = [_wall(-150.0, 150.0)]
    north = 0.0
    assert turn.heading(north, SOUTH, wall, HERE) == pytest.approx(0.5 * math.pi)  # latched left
    assert turn.heading(math.radians(10.0), math.radians(80.0), wall, HERE) == math.radians(10.0)
    # a second reversal on the same leg: the field's own reference (the autopilot's short way)
    assert turn.heading(north, SOUTH, wall, HERE) == north
    turn.rearm()  # the next leg
    assert turn.heading(north, SOUTH, wall, HERE) == pytest.approx(0.5 * math.pi)


def test_a_reference_that_swung_round_on_one_side_keeps_that_side_at_a_tie():
    """The tie decides only a jump to behind the aircraft: a reference that came
    round on the left (the flow has a side) is turned left even where the
    tie side is right (a tie turned against such a swing hit an unmapped wall)."""
    wall = [_wall(-150.0, 150.0)]
    turn = ReversalTurn(math.radians(135.0), tie_m=30.0, tie_side=1, margin_m=2.4)
    assert turn.heading(SOUTH - math.radians(60.0), SOUTH, wall, HERE) == SOUTH - math.radians(60.0)
    turn.heading(SOUTH - math.radians(170.0), SOUTH, wall, HERE)
    assert turn.sign == -1
    jumped = ReversalTurn(math.radians(135.0), tie_m=30.0, tie_side=1, margin_m=2.4)
    jumped.heading(SOUTH, SOUTH, wall, HERE)  # straight on, then the reference behind
    jumped.heading(SOUTH - math.radians(170.0), SOUTH, wall, HERE)
    assert jumped.sign == 1
