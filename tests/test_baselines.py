"""Classic cleaners and the benchmark metrics, on synthetic 30 fps signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocapfilter.models.kalman import PRIOR_VAR as KALMAN_PRIOR_VAR
from mocapfilter.models.training.baselines import (
    BASELINES,
    DEFAULT_PARAMS,
    NEUTRAL_POSE_DEG,
    corrupt,
    kalman_fixed_lag,
    linear_interpolation,
    one_euro,
    savitzky_golay,
    tune,
)
from mocapfilter.models.training.metrics import (
    Scores,
    coverage,
    p95_error,
    range_of_motion,
    rmse,
    score,
    smoothness_ratio,
)

FPS = 30.0
CLEANERS = {k: v for k, v in BASELINES.items() if k != "corrupt"}  # the ones that fill everything


def sines(n: int, fps: float = FPS) -> np.ndarray:
    """An elbow-like motion: 70 deg plus slow sines (the clean reference)."""
    t = np.arange(n) / fps
    return 70 + 20 * np.sin(2 * np.pi * 0.4 * t) + 8 * np.sin(2 * np.pi * 1.1 * t + 1.0)


def noisy(clean: np.ndarray, sd: float = 2.0, seed: int = 0) -> np.ndarray:
    return clean + np.random.default_rng(seed).normal(0, sd, clean.shape)


def with_gaps(raw: np.ndarray, gaps: list[tuple[int, int]]) -> np.ndarray:
    out = raw.copy()
    for start, stop in gaps:
        out[start:stop] = np.nan
    return out


# --- linear interpolation -------------------------------------------------------------------


def test_linear_interpolation_is_exact_on_a_line_and_holds_the_ends():
    line = 3.0 + 0.5 * np.arange(40)
    raw = with_gaps(line, [(0, 3), (10, 18), (36, 40)])
    got = linear_interpolation(raw)
    np.testing.assert_allclose(got[3:36], line[3:36])
    np.testing.assert_array_equal(got[:3], line[3])  # before the first sample: held
    np.testing.assert_array_equal(got[36:], line[35])  # after the last: held


def test_linear_interpolation_treats_inf_as_missing():
    got = linear_interpolation(np.array([0.0, np.inf, 2.0, -np.inf, 4.0]))
    np.testing.assert_allclose(got, [0, 1, 2, 3, 4])


# --- Savitzky-Golay -------------------------------------------------------------------------


@pytest.mark.parametrize("n", [5, 8, 9, 30])
def test_savgol_order_2_reproduces_a_quadratic_everywhere(n):
    t = np.arange(n, dtype=float)
    quad = 0.3 * t**2 - 2.0 * t + 5.0
    np.testing.assert_allclose(savitzky_golay(quad, window=9, order=2), quad, atol=1e-9)


def test_savgol_fills_gaps_then_smooths_noise():
    clean = sines(600)
    raw = with_gaps(noisy(clean), [(100, 110), (400, 405)])
    got = savitzky_golay(raw, window=13, order=2)
    assert np.all(np.isfinite(got))
    assert rmse(got, clean) < 0.7 * rmse(raw, clean)


def test_savgol_rejects_bad_windows():
    with pytest.raises(ValueError):
        savitzky_golay(np.zeros(20), window=8)
    with pytest.raises(ValueError):
        savitzky_golay(np.zeros(20), window=5, order=5)


# --- One Euro -------------------------------------------------------------------------------


def test_one_euro_with_a_huge_cutoff_passes_the_signal_through():
    raw = noisy(sines(300))
    np.testing.assert_allclose(one_euro(raw, FPS, min_cutoff=1e9, beta=0.0), raw, atol=1e-5)


def test_one_euro_smooths_a_still_arm():
    raw = noisy(np.full(600, 45.0), sd=2.0)
    got = one_euro(raw, FPS, min_cutoff=0.5, beta=0.0)
    assert rmse(got[60:], np.full(540, 45.0)) < 0.4 * 2.0


def test_one_euro_is_causal_and_holds_the_last_output_in_gaps():
    raw = with_gaps(noisy(sines(200)), [(0, 4), (50, 60)])
    got = one_euro(raw, FPS, min_cutoff=1.0, beta=0.01)
    np.testing.assert_array_equal(got[:4], NEUTRAL_POSE_DEG)  # no past yet
    np.testing.assert_array_equal(got[50:60], got[49])
    changed = raw.copy()
    changed[120:] += 30.0
    np.testing.assert_array_equal(one_euro(changed, FPS, 1.0, 0.01)[:120], got[:120])


# --- Kalman fixed-lag -----------------------------------------------------------------------


def rts_reference(z: np.ndarray, fps: float, q: float, r: float) -> np.ndarray:
    """Textbook Kalman filter + full RTS smoother with matrices, for checking the fast version."""
    dt = 1.0 / fps
    f = np.array([[1.0, dt], [0.0, 1.0]])
    qm = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    h = np.array([1.0, 0.0])
    x, p = np.array([NEUTRAL_POSE_DEG, 0.0]), KALMAN_PRIOR_VAR * np.eye(2)
    xp, pp, xf, pf = [], [], [], []
    for t, zt in enumerate(z):
        if t:
            x, p = f @ x, f @ p @ f.T + qm
        xp.append(x)
        pp.append(p)
        if np.isfinite(zt):
            k = p @ h / (h @ p @ h + r)
            x, p = x + k * (zt - h @ x), (np.eye(2) - np.outer(k, h)) @ p
        xf.append(x)
        pf.append(p)
    xs = [xf[-1]]
    for k in range(len(z) - 2, -1, -1):
        c = pf[k] @ f.T @ np.linalg.inv(pp[k + 1])
        xs.insert(0, xf[k] + c @ (xs[0] - xp[k + 1]))
    return np.array(xs)[:, 0]


@pytest.mark.parametrize("lag", [0, 1, 5, 100])
def test_kalman_fixed_lag_equals_rts_on_the_data_up_to_t_plus_lag(lag):
    raw = with_gaps(noisy(sines(60), seed=3), [(0, 2), (20, 27), (55, 57)])
    got = kalman_fixed_lag(raw, FPS, lag=lag, q=1e4, r=4.0)
    for t in range(60):
        want = rts_reference(raw[: t + lag + 1], FPS, 1e4, 4.0)[t]
        assert got[t] == pytest.approx(want, rel=1e-9, abs=1e-9), t


def test_kalman_reduces_the_error_of_a_noisy_sine():
    clean = sines(900)
    raw = noisy(clean, sd=2.0, seed=1)
    got = kalman_fixed_lag(raw, FPS, lag=20, q=1e4, r=4.0)
    assert rmse(got, clean) < 0.7 * rmse(raw, clean)
    assert smoothness_ratio(got, clean) < 0.2 * smoothness_ratio(raw, clean)


def test_kalman_respects_the_lag():
    lag, t = 20, 300
    raw = noisy(sines(900), seed=2)
    got = kalman_fixed_lag(raw, FPS, lag=lag)
    changed = raw.copy()
    changed[t + lag + 1 :] += 25.0
    changed[t + lag + 5 : t + lag + 40] = np.nan  # new gaps after the horizon too
    again = kalman_fixed_lag(changed, FPS, lag=lag)
    np.testing.assert_array_equal(again[: t + 1], got[: t + 1])
    assert again[t + 1] != got[t + 1]  # and it does look that far ahead


def test_kalman_bridges_gaps_better_than_holding():
    clean = sines(900)
    raw = with_gaps(noisy(clean, seed=4), [(100, 115), (500, 512)])
    gaps = np.isnan(raw)
    got = kalman_fixed_lag(raw, FPS, lag=20)
    assert np.all(np.isfinite(got))
    assert rmse(got, clean, gaps) < 3.0
    assert rmse(got, clean, gaps) < rmse(one_euro(raw, FPS, 1e9, 0.0), clean, gaps)


def test_kalman_all_missing_column_is_the_neutral_pose():
    raw = np.column_stack([noisy(sines(100)), np.full(100, np.nan)])
    got = kalman_fixed_lag(raw, FPS)
    np.testing.assert_array_equal(got[:, 1], NEUTRAL_POSE_DEG)
    np.testing.assert_array_equal(got[:, 0], kalman_fixed_lag(raw[:, 0], FPS))


def test_kalman_rejects_bad_parameters():
    for bad in ({"lag": -1}, {"lag": 2.5}, {"q": 0.0}, {"r": -1.0}):
        with pytest.raises(ValueError):
            kalman_fixed_lag(np.zeros(10), FPS, **bad)


# --- every cleaner: shapes, short takes, missing columns ------------------------------------


def short_inputs() -> list[np.ndarray]:
    out = []
    for n in (0, 1, 2, 5):
        one = 30.0 + np.arange(n, dtype=float)
        if n >= 2:
            one[1] = np.nan
        out += [one, np.full(n, np.nan), np.column_stack([one, np.full(n, np.nan)])]
        out.append(np.column_stack([one, one[::-1]]))
    return out


@pytest.mark.parametrize("name", CLEANERS)
@pytest.mark.parametrize("raw", short_inputs(), ids=lambda a: f"{a.shape}")
def test_cleaners_return_finite_values_of_the_same_shape(name, raw):
    got = CLEANERS[name](raw, FPS, **DEFAULT_PARAMS[name])
    assert got.shape == raw.shape
    assert np.all(np.isfinite(got))
    if raw.ndim == 2 and raw.shape[0] and np.all(np.isnan(raw[:, 1])):
        np.testing.assert_array_equal(got[:, 1], NEUTRAL_POSE_DEG)


@pytest.mark.parametrize("name", BASELINES)
def test_cleaners_leave_their_input_alone(name):
    raw = with_gaps(noisy(sines(50)), [(10, 15)])
    before = raw.copy()
    BASELINES[name](raw, FPS, **DEFAULT_PARAMS[name])
    np.testing.assert_array_equal(raw, before)


def test_corrupt_is_the_raw_input():
    raw = with_gaps(noisy(sines(50)), [(10, 15)])
    got = corrupt(raw)
    np.testing.assert_array_equal(got, raw)
    assert got is not raw


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.one_of(st.none(), st.floats(0, 180)), min_size=0, max_size=60),
    st.sampled_from(sorted(CLEANERS)),
)
def test_any_stream_comes_out_finite(values, name):
    raw = np.array([np.nan if v is None else v for v in values], dtype=float)
    got = CLEANERS[name](raw, FPS, **DEFAULT_PARAMS[name])
    assert got.shape == raw.shape and np.all(np.isfinite(got))


# --- tune -----------------------------------------------------------------------------------


def test_tune_picks_the_better_of_two_parameters():
    t = np.arange(40, dtype=float)
    quad = 0.2 * t**2 - t
    takes = [(quad, quad), (quad[:20] + 5, quad[:20] + 5)]
    best = tune("linear_savgol", takes, {"order": [0, 2]})
    assert best == {"window": DEFAULT_PARAMS["linear_savgol"]["window"], "order": 2}


def test_tune_takes_a_callable_and_breaks_ties_to_the_first_point():
    def shift(raw: np.ndarray, fps: float = FPS, offset: float = 0.0) -> np.ndarray:
        return raw + offset

    raw = np.arange(10.0)
    assert tune(shift, [(raw, raw + 1.0)], {"offset": [0.0, 1.0, 2.0]}) == {"offset": 1.0}
    assert tune(shift, [(raw, raw)], {"offset": [-1.0, 1.0]}) == {"offset": -1.0}


def test_tune_default_grids_run_on_a_small_split():
    clean = sines(300)
    takes = [(with_gaps(noisy(clean, seed=s), [(50, 60)]), clean) for s in range(2)]
    for name in BASELINES:
        params = tune(name, takes)
        assert set(params) == set(DEFAULT_PARAMS[name])


def test_tune_rejects_unknown_methods_and_empty_splits():
    with pytest.raises(KeyError):
        tune("median", [(np.zeros(3), np.zeros(3))])
    with pytest.raises(ValueError):
        tune("linear", [])


# --- metrics --------------------------------------------------------------------------------


def test_rmse_by_hand_with_mask_and_nan():
    pred = np.array([1.0, 2.0, 3.0, np.nan])
    clean = np.array([1.0, 2.0, 5.0, 4.0])
    assert rmse(pred, clean) == pytest.approx(math.sqrt(4 / 3))  # the NaN frame is left out
    assert rmse(pred, clean, np.array([False, True, True, False])) == pytest.approx(math.sqrt(2))
    assert math.isnan(rmse(pred, clean, np.array([False, False, False, True])))
    assert coverage(pred) == 0.75


def test_rmse_per_frame_mask_selects_rows_of_two_columns():
    pred = np.array([[0.0, 0.0], [3.0, 4.0]])
    clean = np.zeros((2, 2))
    assert rmse(pred, clean, np.array([False, True])) == pytest.approx(math.sqrt(12.5))
    with pytest.raises(ValueError):
        rmse(pred, clean, np.array([True, False, True]))
    with pytest.raises(ValueError):
        rmse(pred, np.zeros(2))


def test_p95_by_hand():
    clean = np.zeros(21)
    assert p95_error(-np.arange(21.0), clean) == pytest.approx(19.0)


def test_smoothness_ratio_by_hand():
    clean = np.arange(5.0) ** 3  # third difference 6 everywhere
    pred = np.array([0.0, 0.0, 0.0, 1.0, 0.0])  # third differences 1, -3
    assert smoothness_ratio(pred, clean) == pytest.approx(2.0 / 6.0)
    two = np.column_stack([pred, 2 * pred])  # pooled over columns: (2 + 4) / 2 over 6
    assert smoothness_ratio(two, np.column_stack([clean, clean])) == pytest.approx(0.5)
    assert math.isnan(smoothness_ratio(pred[:3], clean[:3]))


def test_range_of_motion_ignores_extremes_and_nan():
    x = np.arange(101.0)
    assert range_of_motion(x) == pytest.approx(90.0)
    two = np.column_stack([x, np.where(x > 50, np.nan, x)])
    np.testing.assert_allclose(range_of_motion(two), [90.0, 45.0])
    assert math.isnan(range_of_motion(np.full(4, np.nan)))


def test_score_collects_everything():
    clean = np.arange(8.0) ** 3
    pred = clean + np.array([0, 0, 1, -1, 0, 0, 2, np.nan])
    gaps = np.array([0, 0, 1, 1, 0, 0, 0, 0], dtype=bool)
    s = score(pred, clean, gaps)
    assert isinstance(s, Scores)
    assert s.rmse == pytest.approx(math.sqrt(6 / 7))
    assert s.rmse_gaps == pytest.approx(1.0)
    assert s.p95 == pytest.approx(p95_error(pred, clean))
    assert s.coverage == pytest.approx(7 / 8)
    assert s.smoothness == pytest.approx(smoothness_ratio(pred, clean))
    assert np.isfinite(s.smoothness)
    assert math.isnan(score(clean, clean, None).rmse_gaps)
