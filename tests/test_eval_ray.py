"""`panelnav eval --ray`: the same rows as the process pool for the same seeds,
on a private Ray instance that listens on loopback only and leaves no process
behind; a stop signal shuts it down; without Ray, one line says how to get it.

Every Ray instance here is local (2 CPUs), its session files in a short
temporary folder (a Unix socket path must stay under 108 bytes, which a
pytest ``tmp_path`` nested in a session folder would not)."""

from __future__ import annotations

import csv
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from panelnav.evaluate import evaluate

ROOT = Path(__file__).resolve().parents[1]
# seeds 15 and 16, and seed 15 again with the monitor off: that one collides (tests/test_eval.py checks it
# alone), so the collision columns (cause, avoidable, known for, coverage) are compared too. Seed 1 with
# the monitor off collided until the glide cone (planner.guidance.glide_limited_vrate) lowered its path,
# seed 25 until the map remembered 2,000 m.
CASE = {"n": 2, "seed": 15, "ablation_n": 1, "variants": ["monitor off"]}
LOOPBACK = {"127.0.0.1", "::1", "::ffff:127.0.0.1"}


@pytest.fixture
def short_tmp() -> Iterator[Path]:
    path = Path(tempfile.mkdtemp(prefix="pnray-", dir="/tmp"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def _identity(pid: int) -> tuple[int, str] | None:
    """(pid, start time) of a live process, None if gone (a zombie counts as gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None if fields[0] == "Z" else (pid, fields[19])


def _descendants(root: int) -> set[tuple[int, str]]:
    """Every live process under ``root``, each as (pid, start time) so a reused pid is not it."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (FileNotFoundError, ProcessLookupError):
                continue
            parents.setdefault(ppid, []).append(int(entry.name))
    found, todo = set(), list(parents.get(root, []))
    while todo:
        pid = todo.pop()
        if (ident := _identity(pid)) is not None:
            found.add(ident)
        todo += parents.get(pid, [])
    return found


def _still_alive(processes: set[tuple[int, str]], within_s: float = 20.0) -> set[tuple[int, str]]:
    """The processes still running after at most ``within_s`` (Ray's shutdown reaps asynchronously)."""
    deadline = time.monotonic() + within_s
    while True:
        alive = {p for p in processes if _identity(p[0]) == p}
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.2)


def _listening(pids: set[int]) -> list[str]:
    """Local addresses of the TCP sockets ``pids`` listen on (from /proc/net/tcp{,6})."""
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                try:
                    target = os.readlink(fd)
                except OSError:
                    continue
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except (FileNotFoundError, PermissionError, ProcessLookupError):
            continue
    addresses = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # LISTEN
                addresses.append(_address(cols[1].split(":")[0]))
    return addresses


def _address(hex_ip: str) -> str:
    """A /proc/net address (32-bit words, each little-endian) as text."""
    import ipaddress

    raw = b"".join(bytes.fromhex(hex_ip[i:i + 8])[::-1] for i in range(0, len(hex_ip), 8))
    ip = ipaddress.ip_address(raw)
    if ip.version == 6 and ip.ipv4_mapped is not None:
        return f"::ffff:{ip.ipv4_mapped}"
    return str(ip)


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "runs.csv", newline="") as f:
        return list(csv.DictReader(f))


def _summary(out: Path) -> dict[str, object]:
    """summary.json without what differs by design: the wall time and the runner's name."""
    return {k: v for k, v in json.loads((out / "summary.json").read_text()).items() if k not in ("wall_s", "runner")}


def _cmdlines(processes: set[tuple[int, str]]) -> list[str]:
    """What each process runs (for a failure's message)."""
    found = []
    for pid, _ in processes:
        try:
            found.append(f"{pid}: " + Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:200])
        except (FileNotFoundError, ProcessLookupError):
            continue
    return found


def _names(processes: set[tuple[int, str]]) -> set[str]:
    names = set()
    for pid, _ in processes:
        try:
            names.add(Path(f"/proc/{pid}/comm").read_text().strip())
        except (FileNotFoundError, ProcessLookupError):
            continue
    return names


