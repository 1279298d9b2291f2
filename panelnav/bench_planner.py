"""`panelnav bench planner`: speed of the field solve and of velocity queries.

Every number is measured in this run, next to its baselines, so the ratios
hold even on a noisy machine:

- compiled: the numba kernels (the default path: rectangle kernels on the box
  faces, `planner.panel_cache` for P and its solve);
- before: the path as it was before issue 13 part 2, kept callable here
  (`_before_solve`): the per-panel numba kernel for P and the velocity, a
  fresh geometry table and LU per solve;
- cached: a re-solve for the same boxes at another α (P and LU reused) and
  one after a single box changed (only its rows and columns computed), each
  with a `planner.PanelMatrixCache` as the planner keeps one;
- numpy: the pure-numpy broadcast kernels (same formulas);
- python: a plain Python loop over panels and edges (the same formulas, the
  compiled kernel's pair function run as ordinary Python);
- quadrature: scipy adaptive cubature per matrix entry, timed on a sample of
  entries and scaled to the whole matrix (a full run would take hours).

Times are the best of ``repeats`` runs (the least disturbed), except single-
point velocity, which is the mean over many calls.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import scipy.linalg

from planner import Box, FieldParams, PotentialField
from planner import _kernels_numba as kn  # the plain-Python baseline interprets the kernel's own pair function
from planner.field import sink_uniform_normal_velocity, sink_velocity
from planner.panel_cache import PanelMatrixCache
from planner.panel_integrals import PanelGeometry, flow_velocity, normal_derivative_matrix
from planner.panels import panels_from_boxes
from planner.quadrature import rectangle_integrals


def bench_boxes(n: int, seed: int = 0) -> tuple[list[Box], np.ndarray, np.ndarray]:
    """n non-overlapping boxes on a 2 km x (0.4 km per 10 boxes) strip between start and goal."""
    rng = np.random.default_rng(seed)
    boxes: list[Box] = []
    width = max(600.0, 40.0 * n)
    while len(boxes) < n:
        c = (rng.uniform(-width / 2, width / 2), rng.uniform(-1800, -200))
        b = Box(c, tuple(rng.uniform(20, 150, 2)), rng.uniform(20, 500), rng.uniform(0, 180))
        r = 0.5 * math.hypot(*b.size)
        if all(math.hypot(c[0] - o.center[0], c[1] - o.center[1]) > r + 0.5 * math.hypot(*o.size) + 5
               for o in boxes):
            boxes.append(b)
    return boxes, np.array([0.0, 0.0, 180.0]), np.array([0.0, -2000.0, 150.0])


def _best(fn: Callable[[], object], repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _mean(fn: Callable[[], object], seconds: float = 0.3, max_calls: int = 20000) -> float:
    fn()
    calls, t0 = 0, time.perf_counter()
    while calls < max_calls and time.perf_counter() - t0 < seconds:
        fn()
        calls += 1
    return (time.perf_counter() - t0) / calls


def _before_solve(boxes: list[Box], start: np.ndarray, goal: np.ndarray, params: FieldParams) -> tuple:
    """The solve as it was before issue 13 part 2 (same numbers to round-off):
    panels, per-panel geometry table, per-panel kernel P, LU with dgecon, strengths.
    Returns (strengths, geometry) so the velocity baseline can use the table."""
    panels = panels_from_boxes(boxes, params.wingspan, params.subdivide)
    geometry = PanelGeometry.from_panels(panels.vertices, panels.normals)
    P = normal_derivative_matrix(geometry, panels.centres, "numba")
    direction = (goal - start) / np.linalg.norm(goal - start)
    lambda_g = params.alpha * float(panels.areas.sum())
    W = sink_uniform_normal_velocity(panels, direction, goal, params.U, lambda_g)
    lu, piv = scipy.linalg.lu_factor(P)
    scipy.linalg.lapack.dgecon(lu, np.linalg.norm(P, 1), norm="1")
    y_w, y_a = scipy.linalg.lu_solve((lu, piv), np.column_stack((W, panels.areas))).T
    a_max = (float(panels.areas @ y_w) - lambda_g) / float(panels.areas @ y_a)
    return y_w - params.safety_ratio * a_max * y_a, geometry


def _before_velocity(field: PotentialField, geometry: PanelGeometry) -> Callable[[np.ndarray], np.ndarray]:
    """The per-panel numba velocity kernel (the default before issue 13 part 2)."""
    uniform = field.params.U * field.flow_direction
    return lambda points: flow_velocity(points, geometry, field.strengths, uniform, field.goal, field.lambda_g,
                                        "numba")


def _one_box_changed(boxes: list[Box]) -> list[Box]:
    """The map update of flight: one box grown by 5 m."""
    b = boxes[len(boxes) // 2]
    return [*boxes[: len(boxes) // 2], Box(b.center, b.size, b.height + 5.0, b.yaw_deg), *boxes[len(boxes) // 2 + 1:]]


def _cached_cases(boxes: list[Box], start: np.ndarray, goal: np.ndarray, params: FieldParams,
                  repeats: int) -> dict[str, float]:
    """Re-solve times with a planner's cache: same boxes at 2 α, and one box changed."""
    other_alpha = msgspec.structs.replace(params, alpha=2.0 * params.alpha)
    changed = _one_box_changed(boxes)
    cache = PanelMatrixCache()
    PotentialField.solve(boxes, start, goal, params, cache=cache)
    same = _best(lambda: PotentialField.solve(boxes, start, goal, other_alpha, cache=cache), repeats)
    best_changed = math.inf
    for _ in range(repeats):
        PotentialField.solve(boxes, start, goal, params, cache=cache)
        t0 = time.perf_counter()
        PotentialField.solve(changed, start, goal, params, cache=cache)
        best_changed = min(best_changed, time.perf_counter() - t0)
    return {"resolve_same_boxes_s": same, "resolve_one_box_changed_s": best_changed}


