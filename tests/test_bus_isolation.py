"""The bus stays where it is put (issue 10).

- Configuration: the bus host (vehicle, bridge) is a Zenoh router on the one
  endpoint it is given, every other process a client with no socket of its
  own; scouting and gossip are off.
- The sockets of a running chain, read from /proc: nothing listens, nothing
  is bound, on any address but loopback.
- Two chains side by side, both vehicle ``uav1``: each reaches its goal and
  neither's recording holds a message of the other; a second host on a held
  port refuses to start, with one clear line.
- A network namespace with only ``lo`` (made here, skipped with the reason
  where namespaces are refused): the default chain, the MAVLink chain and the
  secured chain reach the goal.

Every process is started here and stopped by PID; every wait is bounded.
"""

from __future__ import annotations

import contextlib
import ipaddress
import itertools
import json
import os
import secrets
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from bridge.bus import BusConfig, BusOpenError
from panelnav.chain import ChainProcesses, bus_for, run_up, stop_process
from panelnav.errors import UserError
from tests.conftest import SCENARIOS
from tests.netutil import free_port, ip, namespaces_refused, wait_for
from tests.taps import Tap

PAPER_1 = str(SCENARIOS / "paper-1.yaml")


# --- configuration ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("role", ["vehicle", "bridge"])
def test_the_bus_host_is_a_router_on_loopback_only(role):
    config = bus_for(role, 7447)
    assert config.zenoh_mode == "router"
    assert config.listen == ("tcp/127.0.0.1:7447",) and config.connect == ()
    conf = json.loads(config.zenoh_config().get_json("listen/endpoints"))
    assert conf == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("role", ["planner", "gs", "sensor", "recorder"])
def test_every_other_process_is_a_client_that_listens_nowhere(role):
    config = bus_for(role, 7447)
    assert config.zenoh_mode == "client"
    conf = config.zenoh_config()
    assert json.loads(conf.get_json("listen/endpoints")) == []
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize("role", ["vehicle", "planner", "gs"])
def test_no_process_scouts_or_gossips(role):
    conf = bus_for(role, 7447).zenoh_config()
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False


def test_a_host_told_to_connect_joins_as_a_client():
    """The simulated vehicle behind an external router (compose's router profile)."""
    assert bus_for("vehicle", 7447, connect="tcp/router:7447").zenoh_mode == "client"
    assert bus_for("bridge", 7447, connect="tcp/127.0.0.1:7447").listen == ()


def test_going_beyond_loopback_is_explicit():
    config = bus_for("vehicle", 7447, listen="tcp/0.0.0.0:7447")
    assert config.listen == ("tcp/0.0.0.0:7447",) and config.zenoh_mode == "router"


def test_a_client_that_is_asked_to_listen_is_a_clear_error():
    with pytest.raises(UserError, match="opens no listening socket"):
        bus_for("planner", 7447, listen="tcp/127.0.0.1:7447", mode="client")


def test_a_client_whose_host_never_comes_says_so_within_its_wait():
    with pytest.raises(BusOpenError, match="no bus host answered"):
        from bridge.bus import open_session

        open_session(BusConfig.embedded_connector(free_port()), wait_s=1.5)


# --- sockets of a running chain ---------------------------------------------------------------------------------

def _socket_inodes(pid: int) -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """/proc/net/tcp* addresses: 32-bit words in host (little-endian) order."""
    raw = bytes.fromhex(hex_addr)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    addr = ipaddress.ip_address(words)
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        return addr.ipv4_mapped
    return addr


def sockets_of(pid: int) -> list[tuple[str, str, ipaddress.IPv4Address | ipaddress.IPv6Address, int]]:
    """(protocol, state, local address, local port) of every inet socket ``pid`` holds."""
    inodes = _socket_inodes(pid)
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        lines = Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]
        for line in lines:
            fields = line.split()
            local, state, inode = fields[1], fields[3], fields[9]
            if inode in inodes:
                hex_addr, hex_port = local.split(":")
                kind = {"0A": "LISTEN", "01": "ESTABLISHED", "07": "BOUND"}.get(state, state)
                found.append((proto, kind, _address(hex_addr), int(hex_port, 16)))
    return found


def test_no_process_of_a_running_chain_has_a_socket_off_loopback():
    port = free_port()
    chain = ChainProcesses(PAPER_1, "uav1", port, speedup=2.0, seed=None)
    try:
        chain.start_all()
        tap = Tap(port)
        try:
            assert wait_for(lambda: any(c.source == "planner" for c in tap.commands), 60.0), "chain never flew"
        finally:
            tap.close()
        listening: dict[str, list] = {}
        for role, proc in chain.procs.items():
            held = sockets_of(proc.pid)
            assert held, f"{role} holds no socket: not on the bus?"
            off_loopback = [s for s in held if not s[2].is_loopback]
            assert not off_loopback, f"{role} has sockets off loopback: {off_loopback}"
            listening[role] = [s for s in held if s[1] == "LISTEN"]
        # the host listens on exactly its port; the others listen nowhere
        assert [(s[2].compressed, s[3]) for s in listening["vehicle"]] == [("127.0.0.1", port)]
        assert listening["planner"] == [] and listening["gs"] == []
    finally:
        chain.stop_all()


# --- two chains side by side ------------------------------------------------------------------------------------

