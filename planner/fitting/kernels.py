"""Mechanics kernels: a model evaluated on a whole block of samples, returning positions and frames
at fixed arc lengths with their derivatives with respect to the *roles* the diagnosis fits
(backbone stiffness per section, gravity, tendon compliance and hardening) and to the actuation
(through which the input-side effects act).

* :class:`PccKernel` (default for tendon robots): ``pcc-statics`` batch solves with exact
  implicit-function sensitivities. Its actuation derivative is that of the per-tendon zero offset
  (the command enters as q + z). Under tension control it runs in the soft-spring limit: a tendon of
  stiffness k stretched by T / k pulls with T whatever the bend (the bend changes the tension by
  k r theta, 1e-4 N for k = 0.1 N/m), so the same fast solver serves both actuation modes.
* :class:`MarkerKernel`: any other model that declares ``marker_frames`` (Cosserat: batched
  shooting with exact implicit-function sensitivities): the roles are mapped onto its packed
  parameters (:data:`ROLE_PARAMETERS`), the actuation derivative is the trailing block of its
  derivative columns.
* :class:`GenericKernel`: any model through ``forward(u, params=..., gravity=...)`` per sample
  (``gravity`` where the model's capabilities declare it; its ``stiffness_parameter`` is the
  stiffness role) and finite differences (PRBM, pneumatic); accurate but slow, for small datasets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robots.errors import ModelInputError
from robots.models.base import ParameterLayout

#: role -> (value when no effect sets it, relative finite-difference step) where not (1, 1e-5):
#: a compliance (m/N) starts at zero and moves by 1e-4 of its range
ROLE_ORIGIN = {"tendon_compliance": (0.0, 1e-7)}
DEFAULT_MODELS = {"pneumatic": "pneumatic"}   # robot kind -> diagnosis model (tendon robots: PccKernel)
#: role -> the model parameter it acts on in :class:`MarkerKernel` (the stiffness role: the model's
#: ``stiffness_parameter``, scaling its nominal; the compliance role: ``tendon_stiffness`` in series)
ROLE_PARAMETERS = {"tendon_angle": "tendon_angle_offset", "gravity": "gravity", "tendon_compliance": "tendon_stiffness",
                   "tendon_hardening": "tendon_hardening"}


@dataclass
class KernelOut:
    P: np.ndarray                 # (N, S, 3) positions at the stations, base frame
    R: np.ndarray                 # (N, S, 3, 3) frames (columns = body axes)
    tension: np.ndarray           # (N, n) tendon tensions (N); zeros when the model has none
    dP: dict | None = None        # role -> (N, S, 3, k)
    dR: dict | None = None        # role -> (N, S, 3, 3, k)
    dPu: np.ndarray | None = None  # (N, S, 3, n)
    dRu: np.ndarray | None = None  # (N, S, 3, 3, n)


def _groups(gravity: np.ndarray | None, N: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Rows sharing one gravity vector (one per mount)."""
    if gravity is None:
        return [(np.arange(N), np.zeros(3))]
    g = np.round(np.asarray(gravity, dtype=float), 12)
    uniq, inv = np.unique(g, axis=0, return_inverse=True)
    inv = np.asarray(inv).reshape(-1)
    return [(np.flatnonzero(inv == k), uniq[k]) for k in range(len(uniq))]


