"""``crp validate diagnosis``: the sim-to-real diagnosis on recordings whose effect is withheld,
from two generators, statistics on test seeds only.

Independent reference, and how far it is independent:

* ``disk`` (:mod:`planner.validation.diagnosis_generator`): a discrete-disk robot with its own
  effect forms, written beside the effect library by the same authors; its tuning seeds are the
  ones the diagnosis's thresholds were set on (issue 10). It checks the search, not the physics.
* ``independent`` (:mod:`planner.validation.independent_generator`): the product's Cosserat rod
  (not the diagnosis's constant-curvature kernel) with effects in other forms (Dahl friction,
  soft gear play and a tension dead band, hardening tendon stretch, a two-time-constant Maxwell
  chain), both actuation modes, and a rig's nuisance (AR(1) noise, missing markers, a fractional
  tracker lag, registration, stiffness errors). Not independent: the Cosserat code is the
  product's own and the same team wrote it; no measured robot stands behind either generator.

Every recording carries its seed and role (``tuning`` or ``test``); the suite simulates and
diagnoses the *test* seeds of both generators (68 recordings; the tuning seeds are for whoever
tunes thresholds: ``case_set("tuning")`` of each generator) and reports per generator the targets
of issue 14: single effect named exactly, pairs exact, no-effect claims, out-of-library wrong names
(tentative ones count), the test RMSE after / the generator's true noise floor where the right
effects are named, ambiguity sets holding the truth; plus a weak protocol judged from the data
(the effect's noise-free signature on that protocol), not from the absence of matched pairs.
``--quick``: 5 recordings drawn across both generators (singles of both, the no-effect and a weak
protocol of the own).
"""

from __future__ import annotations

import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from itertools import zip_longest
from pathlib import Path
from typing import Callable

import numpy as np

from planner.validation import case, suite_result
from planner.validation import diagnosis_generator as disk
from planner.validation import independent_generator as indep

SUITE = "diagnosis"
SUMMARY = "sim-to-real diagnosis on withheld-effect recordings of two generators, test seeds (issue 14 targets)"
GENERATORS = {"disk": disk, "independent": indep}
LIBRARY = set(disk.EFFECTS) | set(indep.EFFECTS)     # the independent one adds a viscous drive
WITHIN = 1.3              # after / floor counted as closed
ROLES = ("test", "tuning")
SHOWN = 2.0               # a weak protocol shows an effect when its signature exceeds this x the floor


def diagnose_case(generator: str, c, root: str | Path) -> dict:
    """Simulate one case, diagnose it, and keep what the statistics need."""
    from planner.diagnosis import diagnose

    mod = GENERATORS[generator]
    t0 = time.process_time()
    try:
        path = mod.simulate(c, Path(root) / c.name)
        t1 = time.process_time()
        d = diagnose(path).data
    except Exception as exc:                     # counted as a wrong answer, never as "no claim"
        return {"generator": generator, "case": c.name, "seed": c.seed, "role": c.role, "truth": sorted(c.effects),
                "protocol": c.protocol, "found": ["<error>"], "confident": [], "ambiguity_sets": [],
                "coverage": "error", "not_excited": [], "after_over_floor": None, "signature_m": 0.0,
                "floor_m": c.noise_floor_m, "error": f"{type(exc).__name__}: {exc}"}
    row = {"generator": generator, "case": c.name, "seed": c.seed, "role": c.role, "truth": sorted(c.effects),
           "actuation": getattr(c, "actuation", "displacement"), "protocol": c.protocol,
           "found": sorted(e["name"] for e in d["effects"]),
           "confident": sorted(e["name"] for e in d["effects"] if e["confidence"] == "confident"),
           "ambiguity_sets": [sorted({e["name"], *e.get("ambiguous_with", [])}) for e in d["effects"]
                              if e.get("ambiguous_with")],
           "verdict": d["verdict"], "coverage": d["coverage"]["rating"],
           "not_excited": list(d["coverage"].get("not_excited", [])),
           "before_m": d["baseline"]["heldout_rmse_m"], "after_m": d["residual_rmse_m"],
           "floor_m": c.noise_floor_m, "diagnosis_floor_m": d["baseline"]["noise_floor_m"],
           "after_over_floor": d["residual_rmse_m"] / c.noise_floor_m,
           "cpu_s": {"simulate": t1 - t0, "diagnose": time.process_time() - t1}}
    if c.protocol == "weak":
        row["signature_m"] = mod.signature_m(c, Path(root) / "signatures")
    return row