def _recorded(path: Path) -> list[tuple[str, dict]]:
    with path.open("rb") as f:
        return [(ch.topic.rsplit("/", 1)[-1], json.loads(m.data)) for _, ch, m in make_reader(f).iter_messages()]


def _port_or_free(port: int) -> int:
    """The issue's ports when free here, else any free ones (another chain may run on this machine)."""
    from panelnav.supervisor import port_open as _port_open

    return free_port() if _port_open(port) else port


def test_two_chains_on_one_machine_with_the_same_vehicle_id_never_exchange_a_message(tmp_path):
    ports = [_port_or_free(7447), _port_or_free(7457)]
    assert ports[0] != ports[1]
    summaries: dict[int, dict] = {}
    errors: list[BaseException] = []

    def fly_chain(port: int) -> None:
        try:
            summaries[port] = run_up(PAPER_1, speedup=10.0, out=str(tmp_path / str(port)), port=port,
                                     seed=port, status=False)
        except BaseException as exc:  # reported below, with the other chain's result
            errors.append(exc)

    threads = [threading.Thread(target=fly_chain, args=(p,)) for p in ports]
    for t in threads:
        t.start()
    for t in threads:
        t.join(600)
    assert not errors, errors
    for port in ports:
        assert summaries[port]["reached_goal"] is True and summaries[port]["collisions"] == 0
        messages = _recorded(tmp_path / str(port) / "flight.mcap")
        # each publisher numbers its messages once: a message of the other chain (same vehicle id,
        # same topics, numbered from the same start) would repeat a sequence number
        for topic in ("state", "guidance", "command"):
            seqs = Counter(d["seq"] for k, d in messages if k == topic)
            assert seqs, f"nothing recorded on {topic}"
            repeated = [s for s, n in seqs.items() if n > 1]
            assert not repeated, f"chain on {port}: {topic} seqs {repeated[:5]} seen twice"
        # one clock per recording: vehicle time never runs back (it stands at 0 until the chain is up)
        states = [d for k, d in messages if k == "state"]
        assert all(b["t"] >= a["t"] for a, b in itertools.pairwise(states))
    # and the flights differ (turbulence seeded by port): each summary is its own flight's
    assert summaries[ports[0]]["path_length_m"] != summaries[ports[1]]["path_length_m"]


def test_a_second_host_on_a_held_port_refuses_with_one_clear_line():
    port = free_port()
    chain = ChainProcesses(PAPER_1, "uav1", port, speedup=2.0, seed=None)
    try:
        chain.start_all()
        second = subprocess.run([sys.executable, "-m", "panelnav.cli", "vehicle", PAPER_1, "--port", str(port)],
                                capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
        assert second.returncode == 2
        assert "in use" in second.stderr and "Traceback" not in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1, second.stderr
        assert chain.dead() == []  # the chain that holds the port flies on
    finally:
        chain.stop_all()


# --- a host whose only interface is loopback --------------------------------------------------------------------

REASON = namespaces_refused()


@pytest.fixture
def loopback_only_host():
    """A network namespace holding nothing but ``lo`` (up); its processes are killed and it is deleted."""
    name = f"pn-lo-{secrets.token_hex(3)}"
    ip("netns", "add", name)
    try:
        ip("-n", name, "link", "set", "lo", "up")
        links = ip("-n", name, "-o", "link").stdout.splitlines()
        assert len(links) == 1 and ": lo:" in links[0], links
        yield name
    finally:
        for pid in ip("netns", "pids", name, check=False).stdout.split():
            with contextlib.suppress(ProcessLookupError, ValueError):
                os.kill(int(pid), 9)
        ip("netns", "del", name, check=False)


def _in_namespace(ns: str, code: str, timeout_s: float) -> dict:
    """Run ``code`` (it prints one JSON line last) with this Python inside ``ns``; stopped by PID."""
    proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL, start_new_session=True,
                            env=os.environ)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


UP = """
import json
from panelnav.chain import run_up
summary = run_up({path!r}, speedup={speedup}, out={out!r}, port=7447, status=False{extra})
print(json.dumps(summary))
"""


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_the_default_chain_flies_on_a_host_with_only_loopback(loopback_only_host, tmp_path):
    summary = _in_namespace(loopback_only_host, UP.format(path=PAPER_1, speedup=10.0, out=str(tmp_path / "up"),
                                                          extra=""), 300)
    assert summary["reached_goal"] is True and summary["collisions"] == 0


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_the_mavlink_chain_flies_on_a_host_with_only_loopback(loopback_only_host, tmp_path):
    extra = ", mavlink=('udpout:127.0.0.1:14551', 'udpin:127.0.0.1:14551')"
    summary = _in_namespace(loopback_only_host, UP.format(path=PAPER_1, speedup=5.0, out=str(tmp_path / "up"),
                                                          extra=extra), 400)
    assert summary["reached_goal"] is True and summary["collisions"] == 0
    assert "bridge" in summary["processes"]


@pytest.mark.skipif(REASON is not None, reason=REASON or "")
def test_the_secured_chain_flies_on_a_host_with_only_loopback(loopback_only_host, tmp_path):
    from bridge.security import make_certificates

    make_certificates(tmp_path / "certs")
    extra = f", secure={str(tmp_path / 'certs')!r}"
    summary = _in_namespace(loopback_only_host, UP.format(path=PAPER_1, speedup=10.0, out=str(tmp_path / "up"),
                                                          extra=extra), 300)
    assert summary["reached_goal"] is True and summary["collisions"] == 0
