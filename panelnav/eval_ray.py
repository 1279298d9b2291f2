"""`panelnav eval --ray`: the evaluation's flights as Ray tasks.

One flight is seconds of CPU and a row of a few hundred bytes back, so the
tasks are plain remote functions, every argument inline (the base scenario
is 2 KB pickled): nothing has to be on a shared disk, and a node of a cluster
only needs the same panelnav installed. Results come back in the order they
finish (the caller puts them back in job order, so the table is the process
pool's).

With no address a private instance is started for this process alone: its
node address is loopback (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, what Ray
does on a laptop), its session files go to a temporary folder removed
afterwards (not ``/tmp/ray``, where its ``ray_current_cluster`` would let
another user's ``ray.init("auto")`` join it), a throwaway token authenticates
it (Ray would otherwise write one to ``~/.ray/auth_token``), and usage stats
are off. With ``auto`` or an address the driver joins a cluster started with
``ray start`` and leaves it running when done.

Ray replaces the SIGTERM handler when it starts; ours go back on once it is up
(a stop signal ends the loop, cancels what is left and shuts Ray down), and
the ones from before Ray come back after it has shut down.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import secrets
import shutil
import signal
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from bridge.stop_signals import STOP_SIGNALS, stop_on_signals
from panelnav.errors import UserError

__all__ = ["EvalStoppedError", "ray_flights"]

INSTALL_HINT = "--ray needs Ray: python -m pip install 'panelnav[ray]' (or 'ray>=2.50')"
POLL_S = 0.5  # how long one wait for a finished task may block: a stop is seen within it
OBJECT_STORE_BYTES = 100 * 1024 * 1024  # rows are tiny; Ray's default (30 % of memory) only costs shm


class EvalStoppedError(Exception):
    """A stop signal ended the evaluation before every flight was flown."""

    def __init__(self, signum: int, done: int, total: int) -> None:
        super().__init__(f"stopped after {done} of {total} flights")
        self.signum, self.done, self.total = signum, done, total


def require_ray() -> None:
    """A `UserError` saying how to install Ray if it is missing (the CLI prints it
    as one line, before any work). Looked up, not imported: the variables of a
    local instance must be set before the import."""
    try:
        found = importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):  # a broken install, or one blocked in sys.modules
        found = False
    if not found:
        raise UserError(INSTALL_HINT)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise UserError(f"{INSTALL_HINT} ({exc})") from None
    return ray


@contextlib.contextmanager
def _ray_session(address: str | None, num_cpus: int | None, temp_dir: str | None) -> Iterator[Any]:
    """Ray initialised (a private local instance, or joined to ``address``), then shut down."""
    local = address is None
    env = {"RAY_USAGE_STATS_ENABLED": "0"}
    if local:  # read at `import ray` (and by the processes it starts): set before either
        env |= {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    before = {key: os.environ.get(key) for key in env}
    os.environ.update({key: value for key, value in env.items() if before[key] is None})
    try:
        ray = _import_ray()
    except UserError:
        _restore(before)
        raise
    own_dir = local and temp_dir is None
    if own_dir:
        temp_dir = tempfile.mkdtemp(prefix="panelnav-ray-")
    handlers = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS} \
        if threading.current_thread() is threading.main_thread() else {}
    options: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING, "log_to_driver": False}
    if local:
        options |= {"num_cpus": num_cpus or os.cpu_count() or 1, "_temp_dir": temp_dir,
                    "object_store_memory": OBJECT_STORE_BYTES}
    try:
        if local:
            ray.init(address="local", **options)
        else:
            _reachable(address)
            try:
                ray.init(address=address, **options)
            except (ConnectionError, ValueError, RuntimeError) as exc:  # AuthenticationError is a ConnectionError
                raise UserError(f"--ray {address}: cannot join the Ray cluster: {str(exc).splitlines()[0]}") from None
        yield ray
    finally:
        ray.shutdown()
        for sig, handler in handlers.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        if own_dir and temp_dir is not None:
            shutil.rmtree(temp_dir, ignore_errors=True)
        _restore(before)


def _reachable(address: str, timeout_s: float = 5.0) -> None:
    """A `UserError` if ``host:port`` takes no connection: Ray itself retries an
    unreachable head for minutes before it gives up. (``auto`` is Ray's to find.)"""
    host, sep, port = address.rpartition(":")
    if address == "auto" or not sep or not port.isdigit() or "://" in address:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise UserError(f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc}); "
                        "start one with `ray start --head`") from None


def _restore(before: dict[str, str | None]) -> None:
    """The environment variables as they were (the token is this instance's alone)."""
    for key, value in before.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def ray_flights(fn: Callable[..., dict[str, Any]], jobs: Sequence[tuple[Any, ...]], address: str | None = None,
                num_cpus: int | None = None, temp_dir: str | None = None,
                stop: threading.Event | None = None) -> Iterator[tuple[int, dict[str, Any]]]:
    """``fn(*job)`` for every job as a Ray task; yields ``(job index, result)`` as each finishes.

    ``address`` None starts a private local instance with ``num_cpus`` CPUs
    (default: all); ``"auto"`` or ``host:port`` joins a running cluster. A stop
    signal, or ``stop`` being set, raises `EvalStoppedError` once the tasks are
    cancelled; Ray is shut down whichever way this ends.
    """
    stop = stop or threading.Event()
    with _ray_session(address, num_cpus, temp_dir) as ray, stop_on_signals(stop, "the evaluation") as received:
        task = ray.remote(num_cpus=1)(fn)
        pending = {task.remote(*job): i for i, job in enumerate(jobs)}
        done = 0
        while pending:
            if stop.is_set():
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise EvalStoppedError(received[0] if received else signal.SIGTERM, done, len(jobs))
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=POLL_S, fetch_local=True)
            for ref in ready:
                i = pending.pop(ref)
                done += 1
                yield i, ray.get(ref)
