"""Plugin discovery, written once: a module in a registry's folder is the registration.

Every registry (robot kinds, models, effects, adapters, ``crp`` commands, validation suites,
benchmarks) finds its plugins with :func:`discover`: import each module directly in the
registry's package and keep what it declares. A plugin declares itself once, where it is
defined, in a name the registry knows:

* a plugin *module* binds a module-level constant (``KIND``, ``SUITE``, ``BENCH``; a command
  module its ``register`` function): :func:`constant`;
* a plugin *class* sets a class attribute naming it (``name`` on an ``Effect``, ``Model`` or
  ``Adapter`` subclass): :func:`classes`.

A module that declares nothing is a helper (``common.py``, ``base.py``, ``fake_device.py``) and is
skipped. Models are listed without importing them (their numerical libraries take seconds to
import): :func:`read_classes` reads the same declaration from the source with :mod:`ast`.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
from collections.abc import Callable, Iterable
from pathlib import Path
from types import ModuleType
from typing import Any

Declares = Callable[[ModuleType], Iterable[tuple[str, Any]]]


def module_names(package: str) -> list[str]:
    """Dotted names of the modules and sub-packages directly in ``package``, sorted."""
    pkg = importlib.import_module(package)
    return [f"{package}.{info.name}" for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name)]


def discover(package: str, declares: Declares) -> dict[str, Any]:
    """``{name: plugin}`` over every module of ``package`` (imported here), from what
    ``declares(module)`` yields; a name declared twice is a bug in the folder, not a choice."""
    found: dict[str, Any] = {}
    where: dict[str, str] = {}
    for dotted in module_names(package):
        module = importlib.import_module(dotted)
        for name, plugin in declares(module):
            if name in found:
                raise ValueError(f"{package}: plugin {name!r} declared by both {where[name]} and {dotted}")
            found[name] = plugin
            where[name] = dotted
    return found


def constant(attr: str, key: Callable[[ModuleType, Any], str] | None = None) -> Declares:
    """A module declares a plugin by binding ``attr``: the plugin is the module, named by the
    constant's value (``SUITE = "prbm"``) or by ``key(module, value)``."""

    def declares(module: ModuleType) -> Iterable[tuple[str, Any]]:
        if hasattr(module, attr):
            value = getattr(module, attr)
            yield (key(module, value) if key else value), module

    return declares


def classes(base: type, attr: str = "name") -> Declares:
    """A class declares a plugin by subclassing ``base`` and setting ``attr`` in its own body;
    classes a module only imports, and intermediate bases without ``attr``, are not plugins."""

    def declares(module: ModuleType) -> Iterable[tuple[str, Any]]:
        for value in vars(module).values():
            if (isinstance(value, type) and issubclass(value, base) and value is not base
                    and value.__module__ == module.__name__ and attr in vars(value)):
                yield getattr(value, attr), value

    return declares


def read_classes(package: str, attrs: tuple[str, ...]) -> dict[str, tuple[str, str, dict[str, str]]]:
    """The plugin classes of ``package`` read from source, nothing imported: ``{name: (module,
    class name, {attr: literal})}`` for each class whose body assigns string literals to all of
    ``attrs`` (the first is the name). A sub-package is searched through all its modules."""
    root = Path(importlib.import_module(package).__path__[0])
    found: dict[str, tuple[str, str, dict[str, str]]] = {}
    for dotted in module_names(package):
        path = root / dotted.rsplit(".", 1)[1]
        files = sorted(path.rglob("*.py")) if path.is_dir() else [path.with_suffix(".py")]
        for file in files:
            parts = file.relative_to(root).with_suffix("").parts
            module = ".".join((package, *(parts[:-1] if parts[-1] == "__init__" else parts)))
            text = file.read_text()
            if not all(f"{a} = " in text for a in attrs):
                continue  # cannot declare: not worth parsing (the model sources are long)
            for node in ast.parse(text, str(file)).body:
                if isinstance(node, ast.ClassDef):
                    literals = _string_assignments(node)
                    if all(a in literals for a in attrs):
                        name = literals[attrs[0]]
                        if name in found:
                            raise ValueError(f"{package}: plugin {name!r} declared by both {found[name][0]} "
                                             f"and {module}")
                        found[name] = (module, node.name, {a: literals[a] for a in attrs})
    return found


def _string_assignments(node: ast.ClassDef) -> dict[str, str]:
    out = {}
    for stmt in node.body:
        if (isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name)
                and isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str)):
            out[stmt.targets[0].id] = stmt.value.value
    return out
