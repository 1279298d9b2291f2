"""The chain as real processes on loopback: it flies, the watchdog holds when
the planner dies, a pilot takes over and releases, the CLI answers clearly.
Every process is started here and stopped by PID; every wait is bounded."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time

import msgspec
import numpy as np
import pytest

from bridge.keys import Keys
from panelnav.chain import ChainProcesses, gs_request, run_up, wait_port
from panelnav.errors import UserError
from panelnav.flight_io import read_flight
from panelnav.fly import fly
from panelnav.record import read_mcap_columns
from panelnav.scenario import load_scenario
from tests.conftest import SCENARIOS
from tests.netutil import free_port, wait_for
from tests.taps import Tap

PAPER_1 = str(SCENARIOS / "paper-1.yaml")




@pytest.mark.parametrize("name", ["paper-1", "paper-2", "paper-3"])
def test_up_in_lockstep_flies_each_paper_set_like_fly(tmp_path, name):
    """Issue 4: same outcome and path length within 5 % of `fly`, at --speedup 10."""
    path = str(SCENARIOS / f"{name}.yaml")
    summary = run_up(path, speedup=10.0, out=str(tmp_path / "up"), port=free_port(), status=False)
    fly_result = fly(load_scenario(path))
    reference = fly_result.summary
    assert summary["lockstep"] is True
    for key in ("reached_goal", "collisions"):
        assert summary[key] == reference[key]
    assert summary["reached_goal"] is True and summary["collisions"] == 0
    assert summary["path_length_m"] == pytest.approx(reference["path_length_m"], rel=0.05)
    assert summary["time_s"] == pytest.approx(reference["time_s"], rel=0.05)
    for file in ("flight.csv", "summary.json", "top.png", "side.png", "references.png", "flight.mcap"):
        assert (tmp_path / "up" / file).exists()
    assert summary["recorded_messages"] > 1000
    mcap_columns = read_mcap_columns(tmp_path / "up" / "flight.mcap")
    assert len(mcap_columns["t_s"]) > 100 and np.all(np.isfinite(mcap_columns["up_m"]))
    columns, _, _ = read_flight(tmp_path / "up")
    assert np.all(np.diff(columns["t_s"]) > 0)
    # one log builder (panelnav.fly.FlightLog): saturation against the scenario's limit, the scans' hits
    assert summary["vrate_saturated_s"] == pytest.approx(reference["vrate_saturated_s"], rel=0.1, abs=2.0)
    assert columns["scan_hits"].max() > 0
    # the planner process runs the same safety monitor as `fly`: the same first escape at the same time, and
    # every escape it flew announced on the bus (later escapes near the margin are knife edges of timing)
    fly_escapes = [(e["t_s"], e["manoeuvre"]) for e in fly_result.events if e["kind"] == "emergency"]
    bus_escapes = _bus_escapes(tmp_path / "up" / "flight.mcap")
    assert bool(bus_escapes) == bool(fly_escapes)
    if fly_escapes:
        assert bus_escapes[0][1] == fly_escapes[0][1] and abs(bus_escapes[0][0] - fly_escapes[0][0]) < 1.0
    with open(tmp_path / "up" / "flight.csv") as f:
        flown = {row["safety"] for row in csv.DictReader(f)} - {""}
    announced = {name for _, name in bus_escapes}
    if any(name == "climb" or name.startswith("climb_out") for name in announced):
        announced |= {"climb_left", "climb_right"}  # after its straight part: the climbing turn it chose
    assert flown <= announced, (flown, announced)


def _bus_escapes(mcap_path) -> list[tuple[float, str]]:
    import json

    from mcap.reader import make_reader

    escapes = []
    with open(mcap_path, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages():
            data = json.loads(message.data)
            if channel.topic.endswith("/events") and data["kind"] == "emergency":
                assert data["level"] == "alarm"
                escapes.append((data["t"], data["detail"].split(":", 1)[0]))
    return escapes


@pytest.fixture
def chain():
    port = free_port()
    procs = ChainProcesses(PAPER_1, "uav1", port, speedup=2.0, seed=None)
    try:
        procs.start_all(timeout_s=60.0)
        yield procs
    finally:
        procs.stop_all()
        for p in procs.procs.values():
            assert p.poll() is not None


@pytest.fixture
def tap(chain):
    """A watching session, returned once the planner's guidance reaches the vehicle."""
    watcher = Tap(chain.port)
    try:
        assert wait_for(lambda: any(c.source == "planner" for c in watcher.commands), 60.0)
        yield watcher
    finally:
        watcher.close()


