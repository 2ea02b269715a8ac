"""The measured jitter level and the spike rejection: right values, and live == batch bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapfilter.models.corruption import Corruption, jitter_noise
from mocapfilter.models.noise import (
    LEVEL_PRIOR,
    SPIKE_DELAY,
    LiveNoise,
    _decide,
    despike,
    levels,
    residuals,
)


def _live(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    noise = LiveNoise()
    out = [y for y in (noise.push(a, b) for a, b in raw) if y is not None]
    assert len(out) == max(0, len(raw) - SPIKE_DELAY)
    out += noise.flush()
    return np.array(noise.level).reshape(-1, 2), np.array(out).reshape(-1, 2)


def _motion(n: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) / 30.0
    return np.column_stack([60 + 40 * np.sin(2 * np.pi * t / 1.1 + rng.uniform(0, 6)),
                            50 + 30 * np.sin(2 * np.pi * t / 2.3 + rng.uniform(0, 6))])


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 400), st.floats(0.0, 0.9), st.floats(0.0, 0.1), st.integers(0, 2**32 - 1))
def test_live_levels_and_despiking_are_the_batch_values_bit_for_bit(n, gap_chance, spikes, seed):
    rng = np.random.default_rng(seed)
    raw = _motion(n, rng) + rng.standard_t(3, (n, 2)) * rng.uniform(0.1, 5)
    hit = rng.uniform(size=raw.shape) < spikes
    raw[hit] += 30.0
    raw[rng.uniform(size=raw.shape) < gap_chance] = np.nan
    if n and rng.uniform() < 0.2:
        raw[:, int(rng.integers(2))] = np.nan
    level = levels(raw)
    live_level, live_out = _live(raw)
    np.testing.assert_array_equal(live_level, level)
    np.testing.assert_array_equal(live_out, despike(raw, level))


def _live_in_blocks(raw: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """As _live, but the frames pushed in blocks of random sizes, some one at a time."""
    noise, out, i = LiveNoise(), [], 0
    while i < len(raw):
        size = int(rng.choice([1, 1, 2, 5, 40, 400]))
        if size == 1:
            y = noise.push(*raw[i])
            out += [] if y is None else [y]
        else:
            out += noise.push_block(raw[i:i + size]).tolist()
        i += size
    assert len(out) == max(0, len(raw) - SPIKE_DELAY)
    out += noise.flush()
    return np.array(noise.level).reshape(-1, 2), np.array(out).reshape(-1, 2)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 1500), st.floats(0.0, 0.9), st.floats(0.0, 0.1), st.integers(0, 2**32 - 1))
def test_blocks_of_frames_give_the_batch_values_bit_for_bit(n, gap_chance, spikes, seed):
    """push_block (the batch functions on the block and the history before it), mixed with
    single pushes (whose residuals are rebuilt after a block): the batch values exactly, with
    takes longer than the levels' reach."""
    rng = np.random.default_rng(seed)
    raw = _motion(n, rng) + rng.standard_t(3, (n, 2)) * rng.uniform(0.1, 5)
    raw[rng.uniform(size=raw.shape) < spikes] += 30.0
    raw[rng.uniform(size=raw.shape) < gap_chance] = np.nan
    if n > 700 and rng.uniform() < 0.3:  # an arm gone for longer than the reach
        raw[200:650, int(rng.integers(2))] = np.nan
    level = levels(raw)
    live_level, live_out = _live_in_blocks(raw, rng)
    np.testing.assert_array_equal(live_level, level)
    np.testing.assert_array_equal(live_out, despike(raw, level))


