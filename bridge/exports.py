"""Lazy re-exports for a package's ``__init__`` (PEP 562): the package lists
its public names once, and a name's module is imported on first use, so
``import bridge.keys`` (or the CLI's start) does not pay for Zenoh, numba or
matplotlib."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: dict[str, str]) -> tuple[list[str], Callable[[str], Any],
                                                                Callable[[], list[str]]]:
    """``(__all__, __getattr__, __dir__)`` for ``package``, whose public names are
    ``exports`` (name → the module that defines it)."""
    namespace = importlib.import_module(package).__dict__

    def getattr_(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value  # later lookups skip this hook
        return value

    def dir_() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return sorted(exports), getattr_, dir_
