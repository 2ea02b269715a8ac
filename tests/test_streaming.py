"""The streaming cleaner gives the batch cleaner's output on every frame, first and last included."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mocapfilter.models.inference import FLEXION_RANGE, ModelError, load_model
from mocapfilter.models.kernel import KERNEL_TOLERANCE
from mocapfilter.models.streaming import TRIM_EVERY, StreamingCleaner
from mocapfilter.models.windows import LATENCY, bridge_gaps
from tests.conftest import TRAIN_SKIP
from tests.modelkit import adaptive_model, bridged_model, random_models, shipped_models

pytest.importorskip("torch", reason=TRAIN_SKIP)
pytestmark = pytest.mark.train

from mocapfilter.models.training.nets import MaskedGapNet, ResidualNoiseNet  # noqa: E402
from mocapfilter.models.training.package import save_model  # noqa: E402


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    found = random_models(tmp_path_factory.mktemp("models"))
    found["bridged"] = bridged_model(tmp_path_factory.mktemp("bridged"))
    found["adaptive"] = adaptive_model(tmp_path_factory.mktemp("adaptive"))
    found.update({f"shipped-{k}": v for k, v in shipped_models().items()})
    return found


def stream(model, raw):
    cleaner = StreamingCleaner(model)
    out = []
    for left, right in raw:
        out.extend(cleaner.push(left, right))
    out.extend(cleaner.flush())
    return out


def random_take(rng, n, gap_chance):
    if rng.uniform() < 0.5:
        raw = rng.uniform(0, 150, (n, 2))
    else:  # a smooth motion with jitter and spikes, as the level measure and despiking see it
        t = np.arange(n)[:, None] / 30.0
        raw = 60 + 40 * np.sin(t * rng.uniform(1, 8, 2)) + rng.standard_t(3, (n, 2)) * rng.uniform(0.2, 5)
        raw[rng.uniform(size=raw.shape) < 0.05] += 30.0
    raw[rng.uniform(size=raw.shape) < gap_chance] = np.nan
    if n > 40 and rng.uniform() < 0.5:
        start = int(rng.integers(0, n - 30))
        raw[start:start + int(rng.integers(5, 30)), int(rng.integers(2))] = np.nan
    if rng.uniform() < 0.2:
        raw[:, int(rng.integers(2))] = np.nan  # a whole arm missing
    return raw


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 120), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1))
def test_streaming_equals_batch_on_random_inputs_with_random_gaps(models, n, gap_chance, seed):
    raw = random_take(np.random.default_rng(seed), n, gap_chance)
    for name, model in models.items():
        out = stream(model, raw)
        assert [frame for frame, _ in out] == list(range(n)), name
        if n:
            got = np.array([value for _, value in out])
            np.testing.assert_allclose(got, model.clean(raw), atol=KERNEL_TOLERANCE, rtol=0, err_msg=name)


def test_bridged_gaps_are_straight_lines_to_their_end_live_and_in_batch(models):
    """A missing sample whose gap ends within the latency comes out on the line between the gap's
    ends (faded in from the output before its run), from both paths; a sample further from the end
    keeps the networks' value; a run at the very start has no output before it: left alone."""
    model = models["bridged"]
    assert model.bridge == LATENCY and models["default"].bridge == 0
    line = np.column_stack([np.linspace(10, 80, 300), np.linspace(90, 30, 300)])
    raw = line.copy()
    raw[0:8, 0] = np.nan  # at the start
    raw[50:60, 0] = np.nan  # ends 10 frames on: all bridged
    raw[100:140, 1] = np.nan  # ends 40 frames on: 120..139 bridged
    base = bridged_model_without_bridge(model).clean(raw)
    for got in (model.clean(raw), np.array([v for _, v in stream(model, raw)])):
        np.testing.assert_allclose(got, bridge_gaps(raw, base, FLEXION_RANGE, curve=model.curve),
                                   atol=KERNEL_TOLERANCE)
        np.testing.assert_allclose(got[:8, 0], base[:8, 0], atol=KERNEL_TOLERANCE)
        np.testing.assert_allclose(got[55:60, 0], line[55:60, 0], atol=KERNEL_TOLERANCE)  # faded in
        np.testing.assert_allclose(got[125:140, 1], line[125:140, 1], atol=KERNEL_TOLERANCE)
        np.testing.assert_allclose(got[100:120, 1], base[100:120, 1], atol=KERNEL_TOLERANCE)
        np.testing.assert_allclose(got[61:100], base[61:100], atol=KERNEL_TOLERANCE)


def bridged_model_without_bridge(model):
    """The same networks with the bridge off."""
    from dataclasses import replace

    return replace(model, bridge=0)


