"""The daemon's angle path without sockets: a uniform 30-fps grid, then the streaming cleaner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocapfilter.daemon.pipeline import GridResampler, Pipeline
from mocapfilter.daemon.protocol import RawFrame
from mocapfilter.skeleton.resample import resample
from tests.modelkit import random_models


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return random_models(tmp_path_factory.mktemp("m"))["default"]


def grid_of(frames, source_fps=30.0):
    g = GridResampler(30.0, source_fps)
    out = [x for f in frames for x in g.push(f, 0.0)]
    return out, g


def test_a_sequence_jump_inserts_missing_frames_never_closes_up():
    frames = [RawFrame(s, s / 30, float(s), -float(s)) for s in (0, 1, 2, 5, 6)]
    out, g = grid_of(frames)
    assert [None if math.isnan(x.left) else x.left for x in out] == [0, 1, 2, None, None, 5, 6]
    assert g.dropped == 2
    np.testing.assert_allclose([x.capture_time for x in out], np.arange(7) / 30)


def test_a_timestamp_jump_with_contiguous_seq_also_counts_as_dropped_frames():
    times = [0, 1, 2, 6, 7]
    frames = [RawFrame(k, t / 30, float(t), float(t)) for k, t in enumerate(times)]
    out, g = grid_of(frames)
    assert len(out) == 8 and g.dropped == 3
    assert np.isnan(out[4].left) and out[6].left == 6.0


def test_other_rates_are_resampled_like_the_batch_resampler():
    for fps in (60.0, 120.0, 25.0, 50.0):
        n = int(fps * 3)
        values = 30 + 20 * np.sin(np.arange(n) / fps * 5)
        values[n // 3:n // 3 + 7] = np.nan
        frames = [RawFrame(k, k / fps, values[k], values[k]) for k in range(n)]
        out, _ = grid_of(frames, fps)
        got = np.array([x.left for x in out])
        want = resample(values, fps, 30.0)
        np.testing.assert_allclose(got, want[:len(got)], atol=1e-9)
        assert len(want) - len(got) <= 1


def test_pipeline_emits_every_grid_frame_once_in_order_equal_to_batch(model):
    rng = np.random.default_rng(3)
    seqs = [s for s in range(200) if rng.uniform() > 0.1]  # 10 % of frames dropped by the source
    frames = [RawFrame(s, s / 30, 30 + 10 * np.sin(s / 6), 40.0) for s in seqs]
    pipe = Pipeline(model)
    out = []
    for f in frames[:50]:
        out += pipe.feed(f, 0.0)
    out += pipe.feed_many([(f, 0.0) for f in frames[50:]])
    out += pipe.flush()
    n = seqs[-1] - seqs[0] + 1
    assert [c.seq for c in out] == list(range(n))
    raw = np.full((n, 2), np.nan)
    for f in frames:
        raw[f.seq - seqs[0]] = (f.left, f.right)
    np.testing.assert_allclose([[c.left, c.right] for c in out], model.clean(raw), atol=1e-5)
    np.testing.assert_array_equal([c.filled_left for c in out], np.isnan(raw[:, 0]))
    assert pipe.dropped == n - len(frames)


def test_push_many_is_push_frame_by_frame():
    """The grid's many-frame loop (fast replays) gives exactly push's grid frames and state."""
    rng = np.random.default_rng(9)
    for fps in (30.0, 60.0, 25.0):
        frames, seq, t = [], 0, 0.0
        for _ in range(400):
            jump = int(rng.choice([1, 1, 1, 1, 2, 3, 0, -1, 40]))
            seq += jump
            t += (jump if rng.uniform() < 0.8 else int(rng.integers(0, 5))) / fps
            value = float(rng.uniform(0, 90)) if rng.uniform() > 0.2 else math.nan
            frames.append((RawFrame(seq, t, value, -value), float(rng.uniform())))
        one, many = GridResampler(30.0, fps), GridResampler(30.0, fps)
        want = [tuple(g) for f, r in frames for g in one.push(f, r)]
        got = []
        for start in range(0, len(frames), 37):
            grid, taken = many.push_many(frames[start:start + 37])
            assert taken == len(frames[start:start + 37])
            got += [tuple(g) for g in grid]
        np.testing.assert_array_equal(np.array(got), np.array(want))
        assert (many.dropped, many.next_grid, many.last_index) == (
            one.dropped, one.next_grid, one.last_index)
