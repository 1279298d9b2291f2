"""The Docker files, checked as far as a machine without a Docker engine allows:
the real Compose v2 binary validates the compose file, it also validates
against the Compose Specification's JSON schema, every command it names is a
real `panelnav` subcommand that parses, the router profile makes every process
the router's client, and the Dockerfile installs as a user would (not editable,
no test extra) from a base image given as a build argument, runs unprivileged
and has a healthcheck. tests/test_compose_stack.py runs the stack for real."""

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
ROUTER_ENV = ROOT / "docker" / "router.env"
DOCKERFILE = ROOT / "docker" / "Dockerfile"
SHARED_SCHEMA = ROOT.parent / "shared" / "schemas" / "compose-spec.json"
SCHEMA = SHARED_SCHEMA if SHARED_SCHEMA.exists() else ROOT / "docker" / "compose-spec.json"
BINARY = Path(compose.__file__).parent / "docker-compose"  # the wrapper script always exits 0: call this


def compose_config(*extra: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BINARY), "-f", str(COMPOSE), *extra, "config", "--format", "json"],
                          capture_output=True, text=True, timeout=60, check=False,
                          env={**os.environ, **(env or {})})


def test_compose_v2_accepts_the_file_with_and_without_the_router_profile():
    for extra in ((), ("--env-file", str(ROUTER_ENV))):
        result = compose_config(*extra)
        assert result.returncode == 0, result.stderr


def test_the_router_profile_puts_every_process_of_the_chain_behind_the_router():
    services = json.loads(compose_config("--env-file", str(ROUTER_ENV)).stdout)["services"]
    assert set(services) == {"router", "vehicle", "planner", "gs"}
    assert services["router"]["command"] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    vehicle = services["vehicle"]["command"]
    assert vehicle[vehicle.index("--listen") + 1] == ""  # the vehicle listens on nothing: a client too
    for name in ("vehicle", "planner", "gs"):
        command = services[name]["command"]
        assert command[command.index("--connect") + 1] == "tcp/router:7447", name
    assert [(p["host_ip"], p["published"]) for p in services["router"]["ports"]] == [("127.0.0.1", "7448")]


def test_the_bus_is_published_on_the_hosts_loopback_only_on_ports_the_environment_may_move():
    for env in ({}, {"PANELNAV_HOST_PORT": "17001", "PANELNAV_ROUTER_HOST_PORT": "17002"}):
        for extra in ((), ("--env-file", str(ROUTER_ENV))):
            services = json.loads(compose_config(*extra, env=env).stdout)["services"]
            published = {(name, p["host_ip"], p["published"]) for name, service in services.items()
                         for p in service.get("ports", ())}
            assert published <= {("vehicle", "127.0.0.1", env.get("PANELNAV_HOST_PORT", "7447")),
                                 ("router", "127.0.0.1", env.get("PANELNAV_ROUTER_HOST_PORT", "7448"))}
            assert ("vehicle", "127.0.0.1", env.get("PANELNAV_HOST_PORT", "7447")) in published


def test_one_service_builds_the_one_image_every_service_runs_and_the_environment_names_both():
    for profiles in ("sim", "sim,router", "mavlink"):
        services = json.loads(compose_config(env={"COMPOSE_PROFILES": profiles}).stdout)["services"]
        assert {s["image"] for s in services.values()} == {"panelnav:latest"}
        assert [name for name, s in services.items() if "build" in s] == ["planner"]  # one build, one image
        assert services["planner"]["build"]["args"]["BASE_IMAGE"] == "python:3.11-slim"
    moved = json.loads(compose_config(env={"PANELNAV_IMAGE": "panelnav-ci:x", "PANELNAV_BASE_IMAGE": "base:y"})
                       .stdout)["services"]
    assert {s["image"] for s in moved.values()} == {"panelnav-ci:x"}
    assert moved["planner"]["build"]["args"]["BASE_IMAGE"] == "base:y"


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
        command = service["command"]
        args = parser.parse_args(command)  # exits (SystemExit) on an unknown subcommand or option
        assert args.command == command[0], name
        if "--scenario" in command or args.command in ("vehicle", "planner", "sensor"):
            scenario = command[command.index("--scenario") + 1] if "--scenario" in command else command[1]
            assert (ROOT / scenario).exists(), scenario
        checked += 1
    assert checked == 6


def _dockerfile_lines() -> list[str]:
    """The Dockerfile's instructions, continuation lines joined, comments dropped."""
    lines, current = [], ""
    for raw in DOCKERFILE.read_text().splitlines():
        if raw.lstrip().startswith("#") or not raw.strip():
            continue
        current += raw.rstrip().removesuffix("\\") + " "
        if not raw.rstrip().endswith("\\"):
            lines.append(" ".join(current.split()))
            current = ""
    return lines


def test_dockerfile_takes_its_base_as_a_build_argument_with_the_users_default():
    lines = _dockerfile_lines()
    assert lines[0] == "ARG BASE_IMAGE=python:3.11-slim"
    assert lines[1] == "FROM ${BASE_IMAGE}"


def test_dockerfile_installs_the_package_as_a_user_would_and_runs_unprivileged():
    lines = _dockerfile_lines()
    runs = [line.removeprefix("RUN ") for line in lines if line.startswith("RUN ")]
    installs = [r for r in runs if "pip install" in r]
    assert len(installs) == 1
    assert " -e " not in installs[0] and "[test]" not in installs[0] and "--editable" not in installs[0]
    users = [line.split()[1] for line in lines if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert lines.index(next(line for line in lines if line.startswith("USER "))) < lines.index(
        next(line for line in lines if line.startswith("ENTRYPOINT ")))


def test_dockerfile_healthcheck_is_a_panelnav_command_that_parses():
    (check,) = [line for line in _dockerfile_lines() if line.startswith("HEALTHCHECK ")]
    command = json.loads(check[check.index(" CMD ") + len(" CMD "):])
    assert command[0] == "panelnav"
    assert build_parser().parse_args(command[1:]).command == "health"
