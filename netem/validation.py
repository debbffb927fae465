"""Checks of configuration values and files: the one helper behind every TOML validator.

A user's mistake in a configuration (a netem file, a scenario, a study) surfaces as one
:class:`ConfigError` whose message names the key, e.g. ``netem.link.loss must be in [0, 1]``,
and a command line prints it as one line. Standard library only, so :mod:`netem` stays a
standalone library and :mod:`lmswarm` builds its validators on the same helper::

    check(0 <= loss <= 1, "loss must be in [0, 1]")
    data = read_toml(path, "netem")              # tables of the file, or a ConfigError
    reject_unknown(data, ("link", "links"), "netem")
    rate = number(data["rate_bps"], "netem.rate_bps")
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration value or file is invalid (the user's mistake, reported in one line)."""


def check(cond: bool, msg: str) -> None:
    """Raise :class:`ConfigError` with ``msg`` (a plain rule: "loss must be in [0, 1]") unless
    ``cond`` holds."""
    if not cond:
        raise ConfigError(msg)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The tables of the TOML file ``path`` (a ``what`` file, for the message); an unreadable
    or invalid file is a :class:`ConfigError`."""
    import tomllib  # only where a file is read (a command line's --help reads none)

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read {what} file {p}: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text (UTF-8) file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None


def reject_unknown(values: Mapping[str, Any], valid: Iterable[str], path: str) -> None:
    """A key of ``values`` not in ``valid`` is a :class:`ConfigError` naming ``path.key``."""
    valid = tuple(valid)
    for key in values:
        if key not in valid:
            raise ConfigError(f"unknown key {path}.{key}; valid keys: {', '.join(valid)}")


def is_number(x: Any) -> bool:
    """A finite int or float (bools are not numbers here)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def table(value: Any, path: str) -> Mapping[str, Any]:
    """``value`` if it is a table, else a :class:`ConfigError` naming ``path``."""
    if not isinstance(value, Mapping):
        raise ConfigError(f"{path} must be a table")
    return value


def number(value: Any, path: str) -> float:
    """``value`` as a float if it is a finite number, else a :class:`ConfigError`."""
    if not is_number(value):
        raise ConfigError(f"{path} must be a finite number")
    return float(value)


def integer(value: Any, path: str) -> int:
    """``value`` if it is an integer (not a bool), else a :class:`ConfigError`."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{path} must be an integer")
    return value


def boolean(value: Any, path: str) -> bool:
    """``value`` if it is true or false, else a :class:`ConfigError`."""
    if not isinstance(value, bool):
        raise ConfigError(f"{path} must be true or false")
    return value


def string(value: Any, path: str) -> str:
    """``value`` if it is a string, else a :class:`ConfigError`."""
    if not isinstance(value, str):
        raise ConfigError(f"{path} must be a string")
    return value
