"""Chamber laws of seed 003: engineering stress in a braided extensor's wall -> chamber stretch.

The paper (eqs. 1-13 and Appendix 1) gives the longitudinal engineering stress ``sigma`` of a
fibre-reinforced chamber as a function of its stretch ``lambda`` for

* ``hooke``: ``sigma = E (lambda - 1)`` (eq. 4);
* Neo-Hookean (``u = G (I1 - 3) / 2``, eq. 5) and Gent (``u = -G J_m ln(1 - (I1 - 3)/J_m) / 2``,
  eq. 6, ``J_m + 3 = lambda_m^2 + 2/lambda_m``) under three kinematic constraints:
  ``uni`` (uniaxial, ``l2 = l3 = l^-1/2``), ``nr`` (no radial deformation, ``l2 = 1``) and
  ``inf`` (inextensible fibres at braid angle gamma, ``l1^2 cos^2 g + l2^2 sin^2 g = 1``).

Every law is written as ``sigma = modulus * phi(lambda)`` (modulus = E for Hooke, G = E/3 for the
incompressible hyperelastic laws), so one normalised curve serves every Young's modulus. The
stretch for a given stress is found numerically on the branch that starts at lambda = 1 (a
bracketed, safeguarded Newton iteration); the paper's fitted polynomials (eqs. 11 and 13) are
provided only as independent checks (:func:`gent_uni_fit`, :func:`gent_nr_fit`).

The UNI stresses are dU/dlambda (eqs. 7, 10). The NR stresses of eqs. 9 and 12 are
``d(u/lambda)/dlambda``; the Gent-INF stress of Appendix 1 equals
``S^2 u'/(l h) - u S^2 (1 + l^2 C^2)/(l^2 h^2)`` with ``h = 1 - l^2 C^2`` (checked term by term in
the tests), which reduces to the NR form at gamma = 90 deg. The NH-INF law uses the same form with
the Neo-Hookean energy (eq. 8 as printed does not reduce to eq. 9 at 90 deg, it is 4x larger, so
the Appendix-1 structure is used for both energies).

NR and INF stresses have a maximum on the first branch: above that *threshold* no equilibrium
stretch exists and the chamber keeps unwinding (the paper's Fig. 4f caution). The inverse raises
:class:`LawRangeError` there instead of returning a number from the wrong branch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.optimize import brentq

from robots.errors import ModelInputError

LAWS = ("hooke", "neo-hookean-uni", "neo-hookean-nr", "neo-hookean-inf", "gent-uni", "gent-nr", "gent-inf")


class LawRangeError(ModelInputError):
    """The requested stress has no stretch on the law's first branch (above an NR/INF threshold)."""


def gent_jm(lambda_m: float) -> float:
    """Gent's chain-extensibility constant from the limiting stretch: J_m = l_m^2 + 2/l_m - 3."""
    return lambda_m**2 + 2.0 / lambda_m - 3.0


class _Math:
    """numpy or casadi elementary functions, so a law is written once for both back-ends."""

    def __init__(self, backend: Any) -> None:
        self.log = backend.log


_NP = _Math(np)


