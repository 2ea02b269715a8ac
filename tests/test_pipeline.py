"""The daemon's angle path without sockets: a uniform 30-fps grid, then the streaming cleaner."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocapfilter.daemon.pipeline import GridResampler, Pipeline
from mocapfilter.daemon.protocol import RawFrame
from mocapfilter.models.kernel import KERNEL_TOLERANCE
from mocapfilter.skeleton.resample import resample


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
    np.testing.assert_allclose([[c.left, c.right] for c in out], model.clean(raw),
                               atol=KERNEL_TOLERANCE)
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


def test_push_arrays_is_push_many_on_arrays():
    """The array grid of a fast replay's blocks gives push_many's grid frames and state, gaps,
    repeats, steps back and the block limit included."""
    rng = np.random.default_rng(11)
    seq, t, frames = 0, 0.0, []
    for _ in range(3000):
        jump = int(rng.choice([1, 1, 1, 1, 2, 3, 0, -1, 40, 900]))
        seq += jump
        t += (jump if rng.uniform() < 0.8 else int(rng.integers(0, 5))) / 30.0
        value = float(rng.uniform(0, 90)) if rng.uniform() > 0.2 else math.nan
        frames.append(RawFrame(seq, t, value, -value))
    one, arrays = GridResampler(), GridResampler()
    want, _ = one.push_many([(f, 0.0) for f in frames])
    got = []
    rest = frames
    while rest:
        size = int(rng.integers(1, 400))
        chunk = rest[:size]
        times, left, right, taken = arrays.push_arrays(
            np.array([f.seq for f in chunk], dtype=np.int64), np.array([f.capture_time for f in chunk]),
            np.array([f.left for f in chunk]), np.array([f.right for f in chunk]), limit=2000)
        assert 1 <= taken <= len(chunk) and len(times) <= 2000 + 900 + 1
        got += list(zip(times.tolist(), left.tolist(), right.tolist(), strict=True))
        rest = rest[taken:]
    np.testing.assert_array_equal(np.array(got), np.array([g[:3] for g in want]))
    assert (arrays.dropped, arrays.next_grid, arrays.last_index) == (
        one.dropped, one.next_grid, one.last_index)


def test_a_block_is_its_frames_for_the_screen_and_the_raw_messages():
    from mocapfilter.daemon.pipeline import screen, screen_block
    from mocapfilter.daemon.protocol import FrameBlock, raw_message, raw_messages

    rng = np.random.default_rng(4)
    values = rng.uniform(-100, 300, (500, 2))
    values[rng.uniform(size=values.shape) < 0.1] = math.nan
    values[7, 0], values[9, 1] = math.inf, 1e300
    block = FrameBlock(np.arange(500, dtype=np.int64) * 2, np.arange(500) / 30.0, values[:, 0],
                       values[:, 1], rng.uniform(0, 1, 500), rng.uniform(0, 1, 500))
    screened, count = screen_block(block)
    frames, want_count = screen([(f, 0.0) for f in block.frames()])
    assert count == want_count > 0
    assert raw_messages(screened, 1.7e9, "abc", 40) == [
        raw_message(f, 1.7e9, "abc", k) for k, (f, _) in enumerate(frames, start=40)]
    again = FrameBlock.of(block.frames())  # of() and frames() are inverses
    for a, b in zip(vars(again).values(), vars(block).values(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_blocks_clean_messages_are_the_documented_payloads():
    from mocapfilter.daemon.protocol import CleanFrame, clean_messages, clean_payload, encode

    rng = np.random.default_rng(5)
    n = 300
    cleaned = rng.uniform(-40, 210, (n, 2))
    grid = np.column_stack([np.arange(n) / 30.0 + 1e-05, rng.uniform(0, 180, (n, 2)),
                            1.7e9 + np.arange(n) * 1e-3])
    grid[rng.uniform(size=n) < 0.2, 1] = math.nan
    grid[rng.uniform(size=n) < 0.2, 2] = math.nan
    cleaned[3], grid[4, 0], grid[5, 1], cleaned[6, 1] = math.nan, 1e16, math.inf, 1e-7
    # filled: every missing sample, and some seen ones (rejected as spikes)
    filled = np.isnan(grid[:, 1:3]) | (rng.uniform(size=(n, 2)) < 0.05)
    rows = [(*g, bool(fl), bool(fr)) for g, (fl, fr) in zip(grid.tolist(), filled.tolist(), strict=True)]
    got = clean_messages(10, cleaned.tolist(), rows, 1.7e9 + 1, "beef", 77)
    frames = [CleanFrame(10 + i, t, left, right, raw_l, raw_r, fl, fr, received)
              for i, ((left, right), (t, raw_l, raw_r, received, fl, fr))
              in enumerate(zip(cleaned.tolist(), rows, strict=True))]
    assert any(f.filled_left and not math.isnan(f.raw_left) for f in frames)
    assert got == [encode("angles.clean", clean_payload(f, 1.7e9 + 1), "beef", 77 + i)[1]
                   for i, f in enumerate(frames)]
    assert clean_messages(0, [], [], 1.0, "beef", 0) == []


def test_the_handover_queue_is_bounded_in_frames():
    import queue

    from mocapfilter.daemon.handover import FrameQueue

    q = FrameQueue(600)
    q.put("a block", 600)
    with pytest.raises(queue.Full):
        q.put("another", 1, timeout=0.05)  # full: a frame waits
    q.put(("event", None))  # no frames: never waits
    assert q.get() == "a block"
    q.put("larger than the bound", 5000, timeout=0.05)  # only an event waits: it goes in
    assert q.get() == ("event", None) and q.get() == "larger than the bound"
    with pytest.raises(queue.Empty):
        q.get(timeout=0.01)
