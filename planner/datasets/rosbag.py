"""A ROS 2 bag (rosbag2: sqlite3 or MCAP) with actuator commands and motion-capture markers ->
``crp-dataset/1``, driven by a small map file (``crp-bagmap/1``, docs/datasets.md):

* actuators: ``sensor_msgs/JointState`` (``position``, ``velocity`` or ``effort``, picked by joint
  name) or ``std_msgs/Float64MultiArray`` / ``Float32MultiArray``;
* markers: ``geometry_msgs/PoseStamped``, ``PointStamped``, ``TransformStamped``,
  ``visualization_msgs/Marker`` or ``MarkerArray`` (picked by ``id``/``ns``);
* alignment: one sample per message of the reference marker; actuator values (and the other
  markers) are linearly interpolated at the sample time; the actuator stream is read ``delay``
  seconds earlier. The delay is either given or fitted: the constant shift that best explains the
  markers by a quadratic function of the actuators (a model-free stand-in for the robot), found
  on a coarse-to-fine grid within ``max_delay`` and reported with the fit residual at 0 and at
  the delay;
* trials: a ``std_msgs/String`` state topic (each message starts a trial with that id), or a gap
  in the reference stream, or one trial.

Two streams recorded on different clocks (header stamps vs receive times) differ by a constant:
that is what the delay absorbs, within ``max_delay``.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.datasets.format import Dataset, DatasetError, parse_meta, read_dataset, write_dataset
from planner.ros.bag import BagError, BagReader, full_type, header_ns

MAP_FORMAT = "crp-bagmap/1"
ACTUATOR_TYPES = ("sensor_msgs/msg/JointState", "std_msgs/msg/Float64MultiArray", "std_msgs/msg/Float32MultiArray")
MARKER_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PointStamped", "geometry_msgs/msg/TransformStamped",
                "visualization_msgs/msg/Marker", "visualization_msgs/msg/MarkerArray")
JOINT_FIELDS = ("position", "velocity", "effort")
STAMPS = ("header", "receive")
TOP_KEYS = {"format", "robot", "actuation", "name", "description", "source", "provenance", "actuators", "markers",
            "alignment", "segments", "labels", "trials"}
ACT_KEYS = {"topic", "field", "names", "scale", "stamp"}
MARKER_KEYS = {"name", "topic", "s", "offset", "scale", "stamp", "id", "ns"}
ALIGN_KEYS = {"reference", "delay", "max_delay", "max_gap"}
SEGMENT_KEYS = {"topic", "gap", "time", "prefix"}
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:/+-]*$")


def _fail(where: str, message: str) -> DatasetError:
    return DatasetError(f"{where}: {message}")


def _keys(table: Any, allowed: set[str], where: str) -> dict:
    if not isinstance(table, dict):
        raise _fail(where, f"expected a table, got {type(table).__name__}")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _fail(where, f"unknown key '{unknown[0]}'; allowed: {', '.join(sorted(allowed))}")
    return table


def _number(table: dict, key: str, where: str, default: float | None, low: float | None = None,
            positive: bool = False) -> float | None:
    value = table.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(where, f"key '{key}': got {value!r}, expected a number")
    if positive and value <= 0:
        raise _fail(where, f"key '{key}': got {value!r}, expected > 0")
    if low is not None and value < low:
        raise _fail(where, f"key '{key}': got {value!r}, expected >= {low:g}")
    return float(value)


def _choice(table: dict, key: str, where: str, allowed: tuple[str, ...], default: str | None) -> str | None:
    value = table.get(key, default)
    if value is not None and value not in allowed:
        raise _fail(where, f"key '{key}': got {value!r}, allowed: {', '.join(allowed)}")
    return value


@dataclass
class StreamSpec:
    topic: str
    scale: float = 1.0
    stamp: str | None = None            # header | receive | None = header where the type has one
    field: str = "position"
    names: list[str] | None = None
    id: int | None = None
    ns: str | None = None
    name: str = ""                     # marker name


@dataclass
class BagMap:
    meta_table: dict
    actuators: StreamSpec
    markers: list[StreamSpec]
    reference: str
    delay: float | None                 # None = fit
    max_delay: float
    max_gap: float | None
    segment_topic: str | None
    segment_gap: float | None
    time: str
    prefix: str
    label_topic: str | None
    trials: list[dict] = field(default_factory=list)
    where: str = "map"


def parse_map(data: dict, where: str) -> BagMap:
    """Validate a parsed ``crp-bagmap/1`` table (one-line errors naming key, value, allowed)."""
    _keys(data, TOP_KEYS, where)
    if data.get("format") != MAP_FORMAT:
        raise _fail(where, f"key 'format': got {data.get('format')!r}, expected {MAP_FORMAT!r}")
    act = _keys(data.get("actuators"), ACT_KEYS, f"{where}: [actuators]") if "actuators" in data else None
    if act is None:
        raise _fail(where, "missing [actuators] (topic of the actuator commands)")
    aw = f"{where}: [actuators]"
    if not isinstance(act.get("topic"), str):
        raise _fail(aw, "key 'topic': missing; the bag topic of the actuator commands, e.g. '/joint_states'")
    names = act.get("names")
    if names is not None and (not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names)):
        raise _fail(aw, f"key 'names': got {names!r}, expected a non-empty list of joint names")
    actuators = StreamSpec(act["topic"], _number(act, "scale", aw, 1.0), _choice(act, "stamp", aw, STAMPS, None),
                           _choice(act, "field", aw, JOINT_FIELDS, "position"), names)
    raw_markers = data.get("markers")
    if not isinstance(raw_markers, list) or not raw_markers:
        raise _fail(where, "missing [[markers]] (at least one: name, topic, s)")
    markers, meta_markers = [], []
    for i, m in enumerate(raw_markers):
        mw = f"{where}: markers[{i}]"
        _keys(m, MARKER_KEYS, mw)
        if not isinstance(m.get("topic"), str):
            raise _fail(mw, "key 'topic': missing; the bag topic of this marker, e.g. '/mocap/tip'")
        mid = m.get("id")
        if mid is not None and (isinstance(mid, bool) or not isinstance(mid, int)):
            raise _fail(mw, f"key 'id': got {mid!r}, expected an integer marker id")
        markers.append(StreamSpec(m["topic"], _number(m, "scale", mw, 1.0), _choice(m, "stamp", mw, STAMPS, None),
                                  id=mid, ns=m.get("ns"), name=str(m.get("name", ""))))
        meta_markers.append({k: m[k] for k in ("name", "s", "offset") if k in m})
    align = _keys(data.get("alignment", {}), ALIGN_KEYS, f"{where}: [alignment]")
    alw = f"{where}: [alignment]"
    names_m = [m.name for m in markers]
    reference = align.get("reference", names_m[0])
    if reference not in names_m:
        raise _fail(alw, f"key 'reference': got {reference!r}, allowed: {', '.join(names_m)}")
    delay_raw = align.get("delay", "fit")
    if delay_raw == "fit":
        delay = None
    elif isinstance(delay_raw, (int, float)) and not isinstance(delay_raw, bool) and math.isfinite(delay_raw):
        delay = float(delay_raw)
    else:
        raise _fail(alw, f"key 'delay': got {delay_raw!r}, expected 'fit' or seconds (markers lag commands by it)")
    seg = _keys(data.get("segments", {}), SEGMENT_KEYS, f"{where}: [segments]")
    sw = f"{where}: [segments]"
    if "topic" in seg and "gap" in seg:
        raise _fail(sw, "give 'topic' (a std_msgs/String trial topic) or 'gap' (s), not both")
    prefix = str(seg.get("prefix", "run"))
    if not _ID.match(prefix):
        raise _fail(sw, f"key 'prefix': got {prefix!r}, expected letters, digits, '_', '-', '.'")
    labels = _keys(data.get("labels", {}), {"topic"}, f"{where}: [labels]")
    trials = data.get("trials", [])
    if not isinstance(trials, list):
        raise _fail(where, "key 'trials': expected [[trials]] tables (id, split, pattern, label, description)")
    meta_table = {"format": "crp-dataset/1", **{k: data[k] for k in ("robot", "actuation", "name", "description",
                                                                       "source", "provenance") if k in data},
                  "markers": meta_markers}
    if names:
        meta_table["actuators"] = list(names)
    parse_meta(meta_table, where)   # robot, actuation, marker names/s/offset: the dataset's own rules
    return BagMap(meta_table, actuators, markers, reference, delay,
                  _number(align, "max_delay", alw, 0.5, low=0.0), _number(align, "max_gap", alw, None, positive=True),
                  seg.get("topic"), _number(seg, "gap", sw, None, positive=True),
                  _choice(seg, "time", sw, ("bag", "trial"), "bag"), prefix, labels.get("topic"), trials, where)


def read_map(path: str | Path) -> BagMap:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such map file (crp-bagmap/1, see docs/datasets.md)")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise DatasetError(f"{path}: TOML syntax error: {exc}") from None
    return parse_map(data, str(path))


# -- reading streams -----------------------------------------------------------------------------
def _check_topic(bag: BagReader, spec: StreamSpec, allowed: tuple[str, ...], what: str, where: str) -> str:
    if spec.topic not in bag.topics:
        raise BagError(f"{bag.path}: {what} topic '{spec.topic}' (from {where}) not in the bag; "
                       f"topics: {bag.describe_topics()}")
    msgtype = full_type(bag.topics[spec.topic])
    if msgtype not in allowed:
        raise BagError(f"{bag.path}: {what} topic '{spec.topic}' has type {msgtype}; allowed: {', '.join(allowed)}")
    return msgtype


def _stamp(message, receive_ns: int, mode: str | None, has_header: bool, where: str) -> int:
    if mode == "receive" or not has_header:
        if mode == "header":
            raise BagError(f"{where}: stamp = 'header' but the message type has no header; use 'receive'")
        return receive_ns
    ns = header_ns(message)
    return ns if ns > 0 or mode == "header" else receive_ns


def read_actuators(bag: BagReader, spec: StreamSpec, where: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(stamps ns, values (K, n) SI, names) of the actuator stream."""
    msgtype = _check_topic(bag, spec, ACTUATOR_TYPES, "actuator", where)
    times, rows = [], []
    names: list[str] | None = spec.names
    cache: tuple[tuple[str, ...], list[int]] | None = None
    joint = msgtype.endswith("JointState")
    for receive, m in bag.messages(spec.topic):
        if joint:
            values = np.asarray(getattr(m, spec.field), dtype=float)
            msg_names = tuple(m.name)
            if values.size == 0:
                continue  # a JointState without this field (e.g. effort only)
            if values.size != len(msg_names):
                raise BagError(f"{bag.path}: {spec.topic}: JointState has {len(msg_names)} names and "
                               f"{values.size} {spec.field} values")
            if cache is None or cache[0] != msg_names:
                want = names or list(msg_names)
                missing = [n for n in want if n not in msg_names]
                if missing:
                    raise BagError(f"{where}: [actuators] names: '{missing[0]}' is not a joint of {spec.topic}; "
                                   f"joints there: {', '.join(msg_names)}")
                cache = (msg_names, [msg_names.index(n) for n in want])
                names = want
            values = values[cache[1]]
        else:
            values = np.asarray(m.data, dtype=float)
            if names is None:
                names = [f"act_{i + 1}" for i in range(values.size)]
            if values.size != len(names):
                raise BagError(f"{where}: [actuators] names: {len(names)} given, but {spec.topic} carries "
                               f"{values.size} values")
        times.append(_stamp(m, receive, spec.stamp, joint, where))
        rows.append(values * spec.scale)
    if not rows:
        raise BagError(f"{bag.path}: actuator topic '{spec.topic}' has no messages with '{spec.field}' values")
    t = np.asarray(times, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], np.vstack(rows)[order], list(names)


