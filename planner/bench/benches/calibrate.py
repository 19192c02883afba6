"""``crp bench calibrate``: one full calibration on the OpenCR FTDCR v4 train split and the
per-sample prediction time, beside a baseline measured in the same run: scipy ``least_squares``
(finite-difference Jacobian) over a *shooting* model of the same mechanics.

The baseline model integrates the backbone with ``scipy.integrate.solve_ivp`` for given tendon
tensions and shoots on the nine tensions (``scipy.optimize.least_squares``) until every tension
matches its tendon's stretch; it is the textbook way to solve displacement-controlled tendon
statics, and agrees with ``pcc-statics`` (without gravity and axial compression, the same physics)
to micrometres, which the bench checks and reports. A full baseline calibration would take hours
(each residual of the fit is a shooting solve per sample, times one per parameter for the
finite-difference Jacobian), so its time is extrapolated from its measured per-sample cost and the
number of evaluations the fit needs; the extrapolation is labelled as such.

The Cosserat figures (issue 15): ``CosseratModel.marker_frames`` (batched shooting with exact
implicit-function derivatives) over all v4 samples, warm from a neighbouring parameter vector as
inside a fit, beside the per-sample path a model without it takes (``forward`` per sample and
forward differences over the same packed parameters), measured on a few samples in the same run
and scaled to the recording (labelled extrapolated).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from planner.bench import bench_result, figure, ratio, time_calls

BENCH = "calibrate"
SUMMARY = ("full calibration on OpenCR v4 train + per-sample prediction vs scipy least_squares over a shooting model; "
           "batched Cosserat forward + exact Jacobian vs per-sample finite differences")
#: the Cosserat figure's target (issue 15): all v4 samples with the exact parameter Jacobian
COSSERAT_TARGET_S = 2.0
COSSERAT_RATIO_TARGET = 50.0
FD_SAMPLES = 4            # samples the per-sample finite-difference path is timed on


class ShootingModel:
    """Displacement-controlled tendon statics by shooting (no gravity, inextensible backbone):
    tensions -> moment per section -> backbone and tendon lengths by ODE integration -> residual."""

    def __init__(self, robot, params: dict | None = None, theta: np.ndarray | None = None, layout=None):
        from robots.models.pcc_statics import PccStaticsModel

        ref = layout or PccStaticsModel(robot, axial=False, jit=False)
        self.layout = ref
        th = ref.pack(params) if theta is None else np.asarray(theta, dtype=float)
        self.theta = th
        sl = ref.param_slices()
        self.robot = robot
        self.bounds = robot.section_bounds()
        self.section_of = np.array([robot.tendon_section(i) for i in range(robot.n_tendons)])
        self.EI = robot.backbone.bending_stiffness * th[sl["bending_stiffness_scale"]]
        self.k = th[sl["tendon_stiffness"]][self.section_of]
        self.z = th[sl["zero_offset"]] + th[sl["pretension"]][self.section_of] / self.k
        self.rho = th[sl["routing_radius_scale"]]
        self.angles = np.array([t.angle for t in robot.tendons]) + th[sl["tendon_angle_offset"]]
        self.r = np.array([t.offset for t in robot.tendons])
        self.eps = ref.eps

    def _integrate(self, T: np.ndarray):
        """Tip position and tendon shortenings for tensions T."""
        p, R = np.zeros(3), np.eye(3)
        shortening = np.zeros(len(T))
        for k, (s0, s1) in enumerate(self.bounds):
            crossing = self.section_of >= k
            rr = self.rho[k] * self.r
            m = np.array([np.sum(-T[crossing] * rr[crossing] * np.sin(self.angles[crossing])),
                          np.sum(T[crossing] * rr[crossing] * np.cos(self.angles[crossing])), 0.0])
            u = m / self.EI[k]
            pos = rr[:, None] * np.stack([np.cos(self.angles), np.sin(self.angles), np.zeros_like(self.angles)], 1)

            def rhs(s, y, u=u, pos=pos, crossing=crossing):
                Rm = y[3:12].reshape(3, 3)
                dR = Rm @ np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
                # tendon i runs at pos_i in the cross-section: d(length)/ds = |e3 + u x pos_i|
                rates = np.linalg.norm(np.array([0, 0, 1.0]) + np.cross(u, pos), axis=1)
                return np.concatenate([Rm[:, 2], dR.reshape(-1), np.where(crossing, 1.0 - rates, 0.0)])

            y0 = np.concatenate([p, R.reshape(-1), shortening])
            sol = solve_ivp(rhs, (s0, s1), y0, rtol=1e-10, atol=1e-13)
            y = sol.y[:, -1]
            p, R, shortening = y[:3], y[3:12].reshape(3, 3), y[12:]
        return p, R, shortening

    def solve(self, q: np.ndarray, T0: np.ndarray | None = None):
        def sigma(x):
            return 0.5 * (x + np.sqrt(x * x + self.eps ** 2))

        def res(T):
            _, _, short = self._integrate(T)
            return T - self.k * sigma(q + self.z - short)

        T0 = np.full(len(q), 1.0) if T0 is None else T0
        sol = least_squares(res, T0, xtol=1e-12, ftol=1e-12, gtol=1e-12)
        p, R, _ = self._integrate(sol.x)
        return p, R, sol.x


def run(repeats: int | None = None, progress_factory=None) -> dict:
    from planner.datasets import converted, read_dataset
    from planner.fitting.calibrate import CalibrationOptions, calibrate
    from robots.description import load_robot
    from robots.models import get_model

    repeats = repeats or 1
    bar = progress_factory(7, "bench calibrate") if progress_factory else None

    def step(note):
        if bar:
            bar.update(1, note)

    ds = read_dataset(converted("opencr-v4"))
    robot = load_robot(ds.resolve_robot())
    train = ds.subset(ds.split_mask("train"))
    val = ds.subset(ds.split_mask("val"))
    # 1. the product's calibration as `crp validate opencr` runs it (pcc-statics with axial
    #    compression and gravity, and the drive-play input effect)
    from planner.validation.suites.opencr import EFFECTS

    cal_times = []
    cal = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        cal = calibrate(ds, robot, "pcc-statics", CalibrationOptions(effects=list(EFFECTS)))
        cal_times.append(time.perf_counter() - t0)
    step("calibration")
    # 2. the same physics as the baseline: no gravity, inextensible
    same = ["bending_stiffness_scale", "tendon_stiffness", "tendon_angle_offset", "zero_offset"]
    model_b = get_model("pcc-statics", robot, axial=False)
    t0 = time.perf_counter()
    cal_b = calibrate(ds, robot, "pcc-statics", CalibrationOptions(fit_names=same), model=model_b)
    cal_b_time = time.perf_counter() - t0
    step("calibration, baseline physics")
    # 3. prediction: batched over the val split, and one sample through forward()
    model = cal.model
    batch = time_calls(lambda: cal.predict(val), max(3, repeats))
    per_sample = batch / len(val)
    u0 = val.act[len(val) // 2]
    single = time_calls(lambda: model.forward(u0, params=cal.params), 30)
    step("prediction")
    # 4. the shooting baseline at the calibrated parameters of the same-physics fit
    shoot = ShootingModel(robot, cal_b.params)
    rng = np.random.default_rng(0)
    picks = rng.choice(len(train), size=5, replace=False)
    shoot_times, diffs = [], []
    res_b = model_b.solve_batch(train.act[picks], cal_b.params, stations=(robot.length,))
    for j, i in enumerate(picks):
        t0 = time.perf_counter()
        p, _, _ = shoot.solve(train.act[i])
        shoot_times.append(time.perf_counter() - t0)
        diffs.append(float(np.linalg.norm(p - res_b.positions[j, 0])))
    step("shooting baseline")
    # 5. per-sample cost of one residual + Jacobian of the fit: ours (exact sensitivities) vs the
    #    baseline (a finite-difference least_squares needs one shooting solve per parameter + 1; the
    #    perturbed solves start from the unperturbed tensions, as a careful implementation would)
    n_params = sum(np.size(v) for k, v in cal_b.params.items() if k in same) + 7
    fit_cols = [j for k in same for j in range(*shoot.layout.param_slices()[k].indices(shoot.layout.n_params))]
    jac_base = []
    for i in picks[:3]:
        t0 = time.perf_counter()
        _, _, T_base = shoot.solve(train.act[i])
        cold = time.perf_counter() - t0
        warm = []
        for j in rng.choice(fit_cols, size=3, replace=False):
            th = shoot.theta.copy()
            th[j] += 1e-6 * max(1.0, abs(th[j]))
            perturbed = ShootingModel(robot, theta=th, layout=shoot.layout)
            t0 = time.perf_counter()
            perturbed.solve(train.act[i], T0=T_base)
            warm.append(time.perf_counter() - t0)
        # the 7 registration columns need no model solve
        jac_base.append(cold + (n_params - 7) * float(np.median(warm)))
    from planner.fitting.predict import MarkerPredictor

    pred = MarkerPredictor(model_b, [robot.length], train.act)
    pred(cal_b.params)

    def ours_jac():
        pred(cal_b.params, jacobian=True)

    jac_ours = time_calls(ours_jac, 3) / len(train)
    jac_base = np.asarray(jac_base)
    evaluations = (cal_b.fit.nfev if cal_b.fit else 20)
    extrapolated = float(np.median(jac_base)) * len(train) * evaluations
    step("jacobians")
    cos = cosserat_figures(ds, robot, repeats)
    step("cosserat")
    figures = [
        figure("full calibration, v4 train (pcc-statics, axial + gravity + backlash, 1620 samples)", cal_times, "s"),
        figure("full calibration, v4 train, baseline physics (no gravity, inextensible)", [cal_b_time], "s"),
        figure("prediction per sample, batched (v4 val, 443 samples)", per_sample, "us"),
        figure("prediction, one sample through forward()", single, "ms"),
        figure("baseline: shooting solve per sample (solve_ivp + least_squares on 9 tensions)", shoot_times, "ms"),
        figure("residual + Jacobian per sample: ours (implicit sensitivities)", jac_ours, "ms"),
        figure("residual + Jacobian per sample: baseline (finite differences over warm-started shooting)",
               jac_base, "ms"),
        figure(f"baseline full calibration (extrapolated: measured per-sample Jacobian x 1620 samples x "
               f"{evaluations} evaluations)", [extrapolated], "s"),
        *cos["figures"],
    ]
    ratios = [
        ratio("baseline shooting / ours batched, per-sample prediction",
              float(np.median(shoot_times)) / float(np.median(per_sample))),
        ratio("baseline / ours, residual + Jacobian per sample",
              float(np.median(jac_base)) / float(np.median(jac_ours))),
        ratio("baseline (extrapolated) / ours, full calibration, same physics", extrapolated / cal_b_time),
        *cos["ratios"],
    ]
    if bar:
        bar.close()
    return bench_result(BENCH, figures, ratios,
                        baseline_agreement_max_mm=float(max(diffs) * 1e3),
                        calibration={"val_mean_mm": cal.errors["val"]["mean_mm"],
                                     "train_mean_mm": cal.errors["train"]["mean_mm"],
                                     "evaluations": cal.fit.nfev if cal.fit else None,
                                     "baseline_physics_val_mean_mm": cal_b.errors["val"]["mean_mm"]},
                        n_params_baseline_fit=int(n_params), cosserat=cos["info"])


def cosserat_figures(ds, robot, repeats: int) -> dict:
    """Batched Cosserat forward + exact Jacobian over every sample of ``ds`` vs the per-sample
    finite-difference path (``forward`` per sample, forward differences over the same packed
    parameters, warm from the previous solve), the latter timed on ``FD_SAMPLES`` and scaled."""
    from robots.models import get_model

    model = get_model("cosserat", robot)
    stations = [m.s for m in ds.meta.markers]
    U = np.asarray(ds.act, dtype=float)
    specs = model.parameters()
    nominal = {k: np.broadcast_to(np.asarray(v.nominal, float), (v.size,)) if v.size > 1 else float(v.nominal)
               for k, v in specs.items()}
    moved = dict(nominal, bending_scale=nominal["bending_scale"] * 1.01)     # one fit step away
    t0 = time.perf_counter()
    *_, state = model.marker_frames(U, stations, nominal)                        # build, compile (cached), cold
    cold = time.perf_counter() - t0
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        _, _, dP, _, _ = model.marker_frames(U, stations, moved, warm=state, jacobian=True)
        times.append(time.perf_counter() - t0)
    n_params = sum(v.size for v in specs.values())
    rng = np.random.default_rng(1)
    picks = np.sort(rng.choice(len(U), size=FD_SAMPLES, replace=False))
    solve_times = []
    for i in picks:
        model.forward(U[i], params=moved)                                        # warm start at this sample
        for k in range(4):                                                       # a few of its n + 1 solves
            params = dict(moved)
            if k:
                name = list(specs)[k % len(specs)]
                params[name] = nominal[name] * (1 + 1e-6) + 1e-8
            t0 = time.perf_counter()
            model.forward(U[i], params=params)
            solve_times.append(time.perf_counter() - t0)
    per_sample = float(np.median(solve_times)) * (n_params + 1)
    extrapolated = per_sample * len(U)
    batched = float(np.median(times))
    label = f"{len(U)} v4 samples, {n_params} packed parameters"
    return {"figures": [
        figure(f"Cosserat: batched forward + exact parameter Jacobian ({label}; marker_frames, warm)", times, "s"),
        figure("Cosserat: first batched call (build, compiled residual from the cache or compiled now, cold solve)",
               [cold], "s"),
        figure("Cosserat: per-sample forward() solve (warm), the finite-difference path's unit", solve_times, "ms"),
        figure(f"Cosserat: per-sample forward + forward differences over {label} (extrapolated: measured solve x "
               f"{n_params + 1} x {len(U)} from {FD_SAMPLES} samples)", [extrapolated], "s")],
        "ratios": [
        ratio("Cosserat batched exact Jacobian: target / measured (>= 1 meets the 2 s target)",
              COSSERAT_TARGET_S / batched, 1.0),
        ratio("Cosserat per-sample finite differences (extrapolated) / batched exact Jacobian", extrapolated / batched,
              COSSERAT_RATIO_TARGET)],
        "info": {"samples": len(U), "packed_parameters": int(n_params), "derivative_columns": int(dP.shape[-1])}}
