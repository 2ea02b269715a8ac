"""Network input windows: what a live cleaner can know, computed the same way in batch and live."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mocapfilter.models.inference import FLEXION_RANGE
from mocapfilter.models.kernel import KERNEL_TOLERANCE
from mocapfilter.models.windows import (
    BRIDGE_BINS,
    NEUTRAL_ANGLE,
    PAPER_OFFSETS,
    LiveBridge,
    LiveWindow,
    bounded_interpolation_windows,
    bounded_row,
    bridge_gaps,
    masked_offsets,
    masked_windows,
    noise_windows,
    paper_gap_inputs,
    reach,
)

NAN = np.nan


def test_gap_is_interpolated_only_when_its_end_is_within_the_lookahead():
    x = np.array([0.0, NAN, NAN, NAN, 4.0, 5.0])
    centre = bounded_interpolation_windows(x, np.array([0]), lookahead=2)[:, 0]
    # frame 1: next valid (4) is 3 ahead > 2: hold 0; frame 2: 2 ahead: interpolate -> 2.
    np.testing.assert_array_equal(centre, [0.0, 0.0, 2.0, 3.0, 4.0, 5.0])


def test_leading_gap_takes_the_first_later_value_and_nothing_reads_neutral():
    x = np.array([NAN, NAN, 7.0])
    np.testing.assert_array_equal(bounded_interpolation_windows(x, np.array([0]), 16)[:, 0],
                                  [7.0, 7.0, 7.0])
    empty = bounded_interpolation_windows(np.full(4, NAN), np.array([-1, 0, 1]), 16)
    assert np.all(empty == NEUTRAL_ANGLE)


def test_samples_outside_the_stream_are_missing_and_held():
    x = np.array([1.0, 2.0, 3.0])
    w = bounded_interpolation_windows(x, PAPER_OFFSETS, 16)
    np.testing.assert_array_equal(w[0], [1, 1, 1, 1, 1, 3, 3, 3, 3])  # after the end: last held
    np.testing.assert_array_equal(w[2], [1, 1, 1, 1, 3, 3, 3, 3, 3])  # before the start: first


def test_masked_windows_layout():
    x = np.column_stack([np.arange(60.0), np.arange(60.0) + 100])
    x[30, 0] = NAN
    w = masked_windows(x, past=32)
    assert w.shape == (60, 49, 4)
    np.testing.assert_array_equal(w[40, 32, :2], [40.0, 140.0])  # centre at index `past`
    assert w[40, 32 - 10, 2] == 1.0 and w[40, 32 - 10, 0] == 30.0  # the gap, interpolated
    assert np.all(w[0, :32, 2:] == 1.0)  # before the stream: missing


def test_paper_inputs_mirror_the_right_elbow():
    x = np.column_stack([np.arange(40.0), np.arange(40.0) * 2])
    inputs = paper_gap_inputs(x)
    np.testing.assert_array_equal(inputs[0, 20, :9], inputs[1, 20, 9:])
    np.testing.assert_array_equal(inputs[0, 20, 9:], inputs[1, 20, :9])
    np.testing.assert_array_equal(inputs[0, 20, :9], 20 + PAPER_OFFSETS)


def test_noise_windows_hold_the_edges():
    g = np.arange(10.0).reshape(5, 2)
    w = noise_windows(g)
    assert w.shape == (5, 9, 2)
    np.testing.assert_array_equal(w[0, :, 0], [0, 0, 0, 0, 0, 2, 4, 6, 8])


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 200), st.just(2)),
              elements=st.one_of(st.just(NAN), st.floats(0, 150))), st.data())
def test_one_row_from_a_bounded_history_equals_the_batch_row(raw, data):
    """What the streaming cleaner relies on: a row needs only ``reach`` frames of history."""
    v = data.draw(st.integers(0, len(raw) - 1))
    lo, hi = max(0, v - reach(masked_offsets(32))), min(len(raw), v + 17)
    one = masked_windows(raw[lo:hi], 32, rows=np.array([v - lo]))
    np.testing.assert_array_equal(one[0], masked_windows(raw, 32)[v])
    lo, hi = max(0, v - reach(PAPER_OFFSETS)), min(len(raw), v + 17)
    one = paper_gap_inputs(raw[lo:hi], rows=np.array([v - lo]))
    np.testing.assert_array_equal(one[:, 0], paper_gap_inputs(raw)[:, v])


def test_batch_cleaning_in_chunks_equals_all_at_once() -> None:
    """Chunked gap stage (each chunk from its own slice with reach/lookahead margin) gives the values
    of one pass over the whole take, gaps across chunk borders included: the windows are identical
    (so an error in the margins would show in whole degrees); the kernel's float32 matrix
    products depend on the block's size by a few float32 ulps (KERNEL_TOLERANCE)."""
    import mocapfilter.models.inference as inference

    rng = np.random.default_rng(5)
    n = 3 * inference._CHUNK_FRAMES + 77
    raw = 40 + 30 * np.sin(np.arange(n)[:, None] / 9.0 + [0.0, 2.0]) + rng.normal(0, 1, (n, 2))
    raw[rng.random((n, 2)) < 0.2] = np.nan
    b = inference._CHUNK_FRAMES
    raw[b - 30:b + 50, 0] = np.nan  # a long gap across the first border
    raw[2 * b - 5:2 * b + 3] = np.nan  # both arms, across the second
    for name in ("default", "paper"):  # the shipped models
        model = inference.load_model(name)
        chunked = model.clean(raw)
        saved, inference._CHUNK_FRAMES = inference._CHUNK_FRAMES, 10**9
        try:
            whole = model.clean(raw)
        finally:
            inference._CHUNK_FRAMES = saved
        np.testing.assert_allclose(chunked, whole, rtol=0, atol=KERNEL_TOLERANCE)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 150), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1), st.booleans())
