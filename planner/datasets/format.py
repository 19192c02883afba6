"""The recorded-data format ``crp-dataset/1``: a directory with ``meta.toml`` and ``samples.csv``.

Calibration and the sim-to-real diagnosis read only this format; readers for other formats
(:mod:`planner.datasets.opencr`, :mod:`planner.datasets.armlab`) convert to it. The format is
documented in ``docs/datasets.md``; this module is its reference implementation: :func:`read_dataset`
validates everything on load and raises :class:`DatasetError` with one line naming the file, the
line or key, the value and what is allowed; :func:`write_dataset` writes a directory that reads back
identically.

Units are SI: actuation in N (tension), m (displacement, positive = tendon shortened) or Pa
(pressure); positions in m in the robot's base frame (as well as the recorder knows it: calibration
always fits a rigid registration); time in s; arc length in m.
"""

from __future__ import annotations

import csv
import io
import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import RequestError
from planner.fileio import atomic_write_text

FORMAT = "crp-dataset/1"
ACTUATIONS = {"tension": "N", "displacement": "m", "pressure": "Pa"}
SPLITS = ("train", "val", "test")
LOAD_COLUMNS = ("load_fx", "load_fy", "load_fz", "load_s")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:/+-]*$")


class DatasetError(RequestError):
    """A dataset directory does not follow ``crp-dataset/1`` (the message says where and why)."""


@dataclass(frozen=True)
class Marker:
    """A tracked point: attached to the backbone at arc length ``s`` (m from the base), displaced by
    ``offset`` (m) in the body frame there (z = backbone tangent). A tip marker on a stalk 8 mm
    beyond the tip is ``s = L, offset = (0, 0, 0.008)``."""

    name: str
    s: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Mount:
    """One way the robot was mounted: gravity (m/s^2) in the base frame while mounted so."""

    id: str
    gravity: tuple[float, float, float]


@dataclass(frozen=True)
class Trial:
    """Optional description of one continuous run (``samples.csv`` column ``trial``)."""

    id: str
    split: str | None = None
    pattern: str | None = None
    label: str | None = None
    description: str = ""


@dataclass
class Meta:
    robot: str
    actuation: str
    markers: tuple[Marker, ...]
    mounts: tuple[Mount, ...] = ()
    trials: tuple[Trial, ...] = ()
    name: str = ""
    description: str = ""
    source: str = ""
    actuators: tuple[str, ...] = ()
    provenance: dict = field(default_factory=dict)

    @property
    def unit(self) -> str:
        return ACTUATIONS[self.actuation]


