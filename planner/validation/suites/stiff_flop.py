"""``crp validate stiff-flop``: the pneumatic STIFF-FLOP model of seed 003 against what the paper
reports (Fig. 4, Table 2, eqs. 11 and 13, the discretisation statement, the hardware MAE) and
against references it did not make: the analytic NR threshold, the plain numpy loop, and synthetic
force data from a finer model with a friction indenter. Independent reference: the paper's
reported numbers and those references (the synthetic force data do not come from the estimator's
model: 400 sections, a base-frame friction indenter).

* chamber laws: agreement at small strain, divergence with strain in the direction of Fig. 4 and
  Table 2, the NR threshold, the fitted eqs. (11) and (13) as checks of the numerical solutions,
  INF -> NR as the braid angle reaches 90 deg;
* discretisation: 30 / 50 / 100 sections against 400 under load (the paper: below 30 deviates,
  above 50 close to 100), and exactness without external loads;
* implementation: the compiled CasADi kernel against the plain numpy loop;
* force estimation with the paper's sensor set-up (10 markers with 0.5 mm noise, the EM tip
  orientation at 0.3 deg, a base F/T sensor) on synthetic data from a model that differs from the
  estimator's: 400 sections against 100, the force pushed by a base-frame indenter with Coulomb
  friction (not normal, not body-fixed as the estimator assumes); forces 0.4-1.8 N at the tip and
  within each quarter (central half of the quarter, counted from the tip as in the paper); target
  0.05 N per location. The same samples without the F/T sensor are reported with their
  Cramer-Rao bound; the paper's hardware MAE (< 0.08 N) is reported beside;
* inverse: tip targets reached by random pressures are found again.
"""

from __future__ import annotations

import math

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_robot
from robots.models.base import TipTarget
from robots.models.loads import Loads, PointLoad
from robots.models.pneumatic.estimation import estimate_contact_force, quarter_of, synthetic_measurement
from robots.models.pneumatic.kernel import Kernel
from robots.models.pneumatic.laws import LawRangeError, gent_nr_fit, gent_uni_fit, make_law
from robots.models.pneumatic.loop import LoopModel
from robots.models.pneumatic.model import PneumaticModel

SUITE = "stiff-flop"
SUMMARY = "seed 003 pneumatic segment: chamber laws, discretisation, force estimation (synthetic), inverse"

ROBOT = "seed003-stiff-flop"
E = 130e3
# Table 1 of seed 003: the nine single-regulator schemes (bar) and a straight elongated pose
SCHEMES = [[0.45, 0, 0], [0, 0.35, 0], [0, 0, 0.45], [0.92, 0, 0], [0, 0.87, 0], [0, 0, 0.91],
           [1.33, 0, 0], [0, 1.38, 0], [0, 0, 1.38], [0.9, 0.9, 0.9]]
LOCATIONS = ["tip", "quarter 1", "quarter 2", "quarter 3", "quarter 4"]
LABELS = {"tip": "at the tip", "quarter 1": "in quarter 1 (distal, tip excluded)", "quarter 2": "in quarter 2",
          "quarter 3": "in quarter 3", "quarter 4": "in quarter 4 (at the base)"}
MARKER_NOISE = 5e-4
TIP_ANGLE_NOISE = math.radians(0.3)


