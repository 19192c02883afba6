"""The interface every mechanics model implements, and the result types they return.

A model is a forward map actuation -> shape for one robot. ``actuation`` says what the numbers
mean: tendon tensions (N), tendon displacements (m, positive = tendon shortened) or chamber
pressures (Pa). Planners, calibration and diagnosis only talk to this interface, and ask a model's class
what it can do (:class:`Capabilities`, ``stiffness_parameter``, ``calibration_defaults``) instead of
probing for methods, reading signatures or branching on model names.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from robots.errors import ModelInputError


@dataclass
class Shape:
    """Backbone state along arc length: positions, orientations and (when the model has them)
    internal force and moment, all in the base frame."""

    s: np.ndarray                      # (N,) arc length, m
    positions: np.ndarray              # (N, 3), m
    rotations: np.ndarray              # (N, 3, 3), columns = body axes (z = tangent)
    forces: np.ndarray | None = None   # (N, 3), N
    moments: np.ndarray | None = None  # (N, 3), N m
    info: dict = field(default_factory=dict)

    @property
    def tip_position(self) -> np.ndarray:
        return self.positions[-1]

    @property
    def tip_rotation(self) -> np.ndarray:
        return self.rotations[-1]

    @property
    def tip_tangent(self) -> np.ndarray:
        return self.rotations[-1][:, 2]

    def position_at(self, s: float | Sequence[float]) -> np.ndarray:
        """Positions at arbitrary arc lengths by linear interpolation along the stored stations."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        return np.stack([np.interp(s, self.s, self.positions[:, k]) for k in range(3)], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        out = {"s": self.s.tolist(), "positions": self.positions.tolist()}
        if self.forces is not None:
            out["forces"] = self.forces.tolist()
        if self.moments is not None:
            out["moments"] = self.moments.tolist()
        return out


@dataclass(frozen=True)
class ParamSpec:
    """A model parameter calibration or diagnosis may fit: nominal value, bounds, unit. ``size``
    > 1 for per-section or per-tendon vectors."""

    nominal: float | tuple
    lower: float
    upper: float
    unit: str = ""
    size: int = 1
    doc: str = ""


class ParameterLayout:
    """Where each parameter of a model's ``parameters()`` sits in the flat vector its batch solvers
    take (in declaration order), the nominal vector, and the packing of ``{name: value}`` with errors
    that name the parameter."""

    def __init__(self, model_name: str, specs: Mapping[str, ParamSpec]) -> None:
        self.model_name = model_name
        self.names = list(specs)
        self.slices: dict[str, slice] = {}
        k = 0
        for name, spec in specs.items():
            self.slices[name] = slice(k, k + spec.size)
            k += spec.size
        self.size = k
        self.nominal = np.concatenate([np.broadcast_to(np.asarray(spec.nominal, float), (spec.size,))
                                       for spec in specs.values()]) if specs else np.zeros(0)

    def pack(self, params: Mapping[str, Any] | None) -> np.ndarray:
        """{name: value} (missing names at nominal) -> the packed vector."""
        theta = self.nominal.copy()
        for name, value in (params or {}).items():
            if name not in self.slices:
                raise ModelInputError(f"model '{self.model_name}' has no parameter {name!r}; "
                                      f"parameters: {', '.join(self.names)}")
            sl = self.slices[name]
            try:
                theta[sl] = np.broadcast_to(np.asarray(value, dtype=float), (sl.stop - sl.start,))
            except ValueError:
                raise ModelInputError(f"parameter {name!r} takes {sl.stop - sl.start} values, "
                                      f"got {np.size(value)}") from None
        if not np.all(np.isfinite(theta)):
            raise ModelInputError("model parameters must be finite")
        return theta


@dataclass
class TipTarget:
    """A desired tip position and, optionally, tip direction. Axes listed in ``free_axes`` (0=x,
    1=y, 2=z) are left to the model, e.g. seed 001 demands (x, y) and leaves z free; all three free
    with a ``direction`` demands the tip tangent only (pitch and bending plane, seed 000).
    ``weights`` turn the exact target into a weighted least-squares objective where the robot
    cannot reach it exactly."""

    position: np.ndarray
    free_axes: tuple[int, ...] = ()
    weights: np.ndarray | None = None
    direction: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=float).reshape(3)
        if self.direction is not None:
            d = np.asarray(self.direction, dtype=float).reshape(3)
            norm = float(np.linalg.norm(d))
            if not np.isfinite(norm) or norm == 0.0:
                raise ValueError(f"tip direction {d.tolist()} must be a non-zero finite vector")
            self.direction = d / norm

    def direction_error(self, tangent: np.ndarray) -> float:
        """Angle (rad) between the tip tangent and the demanded direction (0 without one)."""
        if self.direction is None:
            return 0.0
        c = float(np.clip(np.dot(np.asarray(tangent) / np.linalg.norm(tangent), self.direction), -1.0, 1.0))
        return float(np.arccos(c))

    @property
    def constrained_axes(self) -> list[int]:
        return [k for k in range(3) if k not in self.free_axes]

    def error(self, tip: np.ndarray) -> float:
        """Distance over the constrained axes, m."""
        axes = self.constrained_axes
        return float(np.linalg.norm(np.asarray(tip)[axes] - self.position[axes]))


