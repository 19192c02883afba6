"""``crp calibrate --data DIR --robot NAME [--model M] --out calibrated.toml``: fit a model and the
base/marker registration on the train split of a dataset; report train and held-out errors."""

from __future__ import annotations

from pathlib import Path

from planner.cli import Output
from planner.errors import RequestError
from planner.progress import Progress


def register(sub, common) -> None:
    p = sub.add_parser("calibrate", parents=[common],
                       help="calibrate a model on the train split of a dataset; write a calibrated description")
    p.add_argument("--data", required=True,
                   help="crp-dataset/1 directory (or a source name: opencr-v4, opencr-v6, armlab)")
    p.add_argument("--robot", help="robot description (default: the one the dataset's meta.toml names)")
    p.add_argument("--model", default="pcc-statics", help="mechanics model (default pcc-statics; see `crp models`)")
    p.add_argument("--out", help="calibrated description to write (.toml; a .calibration.json goes beside it)")
    p.add_argument("--fit", help="comma-separated model parameters to fit (default: the model's calibration defaults)")
    p.add_argument("--loss", default="soft_l1", choices=("linear", "soft_l1", "huber", "cauchy"),
                   help="least-squares loss (default soft_l1: limits the pull of samples no static model explains)")
    p.add_argument("--f-scale", type=float, help="robust loss scale in m (default 1.5 %% of the robot length)")
    p.add_argument("--marker-offset", default="tangent", choices=("tangent", "full", "none"),
                   help="fit each marker's offset along the tangent (default), in 3-D, or not at all")
    p.add_argument("--effect", action="append", default=[], metavar="EFFECT",
                   help="input effect fitted with the model (repeatable or comma-separated): backlash (drive "
                        "play: a memory of the motion direction), creep")
    p.add_argument("--max-nfev", type=int, default=200, help="least-squares evaluation budget")
    p.add_argument("--train-stride", type=int, default=1,
                   help="fit on every N-th sample of each train trial (slow models, dense grids); held-out "
                        "trials are always evaluated in full")
    p.add_argument("--plot", help="PNG of predicted vs measured tip paths on the held-out trials "
                                  "(default: beside --out)")
    p.set_defaults(func=run)


def run(args) -> Output:
    from planner.datasets.format import check_against_robot, read_dataset
    from planner.datasets.sources import resolve_data
    from planner.fitting.calibrate import CalibrationOptions, calibrate, thin_train
    from planner.fitting.output import error_table, plot_paths, write_calibrated
    from robots.description import load_robot

    ds = read_dataset(resolve_data(args.data))
    robot = load_robot(args.robot or ds.resolve_robot())
    fit_names = [n.strip() for n in args.fit.split(",") if n.strip()] if args.fit else None
    if args.max_nfev < 1:
        raise RequestError(f"--max-nfev: got {args.max_nfev}, expected >= 1")
    warnings = check_against_robot(ds, robot)
    full = ds
    if args.train_stride != 1:
        ds = ds.subset(thin_train(ds, args.train_stride))
    bar = Progress(args.max_nfev, "calibrate (least-squares evaluations)")
    try:
        options = CalibrationOptions(fit_names=fit_names, loss=args.loss, f_scale=args.f_scale,
                                     max_nfev=args.max_nfev, marker_offset=args.marker_offset,
                                     effects=[e.strip() for v in args.effect for e in v.split(",") if e.strip()])
        cal = calibrate(ds, robot, args.model, options, progress=lambda step, note: bar.update(step, note))
    finally:
        bar.close()
    data = cal.summary()
    data["warnings"] = warnings
    files = {}
    if args.out:
        files.update(write_calibrated(cal, args.out))
    plot = args.plot or (str(Path(args.out).with_suffix(".png")) if args.out else None)
    if plot:
        files["plot"] = str(plot_paths(cal, full, plot))
    data["files"] = files
    data["train"] = cal.errors.get("train", {})
    data["heldout"] = {k: v for k, v in cal.errors.items() if k != "train"}
    text = [f"calibrated {cal.model_name} for {robot.name} on {ds.path} (train split): "
            f"{cal.timing['total_s']:.1f} s, {data.get('fit', {}).get('nfev', '?')} evaluations",
            error_table(cal.errors)]
    for effect, values in cal.input_effect_table().items():
        text.append(f"input effect {effect}: " + ", ".join(f"{k} = {v:.4g}" for k, v in values.items()))
    gauges = cal.identifiability.get("gauges", [])
    if gauges:
        text.append("indistinguishable together (symmetries of the data): " + "; ".join("+".join(g) for g in gauges))
    unident = [k for k, v in cal.identifiability.get("parameters", {}).items() if not v["identifiable"]]
    if unident:
        text.append("not identifiable from these data: " + ", ".join(unident))
    text += [f"wrote {v}" for v in files.values()]
    return Output(data, "\n".join(text))