@dataclass
class Dataset:
    """A validated dataset in memory. Arrays are row-aligned (N samples)."""

    meta: Meta
    sample: np.ndarray                 # (N,) int
    trial: np.ndarray                  # (N,) str
    t: np.ndarray                      # (N,) s
    act: np.ndarray                    # (N, n) actuation
    markers: dict[str, np.ndarray]     # name -> (N, 3) m, NaN where not seen
    mount: np.ndarray | None = None    # (N,) str
    loads: np.ndarray | None = None    # (N, 4): fx, fy, fz (N, base frame), s (m)
    label: np.ndarray | None = None    # (N,) str, free per-sample tag
    path: Path | None = None

    # -- basic views ------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.sample.size)

    @property
    def n_actuators(self) -> int:
        return int(self.act.shape[1])

    @property
    def marker_names(self) -> list[str]:
        return [m.name for m in self.meta.markers]

    def marker(self, name: str) -> Marker:
        for m in self.meta.markers:
            if m.name == name:
                return m
        raise DatasetError(f"dataset has no marker {name!r}; markers: {', '.join(self.marker_names)}")

    def positions(self) -> np.ndarray:
        """(N, n_markers, 3) marker positions in meta order."""
        return np.stack([self.markers[m.name] for m in self.meta.markers], axis=1)

    def trial_ids(self) -> list[str]:
        """Trial ids in order of first appearance."""
        seen: dict[str, None] = {}
        for tr in self.trial:
            seen.setdefault(str(tr), None)
        return list(seen)

    def trial_order(self) -> np.ndarray:
        """Row order grouping the rows by trial (first-appearance order), in time order within a
        trial (file order among equal times): what effects with memory need."""
        rank = {tid: k for k, tid in enumerate(self.trial_ids())}
        keys = np.array([rank[str(t)] for t in self.trial])
        return np.lexsort((np.arange(len(keys)), np.asarray(self.t, dtype=float), keys))

    def trial_info(self, trial_id: str) -> Trial:
        for tr in self.meta.trials:
            if tr.id == trial_id:
                return tr
        return Trial(trial_id)

    def trial_split(self) -> dict[str, str | None]:
        return {tid: self.trial_info(tid).split for tid in self.trial_ids()}

    def split_mask(self, split: str) -> np.ndarray:
        """Samples whose trial carries ``split`` in meta.toml."""
        wanted = {tid for tid, sp in self.trial_split().items() if sp == split}
        return np.array([str(t) in wanted for t in self.trial], dtype=bool)

    def patterns(self) -> np.ndarray:
        """Per-sample motion-pattern name, for reporting: the sample's ``label`` when it has one,
        else its trial's ``pattern`` (``""`` when neither is given)."""
        by_trial = {tr.id: tr.pattern or "" for tr in self.meta.trials}
        out = np.array([by_trial.get(str(t), "") for t in self.trial], dtype=object)
        if self.label is not None:
            has = np.array([bool(x) for x in self.label])
            out[has] = self.label[has]
        return out

    def subset(self, mask: np.ndarray) -> "Dataset":
        mask = np.asarray(mask)

        def pick(a):
            return None if a is None else a[mask]

        kept = set(str(t) for t in self.trial[mask])
        meta = replace(self.meta, trials=tuple(tr for tr in self.meta.trials if tr.id in kept))
        return Dataset(meta, self.sample[mask], self.trial[mask], self.t[mask], self.act[mask],
                       {k: v[mask] for k, v in self.markers.items()}, pick(self.mount), pick(self.loads),
                       pick(self.label), self.path)

    def gravity_per_sample(self) -> np.ndarray | None:
        """(N, 3) gravity in the base frame from each sample's mount, or None without mounts."""
        if self.mount is None or not self.meta.mounts:
            return None
        table = {m.id: np.asarray(m.gravity, dtype=float) for m in self.meta.mounts}
        return np.stack([table[str(m)] for m in self.mount])

    def summary(self) -> dict[str, Any]:
        splits: dict[str, int] = {}
        for tid, sp in self.trial_split().items():
            splits[sp or "unassigned"] = splits.get(sp or "unassigned", 0) + 1
        lo, hi = np.nanmin(self.act, axis=0), np.nanmax(self.act, axis=0)
        return {
            "format": FORMAT, "name": self.meta.name, "robot": self.meta.robot,
            "actuation": self.meta.actuation, "unit": self.meta.unit, "samples": len(self),
            "trials": len(self.trial_ids()), "trials_by_split": splits,
            "markers": [{"name": m.name, "s": m.s, "offset": list(m.offset)} for m in self.meta.markers],
            "mounts": [{"id": m.id, "gravity": list(m.gravity)} for m in self.meta.mounts],
            "actuation_range": [[float(a), float(b)] for a, b in zip(lo, hi)],
        }

    def resolve_robot(self) -> str | Path:
        """The robot description this dataset names: a file in the dataset directory, or a
        built-in name."""
        robot = self.meta.robot
        if self.path is not None and (robot.endswith(".toml") or (self.path / robot).is_file()):
            candidate = self.path / robot
            if not candidate.is_file():
                raise DatasetError(f"{self.path / 'meta.toml'}: key 'robot': file {robot!r} "
                                   "not found in the dataset directory")
            return candidate
        return robot


# ---------------------------------------------------------------------------------------------
# reading


def _fail(where: str, message: str) -> DatasetError:
    return DatasetError(f"{where}: {message}")


def _vec3(value: Any, where: str, key: str) -> tuple[float, float, float]:
    ok = (isinstance(value, list) and len(value) == 3
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value))
    if not ok:
        raise _fail(where, f"key '{key}': got {value!r}, expected a list of 3 finite numbers")
    return (float(value[0]), float(value[1]), float(value[2]))


def _string(table: dict, key: str, where: str, required: bool = False, default: str = "") -> str:
    if key not in table:
        if required:
            raise _fail(where, f"key '{key}': missing")
        return default
    value = table[key]
    if not isinstance(value, str):
        raise _fail(where, f"key '{key}': got {value!r}, expected a string")
    return value


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _fail(where, f"unknown key '{unknown[0]}'; allowed keys: {', '.join(sorted(allowed))}")


