"""Logging setup, in one place: every panelnav process logs to stderr.

The CLI calls `setup_logging` once, with its global options ``--log-level``
and ``--log-json`` (their defaults come from ``PANELNAV_LOG_LEVEL`` and
``PANELNAV_LOG_JSON``, so a compose file or a unit sets them for every
service alike); modules only call ``logging.getLogger(__name__)``.

- Text: ``2026-12-15T21:30:55.123Z INFO planner[4242] planner.service: started: ...``,
  the process name first so the interleaved stderr of `up`'s children reads
  as one story. On a terminal each line first clears the current one, so a
  log line never lands in the middle of `up`'s status line.
- JSON (``--log-json``): one object per line with ``ts``, ``level``,
  ``process``, ``pid``, ``logger``, ``message``, and any ``extra=`` fields.

`child_args` gives the same options to the processes `up` starts.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from typing import Any, TextIO

__all__ = ["LEVELS", "child_args", "setup_logging"]

LEVELS = ("debug", "info", "warning", "error")
_STANDARD = set(logging.makeLogRecord({}).__dict__) | {"message", "asctime", "taskName"}
_current: dict[str, Any] = {"level": "info", "json": False}


def _timestamp(created: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(created)) + f".{int(created % 1 * 1000):03d}Z"


class TextFormatter(logging.Formatter):
    def __init__(self, process: str, clear_line: bool) -> None:
        super().__init__()
        self.process = process
        self.prefix = "\r\x1b[K" if clear_line else ""

    def format(self, record: logging.LogRecord) -> str:
        line = (f"{self.prefix}{_timestamp(record.created)} {record.levelname} {self.process}[{record.process}]"
                f" {record.name}: {record.getMessage()}")
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


class JsonFormatter(logging.Formatter):
    def __init__(self, process: str) -> None:
        super().__init__()
        self.process = process

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, Any] = {"ts": _timestamp(record.created), "level": record.levelname,
                                 "process": self.process, "pid": record.process, "logger": record.name,
                                 "message": record.getMessage()}
        entry |= {k: v for k, v in record.__dict__.items() if k not in _STANDARD}
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


class StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at each line (a test's capture, a redirected stream)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self) -> TextIO:
        return sys.stderr

    @stream.setter
    def stream(self, _value: TextIO) -> None:
        pass


def default_level() -> str:
    value = os.environ.get("PANELNAV_LOG_LEVEL", "info").lower()
    return value if value in LEVELS else "info"


def default_json() -> bool:
    return os.environ.get("PANELNAV_LOG_JSON", "").lower() in ("1", "true", "yes", "on")


def setup_logging(process: str, level: str = "info", json_lines: bool = False, stream: TextIO | None = None) -> None:
    """Route every logger to ``stream`` (stderr) at ``level``; replaces an earlier setup."""
    handler = logging.StreamHandler(stream) if stream is not None else StderrHandler()
    out = stream or sys.stderr
    clear = not json_lines and hasattr(out, "isatty") and out.isatty()
    handler.setFormatter(JsonFormatter(process) if json_lines else TextFormatter(process, clear))
    root = logging.getLogger()
    for old in [h for h in root.handlers if getattr(h, "panelnav", False)]:
        root.removeHandler(old)
    handler.panelnav = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(level.upper())
    _current.update(level=level, json=json_lines)


def json_active() -> bool:
    """Whether `setup_logging` chose JSON lines (progress output then goes through logging too)."""
    return bool(_current["json"])


def child_args() -> list[str]:
    """The global CLI options that give a child process this process's logging."""
    return ["--log-level", _current["level"], *(["--log-json"] if _current["json"] else [])]
