"""Every mission that collided before the safety monitor (issue 12) is flown
again: it no longer collides. The seeds are the collisions of `panelnav eval
--n 200` on the code before issue 12 (74.0 % reached, 52 collisions; the
generator is deterministic, so `random_mission(seed)` is the very mission the
eval wrote under `failures/`). All 52: seeds 25 and 167, which still collided
with the monitor, no longer do since the map's height fix (a roof looked
down on, and the face below a roof's edge, are seen tops: 167's 202 m box
was raised to 598 m beside the aircraft)."""

from __future__ import annotations

import pytest

from panelnav.eval_fields import random_mission
from panelnav.fly import fly
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS

COLLIDED_BEFORE = (1, 11, 15, 25, 26, 27, 29, 33, 35, 37, 42, 44, 47, 54, 66, 70, 77, 80, 81, 88, 94, 99, 111, 118,
                   120, 128, 130, 131, 136, 142, 149, 152, 155, 156, 158, 160, 164, 165, 167, 175, 177, 178, 180, 181,
                   185, 186, 187, 188, 189, 192, 193, 199)
BASE = load_scenario(SCENARIOS / "paper-1.yaml")


@pytest.mark.slow
@pytest.mark.parametrize("seed", COLLIDED_BEFORE)
def test_a_mission_that_collided_before_the_monitor_no_longer_collides(seed):
    summary = fly(random_mission(seed, BASE).scenario, seed=seed).summary
    assert summary["outcome"] != "collision" and summary["collisions"] == 0
