"""`panelnav field` and the scenario loader, as a user meets them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from panelnav.cli import main
from panelnav.errors import ConfigError
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS

GOOD = """\
name: t
home: {lat_deg: 39.0, lon_deg: -9.0}
start: {position_m: [0, 0, 180], heading_deg: 180}
goals: [[0, -2000, 150]]
obstacles:
  - {center: [0, -800], size: [200, 100], height: 300}
"""


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "panelnav.cli", *args], capture_output=True, text=True,
                          timeout=120, check=False)


def test_field_prints_strengths_and_the_reference_at_the_start():
    result = run_cli("field", str(SCENARIOS / "paper-1.yaml"), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["panels"] == 24 and len(report["strengths"]) == 24
    assert report["a_max"] > 0 and report["total_source_strength"] < report["lambda_g"]
    assert 0.0 <= report["heading_deg"] < 360.0 and abs(report["vrate_mps"]) <= 3.3


def test_field_table_output(capsys):
    assert main(["field", str(SCENARIOS / "paper-2.yaml")]) == 0
    out = capsys.readouterr().out
    assert "18 panels" in out and "heading" in out and "lambda_g" in out


@pytest.mark.parametrize(("text", "needle"), [
    (GOOD.replace("height: 300", "height: -5"), "obstacles[0].height"),
    (GOOD.replace("height: 300", "height: tall"), "obstacles[0].height"),
    (GOOD.replace("[0, -2000, 150]", "[0, -2000]"), "goals[0]"),
    (GOOD + "planner: {safety_ratio: 1.5}\n", "planner.safety_ratio"),
    (GOOD + "planner: {safty_ratio: 0.5}\n", "safty_ratio"),
    (GOOD.replace("lat_deg: 39.0", "lat_deg: 91"), "home.lat_deg"),
    ("name: [unclosed\n", "not valid YAML"),
])
def test_bad_scenario_names_file_key_and_expectation(tmp_path, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and needle in str(info.value)
    result = run_cli("field", str(path))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and needle in result.stderr


def test_missing_file_and_infeasible_field_are_one_line_errors(tmp_path):
    result = run_cli("field", str(tmp_path / "nope.yaml"))
    assert result.returncode == 2 and "cannot read" in result.stderr and "Traceback" not in result.stderr
    inside = tmp_path / "inside.yaml"
    inside.write_text(GOOD.replace("[0, -2000, 150]", "[0, -800, 150]"))
    result = run_cli("field", str(inside))
    assert result.returncode == 1 and "GoalInsideObstacleError" in result.stderr
    assert "Traceback" not in result.stderr


def test_unknown_subcommand_is_a_usage_error():
    result = run_cli("fly-to-the-moon")
    assert result.returncode == 2 and "invalid choice" in result.stderr


@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_paper_scenarios_load(name):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    assert sc.start.heading_deg == 180.0 and sc.start.position_m[2] == 180.0
    assert sc.goals[0] == [0.0, -2000.0, 150.0]


@pytest.mark.parametrize(("extra", "needle"), [
    ("sensor: {range_m: -1}\n", "sensor.range_m"),
    ("turbulence: {w20_mps: -3}\n", "turbulence.w20_mps"),
    ("map: {unseen_top: guess}\n", "map.unseen_top"),
    ("mission: {goal_radius_m: 0}\n", "mission.goal_radius_m"),
    ("wind: {mean_mps: [1, 2]}\n", "wind.mean_mps"),
    ("aircraft: no-such-plane\n", "no-such-plane"),
])
def test_bad_flight_sections_name_the_key(tmp_path, extra, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(GOOD + extra)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert needle in str(info.value)
    result = run_cli("fly", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "Traceback" not in result.stderr