def _pct(hits: int, n: int) -> float:
    return 100.0 * hits / n if n else float("nan")


def _json_safe(x: float) -> float | None:
    """NaN (no case of that kind) as null, so the result is valid JSON."""
    return x if x is None or np.isfinite(x) else None


def statistics(rows: list[dict], role: str = "test") -> dict:
    """The issue-14 rates over rows of one generator (rows of ``role`` only: the test seeds unless
    whoever tunes asks for the tuning ones)."""
    rows = [r for r in rows if r["role"] == role]
    rich = [r for r in rows if r["protocol"] == "rich"]
    single = [r for r in rich if len(r["truth"]) == 1 and r["truth"][0] in LIBRARY]
    pairs = [r for r in rich if len(r["truth"]) == 2]
    none = [r for r in rich if not r["truth"]]
    outside = [r for r in rich if r["truth"] and not set(r["truth"]) <= LIBRARY]
    right = [r for r in single + pairs if r["found"] == r["truth"] and r["after_over_floor"] is not None]
    sets = [(s, r["truth"]) for r in rich for s in r["ambiguity_sets"]]
    weak = [r for r in rows if r["protocol"] == "weak"]
    shown = [r["signature_m"] > SHOWN * r["floor_m"] for r in weak]
    stats = {
        "counts": {"single": len(single), "pairs": len(pairs), "none": len(none), "outside": len(outside),
                   "right": len(right), "ambiguity_sets": len(sets), "weak": len(weak)},
        "single_exact_pct": _pct(sum(r["found"] == r["truth"] for r in single), len(single)),
        "single_named_pct": _pct(sum(r["truth"][0] in r["found"] for r in single), len(single)),
        "pair_exact_pct": _pct(sum(r["found"] == r["truth"] for r in pairs), len(pairs)),
        "none_claims": sum(len(r["found"]) for r in none),
        "outside_clean_pct": _pct(sum(not r["found"] for r in outside), len(outside)),
        "right_within_pct": _pct(sum(r["after_over_floor"] <= WITHIN for r in right), len(right)),
        "right_median_after_over_floor": float(np.median([r["after_over_floor"] for r in right])) if right
        else float("nan"),
        "ambiguity_truth_in_set_pct": _pct(sum(set(t) <= set(s) for s, t in sets), len(sets)),
        # a protocol that shows the effect must get it named; one that does not must say so
        "weak_disagreements": sum((r["truth"][0] not in r["found"] or r["coverage"] == "poor") if ok else
                                  (r["coverage"] != "poor" and r["truth"][0] not in r["not_excited"])
                                  for r, ok in zip(weak, shown)),
    }
    return {k: v if k == "counts" else _json_safe(v) for k, v in stats.items()}


def target_rows(generator: str, stats: dict) -> list[dict]:
    """The issue's targets as case() rows for one generator's statistics (null: no such case, fails)."""
    c = stats["counts"]
    s = {k: float("nan") if v is None else v for k, v in stats.items()}
    g = f"[{generator}]"
    return [
        case(f"{g} single hidden effect named exactly ({c['single']} test cases)", s["single_exact_pct"], "%", 95.0,
             "higher", named_among_others_pct=s["single_named_pct"]),
        case(f"{g} two hidden effects: exactly the pair ({c['pairs']} test cases)", s["pair_exact_pct"], "%", 85.0,
             "higher"),
        case(f"{g} no hidden effect: effects claimed ({c['none']} test cases)", s["none_claims"], "effects", 0.0,
             "lower"),
        case(f"{g} effect outside the library: no wrong name, tentative or confident ({c['outside']} test cases)",
             s["outside_clean_pct"], "%", 90.0, "higher"),
        case(f"{g} right effects named: test RMSE after <= {WITHIN} x noise floor ({c['right']} cases)",
             s["right_within_pct"], "%", 80.0, "higher",
             median_after_over_floor=stats["right_median_after_over_floor"]),
        case(f"{g} ambiguity sets that hold the truth ({c['ambiguity_sets']} sets; none given fails)",
             s["ambiguity_truth_in_set_pct"], "%", 95.0, "higher"),
    ] + ([case(f"{g} weak protocol judged from the data (signature vs {SHOWN} x floor): coverage disagrees "
               f"({c['weak']} cases)", s["weak_disagreements"], "cases", 0.0, "lower")] if c["weak"] else [])