def _chamber_law_cases() -> tuple[list[dict], dict]:
    H, NU, NN, GU, GN = (make_law(n) for n in ("hooke", "neo-hookean-uni", "neo-hookean-nr", "gent-uni", "gent-nr"))
    G = E / 3.0
    st = lambda law, s: float(law.stretch(s, E)[0])   # noqa: E731
    cases = []
    s = 1e-3 * E
    eh = st(H, s) - 1.0
    for law in (NU, GU):
        cases.append(case(f"small strain (sigma = 0.001 E): {law.name} vs Hooke, relative strain difference",
                          abs((st(law, s) - 1.0) / eh - 1.0), "", 0.01, "lower", group="chamber laws"))
    cases.append(case("small strain: gent-nr vs neo-hookean-nr, relative strain difference",
                      abs((st(GN, s) - 1.0) / (st(NN, s) - 1.0) - 1.0), "", 0.01, "lower", group="chamber laws"))
    cases.append(case("small strain: NR / UNI stiffness ratio - 4/3 (plane strain)",
                      abs(eh / (st(NN, s) - 1.0) - 4.0 / 3.0), "", 0.01, "lower", group="chamber laws"))
    d1 = abs(st(NU, 0.01 * E) - st(H, 0.01 * E)) / 0.01
    d50 = abs(st(NU, 0.5 * E) - st(H, 0.5 * E)) / 0.5
    cases.append(case("NH-UNI departs from Hooke as strain grows: relative difference at 50 % / at 1 % Hooke strain",
                      d50 / d1, "x", 10.0, "higher", group="chamber laws", at_1_percent=d1, at_50_percent=d50))
    lam = np.linspace(1.001, 2.0, 200)
    sig = GU.stress(lam, E)
    gap = max(abs(st(NU, x) - stretch) for x, stretch in zip(sig, lam))
    cases.append(case("gent-uni vs neo-hookean-uni up to lambda = 2, max stretch difference (Table 2: equal rows)",
                      gap, "", 0.05, "lower", group="chamber laws"))
    s3 = NU.stress(3.0, E)
    cases.append(case("Gent stiffens at large strain: NH-UNI minus G-UNI stretch at NH lambda = 3",
                      3.0 - st(GU, s3), "", 0.05, "higher", group="chamber laws"))
    s20 = 0.2 * E
    ratio = abs(st(NN, s20) - st(H, s20)) / abs(st(NU, s20) - st(H, s20))
    cases.append(case("NR departs from Hooke more than UNI at 20 % Hooke strain (Table 2: NR rows worst)",
                      ratio, "x", 1.0, "higher", group="chamber laws"))
    grid = np.linspace(0.0, 0.95 * NN.threshold_stress(E), 60)[1:]
    dn = float(np.mean([abs(st(NN, x) - st(H, x)) for x in grid]))
    dg = float(np.mean([abs(st(GN, x) - st(H, x)) for x in grid]))
    cases.append(case("gent-nr closer to Hooke than neo-hookean-nr below the threshold (Table 2: G-NR < NH-NR)",
                      dg / dn, "x", 1.0, "lower", group="chamber laws"))
    cases.append(case("NH-NR threshold stress vs 2G/3 (analytic), relative error",
                      abs(NN.threshold_stress(E) / (2.0 * G / 3.0) - 1.0), "", 1e-6, "lower", group="chamber laws"))
    robot = load_robot(ROBOT)
    k = PneumaticModel(robot).sc.stress_factor[0]
    th = GN.threshold_stress(E)
    cases.append(case("G-NR threshold pressure, seed003 chambers at E = 130 kPa (within the actuator range)",
                      th / k / 1e3, "kPa", 150.0, "lower", group="chamber laws",
                      threshold_stress_kPa=th / 1e3, threshold_stretch=GN.threshold[1]))
    c0 = 1.0 / (float(GN.dphi(1.0)) * G)
    l9 = st(GN, 0.9999 * th)
    cases.append(case("G-NR: compliance d lambda / d sigma at 0.9999 x threshold / small-strain compliance",
                      1.0 / (float(GN.dphi(l9)) * G) / c0, "x", 20.0, "higher", group="chamber laws"))
    try:
        GN.stretch(1.001 * th, E)
        refused = 0.0
    except LawRangeError:
        refused = 1.0
    cases.append(case("G-NR: 0.1 % above the threshold no equilibrium stretch exists (solver refuses)",
                      refused, "", 1.0, "higher", group="chamber laws"))
    lam = np.linspace(1.001, 2.0, 200)
    cases.append(case("eq. (11) fit vs numerical G-UNI stretch, max difference for lambda <= 2",
                      float(np.max(np.abs(gent_uni_fit(GU.stress(lam, E) / G) - lam))), "", 0.02, "lower",
                      group="chamber laws"))
    lam = np.linspace(1.001, 1.8, 200)
    cases.append(case("eq. (13) fit vs numerical G-NR stretch, max difference for lambda <= 1.8",
                      float(np.max(np.abs(gent_nr_fit(GN.stress(lam, E) / G) - lam))), "", 0.1, "lower",
                      group="chamber laws"))
    lam = np.linspace(1.01, 1.7, 50)
    gaps = []
    for deg in (65.0, 75.0, 85.0, 89.9):
        inf = make_law("gent-inf", braid_angle=math.radians(deg))
        gaps.append(float(np.max(np.abs(inf.phi(lam) - GN.phi(lam)) / GN.phi(lam))))
    cases.append(case("G-INF -> G-NR as the braid angle -> 90 deg: max relative stress gap at 89.9 deg",
                      gaps[-1], "", 1e-4, "lower", group="chamber laws", gaps_65_75_85_89_9=gaps))
    cases.append(case("G-INF gap to NR shrinks monotonically from 65 to 89.9 deg (Fig. 4)",
                      float(all(a > b for a, b in zip(gaps, gaps[1:]))), "", 1.0, "higher", group="chamber laws"))
    # Fig. 4's third statement, reported rather than targeted (see the note)
    at2 = {}
    for deg in (65.0, 75.0, 85.0, 90.0):
        inf = make_law("gent-inf", braid_angle=math.radians(deg))
        at2[f"{deg:g} deg"] = float(inf.stress(2.0, E)) if 2.0 < inf.domain[1] else None
    note = {"fig4_stress_at_lambda_2_Pa": at2,
            "fig4_note": "with Appendix 1 as printed, a smaller braid angle needs a LOWER stress for lambda = 2 "
                         "(at 65 deg the curve folds back before lambda = 2); the paper's Fig. 4 text says higher. "
                         "Eq. (8) (NH-INF) as printed is 4x the NR law at 90 deg; the Appendix-1 form is used."}
    return cases, note


