"""The one interface every hardware adapter implements: connect, send a setpoint, read feedback,
stop. The executor only talks to this interface, so the digital twin and a real robot are one
command-line flag apart.

Values are SI in the adapter's ``actuation`` unit (tendon displacement in m, positive =
shortened; or tension in N), one per actuator in ``names`` order.
"""

from __future__ import annotations

import argparse
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class AdapterFault(RuntimeError):
    """The hardware (or its link) cannot be trusted any more: no answer in time, a fault report,
    a malformed reply. The executor reacts with a safe stop; the message says what and where."""


@dataclass
class Feedback:
    """One sample read back from the robot.

    ``actuators`` are measured actuator values (same unit as the setpoints); ``tip`` is the
    measured tip position (m, base frame) when the robot has a tip sensor (tracker, camera),
    else None; ``tensions`` are measured tendon tensions (N) where load cells exist."""

    t: float                                  # adapter clock, s (monotonic)
    seq: int                                  # setpoint this sample answers (-1 before any)
    actuators: np.ndarray
    tip: np.ndarray | None = None
    tensions: np.ndarray | None = None
    info: dict = field(default_factory=dict)


class Adapter(ABC):
    """Subclasses set ``actuation`` and ``names`` in :meth:`connect` at the latest.

    A registered adapter (robots/adapters/__init__.py finds it) sets ``kind``, ``spec`` (its
    ``--adapter`` form, ``name:PORT`` for one on a port) and ``example``, and may add its own
    ``crp execute`` flags (:meth:`add_arguments`, read back in :meth:`from_args`)."""

    actuation: str = ""
    names: list[str] = []
    kind: str = ""
    spec: str = ""
    example: str = ""

    @classmethod
    def open(cls, arg: str, robot: Any, **options: Any) -> "Adapter":
        """The adapter for ``robot`` on port ``arg`` (not connected yet)."""
        return cls(arg, robot, **options)

    @classmethod
    def add_arguments(cls, group: argparse._ArgumentGroup) -> None:
        """Add this adapter's own ``crp execute`` flags (prefixed with its kind) to ``group``."""

    @classmethod
    def from_args(cls, arg: str, robot: Any, args: argparse.Namespace) -> "Adapter":
        """The adapter from ``--adapter``'s argument and the parsed ``crp execute`` flags."""
        return cls.open(arg, robot)

    @abstractmethod
    def connect(self) -> Feedback:
        """Open the link, check the robot is the one described, return its current state."""

    @abstractmethod
    def send(self, seq: int, setpoint: np.ndarray) -> None:
        """Command setpoint number ``seq`` (the executor numbers them 0, 1, 2, ...)."""

    @abstractmethod
    def read(self) -> Feedback:
        """Feedback answering the last setpoint; raises AdapterFault when none comes in time."""

    @abstractmethod
    def stop(self, hold: np.ndarray) -> None:
        """Hold ``hold`` and stop moving. Best effort: must not raise (the link may be dead)."""

    def close(self) -> None:
        """Release the link (idempotent)."""

    def describe(self) -> dict:
        return {"kind": self.kind, "actuation": self.actuation, "names": list(self.names)}
