"""Shared test fixtures: where the read-only project data lives (../shared beside the repo)."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CMU = SHARED / "data" / "cmu"
KINECT = SHARED / "data" / "kinect" / "labanotation"


def need(path: Path) -> Path:
    """Skip the test (with the reason) when the shared data is absent, as in a user's clone."""
    if not path.exists():
        pytest.skip(f"{path} is absent: the shared data folder is not beside this clone")
    return path


@pytest.fixture
def cmu() -> Path:
    return need(CMU)