class PccKernel:
    """``pcc-statics`` on a batch (see the module doc)."""

    name = "pcc-statics"
    fast = True

    def __init__(self, robot, actuation: str, stations: list[float], model=None,
                 max_piece: float | None = None) -> None:
        from robots.models import get_model

        if actuation not in ("displacement", "tension"):
            raise ModelInputError(f"model 'pcc-statics' takes tendon displacements or tensions, not {actuation}")
        self.robot = robot
        self.actuation = actuation
        self.n = robot.n_tendons
        self.m = robot.n_sections
        # a section under its own weight does not bend as one arc: split long sections into
        # pieces (virtual tendons of negligible stiffness end there) when the body has mass
        if max_piece is None:
            max_piece = robot.length / 2.0 if robot.has_mass else np.inf
        self.solver_robot, self.piece_of = _pieces(robot, max_piece)
        self.model = model or get_model("pcc-statics", self.solver_robot)
        self.stations = tuple(float(s) for s in stations)
        self.n_solver = self.model.n
        self.section_of = self.model.section_of[:self.n]                  # piece where each tendon ends
        self.k_desc = self.model.tendon_stiffness_nominal()              # per piece (rigid where none is described)
        self.k_soft = 0.1                                               # N/m, tension-control limit
        self.sl = self.model.param_slices()
        self._warm: dict = {}

    def role_sizes(self) -> dict[str, int]:
        return {"stiffness_scale": self.m, "tendon_angle": self.n, "tendon_compliance": 1, "tendon_hardening": 1,
                "gravity": 3}

    def assumptions(self) -> list[dict[str, str]]:
        """What the nominal model assumes where the description is silent (pcc-statics' list, on
        the described robot: the pieces' virtual tendons are the kernel's own)."""
        from robots.models.pcc_statics import description_assumptions

        return description_assumptions(self.robot)

    def piece_stiffness(self, values: dict) -> np.ndarray:
        """Tendon stiffness (N/m) per piece: the described compliance plus the ``tendon_compliance``
        role (m/N, in series), no stiffer than a rigid tendon."""
        return series_stiffness(self.k_desc, float(values.get("tendon_compliance", 0.0)))

    def tendon_stiffness(self, values: dict) -> np.ndarray:
        """Per-tendon stiffness (N/m) used, for stretch = T / k."""
        if self.actuation == "tension":
            return np.full(self.n, self.k_soft)
        return self.piece_stiffness(values)[self.section_of]

    def evaluate(self, U: np.ndarray, gravity: np.ndarray | None, values: dict, jacobian: bool = False,
                 key: str = "") -> KernelOut:
        N, S = U.shape[0], len(self.stations)
        mp = self.model.m
        stiff = np.broadcast_to(np.asarray(values.get("stiffness_scale", 1.0), float), (self.m,))[self.piece_of]
        angle = np.zeros(self.n_solver)
        angle[:self.n] = np.broadcast_to(np.asarray(values.get("tendon_angle", 0.0), float), (self.n,))
        params = {"bending_stiffness_scale": stiff, "zero_offset": np.zeros(self.n_solver),
                  "tendon_angle_offset": angle,
                  "pretension": np.zeros(mp) if self.actuation == "tension" else
                  np.broadcast_to(self.model.parameters()["pretension"].nominal, (mp,))}
        if self.n_solver > self.n:                                       # virtual tendons: idle
            U = np.hstack([U, np.zeros((N, self.n_solver - self.n))])
        if self.actuation == "tension":
            params["tendon_stiffness"] = np.full(mp, self.k_soft)
            Q = U / self.k_soft
        else:
            params["tendon_stiffness"] = self.piece_stiffness(values)
            params["tendon_hardening"] = np.full(mp, float(values.get("tendon_hardening", 0.0)))
            Q = U
        P = np.empty((N, S, 3))
        R = np.empty((N, S, 3, 3))
        T = np.empty((N, self.n))
        # piece -> section summation of the stiffness columns
        agg = np.zeros((mp, self.m))
        agg[np.arange(mp), self.piece_of] = 1.0
        if jacobian:
            dP, dR, dPu, dRu = _derivative_buffers(self.role_sizes(), N, S, self.n)
        for gi, (rows, g) in enumerate(_groups(gravity, N)):
            params["gravity"] = g
            theta = self.model.pack(params)
            wkey = (key, gi, rows.size)
            res = self.model.solve_batch(Q[rows], theta=theta, warm=self._warm.get(wkey), stations=self.stations,
                                         sensitivities=jacobian)
            self._warm[wkey] = res.bend
            P[rows], R[rows], T[rows] = res.positions, res.rotations, res.tension[:, :self.n]
            if jacobian:
                Dp, Dr = res.d_positions, res.d_rotations
                sl = self.sl
                dP["stiffness_scale"][rows] = Dp[..., sl["bending_stiffness_scale"]] @ agg
                dR["stiffness_scale"][rows] = Dr[..., sl["bending_stiffness_scale"]] @ agg
                dP["gravity"][rows] = Dp[..., sl["gravity"]]
                dR["gravity"][rows] = Dr[..., sl["gravity"]]
                dP["tendon_angle"][rows] = Dp[..., sl["tendon_angle_offset"]][..., :self.n]
                dR["tendon_angle"][rows] = Dr[..., sl["tendon_angle_offset"]][..., :self.n]
                if self.actuation == "displacement":
                    for D, out in ((Dp, dP), (Dr, dR)):
                        _tendon_role_columns(out, rows, D, sl, params["tendon_stiffness"])
                    dPu[rows] = Dp[..., sl["zero_offset"]][..., :self.n]
                    dRu[rows] = Dr[..., sl["zero_offset"]][..., :self.n]
                else:
                    dPu[rows] = Dp[..., sl["zero_offset"]][..., :self.n] / self.k_soft
                    dRu[rows] = Dr[..., sl["zero_offset"]][..., :self.n] / self.k_soft
        out = KernelOut(P, R, T)
        if jacobian:
            out.dP, out.dR, out.dPu, out.dRu = dP, dR, dPu, dRu
        return out


