"""`panelnav router` and `panelnav health` (the compose router profile and the
image's healthcheck) as real processes on loopback, without Docker: a vehicle
behind the router is healthy through it, a process that is not panelnav is
not, and nothing is healthy once the router is gone. Every process is stopped
by PID; every wait is bounded."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from panelnav.chain import stop_process, wait_port
from panelnav.health import health_endpoint
from tests.conftest import SCENARIOS
from tests.netutil import free_port

PANELNAV = Path(sys.executable).with_name("panelnav")


def health(pid: int, timeout_s: float = 5.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(PANELNAV), "health", "--pid", str(pid), "--timeout", str(timeout_s)],
                          capture_output=True, text=True, timeout=timeout_s + 30, check=False)


def test_the_endpoint_asked_is_the_one_the_process_uses():
    assert health_endpoint("tcp/0.0.0.0:7447", None, 7447) == "tcp/127.0.0.1:7447"
    assert health_endpoint("tcp/127.0.0.1:7500", "tcp/router:7447", 7447) == "tcp/127.0.0.1:7500"
    assert health_endpoint(None, "tcp/router:7447", 7447) == "tcp/router:7447"
    assert health_endpoint(None, None, 7600) == "tcp/127.0.0.1:7600"


def test_a_vehicle_behind_the_router_is_healthy_through_it_until_the_router_goes():
    port = free_port()
    router = subprocess.Popen([str(PANELNAV), "router", "--port", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    vehicle = None
    try:
        assert wait_port(port, 30), "the router never listened"
        assert health(router.pid).returncode == 0
        vehicle = subprocess.Popen([str(PANELNAV), "vehicle", str(SCENARIOS / "paper-1.yaml"),
                                    "--connect", f"tcp/127.0.0.1:{port}"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        ok = health(vehicle.pid, 30.0)  # waits (bounded) for the vehicle's token to appear
        assert ok.returncode == 0, ok.stdout + ok.stderr
        assert ok.stdout.startswith(f"healthy: vehicle of uav1 is on the bus at tcp/127.0.0.1:{port}")
        router.send_signal(signal.SIGTERM)
        assert router.wait(15) == 0
        assert "routing on tcp/127.0.0.1:" in router.stderr.read()  # its log line
        gone = health(vehicle.pid, 2.0)
        assert gone.returncode == 1 and gone.stdout.startswith("unhealthy: vehicle:")
    finally:
        for proc in (vehicle, router):
            if proc is not None:
                stop_process(proc)
        router.stderr.close()


def test_a_process_that_is_not_panelnav_is_not_healthy():
    result = health(os.getpid())
    assert result.returncode == 1 and result.stdout.startswith(f"unhealthy: process {os.getpid()} is not panelnav")
    with pytest.raises(subprocess.CalledProcessError):
        subprocess.run([str(PANELNAV), "health", "--pid", "999999999"], capture_output=True, timeout=30, check=True)
