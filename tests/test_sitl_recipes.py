"""The README's SITL recipes are the ones the SITL tests run (tests/sitl.py
`recipe`): a user who copies them runs what was measured. Needs no SITL."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.sitl import recipe

README = Path(__file__).resolve().parents[1] / "README.md"


def _code_blocks(text: str) -> list[list[str]]:
    """The README's indented code blocks, each as its lines (indent removed)."""
    blocks, current = [], []
    for line in text.splitlines():
        if line.startswith("    "):
            current.append(line[4:])
        elif current and line.strip():
            blocks.append(current)
            current = []
    return [*blocks, current] if current else blocks


@pytest.mark.parametrize(("kind", "speedup"), [("arduplane", 10.0), ("px4", 1.0)])
def test_the_readme_recipe_is_the_one_the_sitl_tests_run(kind, speedup):
    lines = recipe(kind, "configs/scenarios/paper-1.yaml", speedup)
    assert lines in _code_blocks(README.read_text()), "\n".join(lines)
