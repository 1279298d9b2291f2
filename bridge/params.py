"""Parameters declared once: a msgspec struct whose fields carry their unit
(in the name), bounds and a sentence (``msgspec.Meta``). Decoding a
configuration file checks the bounds; `check_bounds` checks the very same
declarations when the struct is built in code (every section calls it from
``__post_init__``), so there is no second copy. It lives in the bottom layer
because every layer's sections use it."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import msgspec.inspect as mi

__all__ = ["Params", "check_bounds", "describe"]


def _unwrap(t: Any) -> Any:
    return t.type if isinstance(t, mi.Metadata) else t


def _expected(t: Any) -> str:
    parts = [f"{op} {v}" for op, v in ((">", t.gt), (">=", t.ge), ("<", t.lt), ("<=", t.le)) if v is not None]
    kind = "an integer" if isinstance(t, mi.IntType) else "a finite number"
    return kind + (" " + " and ".join(parts) if parts else "")


def _ok(t: Any, value: Any) -> bool:
    t = _unwrap(t)
    if isinstance(t, mi.UnionType):
        return any(_ok(u, value) for u in t.types)
    if isinstance(t, mi.NoneType):
        return value is None
    if isinstance(t, mi.TupleType):
        return (isinstance(value, tuple | list) and len(value) == len(t.item_types)
                and all(_ok(u, v) for u, v in zip(t.item_types, value, strict=True)))
    if isinstance(t, mi.IntType | mi.FloatType):
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False
        if isinstance(t, mi.IntType) and not isinstance(value, int):
            return False
        return (math.isfinite(value) and (t.gt is None or value > t.gt) and (t.ge is None or value >= t.ge)
                and (t.lt is None or value < t.lt) and (t.le is None or value <= t.le))
    return True


def _describe_type(t: Any) -> str:
    t = _unwrap(t)
    if isinstance(t, mi.UnionType):
        return " or ".join(_describe_type(u) for u in t.types)
    if isinstance(t, mi.NoneType):
        return "null"
    if isinstance(t, mi.TupleType):
        items = [_describe_type(u) for u in t.item_types]
        if len(set(items)) == 1:
            return f"{len(items)} values, each {items[0]}"
        return f"{len(items)} values: " + ", ".join(items)
    if isinstance(t, mi.IntType | mi.FloatType):
        return _expected(t)
    return "a value"


def check_bounds(struct: msgspec.Struct) -> None:
    """Raise ValueError naming the first field whose value is outside its declared bounds."""
    for f in mi.type_info(type(struct)).fields:
        value = getattr(struct, f.name)
        if not _ok(f.type, value):
            raise ValueError(f"{type(struct).__name__}.{f.name} must be {_describe_type(f.type)}, got {value!r}")


def describe(cls: type[msgspec.Struct]) -> list[tuple[str, str, str, Any]]:
    """(name, bounds, sentence, default) of every field: the parameter table of a section."""
    rows = []
    for f in mi.type_info(cls).fields:
        sentence = f.type.extra_json_schema.get("description", "") if isinstance(f.type, mi.Metadata) else ""
        rows.append((f.name, _describe_type(f.type), sentence, f.default))
    return rows


class Params(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Base of every parameter section: frozen, no unknown keys, and its
    declared bounds checked whenever it is built, from a file or in code.

    Raises:
        ValueError: a field outside its bounds (from a file: msgspec reports
            it first, with the key path).
    """

    def __post_init__(self) -> None:
        check_bounds(self)
