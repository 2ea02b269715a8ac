"""The whole-take offline model's runtime (numpy + onnxruntime, no torch): its classical parts, and
the shipped model on real CMU takes, its chunking, what it leaves missing. Its training side is
in test_offline_training.py (the train extra)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from mocapfilter.models import offline
from mocapfilter.models.corruption import PROTOCOLS, protocol_occlusion
from mocapfilter.models.inference import FLEXION_RANGE, MODELS_DIR, ModelError, load_model
from mocapfilter.models.offline import (
    BRIDGE_NOISE_BINS,
    CHANNELS,
    CHANNELS_PER_ARM,
    EDGE_REACH,
    PERIOD_RANGE,
    SMOOTHER_HALF,
    Fitted,
    adaptive_smooth,
    bridged,
    cycle_length,
    estimable,
    features,
    half_cycle_copy,
    interpolate,
    interpolate_span,
    load_offline,
    noise_blocks,
    noise_level,
    outliers,
    seen_distance,
    span_features,
    survey,
    template_fill,
)
from mocapfilter.models.windows import BRIDGE_BINS
from mocapfilter.skeleton.resample import resample
from mocapfilter.skeleton.sources import native_stream

NAN = np.nan


def swing(n: int, period: float = 36.0, phase: float = 0.0) -> np.ndarray:
    """A walking-like elbow: a swing around 35 deg with a harmonic."""
    t = np.arange(n) * 2 * np.pi / period + phase
    return 35 + 15 * np.sin(t) + 4 * np.sin(2 * t + 0.7)


def two_arms(n: int, period: float = 36.0) -> np.ndarray:
    return np.column_stack([swing(n, period), swing(n, period, np.pi)])  # antiphase, as in walking


def identity_fit() -> Fitted:
    taps = np.zeros((2, 2 * SMOOTHER_HALF + 1))
    taps[:, SMOOTHER_HALF] = 1.0
    return Fitted((0.5, 2.0), taps, np.zeros((len(BRIDGE_NOISE_BINS) + 1, len(BRIDGE_BINS) + 1)))


# ---------------------------------------------------------------- classical parts

def test_seen_distance():
    seen = np.array([False, True, False, False, False, True, False])
    np.testing.assert_array_equal(seen_distance(seen), [1, 0, 1, 2, 1, 0, 1])


def test_noise_level_measures_the_jitter_and_follows_a_change():
    rng = np.random.default_rng(0)
    n = 1200
    sigma = np.where(np.arange(n) < 600, 0.5, 3.0)
    x = swing(n) + rng.normal(0, 1, n) * sigma
    level = noise_level(x, np.ones(n, bool))
    assert 0.4 < np.median(level[:500]) < 0.6
    assert 2.6 < np.median(level[700:]) < 3.4
    assert level[600 + 60] > 2.0  # within 2 s of the change


def test_noise_level_without_enough_samples_is_the_default():
    x = np.full(20, NAN)
    x[::3] = 30.0
    assert np.all(noise_level(x, np.isfinite(x)) == 1.0)


def test_outliers_are_the_spikes_not_the_motion():
    rng = np.random.default_rng(3)
    x = swing(300) + rng.normal(0, 0.5, 300)
    spikes = np.zeros(300, bool)
    spikes[[40, 41, 150, 222]] = True
    x[spikes] += np.array([25.0, -20.0, 12.0, -30.0])
    seen = np.ones(300, bool)
    seen[100:120] = False  # a gap: its edges have fewer neighbours
    found = outliers(x, seen, np.full(300, 0.5))
    assert np.array_equal(found, spikes)


def test_a_fast_real_flexion_is_not_an_outlier():
    """A 40-deg flexion and back within about 0.4 s (CMU 79 has such) is far off the 7-frame
    median at its peak, but it rises and falls through its neighbours: no spike."""
    x = 30 + 40 * np.exp(-0.5 * ((np.arange(120) - 60) / 3.0) ** 2)
    assert not outliers(x, np.ones(120, bool), np.full(120, 0.3)).any()
    x[90] += 20.0  # a spike beside it still is one
    assert np.flatnonzero(outliers(x, np.ones(120, bool), np.full(120, 0.3))).tolist() == [90]


def test_cycle_length_and_the_half_cycle_copy():
    x = two_arms(300)
    period, strength = cycle_length(x[:, 0], np.ones(300, bool))
    assert period == 36 and strength > 0.9
    copy = half_cycle_copy(x[:, 0], period)
    assert np.abs(copy[20:-20] - x[20:-20, 1]).max() < 1e-9  # antiphase: half a cycle away
    assert cycle_length(np.random.default_rng(0).normal(0, 1, 300), np.ones(300, bool))[1] < 0.3


@pytest.mark.parametrize("n", [40, 41, 59, 60, 61, 75, 300])
def test_cycle_length_of_short_and_gappy_takes_is_the_fft_autocorrelations(n):
    """The lag sums (einsum, lags up to the period range's end, also beyond a short take) give
    the cycle the whole-take FFT autocorrelation gave."""
    rng = np.random.default_rng(n)
    x = two_arms(n)[:, 0] + rng.normal(0, 0.5, n)
    seen = rng.uniform(size=n) > 0.1
    seen[:40] = True  # enough seen samples to be measured at all
    got = cycle_length(x, seen)
    lo, hi = PERIOD_RANGE
    centred = np.where(seen, x - x[seen].mean(), 0.0)
    size = 1 << int(np.ceil(np.log2(2 * n)))
    fx, fm = np.fft.rfft(centred, size), np.fft.rfft(seen.astype(float), size)
    xx = np.fft.irfft(fx * np.conj(fx), size)[:hi + 1]
    mm = np.fft.irfft(fm * np.conj(fm), size)[:hi + 1]
    pairs = mm[1:]
    corr = np.where(pairs >= lo, xx[1:] / np.maximum(pairs, 1.0) / (xx[0] / mm[0]), np.nan)
    if not np.isfinite(corr[lo - 1:]).any():
        assert got == (0, 0.0)
        return
    dip = np.fmin.accumulate(np.where(np.isfinite(corr), corr, np.inf))
    score = np.where(np.isfinite(corr), (corr - dip) / 2, -1.0)[lo - 1:]
    best = int(np.argmax(score))
    assert got[0] == (lo + best if score[best] > 0 else 0)
    assert got[1] == pytest.approx(float(np.clip(score[best], 0, 1)), abs=1e-9)


def test_template_fill_recovers_a_gap_from_the_neighbouring_cycle():
    x = swing(200)
    seen = np.ones(200, bool)
    seen[80:110] = False  # a 1-s occlusion
    interp = np.where(seen, x, np.interp(np.arange(200), np.flatnonzero(seen), x[seen]))
    lags = np.array([lag for lag in range(-60, 61) if abs(lag) >= 6])
    fill, resid = template_fill(interp, seen, interp, seen, lags)
    assert np.isnan(fill[seen]).all() and np.isfinite(fill[~seen]).all()
    assert np.abs(fill[~seen] - x[~seen]).max() < 0.5  # the same phase one cycle away
    assert np.abs(interp[~seen] - x[~seen]).max() > 10  # a straight line is far off
    assert resid[85] < 0.1


def test_template_fill_from_the_other_arm():
    x = two_arms(200)
    seen = np.ones((200, 2), bool)
    seen[60:100, 0] = False
    interp0 = np.where(seen[:, 0], x[:, 0], 0.0)
    interp0[~seen[:, 0]] = np.interp(np.flatnonzero(~seen[:, 0]), np.flatnonzero(seen[:, 0]),
                                     x[seen[:, 0], 0])
    fill, _ = template_fill(interp0, seen[:, 0], x[:, 1], seen[:, 1], np.arange(-60, 61))
    assert np.abs(fill[60:100] - x[60:100, 0]).max() < 0.5


def test_adaptive_smooth_and_the_bridges():
    x = np.array([1.0, 2.0, 3.0, 4.0, 10.0])
    seen = np.array([True, True, False, True, True])
    out = adaptive_smooth(np.where(seen, x, 3.0), seen, np.ones(5), identity_fit())
    np.testing.assert_allclose(out, [1.0, 2.0, NAN, 4.0, 10.0])  # an identity bank keeps samples
    np.testing.assert_allclose(bridged(out, (0.0,) * 4), [1.0, 2.0, 3.0, 4.0, 10.0])  # a line
    curve = np.array([0.0, 1.0, 4.0, NAN, NAN, NAN, 36.0, 49.0, 64.0])  # t^2: the slopes bend it
    filled = bridged(curve, (1.0,) * 4)
    assert np.abs(filled[3:6] - np.array([9.0, 16.0, 25.0])).max() <= 2.0  # the line: 4 off
    assert np.abs(bridged(curve, (0.0,) * 4)[3:6] - np.array([9.0, 16.0, 25.0])).max() > 3.0


def test_fitted_parts_round_trip_and_reject_bad_values():
    fit = identity_fit()
    back = Fitted.from_json(fit.to_json())
    assert back.sigmas == fit.sigmas and np.array_equal(back.filters, fit.filters)
    assert np.array_equal(back.bridge, fit.bridge)
    good = json.loads(fit.to_json())
    with pytest.raises(ValueError, match="increasing levels"):
        Fitted.from_json(json.dumps(good | {"sigmas": [2.0, 1.0]}))
    with pytest.raises(ValueError, match="damping factors in 0..1"):
        Fitted.from_json(json.dumps(good | {"bridge": (np.array(good["bridge"]) + 2).tolist()}))


def test_features_layout_and_an_unseen_arm():
    x = two_arms(300)
    x[:, 1] = NAN
    f = features(x, identity_fit())
    assert f.x.shape == (CHANNELS, 300) and f.x.dtype == np.float32 and np.isfinite(f.x).all()
    right = f.x[CHANNELS_PER_ARM:2 * CHANNELS_PER_ARM]
    assert np.all(right[1] == 1.0)  # missing all take
    np.testing.assert_allclose(f.base[20:-20, 1], swing(300, phase=np.pi)[20:-20], atol=1e-9)
    assert np.all(f.x[-1] == 1.0)
    none = features(np.full((10, 2), NAN), identity_fit())
    assert not none.usable


# ---------------------------------------------------------------- the shipped model

@pytest.fixture(scope="module")
def walks():
    from mocapfilter.models.training.data import load_takes
    from tests.conftest import CMU, need

    need(CMU)
    return load_takes(CMU, ["07"])[:4]


@pytest.fixture(scope="module")
def shipped():
    return load_model("offline")


def test_shipped_model_loads_through_load_model_and_handles_edge_cases(shipped):
    assert shipped.name == "offline"
    assert shipped.clean(np.zeros((0, 2))).shape == (0, 2)
    assert np.isnan(shipped.clean(np.full((50, 2), NAN))).all()  # nothing to estimate from
    one = shipped.clean(np.array([[30.0, NAN]]))
    assert one.shape == (1, 2) and np.isfinite(one[0, 0]) and np.isnan(one[0, 1])
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        shipped.clean(np.zeros((5, 3)))


def test_an_arm_never_seen_beside_a_walking_arm_is_its_antiphase(shipped):
    """The other arm half a cycle away (exact on this synthetic antiphase swing), averaged with
    the live model's estimate (never_seen_mean: held out on the CMU walks the mean made 0.93x
    the live model's RMSE, the copy alone 1.08x)."""
    from dataclasses import replace

    x = two_arms(400)
    raw = x.copy()
    raw[:, 0] = NAN
    out = shipped.clean(raw)
    assert np.isfinite(out).all()
    copy = replace(shipped, live=None).clean(raw)
    assert np.sqrt(np.mean((copy[:, 0] - x[:, 0]) ** 2)) < 0.1  # the other arm half a cycle away
    np.testing.assert_allclose(out[:, 0], (copy[:, 0] + shipped.live.clean(raw)[:, 0]) / 2,
                               atol=1e-9)


def test_an_arm_never_seen_beside_one_that_does_not_repeat_stays_missing(shipped, cmu):
    """Not the other arm's mean, a constant that would look like data (issue 11, item 4)."""
    ramp = np.column_stack([np.linspace(10, 60, 300), np.full(300, NAN)])
    out = shipped.clean(ramp)
    assert np.isnan(out[:, 1]).all() and np.isfinite(out[:, 0]).all()
    take = native_stream(cmu / "79" / "79_01.amc")  # everyday motion, not periodic
    raw = resample(np.column_stack([take.left, take.right]), take.fps)
    raw[:, 1] = NAN
    assert np.isnan(shipped.clean(raw)[:, 1]).all()


def test_the_network_corrects_only_where_the_motion_repeats(shipped, cmu, walks):
    """Everyday motion with the paper's gaps: the output is the classical whole-take estimate
    (blended with the live model's Kalman estimate of the seen samples), the network's
    correction left out (held out it made those fills worse: 10.89 against 8.23 deg); on a walk
    with short gaps (no template fills those) the correction is there."""
    from mocapfilter.models.offline import blended, span_features, survey

    take = native_stream(cmu / "79" / "79_01.amc")
    everyday = PROTOCOLS["paper_gaps"](resample(np.column_stack([take.left, take.right]),
                                                take.fps), 30.0, np.random.default_rng(3)).raw
    walk = resample(walks[0].elbows, walks[0].fps)
    walk = walk + np.random.default_rng(4).normal(0, 0.5, walk.shape)
    walk[np.arange(len(walk)) % 20 < 3, 0] = NAN  # 3-frame gaps in the left arm
    for raw, periodic in ((everyday, False), (walk, True)):
        surveyed = survey(raw, shipped.fitted)
        assert any(surveyed.periodic) == periodic
        f = span_features(surveyed, 0, len(raw))
        base = np.where(f.known, np.clip(f.base, *FLEXION_RANGE), np.nan)
        base = blended(base, *shipped.live.seen_estimates(raw))
        out = shipped.clean(raw)
        if periodic:
            assert np.nanmax(np.abs(out - base)) > 0.01
        else:
            np.testing.assert_array_equal(out, base)


def test_long_before_an_arms_first_sample_nothing_is_made_up(shipped):
    raw = np.column_stack([np.linspace(10, 60, 300), 40 + 10 * np.sin(np.arange(300) / 50)])
    raw[:100, 1] = NAN
    out = shipped.clean(raw)
    assert np.isnan(out[:100 - EDGE_REACH - 1, 1]).all()
    assert np.isfinite(out[100 - EDGE_REACH:, 1]).all() and np.isfinite(out[:, 0]).all()


def test_estimable_spans_the_seen_samples_their_reach_and_the_templates():
    seen = np.zeros(200, dtype=bool)
    seen[[80, 90, 120]] = True
    templated = np.zeros(200, dtype=bool)
    templated[5:10] = True
    known = estimable(seen, templated)
    want = np.zeros(200, dtype=bool)
    want[80 - EDGE_REACH:120 + EDGE_REACH + 1] = True
    want[5:10] = True
    np.testing.assert_array_equal(known, want)
    assert not estimable(np.zeros(50, dtype=bool), np.zeros(50, dtype=bool)).any()


def test_an_interpolated_span_is_the_whole_curves_slice():
    rng = np.random.default_rng(4)
    col = rng.normal(40, 10, 5000)
    seen = rng.uniform(size=5000) < 0.6
    seen[1000:3500] = False  # a gap far longer than the search window's first width
    whole = interpolate(col, seen)
    for lo, hi in ((0, 5000), (1200, 1300), (0, 10), (4990, 5000), (999, 3501), (2000, 4000)):
        assert np.array_equal(interpolate_span(col, seen, lo, hi), whole[lo:hi])
    assert np.isnan(interpolate_span(col, np.zeros(5000, bool), 10, 20)).all()


def test_noise_blocks_do_not_depend_on_the_chunk():
    rng = np.random.default_rng(3)
    col = rng.normal(0, 1, 20003)
    seen = rng.uniform(size=col.size) > 0.3
    seen[5000:9000] = False
    whole = noise_blocks(col, seen, 10**9)
    for chunk in (32, 100, 1000, 8192):
        got = noise_blocks(col, seen, chunk)
        assert all(np.array_equal(a, b) for a, b in zip(whole, got, strict=True)), chunk


def test_a_span_holds_every_gap_it_cuts_whole():
    seen = np.ones((3000, 2), dtype=bool)
    seen[700:1600, 0] = False  # holds the chunk 1000:1100 and its reach
    seen[1150:1180, 1] = False
    take = survey(np.where(seen, 40.0, NAN), identity_fit())
    lo, hi = take.span(1000, 1100, 134)
    assert (lo, hi) == (700 - offline.GAP_CONTEXT, 1600 + offline.GAP_CONTEXT)
    seen[1200:2000, 1] = False  # the other arm's gap, cut at the right: held whole too
    lo, hi = survey(np.where(seen, 40.0, NAN), identity_fit()).span(1000, 1100, 134)
    assert (lo, hi) == (700 - offline.GAP_CONTEXT, 2000 + offline.GAP_CONTEXT)
    lo, hi = take.span(2500, 2600, 134)  # no gap cut: the reach, the half cycle, the context
    reach = 134 + offline.HALF_CYCLE_MAX + offline.GAP_CONTEXT
    assert (lo, hi) == (2500 - reach, 2600 + reach)


def whole_take(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The shipped model on the whole take at once, as before chunking: the features of all of
    it and one network call (its correction of an arm only when an arm's motion repeats), then
    the live model's estimates of the seen samples blended in, and the samples whole cycles
    away."""
    from mocapfilter.models.offline import blended, cycle_filled, never_seen_mean, survey

    model = load_model("offline")
    f = features(raw, model.fitted)
    model.chunk = len(raw)
    periodic = survey(raw, model.fitted).periodic
    corrected = np.array([periodic[k] or periodic[1 - k] for k in (0, 1)])
    out = np.clip(f.base + model.corrections(f.x) * corrected, *FLEXION_RANGE)
    dropped = f.x[[offline.ROW_MISSING, CHANNELS_PER_ARM + offline.ROW_MISSING]].T > 0
    out = blended(np.where(f.known, out, NAN), *model.live.seen_estimates(raw))
    observed = survey(raw, model.fitted).observed
    for k in np.flatnonzero(~observed & observed[::-1]):  # an arm never seen: with the live's
        out[:, k] = never_seen_mean(out[:, k], model.live.clean(raw)[:, k])
    return cycle_filled(out, survey(raw, model.fitted).seen), np.isfinite(raw) & dropped


def corrupted_takes(walks) -> dict[str, np.ndarray]:
    """Real CMU takes (walks of 07, everyday motion of 79) under every protocol, and a long take
    of tiled walks with long gaps of one arm, of both, at the start, at the end, and spikes."""
    from mocapfilter.models.training.data import load_takes
    from tests.conftest import CMU

    takes = list(walks[:2]) + load_takes(CMU, ["79"])[:2]
    cases = {f"{t.name}/{name}": proto(t.elbows, t.fps, np.random.default_rng(i)).raw
             for i, t in enumerate(takes) for name, proto in PROTOCOLS.items()}
    rng = np.random.default_rng(7)
    walk = PROTOCOLS["jitter"](walks[0].elbows, walks[0].fps, rng).raw
    long = np.tile(walk, (3000 // len(walk) + 1, 1))[:3000]
    long[rng.uniform(size=long.shape) < 0.05] = NAN
    for s, length, arm in ((0, 90, 0), (400, 700, 1), (1500, 60, 0), (1530, 80, 1), (2100, 7, 0),
                           (2950, 50, 1)):
        long[s:s + length, arm] = NAN
    long[rng.integers(0, 3000, 60), rng.integers(0, 2, 60)] += rng.choice([-30.0, 30.0], 60)
    cases["long"] = long
    left = long[:, 0].copy()
    left[1000:1200] = NAN  # the unseen arm's base is this arm's half a cycle away, gap and all
    cases["long, right arm never seen"] = np.column_stack([left, np.full(3000, NAN)])
    return cases


def test_chunks_give_the_whole_takes_output_bit_for_bit(walks, monkeypatch):
    """Features and network a chunk at a time against the whole take at once, on real corrupted
    takes, with chunks small enough that gaps, outlier windows, noise blocks, template searches
    and the smoothers' product blocks (ROW_BLOCK, made small here) cross their boundaries."""
    monkeypatch.setattr(offline, "ROW_BLOCK", 256)
    model = load_offline(MODELS_DIR / "offline")
    for name, raw in corrupted_takes(walks).items():
        want, want_replaced = whole_take(raw)
        assert np.isfinite(want).any(), name
        for chunk in (1000, 150, 37):
            model.chunk = chunk
            out, replaced = model.clean_marked(raw)
            assert np.array_equal(out, want, equal_nan=True), (name, chunk)
            assert np.array_equal(replaced, want_replaced), (name, chunk)


def test_a_spans_features_are_the_whole_takes_over_the_networks_reach(walks, monkeypatch):
    """Every chunk's network input over its reach, its base curve and what it may estimate, as
    the whole take's, bit for bit (more sensitive than the output: the network may round a
    change at the edge of its reach away)."""
    monkeypatch.setattr(offline, "ROW_BLOCK", 256)
    fitted, reach = load_model("offline").fitted, load_model("offline").reach
    for name, raw in corrupted_takes(walks).items():
        whole = features(raw, fitted)
        n = len(raw)
        for chunk in (150, 37, 23):
            take = survey(raw, fitted, chunk)
            for a in range(0, n, chunk):
                b = min(n, a + chunk)
                lo, hi = take.span(a, b, reach)
                f = span_features(take, lo, hi)
                xa, xb = max(0, a - reach), min(n, b + reach)
                assert np.array_equal(f.x[:, xa - lo:xb - lo], whole.x[:, xa:xb]), (name, chunk, a)
                assert np.array_equal(f.base[a - lo:b - lo], whole.base[a:b]), (name, chunk, a)
                assert np.array_equal(f.known[a - lo:b - lo], whole.known[a:b]), (name, chunk, a)


def test_shipped_model_chunking_changes_nothing_bit_for_bit(shipped):
    rng = np.random.default_rng(1)
    raw = two_arms(3000) + rng.normal(0, 1, (3000, 2))
    raw[rng.uniform(size=raw.shape) < 0.3] = NAN
    raw[1000:1200, 0] = NAN
    whole = shipped.clean(raw)
    model = load_offline(shipped.folder)
    for chunk in (1000, 333, 140):
        model.chunk = chunk
        assert np.array_equal(model.clean(raw), whole)


def test_a_model_file_without_offline_metadata_is_a_clear_error(tmp_path):
    """A real ONNX file that is not an offline model (the live model's noise stage)."""
    shutil.copy(MODELS_DIR / "default" / "noise.onnx", tmp_path / "offline.onnx")
    with pytest.raises(ModelError, match="offline.onnx: missing or bad mocapfilter metadata"):
        load_model(tmp_path)
    with pytest.raises(ModelError, match="does not exist"):
        load_offline(tmp_path / "nowhere")


def test_shipped_model_fills_an_occlusion_better_than_a_straight_line(shipped, walks):
    from mocapfilter.models.training.baselines import linear_interpolation

    errors = {"offline": [], "linear": []}
    for seed, take in enumerate(walks):
        c = protocol_occlusion(take.elbows, take.fps, np.random.default_rng(seed))
        for name, out in (("offline", shipped.clean(c.raw)), ("linear", linear_interpolation(c.raw))):
            errors[name].append((out - c.clean)[c.missing])
    rmse = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in errors.items()}
    assert rmse["offline"] < 0.8 * rmse["linear"], rmse


def test_a_seen_sample_averages_the_smooth_with_the_live_kalman_and_a_fill_stays_joined():
    """blended: at a seen sample of jitter level BLEND_LEVELS[1] or more the mean of the two
    estimates (SEEN_BLEND = 0.5), less below it and nothing at BLEND_LEVELS[0] or less (a clean
    take keeps the smooth); in a gap the shift of its two ends interpolated (no step where the
    fill meets the seen samples), held before the first and after the last seen sample; NaN
    (nothing estimable) stays NaN, and an arm with nothing seen is left as it was."""
    from mocapfilter.models.offline import BLEND_LEVELS, SEEN_BLEND, blended

    n = 12
    out = np.column_stack([np.linspace(30, 52, n), np.full(n, 40.0)])
    out[10:, 0] = NAN
    estimate = out + np.column_stack([np.arange(n, dtype=float), np.full(n, 9.0)])
    seen = np.zeros((n, 2), dtype=bool)
    seen[[2, 3, 7], 0] = True
    level = np.full((n, 2), BLEND_LEVELS[1])
    result = blended(out.copy(), estimate, seen, level)
    assert SEEN_BLEND == 0.5
    at = [2, 3, 7]
    np.testing.assert_allclose(result[at, 0], (out[at, 0] + estimate[at, 0]) / 2)
    shift = result[:, 0] - out[:, 0]
    np.testing.assert_allclose(shift[:2], 1.0)  # held before the first seen sample (shift 2 / 2)
    np.testing.assert_allclose(shift[4:7], [2.0, 2.5, 3.0])  # from 1.5 at frame 3 to 3.5 at 7
    np.testing.assert_allclose(shift[8:10], 3.5)  # held after the last
    assert np.isnan(result[10:, 0]).all()
    np.testing.assert_array_equal(result[:, 1], out[:, 1])  # no seen sample: unchanged
    lo, hi = BLEND_LEVELS
    level[:, 0] = [lo] * 3 + [(lo + hi) / 2] + [hi] * 8  # frame 2 clean, frame 3 half-way
    result = blended(out.copy(), estimate, seen, level)
    np.testing.assert_allclose(result[[2, 3, 7], 0] - out[[2, 3, 7], 0], [0.0, 0.75, 3.5])
    clean = blended(out.copy(), estimate, seen, np.full((n, 2), lo))
    np.testing.assert_array_equal(clean, np.clip(out, *FLEXION_RANGE))  # a clean take: the smooth
    top = blended(np.full((3, 2), 199.0), np.full((3, 2), 400.0), np.ones((3, 2), dtype=bool),
                  np.full((3, 2), 5.0))
    assert (top == FLEXION_RANGE[1]).all()  # clipped to the flexion range


def test_the_offline_seen_samples_move_halfway_to_the_live_cleaners(shipped, walks):
    """On a jittered walk with spikes and gaps: at every sample the live cleaner's despiking
    keeps (at this jitter, above BLEND_LEVELS), the offline output lies halfway between the
    offline smooth alone and the live model's own output there (the live Kalman estimate), and
    a model loaded without a live partner gives the smooth alone."""
    from dataclasses import replace

    rng = np.random.default_rng(8)
    raw = resample(walks[0].elbows, walks[0].fps)
    raw = raw + 1.5 * rng.standard_t(3, raw.shape)
    raw[rng.uniform(size=raw.shape) < 0.02] += 25.0
    raw[rng.uniform(size=raw.shape) < 0.1] = NAN
    alone = replace(shipped, live=None).clean(raw)
    out = shipped.clean(raw)
    live = shipped.live.clean(raw)
    _, seen, level = shipped.live.seen_estimates(raw)
    assert 0.8 * np.isfinite(raw).sum() < seen.sum() < np.isfinite(raw).sum()  # spikes dropped
    assert (level[seen] >= offline.BLEND_LEVELS[1]).mean() > 0.9  # jitter well above clean
    full = seen & (level >= offline.BLEND_LEVELS[1])
    np.testing.assert_allclose(out[full], np.clip((alone[full] + live[full]) / 2, *FLEXION_RANGE),
                               atol=1e-9)
    assert np.abs(out - alone)[~seen].max() > 0  # the fills moved with their ends


def _cycle_mean(out: np.ndarray, seen: np.ndarray, t: int, period: float, spread: float) -> float:
    """cycle_filled's target for sample t, from its definition: the seen samples within
    ``spread`` frames of t +- j periods (j = 1, 2), weighted by a triangle over j."""
    total = count = 0.0
    for j in (1, 2):
        for point in (t - j * period, t + j * period):
            for u in range(int(np.floor(point - spread)), int(np.ceil(point + spread)) + 1):
                w = max(0.0, 1.0 - abs(u - point) / spread) / j
                if 0 <= u < len(out) and seen[u] and w > 0:
                    total, count = total + w * out[u], count + w
    return total / count


def test_a_missing_sample_of_a_periodic_arm_moves_toward_its_seen_samples_whole_cycles_away():
    """cycle_filled: on a swing of period 36 frames with most samples missing, a missing sample
    moves toward the weighted mean of the seen samples near the points 1 and 2 cycles away
    (within CYCLE_SPREAD frames, a triangle; the nearer cycle weighing twice), by CYCLE_WEIGHT
    from CYCLE_NEAR frames off a seen sample on (less nearer: a lone dropout keeps its
    interpolation); seen samples, NaN, and an arm whose curve does not repeat (a ramp) stay as
    they were."""
    from mocapfilter.models.offline import (
        CYCLE_NEAR,
        CYCLE_REACH,
        CYCLE_SPREAD,
        CYCLE_WEIGHT,
        cycle_filled,
        cycle_period,
    )

    n, period = 400, 36
    truth = swing(n, period)
    seen = np.zeros((n, 2), dtype=bool)
    seen[::5, 0] = True  # a fifth seen
    seen[:, 1] = True
    out = np.column_stack([truth + 3.0 * ~seen[:, 0], np.linspace(10, 90, n)])  # fills 3 deg off
    out[390:, 0] = NAN
    result = cycle_filled(out.copy(), seen)
    assert CYCLE_REACH == 2
    known = np.isfinite(out[:, 0])
    found = cycle_period(np.where(known, out[:, 0], 0.0), known)[0]
    assert abs(found - period) < 0.5
    for t, distance in ((101, 1), (203, 2)):  # missing, a seen sample 1 or 2 frames away
        mean = _cycle_mean(out[:, 0], seen[:, 0], t, found, CYCLE_SPREAD)
        share = CYCLE_WEIGHT * distance / CYCLE_NEAR
        np.testing.assert_allclose(result[t, 0], out[t, 0] + share * (mean - out[t, 0]))
    wide = seen.copy()
    wide[150:170, 0] = False  # a gap of 24 frames (146 .. 169): its middle takes the whole share
    result = cycle_filled(out.copy(), wide)
    t = 156
    known = np.isfinite(out[:, 0])
    found = cycle_period(np.where(known, out[:, 0], 0.0), known)[0]
    mean = _cycle_mean(out[:, 0], wide[:, 0], t, found, CYCLE_SPREAD)
    np.testing.assert_allclose(result[t, 0], out[t, 0] + CYCLE_WEIGHT * (mean - out[t, 0]))
    result = cycle_filled(out.copy(), seen)
    np.testing.assert_array_equal(result[seen[:, 0], 0], out[seen[:, 0], 0])
    assert np.isnan(result[390:, 0]).all()
    np.testing.assert_array_equal(result[:, 1], out[:, 1])  # a ramp: not periodic
    gaps = ~seen[:390, 0]
    assert np.abs(result[:390, 0] - truth[:390])[gaps].mean() < 0.9 * 3.0  # toward the truth


def test_the_cycle_is_found_to_a_fraction_of_a_frame():
    """cycle_period refines cycle_length's whole-frame lag on a dense curve (cycle_filled reads
    the cleaned one): swings of 35.2-50.3 frames are found within 0.1 frames (a rounded lag puts
    two cycles up to a frame out of phase); a curve that does not repeat has none."""
    from mocapfilter.models.offline import cycle_length, cycle_period

    dense = np.ones(600, bool)
    for true in (35.2, 36.0, 36.4, 36.7, 50.3):
        period, strength = cycle_period(swing(600, true), dense)
        assert abs(period - true) < 0.1 and strength > 0.5, true
        assert strength == cycle_length(swing(600, true), dense)[1]
    assert cycle_period(np.linspace(0, 50, 600), dense) == (0.0, 0.0)


def test_clean_and_estimates_are_clean_and_seen_estimates_in_one_pass(monkeypatch):
    """CleaningModel.clean_and_estimates (the offline model's one pass for an arm never seen):
    the values of clean() and of seen_estimates() bit for bit, in one chunk and in many; the
    offline model's output through it is the one of the two calls; a model without a Kalman
    smoother says so."""
    import mocapfilter.models.inference as inference

    model = load_model("default")
    rng = np.random.default_rng(5)
    raw = two_arms(2500) + rng.standard_t(3, (2500, 2))
    raw[rng.uniform(size=raw.shape) < 0.02] += 30.0
    raw[rng.uniform(size=raw.shape) < 0.15] = np.nan
    raw[1000:1100, 0] = np.inf
    for chunk in (inference._TAKE_CHUNK, 700):
        monkeypatch.setattr(inference, "_TAKE_CHUNK", chunk)
        cleaned, estimates = model.clean_and_estimates(raw)
        np.testing.assert_array_equal(cleaned, model.clean(raw))
        for got, want in zip(estimates, model.seen_estimates(raw), strict=True):
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
    never = raw.copy()
    never[:, 1] = np.nan
    shipped = load_model("offline")
    via_one_pass = shipped.clean(never)
    assert np.isfinite(via_one_pass[:, 1]).mean() > 0.9  # the unseen arm of a walk is filled
    monkeypatch.setattr(inference.CleaningModel, "clean_and_estimates",
                        lambda self, x: (self.clean(x), self.seen_estimates(x)))
    np.testing.assert_array_equal(via_one_pass, shipped.clean(never))
    with pytest.raises(ValueError, match="'paper' has no Kalman smoother"):
        load_model("paper").clean_and_estimates(raw)