def _discretisation_cases(robot) -> list[dict]:
    L = robot.length
    cases = []
    p = [1.33e5, 0.0, 0.0]
    loads = Loads(points=(PointLoad(L, (0.0, 0.8, -0.5)),))
    tips = {n: PneumaticModel(robot, sections=n, compile=n == 100).forward(p, loads=loads).tip_position
            for n in (10, 30, 50, 100, 400)}
    d = {n: float(np.linalg.norm(tips[n] - tips[100])) for n in tips}
    pct = lambda x: 100.0 * x / L   # noqa: E731
    cases.append(case("bent (1.33 bar) + 0.94 N tip load: |tip(50) - tip(100)|", pct(d[50]), "% of length", 0.5,
                      "lower", group="discretisation"))
    cases.append(case("bent + tip load: |tip(30) - tip(100)|", pct(d[30]), "% of length", 1.0, "lower",
                      group="discretisation"))
    cases.append(case("bent + tip load: fewer than 30 sections deviates, |tip(10) - tip(100)| / |tip(30) - tip(100)|",
                      d[10] / d[30], "x", 2.0, "higher", group="discretisation", tip_10_vs_100_pct=pct(d[10])))
    cases.append(case("bent + tip load: |tip(100) - tip(400)|", pct(d[400]), "% of length", 0.5, "lower",
                      group="discretisation"))
    q = [1.33e5, 0.5e5, 0.0]
    t10 = PneumaticModel(robot, sections=10, compile=False).forward(q).tip_position
    t400 = PneumaticModel(robot, sections=400, compile=False).forward(q).tip_position
    cases.append(case("pressures only (constant curvature): |tip(10) - tip(400)|", float(np.linalg.norm(t10 - t400)),
                      "m", 1e-12, "lower", group="discretisation"))
    return cases


def _implementation_cases(robot) -> list[dict]:
    model = PneumaticModel(robot)
    L = robot.length
    p = np.array([0.9e5, 0.3e5, 0.0])
    PB = [[0.8 * L, 0.3, -0.2, 0.4, 1e-3, 0.0, 2e-3], [L, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0]]
    PL = [[0.33 * L, 0.1, 0.2, -0.3, 0.0, 1e-3, 0.0]]
    DB = [[0.1 * L, 0.6 * L, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]]
    worst = 0.0
    for law_name in ("hooke", "gent-uni"):
        law = make_law(law_name)
        lam0 = law.stretch(model.sc.stress_factor * p, E)
        kernel = Kernel(model.sc, law, 100)
        kernel.set_inputs(p, lam0, (E, 0.499), PB, PL, DB)
        out = kernel.unpack(kernel.solve(warm_start=False))
        ref = LoopModel(model.sc, law, 100).forward(p, E, 0.499, PB, PL, DB)
        worst = max(worst, float(np.max(np.abs(out["positions"] - ref["positions"]))))
    return [case("CasADi kernel vs plain numpy loop (point, body-frame and distributed loads), max position difference",
                 worst, "m", 1e-12, "lower", group="implementation", compiled=kernel.compiled)]


