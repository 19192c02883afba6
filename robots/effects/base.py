"""The effect interface: unmodelled physics as small composable objects.

An effect is something a bare mechanics model leaves out (gravity, friction, backlash, ...). Each
effect declares 1-3 parameters (:class:`~robots.models.base.ParamSpec`: nominal value = the effect
switched off, bounds, unit) and acts on a model through one or more of three *ports*, so that any
model with the common interface can be given it or not:

* **input** (:meth:`Effect.input`): a map of the commanded actuation sequence to the actuation the
  mechanics feels (encoder zero, gear play, capstan friction, creep, actuation consumed by axial
  compression). It sees whole trials in time order, so it may have memory (hysteresis, creep);
* **model** (:meth:`Effect.model`): values for *roles* of the mechanics model (``gravity``: the
  gravity vector per sample, ``tendon_compliance``, ``tendon_hardening``), with their
  derivatives with respect to the effect's parameters;
* **output** (:meth:`Effect.output`): a per-sample linear map of the backbone positions at the
  model's stations (axial compression of an inextensible model's shape).

Effects that depend on the load (friction, compression) read it from :class:`ModelState`: the
tendon tensions, stretches and wrap angles of the model's last solve (a fixed point: the caller
re-solves until it settles). Fitting composes them with
:class:`planner.fitting.predict.EffectModel`; ``EffectModel(kernel, [Gravity(), TendonFriction()])``
is the model with two effects, one list entry away from the model without them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from robots.models.base import ParamSpec


@dataclass
class SampleContext:
    """What an effect may know about a block of samples. Rows are grouped by trial and in time
    order within a trial; ``starts`` are the row indices where a trial begins."""

    actuation: str                      # "tension" | "displacement" | "pressure"
    u: np.ndarray                       # (N, n) commanded actuation (SI)
    t: np.ndarray                       # (N,) s
    starts: np.ndarray                  # (T,) first row of each trial
    rest: np.ndarray                    # (n,) actuation at rest (before every trial)
    span: np.ndarray                    # (n,) typical command range per actuator (for bounds)
    length: float                       # m, robot length
    section_of: np.ndarray | None = None    # (n,) section in which each tendon ends
    n_sections: int = 1
    tendon_end: np.ndarray | None = None    # (n,) m, arc length where each tendon ends
    section_ends: np.ndarray | None = None  # (m,) m, arc length where each section ends
    gravity: np.ndarray | None = None       # (N, 3) m/s^2 per sample (base frame) from mounts
    gravity_known: bool = False             # the direction comes from mounts / the description
    has_mass: bool = True                   # the description gives the body a mass
    tendon_compliance: np.ndarray | None = None   # (n,) m/N described per tendon (0: none given, rigid)
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.u.shape[1])

    @property
    def N(self) -> int:
        return int(self.u.shape[0])

    @property
    def sample_step(self) -> float:
        """The median interval between samples (s; 1 without two distinct times): the time scale of
        the lag-type effects' bounds."""
        dt = np.diff(self.t)
        dt = dt[dt > 0]
        return float(np.median(dt)) if dt.size else 1.0

    def segments(self):
        """(start, stop) row ranges of the trials."""
        ends = list(self.starts[1:]) + [self.N]
        return list(zip(self.starts.tolist(), [int(e) for e in ends]))

    def subset(self, rows: np.ndarray) -> "SampleContext":
        """Context of whole trials ``rows`` (sorted indices covering complete trials)."""
        rows = np.asarray(rows)
        keep = np.zeros(self.N, dtype=bool)
        keep[rows] = True
        new_starts = [int(np.searchsorted(rows, s)) for s in self.starts if keep[s]]
        return SampleContext(self.actuation, self.u[rows], self.t[rows], np.array(new_starts, dtype=int), self.rest,
                             self.span, self.length, self.section_of, self.n_sections, self.tendon_end,
                             self.section_ends, None if self.gravity is None else self.gravity[rows],
                             self.gravity_known, self.has_mass, self.tendon_compliance, dict(self.info))


