"""A second generator of withheld-effect recordings, independent of the diagnosis's kernel and forms.

Mechanics: the product's Cosserat rod (``get_model("cosserat", robot, actuation="tension")``:
shear, extension, rod and disk weight, point loads), not the constant-curvature ``pcc-statics``
kernel the diagnosis fits. Cosserat rather than PyElastica because it is a static solve of the
same rod that warm-starts along the command stream (about 13 ms a solve here); rather than the PRB
chain because it has axial compression. To keep a recording cheap, the rod is solved at every
sample where the drive output bends and at every ``STRIDE``-th sample along straight command ramps,
the markers interpolated in between (the memory effects run on every sample); 10-60 s a recording
on two shared cores, most of it in the displacement-mode tendon fixed point. Displacement actuation
is the same rod driven through a tendon spring: the tensions solve
``q = path shortening(T_distal) + stretch(T_drive)`` by a fixed point.

Effects, in forms the library (``robots/effects``) does not use; every one that exists in both
actuation modes appears in both:

======================  ==============================================================
truth name              here
======================  ==============================================================
gravity                 Cosserat rod and disk weight (x 2-4 of the described mass)
tendon_friction         Dahl friction on the tendon tension (band ~ mu x tension)
tendon_elasticity       softer, hardening tendon stretch T = k x (1 + x / x_h)
axial_compression       Cosserat extension with a soft axial stiffness EA
backlash                gear play with a tanh-soft engagement on the drive (displacement:
                        in m; tension: an additive dead band of the transmitted tension)
creep                   a Maxwell chain of two time constants on the tension that bends
calibration_offset      per-tendon encoder (or load-cell) zero
drive_damping           a viscous drive b dy/dt = k (x - y), integrated by implicit Euler on
                        a grid ``SUBSTEPS`` x finer than the samples (time constant 0.6-1.2 s)
(outside: ``tether``)   an elastic cord pulling the tip towards an anchor
(outside: ``drift``)    a slow temperature-like drift of every tendon zero
======================  ==============================================================

Rig nuisance in every recording: AR(1) marker noise, 1-4 % of marker samples missing (empty
cells), the tracker lagging the commands by 0.1-0.5 sample, an unknown base registration (offset
and rotation), bending and tendon stiffness off the description, a tip-marker offset error.

What is *not* independent: the Cosserat model is the product's own (its bugs are shared with
``crp statics``), the robot and the protocol families follow :mod:`diagnosis_generator`, and the
same team wrote both. It is independent of the diagnosis's kernel and of the effect library's forms.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.datasets.format import Dataset, Marker, Meta, Mount, Trial, write_dataset
from planner.validation import diagnosis_generator as disk

EFFECTS = disk.EFFECTS + ("drive_damping",)
OUTSIDE = ("tether", "drift")
TENSION_EFFECTS = tuple(e for e in EFFECTS if e != "tendon_elasticity")   # a tension drive has no stretch
DT = 0.25                    # s, sample interval
SUBSTEPS = 8                 # implicit-Euler steps a sample for the viscous drive
STRIDE = 4                   # rod solves every STRIDE samples along straight ramps; markers interpolated
T_MAX = 55.0                 # N, below the description's max_tension
TENDON_TOL = 2e-8            # m, tendon fixed point: the tip moves ~100 x a tendon error (0.002 mm)
NOISE = 1.5e-4               # m, marginal marker noise per axis
MOUNTS = disk.MOUNTS
TETHER_ANCHOR = np.array([0.03, 0.0, 0.19])   # m, base frame: where the out-of-library cord is tied
AMP = {"tension": np.array([3.5, 3.5, 3.5, 2.5, 2.5, 2.5]), "displacement": np.full(6, 0.005)}


@dataclass
class Case:
    """One recording: its truth, its seed and whether it is for tuning or testing."""

    name: str
    effects: tuple[str, ...]
    actuation: str = "displacement"
    seed: int = 0
    role: str = "test"
    protocol: str = "rich"
    noise: float = NOISE
    info: dict = field(default_factory=dict)

    @property
    def noise_floor_m(self) -> float:
        return self.noise * math.sqrt(3)


# ---------------------------------------------------------------------------------------------
# protocol: smooth command streams sampled at DT (~1000 samples)


def _knots(values: list[float], seconds: list[float]) -> np.ndarray:
    """A piecewise-linear profile through ``values`` with ``seconds`` between them, sampled at DT."""
    t = np.concatenate([[0.0], np.cumsum(seconds)])
    return np.interp(np.arange(0.0, t[-1] + 1e-9, DT), t, values)


def protocol() -> list[tuple[str, str, str, np.ndarray]]:
    """(trial id, pattern, mount, unit commands (K, 6) in [-1, 1]) for both mounts."""
    n = len(disk.ANGLES)
    loop = _knots([0, 1.0, 0.45, 0.75, 0.0, 0.0], [2.0, 1.2, 0.8, 1.8, 0.6])     # a minor loop at two levels
    trials = []
    for mount in MOUNTS:
        tag = mount[:3]
        for i in range(n):
            q = np.zeros((len(loop), n))
            q[:, i] = loop
            trials.append((f"{tag}-ramp{i + 1}", "ramp", mount, q))
        for a, b in ((0, 1), (3, 4)):
            q = np.zeros((len(loop), n))
            q[:, a] = q[:, b] = 0.8 * loop
            trials.append((f"{tag}-pair{a + 1}{b + 1}", "pair", mount, q))
        for sec in (0, 1):
            prof = _knots([0, 0.7, 0.7, 0.0, 0.0], [2.0, 0.8, 2.0, 0.6])
            q = np.zeros((len(prof), n))
            q[:, 3 * sec:3 * sec + 3] = prof[:, None]
            trials.append((f"{tag}-all{sec + 1}", "all-same", mount, q))
        for sec, speed in ((0, 1.0), (1, 1.8)):
            phase = np.cumsum(np.full(int(40 / speed), 2 * np.pi / int(40 / speed)))
            q = np.zeros((len(phase) + 2, n))
            for k in range(3):
                q[1:-1, 3 * sec + k] = 0.7 * np.cos(phase - disk.ANGLES[3 * sec + k])
            q[0] = 0.5 * q[1]
            trials.append((f"{tag}-circle{sec + 1}", "circle", mount, np.maximum(q, 0.0)))
        for k, (i, frac) in enumerate(((0, 0.85), (4, 0.9))):
            prof = _knots([0, frac, frac, 0.0, 0.0], [0.8, 7.0, 0.8, 1.0])
            q = np.zeros((len(prof), n))
            q[:, i] = prof
            trials.append((f"{tag}-hold{k + 1}", "hold", mount, q))
        for i in (1, 5):
            q = np.zeros((len(loop), n))
            q[:, i] = loop
            trials.append((f"{tag}-ramp{i + 1}-rep2", "ramp", mount, q))
    return trials


# ---------------------------------------------------------------------------------------------
# effect forms (on the sample stream)


def soft_play(x: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Gear play with a soft engagement: the output moves with the input at the gain
    ``(1 + tanh((z - w/2) / (w/8))) / 2`` where ``z`` is how far the input leads the output in the
    direction of motion (rate independent, from rest, sub-stepped)."""
    y = np.zeros_like(x)
    xp, yp = np.zeros(x.shape[1]), np.zeros(x.shape[1])
    for k in range(len(x)):
        dx = x[k] - xp
        nsub = max(1, int(np.max(np.ceil(np.abs(dx) / (0.05 * width)))))
        for _ in range(nsub):
            z = np.sign(dx) * (xp + dx / nsub - yp)
            yp = yp + dx / nsub * 0.5 * (1 + np.tanh((z - 0.5 * width) / (0.125 * width)))
            xp = xp + dx / nsub
        y[k] = yp
    return y


