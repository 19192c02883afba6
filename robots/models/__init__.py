"""Mechanics models, one per module, found by name.

``get_model("cc", robot)`` builds the constant-curvature model for a robot. Each model module
registers itself with :func:`register_model`; the registry imports them lazily so that a model
with heavy set-up (CasADi functions) costs nothing until it is asked for.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

from robots.errors import ModelInputError

# model name -> (module, one-line summary). Modules register their class on import.
_MODULES: dict[str, tuple[str, str]] = {
    "cc": ("robots.models.constant_curvature", "constant-curvature kinematics (Webster & Jones)"),
    "ec": ("robots.models.ec", "elasticity-compensation model for compressible backbones (seed 000)"),
    "pneumatic": ("robots.models.pneumatic", "pneumatic soft segment: chamber laws + discrete VC backbone with loads (seed 003)"),
    "pcc-statics": ("robots.models.pcc_statics", "piecewise-constant-curvature statics, displacement actuation "
                                                 "with tendon compliance, slack and gravity"),
    "cosserat": ("robots.models.cosserat", "Cosserat rod with Rucker-Webster tendon coupling (collocation + Newton)"),
    "prbm": ("robots.models.prbm", "n-link pseudo-rigid-body TDCR (Rao et al. 2021, 3R PRB per subsegment)"),
    "sshape-prbm": ("robots.models.sshape_prbm", "S-shaped printed backbone PRB model with identified pivot stiffness (seed 002)"),
    "subsegment": ("robots.models.subsegment", "TDQCR subsegment statics: universal joints, coil springs, gravity, capstan friction (seed 004)"),
}
_CLASSES: dict[str, Callable[..., Any]] = {}


def register_model(name: str, module: str | None = None, summary: str = "") -> Callable:
    """Class decorator: make a model available under ``name``."""

    def wrap(cls: Callable) -> Callable:
        _CLASSES[name] = cls
        if name not in _MODULES:
            _MODULES[name] = (module or cls.__module__, summary or (cls.__doc__ or "").strip().split("\n")[0])
        return cls

    return wrap


def declare_model(name: str, module: str, summary: str) -> None:
    """Tell the registry where a model lives without importing it (for lazy loading)."""
    _MODULES[name] = (module, summary)


def model_names() -> list[str]:
    return sorted(_MODULES)


def model_summary(name: str) -> str:
    return _MODULES[name][1]


def get_model(name: str, robot: Any, **options: Any) -> Any:
    """Build model ``name`` for ``robot``; clear error when the name is unknown or the model does
    not apply to this kind of robot."""
    if name not in _MODULES:
        raise ModelInputError(f"unknown model '{name}'; available models: {', '.join(model_names())}")
    if name not in _CLASSES:
        importlib.import_module(_MODULES[name][0])
    cls = _CLASSES[name]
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
    allowed = [n for n, p in params.items() if n not in ("self", "robot") and p.kind is not inspect.Parameter.VAR_KEYWORD]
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