def test_killing_the_planner_raises_the_alarm_and_holds_then_restart_resumes(chain, tap):
    time.sleep(1.0)
    os.kill(chain.procs["planner"].pid, signal.SIGKILL)
    chain.procs["planner"].wait(10)
    t_kill = tap.states[-1].t
    assert wait_for(lambda: any(e.kind == "planner_lost" and e.level == "alarm" for e in tap.events), 10.0)
    assert wait_for(lambda: any(c.source == "hold" for c in tap.commands), 10.0)
    first_hold = next(c for c in tap.commands if c.source == "hold")
    assert first_hold.t - t_kill <= 1.5
    assert first_hold.vrate_mps == 0.0
    chain.start("planner")
    assert wait_for(lambda: any(e.kind == "planner_resumed" for e in tap.events), 60.0)
    n = len(tap.commands)
    assert wait_for(lambda: any(c.source == "planner" for c in tap.commands[n:]), 10.0)


def test_takeover_next_command_is_the_pilots_and_release_returns_to_guidance(chain, tap):
    n = len(tap.commands)
    reply = gs_request("takeover", {"heading_deg": 90.0, "vrate_mps": 1.0, "airspeed_mps": 20.0}, "uav1",
                       chain.port)
    assert reply["ok"] and reply["mode"] == "MANUAL"
    seq = reply["command_seq"]
    assert wait_for(lambda: any(c.seq == seq for c in tap.commands[n:]), 5.0)
    nxt = next(c for c in tap.commands if c.seq == seq)
    assert nxt.source == "pilot" and nxt.heading_rad == pytest.approx(math.pi / 2) and nxt.vrate_mps == 1.0
    earlier = [c for c in tap.commands if c.seq < seq]
    assert earlier and earlier[-1].source == "planner"  # the command before it was the planner's
    time.sleep(0.5)
    assert all(c.source == "pilot" for c in tap.commands if c.seq >= seq)
    status = gs_request("status", {}, "uav1", chain.port)
    assert status["mode"] == "MANUAL" and status["links"]["planner"] == "alive"
    bad = gs_request("pilot", {"vrate_mps": 99.0}, "uav1", chain.port)
    assert bad["ok"] is False and "out of range" in bad["error"]
    assert gs_request("release", {}, "uav1", chain.port)["mode"] == "AUTO"
    m = len(tap.commands)
    assert wait_for(lambda: any(c.source == "planner" for c in tap.commands[m:]), 5.0)


def run_cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "panelnav.cli", *args], capture_output=True, text=True,
                          timeout=timeout, check=False)


def test_gs_cli_against_a_running_chain_and_against_none(chain):
    port = str(chain.port)
    assert wait_port(chain.port, 10)
    ok = run_cli("gs", "status", "--port", port, "--json")
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["mode"] in ("AUTO", "MANUAL")
    goal = run_cli("gs", "goal", "0", "-2000", "150", "--port", port)
    assert goal.returncode == 0 and "goal_m" in goal.stdout
    bad = run_cli("gs", "takeover", "--heading", "nan", "--port", port)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    none = run_cli("gs", "status", "--port", str(free_port()))
    assert none.returncode != 0 and "no chain is running" in none.stderr and "Traceback" not in none.stderr
    for verb in ("takeover", "pilot", "release", "ack", "watch"):
        r = run_cli("gs", verb, "--port", str(free_port()))
        assert r.returncode != 0 and "Traceback" not in r.stderr


def test_gs_watch_shows_the_flight_live_and_ends_cleanly_on_ctrl_c(chain, tap):
    port = str(chain.port)
    seen = run_cli("gs", "watch", "--port", port, "--duration", "5")
    assert seen.returncode == 0, seen.stderr
    frames = seen.stdout.split("== panelnav gs watch: uav1")
    assert len(frames) >= 3 and "\r" not in seen.stdout  # a plain frame every 2 s when not on a terminal
    last = frames[-1]
    for line in ("mode AUTO", "autopilot GUIDED", "links: ", "heading  actual", "vrate    actual", "known boxes: ",
                 "alarms", "events:"):
        assert line in last, (line, last)
    # no link or process alarm; an escape of the safety monitor (paper-1 has one at t ≈ 5 s) is the flight's
    alarms = last.split("alarms", 1)[1].split("events:", 1)[0].splitlines()[1:]
    kinds = {line.split(": ", 1)[0].split()[-1] for line in alarms if line.startswith("  ") and ": " in line}
    assert kinds <= {"emergency"}, (kinds, last)
    assert "command " in last and "(planner)" in last
    watcher = subprocess.Popen([sys.executable, "-m", "panelnav.cli", "gs", "watch", "--port", port],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: watcher.poll() is None and _has_output(watcher), 20.0)
        watcher.send_signal(signal.SIGINT)
        _, err = watcher.communicate(timeout=15)
        assert watcher.returncode == 0 and "Traceback" not in err, err
    finally:
        if watcher.poll() is None:
            watcher.kill()
            watcher.wait(10)


