"""The ``crp`` command line. Each subcommand is one module in :mod:`planner.cli.commands` with a
``register(subparsers, common)`` function; :mod:`planner.cli.main` discovers them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class Output:
    """What a command returns: ``data`` is printed as the single JSON object under ``--json``;
    ``text`` is what a human sees otherwise."""

    data: dict[str, Any]
    text: str = ""
    exit_code: int = 0
    extra: dict = field(default_factory=dict)


def parse_floats(text: str, what: str) -> list[float]:
    """'1,2.5,3' -> [1.0, 2.5, 3.0] with an error naming the argument."""
    from planner.errors import RequestError

    try:
        values = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise RequestError(f"{what}: got {text!r}, expected comma-separated numbers like 1.0,2.0") from None
    return values


def require_model(robot, model: str, what: str, option: str = "--robot") -> None:
    """Refuse a robot the command's model does not apply to (its kind is not one of the model's)."""
    from planner.errors import RequestError
    from robots.models import model_class

    cls = model_class(model)
    if not cls.applies_to(robot):
        raise RequestError(f"{option} {robot.name}: {what} needs a robot of kind {', '.join(cls.kinds)} "
                           f"(model '{model}'), this one is '{robot.kind}'")
