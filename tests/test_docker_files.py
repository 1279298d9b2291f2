"""The Docker files, checked as far as a machine without a Docker engine allows:
the real Compose v2 binary validates the compose file, it also validates
against the Compose Specification's JSON schema, every command it names is a
real `panelnav` subcommand that parses, and the Dockerfile installs the way
.ci/run does."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import compose
import jsonschema
import pytest
import yaml

from panelnav.cli import build_parser
from tests.conftest import ROOT

COMPOSE = ROOT / "docker" / "compose.yaml"
DOCKERFILE = ROOT / "docker" / "Dockerfile"
SHARED_SCHEMA = ROOT.parent / "shared" / "schemas" / "compose-spec.json"
SCHEMA = SHARED_SCHEMA if SHARED_SCHEMA.exists() else ROOT / "docker" / "compose-spec.json"
BINARY = Path(compose.__file__).parent / "docker-compose"  # the wrapper script always exits 0: call this


def compose_config(*extra: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BINARY), "-f", str(COMPOSE), *extra, "config", "--format", "json"],
                          capture_output=True, text=True, timeout=60, check=False,
                          env={**os.environ, **(env or {})})


def test_compose_v2_accepts_the_file_with_and_without_the_router_profile():
    for extra in ((), ("--profile", "router")):
        result = compose_config(*extra)
        assert result.returncode == 0, result.stderr


def test_the_mavlink_profile_replaces_the_vehicle_by_the_bridge_and_the_sensor():
    default = set(json.loads(compose_config().stdout)["services"])
    mavlink = json.loads(compose_config(env={"COMPOSE_PROFILES": "mavlink"}).stdout)["services"]
    assert default == {"vehicle", "planner", "gs"}
    assert set(mavlink) == {"bridge", "sensor", "planner", "gs"}
    assert "vehicle" in mavlink["bridge"]["networks"]["default"]["aliases"]  # planner and gs connect unchanged
    broken = subprocess.run([str(BINARY), "-f", "-", "config", "-q"], input="services: {x: {image: 3, ports: q}}",
                            capture_output=True, text=True, timeout=60, check=False)
    assert broken.returncode != 0  # the binary really checks


def test_compose_file_validates_against_the_compose_specification_schema():
    if not SCHEMA.exists():
        pytest.fail(f"the Compose Specification schema is expected at {SCHEMA}")
    schema = json.loads(SCHEMA.read_text())  # draft-07, says its README
    jsonschema.Draft7Validator(schema).validate(yaml.safe_load(COMPOSE.read_text()))


def test_every_compose_command_is_a_panelnav_subcommand_that_parses():
    services = {}
    for profiles in ("sim,router", "mavlink"):
        services |= json.loads(compose_config(env={"COMPOSE_PROFILES": profiles}).stdout)["services"]
    parser = build_parser()
    checked = 0
    for name, service in services.items():
        if service.get("image", "").startswith("eclipse/zenoh"):
            continue
        command = service["command"]
        args = parser.parse_args(command)  # exits (SystemExit) on an unknown subcommand or option
        assert args.command == command[0], name
        if "--scenario" in command or args.command in ("vehicle", "planner", "sensor"):
            scenario = command[command.index("--scenario") + 1] if "--scenario" in command else command[1]
            assert (ROOT / scenario).exists(), scenario
        checked += 1
    assert checked == 5


def test_dockerfile_installs_with_the_steps_ci_uses():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    runs = [line.removeprefix("RUN ").strip() for line in DOCKERFILE.read_text().splitlines()
            if line.startswith("RUN ")]
    assert runs, "the Dockerfile installs nothing"
    for step in runs:
        assert step in (line.strip() for line in ci), f"{step!r} is not a step of .ci/run"
