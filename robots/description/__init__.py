"""Robot descriptions: one TOML file per robot, validated on load.

Each ``kind`` (``tendon-rod``, ``pneumatic``, ``sshape-prbm``, ``subsegment``) is a module of this
folder that declares ``KIND = KindSpec(kind, schema, build, summary)`` (found by
:mod:`robots.plugins`); :func:`load_robot` dispatches on the ``kind`` key. Built-in robots live in
``robots/descriptions/*.toml`` and are addressed by their file stem.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Callable

from robots.errors import DescriptionError
from robots.plugins import constant, discover
from robots.schema import Context, validate

BUILTIN_DIR = Path(__file__).resolve().parent.parent / "descriptions"


@dataclass(frozen=True)
class KindSpec:
    """How to read one kind of robot: its schema and the builder that turns a validated dict into
    the kind's dataclass."""

    kind: str
    schema: dict
    build: Callable[[dict, Context], Any]
    summary: str


@cache
def _kinds() -> dict[str, KindSpec]:
    # Found on first use, not on import: each kind module imports this package's helpers.
    modules = discover("robots.description", constant("KIND", key=lambda _, spec: spec.kind))
    return {kind: module.KIND for kind, module in modules.items()}


def kinds() -> list[str]:
    return sorted(_kinds())


def builtin_names() -> list[str]:
    """Names of the robots shipped with the package."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def resolve(name_or_path: str | Path) -> Path:
    """A built-in name or a path to a TOML file -> the file path (clear error if neither)."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        if not candidate.is_file():
            raise DescriptionError(f"{candidate}: no such robot description file")
        return candidate
    builtin = BUILTIN_DIR / f"{name_or_path}.toml"
    if builtin.is_file():
        return builtin
    raise DescriptionError(
        f"unknown robot '{name_or_path}'; built-in robots: {', '.join(builtin_names())} "
        "(or give a path to a .toml description)"
    )


def parse_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise DescriptionError(f"{path}: TOML syntax error: {exc}") from None
    except OSError as exc:
        raise DescriptionError(f"{path}: cannot read: {exc.strerror}") from None


def load_dict(data: dict, source: str = "<dict>") -> Any:
    """Validate and build a robot from an already-parsed description table."""
    ctx = Context(source)
    kind = data.get("kind")
    if kind is None:
        raise ctx.fail("kind", "missing; expected one of " + ", ".join(kinds()))
    if kind not in _kinds():
        raise ctx.fail("kind", f"got {kind!r}, expected one of " + ", ".join(kinds()))
    spec = _kinds()[kind]
    clean = validate(data, spec.schema, ctx)
    return spec.build(clean, ctx)


def load_robot(name_or_path: str | Path) -> Any:
    """Load a built-in robot by name, or a description file by path."""
    path = resolve(name_or_path)
    return load_dict(parse_toml(path), source=str(path))
