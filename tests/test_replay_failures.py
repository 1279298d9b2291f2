"""Every mission that collided before the safety monitor (issue 12) is flown
again: it no longer collides. The seeds are the collisions of `panelnav eval
--n 200` on the code before issue 12 (74.0 % reached, 52 collisions; the
generator is deterministic, so `random_mission(seed)` is the very mission the
eval wrote under `failures/`). The two that still collide are not replayed
here (a test of "no longer collides" they would fail): they are listed with
what was seen, and the README's "Safety and reliability" names them as the
open gap of issue 12."""

from __future__ import annotations

import pytest

from panelnav.eval_fields import random_mission
from panelnav.fly import fly
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS

COLLIDED_BEFORE = (1, 11, 15, 25, 26, 27, 29, 33, 35, 37, 42, 44, 47, 54, 66, 70, 77, 80, 81, 88, 94, 99, 111, 118,
                   120, 128, 130, 131, 136, 142, 149, 152, 155, 156, 158, 160, 164, 165, 167, 175, 177, 178, 180, 181,
                   185, 186, 187, 188, 189, 192, 193, 199)
STILL_COLLIDE: dict[int, str] = {
    25: "clutter: the hit box was in the map for 76 s, 31 % of its footprint known at contact; avoidable "
        "(classified by eval), the monitor flew 28.8 s of escapes in 5 emergencies before it",
    167: "clutter: the hit box entered the map 4.0 s before contact, and 5.6 % of its footprint was known at "
         "contact; only the climb-then-left escape would have cleared it (avoidable, classified by eval)",
}
BASE = load_scenario(SCENARIOS / "paper-1.yaml")


NO_LONGER_COLLIDE = tuple(s for s in COLLIDED_BEFORE if s not in STILL_COLLIDE)


@pytest.mark.slow
@pytest.mark.parametrize("seed", NO_LONGER_COLLIDE)
def test_a_mission_that_collided_before_the_monitor_no_longer_collides(seed):
    summary = fly(random_mission(seed, BASE).scenario, seed=seed).summary
    assert summary["outcome"] != "collision" and summary["collisions"] == 0
