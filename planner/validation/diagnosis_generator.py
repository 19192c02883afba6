"""Synthetic recordings with a hidden effect, for checking the sim-to-real diagnosis.

The simulated robot is *not* the diagnosis's model with its own effects switched on: it is a
discrete-disk tendon robot (pseudo-rigid links between disks, 2-DOF elastic joints, tendons through
holes in every disk, forces and moments balanced joint by joint) solved by a batch Newton method,
with its effects written in forms the effect library does not use:

======================  ===========================================  ================================
effect                  here (generator)                             library (robots/effects)
======================  ===========================================  ================================
gravity                 point masses on the disks                    masses lumped on arcs (pcc)
tendon_friction         a capstan with its own stick band at the     one band on the actuation
                        entry guide and at every disk (wrap = the    (play in load space), wrap
                        local bend): the tendon slips disk by disk   from the section end angle
tendon_elasticity       softer, stiffening T = k x sqrt(1 + x/x_h)    linear k with quadratic hardening
axial_compression       each link shortens with its local tension    global strain ~ total tension
backlash                smooth-cornered dead band (soft mesh), a     sharp play operator, one width
                        different width per drive
creep                   two-term Prony series on the joint angles    one exponential on the commands
calibration_offset      per-tendon encoder zero (shared slack loop   one offset per section
                        + scatter)
(outside the library)   an elastic tether pulling the tip            -
======================  ===========================================  ================================

Every case also has marker noise, an unknown registration of the tracker, a wrong backbone
stiffness (and tendon stiffness) in the description, and a marker-offset error.
The protocol: ramps up and down of every tendon, pairs, all-three pulls, circles, holds, two
mounts and replicates (``rich``), loading-only ramps on one mount (``poor``), or the rich trials at a
small amplitude on one mount (``weak``). Every case has a role: ``tuning`` (the seeds issue 10 was
tuned on) or ``test`` (disjoint seeds, the ones ``crp validate diagnosis`` reports).

This generator was written beside the effect library, by the same authors and to test it: its
formulations differ on purpose, but it is not an independent reference of the physics (no
measured robot stands behind it). It checks that the diagnosis names a withheld effect, not that
the effect library describes real hardware. Used by ``crp validate diagnosis``,
``crp bench diagnose`` and the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

EFFECTS = ("gravity", "tendon_friction", "tendon_elasticity", "axial_compression", "backlash", "creep",
           "calibration_offset")
OUTSIDE = "tether"

L_SEC = 0.1
N_DISK_SEC = 8
RADIUS = 0.005
E_MOD = 50e9
R_BB = 0.0006
K_TENDON = 3000.0
DISK_MASS = 0.00025
ANGLES = [0.0, 2 * math.pi / 3, 4 * math.pi / 3, math.pi / 3, math.pi, 5 * math.pi / 3]
MOUNTS = {"horizontal": (0.0, -9.81, 0.0), "hanging": (0.0, 0.0, 9.81)}
WEAK_SCALE = 0.12            # the ``weak`` protocol: the rich one at this share of the amplitude, one mount
TEST_SEED_BASE = 200000      # test seeds: the tuning seed + this (the tuning seeds are those issue 10 was tuned on)


def description_toml(name: str = "gen-tdcr") -> str:
    """The robot description the diagnosis is given (nominal values, no effect parameters)."""
    lines = [f'name = "{name}"', 'kind = "tendon-rod"',
             'description = "synthetic two-section, six-tendon TDCR (diagnosis generator)"',
             'gravity = [0.0, 0.0, 0.0]', "", "[backbone]", f"length = {2 * L_SEC}", f"outer_radius = {R_BB}",
             f"youngs_modulus = {E_MOD}", "density = 6450.0", "", "[actuation]", 'mode = "displacement"']
    for i, a in enumerate(ANGLES):
        sec = i // 3
        lines += ["", "[[tendons]]", f'name = "s{sec + 1}_t{i % 3 + 1}"', f"offset = {RADIUS}", f"angle = {a!r}",
                  f"end = {L_SEC * (sec + 1)}", "max_tension = 60.0", "max_displacement = 0.02",
                  f"stiffness = {K_TENDON}"]
    for d in range(1, 2 * N_DISK_SEC + 1):
        lines += ["", "[[disks]]", f"s = {d * L_SEC / N_DISK_SEC!r}", f"mass = {DISK_MASS}", "radius = 0.008"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# the discrete-disk robot


def _rot(w: np.ndarray) -> np.ndarray:
    """Rotation matrices exp([w]x) for rotation vectors w (..., 3)."""
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -w[..., 2], w[..., 1]
    K[..., 1, 0], K[..., 1, 2] = w[..., 2], -w[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -w[..., 1], w[..., 0]
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1 - np.cos(ths)) / ths ** 2)
    return np.eye(3) + a * K + b * (K @ K)


@dataclass
class Truth:
    """Hidden physical parameters of one simulated robot."""

    stiffness: np.ndarray                   # EI per section, N m^2
    k_tendon: np.ndarray                    # per tendon, N/m
    mass: float = 0.0                       # per disk, kg
    mu: float = 0.0                         # capstan coefficient at each disk
    mu_guide: float = 0.0                   # mu * wrap of the guide where the tendon enters the robot
    toe: bool = False                       # stiffening tendons
    axial_EA: float = E_MOD * math.pi * R_BB ** 2   # N, link axial stiffness (the described rod)
    backlash: np.ndarray | None = None      # per tendon dead-band half-width, m
    creep: tuple = ()                       # ((a, tau), ...) Prony terms on the joint angles
    zero: np.ndarray | None = None          # per tendon encoder zero error, m
    tether: float = 0.0                     # N/m, tip tether stiffness
    anchor: tuple = (0.03, 0.0, 0.19)


class DiskRobot:
    def __init__(self, truth: Truth) -> None:
        self.truth = truth
        self.J = 2 * N_DISK_SEC
        self.ell = L_SEC / N_DISK_SEC
        self.n = len(ANGLES)
        self.end = np.array([N_DISK_SEC if i < 3 else 2 * N_DISK_SEC for i in range(self.n)])
        self.hole = RADIUS * np.stack([np.cos(ANGLES), np.sin(ANGLES), np.zeros(self.n)], axis=1)   # (n, 3)
        sec = np.repeat([0, 1], N_DISK_SEC)
        self.K = truth.stiffness[sec] / self.ell                                                     # (J,)
        self.cross = np.array([[j + 1 <= self.end[i] for j in range(self.J)] for i in range(self.n)])   # (n, J)

    def kinematics(self, W: np.ndarray, ell: np.ndarray):
        """Disk centres p (N, J+1, 3), frames R (N, J+1, 3, 3), joint points c and mid frames."""
        N = W.shape[0]
        p = np.zeros((N, self.J + 1, 3))
        R = np.zeros((N, self.J + 1, 3, 3))
        R[:, 0] = np.eye(3)
        c = np.zeros((N, self.J, 3))
        Rm = np.zeros((N, self.J, 3, 3))
        w3 = np.zeros((N, 3))
        for j in range(self.J):
            w3[:, 0], w3[:, 1] = W[:, j, 0], W[:, j, 1]
            half = 0.5 * ell[:, j, None]
            c[:, j] = p[:, j] + R[:, j, :, 2] * half
            Rm[:, j] = R[:, j] @ _rot(0.5 * w3)
            R[:, j + 1] = R[:, j] @ _rot(w3)
            p[:, j + 1] = c[:, j] + R[:, j + 1, :, 2] * half
        return p, R, c, Rm

    def _tension_law(self, x: np.ndarray) -> np.ndarray:
        eps = 2e-5
        xs = 0.5 * (x + np.sqrt(x * x + eps * eps))
        if self.truth.toe:
            x_h = 0.002
            return self.truth.k_tendon * xs * np.sqrt(1.0 + xs / x_h)
        return self.truth.k_tendon * xs

    def residual(self, W: np.ndarray, q: np.ndarray, T_prev: np.ndarray | None, g: np.ndarray, ell: np.ndarray):
        """Joint moment balance (N, J, 2) and the segment tensions (N, J, n).

        Tendons run in smooth channels through the disks: crossing joint j (rotation vector
        w = (wx, wy) in the joint's frame) a tendon at hole (rx, ry) shortens by rx wy - ry wx and
        applies the moment T (-ry, rx) (a Rucker-Webster point moment). With friction, each guide and
        disk is a capstan with its own stick band: the tension past it stays where it was at the
        previous sample (``T_prev``) unless that leaves [T_in e^(-mu w), T_in e^(+mu w)] (w: the wrap
        there, the local bend; for the entry guide a fixed mu_guide), so the tendon slips disk by disk."""
        tr = self.truth
        N = W.shape[0]
        mask = self.cross.T[None]                                                    # (1, J, n)
        rx, ry = self.hole[:, 0], self.hole[:, 1]
        geo = W[:, :, 1:2] * rx[None, None, :] - W[:, :, 0:1] * ry[None, None, :]    # (N, J, n)
        short = np.sum(np.where(mask, geo + (self.ell - ell)[:, :, None], 0.0), axis=1)
        T0 = self._tension_law(q - short)                                            # (N, n) at the drive
        T = np.empty((N, self.J, self.n))
        if T_prev is not None and (tr.mu > 0 or tr.mu_guide > 0):
            # only tendons whose drive has moved slide through the routing; a tendon held at its
            # drive is stretched alike along its path by the bend, so it sticks (transmits T0)
            driven = self.driven if getattr(self, "driven", None) is not None else np.ones_like(T0, dtype=bool)
            mg = tr.mu_guide
            T[:, 0] = np.where(driven, np.clip(T_prev[:, 0], T0 * math.exp(-mg), T0 * math.exp(mg)), T0)
            bend = np.sqrt(np.sum(W * W, axis=2) + 1e-8) - 1e-4                     # (N, J)
            for j in range(1, self.J):
                m = (tr.mu * 0.5 * (bend[:, j - 1] + bend[:, j]))[:, None]
                band = np.clip(T_prev[:, j], T[:, j - 1] * np.exp(-m), T[:, j - 1] * np.exp(m))
                T[:, j] = np.where(driven, band, T[:, j - 1])
        else:
            T[:] = T0[:, None, :]
        T = np.where(mask, T, 0.0)
        local = np.stack([-np.sum(T * ry, axis=2), np.sum(T * rx, axis=2)], axis=2)  # (N, J, 2)
        if tr.mass > 0 or tr.tether > 0:
            p, R, c, Rm = self.kinematics(W, ell)
            M = np.zeros((N, self.J, 3))
            if tr.mass > 0:
                mg = tr.mass * g
                suffix_p = np.cumsum(p[:, ::-1][:, :-1], axis=1)[:, ::-1]            # sum_{d >= j+1} p_d
                count = np.arange(self.J, 0, -1)[None, :, None]
                M += np.cross(suffix_p - count * c, mg[:, None, :])
            if tr.tether > 0:
                Ft = -tr.tether * (p[:, -1] - np.asarray(tr.anchor))
                M += np.cross(p[:, -1][:, None, :] - c, Ft[:, None, :])
            local = local + np.einsum("njba,njb->nja", Rm, M)[..., :2]
        res = self.K[None, :, None] * W - local
        return res, T

    def solve(self, q: np.ndarray, T_prev: np.ndarray | None, g: np.ndarray, tol: float = 1e-11, iters: int = 120,
              W0: np.ndarray | None = None, ell0: np.ndarray | None = None):
        """Equilibria of N samples: joint rotations (N, J, 2), segment tensions."""
        N = q.shape[0]
        W = np.zeros((N, self.J, 2)) if W0 is None else W0.copy()
        ell = np.full((N, self.J), self.ell) if ell0 is None else ell0.copy()
        dim = 2 * self.J
        h = 1e-7
        for it in range(iters):
            res, T = self.residual(W, q, T_prev, g, ell)
            d_ell = 0.0
            if np.isfinite(self.truth.axial_EA):
                # damped fixed point of the link lengths (a plain update diverges when the
                # backbone is soft against the tendons)
                target = self.ell * (1.0 - np.sum(T, axis=2) / self.truth.axial_EA)
                d_ell = float(np.max(np.abs(target - ell)))
                kappa = float(np.max(self.truth.k_tendon)) * 2 * L_SEC * 3 / self.truth.axial_EA
                w = 1.0 / (1.0 + kappa)           # relaxation that cancels the feedback of the tensions
                ell = (1 - w) * ell + w * target
                res, T = self.residual(W, q, T_prev, g, ell)
            r = res.reshape(N, dim)
            Jm = np.empty((N, dim, dim))
            for k in range(dim):
                Wp = W.reshape(N, dim).copy()
                Wp[:, k] += h
                rp, _ = self.residual(Wp.reshape(N, self.J, 2), q, T_prev, g, ell)
                Jm[:, :, k] = (rp.reshape(N, dim) - r) / h
            step = -np.linalg.solve(Jm, r[..., None])[..., 0]
            norm0 = np.linalg.norm(r, axis=1)
            t = np.ones(N)
            for _ in range(12):
                trial = W.reshape(N, dim) + t[:, None] * step
                rt, _ = self.residual(trial.reshape(N, self.J, 2), q, T_prev, g, ell)
                bad = np.linalg.norm(rt.reshape(N, dim), axis=1) > norm0 * (1 - 1e-4 * t) + 1e-14
                if not bad.any():
                    break
                t = np.where(bad, 0.5 * t, t)
            W = (W.reshape(N, dim) + t[:, None] * step).reshape(N, self.J, 2)
            if np.max(np.abs(t[:, None] * step)) < tol and d_ell < 1e-12:
                break
        self.last_ell = ell
        return W, T

    def markers(self, W: np.ndarray, ell: np.ndarray, stations: list[float], offsets: list[tuple]) -> np.ndarray:
        """Marker positions (N, M, 3) at arc lengths ``stations`` (disk locations) with body offsets."""
        p, R, _, _ = self.kinematics(W, ell)
        out = []
        for s, off in zip(stations, offsets):
            d = int(round(s / self.ell))
            out.append(p[:, d] + R[:, d] @ np.asarray(off, float))
        return np.stack(out, axis=1)


# ---------------------------------------------------------------------------------------------
# protocol


@dataclass
class TrialPlan:
    id: str
    pattern: str
    mount: str
    q: np.ndarray          # (K, n)


def _ramp(n: int, which: list[int], amp: float, steps: int, hold: int) -> np.ndarray:
    up = np.linspace(0, 1, steps + 1)[1:]
    prof = np.concatenate([up, np.ones(hold), up[::-1][1:], [0.0] * 3])
    q = np.zeros((len(prof), n))
    for i in which:
        q[:, i] = amp * prof
    return q


def protocol(kind: str = "rich", steps: int = 6) -> list[TrialPlan]:
    """Trials of a recording session (commands only): ``rich``, ``poor`` (loading-only ramps on
    one mount) or ``weak`` (the rich trials on one mount at WEAK_SCALE of the amplitude)."""
    n = len(ANGLES)
    amp = [a * (WEAK_SCALE if kind == "weak" else 1.0) for a in (0.006, 0.006, 0.006, 0.008, 0.008, 0.008)]
    plans: list[TrialPlan] = []
    mounts = list(MOUNTS) if kind == "rich" else ["horizontal"]
    for mount in mounts:
        tag = mount[:3]
        for i in range(n):
            if kind == "poor":
                up = np.linspace(0, 1, steps + 1)[1:]
                q = np.zeros((steps + 2, n))
                q[:steps, i] = amp[i] * up
                q[steps:, i] = amp[i]
                plans.append(TrialPlan(f"{tag}-ramp{i + 1}", "ramp-up", mount, q))
                continue
            plans.append(TrialPlan(f"{tag}-ramp{i + 1}", "ramp", mount, _ramp(n, [i], amp[i], steps, 3)))
        if kind == "poor":
            continue
        for a, b in ((0, 1), (3, 4), (1, 2), (4, 5)):
            plans.append(TrialPlan(f"{tag}-pair{a + 1}{b + 1}", "pair", mount,
                                   _ramp(n, [a, b], 0.8 * amp[a], steps, 3)))
        for sec in (0, 1):
            plans.append(TrialPlan(f"{tag}-all{sec + 1}", "all-same", mount,
                                   _ramp(n, [3 * sec, 3 * sec + 1, 3 * sec + 2], 0.7 * amp[3 * sec], steps, 3)))
        for sec in (0, 1):
            phi = np.linspace(0, 2 * np.pi, 4 * steps + 1)
            q = np.zeros((len(phi) + 2, n))
            for k in range(3):
                i = 3 * sec + k
                q[1:-1, i] = 0.7 * amp[i] * np.cos(phi - ANGLES[i])
            q[0] = q[1] * 0.5
            plans.append(TrialPlan(f"{tag}-circle{sec + 1}", "circle", mount, q))
        for k, (i, frac) in enumerate(((0, 0.8), (4, 0.9), (2, 0.6))):
            q = np.zeros((4 + 16 + 4, n))
            q[:4, i] = amp[i] * frac * np.linspace(0.25, 1, 4)
            q[4:20, i] = amp[i] * frac
            q[20:, i] = amp[i] * frac * np.linspace(0.75, 0, 4)
            plans.append(TrialPlan(f"{tag}-hold{k + 1}", "hold", mount, q))
        for i in (1, 5):
            plans.append(TrialPlan(f"{tag}-ramp{i + 1}-rep2", "ramp", mount, _ramp(n, [i], amp[i], steps, 3)))
    return plans


# ---------------------------------------------------------------------------------------------
# hidden actuator-side effects


def _smooth_backlash(x: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Soft-mesh dead band: the output follows with gain g(z) = clip(z, 0, 1)^2 where z is how far
    across the band the input is (Duhem type, rate independent), from rest."""
    y = np.zeros_like(x)
    prev_x = np.zeros(x.shape[1])
    prev_y = np.zeros(x.shape[1])
    for k in range(x.shape[0]):
        dx = x[k] - prev_x
        nsub = max(1, int(np.max(np.ceil(np.abs(dx) / (0.05 * widths)))))
        step = dx / nsub
        for _ in range(nsub):
            z = np.sign(step) * (prev_x + step - prev_y) / widths
            prev_y = prev_y + step * np.clip(z, 0.0, 1.0) ** 2
            prev_x = prev_x + step
        y[k] = prev_y
    return y


def _prony(W: np.ndarray, t: np.ndarray, terms) -> np.ndarray:
    """Joint angles with a viscoelastic (Prony series) creep: W + sum a_m lag_tau_m(W)."""
    out = W.copy()
    for a, tau in terms:
        y = np.zeros_like(W[0])
        for k in range(1, len(W)):
            dt = t[k] - t[k - 1]
            e = math.exp(-dt / tau)
            y = W[k] + (y - W[k]) * e
            out[k] += a * y
    return out


# ---------------------------------------------------------------------------------------------
# cases


@dataclass
class Case:
    name: str
    effects: tuple[str, ...]
    seed: int = 0
    protocol: str = "rich"
    steps: int = 6
    noise: float = 1.5e-4
    truth: Truth | None = None
    info: dict = field(default_factory=dict)
    role: str = "tuning"

    @property
    def noise_floor_m(self) -> float:
        return self.noise * math.sqrt(3)


def make_truth(effects: tuple[str, ...], rng: np.random.Generator) -> Truth:
    EI = E_MOD * math.pi / 4 * R_BB ** 4
    tr = Truth(stiffness=EI * rng.uniform(0.75, 1.35, 2),
               k_tendon=np.full(len(ANGLES), K_TENDON * rng.uniform(0.9, 1.1)))
    for e in effects:
        if e == "gravity":
            tr.mass = DISK_MASS * rng.uniform(0.8, 1.4)
        elif e == "tendon_friction":
            tr.mu = rng.uniform(0.05, 0.15)
            tr.mu_guide = rng.uniform(0.15, 0.3)
        elif e == "tendon_elasticity":
            tr.toe = True
            tr.k_tendon = tr.k_tendon * rng.uniform(0.6, 0.8)
        elif e == "axial_compression":
            tr.axial_EA = rng.uniform(1000.0, 2000.0)
        elif e == "backlash":
            tr.backlash = rng.uniform(0.35e-3, 0.6e-3) * rng.uniform(0.95, 1.05, len(ANGLES))
        elif e == "creep":
            tr.creep = ((rng.uniform(0.06, 0.1), rng.uniform(1.5, 3.0)),
                        (rng.uniform(0.05, 0.08), rng.uniform(8.0, 15.0)))
        elif e == "calibration_offset":
            common = rng.choice([-1.0, 1.0]) * rng.uniform(0.5e-3, 0.9e-3, 2)
            tr.zero = np.repeat(common, 3) + rng.normal(0, 1.5e-5, len(ANGLES))
        elif e == OUTSIDE:
            tr.tether = rng.uniform(1.5, 2.5)
        else:
            raise ValueError(f"unknown generator effect {e!r}")
    return tr


def simulate(case: Case, out: str | Path) -> Path:
    """Write the case's recording as a crp-dataset/1 directory (with robot.toml) and return it."""
    rng = np.random.default_rng(case.seed)
    truth = case.truth or make_truth(case.effects, rng)
    case.truth = truth
    robot = DiskRobot(truth)
    plans = protocol(case.protocol, case.steps)
    dt = 0.5
    t_clock = 0.0
    Q_cmd, Q_eff, G, T_, trial_of, mount_of, idx = [], [], [], [], [], [], []
    for k, plan in enumerate(plans):
        q = plan.q
        t = t_clock + dt * np.arange(len(q))
        t_clock = t[-1] + 6.0
        qe = q.copy()
        if truth.zero is not None:
            qe = qe + truth.zero
        if truth.backlash is not None:
            qe = _smooth_backlash(qe, truth.backlash)
        Q_cmd.append(q)
        Q_eff.append(qe)
        G.append(np.tile(MOUNTS[plan.mount], (len(q), 1)))
        T_.append(t)
        trial_of += [plan.id] * len(q)
        mount_of += [plan.mount] * len(q)
        idx.append(np.full(len(q), k))
    Qc, Qe, Gm = (np.vstack(a) for a in (Q_cmd, Q_eff, G))
    tt = np.concatenate(T_)
    k_idx = np.concatenate(idx)
    if truth.mu > 0 or truth.mu_guide > 0:
        # friction has memory: step through the trials in parallel, sample by sample
        W = np.zeros((len(Qe), robot.J, 2))
        ell = np.full((len(Qe), robot.J), robot.ell)
        starts = np.array([np.flatnonzero(k_idx == k)[0] for k in range(len(plans))])
        lengths = np.array([len(p.q) for p in plans])
        T_prev = np.zeros((len(plans), robot.J, robot.n))
        W_prev = np.zeros((len(plans), robot.J, 2))
        moved = np.zeros((len(plans), robot.n), dtype=bool)
        for step in range(int(lengths.max())):
            live = np.flatnonzero(lengths > step)
            rows_ = starts[live] + step
            moved[live] |= np.abs(Qc[rows_]) > 1e-12
            robot.driven = moved[live]
            Wk, Tk = robot.solve(Qe[rows_], T_prev[live], Gm[rows_], W0=W_prev[live])
            W[rows_], ell[rows_] = Wk, robot.last_ell
            T_prev[live], W_prev[live] = Tk, Wk
        robot.driven = None
    else:
        W, T = robot.solve(Qe, None, Gm)
        ell = robot.last_ell
    if truth.creep:
        for k in range(len(plans)):
            sel = k_idx == k
            W[sel] = _prony(W[sel], tt[sel], truth.creep)
    stations = [L_SEC, 2 * L_SEC]
    true_offsets = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.006 + rng.normal(0, 0.001))]
    P = robot.markers(W, ell, stations, true_offsets)
    # tracker registration and noise
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    Rreg = _rot(axis * rng.uniform(0.05, 0.3))
    treg = np.array([0.1, -0.05, 0.3]) + rng.normal(0, 0.02, 3)
    Y = P @ Rreg.T + treg + rng.normal(0, case.noise, P.shape)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robot.toml").write_text(description_toml())
    meta = ['format = "crp-dataset/1"', f'name = "{case.name}"', 'robot = "robot.toml"', 'actuation = "displacement"',
            "", "[[markers]]", 'name = "mid"', f"s = {L_SEC}", "", "[[markers]]", 'name = "tip"', f"s = {2 * L_SEC}",
            "offset = [0.0, 0.0, 0.006]"]
    used = sorted(set(mount_of), key=list(MOUNTS).index)
    for m in used:
        meta += ["", "[[mounts]]", f'id = "{m}"', f"gravity = {list(MOUNTS[m])}"]
    for plan in plans:
        meta += ["", "[[trials]]", f'id = "{plan.id}"', f'pattern = "{plan.pattern}"']
    (out / "meta.toml").write_text("\n".join(meta) + "\n")
    header = ["sample", "trial", "t", "mount"] + [f"act_{i + 1}" for i in range(robot.n)] + \
             [f"{m}_{a}" for m in ("mid", "tip") for a in "xyz"]
    lines = [",".join(header)]
    for r in range(len(Qc)):
        vals = [str(r), trial_of[r], repr(float(tt[r])), mount_of[r]] + [repr(float(v)) for v in Qc[r]] + \
               [repr(float(v)) for v in Y[r].reshape(-1)]
        lines.append(",".join(vals))
    (out / "samples.csv").write_text("\n".join(lines) + "\n")
    case.info = {"samples": len(Qc), "trials": len(plans), "noise_floor_m": case.noise * math.sqrt(3)}
    return out