META_KEYS = {"format", "robot", "actuation", "markers", "mounts", "trials", "name", "description", "source",
             "actuators", "provenance"}


def parse_meta(data: dict, where: str) -> Meta:
    """Validate a parsed meta.toml table."""
    _check_keys(data, META_KEYS, where)
    fmt = _string(data, "format", where, required=True)
    if fmt != FORMAT:
        raise _fail(where, f"key 'format': got {fmt!r}, expected {FORMAT!r}")
    robot = _string(data, "robot", where, required=True)
    if not robot:
        raise _fail(where, "key 'robot': empty; give a description file in the dataset dir or a built-in name")
    actuation = _string(data, "actuation", where, required=True)
    if actuation not in ACTUATIONS:
        raise _fail(where, f"key 'actuation': got {actuation!r}, expected one of {', '.join(ACTUATIONS)}")
    markers = []
    raw_markers = data.get("markers")
    if not isinstance(raw_markers, list) or not raw_markers:
        raise _fail(where, "key 'markers': missing; expected at least one [[markers]] block with name and s")
    for i, m in enumerate(raw_markers):
        mw = f"{where}: markers[{i}]"
        if not isinstance(m, dict):
            raise DatasetError(f"{mw}: expected a table")
        _check_keys(m, {"name", "s", "offset"}, mw)
        name = _string(m, "name", mw, required=True)
        if not _NAME.match(name):
            raise DatasetError(f"{mw}: key 'name': got {name!r}, "
                               "expected letters, digits, '_' or '-', starting with a letter")
        s = m.get("s")
        if not isinstance(s, (int, float)) or isinstance(s, bool) or not math.isfinite(s) or s < 0:
            raise DatasetError(f"{mw}: key 's': got {s!r}, expected an arc length >= 0 in m")
        offset = _vec3(m["offset"], mw, "offset") if "offset" in m else (0.0, 0.0, 0.0)
        markers.append(Marker(name, float(s), offset))
    names = [m.name for m in markers]
    if len(set(names)) != len(names):
        raise _fail(where, f"key 'markers': names must be unique, got {names}")
    mounts = []
    for i, m in enumerate(data.get("mounts", []) or []):
        mw = f"{where}: mounts[{i}]"
        if not isinstance(m, dict):
            raise DatasetError(f"{mw}: expected a table")
        _check_keys(m, {"id", "gravity", "description"}, mw)
        mid = m.get("id")
        if isinstance(mid, int) and not isinstance(mid, bool):
            mid = str(mid)
        if not isinstance(mid, str) or not _ID.match(mid):
            raise DatasetError(f"{mw}: key 'id': got {m.get('id')!r}, expected a short identifier")
        if "gravity" not in m:
            raise DatasetError(f"{mw}: key 'gravity': missing; expected [gx, gy, gz] in m/s^2, base frame")
        mounts.append(Mount(mid, _vec3(m["gravity"], mw, "gravity")))
    if len({m.id for m in mounts}) != len(mounts):
        raise _fail(where, "key 'mounts': ids must be unique")
    trials = []
    for i, tr in enumerate(data.get("trials", []) or []):
        tw = f"{where}: trials[{i}]"
        if not isinstance(tr, dict):
            raise DatasetError(f"{tw}: expected a table")
        _check_keys(tr, {"id", "split", "pattern", "label", "description"}, tw)
        tid = _string(tr, "id", tw, required=True)
        split = tr.get("split")
        if split is not None and split not in SPLITS:
            raise DatasetError(f"{tw}: key 'split': got {split!r}, expected one of {', '.join(SPLITS)}")
        trials.append(Trial(tid, split, _string(tr, "pattern", tw) or None, _string(tr, "label", tw) or None,
                            _string(tr, "description", tw)))
    if len({t.id for t in trials}) != len(trials):
        raise _fail(where, "key 'trials': ids must be unique")
    actuators = data.get("actuators", [])
    if not isinstance(actuators, list) or not all(isinstance(a, str) for a in actuators):
        raise _fail(where, f"key 'actuators': got {actuators!r}, expected a list of names")
    provenance = data.get("provenance", {})
    if not isinstance(provenance, dict):
        raise _fail(where, "key 'provenance': expected a table")
    return Meta(robot=robot, actuation=actuation, markers=tuple(markers), mounts=tuple(mounts),
                trials=tuple(trials), name=_string(data, "name", where),
                description=_string(data, "description", where),
                source=_string(data, "source", where), actuators=tuple(actuators), provenance=provenance)