FRICTION = 0.3                    # Coulomb coefficient of the synthetic indenter (tangential <= mu x normal)
WRENCH_NOISE = (0.02, 5e-4)       # base F/T sensor (N, N m): an ATI Nano17-class sensor under the base
MAIN = "markers + EM tip + base F/T (the paper's set-up)"
NO_FT = "markers + EM tip, no F/T"
PAPER_MAE_N = 0.08                # seed 003 abstract: MAE < 0.08 N on hardware, tip and body loads


def force_samples(robot, per_location: int, seed: int = 2024) -> list[tuple]:
    """(location, s, base-frame force, pressures, noise seed): forces 0.4-1.8 N pushed by an indenter
    whose direction is fixed in the base frame: normal to the *unloaded* surface at s plus a
    friction component along the unloaded tangent (|f_t| <= FRICTION |f_n|). The body deflects under
    it, so in the loaded shape the force is neither normal nor body-fixed (the estimator's
    assumption is a body-frame force)."""
    L = robot.length
    unloaded = PneumaticModel(robot, sections=400, compile=False)
    rng = np.random.default_rng(seed)
    out = []
    for li, loc in enumerate(LOCATIONS):
        for k in range(per_location):
            if loc == "tip":
                s = L
            else:
                centre = L * (1.0 - (li - 0.5) / 4.0)    # quarter 1 = distal
                s = float(centre + rng.uniform(-L / 16.0, L / 16.0))
            az = rng.uniform(0.0, 2.0 * math.pi)
            fn = rng.uniform(0.4, 1.8)
            ft = FRICTION * fn * rng.uniform(-1.0, 1.0)
            scheme = np.array(SCHEMES[(li * per_location + k) % len(SCHEMES)]) * 1e5
            R = unloaded.forward(scheme).rotations[int(round(s / L * 400))]
            f_base = R @ np.array([fn * math.cos(az), fn * math.sin(az), ft])
            out.append((loc, s, f_base, scheme, int(rng.integers(1 << 31))))
    return out


