"""Decoding YAML configuration into validated msgspec structs, with errors
that name the file, the key path and what was expected."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import msgspec

from panelnav.errors import ConfigError

T = TypeVar("T")


def decode_yaml_file(path: str | Path, kind: type[T]) -> T:
    """Read ``path`` and decode it as ``kind``.

    Raises:
        ConfigError: unreadable file, invalid YAML, or a value that does not fit.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read file ({exc.strerror})") from None
    try:
        return msgspec.yaml.decode(raw, type=kind)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{path}: {explain(str(exc))}") from None
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None


def explain(message: str) -> str:
    """msgspec says 'Expected `float`, got `str` - at `$.obstacles[0].height`';
    put the key first, as a person reads it."""
    if " - at `$" in message:
        what, _, where = message.partition(" - at `$")
        key = where.rstrip("`").lstrip(".") or "(top level)"
        return f"key '{key}': {what}"
    return message
