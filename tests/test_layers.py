"""The layering of docs/architecture.md holds in the source: an import only
goes down (bridge, then planner and ground_station, then sim_vehicle, then
panelnav), and no module imports itself back through others."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RANK = {"bridge": 0, "planner": 1, "ground_station": 1, "sim_vehicle": 2, "panelnav": 3}


def _imports() -> dict[str, set[str]]:
    """Module → the project modules it imports (anywhere in it, functions included)."""
    graph: dict[str, set[str]] = {}
    for package in RANK:
        for path in sorted((ROOT / package).glob("*.py")):
            module = f"{package}.{path.stem}"
            found: set[str] = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    found.add(node.module)
                elif isinstance(node, ast.Import):
                    found.update(alias.name for alias in node.names)
            graph[module] = {m for m in found if m.split(".")[0] in RANK}
    return graph


def test_no_import_goes_up_or_sideways_between_layers():
    wrong = [(module, target) for module, targets in _imports().items() for target in targets
             if (a := module.split(".")[0]) != (b := target.split(".")[0]) and RANK[b] >= RANK[a]]
    assert wrong == []


def test_no_module_imports_itself_back_through_a_cycle():
    graph = _imports()
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if target not in graph:
                continue  # a package's __init__ re-export, not a module of its own
            if state.get(target) == 1:
                cycles.append([*path[path.index(target):], target])
            elif target not in state:
                visit(target, [*path, target])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert cycles == []
