"""`panelnav eval`: Monte Carlo safety evaluation of the avoidance.

Seeded random missions (`panelnav.eval_fields`) are flown in-process
(`panelnav.fly`) in parallel across cores, or as Ray tasks on a local
instance or a cluster (`panelnav.eval_ray`, same rows). Every run gets an outcome —
collision, stall, infeasible field, timeout or reached — the minimum
clearance to the true obstacles, the minimum airspeed, the time and the path
length relative to the straight line. A collision is classified avoidable or
unavoidable at detection, with the map's footprint coverage of the hit box
at contact (`panelnav.collision_analysis`). A failed run also gets a first guess
at its cause, from the map at the moment of the first contact:
- ``not in map``: no known box covered the point of contact;
- ``height underestimated``: a known box covered it, but lower than the aircraft;
- ``known, not avoided``: the box was known at its height, and the flow or
  the aircraft's turn radius did not get clear of it.
Ablations fly the first seeds again with one setting changed.

Outputs in ``--out``: ``runs.csv``, ``summary.json``, ``clearance.png``,
``path_ratio.png``, and ``failures/seed-N.yaml`` for every failed base run,
which `panelnav fly` replays as it was flown.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import json
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import yaml

from panelnav.eval_fields import random_mission
from panelnav.scenario import Scenario, load_scenario

DEFAULT_BASE = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "paper-1.yaml"
VARIANTS: dict[str, dict[str, Any]] = {
    "base": {},
    "monitor off": {"mission": {"safety": {"enabled": False}}},
    "3x3 panels": {"planner": {"subdivide": [3, 3]}},
    "safety ratio 0.3": {"planner": {"safety_ratio": 0.3}},
    "safety ratio 0.5": {"planner": {"safety_ratio": 0.5}},
    "safety ratio 0.8": {"planner": {"safety_ratio": 0.8}},
    "unseen height = hit": {"map": {"unseen_top": "hit"}},
}
FIELDS = ("variant", "seed", "kind", "boxes", "outcome", "cause", "min_clearance_m", "min_airspeed_mps", "time_s",
          "path_m", "straight_m", "path_ratio", "field_solve_failures", "emergencies", "escape_s", "avoidable",
          "known_for_s", "coverage_at_contact")


def _with(base: Any, overrides: dict[str, Any]) -> Any:
    """``base`` (a struct) with ``overrides`` applied; nested dicts reach nested structs."""
    changes = {}
    for key, value in overrides.items():
        current = getattr(base, key)
        changes[key] = _with(current, value) if isinstance(value, dict) and isinstance(current, msgspec.Struct) \
            else value
    return msgspec.structs.replace(base, **changes)


def _cause(result: Any) -> str:
    """First guess at why a run failed, from the known boxes at first contact."""

    clearance = result.column("clearance_m")
    hit = np.flatnonzero(clearance <= 0.0)
    if hit.size == 0:
        return ""
    k = int(hit[0])
    t = result.column("t_s")[k]
    point = np.array([result.column("east_m")[k], result.column("north_m")[k], result.column("up_m")[k]])
    known = [h for h in result.box_history if h["t_s"] <= t + 1e-9]
    boxes = known[-1]["boxes"] if known else []
    covering = [b for b in boxes if dataclasses.replace(b, height=1e6).contains(point[None], margin=5.0)[0]]
    if not covering:
        return "not in map"
    if max(b.height for b in covering) < point[2]:
        return "height underestimated"
    return "known, not avoided"


@functools.lru_cache(maxsize=16)
def _base(base_path: str, variant: str) -> Scenario:
    """The variant's base scenario, read once per worker (not once per flight)."""
    return _with(load_scenario(base_path), VARIANTS[variant])


def run_one(job: tuple[str, int, str]) -> dict[str, Any]:
    """One flight (a pool worker's job): (variant, seed, base scenario path)."""
    variant, seed, base_path = job
    return run_flight(variant, seed, _base(base_path, variant))