def viscous_drive(x: np.ndarray, tau: float) -> np.ndarray:
    """A drive with viscous damping b in series with its stiffness k (tau = b / k): b dy/dt = k (x - y),
    by implicit Euler on SUBSTEPS sub-intervals of each sample (x linear in between), from the
    trial's first sample at rest."""
    h = DT / SUBSTEPS
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, len(x)):
        yk = y[k - 1]
        for j in range(1, SUBSTEPS + 1):
            yk = (yk + h / tau * (x[k - 1] + (x[k] - x[k - 1]) * j / SUBSTEPS)) / (1.0 + h / tau)
        y[k] = yk
    return y


def dahl(v: np.ndarray, mu: float, floor: float, sigma: float = 2.0) -> np.ndarray:
    """Dahl friction force driven by ``v`` (a tension-like stream, N): dF/dv = sigma (1 - F sgn(dv)
    / Fc) with the Coulomb level Fc = mu max(v, 0) + floor (a band that grows with load)."""
    F = np.zeros_like(v)
    f = np.zeros(v.shape[1])
    for k in range(1, len(v)):
        dv = v[k] - v[k - 1]
        fc = mu * np.maximum(v[k], 0.0) + floor
        f = np.clip(f + sigma * dv * (1 - f * np.sign(dv) / fc), -fc, fc)
        F[k] = f
    return F