@pytest.mark.parametrize("name", ["default", "adaptive"])
def test_a_frame_is_final_exactly_latency_frames_after_it_arrives(models, name):
    cleaner = StreamingCleaner(models[name])
    emitted = []
    for t in range(60):
        for frame, _ in cleaner.push(10.0 + t, 20.0):
            emitted.append((t, frame))
    assert emitted[0] == (LATENCY, 0)
    assert all(t - frame == LATENCY for t, frame in emitted)
    assert len(cleaner.flush()) == LATENCY


def test_shipped_models_are_present():
    assert set(shipped_models()) >= {"paper", "default"}


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 150), st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_pushing_many_frames_at_once_gives_the_same_output(models, n, chunk, seed):
    raw = random_take(np.random.default_rng(seed), n, 0.3)
    model = models["default"]
    cleaner = StreamingCleaner(model)
    out = []
    for start in range(0, n, chunk):
        out.extend(cleaner.push_many(raw[start:start + chunk]))
    out.extend(cleaner.flush())
    assert [f for f, _ in out] == list(range(n))
    if n:
        np.testing.assert_allclose(np.array([v for _, v in out]), model.clean(raw), atol=KERNEL_TOLERANCE)


@pytest.mark.parametrize("name", ["default", "adaptive", "shipped-default"])
def test_history_stays_bounded_on_a_long_stream(models, name):
    cleaner = StreamingCleaner(models[name])
    for t in range(2000):
        cleaner.push(float(t % 90), np.nan if t % 7 == 0 else 30.0)
    slack = TRIM_EVERY  # the history is trimmed every TRIM_EVERY frames
    assert len(cleaner.raw) <= cleaner.model.reach + 1 + 16 + 1 + slack
    assert len(cleaner.gap) <= 2 * 4 + 1 + 16 + slack
    if cleaner.noise is not None:
        assert len(cleaner.noise.level) <= 2 + slack
    for f in cleaner._kalman:
        assert len(f.filt) <= 20 + slack and len(f.front) <= 20 + slack


@pytest.mark.parametrize("name", ["default", "bridged", "adaptive", "shipped-default"])
def test_nothing_seen_gives_nan_never_a_constant(models, name):
    """Both arms out of reach: NaN (live and in batch); one arm in view: both estimated."""
    model = models[name]
    t = np.arange(400) / 30.0
    raw = np.column_stack([60 + 30 * np.sin(2 * t), 50 + 20 * np.cos(3 * t)])
    raw[100:300] = np.nan  # both arms gone for 6.7 s
    raw[:, 1][300:] = np.nan  # then only the left arm back
    for got in (model.clean(raw), np.array([v for _, v in stream(model, raw)])):
        assert np.isfinite(got[:100]).all()
        assert np.isnan(got[180:280]).all()  # beyond the history a window reaches
        assert np.isfinite(got[320:]).all()  # the right arm from the left one
    assert np.isnan(model.clean(np.full((30, 2), np.nan))).all()


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 130), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1),
       st.sampled_from(["paper", "masked", "centre", "three", "strided"]), st.sampled_from([16, 5, 0]))
def test_the_live_row_is_the_batch_row_bit_for_bit(n, gap_chance, seed, layout, lookahead):
    """The pure-Python window row of the live path has exactly the numpy code's values and flags."""
    from mocapfilter.models.windows import PAPER_OFFSETS, _bounded, bounded_row, masked_offsets

    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 150, n)
    x[rng.uniform(size=n) < gap_chance] = np.nan
    offsets = {"paper": PAPER_OFFSETS, "masked": masked_offsets(32), "centre": np.array([0]),
               "three": np.array([-1, 0, 1]), "strided": np.arange(-9, 10, 3)}[layout]
    v = int(rng.integers(0, n))
    want, known = _bounded(x, offsets, lookahead, np.array([v]))
    values, missing = bounded_row(x.tolist(), v, tuple(int(o) for o in offsets), lookahead)
    np.testing.assert_array_equal(np.array(values), want[0])
    np.testing.assert_array_equal(np.array(missing), (~known[0]).astype(float))


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 120), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1))
@example(42, 0.96875, 37)  # a seen sample after the window's newest frame only: still unseen
def test_the_live_stages_give_the_batch_stages_values(models, n, gap_chance, seed):
    """gap_row / noise_row (one frame, plain lists) equal run_gap / run_noise on the same row to
    float32 rounding (the kernel's row and block functions), and the gap row's 'nothing seen'
    flag equals ``unseen`` exactly."""
    raw = random_take(np.random.default_rng(seed), n, gap_chance)
    v = int(np.random.default_rng(seed).integers(0, n))
    level = tuple(np.random.default_rng(seed).uniform(0.1, 8.0, 2))
    for name, model in models.items():
        lv = level if model.measures else None
        rows = np.array([v])
        inputs = model.gap_inputs(raw, rows)
        want = model.run_gap(inputs, None if lv is None else np.array([lv]))[0]
        *got, unseen = model.gap_row(model.live_window(), (raw[:, 0].tolist(), raw[:, 1].tolist()),
                                     0, v, lv)
        np.testing.assert_allclose(got, want, atol=KERNEL_TOLERANCE, rtol=0, err_msg=name)
        assert unseen == bool(model.unseen(inputs)[0]), name
        window = np.random.default_rng(seed).uniform(-20, 200, (1, 9, 2))
        want = model.run_noise(window, None if lv is None else np.array([lv]))[0]
        got = model.noise_row(window[0, :, 0].tolist(), window[0, :, 1].tolist(), lv)
        np.testing.assert_allclose(got, want, atol=KERNEL_TOLERANCE, rtol=0, err_msg=name)