def _force_cases(robot, per_location: int, progress_factory) -> tuple[list[dict], dict]:
    """Main variant: the paper's sensors (10 markers, EM tip orientation, base F/T), contact of any
    direction (friction makes it non-normal; the F/T sensor observes the axial part). Beside it the
    same samples without the F/T sensor, reported with the Cramer-Rao bound (not targeted)."""
    L = robot.length
    estimator = PneumaticModel(robot)
    marker_s = L * np.arange(1, 11) / 10.0
    variants = {MAIN: (dict(tip_angle_noise=TIP_ANGLE_NOISE, wrench_noise=WRENCH_NOISE), "any"),
                NO_FT: (dict(tip_angle_noise=TIP_ANGLE_NOISE), "any")}
    samples = force_samples(robot, per_location)
    results = {name: {loc: {"err": [], "vec": [], "ok": [], "crb": []} for loc in LOCATIONS} for name in variants}
    progress = progress_factory(len(samples) * len(variants), "force estimation") if progress_factory else None
    for loc, s, f_base, scheme, seed in samples:
        for name, (opts, contact) in variants.items():
            meas = synthetic_measurement(robot, scheme, f_base, s, marker_s, MARKER_NOISE,
                                         np.random.default_rng(seed), frame="base", sections=400, **opts)
            est = estimate_contact_force(estimator, meas, contact=contact)
            truth = meas.truth["force"]
            r = results[name][loc]
            r["err"].append(abs(est.magnitude - float(np.linalg.norm(truth))))
            r["vec"].append(float(np.linalg.norm(est.force - truth)))
            r["ok"].append(est.quarter == quarter_of(s, L))
            r["crb"].append(float(np.linalg.norm(est.std_force)))
            if progress:
                progress.update(1, loc)
    if progress:
        progress.close()
    main = results[MAIN]
    cases = []
    for loc in LOCATIONS:
        r = main[loc]
        cases.append(case(f"force estimation ({MAIN}), loads {LABELS[loc]}: mean absolute force error",
                          float(np.mean(r["err"])), "N", 0.05, "lower", group="force estimation", n=len(r["err"]),
                          max_error=float(np.max(r["err"])), mean_vector_error=float(np.mean(r["vec"])),
                          mean_cramer_rao_std=float(np.mean(r["crb"])), quarter_correct=float(np.mean(r["ok"]))))
    all_err = [e for loc in LOCATIONS for e in main[loc]["err"]]
    all_ok = [o for loc in LOCATIONS for o in main[loc]["ok"]]
    cases.append(case(f"force estimation ({MAIN}), all cases: mean absolute force error", float(np.mean(all_err)), "N",
                      0.05, "lower", group="force estimation", n=len(all_err), paper_hardware_mae_below_N=PAPER_MAE_N))
    cases.append(case(f"force estimation ({MAIN}), all cases: application quarter identified",
                      100.0 * float(np.mean(all_ok)), "%", 90.0, "higher", group="force estimation", n=len(all_ok)))
    info = {"truth": "400-section model (estimator: 100), base-frame indenter (direction fixed in the base frame, "
                     f"normal to the unloaded surface plus Coulomb friction up to mu = {FRICTION} along it), Hooke "
                     "chambers as the paper selects for estimation",
            "measurement": "10 markers (s = L/10 .. L, 0.5 mm noise per coordinate) + EM tip orientation (0.3 deg) "
                           f"+ base F/T ({WRENCH_NOISE[0]} N, {WRENCH_NOISE[1]} N m)",
            "estimator": "body-frame force of any direction (contact='any') at a fitted arc length",
            "paper_rows": {"seed 003 abstract, hardware: MAE below": PAPER_MAE_N,
                           "seed 003 Figs. 14-16, hardware MAE range N": [0.009, 0.041]},
            "not_modelled_here": "a truth with another chamber law (e.g. neo-hookean-uni at 1.33 bar) changes the "
                                 "shape by centimetres; the estimator, which does not fit the law, then "
                                 "misattributes it (seen: 0.35 N at the tip even with the F/T sensor)"}
    info[NO_FT] = {loc: {"mae_N": float(np.mean(r["err"])), "mean_vector_error_N": float(np.mean(r["vec"])),
                         "mean_cramer_rao_std_N": float(np.mean(r["crb"])), "quarter_correct": float(np.mean(r["ok"]))}
                   for loc, r in results[NO_FT].items()}
    return cases, info


def _inverse_cases(robot, n_targets: int) -> list[dict]:
    model = PneumaticModel(robot)
    rng = np.random.default_rng(7)
    errors, ok = [], 0
    lo, hi = model.actuator_bounds()
    for _ in range(n_targets):
        u = rng.uniform(lo, hi) * (rng.uniform(size=lo.size) < 0.7)
        target = model.forward(u).tip_position
        res = model.inverse(TipTarget(target))
        errors.append(res.tip_error)
        ok += res.status == "ok"
    return [case("inverse: reachable tip targets (random pressures) found again, max tip error", max(errors), "m", 1e-6,
                 "lower", group="inverse", n=n_targets),
            case("inverse: status ok", 100.0 * ok / n_targets, "%", 100.0, "higher", group="inverse")]


def run(progress_factory=None, quick: bool = False) -> dict:
    robot = load_robot(ROBOT)
    law_cases, law_note = _chamber_law_cases()
    cases = law_cases + _discretisation_cases(robot) + _implementation_cases(robot)
    force_cases, force_info = _force_cases(robot, 3 if quick else 12, progress_factory)
    cases += force_cases
    cases += _inverse_cases(robot, 5 if quick else 20)
    return suite_result(SUITE, cases, notes={"chamber_laws": law_note, "force_estimation": force_info})
