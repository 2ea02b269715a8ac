"""The streaming cleaner gives the batch cleaner's output on every frame, first and last included."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.streaming import StreamingCleaner
from models.windows import LATENCY
from tests.modelkit import random_models, shipped_models


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    found = random_models(tmp_path_factory.mktemp("models"))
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
    raw = rng.uniform(0, 150, (n, 2))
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
            np.testing.assert_allclose(got, model.clean(raw), atol=1e-5, rtol=0, err_msg=name)


def test_a_frame_is_final_exactly_latency_frames_after_it_arrives(models):
    cleaner = StreamingCleaner(models["default"])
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
        np.testing.assert_allclose(np.array([v for _, v in out]), model.clean(raw), atol=1e-5)


def test_history_stays_bounded_on_a_long_stream(models):
    cleaner = StreamingCleaner(models["default"])
    for t in range(2000):
        cleaner.push(float(t % 90), np.nan if t % 7 == 0 else 30.0)
    assert len(cleaner.raw) <= cleaner.model.reach + 1 + 16 + 1
    assert len(cleaner.gap) <= 2 * 4 + 1 + 16