def _python_matrix(field: PotentialField) -> np.ndarray:
    """P_ij by a plain Python loop over panels (and, inside, edges)."""
    rows = [row.tolist() for row in field.geometry.table]
    centres = field.panels.centres.tolist()
    normals = field.panels.normals.tolist()
    pair = kn._pair.py_func
    q1, q2, q3 = [0.0] * 8, [0.0] * 8, [0.0] * 8
    m = len(rows)
    out = [[0.0] * m for _ in range(m)]
    for i in range(m):
        x, n = centres[i], normals[i]
        for j in range(m):
            if i == j:
                out[i][j] = -2.0 * math.pi
                continue
            r = rows[j]
            _, gl, gm, gn = pair(x[0], x[1], x[2], r, q1, q2, q3)
            out[i][j] = sum(n[c] * (gl * r[3 + c] + gm * r[6 + c] + gn * r[9 + c]) for c in range(3))
    return np.array(out)


def _python_velocity(field: PotentialField, point: list[float]) -> list[float]:
    rows = [row.tolist() for row in field.geometry.table]
    pair = kn._pair.py_func
    q1, q2, q3 = [0.0] * 8, [0.0] * 8, [0.0] * 8
    acc = [0.0, 0.0, 0.0]
    for lam, r in zip(field.strengths.tolist(), rows, strict=True):
        _, gl, gm, gn = pair(point[0], point[1], point[2], r, q1, q2, q3)
        for c in range(3):
            acc[c] -= lam * (gl * r[3 + c] + gm * r[6 + c] + gn * r[9 + c])
    base = field.params.U * field.flow_direction + sink_velocity(
        np.array([point]), field.goal, field.lambda_g)[0]
    return (base + np.array(acc)).tolist()


def _quadrature_entry_time(field: PotentialField, samples: int, rng: np.random.Generator) -> float:
    m = len(field.panels)
    t0 = time.perf_counter()
    for _ in range(samples):
        i, j = rng.integers(m), rng.integers(m)
        while j == i:
            j = rng.integers(m)
        rectangle_integrals(field.panels.centres[i], field.panels.vertices[j])
    return (time.perf_counter() - t0) / samples


def _numpy_velocity(field: PotentialField) -> Callable[[np.ndarray], np.ndarray]:
    return lambda points: field.velocity(points, backend="numpy")