@dataclass
class ModelState:
    """Loads from the model's last solve, read by load-dependent effects (frozen within one
    evaluation). ``tension`` (N, n) in N; ``stretch`` (N, n) tendon stretch T/k in m (displacement
    actuation); ``wrap`` (N, n) tangent angle (rad) at each tendon's end (how far it wraps)."""

    tension: np.ndarray
    stretch: np.ndarray
    wrap: np.ndarray

    @classmethod
    def zeros(cls, N: int, n: int) -> "ModelState":
        z = np.zeros((N, n))
        return cls(z, z.copy(), z.copy())


class Effect:
    """Base class. Subclasses set ``name``, ``summary``, ``actuations``, ``order`` and implement
    :meth:`parameters` and at least one port."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    actuations: ClassVar[tuple[str, ...]] = ("tension", "displacement", "pressure")
    order: ClassVar[int] = 50            # position in the input chain (motor first, robot last)
    rank: ClassVar[int]                  # place in robots.effects.EFFECTS: the diagnosis screens
                                         # effects in this order and breaks ties by it
    uses_state: ClassVar[bool] = False   # reads ModelState (needs a fixed-point re-solve)
    model_roles: ClassVar[tuple[str, ...]] = ()
    memory: ClassVar[bool] = False       # the input port depends on the command history (play, lag):
                                         # a partition of a trial's rows breaks its sequence
    protocol_problem: ClassVar[bool] = False   # an excitation below 1 is a protocol shortfall the
                                               # diagnosis names (it weighs in the coverage rating)

    def parameters(self, ctx: SampleContext) -> dict[str, ParamSpec]:
        raise NotImplementedError

    def nominal(self, ctx: SampleContext) -> dict[str, Any]:
        return {k: spec.nominal for k, spec in self.parameters(ctx).items()}

    def calibration_start(self, name: str, spec: ParamSpec) -> Any:
        """Where a calibration starts parameter ``name`` (default: nominal, the effect switched
        off); an effect whose derivative is one-sided or zero there starts it inside its range."""
        return spec.nominal

    def screen_starts(self, ctx: SampleContext) -> list[dict]:
        """Parameter values (beyond the previous stage's) the diagnosis screens the effect from; one
        start at nominal unless a parameter is invisible there (creep's time constant)."""
        return [{}]

    def applicable(self, ctx: SampleContext) -> str | None:
        """None when the effect can act on this robot/data, else the reason it cannot."""
        if ctx.actuation not in self.actuations:
            return f"{self.name} does not apply under {ctx.actuation} actuation (only {', '.join(self.actuations)})"
        return None

    # -- ports ----------------------------------------------------------------------------
    def has_input(self) -> bool:
        return type(self).input is not Effect.input

    def has_output(self) -> bool:
        return type(self).output is not Effect.output

    def input(self, u: np.ndarray, ctx: SampleContext, p: dict, state: ModelState) -> np.ndarray:
        return u

    def model(self, ctx: SampleContext, p: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """role -> (value, d value / d params (value.shape + (n_params,)), params in declaration order)."""
        return {}

    def output(self, ctx: SampleContext, p: dict, state: ModelState, stations: list[float]) -> np.ndarray:
        """(N, S, S) matrices C with positions' = C @ positions over the stations (identity here)."""
        return np.broadcast_to(np.eye(len(stations)), (ctx.N, len(stations), len(stations)))

    def identified(self, ok: dict[str, bool]) -> bool:
        """Whether the effect is pinned down, given which of its parameters are (default: all)."""
        return all(ok.values())

    # -- coverage -------------------------------------------------------------------------
    def excitation(self, ctx: SampleContext, features: dict) -> tuple[float, str]:
        """How well the data can reveal this effect: a score in [0, 1] and why (``features`` are the
        protocol facts the diagnosis measured: reversals, holds, mounts, ...)."""
        return 1.0, "no special protocol needed"

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


# ---------------------------------------------------------------------------------------------
# sequence operators shared by several effects


def by_trial(starts: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows laid out trial by trial: ``idx`` (T, L) the row of step k of each trial (padded with its
    last row), ``valid`` (T, L) where a trial has that step. The trials are independent, so a
    sequence operator steps them all together, one row of each per step (L steps, not N)."""
    starts = np.unique(np.r_[0, np.asarray(starts, dtype=int)])
    lengths = np.r_[starts[1:], N] - starts
    k = np.arange(int(lengths.max()))
    return starts[:, None] + np.minimum(k[None, :], lengths[:, None] - 1), k[None, :] < lengths[:, None]


def _unpad(Y: np.ndarray, idx: np.ndarray, valid: np.ndarray, N: int) -> np.ndarray:
    """(L, T, ...) per-step values back to (N, ...) rows."""
    y = np.empty((N,) + Y.shape[2:], dtype=float)
    y[idx[valid]] = np.moveaxis(Y, 0, 1)[valid]
    return y


def play(lower: np.ndarray, upper: np.ndarray, starts: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """The play (stop) operator with per-sample band: y_k = clip(y_{k-1}, lower_k, upper_k), each
    trial starting from ``rest`` (the robot is assumed to come from rest). (N, ...) arrays; ``rest``
    broadcasts to a row (several bands stacked along the trailing axes run in one pass)."""
    N = lower.shape[0]
    if N == 0:
        return np.empty_like(lower)
    idx, valid = by_trial(starts, N)
    lo, hi = np.moveaxis(lower[idx], 1, 0), np.moveaxis(upper[idx], 1, 0)     # (L, T, ...)
    Y = np.empty_like(lo)
    prev = np.broadcast_to(np.asarray(rest, dtype=float), lo.shape[1:]).copy()
    for k in range(lo.shape[0]):
        np.maximum(prev, lo[k], out=prev)
        np.minimum(prev, hi[k], out=prev)
        Y[k] = prev
    return _unpad(Y, idx, valid, N)


def low_pass(u: np.ndarray, t: np.ndarray, tau: float | np.ndarray, starts: np.ndarray,
             rest: np.ndarray) -> np.ndarray:
    """First-order lag of u (time constant tau, s) along each trial, from ``rest``; exact for a
    command that ramps linearly between samples. (N, ...) arrays; ``tau`` and ``rest`` broadcast
    to a row (several time constants stacked along the trailing axes run in one pass)."""
    N = u.shape[0]
    if N == 0:
        return np.empty_like(u, dtype=float)
    idx, valid = by_trial(starts, N)
    U = np.moveaxis(np.asarray(u, dtype=float)[idx], 1, 0)                    # (L, T, ...)
    tt = np.moveaxis(np.asarray(t, dtype=float)[idx], 1, 0)                   # (L, T)
    tau = np.maximum(np.asarray(tau, dtype=float), 1e-9)
    # y' = (u - y) / tau with u linear from u_(k-1) to u_k over dt: y_k = a_k y_(k-1) + b_k
    # (a trial's first sample: rest; dt = 0 keeps y)
    dt = np.maximum(np.diff(tt, axis=0), 0.0).reshape(tt.shape[0] - 1, -1, *(1,) * (U.ndim - 2))
    moving = dt > 0
    a = np.where(moving, np.exp(-dt / tau), 1.0)
    slope = np.diff(U, axis=0) / np.where(moving, dt, 1.0)
    b = np.where(moving, U[:-1] * (1.0 - a) + slope * (dt - tau * (1.0 - a)), 0.0)
    shape = np.broadcast_shapes(U.shape[1:], a.shape[1:])
    Y = np.empty((U.shape[0],) + shape)
    prev = np.broadcast_to(np.asarray(rest, dtype=float), shape).copy()
    Y[0] = prev
    for k in range(1, U.shape[0]):
        prev *= a[k - 1]
        prev += b[k - 1]
        Y[k] = prev
    return _unpad(Y, idx, valid, N)


def motion_direction(u: np.ndarray, starts: np.ndarray, rest: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Sliding direction of each actuator inferred from the command sequence: +1 while its command
    last rose (pulled in), -1 while it last fell, kept through holds; 0 before it first moved."""
    N = u.shape[0]
    d = np.zeros_like(u)
    is_start = np.zeros(N, dtype=bool)
    is_start[starts] = True
    anchor = np.asarray(rest, dtype=float).copy()
    state = np.zeros(u.shape[1])
    for k in range(N):
        if is_start[k]:
            anchor = np.asarray(rest, dtype=float).copy()
            state = np.zeros(u.shape[1])
        step = u[k] - anchor
        moved = np.abs(step) > tol
        state = np.where(moved, np.sign(step), state)
        anchor = np.where(moved, u[k], anchor)
        d[k] = state
    return d
