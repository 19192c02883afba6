"""Pneumatic soft segment of seed 003 (STIFF-FLOP): chamber laws, the discrete variable-curvature
backbone with external loads, and contact-force estimation.

Modules: :mod:`.laws` (pressure -> stretch), :mod:`.section` (cross-section constants),
:mod:`.kernel` (the backbone as a CasADi graph, compiled when possible), :mod:`.loop` (a plain
numpy transcription: benchmark baseline and cross-check), :mod:`.model` (the :class:`Model`),
:mod:`.estimation` (force estimation and synthetic measurements).
"""

from robots.models.pneumatic.model import PneumaticModel  # noqa: F401  (registers "pneumatic")