def test_live_pushes_and_pushes_of_many_frames_mix(models):
    """The one-frame path and the many-frame path share one history."""
    raw = random_take(np.random.default_rng(7), 300, 0.3)
    for name, model in models.items():
        cleaner = StreamingCleaner(model)
        out = []
        for start, size in zip(range(0, 300, 50), [1, 37, 2, 1, 45, 1], strict=False):
            out.extend(cleaner.push_many(raw[start:start + size]))
            for left, right in raw[start + size:start + 50]:
                out.extend(cleaner.push(left, right))
        out.extend(cleaner.flush())
        assert [f for f, _ in out] == list(range(300)), name
        np.testing.assert_allclose(np.array([v for _, v in out]), model.clean(raw), atol=KERNEL_TOLERANCE,
                                   rtol=0, err_msg=name)


def test_many_rows_at_once_take_the_all_frames_window_path_with_the_same_values(models):
    """Above a few hundred rows gap_inputs computes every frame's window and selects: same values."""
    from mocapfilter.models.windows import masked_windows, paper_gap_inputs

    raw = random_take(np.random.default_rng(11), 1500, 0.3)
    rows = np.arange(40, 1400)
    for name, model in models.items():
        if model.kind == "paper":
            want = paper_gap_inputs(raw, rows).reshape(-1, 18)
        else:
            want = masked_windows(raw, model.past, model.lookahead, rows=rows, dtype=np.float32)
        np.testing.assert_array_equal(model.gap_inputs(raw, rows), want, err_msg=name)
        cleaner = StreamingCleaner(model)
        out = cleaner.push_many(raw[:1200]) + cleaner.push_many(raw[1200:]) + cleaner.flush()
        np.testing.assert_allclose(np.array([v for _, v in out]), model.clean(raw), atol=KERNEL_TOLERANCE,
                                   rtol=0, err_msg=name)


def test_a_model_keeps_its_bridge_curve_and_a_bad_one_names_the_file(models, tmp_path):
    assert models["bridged"].curve == (0.9, 0.7, 0.5, 0.2)
    save_model(tmp_path / "bad", "bad", "masked", MaskedGapNet(49, 32), ResidualNoiseNet(), 32, {},
               bridge=20, curve=(0.5, 1.5, 0.5, 0.5))
    with pytest.raises(ModelError, match=r"bad.gap\.onnx: mocapfilter.bridge_curve must be 4 "):
        load_model(tmp_path / "bad")


def test_a_long_take_cleaned_in_chunks_equals_one_pass(models):
    """CleaningModel.clean takes a long take a chunk at a time, each from its own slice with
    margins (memory flat in the take's length): the values of one pass over the whole take, for
    every option (levels, despiking, gate, bridges), gaps and spikes across the borders included."""
    import mocapfilter.models.inference as inference

    rng = np.random.default_rng(3)
    n = 2900
    raw = random_take(rng, n, 0.2)
    raw[690:760, 0] = np.nan  # across the first border (700)
    raw[1395:1405] = np.nan  # both arms, across the second
    raw[2050:2700, 1] = np.nan  # an arm out of view over a border
    for name, model in models.items():
        saved = inference._TAKE_CHUNK
        inference._TAKE_CHUNK = 700
        try:
            chunked = model.clean(raw)
        finally:
            inference._TAKE_CHUNK = saved
        whole = model.clean(raw)
        np.testing.assert_array_equal(np.isnan(chunked), np.isnan(whole), err_msg=name)
        np.testing.assert_allclose(chunked, whole, atol=KERNEL_TOLERANCE, rtol=0, err_msg=name)


