"""One small validation layer for every file smasense reads (docs/decisions.md, D19).

A file kind is a :class:`Table` of named :class:`Field` specs: numbers with ranges (finite
always), integers, strings with choices, booleans, lists of numbers, nested tables and
arrays of tables. ``Table.read(data, source)`` checks a parsed mapping (TOML, or the JSON
metadata of a run file) against the spec before anything uses it and returns plain Python
values with the defaults filled in; every problem is one :class:`~smasense.errors.InputError`
naming the file and the dotted key, e.g. ``my.toml: scenario.duration_s: must be > 0, got -1``.

User-written files (scenarios, mappings, presets) are strict: an unknown key is an error
that lists the valid ones. Machine-written metadata (run and estimate files) may carry keys
a later version added; those are ignored, the known ones validated.

:func:`read_toml` is the one TOML reader: a missing file, bytes that are not UTF-8 and
malformed TOML each give one line naming the file.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import InputError

__all__ = ["Field", "Table", "boolean", "close_match", "integer", "number", "number_list",
           "read_toml", "shown", "string", "table", "tables"]

MISSING: Any = object()
MAX_TOML_BYTES = 16 * 2**20  # no scenario, mapping or preset is anywhere near this


def close_match(word: str, options: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the nearest valid name, or ''."""
    m = difflib.get_close_matches(str(word), [str(o) for o in options], n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


def shown(value: Any, width: int = 40) -> str:
    """A value as it appears in a message: repr, shortened."""
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def require_file(path: str | Path, where: str, what: str = "file") -> None:
    """One InputError unless ``path`` is a file: a folder is said to be one, not missing."""
    path = Path(path)
    if path.is_file():
        return
    raise InputError(where, None, f"is a folder, not a {what}" if path.is_dir()
                     else f"no such {what}")


def read_toml(path: str | Path, what: str = "file", source: str | None = None) -> dict:
    """Parse a TOML file; one InputError (naming ``source`` or the path) for any problem."""
    path = Path(path)
    where = source or str(path)
    require_file(path, where, what)
    try:
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise InputError(where, None, f"{size / 2**20:.0f} MB is too large for a {what} "
                             f"(limit {MAX_TOML_BYTES // 2**20} MB)")
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(where, None, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError(where, None, f"not UTF-8 text (byte {exc.start}, line {line})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(where, None, f"malformed TOML: {exc}") from None


@dataclass(frozen=True)
class Field:
    """One key: its kind and the values it may take.

    ``kind``: "number", "integer", "string", "boolean", "numbers" (a list of numbers),
    "table" (a nested :class:`Table`), "tables" (an array of tables), "any".
    Ranges: ``lo``/``hi`` with ``lo_open``/``hi_open`` for strict bounds.
    """

    kind: str
    required: bool = False
    default: Any = MISSING
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    nullable: bool = False
    spec: Table | None = None
    min_items: int = 0
    max_items: int | None = None
    check: Callable[[Any], str | None] | None = None
    description: str = ""

    def range_text(self) -> str:
        if self.lo is not None and self.hi is not None:
            a = "(" if self.lo_open else "["
            b = ")" if self.hi_open else "]"
            return f"must lie in {a}{self.lo:g}, {self.hi:g}{b}"
        if self.lo is not None:
            return f"must be {'>' if self.lo_open else '>='} {self.lo:g}"
        return f"must be {'<' if self.hi_open else '<='} {self.hi:g}"

    def _number(self, value: Any, fail) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            fail(f"must be a number, got {shown(value)}")
        v = float(value)
        if not math.isfinite(v):
            fail(f"must be finite, got {shown(value)}")
        if self.kind == "integer" and not v.is_integer():
            fail(f"must be a whole number, got {shown(value)}")
        bad_lo = self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo)
        bad_hi = self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi)
        if bad_lo or bad_hi:
            fail(f"{self.range_text()}, got {v:g}")
        return int(v) if self.kind == "integer" else v

    def read(self, value: Any, source: str, where: str) -> Any:
        def fail(problem: str):
            raise InputError(source, where, problem)

        if value is None and self.nullable:
            return None
        kind = self.kind
        if kind in ("number", "integer"):
            out = self._number(value, fail)
        elif kind == "string":
            if not isinstance(value, str):
                fail(f"must be a string, got {shown(value)}")
            if self.choices and value not in self.choices:
                fail(f"unknown value {shown(value)}{close_match(value, self.choices)}; "
                     f"valid: {', '.join(self.choices)}")
            out = value
        elif kind == "boolean":
            if not isinstance(value, bool):
                fail(f"must be true or false, got {shown(value)}")
            out = value
        elif kind == "numbers":
            if not isinstance(value, list | tuple):
                fail(f"must be a list of numbers, got {shown(value)}")
            self._count(len(value), fail)
            item = Field("number", lo=self.lo, hi=self.hi, lo_open=self.lo_open,
                         hi_open=self.hi_open)
            out = [item._number(v, lambda p, i=i: fail(f"item {i}: {p}"))
                   for i, v in enumerate(value)]
        elif kind == "table":
            out = self.spec.read(value, source, where)
        elif kind == "tables":
            if isinstance(value, Mapping):
                value = [value]
            if not isinstance(value, list):
                fail("must be an array of tables ([[...]])")
            self._count(len(value), fail)
            out = [self.spec.read(v, source, f"{where}[{i}]") for i, v in enumerate(value)]
        else:
            out = value
        if self.check is not None:
            problem = self.check(out)
            if problem:
                fail(problem)
        return out

    def _count(self, n: int, fail) -> None:
        if n < self.min_items:
            fail(f"needs at least {self.min_items} items, got {n}")
        if self.max_items is not None and n > self.max_items:
            fail(f"at most {self.max_items} items, got {n}")


def number(lo=None, hi=None, *, lo_open=False, hi_open=False, default=MISSING, required=False,
           nullable=False, check=None, description="") -> Field:
    return Field("number", required, default, lo, hi, lo_open, hi_open, nullable=nullable,
                 check=check, description=description)


def integer(lo=None, hi=None, *, default=MISSING, required=False, description="") -> Field:
    return Field("integer", required, default, lo, hi, description=description)


def string(choices: Iterable[str] = (), *, default=MISSING, required=False, nullable=False,
           description="") -> Field:
    return Field("string", required, default, choices=tuple(choices), nullable=nullable,
                 description=description)


def boolean(*, default=MISSING, required=False, description="") -> Field:
    return Field("boolean", required, default, description=description)


def number_list(lo=None, hi=None, *, lo_open=False, min_items=0, max_items=None,
                default=MISSING, required=False, description="") -> Field:
    return Field("numbers", required, default, lo, hi, lo_open, min_items=min_items,
                 max_items=max_items, description=description)


def table(spec: Table, *, required=False, default=MISSING) -> Field:
    return Field("table", required, default, spec=spec)


def tables(spec: Table, *, max_items=None, default=MISSING) -> Field:
    return Field("tables", False, default, spec=spec, max_items=max_items)


@dataclass(frozen=True)
class Table:
    """The keys of one table. ``strict``: unknown keys are errors (files users write);
    otherwise they are ignored (metadata a later version may extend)."""

    fields: Mapping[str, Field]
    strict: bool = True
    extra: Field | None = None  # the spec of keys not in ``fields`` (a free-form table)
    keys_: tuple[str, ...] = field(default=(), init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "keys_", tuple(self.fields))

    def read(self, data: Any, source: str, where: str = "") -> dict[str, Any]:
        def name(key):
            return f"{where}.{key}" if where else str(key)

        if not isinstance(data, Mapping):
            raise InputError(source, where or None, f"must be a table, got {shown(data)}")
        out: dict[str, Any] = {}
        for key, value in data.items():
            spec = self.fields.get(key)
            if spec is None:
                if self.extra is not None:
                    out[key] = self.extra.read(value, source, name(key))
                elif self.strict:
                    valid = ", ".join(self.keys_)
                    raise InputError(source, name(key),
                                     f"unknown key{close_match(key, self.keys_)}; valid: {valid}")
                continue
            out[key] = spec.read(value, source, name(key))
        for key, spec in self.fields.items():
            if key in out:
                continue
            if spec.required:  # (a choice lists what it may be)
                raise InputError(source, name(key), "missing value" + (
                    f"; valid: {', '.join(spec.choices)}" if spec.choices else ""))
            if spec.default is not MISSING:
                # an absent nested table is its default read like a given one: the defaults
                # of its own keys apply (a mapping without [rig] is a v-wire rig)
                out[key] = (spec.read(spec.default, source, name(key))
                            if spec.kind == "table" and isinstance(spec.default, Mapping)
                            else spec.default)
        return out
