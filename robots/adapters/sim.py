"""The simulated adapter: the digital twin. It drives any product model (``robots.models``) with
the commanded actuation and reports what a real robot would: actuator positions after a
first-order drive lag, the tip position from the model, plus optional hidden effects that the
plan did not model and measurement noise. It is also a data source for the diagnosis.

Effects compose in order, as small objects (the effect library's style): actuation effects map
the commanded values to those that reach the backbone, tip effects move the computed tip::

    SimulatedAdapter(robot, model="cc", effects=[ActuatorGain(0.9), TipLoad((0.0, -0.02, 0.0))],
                     noise_tip=1e-4, seed=1)
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from robots.adapters.base import Adapter, AdapterFault, Feedback
from robots.errors import ModelInputError


class SimEffect:
    """Hidden physics: ``actuation(u)`` maps command -> effective actuation; ``tip(p, u)`` maps
    the model tip -> measured tip. Both default to identity."""

    name = "effect"

    def actuation(self, u: np.ndarray) -> np.ndarray:
        return u

    def tip(self, p: np.ndarray, u: np.ndarray) -> np.ndarray:
        return p

    def describe(self) -> dict:
        return {"name": self.name, **{k: v for k, v in vars(self).items() if not k.startswith("_")}}


@dataclass
class ActuatorGain(SimEffect):
    """Only ``gain`` of each commanded value reaches the backbone: tendon/drive compliance, a
    stiffer or softer backbone than described (a stiffness change)."""

    gain: float = 0.9
    name = "actuator_gain"

    def actuation(self, u):
        return u * self.gain


@dataclass
class ActuatorOffset(SimEffect):
    """A calibration offset of the actuator zero (tendon zero), in actuation units."""

    offset: Sequence[float] | float = 0.0
    name = "actuator_offset"

    def actuation(self, u):
        return u + np.broadcast_to(np.asarray(self.offset, dtype=float), u.shape)


@dataclass
class TipLoad(SimEffect):
    """An unmodelled force (N, base frame) hanging on the tip. The deflection is the linear
    cantilever compliance L^3 / (3 E I) of the backbone on the lateral axes (small deflections):
    a crude but honest stand-in for models that take no loads."""

    force: Sequence[float] = (0.0, -0.01, 0.0)
    compliance: float | None = None   # m/N; from the description when None
    name = "tip_load"

    def bind(self, robot: Any) -> "TipLoad":
        if self.compliance is None:
            bb = getattr(robot, "backbone", None)
            if bb is None:
                raise ModelInputError(f"TipLoad: robot '{robot.name}' has no backbone; give compliance= in m/N")
            self.compliance = bb.length**3 / (3.0 * bb.bending_stiffness)
        return self

    def tip(self, p, u):
        f = np.asarray(self.force, dtype=float)
        return p + self.compliance * np.array([f[0], f[1], 0.0])


EFFECTS = {"actuator_gain": ActuatorGain, "actuator_offset": ActuatorOffset, "tip_load": TipLoad}


def effect_from_spec(spec: str) -> SimEffect:
    """'actuator_gain=0.8', 'tip_load=0,-0.02,0', 'actuator_offset=0.001' -> an effect."""
    name, _, value = spec.partition("=")
    if name not in EFFECTS:
        raise ModelInputError(f"sim effect {name!r}: unknown; allowed: {', '.join(EFFECTS)}")
    try:
        numbers = [float(v) for v in value.split(",")] if value else []
    except ValueError:
        raise ModelInputError(f"sim effect {spec!r}: expected numbers after '=', e.g. actuator_gain=0.8") from None
    if name == "actuator_gain":
        return ActuatorGain(numbers[0] if numbers else 0.9)
    if name == "actuator_offset":
        return ActuatorOffset(numbers if len(numbers) > 1 else (numbers[0] if numbers else 0.0))
    if numbers and len(numbers) != 3:
        raise ModelInputError(f"sim effect {spec!r}: tip_load takes fx,fy,fz in N")
    return TipLoad(tuple(numbers) if numbers else (0.0, -0.01, 0.0))


class SimulatedAdapter(Adapter):
    """Drives ``model`` (a name from ``crp models`` or a Model object) for ``robot``.

    ``lag_s``: first-order time constant of the drives (0 = ideal). ``tip_every``: compute the
    model tip every k-th read (the model can cost more than a control period); the last tip is
    reported in between. ``fail_after``: stop answering after that many setpoints (to rehearse a
    dead link). ``clock`` can be replaced for simulation faster than real time."""

    kind = "sim"
    spec = "sim"
    example = "sim"

    @classmethod
    def open(cls, arg: str, robot: Any, **options: Any) -> "SimulatedAdapter":
        return cls(robot, **options)

    @classmethod
    def add_arguments(cls, group: argparse._ArgumentGroup) -> None:
        group.add_argument("--sim-model", default="cc", help="model the sim adapter drives (default cc)")
        group.add_argument("--sim-effect", action="append", default=[], metavar="NAME=VALUES",
                           help="hidden effect of the sim adapter: actuator_gain=0.8, actuator_offset=0.001, "
                                "tip_load=0,-0.01,0")
        group.add_argument("--sim-noise-tip", type=float, default=0.0, help="sim tip measurement noise, m (1 sigma)")
        group.add_argument("--sim-tip-every", type=int, default=1,
                           help="sim: evaluate the model tip every N ticks (a Cosserat solve costs ms; default 1)")
        group.add_argument("--sim-fail-after", type=int,
                           help="sim adapter stops answering after N setpoints (rehearsal)")

    @classmethod
    def from_args(cls, arg: str, robot: Any, args: argparse.Namespace) -> "SimulatedAdapter":
        return cls(robot, model=args.sim_model, effects=[effect_from_spec(s) for s in args.sim_effect],
                   noise_tip=args.sim_noise_tip, fail_after=args.sim_fail_after, tip_every=args.sim_tip_every)

    def __init__(self, robot: Any, model: Any = "cc", *, effects: Sequence[SimEffect] = (), lag_s: float = 0.0,
                 noise_actuator: float = 0.0, noise_tip: float = 0.0, seed: int | None = None,
                 tip_every: int = 1, fail_after: int | None = None, initial=None,
                 clock: Callable[[], float] = time.monotonic, model_options: dict | None = None) -> None:
        from robots.models import get_model

        self.robot = robot
        self.model = get_model(model, robot, **(model_options or {})) if isinstance(model, str) else model
        self.actuation = self.model.actuation
        self.names = list(self.model.actuator_names())
        self.effects = [e.bind(robot) if hasattr(e, "bind") else e for e in effects]
        self.lag_s = float(lag_s)
        self.noise_actuator = float(noise_actuator)
        self.noise_tip = float(noise_tip)
        self.rng = np.random.default_rng(seed)
        self.tip_every = max(1, int(tip_every))
        self.fail_after = fail_after
        self.clock = clock
        self._initial = None if initial is None else np.asarray(initial, dtype=float)
        self._state: np.ndarray | None = None
        self._command: np.ndarray | None = None
        self._seq = -1
        self._sent = 0
        self._reads = 0
        self._last_t: float | None = None
        self._tip: np.ndarray | None = None
        self._tip_of: np.ndarray | None = None   # the effective actuation _tip was computed for
        self._connected = False
        self.stopped_at: np.ndarray | None = None

    def connect(self) -> Feedback:
        start = self._initial if self._initial is not None else self.model.rest_actuation()
        self._state = np.array(start, dtype=float).reshape(len(self.names))
        self._command = self._state.copy()
        self._last_t = self.clock()
        self._connected = True
        self._tip = self._measure_tip()
        return self._feedback()

    def _effective(self, u: np.ndarray) -> np.ndarray:
        for effect in self.effects:
            u = effect.actuation(u)
        lo, hi = self.model.actuator_bounds()
        return np.clip(u, lo, hi)

    def _measure_tip(self) -> np.ndarray:
        eff = self._effective(self._state.copy())
        if self._tip is not None and self._tip_of is not None and np.array_equal(eff, self._tip_of):
            return self._tip            # holding still: the same tip, no model evaluation
        p = np.asarray(self.model.tip(eff), dtype=float)
        for effect in self.effects:
            p = effect.tip(p, eff)
        self._tip_of = eff
        return p

    def _advance(self) -> None:
        now = self.clock()
        dt = max(0.0, now - (self._last_t if self._last_t is not None else now))
        self._last_t = now
        if self.lag_s <= 0.0:
            self._state = self._command.copy()
        else:
            self._state = self._state + (self._command - self._state) * (1.0 - math.exp(-dt / self.lag_s))

    def send(self, seq: int, setpoint: np.ndarray) -> None:
        if not self._connected:
            raise AdapterFault("sim adapter: send before connect")
        self._sent += 1
        if self.fail_after is not None and self._sent > self.fail_after:
            self._seq = -2  # the device stopped answering: no feedback for this setpoint
            return
        self._advance()
        self._command = np.asarray(setpoint, dtype=float).reshape(len(self.names)).copy()
        self._seq = seq

    def read(self) -> Feedback:
        if self._seq == -2:
            raise AdapterFault(f"sim adapter: no feedback after setpoint {self._sent - 1} (device stopped answering)")
        self._advance()
        self._reads += 1
        if self._reads % self.tip_every == 0:
            self._tip = self._measure_tip()
        return self._feedback()

    def _feedback(self) -> Feedback:
        meas = self._state.copy()
        if self.noise_actuator > 0:
            meas = meas + self.rng.normal(0.0, self.noise_actuator, meas.shape)
        tip = self._tip.copy()
        if self.noise_tip > 0:
            tip = tip + self.rng.normal(0.0, self.noise_tip, 3)
        return Feedback(t=self.clock(), seq=self._seq, actuators=meas, tip=tip,
                        info={"effects": [e.name for e in self.effects]})

    def stop(self, hold: np.ndarray) -> None:
        try:
            self._command = np.asarray(hold, dtype=float).reshape(len(self.names)).copy()
            self.stopped_at = self._command.copy()
        except Exception:  # best effort by contract
            pass

    def close(self) -> None:
        self._connected = False

    def describe(self) -> dict:
        return {**super().describe(), "model": self.model.name, "lag_s": self.lag_s,
                "noise_actuator": self.noise_actuator, "noise_tip": self.noise_tip,
                "effects": [e.describe() for e in self.effects]}
