"""`panelnav bench fly`: how much faster than real time the in-process flight runs.

Reports simulated seconds per wall-clock second for a scenario (paper-1 by
default), best of ``repeats``, and in the same run the same flight with the
pure-numpy panel kernels as the baseline, so the ratio survives a noisy machine.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from panelnav.fly import fly
from panelnav.scenario import load_scenario

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "paper-1.yaml"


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
    path = Path(scenario) if scenario else DEFAULT_SCENARIO
    fly(load_scenario(path))  # warm caches (compiled kernels, imports)
    wall, sim, summary = _time_flight(path, repeats)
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
    }


def format_fly_results(r: dict[str, Any]) -> str:
    gain = r["numpy_kernels_wall_s"] / r["wall_s"]
    return (f"{Path(r['scenario']).name}: {r['simulated_s']:.1f} s simulated in {r['wall_s']:.2f} s wall"
            f" = {r['speedup']:.0f}x real time ({r['field_solves']} field solves)\n"
            f"  baseline, same run, numpy kernels: {r['numpy_kernels_wall_s']:.2f} s = "
            f"{r['numpy_kernels_speedup']:.0f}x real time (compiled kernels x{gain:.2f})")
