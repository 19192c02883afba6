"""CasADi functions generated to C, compiled once with the system C compiler and kept on disk.

Compiling the rod's residual and Jacobian takes about a minute, so the shared library is cached
under a key the caller derives from what the code depends on (:func:`cache_key`), not from the
generated source: finding the cached library then needs no code generation at all.
Location: ``$CRP_CACHE_DIR``, else ``$XDG_CACHE_HOME/crp``, else ``~/.cache/crp``. The compiler is
``$CC`` when set (``CC=/nonexistent`` hides every compiler), else ``cc`` or ``gcc`` on PATH.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Callable, TypeVar

import casadi as ca

from solvers.errors import SolverError

T = TypeVar("T")

#: bump when the generated code changes shape, so stale libraries are not loaded
FORMAT = 1
FLAGS = ("-O1",)            # generated code: -O2 compiles the rod's Jacobian several times slower
SOURCE_FLAGS = ("-O3",)     # hand-written sources: small, and their loops vectorise


def cache_dir() -> Path:
    env = os.environ.get("CRP_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "crp"


def find_compiler() -> str | None:
    """Path of the C compiler to use, or None."""
    if "CC" in os.environ:
        return shutil.which(os.environ["CC"])
    return shutil.which("cc") or shutil.which("gcc")


def cache_key(*parts: object) -> str:
    """Hex digest of ``parts`` (JSON-serialisable), the CasADi version, the code format and flags."""
    blob = json.dumps([parts, ca.__version__, FORMAT, FLAGS, SOURCE_FLAGS], sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def library_path(tag: str) -> Path:
    """The cached library of ``tag`` (a C identifier that includes the cache key)."""
    return cache_dir() / f"{tag}.so"


def build_library(functions: list[ca.Function], tag: str, compiler: str,
                  note: Callable[[str], None] = lambda message: None, sources: tuple[Path, ...] = (),
                  defines: tuple[str, ...] = ()) -> Path:
    """Generate C for ``functions``, compile it with the hand-written ``sources`` (``defines``:
    ``NAME=VALUE`` for them) into the cached library of ``tag`` and return its path. Raises
    OSError / subprocess.SubprocessError when compiling fails. The library appears atomically
    (temp file + rename), so concurrent builders never load a half-written file."""
    target = library_path(tag)
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{tag}.c", {"with_header": False})
        for fun in functions:
            cg.add(fun)
        src = Path(cg.generate(tmp + os.sep))
        note(f"compiling {tag} ({src.stat().st_size / 1e6:.1f} MB of C, once; cached in {target.parent})")
        built = Path(tmp) / "lib.so"
        objects = []
        for i, source in enumerate(sources):
            objects.append(str(Path(tmp) / f"source{i}.o"))
            subprocess.run([compiler, *SOURCE_FLAGS, "-fPIC", "-c", *(f"-D{d}" for d in defines), str(source),
                            "-o", objects[-1]], check=True, capture_output=True, timeout=600)
        subprocess.run([compiler, *FLAGS, "-fPIC", "-shared", str(src), *objects, "-o", str(built), "-lm"],
                       check=True, capture_output=True, timeout=1800)
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        shutil.copyfile(built, partial)
        os.replace(partial, target)
    return target


def load_library(path: Path, names: list[str]) -> dict[str, ca.Function]:
    """The named functions of a compiled library (RuntimeError when it cannot be loaded)."""
    return {name: ca.external(name, str(path)) for name in names}



def source_digest(*sources: Path) -> str:
    """Short digest of the hand-written sources compiled into a library (part of its cache key);
    a missing source digests as missing, and building then fails with its OSError."""
    digest = hashlib.sha256()
    for source in sources:
        try:
            digest.update(source.read_bytes())
        except OSError:
            digest.update(b"<missing>")
    return digest.hexdigest()[:12]


def load_cached(tag: str, names: list[str], build: Callable[[str], object], make: Callable[[dict], T], what: str,
                required: bool, on_failure: Callable[[str], None] = lambda reason: None) -> T | None:
    """``make`` applied to the named functions of the cached library ``tag``; when the library is
    absent, ``build(compiler)`` makes it first. None when that is not possible (no compiler, a
    failed build or load: the caller keeps its uncompiled path; ``on_failure`` is told why a build
    or load failed); with ``required`` a :class:`SolverError` naming ``what`` instead."""
    try:
        path = library_path(tag)
        if not path.is_file():
            compiler = find_compiler()
            if compiler is None:
                if required:
                    raise SolverError(f"{what} needs a C compiler ($CC, cc or gcc); none found")
                return None
            build(compiler)
        return make(load_library(path, names))
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        reason = str(exc).splitlines()[0]
        if required:
            raise SolverError(f"{what} could not be built or loaded: {reason}") from None
        on_failure(reason)
        return None