def test_ray_rows_equal_the_process_pools_for_the_same_seeds_on_loopback_leaving_no_process(tmp_path, short_tmp):
    """runs.csv read back row by row (every column, as written) and summary.json
    (but its wall time and runner) are the pool's; while Ray flies, what it
    started is recorded, and afterwards each of those processes is gone."""
    pool = evaluate(workers=2, out=tmp_path / "pool", **CASE)
    before = _descendants(os.getpid())  # multiprocessing's resource tracker stays (the pool's, not Ray's)
    seen: dict[str, object] = {}

    def progress(done: int, total: int, collisions: int) -> None:
        if not seen:  # Ray is up and flying: what it started, and what those listen on
            processes = _descendants(os.getpid()) - before
            seen.update({"processes": processes, "names": _names(processes),
                         "listening": _listening({pid for pid, _ in processes})})
        seen["last"] = (done, total, collisions)

    ray = evaluate(workers=2, out=tmp_path / "ray", ray=True, ray_temp_dir=str(short_tmp), progress=progress,
                   **CASE)
    pool_rows, ray_rows = _rows(tmp_path / "pool"), _rows(tmp_path / "ray")
    assert len(pool_rows) == 3 and ray_rows == pool_rows
    assert any(r["outcome"] == "collision" and r["avoidable"] for r in ray_rows)
    assert seen["last"] == (3, 3, sum(r["outcome"] == "collision" for r in pool_rows))
    assert (pool["runner"], ray["runner"]) == ("process pool", "Ray, local instance")
    assert _summary(tmp_path / "ray") == _summary(tmp_path / "pool")
    assert sorted(p.name for p in (tmp_path / "ray" / "failures").iterdir()) == \
        sorted(p.name for p in (tmp_path / "pool" / "failures").iterdir())
    assert {"raylet", "gcs_server"} <= seen["names"]
    assert seen["listening"] and set(seen["listening"]) <= LOOPBACK, seen["listening"]
    assert _still_alive(seen["processes"]) == set(), _cmdlines(_still_alive(seen["processes"], 0.0))
    assert _descendants(os.getpid()) <= before, _cmdlines(_descendants(os.getpid()) - before)


def _cli(*args: str, **kwargs: object) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.update(kwargs.pop("env", {}))  # type: ignore[arg-type]
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)  # type: ignore[call-overload]


def test_sigterm_during_eval_ray_stops_it_and_shuts_ray_down(tmp_path, short_tmp):
    """Stopped once the first flight is in (Ray up, the rest in flight): exit 143, one
    line, no traceback, nothing written, every process it started gone and its
    session folder removed."""
    proc = _cli("-m", "panelnav.cli", "eval", "--n", "8", "--seed", "2", "--ablation-n", "0", "--workers", "2",
                "--ray", "--out", str(tmp_path / "out"), env={"TMPDIR": str(short_tmp)})
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(line) for line in proc.stderr], daemon=True)  # type: ignore[union-attr]
    reader.start()
    err = []
    try:
        deadline = time.monotonic() + 300
        while not any(" runs, " in line for line in err):  # a progress line per flight in, the first at once
            err.append(lines.get(timeout=max(deadline - time.monotonic(), 0.01)))
        started = _descendants(proc.pid)
        names = _names(started)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
        reader.join(timeout=30)
        for pipe in (proc.stdout, proc.stderr):
            pipe.close()  # type: ignore[union-attr]
    while not lines.empty():
        err.append(lines.get())
    text = "".join(err)
    assert proc.returncode == 128 + signal.SIGTERM, text
    assert re.search(r"interrupted \(SIGTERM\) after [1-7] of 8 flights; Ray shut down", text), text
    assert "Traceback" not in text and not (tmp_path / "out" / "runs.csv").exists()
    assert {"raylet", "gcs_server"} <= names
    assert _still_alive(started) == set()
    assert list(short_tmp.iterdir()) == []


def test_eval_ray_without_ray_says_how_to_install_it_in_one_line():
    code = ("import sys; sys.modules['ray'] = None; from panelnav.cli import main; "
            "sys.exit(main(['eval', '--n', '1', '--ablation-n', '0', '--ray']))")
    with _cli("-c", code) as proc:
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert err.strip().count("\n") == 0 and "pip install 'panelnav[ray]'" in err and "Traceback" not in err
