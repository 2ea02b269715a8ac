"""The eval's real-Kinect report cleans every recording and reports what it kept."""

from __future__ import annotations

import re

import pytest

from tests.conftest import KINECT, TRAIN_SKIP, need
from tests.modelkit import random_models

pytest.importorskip("torch", reason=TRAIN_SKIP)
pytestmark = pytest.mark.train

from mocapfilter.models.training.evaluate import kinect_report  # noqa: E402


def test_kinect_report_has_a_row_per_file_and_model_and_writes_plots(tmp_path):
    need(KINECT)
    models = random_models(tmp_path / "m")
    text = kinect_report(KINECT, models, tmp_path / "fig")
    rows = [line for line in text.splitlines()[2:] if line.startswith("|")]
    files = sorted(KINECT.glob("*.csv"))
    assert len(rows) == len(files) * len(models)
    for row in rows:
        smooth, rom = row.split("|")[3:5]
        assert float(smooth) >= 0
        left, right = (float(x) for x in re.findall(r"[\d.]+", rom))
        assert left >= 0 and right >= 0
    assert len(list((tmp_path / "fig").glob("kinect_*.png"))) == len(files)
