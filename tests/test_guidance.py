"""Heading and vertical-rate references (Eq. 25–26) and their conventions."""

from __future__ import annotations

import math

import pytest

from planner.guidance import reference


@pytest.mark.parametrize(("u", "heading_deg"), [
    ((0, 1, 0), 0.0), ((1, 0, 0), 90.0), ((0, -1, 0), 180.0), ((-1, 0, 0), 270.0), ((1, 1, 0), 45.0),
])
def test_heading_is_clockwise_from_north(u, heading_deg):
    heading, vrate = reference(u)
    assert math.degrees(heading) == pytest.approx(heading_deg)
    assert vrate == 0.0


def test_vertical_rate_is_airspeed_times_climb_fraction_and_saturates():
    _, vrate = reference((0, 10, 1), airspeed_mps=22.0, vrate_limit_mps=3.3)
    assert vrate == pytest.approx(22.0 / math.sqrt(101))  # 2.19 m/s, below the limit
    assert reference((0, 1, 1), 22.0, 3.3)[1] == 3.3
    assert reference((0, 1, -1), 22.0, 3.3)[1] == -3.3


@pytest.mark.parametrize("u", [(0, 0, 0), (float("nan"), 1, 0), (1, 2), (1, float("inf"), 0)])
def test_bad_flow_vector_is_a_clear_error(u):
    with pytest.raises(ValueError):
        reference(u)
