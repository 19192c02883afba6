"""Errors raised while reading robot descriptions and building models.

Every message names the file, the key and what is allowed, so a robot engineer can fix the
input without reading code.
"""


class DescriptionError(ValueError):
    """A robot description (TOML) is malformed: wrong key, wrong type, value out of range."""


class ModelInputError(ValueError):
    """A model was called with an actuation or load it cannot accept (count, range, NaN)."""