def _derivative_buffers(sizes: dict[str, int], N: int, S: int, n: int):
    """Zeroed d positions, d frames per role and per actuator for N samples at S stations."""
    dP = {r: np.zeros((N, S, 3, k)) for r, k in sizes.items()}
    dR = {r: np.zeros((N, S, 3, 3, k)) for r, k in sizes.items()}
    return dP, dR, np.zeros((N, S, 3, n)), np.zeros((N, S, 3, 3, n))


def _tendon_role_columns(out: dict, rows: np.ndarray, D: np.ndarray, sl: dict, k: np.ndarray | None) -> None:
    """The tendon roles' columns from the model parameters' (``D``: derivatives per packed
    parameter): compliance through the series stiffness ``k`` (d k / d compliance = -k^2), one
    hardening for all tendons; each where the kernel has that role."""
    if "tendon_compliance" in out:
        out["tendon_compliance"][rows] = (D[..., sl["tendon_stiffness"]] @ (-k ** 2))[..., None]
    if "tendon_hardening" in out:
        out["tendon_hardening"][rows] = D[..., sl["tendon_hardening"]].sum(axis=-1, keepdims=True)


def series_stiffness(k: np.ndarray, compliance: float) -> np.ndarray:
    """Stiffness (N/m) of springs ``k`` with ``compliance`` (m/N) added in series, capped at a rigid
    tendon's (a negative compliance stiffens a described tendon, down to rigid)."""
    from robots.models.pcc_statics import RIGID_TENDON_STIFFNESS

    c = np.maximum(1.0 / np.asarray(k, dtype=float) + compliance, 1.0 / RIGID_TENDON_STIFFNESS)
    return 1.0 / c


def _pieces(robot, max_piece: float):
    """The robot with each section longer than ``max_piece`` split into equal pieces by virtual
    tendons (offset 1 mm, stiffness 1e-3 N/m, never commanded), and the section of every piece."""
    from robots.description.tendon_rod import with_tendons

    bounds = robot.section_bounds()
    extra, piece_of = [], []
    for k, (a, b) in enumerate(bounds):
        count = int(max(1, np.ceil((b - a) / max_piece - 1e-9))) if np.isfinite(max_piece) else 1
        for j in range(1, count):
            extra.append({"name": f"_piece_{k}_{j}", "offset": 0.001, "angle": 0.0, "end": a + (b - a) * j / count,
                          "max_tension": 1.0, "stiffness": 1e-3})
        piece_of += [k] * count
    if not extra:
        return robot, np.arange(len(bounds))
    return with_tendons(robot, extra, f"{robot.name}-pieces"), np.array(piece_of)


