"""Resampling to the pipeline rate: decimation for integer ratios, gaps never bridged."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from mocapfilter.skeleton.anglestream import AngleStream
from mocapfilter.skeleton.resample import resample, resampled_times
from mocapfilter.skeleton.sources import to_rate


def test_integer_ratios_are_plain_decimation():
    x = np.arange(121.0)
    np.testing.assert_array_equal(resample(x, 120, 30), x[::4])
    np.testing.assert_array_equal(resample(x, 60, 30), x[::2])
    np.testing.assert_array_equal(resample(x, 30, 30), x)


def test_non_integer_ratio_interpolates_linearly():
    x = np.arange(6.0) * 2.0  # a ramp at 25 fps
    got = resample(x, 25, 30)
    np.testing.assert_allclose(got, resampled_times(6, 25, 30) * 25 * 2.0)


def test_missing_neighbour_gives_missing_never_a_bridge():
    x = np.array([0.0, 1.0, np.nan, 3.0, 4.0])
    got = resample(x, 25, 30)
    times = resampled_times(5, 25, 30)
    near_gap = (times * 25 > 1) & (times * 25 < 3)
    assert np.all(np.isnan(got[near_gap]))
    assert np.all(np.isfinite(got[~near_gap]))


@given(st.integers(0, 400), st.sampled_from([24.0, 25.0, 29.97, 50.0, 60.0, 120.0, 240.0]))
def test_length_and_times_follow_the_duration(n, fps):
    x = np.linspace(0, 1, n)
    got = resample(x, fps, 30.0)
    assert len(got) == len(resampled_times(n, fps, 30.0))
    if n:
        assert resampled_times(n, fps, 30.0)[-1] <= (n - 1) / fps + 1e-9
        np.testing.assert_allclose(got, resampled_times(n, fps, 30.0) * fps / max(n - 1, 1),
                                   atol=1e-9)


def test_dropped_frames_become_missing_samples_on_a_uniform_grid():
    stream = AngleStream(np.array([0, 1, 4, 5]), np.array([0, 1, 4, 5]) / 30.0,
                         np.array([1.0, 2, 5, 6]), np.array([1.0, 2, 5, 6]), 30.0)
    grid = to_rate(stream, 30.0)
    np.testing.assert_array_equal(grid.frame, np.arange(6))
    np.testing.assert_array_equal(np.isnan(grid.left), [False, False, True, True, False, False])
