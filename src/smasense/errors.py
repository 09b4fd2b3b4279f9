"""Exceptions that the command line turns into one-line messages with exit code 2."""

from __future__ import annotations


def data_row(index: int) -> str:
    """Where a value sits in a table, for a message: its data row counted from 1, the header
    not counted (MATLAB's row of a readtable, a spreadsheet's row less one; D60)."""
    return f"data row {int(index) + 1}"


class SmasenseError(Exception):
    """Base class of every error smasense raises on purpose."""


class InputError(SmasenseError, ValueError):
    """Bad user input: names the source (file or option), the field and what is wrong.

    ``str(error)`` is the one-line message the CLI prints, e.g.
    ``presets/my.toml: E_A_Pa: must be > 0, got -7.5e+10``.
    """

    def __init__(self, source: str | None, field: str | None, problem: str):
        self.source = source
        self.field = field
        self.problem = problem
        parts = [p for p in (source, field) if p]
        super().__init__(": ".join([*parts, problem]))

    def __reduce__(self):
        # rebuilt from its three parts: an error raised in a worker process (a grid's fit)
        # reaches the parent as itself, not as a broken process pool
        return (type(self), (self.source, self.field, self.problem))


class ParameterError(InputError):
    """A parameter preset (shipped or user file) is invalid."""


class ReturnMappingError(SmasenseError, RuntimeError):
    """The return mapping did not converge; the message names the material state."""