def _float_cell(text: str, where: str, column: str, allow_empty: bool) -> float:
    text = text.strip()
    if text == "" or text.lower() == "nan":
        if allow_empty:
            return math.nan
        raise DatasetError(f"{where}: column '{column}' is empty; a value is required")
    try:
        value = float(text)
    except ValueError:
        raise DatasetError(f"{where}: column '{column}': got {text!r}, expected a number") from None
    if not math.isfinite(value):
        raise DatasetError(f"{where}: column '{column}': got {text!r}, expected a finite number")
    return value


def read_dataset(directory: str | Path) -> Dataset:
    """Read and validate a ``crp-dataset/1`` directory."""
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetError(f"{directory}: no such dataset directory (expected meta.toml and samples.csv in it)")
    meta_path, csv_path = directory / "meta.toml", directory / "samples.csv"
    if not meta_path.is_file():
        raise DatasetError(f"{meta_path}: missing (a crp-dataset/1 directory holds meta.toml and samples.csv)")
    if not csv_path.is_file():
        raise DatasetError(f"{csv_path}: missing (a crp-dataset/1 directory holds meta.toml and samples.csv)")
    try:
        with open(meta_path, "rb") as handle:
            raw = tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise DatasetError(f"{meta_path}: TOML syntax error: {exc}") from None
    meta = parse_meta(raw, str(meta_path))
    with open(csv_path, newline="", encoding="utf-8") as handle:
        text = handle.read()
    ds = parse_samples(text, meta, str(csv_path))
    ds.path = directory
    return ds


