"""`panelnav bench fly`: how much faster than real time the in-process flight runs.

Reports simulated seconds per wall-clock second for a scenario (paper-1 by
default), best of ``repeats``, and in the same run the same flight with the
pure-numpy panel kernels as the baseline, so the ratio survives a noisy machine.

It also says where the time goes: one more flight with each stage's entry
points timed (`StageTimer`: simulation, range finder, map, field solve, field
evaluation, safety monitor; the rest is "other"), as shares of that flight's
wall time. The timing wraps the classes' methods for that flight only, so
`fly` itself carries no instrumentation; the wrappers cost about a
microsecond a call, which the shares include.
"""

from __future__ import annotations

import contextlib
import functools
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from panelnav.fly import fly
from panelnav.scenario import Scenario, load_scenario

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "paper-1.yaml"
STAGES = ("simulation", "range finder", "map", "field solve", "field evaluation", "safety monitor", "other")


def _stage_methods() -> list[tuple[type, str, str]]:
    """(class, method, stage) of every timed entry point."""
    from planner.field import PotentialField
    from planner.local_map import LocalMap
    from planner.mission import AvoidancePlanner
    from planner.safety import SafetyMonitor
    from sim_vehicle.simulation import FlightMonitor, SimulatedVehicle

    return [(SimulatedVehicle, "step", "simulation"), (FlightMonitor, "sample", "simulation"),
            (SimulatedVehicle, "scan", "range finder"), (LocalMap, "update", "map"), (LocalMap, "recentre", "map"),
            (LocalMap, "boxes", "map"), (AvoidancePlanner, "_ensure_field", "field solve"),
            (PotentialField, "velocity", "field evaluation"), (SafetyMonitor, "step", "safety monitor")]


class StageTimer:
    """Exclusive wall time per stage: a timed call nested in another (the map
    read inside the planner's refresh, say) counts for its own stage only."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(STAGES, 0.0)
        self._inner: list[float] = []  # per open call: time spent in timed calls nested in it

    def wrap(self, method: Callable[..., Any], stage: str) -> Callable[..., Any]:
        clock, seconds, inner = time.perf_counter, self.seconds, self._inner

        @functools.wraps(method)
        def timed(*args: Any, **kwargs: Any) -> Any:
            inner.append(0.0)
            t0 = clock()
            try:
                return method(*args, **kwargs)
            finally:
                elapsed = clock() - t0
                nested = inner.pop()
                seconds[stage] += elapsed - nested
                if inner:
                    inner[-1] += elapsed

        return timed

    @contextlib.contextmanager
    def installed(self) -> Iterator[StageTimer]:
        """The stage methods timed while inside (restored after, even on error)."""
        saved = [(cls, name, cls.__dict__[name]) for cls, name, _ in _stage_methods()]
        try:
            for cls, name, stage in _stage_methods():
                setattr(cls, name, self.wrap(cls.__dict__[name], stage))
            yield self
        finally:
            for cls, name, method in saved:
                setattr(cls, name, method)


def stage_shares(scenario: Scenario) -> tuple[float, dict[str, float]]:
    """One timed flight: its wall time and each stage's share of it (sums to 1)."""
    timer = StageTimer()
    with timer.installed():
        t0 = time.perf_counter()
        fly(scenario)
        wall = time.perf_counter() - t0
    timer.seconds["other"] = max(wall - sum(v for k, v in timer.seconds.items() if k != "other"), 0.0)
    return wall, {k: v / wall for k, v in timer.seconds.items()}


def _time_flight(scenario_path: Path, repeats: int) -> tuple[float, float, dict[str, Any]]:
    scenario = load_scenario(scenario_path)
    best, summary = float("inf"), {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fly(scenario)
        best = min(best, time.perf_counter() - t0)
        summary = result.summary
    return best, float(summary["time_s"]), summary


def run_fly_bench(scenario: str | Path | None = None, repeats: int = 3) -> dict[str, Any]:
    """The flight's speed (best of ``repeats``), its stage shares, and the numpy-kernels baseline, in one run."""
    path = Path(scenario) if scenario else DEFAULT_SCENARIO
    fly(load_scenario(path))  # warm caches (compiled kernels, imports)
    wall, sim, summary = _time_flight(path, repeats)
    timed_wall, shares = stage_shares(load_scenario(path))
    previous = os.environ.get("PANELNAV_KERNELS")
    os.environ["PANELNAV_KERNELS"] = "numpy"
    try:
        base_wall, base_sim, _ = _time_flight(path, 1)
    finally:
        if previous is None:
            os.environ.pop("PANELNAV_KERNELS", None)
        else:
            os.environ["PANELNAV_KERNELS"] = previous
    return {
        "scenario": str(path), "simulated_s": sim, "wall_s": wall, "speedup": sim / wall,
        "numpy_kernels_wall_s": base_wall, "numpy_kernels_speedup": base_sim / base_wall,
        "field_solves": summary["field_solves"], "reached_goal": summary["reached_goal"],
        "timed_wall_s": timed_wall, "stage_shares": shares,
    }


def format_fly_results(r: dict[str, Any]) -> str:
    """The bench's text report."""
    gain = r["numpy_kernels_wall_s"] / r["wall_s"]
    shares = ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["stage_shares"].items())
    return (f"{Path(r['scenario']).name}: {r['simulated_s']:.1f} s simulated in {r['wall_s']:.3f} s wall"
            f" = {r['speedup']:.0f}x real time ({r['field_solves']} field solves)\n"
            f"  stages (one timed flight, {r['timed_wall_s']:.3f} s): {shares}\n"
            f"  baseline, same run, numpy kernels: {r['numpy_kernels_wall_s']:.3f} s = "
            f"{r['numpy_kernels_speedup']:.0f}x real time (compiled kernels x{gain:.2f})")
