"""Hardware adapters: one interface (:class:`~robots.adapters.base.Adapter`: connect, send a
setpoint, read feedback, stop), a simulated adapter that drives any product model with optional
hidden effects and noise (the digital twin) and a serial adapter speaking the line protocol of
docs/service.md to a microcontroller.

``open_adapter("sim", robot)`` or ``open_adapter("serial:/dev/ttyACM0", robot)`` builds one from
the executor's ``--adapter`` flag.
"""

from __future__ import annotations

from typing import Any

from robots.adapters.base import Adapter, AdapterFault, Feedback
from robots.errors import ModelInputError

__all__ = ["Adapter", "AdapterFault", "Feedback", "open_adapter"]


# Adapters on a port: kind -> (module, class, options it takes, example port). A new one is a
# module in this folder and a line here (as models are in robots/models/__init__.py).
PORT_ADAPTERS: dict[str, tuple[str, str, frozenset, str]] = {
    "serial": ("robots.adapters.serial", "SerialAdapter", frozenset({"baud", "timeout_s", "actuation"}), "/dev/ttyACM0"),
    "dynamixel": ("robots.adapters.dynamixel", "DynamixelAdapter", frozenset({"baud", "timeout_s", "control"}),
                  "/dev/ttyUSB0"),
}


def open_adapter(spec: str, robot: Any, **options: Any) -> Adapter:
    """``sim`` -> SimulatedAdapter; ``serial:PORT`` -> SerialAdapter; ``dynamixel:PORT`` ->
    DynamixelAdapter (servo ids and drum from the robot's description); none connected yet."""
    kind, _, arg = spec.partition(":")
    if kind == "sim":
        from robots.adapters.sim import SimulatedAdapter

        return SimulatedAdapter(robot, **options)
    if kind in PORT_ADAPTERS:
        module, cls, allowed, example = PORT_ADAPTERS[kind]
        if not arg:
            raise ModelInputError(f"adapter '{kind}': give the port, e.g. {kind}:{example}")
        import importlib

        adapter = getattr(importlib.import_module(module), cls)
        return adapter(arg, robot, **{k: v for k, v in options.items() if k in allowed})
    allowed_kinds = ", ".join(["sim"] + [f"{k}:PORT" for k in PORT_ADAPTERS])
    raise ModelInputError(f"adapter {spec!r}: unknown; allowed: {allowed_kinds}")