def _seeded(cases: list[Case], role: str) -> list[Case]:
    """The cases with their role; test seeds are disjoint from the tuning seeds."""
    for c in cases:
        c.role = role
        if role == "test":
            c.seed += TEST_SEED_BASE
            c.name = f"test-{c.name}"
    return cases


def single_cases(seeds: range | list[int] = range(1), protocol_kind: str = "rich", steps: int = 6) -> list[Case]:
    return [Case(f"{e}-{s}", (e,), seed=1000 * k + s, protocol=protocol_kind, steps=steps)
            for k, e in enumerate(EFFECTS) for s in seeds]


PAIRS = (("gravity", "tendon_friction"), ("backlash", "creep"), ("calibration_offset", "gravity"),
         ("tendon_elasticity", "axial_compression"), ("creep", "gravity"), ("tendon_friction", "axial_compression"))


def pair_cases(seeds=range(1)) -> list[Case]:
    return [Case(f"{a}+{b}-{s}", (a, b), seed=50000 + 100 * k + s) for k, (a, b) in enumerate(PAIRS) for s in seeds]


def none_cases(seeds=range(1)) -> list[Case]:
    return [Case(f"none-{s}", (), seed=90000 + s) for s in seeds]


def outside_cases(seeds=range(1)) -> list[Case]:
    return [Case(f"{OUTSIDE}-{s}", (OUTSIDE,), seed=95000 + s) for s in seeds]