def _marker_points(m, msgtype: str, spec: StreamSpec) -> list[tuple[Any, Any]]:
    """(message with the header, point) pairs a message contributes."""
    short = msgtype.rsplit("/", 1)[-1]
    if short == "PoseStamped":
        return [(m, m.pose.position)]
    if short == "PointStamped":
        return [(m, m.point)]
    if short == "TransformStamped":
        return [(m, m.transform.translation)]
    items = [m] if short == "Marker" else list(m.markers)
    return [(x, x.pose.position) for x in items
            if (spec.id is None or int(x.id) == spec.id) and (spec.ns is None or x.ns == spec.ns)]


def read_marker(bag: BagReader, spec: StreamSpec, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, positions (K, 3) m) of one marker (NaN coordinates = not seen)."""
    msgtype = _check_topic(bag, spec, MARKER_TYPES, f"marker '{spec.name}'", where)
    times, rows = [], []
    ids: set[int] = set()
    for receive, m in bag.messages(spec.topic):
        if msgtype.endswith("MarkerArray"):
            ids.update(int(x.id) for x in m.markers)
        for holder, p in _marker_points(m, msgtype, spec):
            times.append(_stamp(holder, receive, spec.stamp, True, where))
            rows.append((p.x * spec.scale, p.y * spec.scale, p.z * spec.scale))
    if msgtype.endswith("MarkerArray") and spec.id is None and len(ids) > 1:
        raise BagError(f"{where}: marker '{spec.name}': {spec.topic} holds marker ids {sorted(ids)}; give 'id'")
    if not rows:
        raise BagError(f"{bag.path}: marker '{spec.name}': no messages on '{spec.topic}'"
                       + (f" with id {spec.id}" if spec.id is not None else "")
                       + (f" ns {spec.ns!r}" if spec.ns else ""))
    t = np.asarray(times, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], np.asarray(rows, dtype=float)[order]


def read_states(bag: BagReader, topic: str, what: str, where: str) -> tuple[np.ndarray, list[str]]:
    """A std_msgs/String state topic: (stamps, texts); each message holds until the next."""
    if topic not in bag.topics:
        raise BagError(f"{bag.path}: {what} topic '{topic}' (from {where}) not in the bag; "
                       f"topics: {bag.describe_topics()}")
    if full_type(bag.topics[topic]) != "std_msgs/msg/String":
        raise BagError(f"{bag.path}: {what} topic '{topic}' has type {bag.topics[topic]}; allowed: std_msgs/msg/String")
    out = [(ns, m.data) for ns, m in bag.messages(topic)]
    out.sort(key=lambda x: x[0])
    return np.asarray([x[0] for x in out], dtype=np.int64), [x[1] for x in out]


# -- alignment ------------------------------------------------------------------------------------
def interp_rows(t_query: np.ndarray, t: np.ndarray, values: np.ndarray, max_gap: float | None) -> np.ndarray:
    """Linear interpolation of each column at ``t_query`` (s); NaN outside the stream or where the
    two neighbours are more than ``max_gap`` s apart (a gap in the recording is not bridged)."""
    out = np.empty((t_query.size, values.shape[1]))
    for j in range(values.shape[1]):
        out[:, j] = np.interp(t_query, t, values[:, j], left=np.nan, right=np.nan)
    if max_gap is not None and t.size > 1:
        i = np.clip(np.searchsorted(t, t_query, side="right"), 1, t.size - 1)
        span = t[i] - t[i - 1]
        exact = (t[i - 1] == t_query) | (t[i] == t_query)
        out[(span > max_gap) & ~exact] = np.nan
    return out


def _features(U: np.ndarray) -> np.ndarray:
    """[1, u, u_i u_j]: a smooth model-free map actuators -> marker, enough to see a time shift."""
    n = U.shape[1]
    quad = [U[:, i] * U[:, j] for i in range(n) for j in range(i, n)]
    return np.column_stack([np.ones(len(U)), U, *quad])


def _residual(tm: np.ndarray, P: np.ndarray, ta: np.ndarray, Z: np.ndarray, d: float, mask: np.ndarray) -> float:
    X = interp_rows(tm[mask] - d, ta, Z, None)
    ok = np.all(np.isfinite(X), axis=1)
    if ok.sum() < X.shape[1] + 5:
        return math.inf
    F = _features(X[ok])
    Y = P[mask][ok]
    G = F.T @ F                                  # normal equations: a few hundred solves stay fast
    coef = np.linalg.solve(G + 1e-9 * np.trace(G) / len(G) * np.eye(len(G)), F.T @ Y)
    r = Y - F @ coef
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def fit_delay(ta: np.ndarray, U: np.ndarray, tm: np.ndarray, P: np.ndarray, max_delay: float) -> dict:
    """The constant delay (s, markers lag commands) that best explains the markers ``P`` at ``tm``
    from the actuators ``U`` at ``ta`` shifted by it; coarse-to-fine grid, parabolic refinement."""
    seen = np.all(np.isfinite(P), axis=1)
    spread = U.std(axis=0)
    if not np.any(spread > 0) or seen.sum() < 10:
        return {"mode": "fit", "delay_s": 0.0,
                "note": "actuators do not move (or markers unseen): delay not observable"}
    Z = (U[:, spread > 0] - U[:, spread > 0].mean(axis=0)) / spread[spread > 0]
    mask = seen & (tm >= ta[0] + max_delay) & (tm <= ta[-1] - max_delay)
    if mask.sum() < Z.shape[1] + 30:
        mask = seen
    dt = float(np.median(np.diff(ta))) if ta.size > 1 else max_delay
    step = max(dt, 2 * max_delay / 100) if max_delay > 0 else 0.0
    grid = np.arange(-max_delay, max_delay + step / 2, step) if step > 0 else np.array([0.0])
    costs = [_residual(tm, P, ta, Z, d, mask) for d in grid]
    best = float(grid[int(np.argmin(costs))])
    if step > 0:
        fine = np.linspace(best - step, best + step, 21)
        fine = fine[np.abs(fine) <= max_delay + 1e-12]
        fcost = np.array([_residual(tm, P, ta, Z, d, mask) for d in fine])
        k = int(np.argmin(fcost))
        best = float(fine[k])
        if 0 < k < len(fine) - 1 and np.all(np.isfinite(fcost[k - 1:k + 2])):
            c0, c1, c2 = fcost[k - 1:k + 2]
            h = fine[1] - fine[0]
            denom = c0 - 2 * c1 + c2
            if denom > 0:
                best = float(np.clip(best + 0.5 * h * (c0 - c2) / denom, -max_delay, max_delay))

    def finite(v):
        return v if math.isfinite(v) else None

    out = {"mode": "fit", "observable": True, "delay_s": best, "max_delay_s": max_delay, "grid_step_s": step,
           "residual_at_zero_m": finite(_residual(tm, P, ta, Z, 0.0, mask)),
           "residual_at_delay_m": finite(_residual(tm, P, ta, Z, best, mask)), "samples_used": int(mask.sum())}
    finite_costs = np.array([c for c in costs if math.isfinite(c)])
    at_best = out["residual_at_delay_m"]
    if at_best and finite_costs.size > 2 and (np.median(finite_costs) - at_best) / at_best < 0.1:
        out["observable"] = False
        out["note"] = ("delay poorly determined: the fit is as good at every shift (the commands never revisit a "
                       "pose); record a repeated motion or give [alignment] delay")
    elif abs(abs(best) - max_delay) < (step or 1.0) * 0.5:
        out["note"] = f"the delay sits at the edge of +-{max_delay:g} s: raise [alignment] max_delay"
    return out


def _state_at(t_query: np.ndarray, t_state: np.ndarray, texts: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Index of the state message in force at each query time (-1 before the first)."""
    idx = np.searchsorted(t_state, t_query, side="right") - 1
    return idx, np.array([texts[i] if i >= 0 else "" for i in idx], dtype=object)


