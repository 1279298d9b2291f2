"""Soak: the chain at ×20 with 5 % of the bus messages followed by a
corrupted twin (bytes flipped, truncated, or random), for 5 simulated
minutes on CI and 30 with PANELNAV_SOAK_MIN=30: no process dies, every
process counts what it rejects, and resident memory stays flat."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time

import zenoh

from bridge.bus import BusConfig, open_session
from panelnav.chain import stop_process, wait_port
from tests.conftest import SCENARIOS
from tests.netutil import free_port

PAPER_1 = str(SCENARIOS / "paper-1.yaml")
SIM_MINUTES = float(os.environ.get("PANELNAV_SOAK_MIN", "5"))
SPEEDUP = 20.0


def rss_kib(pid: int) -> int | None:
    """Resident memory of a live process; None once it has exited (a zombie
    has no VmRSS line, and a process may exit between poll() and this read)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except FileNotFoundError:
        return None
    return None


class Corrupter:
    """Republishes a corrupted copy of 5 % of what it hears, on the same key."""

    def __init__(self, port: int, fraction: float = 0.05, seed: int = 11) -> None:
        self.rng = random.Random(seed)
        self.fraction = fraction
        self.injected = 0
        self.seen = 0
        self.session = open_session(BusConfig.embedded_connector(port))
        self.sub = self.session.declare_subscriber("panelnav/uav1/**", self._on, allowed_origin=zenoh.Locality.REMOTE)

    def _on(self, sample: zenoh.Sample) -> None:
        self.seen += 1
        if self.rng.random() >= self.fraction:
            return
        data = bytearray(sample.payload.to_bytes())
        how = self.rng.randrange(3)
        if how == 0 and data:
            for _ in range(self.rng.randrange(1, 4)):
                data[self.rng.randrange(len(data))] ^= 1 << self.rng.randrange(8)
        elif how == 1:
            data = data[: self.rng.randrange(len(data) + 1)]
        else:
            data = bytearray(self.rng.randbytes(self.rng.randrange(1, 64)))
        try:
            self.session.put(sample.key_expr, bytes(data))
            self.injected += 1
        except zenoh.ZError:
            pass  # closing

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def test_soak_with_corrupted_messages_no_process_dies_and_memory_stays_flat(tmp_path):
    port = free_port()
    base = [sys.executable, "-m", "panelnav.cli"]
    common = ["--vehicle", "uav1", "--port", str(port)]
    limit_s = SIM_MINUTES * 60.0
    argv = {
        "vehicle": [*base, "vehicle", PAPER_1, *common, "--speedup", str(SPEEDUP), "--time-limit", str(limit_s)],
        "planner": [*base, "planner", PAPER_1, *common],
        "gs": [*base, "gs", "--scenario", PAPER_1, *common],
    }
    procs: dict[str, subprocess.Popen] = {}
    logs = {role: open(tmp_path / f"{role}.log", "w") for role in argv}  # noqa: SIM115 - closed below
    corrupter = None
    try:
        procs["vehicle"] = subprocess.Popen(argv["vehicle"], stdin=subprocess.DEVNULL, stderr=logs["vehicle"],
                                            start_new_session=True)

        assert wait_port(port, 60.0)
        for role in ("planner", "gs"):
            procs[role] = subprocess.Popen(argv[role], stdin=subprocess.DEVNULL, stderr=logs[role],
                                           start_new_session=True)
        corrupter = Corrupter(port)
        time.sleep(10.0)
        rss_start = {role: rss_kib(p.pid) for role, p in procs.items()}
        assert None not in rss_start.values(), f"a process exited during start-up: {rss_start}"
        rss_end = dict(rss_start)
        deadline = time.monotonic() + limit_s / SPEEDUP + 120.0
        # the vehicle ends by itself at the time limit; the others must still be up then
        while procs["vehicle"].poll() is None and time.monotonic() < deadline:
            assert procs["planner"].poll() is None and procs["gs"].poll() is None
            for role, p in procs.items():
                rss = rss_kib(p.pid)
                if rss is not None:
                    rss_end[role] = rss
            time.sleep(1.0)
        assert procs["vehicle"].returncode == 0, "the vehicle did not finish its time limit cleanly"
        assert procs["planner"].poll() is None and procs["gs"].poll() is None
    finally:
        if corrupter is not None:
            corrupter.close()
        for p in procs.values():
            stop_process(p)
        for f in logs.values():
            f.close()
    assert corrupter.injected > 0.03 * corrupter.seen
    rejected = {role: (tmp_path / f"{role}.log").read_text().count("rejected on") for role in argv}
    assert all(n > 0 for n in rejected.values()), rejected
    for role, start in rss_start.items():
        assert rss_end[role] <= 1.25 * start + 20_000, (role, start, rss_end[role])
    print(f"soak {SIM_MINUTES:g} simulated min at x{SPEEDUP:g}: injected {corrupter.injected} of {corrupter.seen}; "
          f"rejected {rejected}; RSS KiB start {rss_start} end {rss_end}")
