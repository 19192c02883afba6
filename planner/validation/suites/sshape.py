"""``crp validate sshape``: the S-shaped backbone PRB model of seed 002.

* Algorithm 1: K identified from synthetic, noisy pivot angles of a known K (three tendon forces
  up to self-contact, Gaussian noise of 0.5 deg on every angle, 20 noise draws) is recovered
  within 2 % (RMS over the draws) for each Fig. 6 prototype;
* the three prototypes of Fig. 6 bend monotonically with the tendon force up to self-contact;
* Fig. 7 trends from the geometry, through the beam-theory estimate of K (the PRB model itself
  takes K as a given; only an estimate of K from E, h, t and the U-shape length can carry the
  geometry): K falls with the hole distance d, rises strongly with the line width t (more than
  it falls with d) and hardly depends on the inner radius.

Independent reference: seed 002's measured Fig. 7 values (K identified from the authors' printed
prototypes), which the trend cases compare with, and which ``paper_rows`` puts beside the
product's beam-theory K at the ends of each sweep. The identification cases are an estimator
check, not a fidelity claim: the angles come from the same PRB model whose K is identified (the
authors' measured angles are not published), so they show that Algorithm 1 recovers K under
0.5 deg noise, nothing about how well the PRB fits a real backbone.
"""

from __future__ import annotations

import math

import numpy as np

from planner.validation import case, suite_result
from robots.description import load_robot
from robots.description.sshape import beam_spring_constant
from robots.models import get_model
from robots.models.sshape_prbm import identify_spring_constant

SUITE = "sshape"
SUMMARY = "seed 002 S-shape PRB: K identification within 2 %, monotone Fig. 6 bending, Fig. 7 stiffness trends"

PROTOTYPES = ("seed002-sshape-i", "seed002-sshape-ii", "seed002-sshape-iii")
NOISE_DEG = 0.5
# Fig. 7 sweeps: the other parameters at the prototypes' d = 10 mm, b - R = 1 mm, t = 1.2 mm, and
# r_inner = 2.6 mm (mid-range of Fig. 7c); E and h as assumed in the seed002 descriptions
BASE = {"d": 0.010, "b_minus_R": 0.001, "t": 0.0012, "r_inner": 0.0026, "E": 3.5e9, "h": 0.010}
# read off seed 002's Fig. 7 text (N mm / rad): d 8 -> 16 mm: ~400 -> ~150; t 0.8 -> 1.6 mm: ~50 -> ~550;
# r_inner 2.2 -> 3.0 mm: 200-250
PAPER = {"d": (400.0, 150.0), "t": (50.0, 550.0), "r_inner": (200.0, 250.0)}


def beam_K(d: float, t: float, r_inner: float, b_minus_R: float = BASE["b_minus_R"]) -> float:
    R = r_inner + 0.5 * t
    b = R + b_minus_R
    return beam_spring_constant(R, b + d, b, t, BASE["h"], BASE["E"])


def _identification_cases(draws: int, progress) -> list[dict]:
    cases = []
    rng = np.random.default_rng(2024)
    for name in PROTOTYPES:
        model = get_model("sshape-prbm", load_robot(name))
        K = model.K
        f_contact = model.contact_force()
        forces = f_contact * np.array([1 / 3, 2 / 3, 0.95])
        clean = np.array([model.angles(f) for f in forces])
        errors = []
        for _ in range(draws):
            meas = clean + rng.normal(0.0, math.radians(NOISE_DEG), clean.shape)
            res = identify_spring_constant(model, forces, meas)
            errors.append(res.params["spring_constant"] / K - 1.0)
            progress.update(1, name)
        errors = np.array(errors)
        rms = float(np.sqrt(np.mean(errors**2)) * 100)
        cases.append(case(f"{name}: estimator check (angles from the same PRB): K from noisy angles (sigma "
                          f"{NOISE_DEG} deg, 3 forces), RMS error over {draws} draws", rms, "%", 2.0, "lower",
                          max_error_pct=float(np.max(np.abs(errors)) * 100),
                          within_2pct=float(np.mean(np.abs(errors) <= 0.02)), true_K_Nmm_per_rad=K * 1e3,
                          forces_N=forces.tolist()))
        # noise-free: Algorithm 1 must return the generating K to solver precision
        exact = identify_spring_constant(model, forces, clean).params["spring_constant"] / K - 1.0
        cases.append(case(f"{name}: estimator check: K from the PRB's exact angles, relative error", abs(exact) * 100,
                          "%", 1e-4, "lower"))
    return cases


