"""Batched Cosserat statics for calibration and diagnosis: every sample of a recording solved in one
call, with exact sensitivities of the stations' positions and frames.

Formulation (chosen by measurement, docs/calibration.md "Cosserat"): single shooting on the base
wrench (and, under displacement actuation, the tendon tensions) of the *same* rod equations as
:class:`robots.models.cosserat.RodProblem`: its :class:`RodEquations`, interval parameters, jumps
(disk weights) and boundary conditions (tip wrench, tension law with slack), on its mesh (split
at the stations). One classical RK4 step per mesh interval; the algebraic strains of each stage by
one pass of the constitutive fixed point from the previous stage (the residual is strain minus
compliance times wrench, a contraction of factor about sum tau r^2 / EI), eight at the base and
where tendons end. The collocation transcription solves thousands of unknowns per sample (a
factorisation costs tens of ms); this one solves 6 + n, and agrees with it to about 1e-9 of the
length on the OpenCR robots.

Everything is one CasADi SX function of (x, theta, u) (x: shooting unknowns, theta: the packed
parameters of :meth:`CosseratModel.parameters`, u: actuation), code-generated and compiled once
(cached, :mod:`solvers.codegen`; the CasADi VM without a compiler) and mapped over the samples
with two threads. Newton runs on all samples at once (batched dense solves, a residual line
search), warm-started from the previous call's state; a cold call walks the rows in order, each
from the last (samples of a trial are close). Sensitivities by the implicit-function theorem:
d out / d theta = d out/d theta - d out/d x (d r/d x)^-1 d r/d theta (one 6 + n factorisation per
sample, one back-substitution per parameter and actuator).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from robots.errors import ModelInputError
from robots.models.base import ParameterLayout
from robots.models.cosserat import stderr_note
from solvers import codegen
from solvers.errors import SolverError

#: bump when the generated functions change shape (part of the compiled library's cache key)
FORMULATION = 1
#: fixed-point passes for the strains at the base and where the set of tendons changes
FIRST_PASSES = 8
#: fixed-point passes for the strains at every other RK stage, from the previous stage's (seed001-tdcr:
#: one leaves 1.4e-6 L from the collocation, two 1e-7 L, three 6e-9 L)
STAGE_PASSES = 2
#: longest RK4 step, fraction of the length (seed001-tdcr: 2.6e-6 L from the collocation with one
#: step per 20 mm interval, 4e-8 L with this; the OpenCR meshes, 6 mm between disks, need no split)
RK_STEP = 1.0 / 24.0
TOL = 1e-10          # max |residual| (dimensionless: force / (EI0 / L0^2), moment / (EI0 / L0))
MAX_ITER = 30
WALKS = 64           # runs of consecutive rows a cold call walks side by side


@dataclass
class BatchState:
    """What a call returns to be passed back as ``warm``: the shooting unknowns per sample, and
    the tendon tensions they imply (the diagnosis's load-dependent effects read them)."""

    x: np.ndarray          # (N, 6 + n) scaled base force, moment [, tensions]
    tensions: np.ndarray   # (N, n) N
    jx: np.ndarray | None = None   # (N, 6 + n, 6 + n) d residual / d x at x (the next Newton's first matrix)


class BatchRod:
    """The shooting functions of one Cosserat model and set of stations (see the module doc)."""

    def __init__(self, model, stations: tuple[float, ...], compiled: bool = True) -> None:
        self.model = model
        self.prob = prob = model.problem()
        self.L = prob.L
        self.stations = tuple(float(s) for s in stations)
        for s in self.stations:
            if not 0.0 <= s <= self.L + 1e-12:
                raise ModelInputError(f"{model.robot.name}: station {s} m outside the backbone [0, {self.L}] m")
        self.n = prob.n_t
        self.displacement = prob.layout.displacement
        self.nx = 6 + (self.n if self.displacement else 0)
        self.layout = ParameterLayout(model.name, model.parameters())
        self.names, self.slices, self.n_theta = self.layout.names, self.layout.slices, self.layout.size
        self.nominal = self.layout.nominal
        self._maps: dict = {}
        x, theta, u = ca.SX.sym("x", self.nx), ca.SX.sym("theta", self.n_theta), ca.SX.sym("u", self.n)
        r, out = self._shoot(x, self._p_of(theta, u))
        self._sym = (x, theta, u, r, out)
        self.f_res = ca.Function("cb_res", [x, theta, u], [r, out])
        self.compiled = False
        if compiled:
            loaded = self._compile(self.f_res)
            if loaded is not None:
                self.f_res, self.compiled = loaded, True
        self._derivatives: dict[str, ca.Function] = {}

    # -- parameters ------------------------------------------------------------------------
    def pack(self, params: dict | None) -> np.ndarray:
        """{name: value} (missing names at nominal) -> the packed vector (order of ``parameters()``)."""
        return self.layout.pack(params)

    def _p_of(self, theta, u):
        """The rod problem's SI parameter vector as an expression of (theta, u): what
        :meth:`CosseratModel.apply_params` does to the nominal vector, symbolically."""
        prob, P = self.prob, self.prob.P
        _, base = self.model.pack(np.zeros(self.n), problem=prob)
        p = ca.SX(ca.DM(base))
        sl = self.slices

        def th(name):
            return theta[sl[name]]

        p[P["act"]] = u
        for keys, name in ((("EIx", "EIy", "GJ"), "bending_scale"), (("EA", "GAx", "GAy"), "axial_scale")):
            for key in keys:
                p[P[key]] = ca.DM(base[P[key]]) * th(name)
        p[P["theta"]] = ca.DM(base[P["theta"]]) + th("tendon_angle_offset")
        p[P["r"]] = ca.DM(base[P["r"]]) * th("tendon_offset_scale")
        p[P["gravity"]] = th("gravity") * th("gravity_scale")
        if self.displacement:
            p[P["k"]] = th("tendon_stiffness")
            p[P["pre"]] = th("pretension")
            p[P["zero"]] = th("tendon_zero")
        return p

    # -- symbolic shooting -----------------------------------------------------------------
    def _grid(self) -> list[tuple[int, float, float]]:
        """(mesh interval, start, end) of every RK4 step, dimensionless: the mesh split at the
        stations and into steps of at most ``RK_STEP``."""
        mesh = self.prob.mesh
        cuts = [s / self.L for s in self.stations]
        out = []
        for k in range(len(mesh) - 1):
            a, b = mesh[k], mesh[k + 1]
            inner = sorted(c for c in cuts if a + 1e-12 < c < b - 1e-12)
            pts = [a, *inner, b]
            for s0, s1 in zip(pts[:-1], pts[1:]):
                m = int(np.ceil((s1 - s0) / RK_STEP - 1e-9))
                edges = np.linspace(s0, s1, m + 1)
                out += [(k, float(e0), float(e1)) for e0, e1 in zip(edges[:-1], edges[1:])]
        return out

    def _shoot(self, x, p):
        """Tip residuals and (position, rotation) at each station, expressions of (x, p)."""
        prob, lay, eq = self.prob, self.prob.layout, self.prob.eq
        ys, zs, ss, qs = ca.SX.sym("y", lay.ny), ca.SX.sym("z", lay.nz), ca.SX.sym("s"), ca.SX.sym("q", eq.q_size)
        g = ca.Function("g", [ys, zs, ss, qs], [zs - eq.g(ys, zs, ss, qs)])
        f = ca.Function("f", [ys, zs, ss, qs], [eq.f(ys, zs, ss, qs)])
        parts = [ca.DM.zeros(3), ca.DM([1, 0, 0, 0]), x[0:6]]
        if self.displacement:
            parts += [x[6:], ca.DM.zeros(self.n)]
        y0 = y = ca.vertcat(*parts)
        z = ca.DM([0, 0, 1, 0, 0, 0]) if lay.nz == 6 else ca.DM.zeros(3)

        def strains(yy, zz, s, q, passes):
            for _ in range(passes):
                zz = g(yy, zz, s, q)
            return zz

        frames: dict[float, tuple] = {}
        if any(abs(s) < 1e-12 for s in self.stations):
            frames[0.0] = (y[0:3], y[3:7])
        last_k, last_active, q = -1, None, None
        for k, a, b in self._grid():
            if k != last_k:
                if k > 0:
                    y = prob._jump(p, k, y)
                q = prob._interval_params(p, k)
                active = tuple(prob.active(k))
                passes = FIRST_PASSES if active != last_active else STAGE_PASSES
                last_k, last_active = k, active
            h = b - a
            z1 = strains(y, z, a, q, passes)
            passes = STAGE_PASSES
            k1 = f(y, z1, a, q)
            z2 = strains(y + h / 2 * k1, z1, a + h / 2, q, passes)
            k2 = f(y + h / 2 * k1, z2, a + h / 2, q)
            z3 = strains(y + h / 2 * k2, z2, a + h / 2, q, passes)
            k3 = f(y + h / 2 * k2, z3, a + h / 2, q)
            z4 = strains(y + h * k3, z3, b, q, passes)
            k4 = f(y + h * k3, z4, b, q)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            z = z4
            frames[round(b * self.L, 12)] = (y[0:3], y[3:7])
        bc = prob._bc(p, y0, y)
        residual = bc[bc.shape[0] - self.nx:]          # tip wrench [, tension law]; base rows hold by construction
        from robots.models.cosserat_equations import quat_to_rot

        pos, rot = [], []
        for s in self.stations:
            key = min(frames, key=lambda c: abs(c - s))
            pk, hk = frames[key]
            pos.append(pk * self.L)
            rot.append(ca.reshape(quat_to_rot(hk), 9, 1))
        return residual, ca.vertcat(*pos, *rot)

    def derivative(self, which: str) -> ca.Function:
        """``jx``: (r, dr/dx) for Newton; ``full``: (r, out, dr/dx, dr/d(theta, u), dout/dx,
        dout/d(theta, u)) for the sensitivities. Built on first use and run in the CasADi VM: their
        generated C (about 20 and 70 times the residual's instructions) takes gcc longer to compile
        than a calibration takes to run on this machine."""
        if which not in self._derivatives:
            x, theta, u, r, out = self._sym
            free = ca.vertcat(theta, u)
            if which == "jx":
                outs = [r, ca.jacobian(r, x)]
            else:   # one sweep for all four blocks (separate jacobian calls would redo the x directions)
                J = ca.jacobian(ca.vertcat(r, out), ca.vertcat(x, free))
                nr, nx = r.shape[0], self.nx
                outs = [r, out, J[:nr, :nx], J[:nr, nx:], J[nr:, :nx], J[nr:, nx:]]
            self._derivatives[which] = ca.Function(f"cb_{which}", [x, theta, u], outs)
        return self._derivatives[which]

    def _compile(self, fun: ca.Function) -> ca.Function | None:
        """The residual generated to C and compiled once (cached by what the code depends on)."""
        key = codegen.cache_key("cosserat_batch", FORMULATION, self.prob.code_key(), self.stations,
                                FIRST_PASSES, STAGE_PASSES, RK_STEP, self.names)
        tag = f"cosserat_batch_{key}"
        return codegen.load_cached(
            tag, [fun.name()], lambda compiler: codegen.build_library([fun], tag, compiler, stderr_note),
            lambda functions: functions[fun.name()], "the batched Cosserat residual", False,
            lambda reason: stderr_note(f"batched Cosserat residual not compiled ({reason}); using the CasADi VM"))

    # -- numerics --------------------------------------------------------------------------
    def _mapped(self, fun: ca.Function, N: int) -> ca.Function:
        key = (fun.name(), N)
        if key not in self._maps:
            if len(self._maps) > 32:
                self._maps.clear()
            self._maps[key] = fun.map(N, "thread", 2)
        return self._maps[key]

    def _call(self, fun: ca.Function, X, TH, U) -> list[np.ndarray]:
        N = X.shape[0]
        outs = self._mapped(fun, N)(X.T, TH.T, U.T)
        outs = outs if isinstance(outs, (list, tuple)) else [outs]
        res = []
        for o in outs:
            a = np.asarray(o)                                         # (rows, N * cols)
            res.append(a.reshape(a.shape[0], N, -1).transpose(1, 0, 2))   # (N, rows, cols)
        return res

    def guess(self, U: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Cold unknowns: the base wrench of the straight rod's weight (the tendons' pull is
        internal to the total wrench), tensions from a tenth of the commanded stretch."""
        X = np.zeros((U.shape[0], self.nx))
        prob, P = self.prob, self.prob.P
        g = theta[self.slices["gravity"]] * theta[self.slices["gravity_scale"]][0]
        _, p = self.model.pack(np.zeros(self.n), problem=prob)
        s = np.array([d.s for d in prob.disks] + [0.5 * self.L])
        mass = np.array(list(p[P["disk_mass"]]) + [float(np.mean(p[P["rhoA"]])) * self.L])
        weight = mass[:, None] * g[None, :]
        X[:, 0:3] = weight.sum(axis=0) / prob.scales.force
        X[:, 3:6] = np.cross(s[:, None] * np.array([0.0, 0.0, 1.0]), weight).sum(axis=0) / prob.scales.moment
        if self.displacement:
            k = theta[self.slices["tendon_stiffness"]]
            pre = theta[self.slices["pretension"]]
            zero = theta[self.slices["tendon_zero"]]
            X[:, 6:] = np.maximum(0.0, pre + 0.1 * k * (U + zero)) / prob.scales.force
        return X

    def newton(self, X: np.ndarray, TH: np.ndarray, U: np.ndarray,
               J: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Quasi-Newton on all rows at once: steps with ``J`` (d r / d x of a nearby point, e.g. the
        last call's; evaluated here when None) updated by Broyden's rule, a row's matrix evaluated
        afresh where the residual stops falling fast, a halving line search on max |r|. Returns
        the unknowns, which rows converged and the matrices."""
        X = X.copy()
        N = X.shape[0]
        jx = self.derivative("jx")
        fresh = np.full(N, J is None)
        if J is None:
            r, J = self._call(jx, X, TH, U)
            r = r[..., 0]
        else:
            J = J.copy()
            r = self._call(self.f_res, X, TH, U)[0][..., 0]
        norm = np.max(np.abs(r), axis=1)
        converged = norm <= TOL
        active = np.flatnonzero(~converged & np.isfinite(norm))
        for _ in range(MAX_ITER):
            if active.size == 0:
                break
            try:
                step = -np.linalg.solve(J[active], r[active][..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = -np.stack([np.linalg.lstsq(J[i], r[i], rcond=None)[0] for i in active])
            t = np.ones(active.size)
            accepted = np.zeros(active.size, dtype=bool)
            r_new = r[active].copy()
            for _ in range(6):
                todo = ~accepted
                trial = X[active[todo]] + t[todo, None] * step[todo]
                rt = self._call(self.f_res, trial, TH[active[todo]], U[active[todo]])[0][..., 0]
                ok = np.max(np.abs(rt), axis=1) < (1 - 1e-4 * t[todo]) * norm[active[todo]]
                r_new[np.flatnonzero(todo)[ok]] = rt[ok]
                accepted[np.flatnonzero(todo)[ok]] = True
                if np.all(accepted):
                    break
                t = np.where(accepted, t, 0.5 * t)
            rows = active[accepted]
            dx = t[accepted, None] * step[accepted]
            dr = r_new[accepted] - r[rows]
            # Broyden: J += (dr - J dx) dx^T / dx^T dx
            J[rows] += np.einsum("ni,nj->nij", dr - np.einsum("nij,nj->ni", J[rows], dx),
                                 dx / np.maximum(np.einsum("ni,ni->n", dx, dx), 1e-300)[:, None])
            slow = np.max(np.abs(r_new[accepted]), axis=1) > 0.25 * norm[rows]
            X[rows] += dx
            r[rows] = r_new[accepted]
            norm[rows] = np.max(np.abs(r[rows]), axis=1)
            fresh[rows] = False
            converged[rows] = norm[rows] <= TOL
            # rows that could not descend, or descend slowly, get a fresh matrix (once in a row)
            renew = np.concatenate([active[~accepted & ~fresh[active]], rows[slow & ~converged[rows]]])
            stuck = active[~accepted & fresh[active]]
            if renew.size:
                rr, Jr = self._call(jx, X[renew], TH[renew], U[renew])
                r[renew], J[renew], fresh[renew] = rr[..., 0], Jr, True
                norm[renew] = np.max(np.abs(r[renew]), axis=1)
                converged[renew] = norm[renew] <= TOL
            active = np.setdiff1d(active[~converged[active]], stuck)
        return X, converged, J

    def solve(self, U: np.ndarray, theta: np.ndarray, warm: BatchState | None) -> tuple[np.ndarray, np.ndarray]:
        """Unknowns of every row: batched Newton from ``warm``; without one, :meth:`walk`; rows
        that still do not converge are walked one by one, each from the last converged row before
        it, with the actuation stepped from that row's to its own when a direct start fails.
        Returns the unknowns and the Newton matrices (near d r / d x)."""
        N = U.shape[0]
        TH = np.tile(theta, (N, 1))
        if warm is not None and warm.x.shape == (N, self.nx):
            X, ok, J = self.newton(warm.x, TH, U, warm.jx)
        else:
            X, ok, J = self.walk(U, TH)
        if ok.all():
            return X, J
        last_x, last_u, last_J = None, None, None
        for i in range(N):
            if ok[i]:
                last_x, last_u, last_J = X[i], U[i], J[i]
                continue
            X[i], ok[i], J[i] = self._recover(U[i], theta, last_x, last_u, last_J)
            if not ok[i]:
                raise SolverError(f"{self.model.robot.name}: batched Cosserat statics did not converge at sample "
                                  f"{i} (actuation {np.round(U[i], 6).tolist()}); the per-sample forward() "
                                  "has load continuation")
            last_x, last_u, last_J = X[i], U[i], J[i]
        return X, J

    def walk(self, U: np.ndarray, TH: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cold start: the rows cut into ``WALKS`` runs of consecutive rows (a recording's rows are
        in time order, so neighbours are close), walked side by side: each step solves the next row
        of every run at once, from its run's last solution and matrix."""
        N = U.shape[0]
        runs = [r for r in np.array_split(np.arange(N), min(WALKS, N)) if r.size]
        X, J = np.zeros((N, self.nx)), np.zeros((N, self.nx, self.nx))
        ok = np.zeros(N, dtype=bool)
        first = np.array([r[0] for r in runs])
        X[first], ok[first], J[first] = self.newton(self.guess(U[first], TH[0]), TH[first], U[first])
        for k in range(1, max(r.size for r in runs)):
            prev = np.array([r[k - 1] for r in runs if r.size > k])
            rows = np.array([r[k] for r in runs if r.size > k])
            X[rows], ok[rows], J[rows] = self.newton(X[prev], TH[rows], U[rows], J[prev])
        return X, ok, J

    def _recover(self, u, theta, x_prev, u_prev, J_prev) -> tuple[np.ndarray, bool, np.ndarray]:
        """One row: Newton from the previous row's solution (and its matrix), then from the cold
        guess, then by stepping the actuation from the previous row's (or from rest) in eight steps."""
        th = theta[None, :]
        starts = [] if x_prev is None else [(x_prev, J_prev[None]), (x_prev, None)]
        starts.append((self.guess(u[None, :], theta)[0], None))
        for x0, J0 in starts:
            x, ok, J = self.newton(x0[None, :], th, u[None, :], J0)
            if ok[0]:
                return x[0], True, J[0]
        if x_prev is None:
            u_prev = self.model.rest_actuation()
            x, ok, J = self.newton(self.guess(u_prev[None, :], theta), th, u_prev[None, :])
            if not ok[0]:
                return x[0], False, J[0]
            x_prev = x[0]
        x0 = x_prev
        for lam in np.linspace(0.125, 1.0, 8):
            x, ok, J = self.newton(x0[None, :], th, (u_prev + lam * (u - u_prev))[None, :])
            if not ok[0]:
                return x0, False, J[0]
            x0 = x[0]
        return x0, True, J[0]

    def frames(self, U, theta, warm: BatchState | None, jacobian: bool):
        """Positions (N, S, 3), frames (N, S, 3, 3), their derivatives (N, S, 3[, 3], P + n: the
        packed parameters, then the actuators) when ``jacobian``, and the state to pass back."""
        U = np.atleast_2d(np.asarray(U, dtype=float))
        if U.shape[1] != self.n or not np.all(np.isfinite(U)):
            raise ModelInputError(f"{self.model.robot.name}: expected finite rows of {self.n} actuation values, "
                                  f"got shape {U.shape}")
        N, S = U.shape[0], len(self.stations)
        X, J = self.solve(U, theta, warm)
        TH = np.tile(theta, (N, 1))
        if not jacobian:
            _, out = self._call(self.f_res, X, TH, U)
            P, R = self._split(out[..., 0], N, S)
            return P, R, None, None, BatchState(X, self.tensions(X, U), J)
        _, out, Rx, Rp, Ox, Op = self._call(self.derivative("full"), X, TH, U)
        dX = -np.linalg.solve(Rx, Rp)                                   # (N, nx, P + n)
        D = Op + np.einsum("nax,nxp->nap", Ox, dX)                      # (N, 12 S, P + n)
        P, R = self._split(out[..., 0], N, S)
        k = D.shape[-1]
        dP = D[:, :3 * S].reshape(N, S, 3, k)
        dR = D[:, 3 * S:].reshape(N, S, 3, 3, k).transpose(0, 1, 3, 2, 4)   # column-major blocks
        return P, R, dP, dR, BatchState(X, self.tensions(X, U), Rx)

    @staticmethod
    def _split(out: np.ndarray, N: int, S: int) -> tuple[np.ndarray, np.ndarray]:
        P = out[:, :3 * S].reshape(N, S, 3)
        R = out[:, 3 * S:].reshape(N, S, 3, 3).transpose(0, 1, 3, 2)
        return P, R

    def tensions(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Tendon tensions (N) of solved rows."""
        if self.displacement:
            return X[:, 6:] * self.prob.scales.force
        return np.asarray(U, dtype=float).copy()

