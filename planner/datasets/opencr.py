"""Reader for the OpenCR FTDCR v4/v6 system-identification recordings (ContinuumRoboticsLab/
opencr-mujoco, MIT) in ``../shared/data/opencr-ftdcr``, converted to ``crp-dataset/1``.

Each recording has a ``*_train.csv`` and a ``*_val.csv`` (their authors' split; the train file
starts with the single-tendon pull phase, also given alone as ``*_tendon_pull.csv``) with columns
``timestamp, pattern_label, servo_<id>_mm (9, in a scrambled order), tip_x, tip_y, tip_z`` (mm,
motion-capture frame). The pipeline config gives the marker offset (``marker_transform``).

What the conversion works out from the data rather than assumes:

* **servo -> (segment, tendon)**: in the pull phase labelled ``repR_tendonK_idS_pull`` the servo
  that moves is ``S`` (checked: the servo with the largest command in that phase must be ``S``),
  tendon ``K`` belongs to segment ``K // tendons_per_segment`` (checked against the train patterns
  ``segN_*``, which must move exactly the servos of segments N and beyond: bending one segment
  alone also moves every tendon that runs through it), and within a segment the servos are
  matched to the description's tendons by the direction in which each pull moves the tip: the
  cyclic order that fits the description's tendon angles best after one common rotation.
  Mirror-image orders are tested too; a mirrored fit that is clearly better is an error (it would
  mean a left-handed tracker frame).
* **sign**: positive = tendon shortened iff the tip deflection grows with the servo value in the
  pull phase (the other eight servos sit at -10 mm then, and the robot stays straight: paid-out,
  slack tendons). The opposite finding flips the sign.

Units: mm -> m. Positions stay in the motion-capture frame (z roughly along the backbone);
calibration fits the base registration. Each pattern run (label without its ``_hold`` suffix) is one
trial, with the authors' train/val split; ``_hold`` samples (the return to zero at the end of a run)
are labelled ``hold``.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.datasets.format import Dataset, DatasetError, Marker, Meta, Trial

VERSIONS = {"v4": "ftdcr_v4", "v6": "ftdcr_v6"}
ROBOTS = {"v4": "opencr-ftdcr-v4", "v6": "opencr-ftdcr-v6"}
PULL = re.compile(r"^rep(\d+)_tendon(\d+)_id(\d+)_pull(_hold)?$")

# pattern label (without the rep prefix and the _hold suffix) -> motion-pattern family
FAMILIES = [
    (re.compile(r"^tendon\d+_id\d+_pull$"), "single-pull"),
    (re.compile(r"^seg\d+_dir\d+$"), "segment-bend"),
    (re.compile(r"^seg\d+_circle$"), "circle"),
    (re.compile(r"^pair\d+_same_dir\d+$"), "pair-same"),
    (re.compile(r"^pair\d+_opp_dir\d+$"), "pair-opp"),
    (re.compile(r"^all3_same_dir\d+$"), "all3-same"),
    (re.compile(r"^all3_scurve_dir\d+$"), "s-curve"),
    (re.compile(r"^all3_spiral_dir\d+$"), "spiral"),
]


def pattern_family(label: str) -> str:
    base = re.sub(r"^rep\d+_", "", label)
    base = re.sub(r"_hold$", "", base)
    for pattern, family in FAMILIES:
        if pattern.match(base):
            return family
    return "other"


@dataclass
class Recording:
    path: Path
    timestamp: np.ndarray
    labels: list[str]
    servo_ids: list[int]
    servo_mm: np.ndarray   # (N, 9), column order of the file
    tip_mm: np.ndarray     # (N, 3)


def read_recording(path: Path) -> Recording:
    try:
        with open(path, newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader)
            rows = list(reader)
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read: {exc.strerror}") from None
    if header[:2] != ["timestamp", "pattern_label"] or header[-3:] != ["tip_x", "tip_y", "tip_z"]:
        raise DatasetError(f"{path}: line 1: expected columns timestamp, pattern_label, servo_<id>_mm..., "
                           "tip_x, tip_y, tip_z")
    ids = []
    for h in header[2:-3]:
        m = re.fullmatch(r"servo_(\d+)_mm", h)
        if not m:
            raise DatasetError(f"{path}: line 1: column {h!r} is not servo_<id>_mm")
        ids.append(int(m.group(1)))
    try:
        values = np.array([[float(v) for v in (r[0], *r[2:])] for r in rows])
    except ValueError as exc:
        raise DatasetError(f"{path}: a value is not a number ({exc})") from None
    return Recording(path, values[:, 0], [r[1] for r in rows], ids, values[:, 1:1 + len(ids)], values[:, 1 + len(ids):])


def source_files(root: Path, version: str) -> dict[str, Path]:
    if version not in VERSIONS:
        raise DatasetError(f"unknown OpenCR FTDCR version {version!r}; expected one of {', '.join(VERSIONS)}")
    folder = root / VERSIONS[version]
    out = {}
    for part in ("tendon_pull", "train", "val"):
        found = sorted(folder.glob(f"*_{part}.csv"))
        if not found:
            raise DatasetError(f"{folder}: no *_{part}.csv (expected the OpenCR FTDCR {version} recording)")
        out[part] = found[0]
    out["pipeline"] = root / "configs" / f"ftdcr_{version}_pipeline.json"
    if not out["pipeline"].is_file():
        raise DatasetError(f"{out['pipeline']}: missing (their pipeline config gives the marker offset)")
    return out


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def identify_servo_map(pull: Recording, train: Recording, robot, tendons_per_segment: int) -> dict:
    """Servo -> description tendon, sign and evidence, from the pull phase (see module doc)."""
    ids = pull.servo_ids
    col = {sid: j for j, sid in enumerate(ids)}
    phases: dict[int, dict] = {}
    for r, label in enumerate(pull.labels):
        m = PULL.match(label)
        if not m:
            raise DatasetError(f"{pull.path}: line {r + 2}: pattern label {label!r} is not repN_tendonK_idS_pull")
        k, sid = int(m.group(2)), int(m.group(3))
        ph = phases.setdefault(k, {"servo": sid, "rows": []})
        if ph["servo"] != sid:
            raise DatasetError(f"{pull.path}: tendon{k} is labelled with servo ids {ph['servo']} and {sid}")
        if m.group(4) is None:
            ph["rows"].append(r)
    n = len(ids)
    if sorted(phases) != list(range(n)):
        raise DatasetError(f"{pull.path}: pull phases for tendons {sorted(phases)}, expected 0..{n - 1}")
    evidence = []
    sign_votes = []
    directions = np.zeros(n)
    for k, ph in sorted(phases.items()):
        rows = np.array(ph["rows"])
        q = pull.servo_mm[rows]
        # the pulled servo stands out from the others (which are paid out together)
        moving = int(np.argmax(np.abs(q - np.median(q, axis=1, keepdims=True)).sum(axis=0)))
        if ids[moving] != ph["servo"]:
            raise DatasetError(f"{pull.path}: phase tendon{k}_id{ph['servo']}: the servo that moves is "
                               f"servo_{ids[moving]}, not servo_{ph['servo']} as labelled")
        qa = q[:, col[ph["servo"]]]
        start = pull.tip_mm[rows[0]]
        deflection = np.linalg.norm(pull.tip_mm[rows, :2] - start[:2], axis=1)
        corr = float(np.corrcoef(qa, deflection)[0, 1]) if np.ptp(qa) > 0 else 0.0
        sign_votes.append(corr)
        peak = rows[int(np.argmax(deflection))]
        d = pull.tip_mm[peak, :2] - start[:2]
        directions[k] = math.atan2(d[1], d[0])
        evidence.append({"tendon": k, "servo": ph["servo"], "peak_mm": float(qa[np.argmax(np.abs(qa))]),
                         "peak_deflection_mm": float(np.linalg.norm(d)),
                         "direction_deg": math.degrees(directions[k]), "corr_command_deflection": corr})
    sign = 1.0 if np.median(sign_votes) > 0 else -1.0
    # segments: tendon K -> K // tps, checked with the segN_* patterns of the train file
    n_seg = n // tendons_per_segment
    seg_of = {k: k // tendons_per_segment for k in range(n)}
    checks = []
    for s in range(n_seg):
        rows = [r for r, lab in enumerate(train.labels) if re.match(rf"^rep\d+_seg{s + 1}_(dir|circle)", lab)]
        if not rows:
            continue
        # bending segment s alone moves its own tendons and (to follow the bend without pulling)
        # every tendon that runs through it to a distal segment
        active = np.flatnonzero(np.mean(np.abs(train.servo_mm[rows]) > 1.0, axis=0) > 0.2)
        expected = sorted(col[phases[k]["servo"]] for k in range(n) if seg_of[k] >= s)
        checks.append({"segment": s + 1, "active_servos": [ids[j] for j in active],
                       "expected_servos": [ids[j] for j in expected]})
        if sorted(active.tolist()) != expected:
            raise DatasetError(f"{train.path}: patterns seg{s + 1}_* move servos {[ids[j] for j in active]}, "
                               f"but the pull labels put servos {[ids[j] for j in expected]} in segments >= {s + 1}")
    # match to description tendons: per section, the cyclic order after one common rotation
    sections = [robot.tendons_of_section(k) for k in range(robot.n_sections)]
    sections = [s for s in sections if s]
    if len(sections) != n_seg or any(len(s) != tendons_per_segment for s in sections):
        raise DatasetError(f"robot '{robot.name}' has sections with {[len(s) for s in sections]} tendons; "
                           f"the recording has {n_seg} segments of {tendons_per_segment}")
    nominal = np.array([t.angle for t in robot.tendons])
    best = None
    for mirror in (False, True):
        for shifts in np.ndindex(*([tendons_per_segment] * n_seg)):
            assign = {}
            for s in range(n_seg):
                data_tendons = [k for k in range(n) if seg_of[k] == s]
                if mirror:
                    data_tendons = data_tendons[::-1]
                for j, k in enumerate(data_tendons):
                    assign[k] = sections[s][(j + shifts[s]) % tendons_per_segment]
            diff = np.array([directions[k] - nominal[assign[k]] for k in range(n)])
            psi = math.atan2(np.mean(np.sin(diff)), np.mean(np.cos(diff)))
            rms = float(np.sqrt(np.mean(_wrap(diff - psi) ** 2)))
            if best is None or rms < best[0] - 1e-6:   # ties (a 120 degree turn of all segments): first wins
                best = (rms, mirror, assign, psi)
    rms, mirror, assign, psi = best
    if mirror:
        raise DatasetError(f"{pull.path}: the pull directions run clockwise where the description's tendon angles "
                           "run counter-clockwise (left-handed tracker frame?); refusing to guess a reflection")
    order = [None] * n
    for k, i in assign.items():
        order[i] = k
    return {
        "columns": [col[phases[k]["servo"]] for k in order],   # file column of description tendon i
        "servos": [phases[k]["servo"] for k in order],
        "data_tendons": order,
        "sign": sign,
        "rotation_deg": math.degrees(psi),
        "angle_rms_deg": math.degrees(rms),
        "pulls": evidence,
        "segment_checks": checks,
    }


def convert(version: str, root: Path, robot=None) -> Dataset:
    """Read one OpenCR recording and return it as a :class:`Dataset` (not yet written)."""
    from robots.description import load_robot

    files = source_files(root, version)
    robot = robot or load_robot(ROBOTS[version])
    with open(files["pipeline"]) as handle:
        pipeline = json.load(handle)
    data_cfg = pipeline.get("data", {})
    if data_cfg.get("marker_units", "mm") != "mm":
        raise DatasetError(f"{files['pipeline']}: marker_units {data_cfg.get('marker_units')!r}, expected 'mm'")
    transform = data_cfg.get("marker_transform", {})
    offset = [float(v) for v in transform.get("translation", [0.0, 0.0, 0.0])]
    rot = np.asarray(transform.get("rotation", np.eye(3)), dtype=float)
    if not np.allclose(rot, np.eye(3)):
        raise DatasetError(f"{files['pipeline']}: marker_transform rotation is not the identity; not supported")
    tps = int(data_cfg.get("kinematics", {}).get("tendons_per_segment", 3))
    pull, train, val = (read_recording(files[p]) for p in ("tendon_pull", "train", "val"))
    for rec in (train, val):
        if rec.servo_ids != pull.servo_ids:
            raise DatasetError(f"{rec.path}: servo columns {rec.servo_ids} differ from {pull.path}'s {pull.servo_ids}")
    mapping = identify_servo_map(pull, train, robot, tps)
    t0 = train.timestamp[0]
    trials, act, tip, t, trial_col, label_col = [], [], [], [], [], []
    for split, rec in (("train", train), ("val", val)):
        current = None
        for r, lab in enumerate(rec.labels):
            base = re.sub(r"_hold$", "", lab)
            tid = f"{split}/{base}"
            if tid != current:
                if any(tr.id == tid for tr in trials):
                    raise DatasetError(f"{rec.path}: line {r + 2}: pattern {base!r} appears in two separate runs")
                trials.append(Trial(tid, split=split, pattern=pattern_family(base), label=base))
                current = tid
            trial_col.append(tid)
            label_col.append("hold" if lab.endswith("_hold") else "")
        act.append(mapping["sign"] * rec.servo_mm[:, mapping["columns"]] / 1000.0)
        tip.append(rec.tip_mm / 1000.0)
        t.append(rec.timestamp - t0)
    act, tip, t = np.vstack(act), np.vstack(tip), np.concatenate(t)
    meta = Meta(
        robot=ROBOTS[version], actuation="displacement",
        markers=(Marker("tip", float(robot.length), (offset[0], offset[1], offset[2])),),
        trials=tuple(trials), name=f"opencr-ftdcr-{version}",
        description=f"OpenCR FTDCR {version}: measured servo positions and motion-capture tip positions "
                    "(authors' train/val split kept as trial splits)",
        source=f"{files['train'].parent} (ContinuumRoboticsLab/opencr-mujoco, MIT); "
               f"marker offset from {files['pipeline'].name}",
        actuators=tuple(robot.tendon_names()),
        provenance={
            "positions_frame": "motion-capture frame (not registered to the base)",
            "servo_of_actuator": {name: f"servo_{sid}" for name, sid in zip(robot.tendon_names(), mapping["servos"])},
            "sign": ("positive = pull (tendon shortened)" if mapping["sign"] > 0
                     else "servo value negated: negative = pull in the source"),
            "pull_direction_fit_rms_deg": round(mapping["angle_rms_deg"], 2),
            "tracker_rotation_about_z_deg": round(mapping["rotation_deg"], 2),
            "pull_directions_deg": [round(e["direction_deg"], 1) for e in mapping["pulls"]],
        },
    )
    N = act.shape[0]
    return Dataset(meta, np.arange(N), np.array(trial_col, dtype=object), t, act, {"tip": tip},
                   label=np.array(label_col, dtype=object))
