"""Where the read-only reference material lives: ``../shared`` beside the repository checkout.

A module of its own because every layer needs it (dataset sources, validation suites, tests)
and none of them should import another layer just to find a directory."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"


def shared_path(*parts: str) -> Path:
    """A path under ../shared (the read-only reference material next to the repository)."""
    return SHARED.joinpath(*parts)
