"""Mechanics models, one per module, found by name.

``get_model("cc", robot)`` builds the constant-curvature model for a robot. A model is a
:class:`~robots.models.base.Model` subclass in a module of this folder that sets ``name`` and
``summary`` in its class body (:mod:`robots.plugins`). Listing them reads those two literals from
the source: importing every model module costs about 2 s (SciPy, CasADi) against a few ms for
reading them, so a model module is imported only when :func:`get_model` asks for it.
"""

from __future__ import annotations

import importlib
from functools import cache
from typing import Any

from robots.errors import ModelInputError
from robots.plugins import read_classes


@cache
def _declared() -> dict[str, tuple[str, str, dict[str, str]]]:
    return read_classes("robots.models", ("name", "summary"))


def model_names() -> list[str]:
    return sorted(_declared())


def model_summary(name: str) -> str:
    return _declared()[name][2]["summary"]


def model_class(name: str) -> type:
    """The class of model ``name``, its module imported now (clear error when unknown)."""
    if name not in _declared():
        raise ModelInputError(f"unknown model '{name}'; available models: {', '.join(model_names())}")
    module, cls, _ = _declared()[name]
    return getattr(importlib.import_module(module), cls)


def get_model(name: str, robot: Any, **options: Any) -> Any:
    """Build model ``name`` for ``robot``; clear error when the name is unknown or the model does
    not apply to this kind of robot."""
    cls = model_class(name)
    kinds = getattr(cls, "kinds", None)
    if kinds and robot.kind not in kinds:
        raise ModelInputError(
            f"model '{name}' applies to robots of kind {', '.join(kinds)}; "
            f"robot '{robot.name}' is of kind '{robot.kind}'")
    _check_options(name, cls, options)
    try:
        return cls(robot, **options)
    except (TypeError, ValueError) as exc:
        raise ModelInputError(f"model '{name}': model_options: {exc}") from None


_SCALARS = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,)}


def _check_options(name: str, cls: type, options: dict) -> None:
    """Each model option must be a parameter of the model's constructor, and a scalar one must
    have its declared type: a wrong type fails here with the field's name, not deep in a solve."""
    import inspect

    params = inspect.signature(cls.__init__).parameters
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    allowed = [n for n, p in params.items()
               if n not in ("self", "robot") and p.kind is not inspect.Parameter.VAR_KEYWORD]
    for key, value in options.items():
        if key not in params:
            if takes_any:
                continue
            raise ModelInputError(f"model '{name}': model_options.{key} is not an option of this model; "
                                  f"allowed: {', '.join(allowed) or 'none'}")
        annotation = params[key].annotation
        text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
        kinds = [k.strip() for k in str(text).split("|")]
        if value is None and "None" in kinds:
            continue
        accepted = tuple(t for k in kinds for t in _SCALARS.get(k, ()))
        if len(accepted) and (not isinstance(value, accepted) or (isinstance(value, bool) and bool not in accepted)):
            raise ModelInputError(f"model '{name}': model_options.{key}: got {value!r}, expected {' or '.join(kinds)}")