def test_live_bridge_gives_the_batch_bridge_bit_for_bit(n, gap_chance, seed, curved):
    rng = np.random.default_rng(seed)
    raw = rng.uniform(-10, 190, (n, 2))
    raw[rng.uniform(size=raw.shape) < gap_chance] = np.nan
    cleaned = rng.uniform(0, 180, (n, 2))
    curve = tuple(rng.uniform(0, 1, len(BRIDGE_BINS) + 1)) if curved else ()
    want = bridge_gaps(raw, cleaned, FLEXION_RANGE, curve=curve)
    live = LiveBridge(FLEXION_RANGE, curve=curve)
    cols = [list(raw[:, 0]), list(raw[:, 1])]
    got = np.array([[live.apply(cols[k], u, u, cleaned[u, k], k) for k in (0, 1)] for u in range(n)])
    assert np.array_equal(got, want)
    blocks, start, live = cleaned.copy(), 0, LiveBridge(FLEXION_RANGE, curve=curve)  # in random blocks
    while start < n:
        size = int(rng.integers(1, 40))
        for k in (0, 1):
            live.apply_block(cols[k], start, start, blocks[start:start + size, k], k)
        start += size
    assert np.array_equal(blocks, want)
    changed = want != cleaned
    assert np.all(np.isnan(raw[changed]))  # only missing samples are drawn in
    assert np.all((want >= 0) & (want <= 180))


def test_bridge_draws_the_line_between_the_gap_ends_faded_in_from_the_previous_output():
    raw = np.array([[1.0], [np.nan], [np.nan], [np.nan], [9.0]])
    cleaned = np.array([[2.0], [50.0], [50.0], [50.0], [9.0]])
    # the line 1 -> 9, plus the output's offset at frame 0 (2 - 1), fading out over 6 frames
    np.testing.assert_allclose(bridge_gaps(raw, cleaned, FLEXION_RANGE)[:, 0],
                               [2.0, 3 + 5 / 6, 5 + 4 / 6, 7.5, 9.0])
    far = np.concatenate([[[1.0]], np.full((30, 1), np.nan), [[9.0]]])
    out = bridge_gaps(far, np.full((32, 1), 40.0), FLEXION_RANGE)[:, 0]
    assert np.all(out[1:11] == 40.0)  # only the last 20 are bridged
    np.testing.assert_allclose(out[16:31], 1 + np.arange(16, 31) / 31 * 8)  # on the line once faded in
    assert abs(out[11] - 40.0) < abs(out[12] - 40.0) < abs(out[16] - 40.0)  # no jump at the start
    very_far = np.concatenate([[[1.0]], np.full((80, 1), np.nan), [[9.0]]])
    # it began 60 frames before the run: the line starts at the output before the run
    out = bridge_gaps(very_far, np.full((82, 1), 40.0), FLEXION_RANGE)[:, 0]
    np.testing.assert_allclose(out[61:81], 40 + (np.arange(61, 81) - 60) / 21 * (9 - 40))  # from 40