def hardening_stretch(T: np.ndarray, k: np.ndarray, x_h: float | None) -> np.ndarray:
    """Tendon elongation under T: linear T/k, or the root of T = k x (1 + x / x_h)."""
    T = np.maximum(T, 0.0)
    if x_h is None:
        return T / k
    return 0.5 * x_h * (np.sqrt(1 + 4 * T / (k * x_h)) - 1)


def ar1(rng: np.random.Generator, shape: tuple, sigma: float, phi: float) -> np.ndarray:
    """Coloured (AR(1)) noise along axis 0 with marginal standard deviation ``sigma``."""
    w = rng.normal(0.0, sigma * math.sqrt(1 - phi ** 2), shape)
    e = np.empty(shape)
    e[0] = rng.normal(0.0, sigma, shape[1:])
    for k in range(1, shape[0]):
        e[k] = phi * e[k - 1] + w[k]
    return e


# ---------------------------------------------------------------------------------------------
# the truth of a case


@dataclass
class Truth:
    bending: np.ndarray
    k_tendon: np.ndarray
    params: dict = field(default_factory=dict)
    gravity_scale: float = 0.0
    x_h: float | None = None
    zero: np.ndarray | None = None
    play: np.ndarray | None = None
    mu: float = 0.0
    creep: tuple = ()
    tether: float = 0.0
    drift: np.ndarray | None = None
    damping: float = 0.0


def make_truth(case: Case, rng: np.random.Generator) -> Truth:
    tension = case.actuation == "tension"
    tr = Truth(bending=rng.uniform(0.8, 1.25, 2), k_tendon=disk.K_TENDON * rng.uniform(0.9, 1.1, 6))
    unit = 1.0 if tension else 1e-3                  # N or mm-scale for zero offsets and play
    for e in case.effects:
        if e == "gravity":
            tr.gravity_scale = rng.uniform(2.0, 4.0)
        elif e == "tendon_friction":
            tr.mu = rng.uniform(0.08, 0.18)
        elif e == "tendon_elasticity":
            tr.k_tendon = tr.k_tendon * rng.uniform(0.45, 0.65)
            tr.x_h = rng.uniform(1.0e-3, 2.5e-3)
        elif e == "axial_compression":
            tr.params["axial_scale"] = np.full(2, rng.uniform(1000.0, 2000.0) / (disk.E_MOD * math.pi * disk.R_BB ** 2))
        elif e == "backlash":
            tr.play = (rng.uniform(0.4, 0.7) if tension else rng.uniform(0.35e-3, 0.6e-3)) * rng.uniform(0.9, 1.1, 6)
        elif e == "creep":
            tr.creep = ((rng.uniform(0.08, 0.12), rng.uniform(1.0, 2.5)),
                        (rng.uniform(0.06, 0.1), rng.uniform(6.0, 12.0)))
        elif e == "calibration_offset":
            common = rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 0.8, 2) * unit
            tr.zero = np.repeat(common, 3) + rng.normal(0, 0.03 * unit, 6)
        elif e == "tether":
            tr.tether = rng.uniform(1.0, 2.0)
        elif e == "drive_damping":
            tr.damping = rng.uniform(0.6, 1.2)
        elif e == "drift":
            tr.drift = rng.uniform(0.5, 0.9, 6) * unit * rng.choice([-1.0, 1.0])
        else:
            raise ValueError(f"unknown independent-generator effect {e!r}")
    return tr


# ---------------------------------------------------------------------------------------------
# simulation


class Rod:
    """The Cosserat rod under tensions, at the marker stations, warm-started sample to sample."""

    def __init__(self, truth: Truth, description: str):
        from robots.description import load_robot
        from robots.models import get_model

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "robot.toml"
            path.write_text(description)
            self.robot = load_robot(str(path))
        self.model = get_model("cosserat", self.robot, actuation="tension")
        self.params = {"bending_scale": truth.bending, **truth.params}
        if truth.gravity_scale:
            self.params["gravity_scale"] = truth.gravity_scale
        self.truth = truth
        base = self._shortening(np.zeros(6))
        self.compliance = np.stack([self._shortening(np.eye(6)[i]) - base for i in range(6)], axis=1)   # m/N

    def _shortening(self, T: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.forward(T, params=self.params).info["tendon_displacements"])

    def solve(self, T: np.ndarray, g: np.ndarray, anchor_pull: np.ndarray | None):
        from robots.models.loads import Loads

        gravity = np.asarray(g, float) if self.truth.gravity_scale else None
        loads = Loads.tip(self.robot.length, tuple(anchor_pull)) if anchor_pull is not None else None
        return self.model.forward(np.clip(T, 0.0, T_MAX), params=self.params, gravity=gravity, loads=loads)

    @staticmethod
    def markers(shape, stations: list[float], offsets: list[np.ndarray]) -> np.ndarray:
        out = []
        for s, off in zip(stations, offsets):
            i = int(np.argmin(np.abs(shape.s - s)))
            out.append(shape.positions[i] + shape.rotations[i] @ off)
        return np.stack(out)


