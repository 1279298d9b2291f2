"""User-facing errors: the CLI prints these as one clear line, never a traceback."""

from __future__ import annotations


class UserError(Exception):
    """An error the user can fix (bad file, bad argument); printed without traceback."""


class ConfigError(UserError):
    """A configuration file that cannot be used. The message names the file,
    the key and what was expected."""