def _rate(t_ns: np.ndarray) -> float | None:
    if t_ns.size < 2:
        return None
    dt = np.median(np.diff(t_ns)) / 1e9
    return float(1.0 / dt) if dt > 0 else None


def convert_bag(bag_path: str | Path, map_path: str | Path | None, out: str | Path) -> tuple[Dataset, dict]:
    """Convert a bag into a ``crp-dataset/1`` directory ``out``; returns the dataset (read back,
    validated) and a report (streams, delay, dropped samples, trials)."""
    bag_path = Path(bag_path)
    if map_path is None:
        candidate = bag_path / "crp-map.toml" if bag_path.is_dir() else None
        if candidate is None or not candidate.is_file():
            raise DatasetError(f"{bag_path}: give --map (a crp-bagmap/1 file: topics, robot, markers); "
                               "none found inside the bag directory")
        map_path = candidate
    spec = read_map(map_path)
    where = spec.where
    with BagReader(bag_path) as bag:
        ta, U, names = read_actuators(bag, spec.actuators, where)
        marker_streams = {m.name: read_marker(bag, m, where) for m in spec.markers}
        seg = read_states(bag, spec.segment_topic, "trial", where) if spec.segment_topic else None
        labels = read_states(bag, spec.label_topic, "label", where) if spec.label_topic else None
    t_ref_ns, p_ref = marker_streams[spec.reference]
    origin = int(min(t_ref_ns.min(), ta.min()))
    tr = (t_ref_ns - origin) / 1e9
    ta_s = (ta - origin) / 1e9

    if spec.delay is None:
        delay = fit_delay(ta_s, U, tr, p_ref, spec.max_delay)
    else:
        delay = {"mode": "given", "delay_s": spec.delay}
    d = float(delay["delay_s"])
    act_gap = (spec.max_gap if spec.max_gap is not None
               else 5 * float(np.median(np.diff(ta_s))) if ta_s.size > 1 else None)
    if d == 0.0 and ta.size == t_ref_ns.size and np.array_equal(ta, t_ref_ns):
        act = U.copy()       # recorded in one loop: no interpolation at all
    else:
        act = interp_rows(tr - d, ta_s, U, act_gap)
    keep = np.all(np.isfinite(act), axis=1)
    if not keep.any():
        raise BagError(f"{bag_path}: no sample of marker '{spec.reference}' falls inside the actuator stream "
                       f"{spec.actuators.topic} (after a delay of {d:g} s); are they from the same recording?")
    markers = {}
    for m in spec.markers:
        t_ns, p = marker_streams[m.name]
        if m.name == spec.reference:
            markers[m.name] = p
        elif t_ns.size == t_ref_ns.size and np.array_equal(t_ns, t_ref_ns):
            markers[m.name] = p
        else:
            ts = (t_ns - origin) / 1e9
            gap = (spec.max_gap if spec.max_gap is not None
                   else (5 * float(np.median(np.diff(ts))) if ts.size > 1 else None))
            markers[m.name] = interp_rows(tr, ts, p, gap)

    # trials
    if seg is not None:
        idx, trial = _state_at(t_ref_ns, *seg)
        keep &= idx >= 0
        starts = np.where(idx >= 0, seg[0][np.maximum(idx, 0)], origin)
        bad = [x for x in set(seg[1]) if not _ID.match(x)]
        if bad:
            raise BagError(f"{bag_path}: trial topic {spec.segment_topic}: trial id {bad[0]!r} must use letters, "
                           "digits and _ . : / + -")
    else:
        if spec.segment_gap is not None:
            number = np.concatenate([[0], np.cumsum(np.diff(tr) > spec.segment_gap)])
        else:
            number = np.zeros(tr.size, dtype=int)
        trial = np.array([f"{spec.prefix}{k + 1:03d}" for k in number], dtype=object)
        first = {}
        for k, tid in enumerate(trial):
            first.setdefault(tid, t_ref_ns[k])
        starts = np.array([first[tid] for tid in trial], dtype=np.int64)
    t = (t_ref_ns - starts) / 1e9 if spec.time == "trial" else tr
    label = _state_at(t_ref_ns, *labels)[1] if labels is not None else None

    dropped = int((~keep).sum())
    sel = np.flatnonzero(keep)
    trial_ids = list(dict.fromkeys(str(x) for x in trial[sel]))
    info = {str(tr_["id"]): tr_ for tr_ in spec.trials if isinstance(tr_, dict) and "id" in tr_}
    meta_table = dict(spec.meta_table)
    meta_table["actuators"] = list(names)
    meta_table["trials"] = [info.get(tid, {"id": tid}) for tid in trial_ids]
    meta = parse_meta(meta_table, where)
    ds = Dataset(meta, np.arange(sel.size), trial[sel].astype(object), t[sel], act[sel],
                 {k: v[sel] for k, v in markers.items()},
                 label=None if label is None else label[sel].astype(object))
    write_dataset(ds, out)
    ds = read_dataset(out)
    unknown = sorted(set(info) - set(trial_ids))
    report = {
        "bag": str(bag_path), "map": str(map_path), "samples": len(ds), "dropped": dropped,
        "streams": {"actuators": {"topic": spec.actuators.topic, "messages": int(ta.size), "rate_hz": _rate(ta),
                                  "names": names},
                    **{f"marker {m.name}": {"topic": m.topic, "messages": int(marker_streams[m.name][0].size),
                                            "rate_hz": _rate(marker_streams[m.name][0])} for m in spec.markers}},
        "alignment": {"reference": spec.reference, **delay}, "trials": len(trial_ids),
        "warnings": ([f"{dropped} samples of '{spec.reference}' lie outside the actuator stream (or a gap in it) "
                      "and were dropped"] if dropped else [])
                    + ([f"[[trials]] {unknown[0]!r} (and {len(unknown) - 1} more) not found in the bag"]
                       if unknown else [])
                    + ([delay["note"]] if "note" in delay else []),
    }
    return ds, report
