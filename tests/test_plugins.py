"""The one plugin pattern (robots.plugins): every registry finds exactly the plugin modules of its
folder, a module dropped into a package is found with nothing else edited, a name declared twice
is refused, and the effects keep the order the diagnosis screens them in."""

from __future__ import annotations

import importlib
import pkgutil
import sys

import pytest

from planner.bench import bench_names, get_bench
from planner.cli.main import command_modules
from planner.validation import get_suite, suite_names
from robots.adapters import adapter_classes
from robots.description import kinds
from robots.effects import EFFECTS
from robots.models import model_class, model_names
from robots.plugins import classes, constant, discover, read_classes

# Modules of each folder that declare nothing (helpers); any other module must be a plugin.
REGISTRIES = {
    "robots.description": {"common"},
    "robots.models": {"base", "chain", "cosserat_batch", "cosserat_dynamics", "cosserat_equations", "loads", "so3"},
    "robots.effects": {"base"},
    "robots.adapters": {"base", "fake_device", "dynamixel_emulator"},
    "planner.cli.commands": set(),
    "planner.validation.suites": set(),
    "planner.bench.benches": set(),
}


def folder(package: str) -> set[str]:
    return {info.name for info in pkgutil.iter_modules(importlib.import_module(package).__path__)}


def top(module_name: str, package: str) -> str:
    """The folder entry a plugin lives in (``robots.models.pneumatic.model`` -> ``pneumatic``)."""
    return module_name[len(package) + 1:].split(".")[0]


def found_in(package: str) -> list[str]:
    """The folder entries of ``package`` that its registry found a plugin in (with repeats)."""
    if package == "robots.description":
        from robots.description import _kinds

        plugins = [spec.build.__module__ for spec in _kinds().values()]
    elif package == "robots.models":
        plugins = [model_class(name).__module__ for name in model_names()]
    elif package == "robots.effects":
        plugins = [cls.__module__ for cls in EFFECTS.values()]
    elif package == "robots.adapters":
        plugins = [cls.__module__ for cls in adapter_classes().values()]
    elif package == "planner.cli.commands":
        plugins = [module.__name__ for module in command_modules().values()]
    elif package == "planner.validation.suites":
        plugins = [get_suite(name).__name__ for name in suite_names()]
    else:
        plugins = [get_bench(name).__name__ for name in bench_names()]
    return [top(p, package) for p in plugins]


@pytest.mark.parametrize("package", sorted(REGISTRIES))
def test_each_registry_finds_exactly_the_plugin_modules_of_its_folder(package):
    found = found_in(package)
    assert len(found) == len(set(found)), f"{package}: one module declares two plugins: {found}"
    assert set(found) == folder(package) - REGISTRIES[package]


def test_models_are_listed_without_importing_them():
    declared = read_classes("robots.models", ("name", "summary"))
    assert sorted(declared) == model_names()
    for name, (module, cls, literals) in declared.items():
        model = model_class(name)
        assert (model.__module__, model.__name__) == (module, cls)
        assert (model.name, model.summary) == (name, literals["summary"])


def test_kinds_are_named_as_declared():
    assert kinds() == ["pneumatic", "sshape-prbm", "subsegment", "tendon-rod"]


def test_adapters_declare_their_spec_and_options():
    for kind, cls in adapter_classes().items():
        assert cls.spec.split(":")[0] == kind and cls.example.startswith(kind)
        assert callable(cls.open) and callable(cls.add_arguments) and callable(cls.from_args)


def test_effect_order_is_the_screening_order():
    assert list(EFFECTS) == ["gravity", "tendon_friction", "tendon_elasticity", "axial_compression", "backlash",
                             "creep", "drive_damping", "calibration_offset", "hyperelastic"]
    assert len({cls.rank for cls in EFFECTS.values()}) == len(EFFECTS)


@pytest.fixture
def package(tmp_path, monkeypatch):
    """A fresh package ``crp_plugins_probe`` on sys.path; returns a function that adds a module."""
    root = tmp_path / "crp_plugins_probe"
    root.mkdir()
    (root / "__init__.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield lambda name, text: (root / f"{name}.py").write_text(text)
    for name in [m for m in sys.modules if m.split(".")[0] == "crp_plugins_probe"]:
        del sys.modules[name]


def test_a_module_dropped_into_a_package_is_found(package):
    package("alpha", 'SUITE = "alpha"\n')
    package("helper", "X = 1\n")
    package("widgets", 'class Base:\n    pass\n\n\nclass Gear(Base):\n    name = "gear"\n    summary = "a gear"\n')
    suites = discover("crp_plugins_probe", constant("SUITE"))
    assert list(suites) == ["alpha"] and suites["alpha"].__name__ == "crp_plugins_probe.alpha"
    package("beta", 'SUITE = "beta"\n')
    assert list(discover("crp_plugins_probe", constant("SUITE"))) == ["alpha", "beta"]
    base = importlib.import_module("crp_plugins_probe.widgets").Base
    assert list(discover("crp_plugins_probe", classes(base))) == ["gear"]
    assert read_classes("crp_plugins_probe", ("name", "summary")) == {
        "gear": ("crp_plugins_probe.widgets", "Gear", {"name": "gear", "summary": "a gear"})}


def test_a_name_declared_twice_is_refused(package):
    package("one", 'SUITE = "same"\n')
    package("two", 'SUITE = "same"\n')
    with pytest.raises(ValueError, match="'same' declared by both crp_plugins_probe.one and crp_plugins_probe.two"):
        discover("crp_plugins_probe", constant("SUITE"))
    package("three", 'class A:\n    name = "x"\n    summary = "s"\n\n\nclass B:\n    name = "x"\n    summary = "t"\n')
    with pytest.raises(ValueError, match="'x' declared by both"):
        read_classes("crp_plugins_probe", ("name", "summary"))
