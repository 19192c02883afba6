"""rosbag2 reading and writing through ``rosbags`` (pure Python: no ROS installation needed).

Bags are written in MCAP by default (one file, what Foxglove opens natively) or sqlite3 (the
rosbag2 default before Iron), always into a temporary directory renamed into place when complete,
so a crash never leaves a half-written bag under the requested name. Message classes come from
the ROS 2 Humble type store (the message definitions used here are identical in Humble, Iron and
Jazzy); a bag read back carries its own definitions, so bags from any distribution read.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from planner.errors import RequestError

STORAGES = ("mcap", "sqlite3")


class BagError(RequestError):
    """A bag cannot be read or written as asked (the message names the bag, topic, type, value)."""


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def full_type(name: str) -> str:
    """``sensor_msgs/JointState`` -> ``sensor_msgs/msg/JointState`` (ROS 2 spelling; both accepted)."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def msg(msgtype: str, **fields: Any):
    """A message object of ``msgtype`` from the type store."""
    return typestore().types[full_type(msgtype)](**fields)


def stamp_ns(t_s: float) -> int:
    """Seconds -> integer nanoseconds (what bags store)."""
    return int(round(float(t_s) * 1e9))


def time_msg(ns: int):
    return msg("builtin_interfaces/msg/Time", sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def header(ns: int, frame_id: str = ""):
    return msg("std_msgs/msg/Header", stamp=time_msg(ns), frame_id=frame_id)


def header_ns(message) -> int:
    """Nanoseconds of a message's ``header.stamp``."""
    st = message.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


_EMPTY = np.zeros(0, dtype=np.float64)


def _f64(values) -> np.ndarray:
    return _EMPTY if values is None else np.ascontiguousarray(values, dtype=np.float64).reshape(-1)


def joint_state(ns: int, names: Sequence[str], position=None, velocity=None, effort=None, frame_id: str = ""):
    return msg("sensor_msgs/msg/JointState", header=header(ns, frame_id), name=list(names),
               position=_f64(position), velocity=_f64(velocity), effort=_f64(effort))


def _point(xyz) -> Any:
    x, y, z = (float(v) for v in xyz)
    return msg("geometry_msgs/msg/Point", x=x, y=y, z=z)


def point_stamped(ns: int, xyz, frame_id: str = "base"):
    return msg("geometry_msgs/msg/PointStamped", header=header(ns, frame_id), point=_point(xyz))


def pose_stamped(ns: int, xyz, frame_id: str = "base"):
    pose = msg("geometry_msgs/msg/Pose", position=_point(xyz),
               orientation=msg("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0))
    return msg("geometry_msgs/msg/PoseStamped", header=header(ns, frame_id), pose=pose)


def nav_path(ns: int, times_ns: Sequence[int], points: np.ndarray, frame_id: str = "base"):
    poses = [pose_stamped(int(t), p, frame_id) for t, p in zip(times_ns, points)]
    return msg("nav_msgs/msg/Path", header=header(ns, frame_id), poses=poses)


def string(text: str):
    return msg("std_msgs/msg/String", data=str(text))


def duration_msg(seconds: float):
    ns = stamp_ns(seconds)
    return msg("builtin_interfaces/msg/Duration", sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


class BagWriter:
    """``with BagWriter(path) as bag: conn = bag.topic("/x", "std_msgs/msg/String"); bag.write(conn, ns, m)``.

    Writes into a temporary sibling directory and renames it to ``path`` on a clean exit
    (``replace=True`` swaps out an existing bag; otherwise an existing path is an error)."""

    def __init__(self, path: str | Path, storage: str = "mcap", replace: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f"bag storage {storage!r}: unknown; allowed: {', '.join(STORAGES)}")
        self.path = Path(path)
        if self.path.exists() and not replace:
            raise BagError(f"{self.path}: exists already; remove it or choose another path "
                           "(bags are never overwritten)")
        self.storage = storage
        self.replace = replace
        self._tmp: Path | None = None
        self._writer = None
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> "BagWriter":
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path.parent.mkdir(parents=True, exist_ok=True)
        parent = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self._tmp = parent / self.path.name        # the bag's file is named after its directory
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self._tmp, version=9, storage_plugin=plugin)
        self._writer.open()
        return self

    def topic(self, name: str, msgtype: str):
        msgtype = full_type(msgtype)
        if name not in self._conns:
            self._conns[name] = self._writer.add_connection(name, msgtype, typestore=typestore())
            self.counts[name] = 0
        return self._conns[name]

    def write(self, topic: str, msgtype: str, ns: int, message) -> None:
        conn = self.topic(topic, msgtype)
        self._writer.write(conn, int(ns), typestore().serialize_cdr(message, full_type(msgtype)))
        self.counts[topic] += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        parent = self._tmp.parent
        try:
            if exc_type is None:
                self._writer.close()
                if self.path.exists() and self.replace:
                    shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
                os.replace(self._tmp, self.path)
            else:
                try:
                    self._writer.close()
                except Exception:
                    pass
        finally:
            shutil.rmtree(parent, ignore_errors=True)


class BagReader:
    """A rosbag2 recording opened for reading: a directory with ``metadata.yaml`` (sqlite3 or MCAP;
    any name, ``x.bag`` included) or a single ``.mcap``/``.db3`` file. ``topics`` maps topic ->
    message type; :meth:`messages` yields ``(receive_ns, message)`` in time order. Messages are
    decoded with the definitions the bag carries (Humble's where it carries none)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (a rosbag2 directory with metadata.yaml, or a .mcap file)")
        self._reader = None

    def __enter__(self) -> "BagReader":
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.rosbag2 import Reader
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        try:
            self._reader = Reader(self.path)
            self._reader.open()
            types: dict = {}
            bare = False
            for c in self._reader.connections:
                if c.msgdef.format == MessageDefinitionFormat.MSG and c.msgdef.data:
                    types.update(get_types_from_msg(c.msgdef.data, c.msgtype))
                elif c.msgdef.format == MessageDefinitionFormat.IDL and c.msgdef.data:
                    types.update(get_types_from_idl(c.msgdef.data))
                else:
                    bare = True
            if bare:
                self._store = typestore()
            else:   # only the bag's own types: registering a whole distribution costs seconds
                self._store = get_typestore(Stores.EMPTY)
                self._store.register(types)
        except Exception as exc:  # rosbags raises several reader-specific types
            raise BagError(f"{self.path}: cannot open as a rosbag2 recording ({type(exc).__name__}: {exc})") from None
        self.topics = {c.topic: c.msgtype for c in self._reader.connections}
        return self

    def __exit__(self, *exc) -> None:
        if self._reader is not None:
            self._reader.close()

    def describe_topics(self) -> str:
        return ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())) or "none"

    def messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        conns = [c for c in self._reader.connections if c.topic == topic]
        for conn, ns, raw in self._reader.messages(connections=conns):
            if conn.ext.serialization_format != "cdr":
                raise BagError(f"{self.path}: topic {topic} is serialised as {conn.ext.serialization_format!r}; "
                               "allowed: cdr")
            yield int(ns), self._store.deserialize_cdr(raw, conn.msgtype)


def finite_or_nan(values) -> list[float]:
    return [float(v) if v is not None and math.isfinite(float(v)) else float("nan") for v in values]