def run_flight(variant: str, seed: int, base: Scenario) -> dict[str, Any]:
    """One flight's row: seed ``seed``'s mission on ``base`` (the variant's
    settings already applied). A Ray task gets ``base`` itself rather than a
    path, so a node of a cluster needs no copy of the file."""
    from panelnav.fly import fly

    mission = random_mission(seed, base)
    sc = mission.scenario
    result = fly(sc, seed=seed)
    s = result.summary
    outcome = s["outcome"]
    if outcome == "timeout" and s["field_solve_failures"]:
        outcome = "infeasible field"
    row = {"variant": variant, "seed": seed, "kind": mission.kind, "boxes": len(sc.obstacles), "outcome": outcome,
           "cause": _cause(result) if outcome == "collision" else "",
           "min_clearance_m": s["min_clearance_m"] if s["min_clearance_m"] is not None else math.inf,
           "min_airspeed_mps": s["min_airspeed_mps"], "time_s": s["time_s"], "path_m": s["path_length_m"],
           "straight_m": round(mission.straight_m, 2),
           "path_ratio": round(s["path_length_m"] / mission.straight_m, 4),
           "field_solve_failures": s["field_solve_failures"], "emergencies": s["safety"]["emergencies"],
           "escape_s": s["safety"]["escape_s"], "avoidable": "", "known_for_s": "", "coverage_at_contact": ""}
    if outcome == "collision":
        from panelnav.collision_analysis import analyse_collision

        a = analyse_collision(result)
        row |= {"avoidable": "yes" if a["avoidable"] else "no", "known_for_s": a["known_for_s"],
                "coverage_at_contact": a["coverage_at_contact"]}
    return row


def _scenario_yaml(sc: Scenario) -> str:
    data = msgspec.to_builtins(sc)
    for key in ("source", "aircraft_params"):
        data.pop(key, None)
    return yaml.safe_dump(data, sort_keys=False)


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """Workers started inside get ``OMP_NUM_THREADS=1`` (unless it is set): one
    flight per core already fills the machine, and numpy's BLAS threads on top
    of that (two per worker on 2 cores) made the pool about twice as slow as
    Ray, which sets the same in its workers (measured: 12 flights in 68 and
    93 s without, 50 and 34 s with, Ray 34 s). Read by the child at its start,
    so it is set around the spawn, and this process's environment is left as it was."""
    previous = os.environ.get("OMP_NUM_THREADS")
    if previous is None:
        os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("OMP_NUM_THREADS", None)


