"""Issue 15, parts 3 and 4: processes that stop cleanly and lose nothing, and
say so in their logs.

Every process is started here and stopped by PID in a `finally`; every wait
is bounded and on a condition (a log line, a port, a PID gone), never a fixed
sleep. Ports are free ones on 127.0.0.1."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.messages import Guidance, State
from panelnav.bus_client import gs_request
from panelnav.errors import UserError
from panelnav.parent_death import POLL_S
from panelnav.record import McapRecorder, read_mcap_columns
from panelnav.supervisor import port_open
from tests.conftest import SCENARIOS
from tests.netutil import free_port, wait_for

PAPER_1 = str(SCENARIOS / "paper-1.yaml")
CLI = [sys.executable, "-m", "panelnav.cli"]
CHAIN_ROLES = {"vehicle", "planner", "gs"}


def _children(pid: int) -> list[int]:
    """The PIDs of ``pid``'s children, from /proc."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        with contextlib.suppress(OSError):  # a thread that just ended
            found += [int(c) for c in (task / "children").read_text().split()]
    return found


def _alive(pid: int) -> bool:
    """A running panelnav process with this PID (not a zombie, not a reused PID)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z" and b"panelnav" in cmdline


def _kill(pids: list[int]) -> None:
    for pid in pids:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _text(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def _start_up(tmp_path: Path, port: int, *global_args: str) -> tuple[subprocess.Popen, Path]:
    err = tmp_path / "up.err"
    with err.open("w") as fh, (tmp_path / "up.out").open("w") as out:
        proc = subprocess.Popen([*CLI, *global_args, "up", PAPER_1, "--speedup", "5", "--port", str(port),
                                 "--out", str(tmp_path / "up")], stdin=subprocess.DEVNULL, stdout=out, stderr=fh)
    return proc, err


@contextlib.contextmanager
def _up_with_children(tmp_path: Path, port: int, *global_args: str):
    """`up` started, and its three children seen: ``(proc, err, children)``;
    every one of them killed by PID after, whatever the test did."""
    proc, err = _start_up(tmp_path, port, *global_args)
    children: list[int] = []
    try:
        assert wait_for(lambda: len(_children(proc.pid)) == 3, 60.0), _text(err)
        children = _children(proc.pid)
        yield proc, err, children
    finally:
        _kill([proc.pid, *children])
        proc.wait(10)


def _flying(err: Path) -> bool:
    """`up`'s progress shows the planner's commands reaching the vehicle."""
    return "cmd planner" in _text(err)


def test_sigterm_to_up_mid_flight_stops_the_chain_and_writes_the_flight(tmp_path):
    """SIGTERM to `up`: no process of the chain left, the recording readable, the
    summary `interrupted`, flight.csv and figures written; with --log-json every
    stderr line is a JSON object, and each process logged its start and its stop."""
    port = free_port()
    proc, err = _start_up(tmp_path, port, "--log-json")
    children: list[int] = []
    try:
        assert wait_for(lambda: len(_children(proc.pid)) == 3, 60.0), _text(err)
        children = _children(proc.pid)
        assert wait_for(lambda: _flying(err), 120.0), _text(err)
        # mid-flight: seconds flown, not just the first command (a loaded CI machine once sent SIGTERM at t = 0.1 s)
        assert wait_for(lambda: _vehicle_t(port) >= 3.0, 120.0), _text(err)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 128 + signal.SIGTERM, _text(err)
        assert "interrupted (SIGTERM)" in _text(tmp_path / "up.out")
        assert not [pid for pid in children if _alive(pid)]
        assert not port_open(port)
    finally:
        _kill([proc.pid, *children])
        proc.wait(10)
    folder = tmp_path / "up"
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["outcome"] == "interrupted" and summary["signal"] == "SIGTERM"
    assert summary["reached_goal"] is False and summary["time_s"] > 0
    assert len((folder / "flight.csv").read_text().splitlines()) > 10
    for figure in ("top.png", "side.png", "references.png"):
        assert (folder / figure).stat().st_size > 0
    notes: list[str] = []
    columns = read_mcap_columns(folder / "flight.mcap", notes)
    assert notes == [] and len(columns["t_s"]) > 10  # finished: read without falling back

    lines = [json.loads(line) for line in _text(err).splitlines()]
    assert {"ts", "level", "process", "pid", "logger", "message"} <= set(lines[0])
    by_process: dict[str, list[str]] = {}
    for entry in lines:
        by_process.setdefault(entry["process"], []).append(entry["message"])
    for role in CHAIN_ROLES:
        assert any(m.startswith(f"started: role {role}, vehicle uav1, bus ") for m in by_process[role]), role
        assert f"stopped: role {role} (SIGTERM)" in by_process[role], role
        assert any(m.startswith("peer up: ") for m in by_process[role]), role
    assert any("interrupted at vehicle time" in m for m in by_process["up"])
    assert any(m.startswith("field: ") and "re-solves" in m for m in by_process["planner"])


def test_sigkill_to_up_leaves_no_orphan(tmp_path):
    """`up` killed outright cannot stop its children: they stop themselves (parent-death signal)."""
    port = free_port()
    with _up_with_children(tmp_path, port) as (proc, err, children):
        assert wait_for(lambda: all(f"started: role {r}" in _text(err) for r in CHAIN_ROLES), 120.0), _text(err)
        proc.kill()
        proc.wait(10)
        # the parent-death timeout (the watcher's poll) and a clean stop, bounded
        assert wait_for(lambda: not any(_alive(pid) for pid in children), POLL_S + 20.0), _text(err)
        assert wait_for(lambda: not port_open(port), 5.0)
        text = _text(err)
        for role in CHAIN_ROLES:  # a clean stop, not a kill
            assert f"{role}[" in text and f"stopped: role {role} (SIGTERM)" in text, role


def _vehicle_t(port: int) -> float:
    """The vehicle time the ground station reports (0 while it does not answer)."""
    try:
        reply = gs_request("status", {}, "uav1", port, timeout_s=1.0)
    except UserError:
        return 0.0
    return float((reply.get("vehicle") or {}).get("t_s", 0.0))


def test_record_stopped_with_sigterm_leaves_a_file_plot_reads(tmp_path):
    port = free_port()
    logs = tmp_path / "chain.err"
    mcap = tmp_path / "rec.mcap"
    procs: list[subprocess.Popen] = []
    try:
        with logs.open("w") as fh:
            for args in (["vehicle", PAPER_1, "--speedup", "4"], ["planner", PAPER_1], ["gs", "--scenario", PAPER_1]):
                procs.append(subprocess.Popen([*CLI, *args, "--port", str(port)], stdin=subprocess.DEVNULL, stderr=fh))
            recorder = subprocess.Popen([*CLI, "record", "--out", str(mcap), "--port", str(port)],
                                        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=fh, text=True)
            procs.append(recorder)
        assert wait_for(lambda: "started: recording vehicle uav1" in _text(logs), 120.0), _text(logs)
        assert wait_for(lambda: "clock started" in _text(logs), 120.0), _text(logs)
        assert wait_for(lambda: _vehicle_t(port) > 3.0, 60.0), _text(logs)
        recorder.send_signal(signal.SIGTERM)
        out, _ = recorder.communicate(timeout=30)
        assert recorder.returncode == 0 and "recorded" in out, _text(logs)
        assert "finished" in _text(logs)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)
    plot = subprocess.run([*CLI, "plot", str(mcap), "--out", str(tmp_path / "fig")], capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert plot.returncode == 0, plot.stderr
    assert "not finished" not in plot.stderr and (tmp_path / "fig" / "top.png").exists()


def _synthetic_recording(path: Path, n: int) -> None:
    recorder = McapRecorder(path)
    for i in range(n):
        t = i * 0.1
        recorder.write("panelnav/uav1/guidance", Guidance(vehicle="uav1", seq=2 * i, t=t, heading_rad=0.1,
                                                          vrate_mps=0.5, airspeed_mps=22.0, goal_index=0,
                                                          known_boxes=0, complete=False))
        recorder.write("panelnav/uav1/state", State(vehicle="uav1", seq=2 * i + 1, t=t, position_m=[t, 2 * t, 100.0],
                                                    velocity_mps=[1.0, 2.0, 0.0], heading_rad=0.1,
                                                    airspeed_mps=22.0, vrate_mps=0.0, bank_rad=0.0, mode="GUIDED"))
    recorder.close()


def test_plot_reads_an_unfinished_recording_up_to_its_cut_and_says_so_in_one_line(tmp_path):
    """A recorder killed with SIGKILL leaves no footer (mcap's reader then fails with
    RecordLengthLimitExceeded): what was written before the cut is still plotted."""
    whole, cut = tmp_path / "whole.mcap", tmp_path / "cut.mcap"
    _synthetic_recording(whole, 12000)
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    complete = read_mcap_columns(whole)
    notes: list[str] = []
    partial = read_mcap_columns(cut, notes)
    assert len(notes) == 1 and "not finished" in notes[0]
    assert 0 < len(partial["t_s"]) < len(complete["t_s"])
    assert list(partial["t_s"]) == list(complete["t_s"][: len(partial["t_s"])])  # what was written, in order
    plot = subprocess.run([*CLI, "plot", str(cut), "--out", str(tmp_path / "fig")], capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert plot.returncode == 0, plot.stderr
    assert len(plot.stderr.strip().splitlines()) == 1 and "not finished" in plot.stderr
    assert "Traceback" not in plot.stderr and (tmp_path / "fig" / "top.png").exists()


@pytest.mark.parametrize("command", ["vehicle", "record"])
def test_a_process_started_with_sigint_ignored_still_stops_on_sigint(tmp_path, command):
    """A shell script's background job inherits SIGINT ignored; the handlers are installed anyway."""
    port = free_port()
    args = {"vehicle": ["vehicle", PAPER_1, "--port", str(port)],
            "record": ["record", "--out", str(tmp_path / "r.mcap"), "--listen", f"tcp/127.0.0.1:{port}"]}[command]
    err = tmp_path / "err"
    shell = "trap '' INT; exec \"$@\""  # exec: the same PID, SIGINT still ignored
    with err.open("w") as fh:
        proc = subprocess.Popen(["sh", "-c", shell, "sh", *CLI, *args], stdin=subprocess.DEVNULL, stderr=fh)
    try:
        assert wait_for(lambda: "started: " in _text(err), 120.0), _text(err)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0, _text(err)
        assert "stopped: " in _text(err) and "Traceback" not in _text(err)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_sighup_stops_a_chain_process_cleanly(tmp_path):
    port = free_port()
    err = tmp_path / "err"
    with err.open("w") as fh:
        proc = subprocess.Popen([*CLI, "vehicle", PAPER_1, "--port", str(port)], stdin=subprocess.DEVNULL, stderr=fh)
    try:
        assert wait_for(lambda: "started: role vehicle" in _text(err), 120.0), _text(err)
        proc.send_signal(signal.SIGHUP)
        assert proc.wait(30) == 0
        assert "stopped: role vehicle (SIGHUP)" in _text(err)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def test_an_interrupted_fly_writes_what_it_flew(tmp_path):
    """SIGINT during `panelnav fly` (its first progress line: the flight has some 150 s of
    vehicle time left): summary interrupted, flight.csv and figures, exit 130."""
    err, out = tmp_path / "fly.err", tmp_path / "fly.out"
    with err.open("w") as fh, out.open("w") as fo:
        proc = subprocess.Popen([*CLI, "fly", PAPER_1, "--out", str(tmp_path / "fly")], stdin=subprocess.DEVNULL,
                                stdout=fo, stderr=fh)
    try:
        assert wait_for(lambda: "t =" in _text(err), 120.0), _text(err)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 128 + signal.SIGINT, _text(err)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert "interrupted (SIGINT)" in _text(out) and "Traceback" not in _text(err)
    summary = json.loads((tmp_path / "fly" / "summary.json").read_text())
    assert summary["outcome"] == "interrupted" and summary["reached_goal"] is False
    assert 0 < summary["time_s"] < 140
    assert len((tmp_path / "fly" / "flight.csv").read_text().splitlines()) >= 2
    assert (tmp_path / "fly" / "top.png").exists()