def _has_output(proc: subprocess.Popen) -> bool:
    """Whether ``proc`` has written to its stdout yet (without consuming it)."""
    import select

    return bool(select.select([proc.stdout], [], [], 0)[0])


def test_gs_request_without_chain_is_a_user_error():
    with pytest.raises(UserError, match="no chain is running"):
        gs_request("status", {}, "uav1", free_port())


def test_killing_the_ground_station_makes_the_vehicle_loiter_after_three_seconds(chain, tap):
    os.kill(chain.procs["gs"].pid, signal.SIGKILL)
    chain.procs["gs"].wait(10)
    assert wait_for(lambda: bool(tap.commands), 1.0)
    last_command_t = tap.commands[-1].t
    assert wait_for(lambda: tap.states and tap.states[-1].mode == "LOITER", 30.0)
    first_loiter = next(s for s in tap.states if s.mode == "LOITER")
    assert 3.0 <= first_loiter.t - last_command_t <= 3.0 + 0.2


def test_malformed_payloads_on_every_key_are_rejected_and_everyone_stays_up(chain, tap):
    keys = Keys("uav1")
    forged = [b"", b"\xff\x00garbage", json.dumps({"type": "command"}).encode()]

    nan_command = msgspec.msgpack.encode({"type": "command", "schema": 1, "vehicle": "uav1", "seq": 1, "t": 1.0,
                                          "heading_rad": float("nan"), "vrate_mps": 0.0, "airspeed_mps": 22.0,
                                          "source": "pilot"})
    fast_command = msgspec.msgpack.encode({"type": "command", "schema": 1, "vehicle": "uav1", "seq": 1,
                                           "t": 1.0, "heading_rad": 1.0, "vrate_mps": 50.0,
                                           "airspeed_mps": 22.0, "source": "pilot"})
    for topic in ("state", "detections", "guidance", "command", "goal"):
        pub = tap.session.declare_publisher(keys.topic(topic))
        for payload in [*forged, nan_command]:
            pub.put(payload)
        pub.undeclare()
    cmd_pub = tap.session.declare_publisher(keys.command)
    cmd_pub.put(fast_command)  # decodes, but the autopilot refuses it
    cmd_pub.undeclare()
    assert wait_for(lambda: any(e.kind == "command_refused" for e in tap.events), 10.0)
    time.sleep(1.0)
    assert not chain.dead()
    n = len(tap.states)
    assert wait_for(lambda: len(tap.states) > n + 10, 10.0)  # the vehicle still flies
    assert all(math.isfinite(c.heading_rad) for c in tap.commands)
    status = gs_request("status", {}, "uav1", chain.port)
    assert status["links"]["planner"] == "alive" and status["links"]["vehicle"] == "alive"


def test_record_cli_writes_an_mcap_with_schemas_that_plot_reads(chain, tmp_path):
    out = tmp_path / "rec.mcap"
    assert wait_port(chain.port, 10)
    result = run_cli("record", "--out", str(out), "--duration", "4", "--port", str(chain.port))
    assert result.returncode == 0, result.stderr
    from mcap.reader import make_reader

    with out.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert {"panelnav/uav1/state", "panelnav/uav1/guidance", "panelnav/uav1/command"} <= topics
    assert all(s.encoding == "jsonschema" and s.data for s in summary.schemas.values())
    plot = run_cli("plot", str(out), "--out", str(tmp_path / "fig"))
    assert plot.returncode == 0, plot.stderr
    assert (tmp_path / "fig" / "top.png").exists()


def test_a_planner_hung_with_sigstop_is_declared_dead_by_its_lease_and_comes_back(chain, tap):
    """Socket open, no traffic: the 2 s liveliness lease (BusConfig.lease_ms) ends it."""
    pid = chain.procs["planner"].pid
    os.kill(pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    try:
        assert wait_for(lambda: gs_request("status", {}, "uav1", chain.port)["links"].get("planner") == "lost",
                        10.0)
        lost_after = time.monotonic() - t_stop
        assert lost_after < 2.0 + 2.5  # the lease, plus one status round trip and scheduling
    finally:
        os.kill(pid, signal.SIGCONT)
    assert wait_for(lambda: gs_request("status", {}, "uav1", chain.port)["links"].get("planner") == "alive", 20.0)
    n = len(tap.commands)
    assert wait_for(lambda: any(c.source == "planner" for c in tap.commands[n:]), 20.0)
