"""The level-driven fixed-lag Kalman smoother (models/kalman.py): the same values one sample at a
time as in one pass and a block at a time, the baselines' smoother when the variance is constant,
and what it is for: strong smoothing where the measured level is high, detail kept where low."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapfilter.models import kalman
from mocapfilter.models.inference import ModelError, load_model
from mocapfilter.models.noise import SPIKE_DELAY, level_after, measured_levels
from mocapfilter.models.training.baselines import kalman_fixed_lag, savitzky_golay


def _take(n: int, seed: int, sigma: float = 1.0, gap_chance: float = 0.1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    clean = np.column_stack([70 + 40 * np.sin(2 * np.pi * 0.9 * t), 60 + 30 * np.cos(2 * np.pi * 0.7 * t)])
    raw = clean + rng.normal(0, sigma, clean.shape)
    raw[rng.random(raw.shape) < gap_chance] = np.nan
    return raw


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 300), lag=st.integers(0, 25), seed=st.integers(0, 2**16),
       gap_chance=st.sampled_from([0.0, 0.2, 0.9]), q=st.sampled_from([3.0, 5.6e4, 1e7]))
def test_one_sample_at_a_time_equals_one_pass(n, lag, seed, gap_chance, q):
    raw = _take(n, seed, gap_chance=gap_chance)
    r = np.random.default_rng(seed).uniform(0.01, 30.0, raw.shape)
    whole, _ = kalman.estimates(raw, r, q, kalman.STEP_S, lag)
    for arm in range(2):
        live = kalman.LiveKalman(q, kalman.STEP_S, lag)
        got = []
        for k in range(n):
            live.step(float(raw[k, arm]), float(r[k, arm]))
            if k >= lag:
                got.append(live.angle(k - lag))
                live.trim(k - lag + 1)
        got += [live.angle(t) for t in range(max(0, n - lag), n)]  # the end of the stream
        np.testing.assert_allclose(got, whole[:, arm], rtol=0, atol=1e-6)  # rounding
        assert len(live.filt) <= lag + 1  # memory stays flat


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 200), lag=st.integers(0, 25), seed=st.integers(0, 2**16))
def test_many_live_outputs_at_once_are_the_one_at_a_time_ones(n, lag, seed):
    raw = _take(n, seed, gap_chance=0.3)
    live = kalman.LiveKalman(5.6e4, kalman.STEP_S, lag)
    for z in raw[:, 0].tolist():
        live.step(z, 2.0)
    one = [live.angle(t) for t in range(n)]
    many = kalman.LiveKalman(5.6e4, kalman.STEP_S, lag)
    many.step_many(raw[:n // 3, 0].tolist(), [2.0] * (n // 3))
    many.step_many(raw[n // 3:, 0].tolist(), [2.0] * (n - n // 3))
    assert many.filt == live.filt and many.steps == live.steps  # step_many is step, bit for bit
    np.testing.assert_allclose(live.angles(0, n), one, rtol=0, atol=1e-9)
    np.testing.assert_allclose(live.angles(n // 2, n), one[n // 2:], rtol=0, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 400), seed=st.integers(0, 2**16), cuts=st.lists(st.integers(1, 399), max_size=4))
def test_a_block_at_a_time_with_the_carried_states_equals_one_pass_bit_for_bit(n, seed, cuts):
    raw = _take(n, seed, gap_chance=0.3)
    r = np.random.default_rng(seed).uniform(0.01, 30.0, raw.shape)
    whole, _ = kalman.estimates(raw, r, 5.6e4, kalman.STEP_S, 18)
    edges = sorted({0, n, *(c for c in cuts if c < n)})
    parts, carry = [], None
    for a, b in itertools.pairwise(edges):
        part, carry = kalman.estimates(raw, r, 5.6e4, kalman.STEP_S, 18, a, b - a, carry)
        parts.append(part)
    np.testing.assert_array_equal(np.concatenate(parts), whole)


def test_a_constant_variance_is_the_baselines_fixed_lag_kalman():
    raw = _take(500, 3, gap_chance=0.2)
    q, r = 3e4, 2.5
    got, _ = kalman.estimates(raw, np.full(raw.shape, r), q, kalman.STEP_S, 20)
    np.testing.assert_array_equal(got, kalman_fixed_lag(raw, 30.0, lag=20, q=q, r=r))


@pytest.mark.parametrize("sigma", [0.3, 1.0, 3.0, 6.0])
def test_the_measured_level_sets_how_much_it_smooths(cmu, sigma):
    """One q for every level, on a real take (CMU 79_90, everyday actions, 679 frames at 30 fps):
    at 0.3 deg it keeps the fast detail a 9-tap Savitzky-Golay smooths away (about the raw
    stream's error), from 1 deg on it removes most of the jitter."""
    from mocapfilter.skeleton.resample import resample
    from mocapfilter.skeleton.sources import native_stream

    take = native_stream(cmu / "79" / "79_90.amc")
    clean = resample(np.column_stack([take.left, take.right]), take.fps)
    raw = clean + np.random.default_rng(int(sigma * 10)).normal(0, sigma, clean.shape)
    stream, level = measured_levels(raw, True)
    r = np.square(np.maximum(level_after(level, SPIKE_DELAY), kalman.MIN_LEVEL))
    est, _ = kalman.estimates(stream, r, 5.6e4, kalman.STEP_S, 18)
    seen = ~np.isnan(stream)
    rmse = np.sqrt(np.mean((est[seen] - clean[seen]) ** 2))
    if sigma < 1.0:  # measured: 0.305 against SG9's 0.745
        sg9 = np.sqrt(np.mean((savitzky_golay(raw, 30.0, window=9, order=2) - clean) ** 2))
        assert rmse < 0.5 * sg9 and rmse < 1.05 * sigma
    else:  # measured: 0.74, 1.91, 3.18 deg
        assert rmse < 0.75 * sigma


def test_the_shipped_default_smooths_its_seen_samples_with_its_fitted_q():
    model = load_model("default")
    assert model.kalman_q > 0 and model.noise_gate and model.despike
    assert model.smoother_lag == 18  # the latency after despiking: still 20 frames in all


@pytest.mark.train  # onnx rewrites the file's metadata: the training step runs it
def test_a_bad_q_in_a_model_file_names_the_file(tmp_path):
    import shutil

    import onnx

    from mocapfilter.models.inference import MODELS_DIR
    shutil.copytree(MODELS_DIR / "default", tmp_path / "bad")
    path = tmp_path / "bad" / "gap.onnx"
    proto = onnx.load(str(path))
    for entry in proto.metadata_props:
        if entry.key == "mocapfilter.kalman_q":
            entry.value = "-3"
    onnx.save(proto, str(path))
    with pytest.raises(ModelError, match=r"bad.gap\.onnx: mocapfilter.kalman_q must be a positive number"):
        load_model(tmp_path / "bad")


def test_the_batch_forward_pass_in_lanes_is_the_sequential_one_to_rounding(monkeypatch):
    """A long column goes through forward_arrays in lanes that restart from the prior (all at
    once): the same states as one sequential pass within 1e-6 (the first lane exactly), with
    gaps short and long, a sparse stretch (where no lane may start) and levels of 0.3-30 deg."""
    n = 40_000
    rng = np.random.default_rng(11)
    t = np.arange(n) / 30.0
    level = np.exp(rng.uniform(np.log(0.3), np.log(30.0), n // 500)).repeat(500)
    z = 70 + 40 * np.sin(2 * np.pi * 0.9 * t) + rng.normal(0, 1, n) * level
    z[rng.random(n) < 0.1] = np.nan
    z[5_000:9_000] = np.nan  # long gap
    z[20_000:24_000][rng.random(4_000) < 0.9] = np.nan  # sparse
    r = level**2
    plain = kalman.forward
    through_plain = []

    def counted(zs, *args):
        through_plain.append(len(zs))
        return plain(zs, *args)

    with monkeypatch.context() as m:
        m.setattr(kalman, "forward", counted)  # lanes, the plain loop only for long ones
        lanes = kalman.forward_arrays([(z, r, None), (z[::-1].copy(), r, PRIOR_STATE)], 5.6e4,
                                      kalman.STEP_S)
    assert kalman.forward is plain
    assert sum(through_plain) < 0.3 * 2 * n  # the long gap and the sparse stretch, mostly
    for filt, (zz, last) in zip(lanes, [(z, None), (z[::-1].copy(), PRIOR_STATE)], strict=True):
        p, f = kalman.forward(zz.tolist(), r.tolist(), 5.6e4, kalman.STEP_S, last)
        p, f = np.array(p), np.array(f)
        np.testing.assert_array_equal(filt[:kalman.LANE], f[:kalman.LANE])  # the first lane
        assert np.abs(filt[:, :2] - f[:, :2]).max() < 1e-6
        a = kalman.smoothed_filtered(filt, 5.6e4, 18, kalman.STEP_S)
        b = kalman.smoothed(p, f, 18, kalman.STEP_S)
        assert np.abs(a - b).max() < 1e-6


def test_a_column_never_seen_takes_the_plain_loop_not_one_lane_as_long_as_itself():
    """An arm missing for the whole take gives one lane as long as the take; the lanes' loop
    would take that many numpy steps (1 s for 20,000 frames): it runs the plain loop instead,
    with the sequential pass's values exactly, and the other column still in lanes."""
    n = 20_000
    rng = np.random.default_rng(5)
    seen = 40 + 30 * np.sin(np.arange(n) / 9.0) + rng.normal(0, 1, n)
    never = np.full(n, np.nan)
    r = np.ones(n)
    out = kalman.forward_arrays([(seen, r, None), (never, r, PRIOR_STATE)], 5.6e4, kalman.STEP_S)
    p, f = kalman.forward(never.tolist(), r.tolist(), 5.6e4, kalman.STEP_S, PRIOR_STATE)
    np.testing.assert_array_equal(out[1], np.array(f))
    p, f = kalman.forward(seen.tolist(), r.tolist(), 5.6e4, kalman.STEP_S, None)
    assert np.abs(out[0][:, :2] - np.array(f)[:, :2]).max() < 1e-6


PRIOR_STATE = (30.0, 5.0, 4.0, 1.0, 9.0)  # a filtered state to continue from


@pytest.mark.parametrize("bad", [np.inf, -np.inf, 1e6, -1e6])
def test_an_infinite_or_absurd_sample_costs_that_sample_only(bad):
    """The smoother keeps a state from sample to sample, so one infinite value must not poison
    it: +-inf is a missing sample (live and in batch), an absurd finite value a spike the
    despiking removes; the rest of the take comes out as without them, live == batch. (Values
    beyond float32's range are the edges' to refuse: the daemon and the readers make angles
    outside -30..200 deg missing.)"""
    from mocapfilter.models.streaming import StreamingCleaner

    model = load_model("default")
    t = np.arange(900) / 30.0
    clean = np.column_stack([70 + 30 * np.sin(3 * t), 60 + 20 * np.sin(2 * t)])
    raw = clean + np.random.default_rng(5).normal(0, 1, clean.shape)
    hit = raw.copy()
    hit[[100, 101], 0] = bad
    hit[300, 1] = bad
    batch = model.clean(hit)
    cleaner = StreamingCleaner(model)
    live = [v for left, right in hit for _, v in cleaner.push(left, right)]
    live = np.array(live + [v for _, v in cleaner.flush()])
    np.testing.assert_allclose(live, batch, rtol=0, atol=1e-3)
    assert np.isfinite(batch).all()
    far = np.r_[0:60, 160:240, 360:900]  # a latency and more away from the bad samples
    np.testing.assert_allclose(batch[far], model.clean(raw)[far], rtol=0, atol=1e-3)


def test_live_angle_from_its_two_stacks_is_one_backward_pass_whatever_the_calls():
    """angle(t) from the sliding compositions equals the plain backward pass from the same
    top (to 1e-9 deg) when called every sample, with samples skipped, after a block of steps,
    after trims and near the stream's end (where top stops moving)."""
    rng = np.random.default_rng(8)
    z = 50 + 30 * np.sin(np.arange(3000) / 7.0) + rng.normal(0, 2, 3000)
    z[rng.random(3000) < 0.15] = np.nan
    f = kalman.LiveKalman(5.6e4, kalman.STEP_S, 18)
    t, checked = 0, 0
    for k, zk in enumerate(z.tolist()):
        if 1000 <= k < 1300:
            continue  # pushed as one block below
        if k == 1300:
            f.step_many(z[1000:1300].tolist(), [4.0] * 300)
        f.step(zk, 4.0)
        while t + 18 <= f.received - 1:
            if rng.random() < 0.8:  # some samples are never asked for
                top = min(t + 18, f.received - 1)
                assert abs(f.angle(t) - f._angle_plain(t, top)) < 1e-9
                checked += 1
            t += int(rng.integers(1, 3)) if rng.random() < 0.1 else 1
            if rng.random() < 0.05:
                f.trim(t)
    for u in range(t, f.received):  # the end: top stays at the last sample
        assert abs(f.angle(u) - f._angle_plain(u, f.received - 1)) < 1e-9
    assert checked > 2000


def test_the_predicted_states_follow_from_the_filtered_ones_bit_for_bit():
    """predicted(): the filter's own prediction step, so the batch pass keeps only the filtered
    states and smoothed_filtered gives smoothed()'s values exactly (one sequential pass, with
    gaps, a changing level, from the prior and from a state)."""
    rng = np.random.default_rng(4)
    n = 3000
    z = 60 + 30 * np.sin(np.arange(n) / 7.0) + rng.normal(0, 2, n)
    z[rng.uniform(size=n) < 0.2] = np.nan
    z[1000:1100] = np.nan
    r = np.exp(rng.uniform(-2, 3, n))
    for last in (None, PRIOR_STATE):
        p, f = kalman.forward(z.tolist(), r.tolist(), 5.6e4, kalman.STEP_S, last)
        p, f = np.array(p), np.array(f)
        np.testing.assert_array_equal(kalman.predicted(f[:-1], 5.6e4, kalman.STEP_S), p[1:])
        np.testing.assert_array_equal(kalman.smoothed_filtered(f, 5.6e4, 18, kalman.STEP_S),
                                      kalman.smoothed(p, f, 18, kalman.STEP_S))


@pytest.mark.parametrize("n, lag, count", [(20_000, 18, 20_000), (20_000, 18, 15_000),
                                           (9_000, 16, 9_000), (9_000, 1, 9_000),
                                           (5_000, 33, 4_990), (8_000, 7, 100), (4_200, 90, 4_200)])
def test_the_lag_steps_composed_in_doublings_are_the_passes_to_rounding(n, lag, count):
    """A long stream's smoothed angles from the RTS steps composed 1, 2, 4, ... at a time
    (_lag_maps) against one lag step per pass: to rounding (the last lag samples, and a
    short stream, take the passes)."""
    rng = np.random.default_rng(lag)
    z = 60 + 30 * np.sin(np.arange(n) / 7.0) + rng.normal(0, 2, n)
    z[rng.uniform(size=n) < 0.2] = np.nan
    z[n // 3:n // 3 + 200] = np.nan
    r = np.exp(rng.uniform(-2, 3, n))
    p, f = kalman.forward(z.tolist(), r.tolist(), 5.6e4, kalman.STEP_S, None)
    p, f = np.array(p), np.array(f)
    steps = kalman._rts_steps(p, f, kalman.STEP_S)
    fast = kalman._backward(steps, f[:, 0], f[:, 1], lag, count)
    plain = kalman._backward_passes(steps, f[:, 0], f[:, 1], lag, count)
    assert fast.shape == (count,)
    np.testing.assert_allclose(fast, plain, atol=1e-12, rtol=1e-13)