def _monotone_cases() -> list[dict]:
    cases = []
    for name in PROTOTYPES:
        model = get_model("sshape-prbm", load_robot(name))
        f_contact = model.contact_force()
        forces = np.linspace(0.0, f_contact, 41)
        tips = np.array([np.sum(model.angles(f)) for f in forces])
        holes_x = np.array([model.forward([f, 0.0]).tip_position[0] for f in forces])
        step = float(np.min(np.diff(tips)))
        cases.append(case(f"{name}: smallest tip-angle increase per force step up to self-contact", math.degrees(step),
                          "deg", 1e-9, "higher", contact_force_N=f_contact,
                          tip_angle_at_contact_deg=math.degrees(tips[-1]),
                          tip_x_monotone=bool(np.all(np.diff(holes_x) > 0))))
    return cases


def _trend_cases() -> list[dict]:
    d = np.linspace(0.008, 0.016, 5)
    t = np.linspace(0.0008, 0.0016, 5)
    r = np.linspace(0.0022, 0.0030, 5)
    Kd = np.array([beam_K(x, BASE["t"], BASE["r_inner"]) for x in d]) * 1e3
    Kt = np.array([beam_K(BASE["d"], x, BASE["r_inner"]) for x in t]) * 1e3
    Kr = np.array([beam_K(BASE["d"], BASE["t"], x) for x in r]) * 1e3
    ratio_d, ratio_t = Kd[-1] / Kd[0], Kt[-1] / Kt[0]
    return [
        case("Fig. 7a: K falls with hole distance d (largest step ratio K(d_j+1)/K(d_j), d = 8-16 mm)",
             float(np.max(Kd[1:] / Kd[:-1])), "", 1.0, "lower", K_Nmm_per_rad=Kd.tolist(), d_mm=(d * 1e3).tolist(),
             ratio_16_over_8=float(ratio_d), paper_ratio=PAPER["d"][1] / PAPER["d"][0]),
        case("Fig. 7b: K rises with line width t (smallest step ratio, t = 0.8-1.6 mm)",
             float(np.min(Kt[1:] / Kt[:-1])), "", 1.0, "higher", K_Nmm_per_rad=Kt.tolist(), t_mm=(t * 1e3).tolist(),
             ratio_16_over_08=float(ratio_t), paper_ratio=PAPER["t"][1] / PAPER["t"][0]),
        case("Fig. 7a/b: t changes K more than d over the tested ranges (|ln K ratio_t| / |ln K ratio_d|)",
             abs(math.log(ratio_t)) / abs(math.log(ratio_d)), "", 1.0, "higher",
             paper=abs(math.log(PAPER["t"][1] / PAPER["t"][0])) / abs(math.log(PAPER["d"][1] / PAPER["d"][0]))),
        case("Fig. 7c: K spread over r_inner = 2.2-3.0 mm ((max - min) / mean)",
             float((Kr.max() - Kr.min()) / Kr.mean()), "", 0.25, "lower", K_Nmm_per_rad=Kr.tolist(),
             paper=(PAPER["r_inner"][1] - PAPER["r_inner"][0]) / np.mean(PAPER["r_inner"])),
    ]


def run(progress_factory=None, quick: bool = False) -> dict:
    from planner.progress import null_progress

    draws = 5 if quick else 20
    progress = progress_factory(draws * len(PROTOTYPES), "K identification") if progress_factory else null_progress()
    cases = _identification_cases(draws, progress) + _monotone_cases() + _trend_cases()
    return suite_result(SUITE, cases, noise_deg=NOISE_DEG, fig7_base=BASE, paper_rows=paper_rows())


def paper_rows() -> list[dict]:
    """Seed 002's Fig. 7 values (read from its text) beside the beam-theory K at the same points;
    reported, not targeted (the beam estimate is only meant to carry the trends)."""
    rows = []
    for var, (lo, hi), (a, b) in (("d", PAPER["d"], (0.008, 0.016)), ("t", PAPER["t"], (0.0008, 0.0016)),
                                  ("r_inner", PAPER["r_inner"], (0.0022, 0.0030))):
        for x, paper in ((a, lo), (b, hi)):
            args = {"d": BASE["d"], "t": BASE["t"], "r_inner": BASE["r_inner"], var: x}
            rows.append({"figure": f"Fig. 7 ({var} = {x * 1e3:g} mm)", "paper_K_Nmm_per_rad": paper,
                         "simulated_K_Nmm_per_rad": beam_K(args["d"], args["t"], args["r_inner"]) * 1e3,
                         "source": "seed 002 text on Fig. 7 (approximate values; r_inner: the 200-250 band)"})
    return rows
