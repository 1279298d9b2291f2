"""`panelnav eval`: the mission generator keeps its rules, the evaluation
writes what it promises, and every run replays from its scenario file."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import shapely.affinity
import shapely.geometry

from panelnav.eval_fields import random_mission
from panelnav.evaluate import VARIANTS, _scenario_yaml, evaluate
from panelnav.fly import fly
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS

BASE = load_scenario(SCENARIOS / "paper-1.yaml")


def _shape(o):
    (cx, cy), (a, b) = o.center, o.size
    return shapely.affinity.rotate(shapely.geometry.box(cx - a / 2, cy - b / 2, cx + a / 2, cy + b / 2), o.yaw_deg,
                                   origin=(cx, cy))


def test_missions_are_deterministic_and_keep_the_generators_rules():
    kinds = set()
    for seed in range(60):
        m = random_mission(seed, BASE)
        assert random_mission(seed, BASE).scenario == m.scenario
        sc = m.scenario
        kinds.add(m.kind)
        assert 1 <= len(sc.obstacles) <= 12
        start, goal = np.array(sc.start.position_m), np.array(sc.goals[0])
        shapes = [_shape(o) for o in sc.obstacles]
        for o, s in zip(sc.obstacles, shapes, strict=True):
            assert all(20.0 <= side <= 500.0 for side in o.size) and 20.0 <= o.height <= 1000.0
            assert s.distance(shapely.geometry.Point(start[:2])) >= BASE.sensor.range_m - 1e-6
            assert s.distance(shapely.geometry.Point(goal[:2])) >= 150.0 - 1e-6
        for i, a in enumerate(shapes):
            assert all(a.distance(b) >= 30.0 - 1e-6 for b in shapes[i + 1:])
        assert np.hypot(*sc.wind.mean_mps[:2]) <= 8.0 and sc.turbulence.w20_mps > 0.0
        bearing = math.degrees(math.atan2(goal[0] - start[0], goal[1] - start[1]))
        assert abs((sc.start.heading_deg - bearing + 180.0) % 360.0 - 180.0) <= 90.0
    assert kinds == {"clutter", "gap", "wall"}


def test_a_mission_replays_from_its_scenario_file_exactly(tmp_path):
    sc = random_mission(3, BASE).scenario
    path = tmp_path / "seed-3.yaml"
    path.write_text(_scenario_yaml(sc))
    again = load_scenario(path)
    a, b = fly(sc).summary, fly(again).summary
    for key in ("reached_goal", "collisions", "time_s", "path_length_m", "min_clearance_m"):
        assert a[key] == b[key]


def test_evaluate_writes_the_table_the_histograms_and_replayable_failures(tmp_path):
    out = tmp_path / "eval"
    summary = evaluate(n=4, seed=0, workers=2, out=out, ablation_n=1)
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 + (len(VARIANTS) - 1)
    assert {r["outcome"] for r in rows} <= {"reached", "collision", "stall", "timeout", "infeasible field"}
    assert summary["variants"]["base"]["runs"] == 4 and set(summary["variants"]) == set(VARIANTS)
    assert json.loads((out / "summary.json").read_text())["flights"] == len(rows)
    for name in ("clearance.png", "path_ratio.png"):
        assert (out / name).stat().st_size > 1000
    failed = [r for r in rows if r["variant"] == "base" and r["outcome"] != "reached"]
    for r in failed:
        replay = load_scenario(out / "failures" / f"seed-{r['seed']}.yaml")
        assert fly(replay).summary["time_s"] == pytest.approx(float(r["time_s"]))


def test_eval_cli_refuses_bad_counts_without_a_traceback():
    result = subprocess.run([sys.executable, "-m", "panelnav.cli", "eval", "--n", "0"], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2 and "--n must be at least 1" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_wall_seen_inside_the_turn_radius_is_an_unavoidable_collision():
    """40 m ahead at detection: no escape (85 m turn radius, 3.3 m/s climb) clears a 1 km wall."""
    from panelnav.collision_analysis import analyse_collision
    from tests.test_fly import _wall_ahead

    result = fly(_wall_ahead(40.0))
    a = analyse_collision(result)
    assert result.summary["outcome"] == "collision"
    assert a["avoidable"] is False and a["escapes_clear"] == [] and a["detected_t_s"] == 0.0


def test_a_box_known_for_many_seconds_and_hit_without_the_monitor_was_avoidable():
    """Seed 15 of the generator with the monitor off: the hit box was in the map for
    26 s before contact, and from there an escape clears the true obstacles; with
    the monitor on the same mission does not collide. (Seed 1 was this case until
    the map's height fix, seed 25 until the map remembered 2 km: without the
    monitor each now reaches the goal.)"""
    from panelnav.collision_analysis import analyse_collision
    from panelnav.evaluate import _with

    sc = random_mission(15, BASE).scenario
    off = fly(_with(sc, {"mission": {"safety": {"enabled": False}}}))
    assert off.summary["outcome"] == "collision"
    a = analyse_collision(off)
    assert a["avoidable"] is True and a["known_for_s"] > 5.0 and 0.0 <= a["coverage_at_contact"] <= 1.0
    assert fly(sc).summary["outcome"] != "collision"