def test_progress_off_a_terminal_is_one_line_every_few_seconds(tmp_path):
    """No carriage returns in a file: whole lines, at most one per period, and the last one."""
    import io

    from panelnav.progress import Progress

    stream = io.StringIO()
    progress = Progress(stream, every_s=3600.0)
    for i in range(1000):
        progress.update(f"  step {i}")
    progress.finish()
    assert "\r" not in stream.getvalue()
    assert stream.getvalue().splitlines() == ["step 0", "step 999"]


def test_up_whose_planner_dies_still_writes_the_flight_so_far(tmp_path):
    """A chain process gone (SIGKILL): `up` stops the rest, writes what it has, exits with one error line."""
    port = free_port()
    with _up_with_children(tmp_path, port) as (proc, err, children):
        assert wait_for(lambda: _flying(err), 120.0), _text(err)
        planner = next(pid for pid in children if b" planner " in Path(f"/proc/{pid}/cmdline").read_bytes()
                       .replace(b"\0", b" "))
        os.kill(planner, signal.SIGKILL)
        assert proc.wait(60) == 2, _text(err)
        assert not [pid for pid in children if _alive(pid)]
    errors = [line for line in _text(err).splitlines() if line.startswith("panelnav: error:")]
    assert len(errors) == 1 and "planner" in errors[0] and "wrote the flight so far" in errors[0]
    summary = json.loads((tmp_path / "up" / "summary.json").read_text())
    assert summary["outcome"] == "interrupted" and "planner" in summary["failure"]
    assert (tmp_path / "up" / "flight.csv").exists() and (tmp_path / "up" / "top.png").exists()


def test_up_started_with_sigint_ignored_stops_its_chain_on_sigint(tmp_path):
    """The case of the issue: `up` from a script in the background (SIGINT inherited ignored)."""
    port = free_port()
    err = tmp_path / "up.err"
    shell = "trap '' INT; exec \"$@\""
    with err.open("w") as fh:
        proc = subprocess.Popen(["sh", "-c", shell, "sh", *CLI, "up", PAPER_1, "--speedup", "5", "--port", str(port),
                                 "--out", str(tmp_path / "up")], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=fh)
    children: list[int] = []
    try:
        assert wait_for(lambda: len(_children(proc.pid)) == 3, 60.0), _text(err)
        children = _children(proc.pid)
        assert wait_for(lambda: all(f"started: role {r}" in _text(err) for r in CHAIN_ROLES), 120.0), _text(err)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 128 + signal.SIGINT, _text(err)
        assert not [pid for pid in children if _alive(pid)]
    finally:
        _kill([proc.pid, *children])
        proc.wait(10)
    assert json.loads((tmp_path / "up" / "summary.json").read_text())["outcome"] == "interrupted"