def run_planner_bench(quick: bool = False, repeats: int = 5) -> dict[str, Any]:
    """Measure and return every case; see the module docstring."""
    rng = np.random.default_rng(1)
    sizes = [1, 10] if quick else [1, 10, 50, 100]
    sub_sizes = [1] if quick else [1, 10, 50]
    many = rng.uniform([-400, -2100, 0], [400, 100, 500], size=(500 if quick else 10000, 3))
    one = np.array([[5.0, -150.0, 185.0]])
    warm_boxes, s, g = bench_boxes(2)
    PotentialField.solve(warm_boxes, s, g).velocity(many[:100])  # compile / load caches first
    cases = []
    for sub, counts in (((1, 1), sizes), ((3, 3), sub_sizes)):
        for n in counts:
            boxes, start, goal = bench_boxes(n)
            params = FieldParams(subdivide=sub)
            field = PotentialField.solve(boxes, start, goal, params)
            case: dict[str, Any] = {
                "boxes": n, "subdivide": f"{sub[0]}x{sub[1]}", "panels": len(field.panels),
                "solve_s": _best(lambda b=boxes, st=start, go=goal, p=params: PotentialField.solve(b, st, go, p),
                                 repeats),
                "matrix_s": _best(lambda f=field: f.panel_matrix(), repeats),
                "velocity_1pt_s": _mean(lambda f=field: f.velocity(one)),
                "velocity_many_s": _best(lambda f=field: f.velocity(many), max(1, repeats // 2)),
                "many_points": len(many),
            }
            case.update(_cached_cases(boxes, start, goal, params, repeats))
            _, before_geometry = _before_solve(boxes, start, goal, params)
            case["before_solve_s"] = _best(lambda b=boxes, st=start, go=goal, p=params: _before_solve(b, st, go, p),
                                           max(1, repeats if len(field.panels) < 1000 else repeats // 2))
            case["before_matrix_s"] = _best(
                lambda g=before_geometry, c=field.panels.centres: normal_derivative_matrix(g, c, "numba"),
                max(1, repeats if len(field.panels) < 1000 else repeats // 2))
            vel_before = _before_velocity(field, before_geometry)
            case["before_velocity_1pt_s"] = _mean(lambda v=vel_before: v(one))
            case["before_velocity_many_s"] = _best(lambda v=vel_before: v(many), max(1, repeats // 2))
            if sub == (1, 1) and n in (10, 50):  # baselines: the python loop is too slow beyond 300 panels
                vel_np = _numpy_velocity(field)
                case["numpy_velocity_many_s"] = _best(lambda v=vel_np: v(many), 1)
                case["numpy_velocity_1pt_s"] = _mean(lambda v=vel_np: v(one), 0.2, 2000)
                case["numpy_matrix_s"] = _best(lambda f=field: f.panel_matrix("numpy"), 1)
                case["python_matrix_s"] = _best(lambda f=field: _python_matrix(f), 1)
                case["python_velocity_1pt_s"] = _best(lambda f=field: _python_velocity(f, one[0].tolist()), 3)
                entry = _quadrature_entry_time(field, 10 if quick else 60, rng)
                case["quadrature_entry_s"] = entry
                case["quadrature_matrix_s_estimated"] = entry * len(field.panels) * (len(field.panels) - 1)
            cases.append(case)
    return {"cases": cases, "safety": _safety_bench(), "backend": "numba",
            "machine_note": "best of repeats; 1-point velocity and the monitor's step are means"}


def _safety_bench() -> list[dict[str, Any]]:
    """The safety monitor's check per guidance step (`planner.safety`), with 10 and
    50 known boxes, next to the field's own evaluation (1 point) in this run:
    while the nominal flies (one prediction: prefix + escapes) and during an
    escape (two: the nominal's check for the return, and the escapes from now)."""
    from planner.safety import SafetyMonitor, Snapshot

    out = []
    for n in (10, 50):
        boxes, start, goal = bench_boxes(n)
        field = PotentialField.solve(boxes, start, goal)
        probe = np.array([[5.0, -150.0, 185.0]])
        field_1pt = _mean(lambda f=field, q=probe: f.velocity(q))
        snap = Snapshot(start, math.pi, 0.0, 22.0, 0.0, np.array([0.0, -22.0, 0.0]))
        nominal = (math.pi, 0.0, 22.0)
        monitor = SafetyMonitor()
        monitor.step(0.0, snap, nominal, boxes)
        monitor.manoeuvre = ""
        nominal_s = _mean(lambda m=monitor, b=boxes, s=snap, u=nominal: (m.step(0.0, s, u, b),
                                                                         setattr(m, "manoeuvre", "")))
        escaping = SafetyMonitor()
        escaping.manoeuvre = "climb_left"
        escape_s = _mean(lambda m=escaping, b=boxes, s=snap, u=nominal: (m.step(0.0, s, u, b),
                                                                         setattr(m, "manoeuvre", "climb_left")))
        out.append({"boxes": n, "monitor_nominal_s": nominal_s, "monitor_escape_s": escape_s,
                    "field_velocity_1pt_s": field_1pt})
    return out


def _fmt(seconds: float) -> str:
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} µs"
    if seconds < 1.0:
        return f"{seconds * 1e3:.2f} ms"
    return f"{seconds:.2f} s"


def _ratio(case: dict[str, Any], key: str, ref: str) -> str:
    """A time of ``case`` and its ratio to the reference time ``ref``."""
    return f"{_fmt(case[key])} (x{case[key] / case[ref]:.1f})"


def format_results(results: dict[str, Any]) -> str:
    lines = ["boxes  sub  panels      solve  (P matrix)   velocity(1 pt)   velocity(N pts)"]
    for c in results["cases"]:
        lines.append(f"{c['boxes']:>5}  {c['subdivide']}  {c['panels']:>6}  {_fmt(c['solve_s']):>9}"
                     f"  ({_fmt(c['matrix_s']):>8})   {_fmt(c['velocity_1pt_s']):>14}"
                     f"   {_fmt(c['velocity_many_s']):>10} ({c['many_points']})")
    lines.append("")
    lines.append("before issue 13 part 2, same run (per-panel kernel, LU per solve; xR = before / now),")
    lines.append("and re-solves with the planner's cache (same boxes at 2 alpha; one box changed):")
    for c in results["cases"]:
        if "before_solve_s" not in c:
            continue

        lines.append(f"  {c['boxes']:>3} boxes {c['subdivide']} ({c['panels']} panels): solve "
                     f"{_ratio(c, 'before_solve_s', 'solve_s')}, P {_ratio(c, 'before_matrix_s', 'matrix_s')}, "
                     f"1 pt {_ratio(c, 'before_velocity_1pt_s', 'velocity_1pt_s')}, "
                     f"N pts {_ratio(c, 'before_velocity_many_s', 'velocity_many_s')}; cached: same boxes "
                     f"{_fmt(c['resolve_same_boxes_s'])}, one box changed {_fmt(c['resolve_one_box_changed_s'])}")
    lines.append("")
    lines.append("baselines, same run (xR = baseline time / compiled time):")
    for c in results["cases"]:
        if "numpy_matrix_s" not in c:
            continue

        lines.append(f"  {c['boxes']} boxes ({c['panels']} panels):")
        lines.append(f"    numpy:      P matrix {_ratio(c, 'numpy_matrix_s', 'matrix_s')}, velocity N pts "
                     f"{_ratio(c, 'numpy_velocity_many_s', 'velocity_many_s')}, "
                     f"1 pt {_ratio(c, 'numpy_velocity_1pt_s', 'velocity_1pt_s')}")
        lines.append(f"    python:     P matrix {_ratio(c, 'python_matrix_s', 'matrix_s')}, "
                     f"velocity 1 pt {_ratio(c, 'python_velocity_1pt_s', 'velocity_1pt_s')}")
        lines.append(f"    quadrature: {_fmt(c['quadrature_entry_s'])} per entry, P matrix "
                     f"~{_ratio(c, 'quadrature_matrix_s_estimated', 'matrix_s')} (scaled from a sample)")
    if results.get("safety"):
        lines.append("")
        lines.append("safety monitor, per guidance step (budget 2 ms at 50 boxes; x = monitor / field 1-pt velocity):")
        for c in results["safety"]:
            f = c["field_velocity_1pt_s"]
            lines.append(f"  {c['boxes']:>3} boxes: nominal flying {_fmt(c['monitor_nominal_s'])} "
                         f"(x{c['monitor_nominal_s'] / f:.0f}), escape flying {_fmt(c['monitor_escape_s'])} "
                         f"(x{c['monitor_escape_s'] / f:.0f}); field velocity 1 pt {_fmt(f)}")
    return "\n".join(lines)
