"""``crp diagnose --data DIR [--robot R] [--model M] [--with EFFECT] [--report OUT]``: where a
model and a recorded robot disagree, which unmodelled effect causes it, and how far the gap
shrinks once it is modelled (docs/diagnosis.md). Prints the crp-diagnosis/1 object under --json."""

from __future__ import annotations

from planner.cli import Output
from planner.progress import Progress


def register(sub, common) -> None:
    from robots.effects import effect_names

    p = sub.add_parser("diagnose", parents=[common],
                       help="sim-to-real gap diagnosis of a recorded dataset (crp-dataset/1)")
    p.add_argument("--data", required=True,
                   help="dataset directory (crp-dataset/1), or a convertible source (see `crp dataset sources`)")
    p.add_argument("--robot", help="robot description: built-in name or .toml (default: the one meta.toml names)")
    p.add_argument("--model", help="mechanics model (default: pcc-statics for tendon robots, pneumatic for "
                                   "pneumatic ones; e.g. cosserat for accuracy on small datasets)")
    p.add_argument("--with", dest="with_effects", action="append", default=[], metavar="EFFECT",
                   help=f"an effect known to be present: joins the nominal model (repeatable or comma-separated; "
                        f"one of {', '.join(effect_names())})")
    p.add_argument("--report", metavar="OUT", help="directory for report.html, report.txt, diagnosis.json and plots")
    p.set_defaults(func=run)


def run(args) -> Output:
    from planner.datasets.sources import resolve_data
    from planner.diagnosis import diagnose, text_report, write_report

    effects = [e.strip() for item in args.with_effects for e in item.split(",") if e.strip()]
    diag = diagnose(resolve_data(args.data), robot=args.robot, model=args.model, with_effects=effects,
                    progress_factory=lambda total, label: Progress(total, label))
    text = text_report(diag.data)
    if args.report:
        written = write_report(diag, args.report)
        text += f"\nreport written to {written['dir']}: {', '.join(written['files'])}\n"
    return Output(diag.data, text.rstrip("\n"))
