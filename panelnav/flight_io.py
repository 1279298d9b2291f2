"""What `panelnav fly` leaves in its output folder, and reading it back.

- ``flight.csv``: one row per guidance step (10 Hz), header = `LOG_COLUMNS`;
  SI units in the column names, angles in degrees. ``pandas.read_csv`` reads it.
- ``boxes.jsonl``: one JSON object per change of the planner's known boxes:
  ``{"t_s": ..., "boxes": [{"center": [e, n], "size": [l, w], "height": h, "yaw_deg": θ}, ...]}``.
- ``events.jsonl``: what the safety monitor did (``emergency`` with the escape
  manoeuvre and its reason, ``emergency_cleared``), one JSON line each;
- ``summary.json``: the outcome (keys in `panelnav.fly.fly`).
- ``scenario.yaml``: a copy of the scenario flown; figures ``top.png``, ``side.png``, ``references.png``.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from panelnav.errors import UserError
from panelnav.fly import LOG_COLUMNS, FlightResult
from panelnav.scenario import ObstacleSpec


def write_flight(result: FlightResult, out_dir: str | Path) -> Path:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder {out}: {exc.strerror}") from None
    with (out / "flight.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(LOG_COLUMNS)
        for row in result.rows:
            cells = [f"{v:.6g}" if isinstance(v, float) else v for v in row]
            writer.writerow(cells + [""] * (len(LOG_COLUMNS) - len(cells)))
    with (out / "boxes.jsonl").open("w") as fh:
        for entry in result.box_history:
            boxes = msgspec.to_builtins([ObstacleSpec.of(b) for b in entry["boxes"]])
            fh.write(json.dumps({"t_s": entry["t_s"], "boxes": boxes}) + "\n")
    with (out / "events.jsonl").open("w") as fh:
        for entry in result.events:
            fh.write(json.dumps(entry) + "\n")
    (out / "summary.json").write_text(json.dumps(_plain(result.summary), indent=2) + "\n")
    if result.scenario.source:
        shutil.copyfile(result.scenario.source, out / "scenario.yaml")
    return out


def read_flight(path: str | Path) -> tuple[dict[str, np.ndarray], list[dict[str, Any]], dict[str, Any]]:
    """Columns of ``flight.csv``, the box history and the summary, from a
    folder or from the CSV file itself."""
    p = Path(path)
    folder = p if p.is_dir() else p.parent
    csv_path = folder / "flight.csv" if p.is_dir() else p
    try:
        with csv_path.open() as fh:
            reader = csv.reader(fh)
            header = next(reader)
            rows = list(reader)
    except (OSError, StopIteration) as exc:
        raise UserError(f"cannot read flight log {csv_path}: {exc}") from None
    columns: dict[str, np.ndarray] = {}
    for index, name in enumerate(header):
        values = [r[index] if index < len(r) else "" for r in rows]
        try:
            columns[name] = np.array(values, dtype=float)
        except ValueError:
            columns[name] = np.array(values)
    boxes: list[dict[str, Any]] = []
    if (folder / "boxes.jsonl").exists():
        boxes = [json.loads(line) for line in (folder / "boxes.jsonl").read_text().splitlines() if line.strip()]
    summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").exists() else {}
    return columns, boxes, summary


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
