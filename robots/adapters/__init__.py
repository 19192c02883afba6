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


def open_adapter(spec: str, robot: Any, **options: Any) -> Adapter:
    """``sim`` -> SimulatedAdapter; ``serial:PORT`` -> SerialAdapter; ``dynamixel:PORT`` ->
    DynamixelAdapter (servo ids and drum from the robot's description); none connected yet."""
    kind, _, arg = spec.partition(":")
    if kind == "sim":
        from robots.adapters.sim import SimulatedAdapter

        return SimulatedAdapter(robot, **options)
    if kind == "serial":
        if not arg:
            raise ModelInputError("adapter 'serial': give the port, e.g. serial:/dev/ttyACM0")
        from robots.adapters.serial import SerialAdapter

        allowed = {"baud", "timeout_s", "actuation"}
        return SerialAdapter(arg, robot, **{k: v for k, v in options.items() if k in allowed})
    if kind == "dynamixel":
        if not arg:
            raise ModelInputError("adapter 'dynamixel': give the port, e.g. dynamixel:/dev/ttyUSB0")
        from robots.adapters.dynamixel import DynamixelAdapter

        allowed = {"baud", "timeout_s", "control"}
        return DynamixelAdapter(arg, robot, **{k: v for k, v in options.items() if k in allowed})
    raise ModelInputError(f"adapter {spec!r}: unknown; allowed: sim, serial:PORT, dynamixel:PORT")
