"""Faults across hosts: the vehicle and the ground station on two network
namespaces this test makes (``ip netns`` and a veth pair, addresses
10.231.x inside them only), the cable pulled with ``ip link set … down``
mid-flight and plugged back. Skipped, with the reason, where the machine
does not allow namespaces. Every process is stopped by PID; every wait is
bounded; the namespaces are deleted."""

from __future__ import annotations

import itertools
import json
import os
import secrets
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from panelnav.chain import stop_process
from tests.conftest import SCENARIOS
from tests.netutil import ip, namespaces_refused

PAPER_1 = str(SCENARIOS / "paper-1.yaml")
VEH_IP, GS_IP = "10.231.0.1", "10.231.0.2"


REASON = namespaces_refused()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


class TwoHosts:
    def __init__(self) -> None:
        tag = secrets.token_hex(3)
        self.veh, self.gs = f"pn-veh-{tag}", f"pn-gs-{tag}"
        self.veth_veh, self.veth_gs = f"pnv{tag}", f"png{tag}"
        ip("netns", "add", self.veh)
        ip("netns", "add", self.gs)
        ip("link", "add", self.veth_veh, "type", "veth", "peer", "name", self.veth_gs)
        ip("link", "set", self.veth_veh, "netns", self.veh)
        ip("link", "set", self.veth_gs, "netns", self.gs)
        for ns, dev, addr in ((self.veh, self.veth_veh, VEH_IP), (self.gs, self.veth_gs, GS_IP)):
            ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        self.procs: list[subprocess.Popen] = []

    def run(self, ns: str, *argv: str) -> subprocess.Popen:
        proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "panelnav.cli", *argv],
                                stdin=subprocess.DEVNULL, start_new_session=True, env=os.environ)
        self.procs.append(proc)
        return proc

    def status(self, ns: str, bus: str) -> dict | None:
        """The ground station's `gs status --json`, asked from inside ``ns`` (None if it did not answer)."""
        try:
            out = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-m", "panelnav.cli", "gs", "status",
                                  "--json", "--connect", bus], capture_output=True, text=True, timeout=30,
                                 stdin=subprocess.DEVNULL, env=os.environ)
        except subprocess.TimeoutExpired:
            return None
        try:
            return json.loads(out.stdout) if out.returncode == 0 else None
        except json.JSONDecodeError:
            return None

    def wait_for_planner_commands(self, ns: str, bus: str, after_t: float, timeout_s: float) -> dict:
        """Bounded wait until the ground station relays the planner's commands
        for vehicle time later than ``after_t``; the status that showed it."""
        deadline = time.monotonic() + timeout_s
        status = None
        while time.monotonic() < deadline:
            status = self.status(ns, bus)
            cmd = (status or {}).get("last_command") or {}
            if cmd.get("source") == "planner" and cmd.get("t_s", -1.0) > after_t:
                return status
            time.sleep(0.5)
        raise AssertionError(f"no planner command after vehicle t {after_t} s within {timeout_s} s: {status}")

    def wait_for_mode(self, ns: str, bus: str, mode: str, timeout_s: float) -> None:
        """Bounded wait, from inside ``ns``, until the vehicle's state says ``mode``."""
        code = (
            "import sys, threading\n"
            "from bridge.bus import BusConfig, Subscriber, open_session\n"
            "from bridge.keys import Keys\n"
            "from bridge.messages import State\n"
            "seen = threading.Event()\n"
            "with open_session(BusConfig(connect=(sys.argv[1],))) as s:\n"
            "    on = lambda m: m.mode == sys.argv[2] and seen.set()\n"
            "    sub = Subscriber(s, Keys('uav1').state, State, on, 'uav1')\n"
            "    ok = seen.wait(float(sys.argv[3]))\n"
            "    sub.undeclare()\n"
            "sys.exit(0 if ok else 1)\n")
        done = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", code, bus, mode, str(timeout_s)],
                              stdin=subprocess.DEVNULL, env=os.environ, timeout=timeout_s + 60)
        assert done.returncode == 0, f"the vehicle did not report {mode} within {timeout_s} s"

    def cable(self, up: bool) -> None:
        ip("-n", self.veh, "link", "set", self.veth_veh, "up" if up else "down")

    def close(self) -> None:
        for proc in reversed(self.procs):
            stop_process(proc)
        ip("netns", "del", self.veh, check=False)
        ip("netns", "del", self.gs, check=False)


def _messages(path) -> list[tuple[str, int, dict]]:
    with open(path, "rb") as f:
        return [(ch.topic.rsplit("/", 1)[-1], m.log_time, json.loads(m.data))
                for _, ch, m in make_reader(f).iter_messages()]


