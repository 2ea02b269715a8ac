"""The eval's reports: the benchmark's conditions and tuned baselines, and the real recordings."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import TRAIN_SKIP

pytest.importorskip("torch", reason=TRAIN_SKIP)
pytestmark = pytest.mark.train

from mocapfilter.models.training.data import Take, load_takes  # noqa: E402
from mocapfilter.models.training.evaluate import (  # noqa: E402
    GRID_ROWS,
    PROTOCOL_ROWS,
    ROWS,
    Cell,
    Condition,
    benchmark_input,
    best_baseline,
    format_table,
    run_method,
    tuned_baselines,
)
from mocapfilter.models.training.realdata import read_recordings, real_report, residual_sigma  # noqa: E402
from tests.conftest import CMU, KINECT, SHARED, need  # noqa: E402
from tests.modelkit import random_models  # noqa: E402

PRECOG = SHARED / "data" / "kinect" / "precog"


def _sine_take(name: str, subject: str, seconds: float = 12.0) -> Take:
    t = np.arange(int(seconds * 120)) / 120.0
    elbows = np.column_stack([60 + 40 * np.sin(2 * np.pi * t / 1.1), 50 + 30 * np.cos(2 * np.pi * t)])
    return Take(name, subject, 120.0, elbows, "walk")


def test_the_grid_has_every_jitter_level_with_and_without_gaps():
    assert len(PROTOCOL_ROWS) == 5 and all(not r.grid for r in PROTOCOL_ROWS)
    labels = {r.label for r in GRID_ROWS}
    for level in ("0.5 deg", "1 deg", "2 deg", "3 deg", "5 deg", "heavy tails + spikes",
                  "changing level"):
        assert {level, f"{level} + gaps"} <= labels
    assert len({r.label for r in ROWS}) == len(ROWS)


def test_rows_differing_only_in_noise_share_gaps_and_scale_the_same_jitter():
    take = _sine_take("07_01", "07")
    two, three = (next(r for r in GRID_ROWS if r.label == f"{s} deg + gaps") for s in (2, 3))
    a, b = benchmark_input(two, 0, take), benchmark_input(three, 0, take)
    np.testing.assert_array_equal(a.missing, b.missing)
    seen = ~a.missing
    np.testing.assert_allclose((b.raw - b.clean)[seen], 1.5 * (a.raw - a.clean)[seen], atol=1e-9)
    assert np.array_equal(benchmark_input(two, 0, take).raw, a.raw, equal_nan=True)


def test_baselines_are_tuned_per_condition_and_smooth_more_under_more_jitter():
    train = [_sine_take(f"01_{i:02d}", "01") for i in range(3)]
    low = tuned_baselines(train, Condition("low", "jitter", "walking", next(
        r.noise for r in GRID_ROWS if r.label == "0.5 deg")))
    high = tuned_baselines(train, Condition("high", "jitter", "walking", next(
        r.noise for r in GRID_ROWS if r.label == "5 deg")))
    assert high["sg_tuned"]["window"] > low["sg_tuned"]["window"]
    assert high["kalman_tuned"]["q"] < low["kalman_tuned"]["q"]
    assert high["one_euro_tuned"]["min_cutoff"] < low["one_euro_tuned"]["min_cutoff"]
    raw = benchmark_input(GRID_ROWS[8], 0, _sine_take("02_01", "02")).raw  # 5 deg
    tuned, fixed = run_method("sg_tuned", raw, high, {}), run_method("sg9", raw, high, {})
    assert not np.array_equal(tuned, fixed)


def test_the_table_names_the_best_baseline_and_the_goal_of_each_row():
    def cell(value: float) -> Cell:
        return Cell(rmse=[value], rmse_gaps=[value], p95=[value], smoothness=[1.0], coverage=[1.0])

    table = {"1 jitter": {"corrupt": cell(0.1), "sg9": cell(1.0), "kalman_tuned": cell(0.8),
                          "default": cell(0.72)},
             "3 deg": {"corrupt": cell(0.1), "sg9": cell(2.0), "sg_tuned": cell(1.5),
                       "default": cell(1.4)}}
    assert best_baseline(table["3 deg"]) == ("sg_tuned", 1.5)
    text = format_table(table)
    assert "| 1 jitter | 0.72 | kalman_tuned | 0.80 | 0.90 | 0.72 | <= 1 | yes |" in text
    assert "| 3 deg | 1.40 | sg_tuned | 1.50 | 0.93 | 0.70 | <= 0.9 | no |" in text


def test_real_report_scores_both_sensors_against_sg9_and_writes_plots(tmp_path):
    need(KINECT)
    need(PRECOG)
    recordings = read_recordings(KINECT.parent)
    assert {r.sensor for r in recordings} == {"Kinect v1", "Kinect v2"}
    assert sum(r.sensor == "Kinect v1" for r in recordings) == 36
    empty = next(r for r in recordings if r.name == "Seq4_10")
    assert np.isnan(empty.raw).all()
    walks = [t for t in load_takes(need(CMU), ["35"])]
    text, record = real_report(KINECT.parent, random_models(tmp_path / "m"), walks, tmp_path / "fig")
    rows = [line for line in text.splitlines()[2:] if line.startswith("|")]
    assert len(rows) == 2 * (5 + 2)  # two sensors x (linear, SG9, three tuned, two models)
    assert 1.5 < record["Kinect v1"]["level"] < 3.0 and record["Kinect v2"]["level"] < 1.0
    assert len(record["Kinect v1"]["curves"]) == 70  # Seq4_10 has no valid sample
    sg9 = next(line for line in rows if "Kinect v1" in line and "| sg9 |" in line)
    assert "| 1.00 | 1.000 (1.00-1.00) | 1.00 |" in sg9
    assert len(list((tmp_path / "fig").glob("kinect_*.png"))) == 7
    assert len(list((tmp_path / "fig").glob("precog_*.png"))) == 3


def test_residual_sigma_measures_white_noise_under_a_smooth_curve():
    rng = np.random.default_rng(0)
    t = np.arange(3000) / 30.0
    x = 60 + 30 * np.sin(2 * np.pi * 0.3 * t) + rng.normal(0, 2.0, len(t))
    assert abs(residual_sigma(x) - 2.0) < 0.1
    x[::20] = np.nan
    assert abs(residual_sigma(x) - 2.0) < 0.15
    assert np.isnan(residual_sigma(np.full(30, np.nan)))
