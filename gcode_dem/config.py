"""Parameters from outside: TOML files and ``--set name=value`` strings, coerced to a
field's kind before :class:`~gcode_dem.parameters.Parameters` checks them."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from .errors import ParameterError

#: The kinds of value a parameter can hold (its check says which).
KINDS = ("number", "integer", "flag", "choice", "name")
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def parse_assignment(text: str) -> tuple[str, str]:
    """Split ``name=value`` from the command line."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ParameterError(text, "expected name=value")
    return name.strip(), value.strip()


def read_toml(path: str | Path, table: str = "parameters", name: str = "config") -> dict[str, Any]:
    """The parameters of a TOML file: its top-level keys or a ``[table]`` table (errors
    name the parameter ``name``)."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ParameterError(name, f"{path}: no such file") from None
    except IsADirectoryError:
        raise ParameterError(name, f"{path}: is a directory") from None
    except OSError as exc:
        raise ParameterError(name, f"{path}: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(name, f"{path}: malformed TOML: {exc}") from None
    values = data.get(table, data)
    if not isinstance(values, dict):
        raise ParameterError(name, f"{path}: [{table}] must be a table")
    return values


def coerce(name: str, value: Any, kind: str) -> Any:
    """A TOML or command-line ``value`` as a parameter of ``kind`` holds it (the range is
    the parameter's check's business); ``"none"``, ``"auto"`` and ``""`` are None."""
    if kind == "choice":
        return value if value is None else str(value).strip().lower()
    if kind == "name":
        if value is None or str(value).strip().lower() in ("", "none"):
            return None
        return str(value).strip()
    if isinstance(value, str):
        text = value.strip().lower()
        if text in ("none", "auto", ""):
            return None
        value = text
    if kind == "flag":
        if isinstance(value, str):
            if value in _TRUE or value in _FALSE:
                return value in _TRUE
            raise ParameterError(name, f"must be true or false, got {value!r}")
        return value
    if isinstance(value, bool) or value is None:
        return value  # refused by the check unless the field takes it
    try:
        number = float(value)
    except (TypeError, ValueError):
        what = "a whole number" if kind == "integer" else "a number"
        raise ParameterError(name, f"must be {what}, got {value!r}") from None
    if kind == "integer":
        if not number.is_integer():
            raise ParameterError(name, f"must be a whole number, got {value!r}")
        return int(number)
    return number