@dataclass
class InverseResult:
    """What an inverse solve returns. ``status`` is ``ok`` (target met to tolerance),
    ``unreachable`` (closest reachable solution returned, ``tip_error`` says how far) or
    ``failed`` (the solver gave up; ``message`` says why and what to try)."""

    actuation: np.ndarray
    shape: Shape
    status: str
    tip_error: float
    iterations: int = 0
    message: str = ""
    stats: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Capabilities:
    """What a model implements beyond the forward map, declared by each model class (all False by
    default) so that callers ask rather than probe: ``inverse`` implements :meth:`Model.inverse`
    (``crp plan`` needs it); ``gravity`` / ``loads``: :meth:`Model.forward` honours ``gravity=`` /
    ``loads=`` (without them it refuses a value); ``tendon_displacements`` /
    ``marker_frames``: the model implements that method."""

    inverse: bool = False
    gravity: bool = False
    loads: bool = False
    tendon_displacements: bool = False
    marker_frames: bool = False

    def names(self) -> list[str]:
        """The capabilities that are True, in declaration order."""
        return [f.name for f in fields(self) if getattr(self, f.name)]


class Model(ABC):
    """Base class: subclasses set ``name``, ``actuation``, ``kinds`` and ``capabilities`` and
    implement :meth:`forward`."""

    name: ClassVar[str]
    actuation: ClassVar[str]  # "tension" | "displacement" | "pressure"
    unit: ClassVar[str] = ""
    #: robot kinds the model applies to (empty: any)
    kinds: ClassVar[tuple[str, ...]] = ()
    capabilities: ClassVar[Capabilities] = Capabilities()
    #: the name in :meth:`parameters` that scales the bending stiffness (None: the model has none)
    stiffness_parameter: ClassVar[str | None] = None
    #: parameters ``crp calibrate`` fits by default (empty: all of :meth:`parameters`)
    calibration_defaults: ClassVar[tuple[str, ...]] = ()
    #: model options ``crp plan`` uses unless the request sets them
    plan_options: ClassVar[Mapping[str, Any]] = MappingProxyType({})

    @classmethod
    def applies_to(cls, robot: Any) -> bool:
        """Whether the model can be built for ``robot`` (its kind is one of ``kinds``)."""
        return not cls.kinds or robot.kind in cls.kinds

    @classmethod
    def actuation_modes(cls) -> tuple[str, ...]:
        """The actuations the model offers: its ``actuation``, or those a model option chooses from."""
        return (cls.actuation,)

    def __init__(self, robot: Any) -> None:
        self.robot = robot

    # -- actuators -------------------------------------------------------------------------
    @abstractmethod
    def actuator_names(self) -> list[str]:
        ...

    @property
    def n_actuators(self) -> int:
        return len(self.actuator_names())

    @abstractmethod
    def actuator_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) per actuator in the model's actuation unit."""

    def check_actuation(self, u: Any, *, what: str | None = None) -> np.ndarray:
        """Validate an actuation vector: count, finiteness, bounds. Raises ModelInputError with a
        message naming the actuator, the value and the allowed range."""
        what = what or self.actuation
        u = np.asarray(u, dtype=float).reshape(-1)
        names = self.actuator_names()
        if u.size != len(names):
            raise ModelInputError(
                f"{self.robot.name}: expected {len(names)} {what} values ({', '.join(names)}), got {u.size}")
        lo, hi = self.actuator_bounds()
        for i, name in enumerate(names):
            if not np.isfinite(u[i]):
                raise ModelInputError(f"{self.robot.name}: {what} of {name} is {u[i]}, must be a finite number")
            if u[i] < lo[i] - 1e-12 or u[i] > hi[i] + 1e-12:
                raise ModelInputError(
                    f"{self.robot.name}: {what} of {name} is {u[i]:.6g} {self.unit}, "
                    f"allowed range is [{lo[i]:.6g}, {hi[i]:.6g}] {self.unit}")
        return u

    # -- maps ------------------------------------------------------------------------------
    @abstractmethod
    def forward(self, u: Any, *, params: dict | None = None, loads: Any = None, gravity: Any = None,
                warm: bool = True) -> Shape:
        """Actuation -> backbone shape. ``params``: values of :meth:`parameters` to evaluate with;
        ``loads`` (:class:`robots.models.loads.Loads`, base frame) and ``gravity`` (3-vector, m/s^2;
        None: the robot's) where the capabilities say so; ``warm``: start from the solution this
        model kept from its last solve (models that keep none ignore it; the default is each
        model's, see :meth:`forget_warm_start`). Models add keyword options of their own."""

    def refuse_unsupported(self, loads: Any = None, gravity: Any = None) -> None:
        """Raise ModelInputError for a ``loads`` (non-empty) or ``gravity`` the model's
        capabilities say it does not honour: an ignored input would silently give a wrong shape."""
        if loads is not None and not loads.empty and not self.capabilities.loads:
            raise ModelInputError(f"model '{self.name}' does not take external loads")
        if gravity is not None and not self.capabilities.gravity:
            raise ModelInputError(f"model '{self.name}' does not take a gravity vector")

    def tip(self, u: Any, **options: Any) -> np.ndarray:
        return self.forward(u, **options).tip_position

    def inverse(self, target: TipTarget, guess: Any = None, **options: Any) -> InverseResult:
        raise NotImplementedError(self._missing("inverse"))

    def tendon_displacements(self, u: Any, **options: Any) -> np.ndarray:
        """Tendon shortening (m, + = pulled in) at tensions ``u`` (forward options as for
        :meth:`forward`); models with the ``tendon_displacements`` capability implement it."""
        raise NotImplementedError(self._missing("tendon_displacements"))

    def marker_frames(self, U: Any, stations: Sequence[float], params: dict | None = None, warm: Any = None,
                      jacobian: bool = False) -> tuple:
        """Calibration fast path for all rows of ``U`` at once: (positions (N, S, 3), frames
        (N, S, 3, 3), d positions, d frames (with ``jacobian``, else None), state to pass back as
        ``warm``); models with the ``marker_frames`` capability implement it. The derivative arrays
        (N, S, 3[, 3], k) have one column per packed parameter (order of :meth:`parameters`); a
        model the diagnosis serves through ``planner.fitting.kernels.MarkerKernel`` appends one
        column per actuator (d / d u) and returns a state with ``tensions`` (N, n) (Cosserat;
        pcc-statics has its own kernel and returns the parameter columns only)."""
        raise NotImplementedError(self._missing("marker_frames"))

    def calibrated_description(self, params: dict[str, Any]) -> tuple[dict, dict]:
        """Fitted ``params`` folded into a robot description table: (table, the parameters the
        schema has no place for). Default: the robot's own table and all the parameters."""
        import copy

        return copy.deepcopy(self.robot.to_dict()), dict(params)

    def _missing(self, capability: str) -> str:
        return f"model '{self.name}' does not have the '{capability}' capability"

    def parameters(self) -> dict[str, ParamSpec]:
        """Parameters that :meth:`forward` accepts through ``params=`` (name -> spec); calibration
        and diagnosis fit these without rebuilding the model. Empty when the model has none."""
        return {}

    def tip_jacobian(self, u: Any, step: float | None = None, **options: Any) -> np.ndarray:
        """d tip / d actuation (3, n). Default: central differences; models with symbolic
        derivatives override it."""
        u = np.asarray(u, dtype=float)
        lo, hi = self.actuator_bounds()
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        h = step if step is not None else 1e-6 * np.maximum(span, 1e-3)
        h = np.broadcast_to(h, u.shape)
        J = np.zeros((3, u.size))
        for i in range(u.size):
            up, dn = u.copy(), u.copy()
            up[i] = min(u[i] + h[i], hi[i])
            dn[i] = max(u[i] - h[i], lo[i])
            J[:, i] = (self.tip(up, **options) - self.tip(dn, **options)) / (up[i] - dn[i])
        return J

    def forget_warm_start(self) -> None:
        """Drop what is kept between solves to start the next one near the last (solution,
        factorisation, active set): the next solve starts as on a fresh model, so a plan depends on
        its request only, not on what the model solved before. Models without such state: no-op."""

    def rest_actuation(self) -> np.ndarray:
        """Actuation of the robot at rest (straight, tendons at preload or zero displacement)."""
        lo, hi = self.actuator_bounds()
        return np.clip(np.zeros(self.n_actuators), lo, hi)
