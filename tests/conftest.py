"""Shared test fixtures: where the read-only project data lives (../shared beside the repo), and
the skip of tests that need the train extra (torch, onnx) where it is not installed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CMU = SHARED / "data" / "cmu"
KINECT = SHARED / "data" / "kinect" / "labanotation"
TRAIN_EXTRA = ("torch", "onnx")
TRAIN_SKIP = ("needs the train extra (torch, onnx), not installed here: the README's second test "
              "step installs the CPU build of torch and runs these (pytest -m train)")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``train`` skip, saying why, when torch or onnx is missing.

    A test module that imports torch at its top skips itself instead (``pytest.importorskip`` with
    :data:`TRAIN_SKIP`), before that import can fail.
    """
    if all(importlib.util.find_spec(name) is not None for name in TRAIN_EXTRA):
        return
    for item in items:
        if item.get_closest_marker("train") is not None:
            item.add_marker(pytest.mark.skip(reason=TRAIN_SKIP))


def need(path: Path) -> Path:
    """Skip the test (with the reason) when the shared data is absent, as in a user's clone."""
    if not path.exists():
        pytest.skip(f"{path} is absent: the shared data folder is not beside this clone")
    return path


@pytest.fixture
def cmu() -> Path:
    return need(CMU)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """The shipped live model, from a copy of its folder (real files, no torch needed)."""
    from tests.modelkit import shipped_copies

    return shipped_copies(tmp_path_factory.mktemp("m"))["default"]


@pytest.fixture
def context():
    """A ZeroMQ context for one test; destroyed with linger 0, so what a failed test left open is
    closed instead of hanging in term()."""
    import zmq

    ctx = zmq.Context()
    yield ctx
    ctx.destroy(linger=0)
