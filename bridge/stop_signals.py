"""Stopping on SIGTERM, SIGINT and SIGHUP, whatever the process inherited.

A process started from a script in the background inherits SIGINT *ignored*,
and Python keeps that; a process with no handler dies on SIGTERM or SIGHUP
without closing its files (an MCAP without its footer, a flight without its
summary). So every long-running command installs handlers for all three
explicitly:

- `install_early_exit` (the CLI, before any work): a stop signal raises
  `StopRequested` (a KeyboardInterrupt), so a process still importing or
  compiling exits at once with the conventional status 128 + signal number.
- `stop_on_signals` (around a loop that can stop cleanly): the first stop
  signal sets an event the loop watches; a second SIGINT while stopping
  raises `StopRequested`, for a user at a terminal who does not want to wait
  (Ctrl-C twice). A repeated SIGTERM or SIGHUP changes nothing: supervisors
  send those more than once (a service manager signals every process of the
  unit while `up` stops its children).

Handlers can only be installed from the main thread; elsewhere both are
no-ops (a service run from a test's thread is stopped through its event).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator
from types import FrameType

__all__ = ["STOP_SIGNALS", "StopRequested", "install_early_exit", "signal_name", "stop_on_signals"]

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)

log = logging.getLogger(__name__)


class StopRequested(KeyboardInterrupt):
    """A stop signal arrived where nothing could stop cleanly; ``exit_status`` is 128 + its number."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal_name(signum))
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _raise(signum: int, _frame: FrameType | None) -> None:
    raise StopRequested(signum)


def install_early_exit() -> None:
    """Every stop signal raises `StopRequested` (SIGINT too, even if inherited ignored)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in STOP_SIGNALS:
        signal.signal(sig, _raise)


@contextlib.contextmanager
def stop_on_signals(event: threading.Event, what: str = "") -> Iterator[list[int]]:
    """While inside, a stop signal sets ``event`` (a second SIGINT raises `StopRequested`);
    the previous handlers come back on exit. Yields the list of signals received."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def handler(signum: int, _frame: FrameType | None) -> None:
        if received:
            if signum == signal.SIGINT:
                raise StopRequested(signum)
            log.debug("%s again: already stopping", signal_name(signum))
            return
        received.append(signum)
        log.info("%s: stopping%s", signal_name(signum), f" {what}" if what else "")
        event.set()

    previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
