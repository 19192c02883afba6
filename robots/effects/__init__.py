"""Effect library: unmodelled physics a mechanics model can be given or not, one effect per module.

``get_effect("tendon_friction")`` builds one; :data:`EFFECTS` lists them by name. Each declares its
1-3 parameters (nominal value = switched off, bounds, unit) and the ports through which it acts
(:mod:`robots.effects.base`). The sim-to-real diagnosis adds them to a calibrated model one at a
time and keeps those the data support.
"""

from __future__ import annotations

from robots.effects.axial_compression import AxialCompression
from robots.effects.backlash import Backlash
from robots.effects.base import Effect, ModelState, SampleContext, low_pass, motion_direction, play  # noqa: F401
from robots.effects.calibration_offset import CalibrationOffset
from robots.effects.creep import Creep
from robots.effects.gravity import Gravity
from robots.effects.hyperelastic import Hyperelastic
from robots.effects.tendon_elasticity import TendonElasticity
from robots.effects.tendon_friction import TendonFriction
from robots.errors import ModelInputError

EFFECTS: dict[str, type[Effect]] = {cls.name: cls for cls in (
    Gravity, TendonFriction, TendonElasticity, AxialCompression, Backlash, Creep, CalibrationOffset, Hyperelastic)}


def effect_names() -> list[str]:
    return list(EFFECTS)


def get_effect(name: str) -> Effect:
    if name not in EFFECTS:
        raise ModelInputError(f"unknown effect {name!r}; effects: {', '.join(EFFECTS)}")
    return EFFECTS[name]()
