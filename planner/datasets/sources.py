"""Public recordings the product can convert, and a cache of their converted ``crp-dataset/1``
directories (``cache/datasets/<name>`` next to the package, or ``$CRP_CACHE_DIR/datasets``; never
committed). A converted directory is reused while the source files and the reader are unchanged."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from planner.datasets.format import Dataset, DatasetError, read_dataset, write_dataset
from planner.shared import shared_path

READER_VERSION = "1"


@dataclass(frozen=True)
class Source:
    name: str
    summary: str
    files: Callable[[Path], list[Path]]
    convert: Callable[[Path], tuple[Dataset, dict[str, str]]]


def _shared() -> Path:
    return shared_path("data")


def _opencr(version: str):
    def files(root: Path) -> list[Path]:
        from planner.datasets.opencr import source_files

        return list(source_files(root / "opencr-ftdcr", version).values())

    def convert(root: Path):
        from planner.datasets.opencr import convert as conv

        return conv(version, root / "opencr-ftdcr"), {}

    return files, convert


def _armlab_files(root: Path) -> list[Path]:
    path = root / "armlab-3cable" / "Dataset.txt"
    if not path.is_file():
        raise DatasetError(f"{path}: missing (the ARM-Lab 3-cable grid)")
    return [path]


def _armlab_convert(root: Path):
    from planner.datasets.armlab import convert

    ds, robot = convert(root / "armlab-3cable" / "Dataset.txt")
    return ds, {"robot.toml": robot}


SOURCES: dict[str, Source] = {
    "opencr-v4": Source("opencr-v4", "OpenCR FTDCR v4 (3 segments, 9 tendons, mocap tip; authors' train/val)",
                        *_opencr("v4")),
    "opencr-v6": Source("opencr-v6", "OpenCR FTDCR v6 (3 segments, 9 tendons, mocap tip; authors' train/val)",
                        *_opencr("v6")),
    "armlab": Source("armlab", "ARM-Lab 3-cable grid (interleaved blocks of sweep lines held out)",
                     _armlab_files, _armlab_convert),
}


def cache_root() -> Path:
    env = os.environ.get("CRP_CACHE_DIR")
    return (Path(env) if env else Path(__file__).resolve().parents[2] / "cache") / "datasets"


def _fingerprint(files: list[Path]) -> str:
    h = hashlib.sha1(READER_VERSION.encode())
    for reader in ("format.py", "opencr.py", "armlab.py", "sources.py"):
        h.update((Path(__file__).parent / reader).read_bytes())
    for f in files:
        st = f.stat()
        h.update(f"{f}:{st.st_size}:{int(st.st_mtime)}".encode())
    return h.hexdigest()


def convert_source(name: str, out: str | Path, root: Path | None = None) -> Dataset:
    """Convert source ``name`` into directory ``out``."""
    if name not in SOURCES:
        raise DatasetError(f"unknown data source {name!r}; sources: {', '.join(SOURCES)}")
    root = root or _shared()
    if not root.is_dir():
        raise DatasetError(f"{root}: reference data not found (expected ../shared/data next to the repository)")
    src = SOURCES[name]
    files = src.files(root)
    ds, extra = src.convert(root)
    out = Path(out)
    write_dataset(ds, out, extra_files=extra)
    (out / ".source.json").write_text(json.dumps({"source": name, "fingerprint": _fingerprint(files),
                                                   "files": [str(f) for f in files]}, indent=1))
    return read_dataset(out)


def converted(name: str, root: Path | None = None, refresh: bool = False) -> Path:
    """The cached conversion of source ``name`` (converted now if absent or stale)."""
    if name not in SOURCES:
        raise DatasetError(f"unknown data source {name!r}; sources: {', '.join(SOURCES)}")
    root = root or _shared()
    target = cache_root() / name
    stamp = target / ".source.json"
    if not refresh and stamp.is_file():
        try:
            files = SOURCES[name].files(root)
            if json.loads(stamp.read_text()).get("fingerprint") == _fingerprint(files):
                return target
        except (OSError, ValueError, DatasetError):
            pass
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=target.parent))
    try:
        convert_source(name, tmp, root)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return target


def resolve_data(spec: str | Path) -> Path:
    """A dataset directory, or the name of a convertible source (converted into the cache)."""
    path = Path(spec)
    if path.is_dir():
        return path
    if str(spec) in SOURCES:
        return converted(str(spec))
    raise DatasetError(f"{spec}: not a dataset directory nor a known source ({', '.join(SOURCES)})")
