import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


@pytest.fixture
def shared():
    """Path to ../shared; skip (with the reason) when the reference material is absent."""
    if not SHARED.is_dir():
        pytest.skip(f"reference material not found at {SHARED}")
    return SHARED


def crp_command() -> list[str]:
    """How to run the installed `crp` entry point from tests (same interpreter)."""
    return [sys.executable, "-m", "planner.cli.main"]


os.environ.setdefault("MPLBACKEND", "Agg")
