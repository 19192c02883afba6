"""Bounded nonlinear least squares for parameter identification, with identifiability checks.

Used by stiffness identification (seed 002's K), calibration on measured data and the sim-to-real
diagnosis. The caller describes its parameters (:class:`Parameter`: nominal value, bounds, size)
and a residual function of a ``{name: value}`` dict; :func:`fit` packs them into one scaled
vector, runs scipy's trust-region-reflective least squares (optionally from several starts) and
reports the fit with standard errors from the Gauss-Newton covariance and an identifiability
verdict per parameter (a parameter the data cannot pin down gets a large relative standard error
or sits in the null space of the Jacobian).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import least_squares

from solvers.errors import SolverError


@dataclass(frozen=True)
class Parameter:
    name: str
    nominal: float | np.ndarray
    lower: float | np.ndarray
    upper: float | np.ndarray
    size: int = 1
    unit: str = ""

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        shape = (self.size,)
        nom = np.broadcast_to(np.asarray(self.nominal, dtype=float), shape).copy()
        lo = np.broadcast_to(np.asarray(self.lower, dtype=float), shape).copy()
        hi = np.broadcast_to(np.asarray(self.upper, dtype=float), shape).copy()
        if np.any(lo > hi) or np.any(nom < lo) or np.any(nom > hi):
            raise SolverError(f"parameter {self.name}: nominal {nom} must lie within bounds [{lo}, {hi}]")
        return nom, lo, hi


class ParameterVector:
    """Packs named parameters into one vector scaled to O(1) (by the bound span, or the nominal
    magnitude for unbounded parameters) and back."""

    def __init__(self, parameters: list[Parameter]):
        self.parameters = list(parameters)
        noms, los, his = zip(*(p.arrays() for p in self.parameters)) if parameters else ((), (), ())
        self.nominal = np.concatenate(noms) if noms else np.zeros(0)
        self.lower = np.concatenate(los) if los else np.zeros(0)
        self.upper = np.concatenate(his) if his else np.zeros(0)
        span = self.upper - self.lower
        self.scale = np.where(np.isfinite(span) & (span > 0), span, np.maximum(np.abs(self.nominal), 1.0))
        self.offset = np.where(np.isfinite(self.lower), self.lower, self.nominal)
        self.slices = {}
        k = 0
        for p in self.parameters:
            self.slices[p.name] = slice(k, k + p.size)
            k += p.size

    @property
    def size(self) -> int:
        return self.nominal.size

    def to_scaled(self, x: np.ndarray) -> np.ndarray:
        return (x - self.offset) / self.scale

    def from_scaled(self, z: np.ndarray) -> np.ndarray:
        return self.offset + self.scale * z

    def unpack(self, x: np.ndarray) -> dict[str, float | np.ndarray]:
        out = {}
        for p in self.parameters:
            v = x[self.slices[p.name]]
            out[p.name] = float(v[0]) if p.size == 1 else v.copy()
        return out

    def pack(self, values: dict) -> np.ndarray:
        x = self.nominal.copy()
        for name, sl in self.slices.items():
            if name in values:
                x[sl] = np.broadcast_to(np.asarray(values[name], dtype=float), (sl.stop - sl.start,))
        return x


@dataclass
class FitResult:
    params: dict
    x: np.ndarray
    cost: float                 # 0.5 * sum(r^2)
    rmse: float
    residuals: np.ndarray
    jacobian: np.ndarray        # d r / d x (unscaled parameters)
    std_errors: dict
    identifiable: dict          # name -> bool (all components)
    nfev: int
    status: str
    message: str
    starts: int = 1
    history: list = field(default_factory=list)

    def summary(self) -> dict:
        def plain(v):
            return v.tolist() if isinstance(v, np.ndarray) else v
        return {"params": {k: plain(v) for k, v in self.params.items()},
                "std_errors": {k: plain(v) for k, v in self.std_errors.items()},
                "identifiable": self.identifiable, "rmse": self.rmse, "nfev": self.nfev,
                "status": self.status, "starts": self.starts}


def _uncertainty(vec: ParameterVector, J: np.ndarray, r: np.ndarray, rel_threshold: float):
    """Gauss-Newton standard errors sigma sqrt(diag((J^T J)^-1)) and identifiability."""
    m, n = J.shape
    dof = max(1, m - n)
    sigma2 = float(r @ r) / dof
    Js = J * vec.scale[None, :]
    U, S, Vt = np.linalg.svd(Js, full_matrices=False) if n else (None, np.zeros(0), np.zeros((0, 0)))
    tol = S.max() * max(m, n) * 1e-10 if S.size else 0.0
    inv = np.where(S > tol, 1.0 / np.maximum(S, 1e-150) ** 2, 1e300)  # null space: huge variance
    cov_scaled_diag = (Vt.T ** 2) @ inv if n else np.zeros(0)
    std = np.sqrt(sigma2 * cov_scaled_diag) * vec.scale
    # directions the data cannot see at all (relative singular value < 1e-8), whatever the noise
    weak = S < max(tol, 1e-8 * (S.max() if S.size else 0.0))
    in_null = np.any((np.abs(Vt[weak]) > 0.1), axis=0) if n and np.any(weak) else np.zeros(n, dtype=bool)
    stds, ident = {}, {}
    for p in vec.parameters:
        sl = vec.slices[p.name]
        s = std[sl]
        ref = np.maximum(np.abs(vec.nominal[sl]), np.where(np.isfinite(vec.scale[sl]), 0.1 * vec.scale[sl], 0.0))
        ok = np.isfinite(s) & (s <= rel_threshold * np.maximum(ref, 1e-300)) & ~in_null[sl]
        stds[p.name] = float(s[0]) if p.size == 1 else s
        ident[p.name] = bool(np.all(ok))
    return stds, ident


def fit(residual: Callable[[dict], np.ndarray], parameters: list[Parameter], *,
        starts: int = 1, seed: int = 0, loss: str = "linear", f_scale: float = 1.0,
        max_nfev: int | None = None, xtol: float = 1e-10, ftol: float = 1e-10,
        initial: dict | None = None, jacobian: Callable[[dict], np.ndarray] | None = None,
        identifiable_rel_std: float = 0.5, callback: Callable[[int, float], None] | None = None) -> FitResult:
    """Minimise ||residual(params)||^2 over bounded parameters.

    ``starts`` > 1 adds random starts drawn uniformly within finite bounds (the nominal or
    ``initial`` start is always first); the best fit wins. ``jacobian`` (optional) returns
    d residual / d params in the packed, unscaled order."""
    vec = ParameterVector(parameters)
    if vec.size == 0:
        r = np.asarray(residual({}), dtype=float)
        return FitResult({}, np.zeros(0), 0.5 * float(r @ r), float(np.sqrt(np.mean(r**2))) if r.size else 0.0,
                         r, np.zeros((r.size, 0)), {}, {}, 1, "ok", "no parameters")
    lo_s, hi_s = vec.to_scaled(vec.lower), vec.to_scaled(vec.upper)
    rng = np.random.default_rng(seed)
    x0 = vec.pack(initial or {})
    candidates = [vec.to_scaled(np.clip(x0, vec.lower, vec.upper))]
    for _ in range(max(0, starts - 1)):
        z = np.where(np.isfinite(lo_s) & np.isfinite(hi_s), rng.uniform(lo_s, hi_s),
                     candidates[0] + rng.normal(0, 0.3, vec.size))
        candidates.append(z)
    evals = [0]

    def fun(z):
        evals[0] += 1
        r = np.asarray(residual(vec.unpack(vec.from_scaled(z))), dtype=float)
        if not np.all(np.isfinite(r)):
            return np.full(r.shape, 1e6)
        return r

    jac = None
    if jacobian is not None:
        def jac(z):
            return np.asarray(jacobian(vec.unpack(vec.from_scaled(z))), dtype=float) * vec.scale[None, :]

    best = None
    history = []
    for k, z0 in enumerate(candidates):
        z0 = np.clip(z0, lo_s + 1e-12 * np.abs(lo_s), hi_s)
        try:
            sol = least_squares(fun, z0, jac=jac if jac is not None else "2-point", bounds=(lo_s, hi_s),
                                method="trf", loss=loss, f_scale=f_scale, xtol=xtol, ftol=ftol,
                                gtol=1e-12, max_nfev=max_nfev, x_scale="jac")
        except ValueError as exc:
            raise SolverError(f"least squares could not start: {exc}") from None
        history.append(float(sol.cost))
        if callback:
            callback(k, float(sol.cost))
        if best is None or sol.cost < best.cost:
            best = sol
    x = vec.from_scaled(best.x)
    r = fun(best.x)
    J = best.jac / vec.scale[None, :]
    stds, ident = _uncertainty(vec, J, r, identifiable_rel_std)
    status = "ok" if best.status > 0 else "failed"
    return FitResult(vec.unpack(x), x, float(0.5 * r @ r), float(np.sqrt(np.mean(r**2))), r, J, stds, ident,
                     evals[0], status, str(best.message), starts=len(candidates), history=history)
