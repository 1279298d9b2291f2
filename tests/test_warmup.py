"""The planner's warm-up: every compiled kernel a flight uses is loaded before
the planner service takes its first message, and the planner it copies is
left as it was."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from panelnav.fly import avoidance_planner
from panelnav.scenario import load_scenario
from planner.warmup import warm_up

ROOT = Path(__file__).resolve().parents[1]

_LOADED = """
import json, sys
from numba.core.registry import CPUDispatcher
from panelnav.scenario import load_scenario
import planner._kernels_numba, planner._map_numba, planner._predict_numba
sc = load_scenario(sys.argv[2])
if sys.argv[1] == "warm-up":
    from panelnav.fly import avoidance_planner
    from planner.warmup import warm_up
    warm_up(avoidance_planner(sc))
else:
    from panelnav.fly import fly
    fly(sc)
loaded = {f"{m.__name__}.{name}": sorted(str(s) for s in obj.signatures)
          for m in (planner._kernels_numba, planner._map_numba, planner._predict_numba)
          for name, obj in vars(m).items() if isinstance(obj, CPUDispatcher) and obj.signatures}
print(json.dumps(loaded))
"""


def _loaded_kernels(how: str, scenario: str) -> dict[str, list[str]]:
    """The compiled kernels (and their argument types) a fresh process has loaded after ``how``."""
    out = subprocess.run([sys.executable, "-c", _LOADED, how, str(ROOT / "configs" / "scenarios" / scenario)],
                         capture_output=True, text=True, timeout=300, cwd=ROOT, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("scenario", ["paper-1.yaml", "paper-2.yaml"])
def test_the_warm_up_loads_every_kernel_a_flight_calls_with_the_same_argument_types(scenario):
    flown = _loaded_kernels("fly", scenario)
    warmed = _loaded_kernels("warm-up", scenario)
    missing = {name: [s for s in sigs if s not in warmed.get(name, [])] for name, sigs in flown.items()}
    missing = {name: sigs for name, sigs in missing.items() if sigs}
    assert len(flown) >= 10 and not missing, f"loaded only at the flight's first call: {missing}"


def test_the_warm_up_leaves_the_planner_it_copies_as_it_was():
    planner = avoidance_planner(load_scenario(str(ROOT / "configs" / "scenarios" / "paper-2.yaml")))
    heights = planner.map.heights().copy()
    assert warm_up(planner) > 0.0
    assert planner.solves == 0 and planner.field is None and planner.known_boxes == []
    assert (planner.map.heights() == heights).all()


def test_the_start_up_heap_is_frozen_out_of_the_collectors_passes():
    """After `freeze_startup_heap` a full collection visits only what was made
    since (a planner's 120,000 start-up objects cost 37 ms a collection)."""
    code = ("import gc, planner.service\n"
            "from bridge.service import freeze_startup_heap\n"
            "before = len(gc.get_objects())\n"
            "frozen = freeze_startup_heap()\n"
            "print(before, frozen, len(gc.get_objects()))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         check=True)
    before, frozen, after = (int(x) for x in out.stdout.split())
    assert before > 10_000 and frozen >= before // 2 and after < 1_000