def weak_cases() -> list[Case]:
    """A protocol too weak for some effects, with loading and unloading (so matched pairs exist):
    whether it shows the effect is judged from the data (:func:`signature_m`)."""
    return [Case(f"weak-{e}-0", (e,), seed=97000 + k, protocol="weak") for k, e in enumerate(("backlash", "creep"))]


def case_set(role: str = "test", quick: bool = False) -> list[Case]:
    """Singles (every library effect), pairs, no-effect, out-of-library and weak-protocol cases of
    one role; ``tuning`` are the seeds the diagnosis was tuned on, ``test`` disjoint ones."""
    if quick:       # a single (the play), the no-effect case and a weak protocol
        cases = [c for c in single_cases([0]) if c.effects == ("backlash",)] + none_cases([0]) + weak_cases()[:1]
    else:
        cases = single_cases([0, 1]) + pair_cases([0]) + none_cases([0, 1]) + outside_cases([0, 1]) + weak_cases()
    return _seeded(cases, role)


def signature_m(case: Case, root: str | Path) -> float:
    """RMS marker difference (m) the case's hidden effects make on its own protocol, noise-free:
    how far the data can show them (the same truth, registration and protocol without them)."""
    from planner.datasets import read_dataset

    full = make_truth(case.effects, np.random.default_rng(case.seed))
    bare = Truth(stiffness=full.stiffness, k_tendon=full.k_tendon)
    ys = []
    for tag, truth in (("with", full), ("without", bare)):
        ds = read_dataset(simulate(Case(case.name, case.effects, case.seed, case.protocol, case.steps, 0.0, truth),
                                   Path(root) / f"{case.name}-{tag}"))
        ys.append(np.concatenate([ds.markers[m] for m in sorted(ds.markers)], axis=1))
    return float(np.sqrt(np.mean(np.sum((ys[0] - ys[1]).reshape(len(ys[0]), -1, 3) ** 2, axis=2))))