class ModelKernel:
    """What the kernels that wrap a named model share: the robot, the model, its actuation, the
    stations."""

    def __init__(self, robot, model, stations: list[float]) -> None:
        self.robot = robot
        self.model = model
        self.name = model.name
        self.actuation = model.actuation
        self.stations = tuple(float(s) for s in stations)
        self.n = model.n_actuators

    def assumptions(self) -> list[dict[str, str]]:
        """None declared: the model takes the description as it is."""
        return []


class MarkerKernel(ModelKernel):
    """A model with the ``marker_frames`` capability on a batch (see the module doc): one call per
    gravity group, warm-started from the last call of the same block, exact derivatives."""

    fast = True

    def __init__(self, robot, model, stations: list[float]) -> None:
        super().__init__(robot, model, stations)
        self.specs = specs = model.parameters()
        layout = ParameterLayout(model.name, specs)
        self.slices, self.n_params = layout.slices, layout.size
        self.stiff_name = model.stiffness_parameter
        if self.stiff_name not in specs:
            raise ModelInputError(f"model '{model.name}' declares no stiffness parameter; the diagnosis fits one")
        self.m = specs[self.stiff_name].size
        self.nominal = {name: np.broadcast_to(np.asarray(spec.nominal, float), (spec.size,)).copy()
                        for name, spec in specs.items()}
        self._warm: dict = {}

    def role_sizes(self) -> dict[str, int]:
        sizes = {"stiffness_scale": self.m}
        for role, name in ROLE_PARAMETERS.items():
            spec = self.specs.get(name)
            if spec is None or (role == "gravity" and spec.size != 3) or \
                    (role in ("tendon_compliance", "tendon_hardening") and self.actuation != "displacement"):
                continue
            sizes[role] = {"tendon_angle": self.n, "gravity": 3}.get(role, 1)
        return sizes

    def tendon_stiffness(self, values: dict) -> np.ndarray:
        """Per-tendon stiffness (N/m) used, for stretch = T / k (infinite without one)."""
        if "tendon_compliance" not in self.role_sizes():
            return np.full(self.n, np.inf)
        k = series_stiffness(self.nominal["tendon_stiffness"], float(values.get("tendon_compliance", 0.0)))
        return np.broadcast_to(k, (self.n,)) if k.size in (1, self.n) else np.full(self.n, float(k.mean()))

    def _params(self, values: dict) -> dict:
        sizes = self.role_sizes()
        out = {self.stiff_name: self.nominal[self.stiff_name] * np.broadcast_to(
            np.asarray(values.get("stiffness_scale", 1.0), float), (self.m,))}
        if "tendon_angle" in sizes:
            out["tendon_angle_offset"] = self.nominal["tendon_angle_offset"] + np.broadcast_to(
                np.asarray(values.get("tendon_angle", 0.0), float), (self.n,))
        if "tendon_compliance" in sizes:
            out["tendon_stiffness"] = series_stiffness(self.nominal["tendon_stiffness"],
                                                       float(values.get("tendon_compliance", 0.0)))
        if "tendon_hardening" in sizes:
            out["tendon_hardening"] = np.full(self.specs["tendon_hardening"].size,
                                              float(values.get("tendon_hardening", 0.0)))
        return out

    def evaluate(self, U: np.ndarray, gravity: np.ndarray | None, values: dict, jacobian: bool = False,
                 key: str = "") -> KernelOut:
        N, S = U.shape[0], len(self.stations)
        params = self._params(values)
        sizes = self.role_sizes()
        P = np.empty((N, S, 3))
        R = np.empty((N, S, 3, 3))
        T = np.zeros((N, self.n))
        if jacobian:
            dP, dR, dPu, dRu = _derivative_buffers(sizes, N, S, self.n)
        sl = self.slices
        for gi, (rows, g) in enumerate(_groups(gravity, N)):
            if "gravity" in sizes:
                params["gravity"] = g
            wkey = (key, gi, rows.size)
            Pg, Rg, Dp, Dr, state = self.model.marker_frames(U[rows], self.stations, params,
                                                             warm=self._warm.get(wkey), jacobian=jacobian)
            self._warm[wkey] = state
            P[rows], R[rows] = Pg, Rg
            T[rows] = U[rows] if self.actuation == "tension" else state.tensions
            if not jacobian:
                continue
            if Dp.shape[-1] != self.n_params + self.n:
                raise ModelInputError(f"model '{self.name}': marker_frames must return {self.n_params} parameter "
                                      f"and {self.n} actuator derivative columns, got {Dp.shape[-1]}")
            nom = self.nominal[self.stiff_name]
            dP["stiffness_scale"][rows] = Dp[..., sl[self.stiff_name]] * nom
            dR["stiffness_scale"][rows] = Dr[..., sl[self.stiff_name]] * nom
            for role in ("tendon_angle", "gravity"):
                if role in sizes:
                    dP[role][rows] = Dp[..., sl[ROLE_PARAMETERS[role]]]
                    dR[role][rows] = Dr[..., sl[ROLE_PARAMETERS[role]]]
            for D, out in ((Dp, dP), (Dr, dR)):
                _tendon_role_columns(out, rows, D, sl, params.get("tendon_stiffness"))
            dPu[rows] = Dp[..., self.n_params:]
            dRu[rows] = Dr[..., self.n_params:]
        out = KernelOut(P, R, T)
        if jacobian:
            out.dP, out.dR, out.dPu, out.dRu = dP, dR, dPu, dRu
        return out


