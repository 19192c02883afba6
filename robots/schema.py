"""Declarative validation of nested TOML tables.

A schema is a dict mapping each allowed key to a :class:`Field`, a :class:`Table` (a nested schema)
or a :class:`TableList` (an array of tables, TOML ``[[...]]``). :func:`validate` returns a new dict
with defaults filled in, or raises :class:`~robots.errors.DescriptionError` naming the file, the
dotted key path, the offending value and what would have been accepted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from robots.errors import DescriptionError

_MISSING = object()


@dataclass(frozen=True)
class Field:
    """One scalar, vector or string entry.

    ``kind`` is one of ``float``, ``int``, ``str``, ``bool``, ``"vec3"`` or ``"floats"``
    (a list of floats of any length). ``check`` is ``"positive"``, ``"nonnegative"`` or a
    ``(low, high)`` closed interval.
    """

    kind: Any
    required: bool = True
    default: Any = None
    unit: str = ""
    check: Any = None
    choices: tuple | None = None
    doc: str = ""

    def describe(self) -> str:
        """The 'allowed' clause of an error message."""
        name = {float: "a number", int: "an integer", str: "a string", bool: "true or false",
                "vec3": "a list of 3 numbers", "floats": "a list of numbers"}[self.kind]
        parts = [name]
        if self.choices:
            parts = ["one of " + ", ".join(repr(c) for c in self.choices)]
        if self.check == "positive":
            parts.append("> 0")
        elif self.check == "nonnegative":
            parts.append(">= 0")
        elif isinstance(self.check, tuple):
            parts.append(f"in [{self.check[0]}, {self.check[1]}]")
        if self.unit:
            parts.append(f"in {self.unit}")
        return " ".join(parts)


@dataclass(frozen=True)
class Table:
    schema: dict
    required: bool = True
    doc: str = ""


@dataclass(frozen=True)
class TableList:
    schema: dict
    required: bool = False
    min_items: int = 0
    doc: str = ""


@dataclass
class Context:
    """Where we are: the file and the dotted path, for messages."""

    source: str
    path: list[str] = field(default_factory=list)

    def key(self, name: str) -> str:
        return ".".join(self.path + [name]) if name else ".".join(self.path)

    def fail(self, name: str, message: str) -> DescriptionError:
        return DescriptionError(f"{self.source}: key '{self.key(name)}': {message}")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_value(ctx: Context, name: str, spec: Field, value: Any) -> Any:
    allowed = spec.describe()
    if spec.kind is float:
        if not _is_number(value):
            raise ctx.fail(name, f"got {value!r}, expected {allowed}")
        value = float(value)
        if not math.isfinite(value):
            raise ctx.fail(name, f"got {value!r}, expected a finite number")
    elif spec.kind is int:
        if not isinstance(value, int) or isinstance(value, bool):
            raise ctx.fail(name, f"got {value!r}, expected {allowed}")
    elif spec.kind is str:
        if not isinstance(value, str):
            raise ctx.fail(name, f"got {value!r}, expected {allowed}")
    elif spec.kind is bool:
        if not isinstance(value, bool):
            raise ctx.fail(name, f"got {value!r}, expected {allowed}")
    elif spec.kind in ("vec3", "floats"):
        ok = isinstance(value, list) and all(_is_number(v) and math.isfinite(v) for v in value)
        if not ok or (spec.kind == "vec3" and len(value) != 3):
            raise ctx.fail(name, f"got {value!r}, expected {allowed}")
        value = [float(v) for v in value]
    if spec.choices and value not in spec.choices:
        raise ctx.fail(name, f"got {value!r}, expected {allowed}")
    numbers = value if isinstance(value, list) else [value]
    for number in numbers if _is_number(numbers[0] if numbers else None) else []:
        if spec.check == "positive" and not number > 0:
            raise ctx.fail(name, f"got {number!r}, expected {allowed}")
        if spec.check == "nonnegative" and not number >= 0:
            raise ctx.fail(name, f"got {number!r}, expected {allowed}")
        if isinstance(spec.check, tuple) and not spec.check[0] <= number <= spec.check[1]:
            raise ctx.fail(name, f"got {number!r}, expected {allowed}")
    return value


def validate(data: Any, schema: dict, ctx: Context) -> dict:
    """Validate ``data`` against ``schema``; return a copy with defaults filled in."""
    if not isinstance(data, dict):
        raise ctx.fail("", f"expected a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise ctx.fail(unknown[0], "unknown key; allowed keys here: " + ", ".join(sorted(schema)))
    out: dict = {}
    for name, spec in schema.items():
        value = data.get(name, _MISSING)
        if isinstance(spec, Field):
            if value is _MISSING:
                if spec.required:
                    raise ctx.fail(name, f"missing; expected {spec.describe()}")
                out[name] = spec.default
            else:
                out[name] = _check_value(ctx, name, spec, value)
        elif isinstance(spec, Table):
            if value is _MISSING:
                if spec.required:
                    raise ctx.fail(name, "missing table")
                value = {}
            out[name] = validate(value, spec.schema, Context(ctx.source, ctx.path + [name]))
        elif isinstance(spec, TableList):
            if value is _MISSING:
                if spec.required:
                    raise ctx.fail(name, f"missing; expected at least {max(1, spec.min_items)} "
                                         f"[[{ctx.key(name)}]] block(s)")
                value = []
            if not isinstance(value, list):
                raise ctx.fail(name, "expected an array of tables ([[...]] blocks)")
            if len(value) < spec.min_items:
                raise ctx.fail(name, f"got {len(value)} block(s), expected at least {spec.min_items}")
            out[name] = [
                validate(item, spec.schema, Context(ctx.source, ctx.path + [f"{name}[{i}]"]))
                for i, item in enumerate(value)
            ]
        else:  # pragma: no cover - schema authoring error
            raise TypeError(f"bad schema entry for {name}: {spec!r}")
    return out


def require(condition: bool, ctx: Context, name: str, message: str) -> None:
    """Cross-field check helper: raise a located error unless ``condition`` holds."""
    if not condition:
        raise ctx.fail(name, message)


Check = Callable[[dict, Context], None]
