"""Hardware adapters: one interface (:class:`~robots.adapters.base.Adapter`: connect, send a
setpoint, read feedback, stop), a simulated adapter that drives any product model with optional
hidden effects and noise (the digital twin), a serial adapter speaking the line protocol of
docs/service.md to a microcontroller and a Dynamixel servo adapter.

An adapter is an ``Adapter`` subclass in a module of this folder that sets ``kind`` in its class
body (found by :mod:`robots.plugins`; the emulators ``fake_device.py`` and
``dynamixel_emulator.py`` declare none) and declares how ``crp execute`` reaches it:

* ``spec``: its ``--adapter`` form, ``sim`` or ``serial:PORT``, and ``example``, one such spec;
* ``open(arg, robot, **options)``: build it (``arg``: the text after the colon, ``""`` if none);
* ``add_arguments(group)`` / ``from_args(arg, robot, args)``: its own ``crp execute`` options.

``open_adapter("sim", robot)`` or ``open_adapter("serial:/dev/ttyACM0", robot)`` builds one;
``adapter_from_args(spec, robot, args)`` builds one from ``crp execute``'s parsed flags.
"""

from __future__ import annotations

import argparse
from functools import cache
from typing import Any

from robots.adapters.base import Adapter, AdapterFault, Feedback
from robots.errors import ModelInputError
from robots.plugins import classes, discover

__all__ = ["Adapter", "AdapterFault", "Feedback", "adapter_classes", "adapter_from_args", "open_adapter"]


@cache
def adapter_classes() -> dict[str, type[Adapter]]:
    """Every adapter class by ``kind``, ordered by name."""
    return discover("robots.adapters", classes(Adapter, "kind"))


def _resolve(spec: str) -> tuple[type[Adapter], str]:
    """``serial:/dev/ttyACM0`` -> (SerialAdapter, "/dev/ttyACM0"); one-line error when the kind is
    unknown or its port is missing."""
    kind, _, arg = spec.partition(":")
    adapters = adapter_classes()
    if kind not in adapters:
        allowed = ", ".join(cls.spec for cls in adapters.values())
        raise ModelInputError(f"adapter {spec!r}: unknown; allowed: {allowed}")
    cls = adapters[kind]
    if ":" in cls.spec and not arg:
        raise ModelInputError(f"adapter '{kind}': give the port, e.g. {cls.example}")
    return cls, arg


def open_adapter(spec: str, robot: Any, **options: Any) -> Adapter:
    """``sim`` -> SimulatedAdapter; ``serial:PORT`` -> SerialAdapter; ``dynamixel:PORT`` ->
    DynamixelAdapter (servo ids and drum from the robot's description); none connected yet."""
    cls, arg = _resolve(spec)
    return cls.open(arg, robot, **options)


def adapter_from_args(spec: str, robot: Any, args: argparse.Namespace) -> Adapter:
    """The adapter ``--adapter spec`` names, built from its own ``crp execute`` options."""
    cls, arg = _resolve(spec)
    return cls.from_args(arg, robot, args)
