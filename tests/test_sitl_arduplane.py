"""Against the real thing: ArduPlane SITL (V4.7.0-dev), when
``PANELNAV_SITL_ARDUPLANE`` names its binary (see `tests.sitl` and the
README's "Real autopilots"). Skipped, with that reason, when none is given.

The chain is the README's recipe: SITL at the scenario's home shifted back
along the start heading, `panelnav bridge --takeoff` (which waits for the
autopilot to be armable and hosts the bus), `panelnav sensor`, `planner` and
`gs`. Every process is stopped by PID; every wait is bounded.
"""

from __future__ import annotations

import math
import os

import pytest

from panelnav.chain import bridge_request, gs_request
from panelnav.fly import fly
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS
from tests.netutil import wait_for
from tests.sitl import SitlChain, arduplane_missing, choices, from_start_line

REASON = arduplane_missing()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")
SPEEDUP = 10.0


@pytest.fixture
def sitl(tmp_path):
    chains: list[SitlChain] = []

    def make(scenario: str) -> SitlChain:
        chain = SitlChain("arduplane", str(SCENARIOS / f"{scenario}.yaml"), tmp_path, speedup=SPEEDUP)
        chains.append(chain)
        chain.start()
        return chain

    try:
        yield make
    finally:
        for chain in chains:
            chain.stop()


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_each_paper_set_reaches_the_goal_with_fly_s_choices(sitl, name):
    """Issue 14's floor: reached, no collision, the same over/around choices as `fly`,
    path (from the start line) within 20 % of fly's."""
    chain = sitl(name)
    flight = chain.fly_to_goal(timeout_s=900.0 / SPEEDUP + 120.0)
    reference = fly(load_scenario(str(SCENARIOS / f"{name}.yaml")))
    fly_positions = reference.column("east_m"), reference.column("north_m"), reference.column("up_m")
    import numpy as np

    fly_track = np.column_stack(fly_positions)
    fly_track = fly_track[from_start_line(chain.sc, fly_track):]
    print(f"{name} on ArduPlane SITL x{SPEEDUP:g}: reached {flight.reached}, collisions {flight.collisions}, "
          f"path {flight.path_m:.0f} m (fly {reference.summary['path_length_m']:.0f}), over "
          f"{sorted(choices(chain.sc, flight.positions))} (fly {sorted(choices(chain.sc, fly_track))})")
    assert flight.reached and flight.collisions == 0
    assert choices(chain.sc, flight.positions) == choices(chain.sc, fly_track)
    assert flight.path_m == pytest.approx(reference.summary["path_length_m"], rel=0.2)


def test_a_pilot_takeover_with_a_climb_gets_the_commanded_rate(sitl):
    chain = sitl("paper-1")
    tap = chain.tap
    assert tap is not None
    assert wait_for(lambda: any(s.mode == "GUIDED" for s in tap.states), 60.0)
    heading = math.degrees(tap.states[-1].heading_rad)
    assert gs_request("takeover", {"heading_deg": heading, "vrate_mps": 1.0}, "uav1", chain.port)["ok"]
    t0 = tap.states[-1].t
    assert wait_for(lambda: tap.states[-1].t > t0 + 25.0, 60.0)
    window = [s for s in tap.states if t0 + 5.0 <= s.t <= t0 + 25.0]
    rate = (window[-1].position_m[2] - window[0].position_m[2]) / (window[-1].t - window[0].t)
    print(f"takeover at +1.0 m/s: {rate:.2f} m/s achieved on ArduPlane SITL")
    assert rate == pytest.approx(1.0, rel=0.2)


def test_the_autopilot_loiters_when_the_ground_station_and_planner_die(sitl):
    chain = sitl("paper-1")
    tap = chain.tap
    assert tap is not None
    assert wait_for(lambda: sum(c.source == "planner" for c in tap.commands) > 20, 90.0)
    for role in ("gs", "planner"):
        os.kill(chain.procs[role].pid, 9)
        chain.procs[role].wait(10)
    last_command_t = max(c.t for c in tap.commands)
    assert wait_for(lambda: any(s.mode == "LOITER" and s.t > last_command_t for s in tap.states), 30.0)
    # telemetry shows the mode at the autopilot's 1 Hz of wall time: bound by the bridge's event too
    lost = next(e for e in tap.events if e.kind == "command_lost")
    first_loiter = min(s.t for s in tap.states if s.mode == "LOITER" and s.t > last_command_t)
    print(f"ArduPlane SITL: command_lost at +{lost.t - last_command_t:.2f} s, LOITER in telemetry at "
          f"+{first_loiter - last_command_t:.2f} s of vehicle time")
    assert lost.t - last_command_t <= 4.0
    assert first_loiter - last_command_t <= 4.0 + SPEEDUP * 1.0
    assert bridge_request("status", "uav1", chain.port)["command_lost"] is True
