"""Input effects in a calibration: drive play (backlash) or creep between the command and the
mechanics, fitted with the model on the train trials.

A static model maps each command to one shape, so it cannot reproduce the loading/unloading gap
at matched commands that tendon robots show. An *input-port* effect of the effect library
(:mod:`robots.effects`) maps the command sequence of a whole trial, in time order, to the actuation
the mechanics feels (a play operator, a lag), which gives the calibrated model a memory. Only
effects that need nothing from the model's last solve are accepted here (``backlash``, ``creep``);
the load-dependent ones (``tendon_friction``) are the diagnosis's (``crp diagnose``).

The effect's parameters join the least squares. Their Jacobian is chained through the model's
sensitivity to the actuation: for displacement models with per-tendon ``zero_offset`` (the command
enters as ``q + z``), d marker / d q = d marker / d z, so no extra model solve is needed.
"""

from __future__ import annotations

import numpy as np

from planner.datasets.format import Dataset
from planner.errors import RequestError
from planner.fitting.context import sample_context, trial_blocks
from solvers.identification import Parameter


class InputEffects:
    """A chain of stateless input-port effects with their fitted parameters."""

    def __init__(self, names: list[str], actuation: str) -> None:
        from robots.effects import get_effect

        self.effects = []
        for name in names:
            try:
                effect = get_effect(name)
            except Exception as exc:
                raise RequestError(f"--effect: {exc}") from None
            if not effect.has_input() or effect.uses_state or effect.model_roles or effect.has_output():
                raise RequestError(f"--effect {name}: calibration takes effects that only map the command sequence "
                                   f"and need no model state (backlash, creep); '{name}' belongs to crp diagnose")
            if actuation not in effect.actuations:
                raise RequestError(f"--effect {name}: does not apply under {actuation} actuation "
                                   f"(only {', '.join(effect.actuations)})")
            self.effects.append(effect)
        self.effects.sort(key=lambda e: e.order)
        self.actuation = actuation
        self.specs: dict[str, dict] = {}

    def __bool__(self) -> bool:
        return bool(self.effects)

    @staticmethod
    def table(values: dict) -> dict:
        """``{"<effect>.<k>": v}`` -> ``{effect: {k: v}}`` (how reports and the sidecar show them)."""
        out: dict = {}
        for key, v in values.items():
            effect, name = key.split(".", 1)
            out.setdefault(effect, {})[name] = float(v)
        return out

    @classmethod
    def from_table(cls, table: dict, actuation: str) -> tuple["InputEffects | None", dict]:
        """The chain and its values back from a :meth:`table` (a calibration sidecar); the bounds
        are not needed to predict, so the specs only name the parameters."""
        if not table:
            return None, {}
        inputs = cls(list(table), actuation)
        for e in inputs.effects:
            inputs.specs[e.name] = {k: None for k in table[e.name]}
        return inputs, {f"{e}.{k}": float(v) for e, kv in table.items() for k, v in kv.items()}

    def context(self, ds: Dataset, robot):
        """The effect library's sample context of ``ds`` (rows must be grouped by trial, in time order)."""
        if not np.array_equal(ds.trial_order(), np.arange(len(ds))):
            raise RequestError("internal: input effects need the rows grouped by trial (Dataset.trial_order)")
        return sample_context(trial_blocks(ds)[0], robot, self.actuation)

    def parameters(self, ctx) -> list[Parameter]:
        """Least-squares parameters ``<effect>.<name>``; bounds from the train context, start
        values where each effect says a calibration should start (:meth:`Effect.calibration_start`)."""
        out = []
        for e in self.effects:
            self.specs[e.name] = e.parameters(ctx)
            for k, spec in self.specs[e.name].items():
                out.append(Parameter(f"{e.name}.{k}", e.calibration_start(k, spec), spec.lower, spec.upper, 1,
                                     spec.unit))
        return out

    def keys(self) -> list[str]:
        return [f"{e.name}.{k}" for e in self.effects for k in self.specs[e.name]]

    def apply(self, ctx, values: dict) -> np.ndarray:
        """The actuation the mechanics feels, (N, n), for parameter values ``{"<effect>.<k>": v}``."""
        from robots.effects import ModelState

        u = ctx.u
        state = ModelState.zeros(ctx.N, ctx.n)
        for e in self.effects:
            u = e.input(u, ctx, {k: float(values[f"{e.name}.{k}"]) for k in self.specs[e.name]}, state)
        return u

    def derivatives(self, ctx, values: dict, base: np.ndarray | None = None) -> np.ndarray:
        """d actuation / d effect parameters, (N, n, k), by forward differences of the input chain
        (cheap: no model solve; steps a millionth of each parameter's bound span). ``base``: the
        chain's output at ``values`` when the caller has it already."""
        base = self.apply(ctx, values) if base is None else base
        keys = self.keys()
        out = np.zeros(base.shape + (len(keys),))
        for j, key in enumerate(keys):
            e_name, k = key.split(".", 1)
            spec = self.specs[e_name][k]
            h = 1e-6 * max(float(spec.upper) - float(spec.lower), 1e-12)
            v = float(values[key])
            step = h if v + h <= float(spec.upper) else -h
            shifted = dict(values)
            shifted[key] = v + step
            out[..., j] = (self.apply(ctx, shifted) - base) / step
        return out