class GenericKernel(ModelKernel):
    """Any model through ``forward`` per sample; derivatives by central differences."""

    fast = False

    def __init__(self, robot, model, stations: list[float]) -> None:
        super().__init__(robot, model, stations)
        specs = model.parameters()
        self.specs = specs
        self.stiff_name = model.stiffness_parameter if model.stiffness_parameter in specs else None
        self.m = specs[self.stiff_name].size if self.stiff_name else 1
        self.has_tendon_k = "tendon_stiffness" in specs
        self.takes_gravity = model.capabilities.gravity

    def role_sizes(self) -> dict[str, int]:
        sizes = {"stiffness_scale": self.m}
        if self.takes_gravity:
            sizes["gravity"] = 3
        if self.has_tendon_k and self.actuation == "displacement":
            sizes["tendon_compliance"] = 1
        return sizes

    def tendon_stiffness(self, values: dict) -> np.ndarray:
        if self.has_tendon_k:
            k0 = np.broadcast_to(np.asarray(self.specs["tendon_stiffness"].nominal, float),
                                 (self.specs["tendon_stiffness"].size,))
            k = series_stiffness(k0, float(values.get("tendon_compliance", 0.0)))
            return np.broadcast_to(k, (self.n,)) if k.size in (1, self.n) else np.full(self.n, float(k.mean()))
        return np.full(self.n, np.inf)

    def _params(self, values: dict) -> dict:
        out = {}
        if self.stiff_name:
            nom = np.broadcast_to(np.asarray(self.specs[self.stiff_name].nominal, float), (self.m,))
            out[self.stiff_name] = nom * np.broadcast_to(np.asarray(values.get("stiffness_scale", 1.0), float),
                                                         (self.m,))
            if self.m == 1:
                out[self.stiff_name] = float(out[self.stiff_name][0])
        if self.has_tendon_k and "tendon_compliance" in values:
            spec = self.specs["tendon_stiffness"]
            out["tendon_stiffness"] = series_stiffness(spec.nominal, float(values["tendon_compliance"]))
        return out

    def _one(self, u, g, values):
        kwargs = {"params": self._params(values)}
        if self.takes_gravity:
            kwargs["gravity"] = g
        lo, hi = self.model.actuator_bounds()
        shape = self.model.forward(np.clip(u, lo, hi), **kwargs)
        P = shape.position_at(self.stations)
        R = np.stack([shape.rotations[int(np.argmin(np.abs(shape.s - s)))] for s in self.stations])
        T = np.asarray(shape.info.get("tensions", np.zeros(self.n)), dtype=float)
        if T.size != self.n:
            T = np.zeros(self.n)
        if self.actuation == "tension":
            T = np.asarray(u, dtype=float)
        return P, R, T

    def evaluate(self, U: np.ndarray, gravity: np.ndarray | None, values: dict, jacobian: bool = False,
                 key: str = "") -> KernelOut:
        N, S = U.shape[0], len(self.stations)
        g_all = np.zeros((N, 3)) if gravity is None else np.asarray(gravity, float)
        P = np.empty((N, S, 3))
        R = np.empty((N, S, 3, 3))
        T = np.zeros((N, self.n))
        for i in range(N):
            P[i], R[i], T[i] = self._one(U[i], g_all[i], values)
        out = KernelOut(P, R, T)
        if not jacobian:
            return out
        sizes = self.role_sizes()
        dP, dR, dPu, dRu = _derivative_buffers(sizes, N, S, self.n)
        span = np.abs(U).max(axis=0) + 1e-9
        for i in range(N):
            for j in range(self.n):
                h = 1e-5 * span[j]
                up, dn = U[i].copy(), U[i].copy()
                up[j] += h
                dn[j] -= h
                Pp, Rp, _ = self._one(up, g_all[i], values)
                Pm, Rm, _ = self._one(dn, g_all[i], values)
                dPu[i, ..., j] = (Pp - Pm) / (2 * h)
                dRu[i, ..., j] = (Rp - Rm) / (2 * h)
            for role, k in sizes.items():
                default, step = ROLE_ORIGIN.get(role, (1.0, 1e-5))
                base = np.broadcast_to(np.asarray(values.get(role, default if role != "gravity" else g_all[i]), float),
                                       (k,))
                for c in range(k):
                    h = step * max(abs(base[c]), 1.0)
                    vp, vm = dict(values), dict(values)
                    bp, bm = base.copy(), base.copy()
                    bp[c] += h
                    bm[c] -= h
                    gp, gm = g_all[i], g_all[i]
                    if role == "gravity":
                        gp, gm = bp, bm
                    else:
                        vp[role] = bp if k > 1 else float(bp[0])
                        vm[role] = bm if k > 1 else float(bm[0])
                    Pp, Rp, _ = self._one(U[i], gp, vp)
                    Pm, Rm, _ = self._one(U[i], gm, vm)
                    dP[role][i, ..., c] = (Pp - Pm) / (2 * h)
                    dR[role][i, ..., c] = (Rp - Rm) / (2 * h)
        out.dP, out.dR, out.dPu, out.dRu = dP, dR, dPu, dRu
        return out


def make_kernel(robot, actuation: str, stations: list[float], model_name: str | None = None):
    """The kernel for a dataset: ``pcc-statics`` for tendon robots unless another model is named; a
    named model with the ``marker_frames`` capability gets :class:`MarkerKernel`, any other
    :class:`GenericKernel`."""
    from robots.models import get_model, model_class

    if model_name in (None, "pcc-statics") and model_class("pcc-statics").applies_to(robot) and \
            actuation in ("displacement", "tension"):
        return PccKernel(robot, actuation, stations)
    if model_name is None:
        model_name = DEFAULT_MODELS.get(robot.kind)
        if model_name is None:
            raise ModelInputError(f"no default diagnosis model for robot kind {robot.kind!r} with {actuation} "
                                  "actuation; name one with --model")
    # a model that offers several actuations (its ``actuation`` option) is built for the dataset's
    options = {"actuation": actuation} if len(model_class(model_name).actuation_modes()) > 1 else {}
    model = get_model(model_name, robot, **options)
    if model.actuation != actuation:
        raise ModelInputError(f"model '{model_name}' takes {model.actuation} but the dataset records {actuation}")
    if model.capabilities.marker_frames:
        return MarkerKernel(robot, model, stations)
    return GenericKernel(robot, model, stations)