@dataclass(frozen=True)
class ChamberLaw:
    """One pressure -> stretch law. ``jm`` is the Gent constant, ``gamma`` the braid angle (rad)."""

    name: str
    jm: float = gent_jm(9.8)
    gamma: float = math.pi / 2

    def __post_init__(self) -> None:
        if self.name not in LAWS:
            raise ModelInputError(f"chamber law '{self.name}' unknown; allowed: {', '.join(LAWS)}")
        if not self.jm > 0:
            raise ModelInputError(f"Gent J_m is {self.jm}, must be > 0")
        if self.constraint == "inf" and not 0.0 < self.gamma <= math.pi / 2 + 1e-12:
            raise ModelInputError(f"braid angle is {math.degrees(self.gamma):.4g} deg, allowed range is (0, 90] deg")

    # -- structure -----------------------------------------------------------------------
    @property
    def energy(self) -> str:
        if self.name == "hooke":
            return "hooke"
        return self.name.split("-")[0] if self.name.startswith("gent") else "neo-hookean"

    @property
    def constraint(self) -> str:
        return "" if self.name == "hooke" else self.name.rsplit("-", 1)[1]

    def modulus(self, E: Any) -> Any:
        """The stress scale: E for Hooke, G = E/3 (incompressible, nu = 0.5) for the others."""
        return E if self.name == "hooke" else E / 3.0

    # -- the curve ---------------------------------------------------------------------------
    def phi(self, lam: Any, m: _Math = _NP) -> Any:
        """Normalised engineering stress sigma / modulus at stretch ``lam`` (numpy or casadi)."""
        name = self.name
        if name == "hooke":
            return lam - 1.0
        if name == "neo-hookean-uni":
            return lam - lam**-2
        if name == "neo-hookean-nr":
            return (lam**2 - 1.0) * (lam**2 + 3.0) / (2.0 * lam**4)
        if name == "gent-uni":
            jm = self.jm
            return jm * (lam**3 - 1.0) / (lam * (-(lam**3) + lam * jm + 3.0 * lam - 2.0))
        if name == "gent-nr":
            jm = self.jm
            return jm * ((lam**4 - 1.0) / (jm * lam**4 - lam**6 + 2.0 * lam**4 - lam**2)
                         + m.log(1.0 - (lam - 1.0 / lam) ** 2 / jm) / (2.0 * lam**2))
        # INF (Appendix 1 structure) with the NH or Gent energy
        C2, S2 = math.cos(self.gamma) ** 2, math.sin(self.gamma) ** 2
        h = 1.0 - lam**2 * C2
        i1 = lam**2 + h / S2 + S2 / (lam**2 * h)
        di1 = 2.0 * lam - 2.0 * lam * C2 / S2 - 2.0 * S2 * (1.0 - 2.0 * lam**2 * C2) / (lam**3 * h**2)
        if self.energy == "gent":
            x = 1.0 - (i1 - 3.0) / self.jm
            u = -0.5 * self.jm * m.log(x)
            du = 0.5 * di1 / x
        else:
            u = 0.5 * (i1 - 3.0)
            du = 0.5 * di1
        return S2 * du / (lam * h) - u * S2 * (1.0 + lam**2 * C2) / (lam**2 * h**2)

    def dphi(self, lam: Any) -> Any:
        """d phi / d lambda (numpy), by a complex-step-free central difference of the analytic
        curve: accurate to ~1e-9 relative, enough for Newton steps and small-strain moduli."""
        lam = np.asarray(lam, dtype=float)
        h = 1e-6 * np.maximum(1.0, np.abs(lam))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return (self.phi(lam + h) - self.phi(lam - h)) / (2.0 * h)

    def stress(self, lam: Any, E: float) -> Any:
        """Engineering stress (Pa) at stretch ``lam`` for Young's modulus ``E``."""
        return self.modulus(E) * self.phi(np.asarray(lam, dtype=float))

    # -- domain and threshold ------------------------------------------------------------------
    @property
    def domain(self) -> tuple[float, float]:
        """Open stretch interval on which the law is defined (the energy stays finite)."""
        return _domain(self)

    @property
    def threshold(self) -> tuple[float, float]:
        """(phi_max, lambda_at_max) of the first tension branch; (inf, upper domain end) when the
        stress grows without a maximum (Hooke, UNI, the Gent lock-up)."""
        return _threshold(self)

    def threshold_stress(self, E: float) -> float:
        """Largest stress (Pa) the chamber can hold in equilibrium; inf when there is none."""
        return float(self.modulus(E) * self.threshold[0])

    # -- inverse ---------------------------------------------------------------------------------
    def stretch(self, sigma: Any, E: float, what: str = "chamber stress") -> np.ndarray:
        """Stretch for engineering stress ``sigma`` (Pa, array or scalar) on the first branch."""
        target = np.atleast_1d(np.asarray(sigma, dtype=float)) / self.modulus(E)
        return self.stretch_normalised(target, what=what, scale=self.modulus(E))

    def stretch_normalised(self, target: np.ndarray, what: str = "chamber stress", scale: float = 1.0) -> np.ndarray:
        """Solve phi(lambda) = target elementwise: a bracket [lo, hi] on the monotone first branch
        and Newton steps that fall back to bisection whenever they leave it."""
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return self._stretch_normalised(target, what, scale)

    def _stretch_normalised(self, target, what, scale) -> np.ndarray:
        target = np.atleast_1d(np.asarray(target, dtype=float))
        if self.name == "hooke":
            lam = 1.0 + target
            bad = lam <= 0
            if np.any(bad):
                k = int(np.argmax(bad))
                raise LawRangeError(f"{what} {target[k] * scale:.6g} Pa compresses a Hooke chamber to zero length "
                                    f"(allowed > {-scale:.6g} Pa)")
            return lam
        phi_max, lam_max = self.threshold
        over = target >= phi_max
        if np.any(over):
            k = int(np.argmax(over))
            raise LawRangeError(
                f"{what} {target[k] * scale:.6g} Pa is at or above the {self.name} threshold "
                f"{phi_max * scale:.6g} Pa: the stretch grows without bound (allowed < {phi_max * scale:.6g} Pa)")
        lo_dom, _ = self.domain
        lo = np.where(target >= 0, 1.0, lo_dom * (1 + 1e-12) + 1e-12)
        hi = np.where(target >= 0, lam_max, 1.0)
        if not math.isfinite(lam_max):
            # no maximum and no lock-up (NH-UNI): grow the bracket until it holds the root
            top = np.full(target.shape, 2.0)
            while True:
                short = (target >= 0) & (self.phi(top) < target)
                if not np.any(short):
                    break
                top = np.where(short, 2.0 * top, top)
            hi = np.where(target >= 0, top, hi)
        f_lo = self.phi(lo) - target
        if np.any((target < 0) & (f_lo > 0)):
            k = int(np.argmax((target < 0) & (f_lo > 0)))
            raise LawRangeError(f"{what} {target[k] * scale:.6g} Pa is beyond the {self.name} compression limit")
        # start from the linearised (small-strain) guess, kept inside the bracket
        lam = 1.0 + target / max(float(self.dphi(1.0)), 1e-12)
        lam = np.where((lam <= lo) | (lam >= hi) | ~np.isfinite(lam), 0.5 * (lo + hi), lam)
        tol = 1e-14 * np.maximum(1.0, np.abs(target))
        for _ in range(200):
            f = self.phi(lam) - target
            converged = np.abs(f) <= tol
            if np.all(converged):
                break
            lo = np.where(f < 0, lam, lo)
            hi = np.where(f > 0, lam, hi)
            d = self.dphi(lam)
            step = np.where(d > 0, f / np.where(d > 0, d, 1.0), np.inf)
            new = lam - step
            inside = np.isfinite(new) & (new > lo) & (new < hi)
            new = np.where(inside, new, 0.5 * (lo + hi))
            new = np.where(converged, lam, new)
            if np.all(np.abs(new - lam) <= 4e-16 * np.abs(lam)):
                lam = new
                break
            lam = new
        return lam


