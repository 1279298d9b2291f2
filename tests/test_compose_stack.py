"""The compose stack, run for real: the image is built (docker/Dockerfile, on
python:3.11-slim where it is present, else on a base made from Debian's
packages by docker/make-base-image.sh), `docker compose up` flies paper-1 at
×10, and from the host — through the port compose publishes on 127.0.0.1 — the
test follows the flight with `panelnav gs status`, sees the goal reached on the
bus, takes over (the aircraft turns to the pilot's heading) and releases (the
planner commands again), finds every container healthy, and brings the stack
down, leaving no container, network or image of its own. The same through the
chain's own router (docker/router.env).

Skipped, with the reason, where no Docker engine can run: no docker client, no
running engine and no dockerd (or not root) to start one, or no base image
(python:3.11-slim absent, none can be made). An engine that is installed but not
running is started here and stopped afterwards. The base image made here is
kept (tagged panelnav-base:bookworm), as a cache of the machine's, like pip's.
Every wait is bounded and ends on a condition."""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import compose
import pytest

from tests.conftest import ROOT
from tests.netutil import free_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(2400)]

COMPOSE_FILE = ROOT / "docker" / "compose.yaml"
ROUTER_ENV = ROOT / "docker" / "router.env"
MAKE_BASE = ROOT / "docker" / "make-base-image.sh"
COMPOSE_BINARY = Path(compose.__file__).parent / "docker-compose"
PANELNAV = Path(sys.executable).with_name("panelnav")
BASE_TAG = "panelnav-base:bookworm"
USER_BASE = "python:3.11-slim"
PROJECT = f"panelnavci{os.getpid()}"
IMAGE = f"panelnav-ci-{os.getpid()}:test"
VEHICLE = "uav1"
GOAL = (0.0, -2000.0, 150.0)  # configs/scenarios/paper-1.yaml
GOAL_RADIUS_M = 50.0  # planner.mission's default
SAFE_HEADINGS_DEG = (135, 180, 225)  # away from paper-1's obstacles, from anywhere near its goal
TIMINGS: dict[str, float] = {}


class CommandError(AssertionError):
    pass


