"""Validation suites: each compares a model against something it was not built from (reference
solutions, published figures, measured data) and reports cases in the fixed JSON shape of
``crp validate SUITE --json``.

A suite is a module in :mod:`planner.validation.suites` defining ``SUITE`` (its name), ``SUMMARY``
and ``run(progress_factory, quick) -> dict`` (use :func:`case` and :func:`suite_result`).
Suites are discovered, so adding one is adding a file.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any

from planner.errors import RequestError
from planner.shared import shared_path as shared_path  # re-exported: the suites import it from here
from robots.plugins import constant, discover


def _suite_modules() -> dict[str, ModuleType]:
    return discover("planner.validation.suites", constant("SUITE"))


def suite_names() -> dict[str, str]:
    return {name: module.SUMMARY for name, module in sorted(_suite_modules().items())}


def get_suite(name: str) -> ModuleType:
    modules = _suite_modules()
    if name not in modules:
        raise RequestError(f"unknown validation suite '{name}'; suites: {', '.join(sorted(modules))}")
    return modules[name]


def case(name: str, value: float, unit: str, target: float, better: str, **extra: Any) -> dict:
    """One row of a validation table. ``better`` is ``lower`` (value <= target passes) or
    ``higher`` (value >= target passes)."""
    if better not in ("lower", "higher"):
        raise ValueError(f"better must be 'lower' or 'higher', got {better!r}")
    value = float(value)
    ok = math.isfinite(value) and (value <= target if better == "lower" else value >= target)
    row = {"name": name, "value": value if math.isfinite(value) else None, "unit": unit,
           "target": float(target), "better": better, "pass": bool(ok)}
    row.update(extra)
    return row


def suite_result(suite: str, cases: list[dict], **extra: Any) -> dict:
    out = {"suite": suite, "pass": bool(cases) and all(c["pass"] for c in cases), "cases": cases}
    out.update(extra)
    return out


def spread(items, n: int) -> list:
    """``n`` items drawn evenly across the whole of ``items`` (first and last included), for a
    ``--quick`` subset that covers the set instead of its first ``n``."""
    items = list(items)
    if n >= len(items):
        return items
    if n <= 1:
        return items[:1]
    idx = sorted({round(k * (len(items) - 1) / (n - 1)) for k in range(n)})
    return [items[i] for i in idx]


def run_suite(name: str, quick: bool = False, progress_factory=None) -> dict:
    """Run one suite; the result says whether it was the ``--quick`` subset (``"quick": true``) or
    the full set, so a quick result is never mistaken for a full one."""
    result = get_suite(name).run(progress_factory=progress_factory, quick=quick)
    if not isinstance(result, dict) or "cases" not in result:
        raise RequestError(f"suite {name} returned no cases")
    result["quick"] = bool(quick)
    return result


def skipped(suite: str, reason: str) -> dict:
    """A suite whose reference data is absent: it does not pass, and says why."""
    return {"suite": suite, "pass": False, "skipped": reason, "cases": []}