def recordings(quick: bool = False, seeds: str = "test") -> list[tuple[str, object]]:
    """(generator, case) of one seed set (``test``, or ``tuning`` for whoever tunes thresholds),
    both generators (quick: a subset across both)."""
    if seeds not in ROLES:
        raise ValueError(f"seeds {seeds!r}: one of {', '.join(ROLES)}")
    return [(g, c) for g, mod in GENERATORS.items() for c in mod.case_set(seeds, quick=quick)]


def _kind(c) -> str:
    """single | pair | none | outside | weak, as the statistics count them."""
    if getattr(c, "protocol", "rich") == "weak":
        return "weak"
    if not c.effects:
        return "none"
    if not set(c.effects) <= LIBRARY:
        return "outside"
    return "single" if len(c.effects) == 1 else "pair"


def _diagnose_in(job: tuple) -> dict:
    g, c, root = job
    return diagnose_case(g, c, root)


def run(progress_factory=None, quick: bool = False, seeds: str = "test", jobs: int = 1,
        on_row: Callable[[dict], None] | None = None, done: list[dict] = ()) -> dict:
    """The suite; ``jobs`` > 1 diagnoses that many recordings at once (separate processes), in an
    order that takes each (generator, kind of case, actuation) in turn (so a run cut short still
    covers every kind of both); ``on_row`` sees each row as it comes (the result keeps the
    recordings' order); ``done``: rows of an interrupted run of the same seeds, not run again."""
    todo = recordings(quick, seeds)
    bar = progress_factory(len(todo), "diagnosis recordings") if progress_factory else None
    groups: dict[tuple, list] = {}
    for k, (g, c) in enumerate(todo):
        groups.setdefault((g, _kind(c), getattr(c, "actuation", "displacement")), []).append((k, g, c))
    order = [item for turn in zip_longest(*groups.values()) for item in turn if item is not None]
    finished = {(r["generator"], r["case"]): r for r in done}
    order = [item for item in order if (item[1], item[2].name) not in finished]
    with tempfile.TemporaryDirectory(prefix="crp-diagnosis-") as tmp:
        work = [(g, c, Path(tmp) / f"{g}-{k}") for k, g, c in order]
        pool = ProcessPoolExecutor(max_workers=jobs) if jobs > 1 else None
        rows = []
        try:
            for row in (pool.map(_diagnose_in, work) if pool else map(_diagnose_in, work)):
                rows.append(row)
                if on_row:
                    on_row(row)
                if bar:
                    bar.update(1, row["case"])
        finally:
            if pool:
                pool.shutdown()
    index = {(g, c.name): k for k, (g, c) in enumerate(todo)}
    rows = sorted(rows + [r for key, r in finished.items() if key in index],
                  key=lambda r: index[(r["generator"], r["case"])])
    if bar:
        bar.close()
    cases, stats = [], {}
    for g in GENERATORS:
        stats[g] = statistics([r for r in rows if r["generator"] == g], seeds)
        cases += target_rows(g, stats[g])
    return suite_result(SUITE, cases, runs=rows, statistics=stats, quick=quick, seed_set=seeds,
                        seeds={g: sorted(r["seed"] for r in rows if r["generator"] == g) for g in GENERATORS})


def main(argv: list[str] | None = None) -> None:
    """``python -m planner.validation.suites.diagnosis --seeds tuning [--quick]``: the suite on the
    tuning seeds (``crp validate diagnosis`` always reports the test seeds), JSON on stdout."""
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m planner.validation.suites.diagnosis", description=main.__doc__)
    ap.add_argument("--seeds", choices=ROLES, default="tuning")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--jobs", type=int, default=1, help="recordings diagnosed at once")
    ap.add_argument("--rows", type=Path, help="append each row to this JSON-lines file as it comes; the rows "
                                              "already there (an interrupted run) are kept and not run again")
    args = ap.parse_args(argv)
    done = [json.loads(line) for line in args.rows.read_text().splitlines() if line.strip()] \
        if args.rows and args.rows.exists() else []

    def on_row(row: dict) -> None:
        with args.rows.open("a") as fh:
            fh.write(json.dumps(row, default=float) + "\n")

    result = run(quick=args.quick, seeds=args.seeds, jobs=args.jobs, on_row=on_row if args.rows else None,
                 done=done)
    print(json.dumps(result, indent=1, default=float))


if __name__ == "__main__":
    main()
