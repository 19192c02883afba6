"""``crp validate diagnosis``: the sim-to-real diagnosis on recordings whose effect is withheld.

Independent reference: none fully independent. The recordings come from a generator whose effects
are formulated differently from the effect library the diagnosis searches (never the library's own
forward model), but it was written beside that library (see
:mod:`planner.validation.diagnosis_generator`): this checks the search, not the physics.

The generator is a discrete-disk robot (friction as a stick band at every disk, a soft-mesh
backlash, a two-term Prony creep, link-wise compression, ...) with marker noise, tracker
registration, stiffness errors and a rich protocol, plus no-effect, paired, out-of-library and
poor-protocol cases. Targets (issue 10): the right effect named in >= 90 % of single-effect cases,
the exact pair in >= 75 %, no effect claimed on no-effect cases, no confident wrong name on the
out-of-library case, after-error within 1.5 x the noise floor where the right effect was found,
and a poor protocol reported as poor coverage. ``--quick``: one case of each kind.
"""

from __future__ import annotations

import tempfile

from planner.validation import case, suite_result
from planner.validation import diagnosis_generator as gen

SUITE = "diagnosis"
SUMMARY = "sim-to-real diagnosis on generated recordings with a withheld effect (issue 10 targets)"


def run(progress_factory=None, quick: bool = False) -> dict:
    n = len(gen.case_set(quick))
    bar = progress_factory(n, "diagnosis cases") if progress_factory else None
    with tempfile.TemporaryDirectory(prefix="crp-diagnosis-") as tmp:
        s = gen.run_statistics(tmp, quick=quick, progress=(lambda name: bar.update(1, name)) if bar else None)
    if bar:
        bar.close()
    c = s["counts"]
    cases = [
        case(f"single hidden effect: exactly the right effect named ({c['single']} cases)", s["single_right_pct"], "%",
             90.0, "higher", named_among_others_pct=s["single_named_pct"]),
        case(f"two hidden effects: exactly the pair named ({c['pairs']} cases)", s["pair_exact_pct"], "%", 75.0, "higher"),
        case(f"no hidden effect: effects claimed ({c['none']} cases)", s["none_claims"], "effects", 0.0, "lower"),
        case(f"effect outside the library: confident wrong names ({c['outside']} cases)", s["outside_confident_wrong"],
             "effects", 0.0, "lower"),
        case("right effect found: worst test RMSE after / noise floor", s["worst_after_over_floor"], "x", 1.5, "lower"),
        case(f"poor protocol (loading only, one mount): reported as no gap or not as poor coverage ({c['poor']} cases)",
             s["poor_reported_no_gap"], "cases", 0.0, "lower"),
    ]
    return suite_result(SUITE, cases, runs=s["cases"])