def parse_samples(text: str, meta: Meta, where: str = "samples.csv") -> Dataset:
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise DatasetError(f"{where}: empty file; expected a header line") from None
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise DatasetError(f"{where}: line 1: duplicate column '{dup[0]}'")
    for required in ("sample", "trial", "t"):
        if required not in header:
            raise DatasetError(f"{where}: line 1: missing column '{required}' "
                               "(required: sample, trial, t, act_1..act_n, <marker>_x/_y/_z)")
    act_cols = sorted((h for h in header if re.fullmatch(r"act_\d+", h)), key=lambda h: int(h[4:]))
    n_act = len(act_cols)
    if n_act == 0:
        raise DatasetError(f"{where}: line 1: no actuation columns; expected act_1..act_n")
    expected = [f"act_{i + 1}" for i in range(n_act)]
    if act_cols != expected:
        missing = sorted(set(expected) - set(act_cols), key=lambda h: int(h[4:]))
        raise DatasetError(f"{where}: line 1: actuation columns must be act_1..act_{n_act} without gaps; "
                           f"missing {missing[0]}")
    if meta.actuators and len(meta.actuators) != n_act:
        raise DatasetError(f"{where}: {n_act} actuation columns but meta.toml names {len(meta.actuators)} actuators")
    marker_cols = []
    for m in meta.markers:
        cols = [f"{m.name}_{a}" for a in "xyz"]
        for c in cols:
            if c not in header:
                raise DatasetError(f"{where}: line 1: missing column '{c}' for marker '{m.name}' of meta.toml")
        marker_cols.append(cols)
    has_loads = any(c in header for c in LOAD_COLUMNS)
    if has_loads and not all(c in header for c in LOAD_COLUMNS):
        missing = [c for c in LOAD_COLUMNS if c not in header]
        raise DatasetError(f"{where}: line 1: load columns come together ({', '.join(LOAD_COLUMNS)}); "
                           f"missing {missing[0]}")
    allowed = {"sample", "trial", "t", "mount", "label", *act_cols, *(c for cols in marker_cols for c in cols)}
    if has_loads:
        allowed |= set(LOAD_COLUMNS)
    for h in header:
        if h not in allowed:
            hint = " (a marker column for a marker missing from meta.toml?)" if re.search(r"_[xyz]$", h) else ""
            raise DatasetError(f"{where}: line 1: unknown column '{h}'{hint}; allowed: sample, trial, t, mount, label, "
                               f"act_1..act_n, load_fx/fy/fz/s, <marker>_x/_y/_z")
    has_mount = "mount" in header
    if has_mount and not meta.mounts:
        raise DatasetError(f"{where}: line 1: column 'mount' given but meta.toml has no [[mounts]]")
    idx = {h: i for i, h in enumerate(header)}
    rows = list(reader)
    if not rows:
        raise DatasetError(f"{where}: no samples after the header")
    N = len(rows)
    sample = np.empty(N, dtype=np.int64)
    trial = np.empty(N, dtype=object)
    t = np.empty(N)
    act = np.empty((N, n_act))
    pos = np.empty((N, len(meta.markers), 3))
    mount = np.empty(N, dtype=object) if has_mount else None
    loads = np.empty((N, 4)) if has_loads else None
    label = np.empty(N, dtype=object) if "label" in header else None
    mount_ids = {m.id for m in meta.mounts}
    for r, row in enumerate(rows):
        line = f"{where}: line {r + 2}"
        if len(row) != len(header):
            raise DatasetError(f"{line}: {len(row)} fields, expected {len(header)} (as in the header)")
        try:
            sample[r] = int(row[idx["sample"]])
        except ValueError:
            raise DatasetError(f"{line}: column 'sample': got {row[idx['sample']]!r}, expected an integer") from None
        tr = row[idx["trial"]].strip()
        if not tr:
            raise DatasetError(f"{line}: column 'trial' is empty; every sample belongs to a trial (one continuous run)")
        trial[r] = tr
        t[r] = _float_cell(row[idx["t"]], line, "t", False)
        for j, c in enumerate(act_cols):
            act[r, j] = _float_cell(row[idx[c]], line, c, False)
        for k, cols in enumerate(marker_cols):
            for a, c in enumerate(cols):
                pos[r, k, a] = _float_cell(row[idx[c]], line, c, True)
            if np.isnan(pos[r, k]).any() and not np.isnan(pos[r, k]).all():
                raise DatasetError(f"{line}: marker '{meta.markers[k].name}' is partly missing; "
                                   "leave all of x, y, z empty or none")
        if has_mount:
            mid = row[idx["mount"]].strip()
            if mid not in mount_ids:
                raise DatasetError(f"{line}: column 'mount': got {mid!r}, "
                                   f"expected one of {', '.join(sorted(mount_ids))}")
            mount[r] = mid
        if has_loads:
            for j, c in enumerate(LOAD_COLUMNS):
                loads[r, j] = _float_cell(row[idx[c]], line, c, False)
            if loads[r, 3] < 0:
                raise DatasetError(f"{line}: column 'load_s': got {loads[r, 3]}, expected an arc length >= 0 m")
        if label is not None:
            label[r] = row[idx["label"]].strip()
    if len(np.unique(sample)) != N:
        values, counts = np.unique(sample, return_counts=True)
        raise DatasetError(f"{where}: column 'sample': value {int(values[counts > 1][0])} appears more than once; "
                           "samples must be unique")
    if np.all(np.isnan(pos)):
        raise DatasetError(f"{where}: no marker position is given in any sample")
    # time runs forward within each trial (file order)
    last: dict[str, tuple[float, int]] = {}
    for r in range(N):
        prev = last.get(trial[r])
        if prev is not None and t[r] < prev[0]:
            raise DatasetError(f"{where}: line {r + 2}: column 't': {t[r]} s is earlier than {prev[0]} s on line "
                               f"{prev[1] + 2} of the same trial {trial[r]!r}; "
                               "time must not run backwards within a trial")
        last[trial[r]] = (t[r], r)
    known = {tr.id for tr in meta.trials}
    if meta.trials:
        missing = [tid for tid in dict.fromkeys(trial) if tid not in known]
        if missing:
            raise DatasetError(f"{where}: trial {missing[0]!r} is not listed in meta.toml [[trials]] "
                               "(list every trial there, or none)")
    markers = {m.name: pos[:, k, :] for k, m in enumerate(meta.markers)}
    return Dataset(meta, sample, trial, t, act, markers, mount, loads, label)


# ---------------------------------------------------------------------------------------------
# writing


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_str(k)


