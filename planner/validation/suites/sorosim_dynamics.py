"""``crp validate sorosim-dynamics``: the Cosserat dynamics against SoRoSim's tip-release tests
(10 per rod: spring steel 0.6 m, TPU 0.4 m). Each rod starts in static equilibrium under gravity
and mid/tip holding wrenches, which vanish at t = 0; it then swings under gravity with
Kelvin-Voigt damping for 10 s. The product's motion (BDF-alpha, started from the accelerations of
the released rod) is compared with the reference's mid-point and tip at every 5 ms sample.

Independent references: SoRoSim's tip-release solutions (another Cosserat code, implicit), and
the same releases replayed in PyElastica (explicit discrete Cosserat rods, a code the product did
not write; :func:`planner.validation.elastica_replay.release`): settled from straight under the
holding wrenches, released, Kelvin-Voigt bending and torsion damping added implicitly. Its 20
free elements leave a mesh error of ~0.8 % L, so it runs on 20 and 40 free elements and the
positions are Richardson-extrapolated (second order in the element length); the explicit steps
(PyElastica's stability limit) make it the expensive part, so it runs on a subset: tests 1, 5, 9
of each rod over the first 1 s (the fast transient after release, where the two engines differ
most) in the full run, TPU test 1 over 0.3 s in ``--quick``.

Per test: RMS and max over time of the position error, as % of the rod length; the table reports
the worst test of each rod. The reference stores positions to 0.1 mm (~0.02 % of L).
Targets: <= 1 % L against SoRoSim, <= 0.5 % L (tip, max over time) against PyElastica.
"""

from __future__ import annotations

import numpy as np

from planner.progress import null_progress
from planner.validation import case, shared_path, skipped, suite_result
from planner.validation.elastica_replay import release
from planner.validation.sorosim import ROD_FILES, read_release
from robots.description import load_robot
from robots.models.cosserat_dynamics import CosseratDynamics
from robots.models.loads import Loads, PointLoad

SUITE = "sorosim-dynamics"
SUMMARY = "Cosserat dynamics vs SoRoSim tip release: mid and tip RMS/max error, 10 tests per rod (target <= 1 % L)"
TARGET = 1.0
DT = 0.00125         # s: a quarter of the reference's sampling (0.0025 s leaves the worst steel test at 0.97 % L)
ELASTICA_TARGET = 0.5
# PyElastica settings per rod. Steel (r 0.8 mm): axial/shear stiffness / 30 (axial strain < 1e-5
# either way) and rotary inertia x 100 (still < 1e-4 of the bending inertia) so that explicit
# steps of 10 us are stable; TPU (r 5 mm): neither (its axial strain under the holding forces is
# 0.07 %, x 10 softening moves the static tip by 0.6 % L). dt per mesh (20, 40 free elements).
ELASTICA = {"steel": {"soften": 30.0, "rotary_scale": 100.0, "dt": (1e-5, 5e-6)},
            "tpu": {"soften": 1.0, "rotary_scale": 1.0, "dt": (2e-5, 1e-5)}}
MESHES = (20, 40)    # free elements (plus the clamp stub)


def _reference(rod: str, test: int):
    stem, robot_name = ROD_FILES[rod]
    ref = read_release(shared_path("data", "sorosim-reference", "sorosim_dynamics", f"{stem}_{test}.txt"))
    return ref, load_robot(robot_name)


def _holding(ref, L: float) -> list[tuple[float, np.ndarray, np.ndarray]]:
    return [(L / 2, ref.mid_force, ref.mid_moment), (L, ref.tip_force, ref.tip_moment)]


def product_release(robot, ref, t_end: float, dt: float = DT, model: CosseratDynamics | None = None) -> np.ndarray:
    """The product's mid-point and tip (N, 2, 3) at the reference's sample times up to ``t_end``."""
    L = robot.length
    if model is None:
        model = CosseratDynamics(robot, dt=dt, load_stations=(L / 2, L))
    model.damping = ref.damping
    model.set_dt(dt)
    holding = Loads(points=tuple(PointLoad(s, tuple(f), tuple(c)) for s, f, c in _holding(ref, L)))
    keep = ref.times <= t_end + 1e-9
    rest = model.rest_state([], loads=holding, gravity=ref.gravity)
    sim = model.simulate(np.array([0.0, t_end]), np.zeros((2, 0)), dt=dt, initial=rest, loads=Loads(),
                         gravity=ref.gravity, stations=np.array([L / 2, L]))
    return sim.station_positions[np.rint(ref.times[keep] / dt).astype(int)], sim.stats


def _percent(a: np.ndarray, b: np.ndarray, L: float) -> np.ndarray:
    return 100 * np.linalg.norm(a - b, axis=-1) / L


def release_errors(rod: str, test: int, duration: float | None = None, dt: float = DT,
                   model: CosseratDynamics | None = None) -> dict:
    """Errors (% of length) of one release test over ``duration`` s (default: all 10 s)."""
    ref, robot = _reference(rod, test)
    L = robot.length
    t_end = ref.times[-1] if duration is None else min(duration, ref.times[-1])
    keep = ref.times <= t_end + 1e-9
    positions, stats = product_release(robot, ref, t_end, dt, model)
    e_mid = _percent(positions[:, 0], ref.mid[keep], L)
    e_tip = _percent(positions[:, 1], ref.tip[keep], L)
    return {"rod": rod, "test": test, "damping_s": ref.damping, "samples": int(keep.sum()),
            "tip_rms": float(np.sqrt(np.mean(e_tip**2))), "tip_max": float(e_tip.max()),
            "mid_rms": float(np.sqrt(np.mean(e_mid**2))), "mid_max": float(e_mid.max()),
            "ms_per_step": stats["ms_per_step"], "steps": stats["steps"]}