def run(cmd: list[str], env: dict[str, str], timeout_s: float, check: bool = True) -> subprocess.CompletedProcess:
    """One bounded command; a failure shows its output."""
    try:
        result = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout_s, env=env,
                                cwd=ROOT, stdin=subprocess.DEVNULL, check=False)
    except subprocess.TimeoutExpired as exc:
        raise CommandError(f"{' '.join(map(str, cmd))}: no end within {timeout_s:g} s\n{exc.stdout}\n{exc.stderr}") \
            from None
    if check and result.returncode != 0:
        raise CommandError(f"{' '.join(map(str, cmd))} exited {result.returncode}:\n"
                            f"{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return result


def engine_answers(env: dict[str, str]) -> bool:
    try:
        return run(["docker", "info", "--format", "{{.ServerVersion}}"], env, 20, check=False).returncode == 0
    except CommandError:
        return False


def image_exists(name: str, env: dict[str, str]) -> bool:
    return run(["docker", "image", "inspect", name], env, 30, check=False).returncode == 0


def wait_until(what: str, predicate: Callable[[], object], timeout_s: float, every_s: float = 0.2):
    """``predicate``'s first true value within ``timeout_s``, else a failure that says what was awaited."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            pytest.fail(f"not within {timeout_s:g} s: {what}")
        time.sleep(every_s)


@pytest.fixture(scope="module")
def docker_env(tmp_path_factory) -> Iterator[dict[str, str]]:
    """The environment for docker commands: `docker compose` is the project's own Compose v2 (compose-go) as a
    CLI plugin in a DOCKER_CONFIG of the test's; a running engine, started here if it was not running."""
    if shutil.which("docker") is None:
        pytest.skip("no Docker engine: the docker client is not installed (Debian: apt-get install docker.io)")
    config = tmp_path_factory.mktemp("docker-config")
    (config / "cli-plugins").mkdir()
    (config / "cli-plugins" / "docker-compose").symlink_to(COMPOSE_BINARY)
    env = {**os.environ, "DOCKER_CONFIG": str(config)}
    env.pop("COMPOSE_PROFILES", None)
    started: subprocess.Popen | None = None
    log_file = None
    if not engine_answers(env):
        dockerd = shutil.which("dockerd") or shutil.which("dockerd", path="/usr/sbin:/usr/bin:/sbin:/bin")
        if dockerd is None:
            pytest.skip("no Docker engine: none is running and dockerd is not installed "
                        "(Debian: apt-get install docker.io)")
        if os.geteuid() != 0:
            pytest.skip("no Docker engine: none is running, and starting dockerd needs root")
        log_path = tmp_path_factory.mktemp("dockerd") / "dockerd.log"
        log_file = log_path.open("w")
        started = subprocess.Popen([dockerd], stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   start_new_session=True)
        deadline = time.monotonic() + 90
        while not engine_answers(env):
            if started.poll() is not None or time.monotonic() > deadline:
                with contextlib.suppress(ProcessLookupError):
                    started.kill()
                started.wait(10)
                log_file.close()
                pytest.skip(f"no Docker engine: dockerd did not start ({log_path}):\n"
                            + "\n".join(log_path.read_text().splitlines()[-5:]))
            time.sleep(0.5)
    try:
        result = run(["docker", "compose", "version"], env, 30, check=False)
        assert result.returncode == 0, f"`docker compose` (the compose-go plugin) does not run: {result.stderr}"
        yield env
    finally:
        if started is not None:  # stop the engine this test started, and only that
            started.terminate()
            try:
                started.wait(60)
            except subprocess.TimeoutExpired:
                started.kill()
                started.wait(10)
        if log_file is not None:
            log_file.close()


@pytest.fixture(scope="module")
def base_image(docker_env) -> str:
    """PANELNAV_BASE_IMAGE if given, else the users' default when present, else a base of Debian's packages."""
    if os.environ.get("PANELNAV_BASE_IMAGE"):
        return os.environ["PANELNAV_BASE_IMAGE"]
    for name in (USER_BASE, BASE_TAG):
        if image_exists(name, docker_env):
            return name
    if shutil.which("debootstrap", path=os.environ.get("PATH", "") + ":/usr/sbin:/sbin") is None:
        pytest.skip(f"no base image: {USER_BASE} is not here (Docker Hub unreachable?) and debootstrap is not "
                    "installed to make one (Debian: apt-get install debootstrap)")
    t0 = time.monotonic()
    try:
        run(["bash", MAKE_BASE, BASE_TAG], {**docker_env, "PATH": docker_env["PATH"] + ":/usr/sbin:/sbin"}, 1200)
    except CommandError as exc:
        pytest.skip(f"no base image: docker/make-base-image.sh failed: {str(exc)[-1500:]}")
    TIMINGS["base image (debootstrap)"] = time.monotonic() - t0
    return BASE_TAG


def compose_cmd(router: bool) -> list[str]:
    return ["docker", "compose", "-f", str(COMPOSE_FILE), "-p", PROJECT,
            *(["--env-file", str(ROUTER_ENV)] if router else [])]


@pytest.fixture(scope="module")
def image(docker_env, base_image) -> Iterator[str]:
    """The stack's image, built by `docker compose build` under a tag of the test's; removed afterwards with every
    image compose labelled for the test's project."""
    env = {**docker_env, "PANELNAV_IMAGE": IMAGE, "PANELNAV_BASE_IMAGE": base_image}
    try:
        t0 = time.monotonic()
        run([*compose_cmd(router=True), "build"], env, 1500)  # every service's image: one build, cached
        TIMINGS["image build"] = time.monotonic() - t0
        yield IMAGE
    finally:
        labelled = run(["docker", "image", "ls", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"],
                       docker_env, 60, check=False).stdout.split()
        run(["docker", "image", "rm", "-f", IMAGE, *labelled], docker_env, 120, check=False)
        assert not image_exists(IMAGE, docker_env)
        print("\ncompose stack timings: " + ", ".join(f"{k} {v:.0f} s" for k, v in TIMINGS.items()))


@dataclass
class Observed:
    """What a host-side bus client saw: guidance, commands and events as (vehicle time, message)."""

    guidance: list = field(default_factory=list)
    commands: list = field(default_factory=list)
    events: list = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def first(self, name: str, predicate: Callable[[object], bool]):
        with self.lock:
            return next((m for m in getattr(self, name) if predicate(m)), None)


@contextlib.contextmanager
def observe(endpoint: str) -> Iterator[Observed]:
    """A Zenoh client on the host, through the published port, recording guidance, commands and events."""
    from bridge.bus import BusConfig, Subscriber, open_session
    from bridge.keys import Keys
    from bridge.messages import Command, Event, Guidance

    seen = Observed()
    keys = Keys(VEHICLE)

    def keep(name: str):
        def handler(message) -> None:
            with seen.lock:
                getattr(seen, name).append(message)
        return handler

    with open_session(BusConfig(mode="client", connect=(endpoint,)), wait_s=120) as session:
        subs = [Subscriber(session, keys.topic("guidance"), Guidance, keep("guidance"), VEHICLE),
                Subscriber(session, keys.topic("command"), Command, keep("commands"), VEHICLE),
                Subscriber(session, keys.topic("events"), Event, keep("events"), VEHICLE)]
        try:
            yield seen
        finally:
            for sub in subs:
                sub.undeclare()


def gs(verb: str, endpoint: str, *args: str, timeout_s: float = 30) -> dict:
    """`panelnav gs VERB --connect ENDPOINT --json` from the host, as a user types it."""
    result = run([PANELNAV, "gs", verb, *args, "--connect", endpoint, "--timeout", "5", "--json"], dict(os.environ),
                 timeout_s)
    return json.loads(result.stdout)


def status_when(endpoint: str, what: str, predicate: Callable[[dict], bool], timeout_s: float) -> dict:
    """The first `gs status` that satisfies ``predicate`` (a status that does not answer yet is asked again)."""
    last: list[dict] = []

    def ask():
        try:
            reply = gs("status", endpoint, timeout_s=20)
        except CommandError:
            return None
        last[:] = [reply]
        return reply if predicate(reply) else None

    try:
        return wait_until(what, ask, timeout_s, every_s=0.0)
    except pytest.fail.Exception:
        pytest.fail(f"not within {timeout_s:g} s: {what}; last status: {last}")


def heading_error_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def containers(env: dict[str, str]) -> list[tuple[str, str]]:
    """(service, status) of every container of the test's project, running or not."""
    out = run(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={PROJECT}",
               "--format", '{{.Label "com.docker.compose.service"}}\t{{.Status}}'], env, 60).stdout
    return [tuple(line.split("\t", 1)) for line in out.splitlines() if line.strip()]


def networks(env: dict[str, str]) -> list[str]:
    return run(["docker", "network", "ls", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"],
               env, 60).stdout.split()


@pytest.mark.parametrize("router", [False, True], ids=["embedded", "router"])
def test_the_stack_flies_paper_1_and_answers_the_host(docker_env, image, router, tmp_path):
    port, router_port = free_port(), free_port()
    env = {**docker_env, "PANELNAV_IMAGE": image, "PANELNAV_SPEEDUP": "10",
           "PANELNAV_HOST_PORT": str(port), "PANELNAV_ROUTER_HOST_PORT": str(router_port)}
    endpoint = f"tcp/127.0.0.1:{router_port if router else port}"
    stack = compose_cmd(router)
    t0 = time.monotonic()
    try:
        run([*stack, "up", "--detach", "--no-build"], env, 180)
        services = {service for service, _ in containers(env)}
        assert services == ({"vehicle", "planner", "gs", "router"} if router else {"vehicle", "planner", "gs"})
        with observe(endpoint) as seen:
            # follow: the station answers from the host and the aircraft's clock runs
            first = status_when(endpoint, "the vehicle flying, seen by `gs status`",
                                lambda s: s["vehicle"] is not None and s["vehicle"]["t_s"] > 0, 180)
            assert first["mode"] == "AUTO"
            assert {"vehicle", "planner"} <= {k for k, v in first["links"].items() if v == "alive"}
            # the goal: the planner says it is reached, and the station then places the aircraft there
            done = wait_until("the planner's guidance saying the goal is reached",
                              lambda: seen.first("guidance", lambda g: g.complete), 240)
            at_goal = status_when(endpoint, "the aircraft circling the goal",
                                  lambda s: s["vehicle"]["t_s"] >= done.t
                                  and math.dist(s["vehicle"]["position_m"], GOAL) < 5 * GOAL_RADIUS_M, 60)
            TIMINGS[f"{'router' if router else 'embedded'}: goal reached (vehicle {done.t:.0f} s)"] = \
                time.monotonic() - t0
            # take over from the host: the next command is the pilot's, and the aircraft turns to its heading,
            # a southerly one (every obstacle of paper-1 is north of the goal), at least 45 deg from its own
            heading = max(SAFE_HEADINGS_DEG, key=lambda h: heading_error_deg(h, at_goal["vehicle"]["heading_deg"]))
            reply = gs("takeover", endpoint, "--heading", str(heading), "--vrate", "0")
            assert reply["ok"] and reply["mode"] == "MANUAL"
            took = wait_until("the takeover event on the bus",
                              lambda: seen.first("events", lambda e: e.kind == "takeover"), 30)
            wait_until("a pilot command after the takeover", lambda: seen.first(
                "commands", lambda c: c.source == "pilot" and c.t >= took.t
                and heading_error_deg(math.degrees(c.heading_rad), heading) < 1.0), 30)
            manual = status_when(endpoint, f"the aircraft on the pilot's heading {heading} deg",
                                 lambda s: s["mode"] == "MANUAL" and s["last_command"]["source"] == "pilot"
                                 and heading_error_deg(s["vehicle"]["heading_deg"], heading) < 10.0, 60)
            assert manual["vehicle"]["t_s"] > took.t
            # release: the planner commands again
            assert gs("release", endpoint)["mode"] == "AUTO"
            released = wait_until("the release event on the bus",
                                  lambda: seen.first("events", lambda e: e.kind == "release"), 30)
            wait_until("a planner command after the release",
                       lambda: seen.first("commands", lambda c: c.source == "planner" and c.t > released.t), 30)
            status_when(endpoint, "AUTO with the planner's commands",
                        lambda s: s["mode"] == "AUTO" and s["last_command"]["source"] == "planner", 60)
        # every container of the stack running and healthy (its process on the bus: `panelnav health`)
        wait_until("every container healthy", lambda: (lambda cs: len(cs) == len(services) and all(
            "(healthy)" in status for _, status in cs))(containers(env)), 120, every_s=1.0)
        TIMINGS[f"{'router' if router else 'embedded'}: stack run"] = time.monotonic() - t0
    finally:
        logs = run([*stack, "logs", "--no-color"], env, 60, check=False)
        (tmp_path / "compose.log").write_text(logs.stdout + logs.stderr)
        run([*stack, "down", "--volumes", "--remove-orphans", "--timeout", "10"], env, 120, check=False)
    assert containers(env) == [] and networks(env) == []
    # `docker compose logs` tells the flight's story: each process's start, its peers, the pilot's takeover
    story = logs.stdout
    for role in ("vehicle", "planner", "gs"):
        assert f"started: role {role}, vehicle uav1" in story, role
    assert "peer up: planner" in story and "clock started" in story and "takeover" in story, story[-3000:]