def _drive(case: Case, truth: Truth, u: np.ndarray, t: np.ndarray) -> np.ndarray:
    """What the drive delivers from the commands (zero, drift, play), on every sample."""
    x = u.copy()
    if truth.zero is not None:
        x = x + truth.zero
    if truth.drift is not None:
        x = x + truth.drift * (1 - np.exp(-t / 90.0))[:, None]
    if truth.play is not None:
        x = soft_play(x, truth.play)
    if truth.damping:
        x = viscous_drive(x, truth.damping)
    return x


def _trial_markers(case: Case, truth: Truth, rod: Rod, x: np.ndarray, g: np.ndarray, offsets) -> np.ndarray:
    """Marker positions (K, 2, 3) of one trial from the drive output ``x`` (every sample); the rod
    is solved where the drive output bends (knots, circles, play) and every STRIDE samples along
    straight stretches, the markers interpolated in between (a constant command is exact)."""
    tension = case.actuation == "tension"
    k_eff = np.ones(6) if tension else 0.5 * truth.k_tendon            # tension-like stream for friction
    F = dahl(np.maximum(x, 0.0) * k_eff, truth.mu, 0.05) if truth.mu else np.zeros_like(x)
    bends = np.flatnonzero(np.any(np.abs(np.diff(x, 2, axis=0)) > 1e-6 * np.max(np.abs(x) + 1e-12), axis=1)) + 1
    solve_at = sorted(set(range(0, len(x), STRIDE)) | {len(x) - 1} | set(bends.tolist()))
    T_in, tip = np.zeros(6), np.zeros(3)
    chain = np.zeros((len(truth.creep), 6))                           # Maxwell-chain states (N)
    P = np.zeros((len(solve_at), 2, 3))
    J = rod.compliance + np.diag(1.0 / truth.k_tendon)                # Newton matrix of the tendon fixed point
    for j, k in enumerate(solve_at):
        pull = truth.tether * (TETHER_ANCHOR - tip) if truth.tether else None
        creep = sum(a * y for (a, _), y in zip(truth.creep, chain)) if truth.creep else 0.0
        if tension:
            T_in = np.maximum(x[k], 0.0)
            shape = rod.solve(T_in - F[k] + creep, g, pull)
        else:
            for _ in range(12):                                   # q = path(T_distal) + stretch(T_drive)
                shape = rod.solve(T_in - F[k] + creep, g, pull)
                r = x[k] - np.asarray(shape.info["tendon_displacements"]) - \
                    hardening_stretch(T_in, truth.k_tendon, truth.x_h)
                on = (T_in > 0) | (r > 0)                         # a slack tendon stays slack
                if not on.any() or np.max(np.abs(r[on])) < TENDON_TOL:
                    break
                T_in[on] = np.clip(T_in[on] + np.linalg.solve(J[np.ix_(on, on)], r[on]), 0.0, T_MAX)
        if truth.creep:
            step = (solve_at[j + 1] - k) * DT if j + 1 < len(solve_at) else DT
            for c, (_, tau) in enumerate(truth.creep):
                chain[c] = T_in - F[k] + (chain[c] - T_in + F[k]) * math.exp(-step / tau)
        P[j] = rod.markers(shape, [disk.L_SEC, 2 * disk.L_SEC], offsets)
        tip = P[j, 1]
    idx = np.arange(len(x), dtype=float)
    return np.stack([[np.interp(idx, solve_at, P[:, m, a]) for a in range(3)] for m in range(2)]).transpose(2, 0, 1)


def _lagged(Y: np.ndarray, lag: float) -> np.ndarray:
    """What a tracker ``lag`` samples late sees (linear interpolation, held at the trial start)."""
    idx = np.clip(np.arange(len(Y)) - lag, 0.0, None)
    lo = np.floor(idx).astype(int)
    hi = np.minimum(lo + 1, len(Y) - 1)
    w = (idx - lo)[:, None, None]
    return (1 - w) * Y[lo] + w * Y[hi]


