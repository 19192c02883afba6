"""Effect library: unmodelled physics a mechanics model can be given or not, one effect per module.

``get_effect("tendon_friction")`` builds one; :data:`EFFECTS` lists them by name. An effect is an
:class:`~robots.effects.base.Effect` subclass in a module of this folder that sets ``name`` in its
class body (found by :mod:`robots.plugins`). Each declares its 1-3 parameters (nominal value =
switched off, bounds, unit), the ports through which it acts and its ``rank``: :data:`EFFECTS` is
in rank order, the order in which the sim-to-real diagnosis adds them to a calibrated model one at
a time (keeping those the data support) and breaks ties.
"""

from __future__ import annotations

from robots.effects.base import Effect, ModelState, SampleContext, low_pass, motion_direction, play  # noqa: F401
from robots.errors import ModelInputError
from robots.plugins import classes, discover

EFFECTS: dict[str, type[Effect]] = dict(sorted(discover("robots.effects", classes(Effect)).items(),
                                               key=lambda item: item[1].rank))


def effect_names() -> list[str]:
    return list(EFFECTS)


def get_effect(name: str) -> Effect:
    if name not in EFFECTS:
        raise ModelInputError(f"unknown effect {name!r}; effects: {', '.join(EFFECTS)}")
    return EFFECTS[name]()
