"""The chain as separate processes, by job:

- `panelnav.bus_roles`: how each role joins the bus (`bus_for`);
- `panelnav.processes`: each process built from a scenario (`run_vehicle`, `run_gs`, ...);
- `panelnav.supervisor`: launching, watching and stopping them (`ChainProcesses`, `stop_process`);
- `panelnav.bus_client`: the CLI's questions to a running chain (`gs_request`, `bridge_request`);
- `panelnav.up`: `panelnav up` (`run_up`).

This module re-exports their public names, so ``from panelnav.chain import ...`` keeps working.
"""

from __future__ import annotations

from panelnav.bus_client import bridge_request, gs_request
from panelnav.bus_roles import HOST_ROLES, bus_for
from panelnav.processes import (
    LOCKSTEP_START_S,
    run_bridge,
    run_gs,
    run_planner,
    run_sensor,
    run_vehicle,
    run_vehicle_mavlink,
)
from panelnav.supervisor import ChainProcesses, port_open, stop_process, wait_port
from panelnav.up import run_up

__all__ = [
    "HOST_ROLES",
    "LOCKSTEP_START_S",
    "ChainProcesses",
    "bridge_request",
    "bus_for",
    "gs_request",
    "port_open",
    "run_bridge",
    "run_gs",
    "run_planner",
    "run_sensor",
    "run_up",
    "run_vehicle",
    "run_vehicle_mavlink",
    "stop_process",
    "wait_port",
]