@lru_cache(maxsize=64)
def _domain(law: ChamberLaw) -> tuple[float, float]:
    if law.name in ("hooke", "neo-hookean-uni", "neo-hookean-nr"):
        return (0.0, math.inf)
    if law.name == "gent-uni":
        # I1 - 3 = lam^2 + 2/lam - 3 < J_m on both sides of lam = 1
        def g(lam):
            return lam**2 + 2.0 / lam - 3.0 - law.jm
        return (brentq(g, 1e-9, 1.0), brentq(g, 1.0, 1e3))
    if law.name == "gent-nr":
        def g(lam):
            return (lam - 1.0 / lam) ** 2 - law.jm
        return (brentq(g, 1e-9, 1.0), brentq(g, 1.0, 1e3))
    # INF: lambda < 1/cos(gamma) keeps l2 real; Gent also needs I1 - 3 < J_m
    C = math.cos(law.gamma)
    hi = 1.0 / C if C > 1e-12 else math.inf
    if law.energy == "gent":
        S2 = math.sin(law.gamma) ** 2

        def g(lam):
            h = 1.0 - lam**2 * C**2
            return lam**2 + h / S2 + S2 / (lam**2 * h) - 3.0 - law.jm
        top = hi * (1 - 1e-12) if math.isfinite(hi) else 1e3
        hi = brentq(g, 1.0, top) if g(top) > 0 else hi
        return (brentq(g, 1e-9, 1.0), hi)
    return (0.0, hi)


@lru_cache(maxsize=64)
def _threshold(law: ChamberLaw) -> tuple[float, float]:
    if law.name in ("hooke", "neo-hookean-uni"):
        return (math.inf, math.inf)
    _, hi = law.domain
    if law.name == "gent-uni":
        return (math.inf, hi)
    top = min(hi * (1 - 1e-9), 50.0) if math.isfinite(hi) else 50.0
    grid = 1.0 + (top - 1.0) * np.linspace(0.0, 1.0, 4001)[1:]
    d = law.dphi(grid)   # a maximum shows as the first sign change of the slope
    neg = np.nonzero(d <= 0)[0]
    if neg.size == 0:
        return (math.inf, hi)
    k = int(neg[0])
    a = 1.0 if k == 0 else float(grid[k - 1])
    lam_star = brentq(lambda lam: float(law.dphi(lam)), a, float(grid[k]), xtol=1e-14)
    return (float(law.phi(lam_star)), float(lam_star))


def gent_uni_fit(sigma_over_g: Any) -> Any:
    """The paper's fitted G-UNI stretch, eq. (11), valid to about lambda = 2 (a check only)."""
    x = np.asarray(sigma_over_g, dtype=float)
    return -0.015 * x**3 + 0.17 * x**2 + 0.31 * x + 1.0


def gent_nr_fit(sigma_over_g: Any) -> Any:
    """The paper's fitted G-NR stretch, eq. (13), valid to about lambda = 1.8 (a check only)."""
    x = np.asarray(sigma_over_g, dtype=float)
    return 0.9549 * np.exp(0.5157 * x) + 7.16e-11 * np.exp(32.98 * x) + 4.5e-2


def make_law(name: str, lambda_m: float = 9.8, braid_angle: float = math.pi / 2) -> ChamberLaw:
    """A law from description values (Gent limiting stretch, braid angle in rad)."""
    return ChamberLaw(name, gent_jm(lambda_m), braid_angle)