@pytest.mark.parametrize("sigma", [0.3, 1.0, 3.0, 6.0])
@pytest.mark.parametrize("tail_df", [0.0, 3.0])
def test_the_level_is_the_jitters_robust_sd(sigma, tail_df):
    rng = np.random.default_rng(0)
    clean = _motion(3000, rng)
    noise = Corruption(jitter_sigma=sigma, tail_df=tail_df)
    raw = clean + np.column_stack([jitter_noise(3000, 30.0, noise, rng) for _ in range(2)])
    level = levels(raw)[100:]
    # Student-t: the third difference of heavy-tailed noise has a little more robust spread
    # than sqrt(20) x its samples' (about 12 % more at 3 degrees of freedom)
    bias, spread = (1.12, 1.8) if tail_df else (1.0, 1.5)
    assert np.median(level) == pytest.approx(bias * sigma, rel=0.1)
    assert np.percentile(level, 10) > 0.6 * sigma and np.percentile(level, 90) < spread * sigma


def test_a_level_change_is_followed_within_a_second():
    rng = np.random.default_rng(1)
    clean = _motion(900, rng)
    sigma = np.where(np.arange(900) < 450, 0.5, 4.0)[:, None]
    level = levels(clean + rng.normal(size=(900, 2)) * sigma)
    assert np.all(level[300:450] < 1.0)
    later = level[450 + 30:]  # from 30 frames = 1 s after the change on
    assert np.all(later > 2.0) and np.median(later) == pytest.approx(4.0, rel=0.1)


def test_an_arm_without_residuals_takes_the_other_arms_level_then_the_prior():
    rng = np.random.default_rng(2)
    raw = _motion(200, rng) + rng.normal(0, 2.0, (200, 2))
    raw[:, 1] = np.nan
    level = levels(raw)
    np.testing.assert_array_equal(level[:, 1], level[:, 0])
    assert np.all(level[:10] == LEVEL_PRIOR)  # fewer than LEVEL_MIN residuals on either arm
    assert np.all(levels(np.full((50, 2), np.nan)) == LEVEL_PRIOR)
    assert np.isnan(residuals(np.array([1.0, 2.0, np.nan, 4.0, 5.0]))).all()


def test_spikes_become_missing_and_real_motion_stays():
    rng = np.random.default_rng(3)
    clean = _motion(3000, rng)
    raw = clean + rng.normal(0, 1.0, clean.shape)
    hit = rng.uniform(size=raw.shape) < 0.02
    raw[hit] += rng.uniform(15, 30, hit.sum()) * rng.choice((-1, 1), hit.sum())
    out = despike(raw, levels(raw))
    assert np.mean(np.isnan(out[hit])) > 0.97
    assert np.mean(np.isnan(out[~hit])) < 0.003  # next to two spikes
    np.testing.assert_array_equal(out[~np.isnan(out)], raw[~np.isnan(out)])


def test_real_fast_motion_is_not_a_spike(cmu):
    """On every clean CMU take at 30 fps with 0.3 deg of jitter, almost nothing is rejected."""
    from mocapfilter.models.corruption import protocol_jitter
    from mocapfilter.models.training.data import load_takes

    rejected = total = 0
    rng = np.random.default_rng(4)
    for take in load_takes(cmu)[::3]:
        c = protocol_jitter(take.elbows, take.fps, rng, noise=Corruption(jitter_sigma=0.3))
        rejected += int(np.isnan(despike(c.raw, levels(c.raw))).sum())
        total += c.raw.size
    assert rejected / total < 0.003


def test_numpy_floats_are_decided_as_python_floats():
    """LiveNoise takes numpy floats too (a row of an array): a sample with two neighbours missing
    is judged on the line through the other two, as with Python floats (numpy's bools add as
    "or", which once made it a one-missing case)."""
    col = [21.04976301, 14.74209184, 21.59458617, math.nan, math.nan]
    assert math.isnan(_decide(col, 1.0))  # 2 x 14.74 - 21.05 = 8.4: 13 deg off, a spike
    assert math.isnan(_decide([np.float64(v) for v in col], np.float64(1.0)))
    ok = [21.0, 21.5, 22.1, math.nan, math.nan]
    assert _decide([np.float64(v) for v in ok], np.float64(1.0)) == 22.1