def elastica_errors(rod: str, test: int, duration: float, model: CosseratDynamics | None = None) -> dict:
    """The product against PyElastica (mesh-extrapolated) on one release over ``duration`` s; the
    PyElastica replay against SoRoSim beside it, so a disagreement can be placed."""
    ref, robot = _reference(rod, test)
    L = robot.length
    keep = ref.times <= duration + 1e-9
    settings = ELASTICA[rod]
    runs = [release(robot, _holding(ref, L), ref.gravity, ref.damping, ref.times[keep], n_elem=n + 1, dt=dt,
                    soften=settings["soften"], rotary_scale=settings["rotary_scale"])
            for n, dt in zip(MESHES, settings["dt"])]
    (n1, n2), (a, b) = MESHES, (runs[0]["positions"], runs[1]["positions"])
    pyelastica = (n2**2 * b - n1**2 * a) / (n2**2 - n1**2)
    product, _ = product_release(robot, ref, float(ref.times[keep][-1]), DT, model)
    row = {"rod": rod, "test": test, "duration_s": float(ref.times[keep][-1]), "samples": int(keep.sum())}
    for name, x in (("tip", 1), ("mid", 0)):
        e = _percent(product[:, x], pyelastica[:, x], L)
        row[f"{name}_max"], row[f"{name}_rms"] = float(e.max()), float(np.sqrt(np.mean(e**2)))
    row["tip_max_finest_mesh"] = float(_percent(product[:, 1], b[:, 1], L).max())
    row["pyelastica_vs_sorosim_tip_max"] = float(_percent(pyelastica[:, 1], ref.tip[keep], L).max())
    row["pyelastica_seconds"] = float(sum(r["seconds"] for r in runs))
    row["pyelastica"] = {**runs[1]["settings"], "n_elem": [r["settings"]["n_elem"] for r in runs],
                         "dt_s": list(settings["dt"]),
                         "extrapolation": "x = (n2^2 x(n2) - n1^2 x(n1)) / (n2^2 - n1^2), n free elements"}
    return row


def run(progress_factory=None, quick: bool = False) -> dict:
    if not shared_path("data", "sorosim-reference", "sorosim_dynamics").is_dir():
        return skipped(SUITE, f"reference data not found at {shared_path('data', 'sorosim-reference')}")
    tests = (1, 5, 9) if quick else tuple(range(1, 11))
    duration = 2.0 if quick else None
    cases, rows, models = [], [], {}
    factory = progress_factory or (lambda total, label: null_progress(total, label))
    for rod in ("steel", "tpu"):
        robot = load_robot(ROD_FILES[rod][1])
        L = robot.length
        model = models[rod] = CosseratDynamics(robot, dt=DT, load_stations=(L / 2, L))
        with factory(len(tests), f"sorosim dynamics {rod}") as progress:
            for test in tests:
                rows.append(release_errors(rod, test, duration, DT, model))
                progress.update(1)
        mine = [r for r in rows if r["rod"] == rod]
        for key, label in (("tip_rms", "tip RMS"), ("tip_max", "tip max"), ("mid_rms", "mid-point RMS"),
                           ("mid_max", "mid-point max")):
            worst = max(mine, key=lambda r: r[key])
            cases.append(case(f"{rod} rod: {label} position error, worst of {len(mine)} tests", worst[key],
                              "% of length", TARGET, "lower", test=worst["test"]))
    # the PyElastica cross-check: explicit steps cost ~0.1-0.3 ms each, 1e5 per simulated second
    # measured (loaded 2-core host): TPU test 1 over 0.3 s 0.21 % L (53 s), steel test 1 0.15 % L (523 s)
    subset = {"tpu": (1,)} if quick else {"steel": (1, 5, 9), "tpu": (1, 5, 9)}
    window = 0.3 if quick else 1.0
    elastica_rows = []
    for rod, picked in subset.items():
        with factory(len(picked), f"PyElastica release {rod}") as progress:
            for test in picked:
                elastica_rows.append(elastica_errors(rod, test, window, models[rod]))
                progress.update(1)
        mine = [r for r in elastica_rows if r["rod"] == rod]
        worst = max(mine, key=lambda r: r["tip_max"])
        cases.append(case(f"{rod} rod vs PyElastica: tip max position error, worst of tests "
                          f"{', '.join(str(r['test']) for r in mine)} over the first {window:g} s",
                          worst["tip_max"], "% of length", ELASTICA_TARGET, "lower", test=worst["test"],
                          pyelastica_vs_sorosim=worst["pyelastica_vs_sorosim_tip_max"]))
    return suite_result(SUITE, cases, tests=rows, elastica=elastica_rows, dt_s=DT, duration_s=duration or 10.0,
                        elastica_window_s=window,
                        scheme="bdf-alpha (alpha -0.2), trapezoidal first step from the released accelerations")