def test_curved_bridge_follows_the_motion_through_a_gap_where_the_line_cuts_the_corner():
    t = np.arange(70.0)
    swing = (60 + 40 * np.sin(t / 8))[:, None]
    raw = swing.copy()
    raw[30:42] = NAN  # 12 frames missing across the swing's top
    full = tuple([1.0] * (len(BRIDGE_BINS) + 1))
    straight = bridge_gaps(raw, swing, FLEXION_RANGE)
    curved = bridge_gaps(raw, swing, FLEXION_RANGE, curve=full)
    assert np.array_equal(curved[~np.isnan(raw)], swing[~np.isnan(raw)])
    err_line, err_curve = np.abs(straight - swing).max(), np.abs(curved - swing).max()
    assert err_line > 5 and err_curve < 0.25 * err_line
    half = bridge_gaps(raw, swing, FLEXION_RANGE, curve=tuple(d / 2 for d in full))
    np.testing.assert_allclose(half, (straight + curved) / 2, atol=1e-9)  # the damping scales the bend
    line = (10 + 2 * t)[:, None]  # on a straight motion the curve is the line
    held = np.where(np.isnan(raw), NAN, line)
    np.testing.assert_allclose(bridge_gaps(held, line, FLEXION_RANGE, curve=full), line, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 300), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1),
       st.sampled_from(["masked", "paper", "short"]), st.sampled_from([16, 14]))
def test_the_live_window_kept_up_to_date_is_bounded_row_bit_for_bit(n, gap_chance, seed, layout,
                                                                    lookahead):
    """LiveWindow, one arriving frame at a time (with the streaming cleaner's trimming, a small
    buffer that must move, and rebuilds now and then), against bounded_row of every frame: the
    same values, flags and 'nothing seen' (long gaps whose start falls out of reach included)."""
    rng = np.random.default_rng(seed)
    lookahead = 16 if layout == "paper" else lookahead  # a window ends at the newest frame or before
    offsets = {"masked": masked_offsets(32, lookahead), "paper": PAPER_OFFSETS,
               "short": masked_offsets(8, lookahead)}[layout]
    offsets = tuple(int(o) for o in offsets)
    x = rng.uniform(0, 150, (n, 2))
    x[rng.uniform(size=x.shape) < gap_chance] = np.nan
    start = int(rng.integers(0, n))
    x[start:start + int(rng.integers(1, 150)), int(rng.integers(2))] = np.nan
    window = LiveWindow(offsets, lookahead, capacity=64)
    back = reach(np.array(offsets))
    cols: tuple[list[float], list[float]] = ([], [])
    first = 0  # the frame of cols[k][0]
    centre = offsets.index(0)
    for t in range(n):
        cols[0].append(float(x[t, 0]))
        cols[1].append(float(x[t, 1]))
        v = t - lookahead
        if v < 0:
            continue
        if rng.uniform() < 0.03:
            window.v = None  # as after frames that came in a block
        got = window.rows(cols, first, v)
        rows = [bounded_row(col, v - first, offsets, lookahead) for col in cols]
        for k, (values, missing) in enumerate(rows):
            np.testing.assert_array_equal(got[np.array(offsets) - offsets[0], k],
                                          np.array(values, dtype=np.float32))
            np.testing.assert_array_equal(got[np.array(offsets) - offsets[0], 2 + k], missing)
        assert window.unseen(v) == all(0.0 not in m and vals[centre] == NEUTRAL_ANGLE
                                       for vals, m in rows)
        keep = max(0, v + 1 - (back + 1)) - first  # what StreamingCleaner keeps
        if keep > 0:
            del cols[0][:keep], cols[1][:keep]
            first += keep