def _takes_with_gaps() -> dict[str, np.ndarray]:
    """Takes whose gaps make the networks run at some frames and not at others."""
    rng = np.random.default_rng(21)
    t = np.arange(3000) / 30.0
    base = np.column_stack([60 + 30 * np.sin(2 * t), 50 + 20 * np.cos(3 * t)])
    base = base + rng.normal(0, 1.5, base.shape)
    takes = {}
    x = base.copy()
    x[rng.random(x.shape) < 0.2] = np.nan
    takes["20 % missing"] = x
    x = base.copy()
    x[:, 1] = np.nan
    takes["an arm never seen"] = x
    x = base.copy()
    for s in rng.integers(0, 3000, 40):
        x[s:s + rng.integers(1, 50), rng.integers(0, 2)] = np.nan
    x[:7, 0] = x[-9:, 1] = np.nan  # gaps at both ends
    x[1200:1500] = np.nan  # both arms gone
    takes["long gaps"] = x
    return takes


@pytest.mark.parametrize("name", ["shipped-default"])
def test_the_networks_run_only_near_frames_that_need_them_with_the_same_output(models, name,
                                                                               monkeypatch):
    """A fills-only model (the Kalman smoother estimates seen samples) computes a gap row only
    within NOISE_HALF of a frame whose noise output is used: batch, live and blocks give what
    computing every row gives (to float32 rounding), NaN where it does, with far fewer rows."""
    model = models[name]
    assert model.fills_only
    rows = []
    block, row = model.gap.kernel.block, model.gap.kernel.row
    monkeypatch.setattr(model.gap.kernel, "block", lambda x, *a: rows.append(len(x)) or block(x, *a))
    monkeypatch.setattr(model.gap.kernel, "row", lambda x, *a: rows.append(1) or row(x, *a))
    for label, raw in _takes_with_gaps().items():
        rows.clear()
        batch = model.clean(raw)
        batch_rows = sum(rows)
        rows.clear()
        live = np.array([v for _, v in stream(model, raw)])
        live_rows = sum(rows)
        cleaner, parts, i = StreamingCleaner(model), [], 0
        for size in np.random.default_rng(3).integers(1, 200, len(raw)):
            if i >= len(raw):
                break
            parts.append(cleaner.push_block(raw[i:i + size])[1])
            i += int(size)
        blocks = np.concatenate([*parts, cleaner.flush_block()[1]])
        with monkeypatch.context() as m:
            m.setattr(type(model), "fills_only", property(lambda self: False))
            want = model.clean(raw)
            want_live = np.array([v for _, v in stream(model, raw)])
        for got in (batch, live, blocks):
            np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=label)
            np.testing.assert_allclose(got, want, atol=KERNEL_TOLERANCE, err_msg=label)
        np.testing.assert_allclose(live, want_live, atol=KERNEL_TOLERANCE, err_msg=label)
        if label == "20 % missing":
            assert batch_rows < 0.3 * len(raw) and live_rows < 0.3 * len(raw), label
        if label == "an arm never seen":  # every frame needs the networks
            assert batch_rows == len(raw), label


def test_seen_estimates_are_the_live_cleaners_values_at_the_samples_it_keeps(monkeypatch):
    """CleaningModel.seen_estimates: the Kalman estimate clean() outputs at every sample the
    despiking keeps, in chunks as clean() (a long take: the values of one pass within the
    lanes' rounding); a model without a Kalman smoother says it has none."""
    import mocapfilter.models.inference as inference

    model = load_model("default")
    rng = np.random.default_rng(12)
    t = np.arange(3000)[:, None] / 30.0
    raw = 60 + 40 * np.sin(t * [2.0, 3.1]) + rng.standard_t(3, (3000, 2))
    raw[rng.uniform(size=raw.shape) < 0.03] += 30.0
    raw[rng.uniform(size=raw.shape) < 0.15] = np.nan
    raw[800:900, 1] = np.inf  # infinite: missing
    estimate, seen, level = model.seen_estimates(raw)
    assert not seen[800:900, 1].any() and seen.sum() < np.isfinite(raw).sum()
    np.testing.assert_allclose(estimate[seen], model.clean(raw)[seen], atol=1e-9, rtol=0)
    stream, _, after = model.prepared(raw)
    np.testing.assert_array_equal(level, np.sqrt(model.smoother_variances(after)).astype(np.float32))
    assert 0.5 < np.median(level) < 2.0  # t(3) jitter of scale 1: a robust SD near 1.1
    monkeypatch.setattr(inference, "_TAKE_CHUNK", 700)
    chunked, chunked_seen, chunked_level = model.seen_estimates(raw)
    np.testing.assert_array_equal(chunked_seen, seen)
    np.testing.assert_array_equal(chunked_level, level)
    np.testing.assert_allclose(chunked, estimate, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="'paper' has no Kalman smoother"):
        load_model("paper").seen_estimates(raw)
