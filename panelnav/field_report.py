"""`panelnav field`: solve the field of a scenario's first leg and report it."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from panelnav.scenario import Scenario
from planner import PotentialField
from planner.guidance import reference

_FACE_NAMES = ("top", "bottom", "side -W", "side +L", "side +W", "side -L")


def solve_scenario(scenario: Scenario) -> tuple[PotentialField, dict[str, Any]]:
    """Solve the leg from the scenario's start to its first goal with every
    obstacle known (the global map), and the guidance at the start point."""
    start = np.asarray(scenario.start.position_m, dtype=float)
    goal = np.asarray(scenario.goals[0], dtype=float)
    field = PotentialField.solve(scenario.boxes(), start=start, goal=goal,
                                 params=scenario.planner.field_params())
    u = field.velocity(start)[0]
    heading, vrate = reference(u, scenario.start.airspeed_mps, scenario.planner.vrate_limit_mps)
    per_face = len(field.panels) // max(len(field.boxes), 1)
    k, l = field.params.subdivide
    panels = [
        {
            "box": int(field.panels.owner[i]),
            "face": _FACE_NAMES[(i % per_face) // (k * l)] if per_face else "",
            "area_m2": float(field.panels.areas[i]),
            "strength": float(field.strengths[i]),
        }
        for i in range(len(field.panels))
    ]
    report = {
        "scenario": scenario.name,
        "panels": len(field.panels),
        "lambda_g": field.lambda_g,
        "a_max": field.a_max,
        "a": field.a,
        "total_source_strength": field.total_source_strength,
        "strengths": panels,
        "start": start.tolist(),
        "goal": goal.tolist(),
        "velocity_at_start": u.tolist(),
        "heading_deg": math.degrees(heading),
        "vrate_mps": vrate,
    }
    return field, report


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"scenario {report['scenario']}: {report['panels']} panels",
        f"  lambda_g = {report['lambda_g']:.6g}   a_max = {report['a_max']:.6g}"
        f"   a = {report['a']:.6g}   lambda_0 = {report['total_source_strength']:.6g}",
    ]
    if report["strengths"]:
        lines.append("  box  face        area [m2]      strength")
        lines += [
            f"  {p['box']:>3}  {p['face']:<9} {p['area_m2']:>12.1f}  {p['strength']:>12.6g}"
            for p in report["strengths"]
        ]
    u = report["velocity_at_start"]
    lines.append(
        f"  at start {report['start']}: u = ({u[0]:.4g}, {u[1]:.4g}, {u[2]:.4g})"
        f"  heading {report['heading_deg']:.2f} deg  vrate {report['vrate_mps']:+.3f} m/s"
    )
    return "\n".join(lines)
