"""Errors a user can cause, as opposed to bugs.

The CLI turns every :class:`GcodeDemError` into one line on stderr and exit status 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class GcodeDemError(Exception):
    """Base class of all errors caused by the user's input."""


class ParameterError(GcodeDemError, ValueError):
    """A model or run parameter is unknown, malformed or out of range."""

    def __init__(self, name: str, message: str):
        self.name = name
        super().__init__(f"parameter {name!r}: {message}")


class OutputError(GcodeDemError, OSError):
    """A result file could not be written."""