def simulate(case: Case, out: str | Path) -> Path:
    """Write the case's recording as a crp-dataset/1 directory (with robot.toml) and return it."""
    rng = np.random.default_rng(case.seed)
    truth = make_truth(case, rng)
    description = disk.description_toml("indep-tdcr").replace('mode = "displacement"', f'mode = "{case.actuation}"')
    rod = Rod(truth, description)
    offsets = [np.zeros(3), np.array([0.0, 0.0, 0.006 + rng.normal(0, 0.001)])]
    amp = AMP[case.actuation]
    lag = rng.uniform(0.1, 0.5)
    t0, rows = 0.0, {"trial": [], "t": [], "mount": [], "u": [], "p": []}
    for tid, _, mount, unit in protocol():
        u = unit * amp
        t = t0 + DT * np.arange(len(u))
        t0 = t[-1] + 5.0
        x = _drive(case, truth, u, t)
        rod.model.forget_warm_start()
        P = _lagged(_trial_markers(case, truth, rod, x, MOUNTS[mount], offsets), lag)
        for key, val in (("trial", [tid] * len(u)), ("t", t), ("mount", [mount] * len(u)), ("u", u), ("p", P)):
            rows[key].append(val)
    P = np.concatenate(rows["p"])
    axis = rng.normal(size=3)
    Rreg = disk._rot(axis / np.linalg.norm(axis) * rng.uniform(0.05, 0.3))
    treg = np.array([0.1, -0.05, 0.3]) + rng.normal(0, 0.02, 3)
    Y = P @ Rreg.T + treg + ar1(rng, P.shape, case.noise, rng.uniform(0.5, 0.85))
    missing = rng.random(Y.shape[:2]) < rng.uniform(0.01, 0.04)
    Y[missing] = np.nan
    meta = Meta(robot="robot.toml", actuation=case.actuation, name=case.name,
                markers=(Marker("mid", disk.L_SEC), Marker("tip", 2 * disk.L_SEC, (0.0, 0.0, 0.006))),
                mounts=tuple(Mount(m, tuple(g)) for m, g in MOUNTS.items()),
                trials=tuple(Trial(tid, pattern=pattern) for tid, pattern, _, _ in protocol()),
                source=f"planner.validation.independent_generator seed {case.seed} ({case.role})")
    n = len(Y)
    ds = Dataset(meta=meta, sample=np.arange(n), trial=np.array(sum(rows["trial"], [])), t=np.concatenate(rows["t"]),
                 act=np.concatenate(rows["u"]), markers={"mid": Y[:, 0], "tip": Y[:, 1]},
                 mount=np.array(sum(rows["mount"], [])))
    case.info = {"samples": n, "trials": len(meta.trials), "lag_samples": lag, "missing_pct": 100 * missing.mean(),
                 "noise_floor_m": case.noise_floor_m}
    return write_dataset(ds, out, {"robot.toml": description})


# ---------------------------------------------------------------------------------------------
# the case set

SEED_BASE = {"tuning": 300000, "test": 400000}
#: the --quick subset: the tension dead band and the creep of a displacement drive (misses of issue 14)
QUICK = ("tension-backlash", "displacement-creep")
PAIRS = {"tension": (("gravity", "tendon_friction"), ("backlash", "creep")),
         "displacement": (("tendon_elasticity", "creep"), ("axial_compression", "creep"))}


def case_set(role: str = "test", quick: bool = False, replicates: int = 2) -> list[Case]:
    """Singles (every library effect in every actuation it can appear in), pairs, no-effect and
    out-of-library cases of one role, with seeds disjoint between roles."""
    base = SEED_BASE[role]
    cases = []
    for m, act in enumerate(("tension", "displacement")):
        names = TENSION_EFFECTS if act == "tension" else EFFECTS
        for r in range(replicates):
            seed = base + 10 * m + r
            cases += [Case(f"{role}-{act}-{e}-{r}", (e,), act, seed + 1000 * (k + 1), role)
                      for k, e in enumerate(names)]
            cases += [Case(f"{role}-{act}-{'+'.join(p)}-{r}", p, act, seed + 20000 + 100 * k, role)
                      for k, p in enumerate(PAIRS[act])]
            cases += [Case(f"{role}-{act}-none-{r}", (), act, seed + 30000, role),
                      Case(f"{role}-{act}-{OUTSIDE[m]}-{r}", (OUTSIDE[m],), act, seed + 40000, role)]
    if quick:
        return [c for c in cases if c.name in {f"{role}-{name}-0" for name in QUICK}]
    return cases