def _gaps(seqs: list[int]) -> list[int]:
    s = sorted(set(seqs))
    return [b for a, b in itertools.pairwise(s) if b != a + 1]


def test_cable_cut_between_vehicle_and_ground_station_loiters_reconnects_and_loses_nothing(tmp_path):
    hosts = TwoHosts()
    port = "7447"
    veh_bus, gs_bus = f"tcp/{VEH_IP}:{port}", f"tcp/{VEH_IP}:{port}"
    try:
        hosts.run(hosts.veh, "vehicle", PAPER_1, "--speedup", "2", "--listen", veh_bus)
        veh_rec = hosts.run(hosts.veh, "record", "--out", str(tmp_path / "vehicle-side.mcap"), "--duration", "600",
                            "--connect", veh_bus)
        hosts.run(hosts.gs, "planner", PAPER_1, "--connect", gs_bus)
        hosts.run(hosts.gs, "gs", "--scenario", PAPER_1, "--connect", gs_bus)
        gs_rec = hosts.run(hosts.gs, "record", "--out", str(tmp_path / "gs-side.mcap"), "--duration", "600",
                           "--connect", gs_bus)
        # flying under planner guidance (bounded: start-up under load can take a while), for 10 s of vehicle time
        before = hosts.wait_for_planner_commands(hosts.gs, gs_bus, 10.0, timeout_s=180.0)
        hosts.cable(False)
        t_down = time.time_ns()
        # the cable stays out until the vehicle has lost the link and loiters (3 s of vehicle time; bounded)
        hosts.wait_for_mode(hosts.veh, veh_bus, "LOITER", timeout_s=60.0)
        hosts.cable(True)
        t_up = time.time_ns()
        # the ground station resumes per its policy: a planner command later than any before the cut
        resumed = hosts.wait_for_planner_commands(hosts.gs, gs_bus, before["last_command"]["t_s"] + 12.0,
                                                  timeout_s=120.0)
        # and one more after that: the first one has then passed the vehicle's router to its recorder
        hosts.wait_for_planner_commands(hosts.gs, gs_bus, resumed["last_command"]["t_s"], timeout_s=60.0)
        for rec in (veh_rec, gs_rec):  # `record` finishes its MCAP on SIGTERM
            rec.terminate()
            rec.wait(60)
    finally:
        hosts.close()

    veh = _messages(tmp_path / "vehicle-side.mcap")
    gs = _messages(tmp_path / "gs-side.mcap")
    # the vehicle loiters 3 s of vehicle time after the last command it got before the cut
    cmds_before = [d for k, w, d in veh if k == "command" and w < t_down]
    assert cmds_before, "no commands reached the vehicle before the cut"
    last_cmd_t = max(d["t"] for d in cmds_before)
    loiter = [d["t"] for k, w, d in veh if k == "state" and d["mode"] == "LOITER" and w > t_down]
    assert loiter, "the vehicle never loitered"
    assert 3.0 - 0.1 <= min(loiter) - last_cmd_t <= 3.0 + 0.3
    # the bus comes back within 2 s of the cable: state reaches the ground side again
    back = [w for k, w, d in gs if k == "state" and w > t_up]
    assert back and (min(back) - t_up) / 1e9 < 2.0
    # the ground station resumes per its policy: planner commands reach the vehicle again
    assert any(k == "command" and d["source"] == "planner" and w > t_up for k, w, d in veh)
    # nothing lost on either side: each side's own messages are all in its recording (the vehicle
    # numbers state and detections in one sequence, the planner guidance and boxes in another)
    veh_seqs = [d["seq"] for k, w, d in veh if k in ("state", "detections")]
    assert not _gaps(veh_seqs), [(k, d["seq"], (w - t_down) / 1e9) for k, w, d in veh
                                 if k in ("state", "detections", "events") and abs(d["seq"] - _gaps(veh_seqs)[0]) < 3]
    # the planner's guidance reaches the gs-side recorder through the vehicle's router: what it sent
    # while the cable was out (an answer to the last state before the cut) is gone with the link; any
    # gap must span the cut (its last message received before the cable went, the next after it came back)
    planner_msgs = sorted((d["seq"], w) for k, w, d in gs if k in ("guidance", "map"))
    seen_at = dict(planner_msgs)
    for after in _gaps([seq for seq, _ in planner_msgs]):
        before = max(seq for seq, _ in planner_msgs if seq < after)
        assert seen_at[before] <= t_up and seen_at[after] >= t_down, (before, after, seen_at[before], seen_at[after])
    print(f"netns cut: loiter {min(loiter) - last_cmd_t:.2f} s of vehicle time after the last command; "
          f"bus back {(min(back) - t_up) / 1e9:.2f} s after the cable; recorded {len(veh)} / {len(gs)} messages")
