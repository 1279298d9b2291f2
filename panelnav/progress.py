"""Progress output for `up`, `fly` and `eval`, on a terminal or not.

On a terminal the line is rewritten in place (carriage return, cut to the
terminal's width so it never wraps: a wrapped line is what a carriage return
cannot rewrite, and it showed doubled). Anywhere else (a file, a pipe,
``docker compose logs``) a carriage return would pile every update onto one
endless line, so a full line is printed at most every `every_s` seconds of
wall time, plus the last one. With ``--log-json`` those lines are log
records (logger ``panelnav.progress``), so stderr stays one JSON object per line.
"""

from __future__ import annotations

import logging
import shutil
import sys
import time
from typing import TextIO

from panelnav.logs import json_active

__all__ = ["Progress", "runs_line"]

log = logging.getLogger(__name__)


class Progress:
    def __init__(self, stream: TextIO | None = None, every_s: float = 5.0, tty_every_s: float = 0.5) -> None:
        self.stream = stream or sys.stderr
        self.as_log = stream is None and json_active()
        self.tty = not self.as_log and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every_s = tty_every_s if self.tty else every_s
        self._last = -float("inf")
        self._pending: str | None = None
        self._shown = False

    def update(self, line: str, force: bool = False) -> None:
        """Show ``line`` if the last one is old enough (or ``force``)."""
        now = time.monotonic()
        if not force and now - self._last < self.every_s:
            self._pending = line
            return
        self._last, self._pending = now, None
        if self.as_log:
            log.info("%s", line.strip())
            return
        if self.tty:
            width = max(20, shutil.get_terminal_size().columns - 1)
            self.stream.write("\r" + line[:width] + "\x1b[K")
        else:
            self.stream.write(line.strip() + "\n")
        self.stream.flush()
        self._shown = True

    def finish(self) -> None:
        """The last update (if it was held back), then end the terminal's line."""
        if self._pending is not None:
            self.update(self._pending, force=True)
        if self.tty and self._shown:
            self.stream.write("\n")
            self.stream.flush()
        self._shown = False


def runs_line(done: int, total: int, collisions: int, elapsed_s: float, width: int = 20) -> str:
    """The line of a batch of runs (`eval`, pool or Ray): a bar, runs done of the
    total, collisions so far (the number a long evaluation is watched for),
    the rate and the time left at that rate."""
    filled = int(width * done / total) if total else width
    rate = 60.0 * done / elapsed_s if done and elapsed_s > 0 else 0.0
    eta = f"ETA {_duration(60.0 * (total - done) / rate)}" if rate > 0 else "ETA -"
    return (f"  [{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs, {collisions} collision"
            f"{'' if collisions == 1 else 's'}, {rate:.1f} runs/min, {eta}")


def _duration(seconds: float) -> str:
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"
