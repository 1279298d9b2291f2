"""`panelnav bench planner --quick` runs and reports every case it promises
(timings are reported, never asserted: see the README's Benchmarks)."""

from __future__ import annotations

from panelnav.bench_planner import format_results, run_planner_bench


def test_quick_planner_bench_reports_all_cases_and_baselines():
    results = run_planner_bench(quick=True, repeats=1)
    cases = results["cases"]
    assert [(c["boxes"], c["subdivide"]) for c in cases] == [(1, "1x1"), (10, "1x1"), (1, "3x3")]
    assert [c["panels"] for c in cases] == [6, 60, 54]
    for c in cases:
        assert c["solve_s"] > 0 and c["velocity_1pt_s"] > 0 and c["velocity_many_s"] > 0
    baseline = cases[1]
    for key in ("numpy_matrix_s", "python_matrix_s", "python_velocity_1pt_s", "quadrature_matrix_s_estimated"):
        assert baseline[key] > 0
    text = format_results(results)
    assert "baselines, same run" in text and "quadrature" in text


def test_saturation_bench_floods_each_process_alone_and_counts_its_answers():
    from panelnav.bench_chain import saturation

    r = saturation(duration_s=1.0)
    assert r["planner"]["states_in_per_s"] > 0 and r["planner"]["guidance_out_per_s"] > 0
    assert r["gs"]["guidance_in_per_s"] > 0 and r["gs"]["commands_out_per_s"] > 0
    assert r["vehicle"]["states_out_per_s"] > 0 and r["vehicle"]["vehicle_time_per_wall_s"] > 0


def test_chain_bench_takes_the_samples_it_is_asked_for_while_the_mission_flies():
    from panelnav.bench_chain import format_chain_results, run_chain_bench

    r = run_chain_bench(duration_s=240.0, samples=100, speedup=5.0, saturation_s=0.5)
    assert r["state_to_command"]["n"] >= 100 and r["flights"] >= 1
    assert r["state_to_command"]["p50_ms"] <= r["state_to_command"]["p99_ms"] <= r["state_to_command"]["max_ms"]
    assert "n=" in format_chain_results(r)


def test_mavlink_bench_times_both_directions_through_a_real_bridge_process():
    from panelnav.bench_mavlink import run_mavlink_bench

    r = run_mavlink_bench(duration_s=3.0)
    assert r["telemetry_wire_to_bus"]["n"] > 20
    assert r["command_bus_to_wire"]["n"] > 3
    assert r["udp_one_hop"]["n"] == 2000
