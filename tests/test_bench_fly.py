"""`panelnav bench fly`'s stage timing: each stage gets its own time only
(a timed call inside another is not counted twice), and the class methods are
restored after the timed flight."""

from __future__ import annotations

import itertools

from panelnav import bench_fly
from panelnav.bench_fly import StageTimer
from sim_vehicle.simulation import SimulatedVehicle


def test_a_timed_call_nested_in_another_counts_for_its_own_stage_only(monkeypatch):
    ticks = itertools.count()  # a clock that advances one unit per reading
    monkeypatch.setattr(bench_fly.time, "perf_counter", lambda: float(next(ticks)))
    timer = StageTimer()
    inner = timer.wrap(lambda: None, "map")  # reads: 2 (in, out) -> 1 unit

    def outer_body() -> None:
        inner()
        inner()

    outer = timer.wrap(outer_body, "field solve")
    outer()  # outer reads 0 and 5: 5 units, 2 of them inside the two inner calls (1 to 2, 3 to 4)
    assert timer.seconds["map"] == 2.0
    assert timer.seconds["field solve"] == 3.0


def test_the_stage_methods_are_restored_after_the_timed_flight():
    step = SimulatedVehicle.__dict__["step"]
    timer = StageTimer()
    try:
        with timer.installed():
            assert SimulatedVehicle.__dict__["step"] is not step
            raise RuntimeError("the flight failed")
    except RuntimeError:
        pass
    assert SimulatedVehicle.__dict__["step"] is step
