"""``crp simulate``: forward Cosserat dynamics of a tendon-driven robot from a tension time series.

The CSV has a header: ``time`` (s) and one column per tendon, named as in the description
(``tendon_1, ...``) or in description order when the names differ; tensions in N. The robot
starts at rest in the static equilibrium of the first row's tensions."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from planner.cli import Output, require_model
from planner.errors import RequestError
from planner.progress import Progress
from robots.description import load_robot


def register(sub, common) -> None:
    p = sub.add_parser("simulate", parents=[common], help="forward dynamics: tension time series -> motion")
    p.add_argument("--robot", default="seed001-tdcr", help="built-in robot or .toml path")
    p.add_argument("--tensions", required=True, help="CSV: time, then one column per tendon (N)")
    p.add_argument("--dt", type=float, default=None, help="simulation step in s (default: the CSV's spacing)")
    p.add_argument("--scheme", default="bdf-alpha", choices=["bdf-alpha", "backward-euler"],
                   help="implicit time discretisation (default bdf-alpha)")
    p.add_argument("--alpha", type=float, default=-0.2, help="BDF-alpha parameter in [-0.5, 0] (default -0.2)")
    p.add_argument("--damping", type=float, default=None,
                   help="Kelvin-Voigt time constant in s (default: the description's backbone.damping)")
    p.add_argument("--variant", default="cosserat", choices=["cosserat", "kirchhoff"])
    p.add_argument("--no-gravity", action="store_true", help="ignore the description's gravity")
    p.add_argument("--out", default=None, help="directory for motion.csv and motion.png")
    p.add_argument("--points", type=int, default=50, help="samples of the tip path in the JSON (default 50)")
    p.set_defaults(func=run)


def read_tension_csv(path: str, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(times (N,), tensions (N, n)) from a CSV with a ``time`` column and one per tendon."""
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(2, "no such file", str(file))
    with open(file, newline="") as handle:
        rows = [r for r in csv.reader(handle) if r and any(c.strip() for c in r)]
    if len(rows) < 3:
        raise RequestError(f"--tensions {path}: need a header and at least two rows")
    header = [h.strip() for h in rows[0]]
    if "time" not in header:
        raise RequestError(f"--tensions {path}: no 'time' column in the header {header}")
    t_col = header.index("time")
    others = [i for i in range(len(header)) if i != t_col]
    if all(n in header for n in names):
        cols = [header.index(n) for n in names]
    elif len(others) == len(names):
        cols = others
    else:
        raise RequestError(f"--tensions {path}: expected columns time, {', '.join(names)} "
                           f"({len(names)} tendons), got {header}")
    data = []
    for line, r in enumerate(rows[1:], start=2):
        try:
            data.append([float(r[t_col])] + [float(r[c]) for c in cols])
        except (ValueError, IndexError):
            raise RequestError(f"--tensions {path}, line {line}: expected {len(cols) + 1} numbers, got {r}") from None
    arr = np.array(data)
    if not np.all(np.isfinite(arr)):
        raise RequestError(f"--tensions {path}: every value must be a finite number")
    return arr[:, 0], arr[:, 1:]


def _plot(path: Path, times, tips, tensions, names) -> Path:
    from planner.plots import plot_tip_paths_and_tensions

    return plot_tip_paths_and_tensions(path, times, tensions, names,
                                       [(tips, "-", "tip"), (tips[:1], "go", "start")], size=(10, 4))


def run(args) -> Output:
    from planner.fileio import atomic_write_text
    from robots.models.cosserat_dynamics import CosseratDynamics

    robot = load_robot(args.robot)
    require_model(robot, "cosserat", "dynamics")
    times, tensions = read_tension_csv(args.tensions, robot.tendon_names())
    dt = args.dt
    if dt is not None and not (np.isfinite(dt) and 0 < dt <= times[-1] - times[0]):
        raise RequestError(f"--dt {dt}: must be positive and at most the series' duration {times[-1] - times[0]:g} s")
    dyn = CosseratDynamics(robot, variant=args.variant, scheme=args.scheme, alpha=args.alpha,
                           dt=dt or float(times[1] - times[0]), damping=args.damping, gravity=not args.no_gravity)
    steps = int(round((times[-1] - times[0]) / (dt or (times[1] - times[0]))))
    with Progress(steps, "simulate") as progress:
        traj = dyn.simulate(times, tensions, dt=dt, progress=progress)
    pick = np.unique(np.linspace(0, traj.times.size - 1, max(2, args.points)).round().astype(int))
    data = {"robot": robot.name, "model": "cosserat-dynamics", "scheme": args.scheme, "alpha": args.alpha,
            "dt_s": traj.stats["dt"], "steps": traj.stats["steps"], "damping_s": dyn.damping,
            "final_tip_m": traj.tips[-1].tolist(), "tip_path": {"t": traj.times[pick].tolist(),
                                                                "positions_m": traj.tips[pick].tolist()},
            "seconds": traj.stats["seconds"], "ms_per_step": traj.stats["ms_per_step"],
            "real_time_factor": (traj.times[-1] - traj.times[0]) / max(traj.stats["seconds"], 1e-12),
            "newton_iterations": traj.stats["newton_iterations"]}
    text = (f"{robot.name}: {traj.stats['steps']} steps of {traj.stats['dt']:g} s in {traj.stats['seconds']:.2f} s "
            f"({traj.stats['ms_per_step']:.2f} ms/step); final tip "
            f"[{', '.join(f'{v * 1e3:.3f}' for v in traj.tips[-1])}] mm")
    if args.out:
        out = Path(args.out)
        rows = ["time,tip_x,tip_y,tip_z," + ",".join(robot.tendon_names())]
        for k in range(traj.times.size):
            rows.append(",".join(f"{v:.9g}" for v in [traj.times[k], *traj.tips[k], *traj.tensions[k]]))
        files = {"csv": str(atomic_write_text(out / "motion.csv", "\n".join(rows) + "\n")),
                 "plot": str(_plot(out / "motion.png", traj.times, traj.tips, traj.tensions, robot.tendon_names()))}
        data["files"] = files
        text += f"\n  wrote {files['csv']}, {files['plot']}"
    return Output(data, text)