def evaluate(n: int = 500, seed: int = 0, workers: int | None = None, out: str | Path = "out/eval",
             ablation_n: int = 40, base_path: str | Path = DEFAULT_BASE,
             progress: Callable[[int, int, int], None] | None = None, variants: list[str] | None = None,
             ray: str | bool | None = None, ray_temp_dir: str | None = None) -> dict[str, Any]:
    """Fly ``n`` base runs (seeds ``seed`` … ``seed + n - 1``) and every ablation
    (or those named in ``variants``) on the first ``ablation_n`` of them; write
    the files; return the summary.

    The flights run in a local process pool of ``workers``, or with ``ray`` as
    Ray tasks: ``True`` on a private local instance (``workers`` CPUs, default
    all; session files in ``ray_temp_dir`` if given), ``"auto"`` or an address
    on a running cluster. Either way the rows are in job order, so the same
    seeds give the same table. ``progress(done, total, collisions)`` is called
    as each flight finishes. A stop signal during a Ray run raises
    `panelnav.eval_ray.EvalStoppedError` (nothing written)."""
    base_path = str(base_path)
    jobs = [("base", seed + i, base_path) for i in range(n)]
    ablations = [v for v in VARIANTS if v != "base" and (variants is None or v in variants)]
    jobs += [(v, seed + i, base_path) for v in ablations for i in range(min(ablation_n, n))]
    runner = "process pool" if ray is None or ray is False else \
        "Ray, local instance" if ray is True else f"Ray cluster at {ray}"
    t0 = time.monotonic()
    slots: list[dict[str, Any] | None] = [None] * len(jobs)
    collisions = 0
    with contextlib.ExitStack() as stack:
        if ray is None or ray is False:
            workers = workers or os.cpu_count() or 1
            # spawn, not fork: the caller may hold Zenoh's (Rust) runtime threads, which a fork does not survive
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
            # on a stop signal (or any error) the queued flights are dropped, not flown before exiting
            stack.callback(pool.shutdown, wait=True, cancel_futures=True)
            with _one_blas_thread():  # map submits every chunk now, so every worker starts inside
                finished: Iterator[tuple[int, dict[str, Any]]] = enumerate(pool.map(run_one, jobs, chunksize=4))
        else:
            from panelnav.eval_ray import ray_flights

            scenarios = {v: _with(load_scenario(base_path), VARIANTS[v]) for v in {job[0] for job in jobs}}
            address = None if ray is True else ray
            finished = stack.enter_context(contextlib.closing(ray_flights(
                run_flight, [(v, s, scenarios[v]) for v, s, _ in jobs], address=address, num_cpus=workers,
                temp_dir=ray_temp_dir)))
            workers = (workers or os.cpu_count() or 1) if address is None else None  # a cluster's: its own
        for done, (i, row) in enumerate(finished, start=1):
            slots[i] = row
            collisions += row["outcome"] == "collision"
            if progress is not None:
                progress(done, len(jobs), collisions)
    rows = [row for row in slots if row is not None]
    wall = time.monotonic() - t0
    out = Path(out)
    (out / "failures").mkdir(parents=True, exist_ok=True)
    with open(out / "runs.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    base = load_scenario(base_path)
    failures = [r for r in rows if r["variant"] == "base" and r["outcome"] != "reached"]
    for r in failures:
        sc = random_mission(r["seed"], base).scenario
        (out / "failures" / f"seed-{r['seed']}.yaml").write_text(
            f"# panelnav eval failure ({r['outcome']}{', ' + r['cause'] if r['cause'] else ''}): "
            f"replay with `panelnav fly {out / 'failures' / ('seed-' + str(r['seed']) + '.yaml')}`\n"
            + _scenario_yaml(sc))
    summary = {"n": n, "seed": seed, "workers": workers, "runner": runner, "wall_s": round(wall, 1),
               "flights": len(rows),
               "variants": {v: _summarise([r for r in rows if r["variant"] == v]) for v in VARIANTS
                            if any(r["variant"] == v for r in rows)},
               "failures": [{k: r[k] for k in ("seed", "kind", "boxes", "outcome", "cause")} for r in failures]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    _histograms([r for r in rows if r["variant"] == "base"], out)
    summary["out"] = str(out)
    return summary


def _summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    outcomes = {k: sum(r["outcome"] == k for r in rows)
                for k in ("reached", "collision", "stall", "timeout", "infeasible field")}
    clearance = np.array([r["min_clearance_m"] for r in rows if math.isfinite(r["min_clearance_m"])])
    ratio = np.array([r["path_ratio"] for r in rows if r["outcome"] == "reached"])
    causes: dict[str, int] = {}
    for r in rows:
        if r["cause"]:
            causes[r["cause"]] = causes.get(r["cause"], 0) + 1
    by_kind = {kind: {"runs": sum(r["kind"] == kind for r in rows),
                      "reached": sum(r["kind"] == kind and r["outcome"] == "reached" for r in rows)}
               for kind in sorted({r["kind"] for r in rows})}
    return {"runs": len(rows), **outcomes, "reached_pct": round(100.0 * outcomes["reached"] / max(len(rows), 1), 1),
            "min_airspeed_mps": round(min((r["min_airspeed_mps"] for r in rows), default=math.nan), 2),
            "clearance_p5_m": pct(clearance, 5), "clearance_p50_m": pct(clearance, 50),
            "path_ratio_p50": pct(ratio, 50) if ratio.size else None,
            "path_ratio_p95": pct(ratio, 95),
            "collision_causes": causes, "by_kind": by_kind,
            "collisions_avoidable": sum(r["avoidable"] == "yes" for r in rows),
            "collisions_unavoidable_at_detection": sum(r["avoidable"] == "no" for r in rows),
            "coverage_at_contact_p50": pct(np.array([float(r["coverage_at_contact"]) for r in rows
                                                     if r["coverage_at_contact"] != ""]), 50, digits=3),
            "emergencies": int(sum(int(r.get("emergencies", 0)) for r in rows)),
            "runs_with_emergency": int(sum(int(r.get("emergencies", 0)) > 0 for r in rows)),
            "escape_s": round(float(sum(float(r.get("escape_s", 0.0)) for r in rows)), 1)}


def pct(a: np.ndarray, q: float, digits: int = 1) -> float | None:
    return round(float(np.percentile(a, q)), digits) if a.size else None


def _histograms(rows: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clearance = [r["min_clearance_m"] for r in rows if math.isfinite(r["min_clearance_m"])]
    ratio = [r["path_ratio"] for r in rows if r["outcome"] == "reached"]
    for name, values, label in (("clearance.png", clearance, "minimum clearance to the true obstacles (m)"),
                                ("path_ratio.png", ratio, "path length / straight line (reached runs)")):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.hist(values, bins=40, color="#3a6ea5")
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.set_title(f"panelnav eval, {len(rows)} runs")
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)


def format_summary(s: dict[str, Any]) -> str:
    where = f"{s['workers']} workers" if s["workers"] else "the cluster's CPUs"
    lines = [f"panelnav eval: {s['flights']} flights in {s['wall_s']:.0f} s on {where} "
             f"({s.get('runner', 'process pool')}; base n={s['n']}, seeds {s['seed']}..{s['seed'] + s['n'] - 1})", "",
             f"{'variant':<22}{'runs':>5}{'reached':>9}{'collide':>8}{'stall':>6}{'timeout':>8}{'infeas':>7}"
             f"{'clear p5':>9}{'p50':>6}{'ratio p50':>10}{'p95':>6}"]
    for name, v in s["variants"].items():
        lines.append(f"{name:<22}{v['runs']:>5}{v['reached_pct']:>8.1f}%{v['collision']:>8}{v['stall']:>6}"
                     f"{v['timeout']:>8}{v['infeasible field']:>7}{_f(v['clearance_p5_m']):>9}"
                     f"{_f(v['clearance_p50_m']):>6}{_f(v['path_ratio_p50']):>10}{_f(v['path_ratio_p95']):>6}")
    lines += ["", "collisions, avoidable (an escape from the state when the hit box entered the map clears the "
              "true obstacles) / unavoidable at detection; footprint coverage at contact p50; escapes:"]
    for name, v in s["variants"].items():
        lines.append(f"  {name:<20} {v['collisions_avoidable']} / {v['collisions_unavoidable_at_detection']};"
                     f" coverage {_pct(v['coverage_at_contact_p50'])}; {v['emergencies']} emergencies in"
                     f" {v['runs_with_emergency']} runs, {v['escape_s']:g} s escaping")
    base = s["variants"].get("base", {})
    if base.get("collision_causes"):
        lines += ["", "base collisions by first-guess cause: "
                  + ", ".join(f"{k} {v}" for k, v in base["collision_causes"].items())]
    if s["failures"]:
        lines += ["", f"failures ({len(s['failures'])}), each replays with `panelnav fly {s['out']}/failures/"
                      "seed-N.yaml`: " + " ".join(str(f["seed"]) for f in s["failures"])]
    lines.append(f"wrote {s['out']}/runs.csv, summary.json, clearance.png, path_ratio.png")
    return "\n".join(lines)


def _f(v: Any) -> str:
    return "-" if v is None else f"{v:g}"


def _pct(v: float | None) -> str:
    """A fraction as a percentage (coverage 0.049 is "4.9 %", not "0")."""
    return "-" if v is None else f"{100.0 * v:.1f} %"
