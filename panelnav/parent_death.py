"""A chain process that stops itself when its `panelnav up` dies.

`up` stops its children when it is stopped; this covers the case where it
cannot (SIGKILL, a crash, the OOM killer): a planner or ground station left
running on the chain's port would guide the next chain started there.

`up` puts the variable `PARENT_ENV` (its PID) in each child's environment;
the child's CLI calls `follow_parent`, which

- on Linux asks the kernel for SIGTERM when the parent dies
  (``prctl(PR_SET_PDEATHSIG)`` through ctypes): immediate, and the child then
  stops as on any SIGTERM (clean shutdown, liveliness undeclared); a parent
  that died between the fork and the ``prctl`` is caught by checking
  ``os.getppid()`` once right after it;
- where ``prctl`` is not there (macOS, a refused call), starts a daemon thread
  that checks ``os.getppid()`` every `POLL_S` and sends the process SIGTERM
  when it is no longer the PID it was given (reparented: the parent is gone).

(The kernel's signal follows the parent *thread* that started the child: `up`
starts its children from its main thread, which lives as long as `up`.)

The variable is removed once read, so a grandchild does not inherit it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys
import threading

__all__ = ["PARENT_ENV", "POLL_S", "follow_parent"]

PARENT_ENV = "PANELNAV_PARENT_PID"
POLL_S = 0.25
PR_SET_PDEATHSIG = 1

log = logging.getLogger(__name__)


def _kernel_death_signal() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        threading.Event().wait(POLL_S)
    log.warning("parent process %d is gone: stopping", parent)
    os.kill(os.getpid(), signal.SIGTERM)


def follow_parent() -> int | None:
    """Stop (SIGTERM to self) when the parent named in `PARENT_ENV` dies; the parent's PID, or None."""
    value = os.environ.pop(PARENT_ENV, None)
    if not value:
        return None
    try:
        parent = int(value)
    except ValueError:
        return None
    if _kernel_death_signal():
        log.debug("following parent %d: prctl(PR_SET_PDEATHSIG, SIGTERM)", parent)
        if os.getppid() != parent:
            log.warning("parent process %d is gone: stopping", parent)
            os.kill(os.getpid(), signal.SIGTERM)
    else:
        log.debug("following parent %d: watching getppid every %g s", parent, POLL_S)
        threading.Thread(target=_watch, args=(parent,), name="parent-watch", daemon=True).start()
    return parent