def meta_to_toml(meta: Meta) -> str:
    lines = [f"format = {_toml_str(FORMAT)}"]
    for key in ("name", "description", "source"):
        if getattr(meta, key):
            lines.append(f"{key} = {_toml_str(getattr(meta, key))}")
    lines.append(f"robot = {_toml_str(meta.robot)}")
    lines.append(f"actuation = {_toml_str(meta.actuation)}   # {ACTUATIONS[meta.actuation]}"
                 + (", positive = tendon shortened" if meta.actuation == "displacement" else ""))
    if meta.actuators:
        lines.append(f"actuators = {_toml_value(list(meta.actuators))}")
    if meta.provenance:
        lines.append("")
        lines.append("[provenance]")
        for k, v in meta.provenance.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for m in meta.markers:
        lines += ["", "[[markers]]", f"name = {_toml_str(m.name)}", f"s = {m.s!r}   # m from the base"]
        if any(m.offset):
            lines.append(f"offset = {_toml_value(list(m.offset))}   # m, body frame at s (z = tangent)")
    for m in meta.mounts:
        lines += ["", "[[mounts]]", f"id = {_toml_str(m.id)}",
                  f"gravity = {_toml_value(list(m.gravity))}   # m/s^2, base frame"]
    for tr in meta.trials:
        lines += ["", "[[trials]]", f"id = {_toml_str(tr.id)}"]
        for key in ("split", "pattern", "label", "description"):
            if getattr(tr, key):
                lines.append(f"{key} = {_toml_str(getattr(tr, key))}")
    return "\n".join(lines) + "\n"


def _num(v: float) -> str:
    return "" if not np.isfinite(v) else repr(float(v))


def samples_to_csv(ds: Dataset) -> str:
    header = ["sample", "trial", "t"]
    if ds.mount is not None:
        header.append("mount")
    header += [f"act_{i + 1}" for i in range(ds.n_actuators)]
    if ds.loads is not None:
        header += list(LOAD_COLUMNS)
    for m in ds.meta.markers:
        header += [f"{m.name}_{a}" for a in "xyz"]
    if ds.label is not None:
        header.append("label")
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    for r in range(len(ds)):
        row = [int(ds.sample[r]), ds.trial[r], _num(ds.t[r])]
        if ds.mount is not None:
            row.append(ds.mount[r])
        row += [_num(v) for v in ds.act[r]]
        if ds.loads is not None:
            row += [_num(v) for v in ds.loads[r]]
        for m in ds.meta.markers:
            row += [_num(v) for v in ds.markers[m.name][r]]
        if ds.label is not None:
            row.append(ds.label[r])
        w.writerow(row)
    return out.getvalue()


def write_dataset(ds: Dataset, directory: str | Path, extra_files: dict[str, str] | None = None) -> Path:
    """Write ``meta.toml`` and ``samples.csv`` (atomically each), plus ``extra_files`` (name -> text,
    e.g. a ``robot.toml`` the meta names). The result is validated by reading it back."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for name, text in (extra_files or {}).items():
        atomic_write_text(directory / name, text)
    atomic_write_text(directory / "samples.csv", samples_to_csv(ds))
    atomic_write_text(directory / "meta.toml", meta_to_toml(ds.meta))
    read_dataset(directory)
    return directory


def check_against_robot(ds: Dataset, robot, model=None) -> list[str]:
    """Consistency of a dataset with a robot description (and a model): actuator count, actuation
    mode, marker arc lengths within the body. Returns warnings; raises on hard mismatches."""
    warnings = []
    n = ds.n_actuators
    names = None
    if model is not None:
        names = model.actuator_names()
        if model.actuation != ds.meta.actuation:
            raise DatasetError(f"dataset actuation is {ds.meta.actuation!r} but model '{model.name}' takes "
                               f"{model.actuation!r}")
    else:
        names = robot.actuator_names()
    if names is not None and len(names) != n:
        raise DatasetError(f"dataset has {n} actuation columns but robot '{robot.name}' has {len(names)} actuators "
                           f"({', '.join(names)})")
    if names is not None and ds.meta.actuators and list(ds.meta.actuators) != list(names):
        warnings.append(f"dataset actuator names {list(ds.meta.actuators)} differ from the robot's {names}")
    length = robot.length
    for m in ds.meta.markers:
        if m.s > length + 1e-9:
            raise DatasetError(f"marker '{m.name}' at s = {m.s} m lies beyond the robot's length {length} m "
                               "(put a marker on a stalk at s = L with an offset)")
    if model is not None:
        lo, hi = model.actuator_bounds()
        over = (ds.act < lo - 1e-12) | (ds.act > hi + 1e-12)
        if over.any():
            j = int(np.argwhere(over)[0][1])
            warnings.append(f"{int(over.sum())} actuation values outside the robot's limits (first: act_{j + 1} "
                            f"outside [{lo[j]:.4g}, {hi[j]:.4g}] {ds.meta.unit})")
    return warnings
