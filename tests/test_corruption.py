"""Synthetic corruption (models/corruption.py): the paper's rules, reproducible, at 30 fps out.

Statistical checks use fixed seeds and tolerances of about 4 standard errors: deterministic, and
still loose enough that a correct implementation with another draw order would pass.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocapfilter.models.corruption import (
    DEFAULT_JITTER_SIGMA,
    GAP_MAXIMA,
    JITTER_MULTIPLIERS,
    PROTOCOLS,
    Corruption,
    corrupt,
    draw_gaps,
    interpolate_gaps,
    paper_augmentations,
    placement_regions,
    protocol_arm_missing,
    protocol_jitter,
    protocol_occlusion,
    protocol_paper_gaps,
    swing_events,
)
from mocapfilter.skeleton.resample import resampled_times
from tests.conftest import CMU

PERIOD = 130  # source frames: about a walk's arm-swing period at 120 fps


def sine(n: int, period: float = PERIOD, phase: float = 0.0) -> np.ndarray:
    """A swinging elbow: 20 +- 15 deg; maxima at frames period/4 + k period."""
    return 20.0 + 15.0 * np.sin(2 * np.pi * np.arange(n) / period + phase)


def two_arms(n: int) -> np.ndarray:
    return np.column_stack([sine(n), sine(n, phase=1.0)])


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    padded = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def expected_capped_length(mean: float, cap: int) -> tuple[float, float]:
    """Mean and std of min(ceil(Exp(mean)), cap) (ceil(Exp) is geometric with q = exp(-1/mean))."""
    q = np.exp(-1.0 / mean)
    k = np.arange(1, cap + 1)
    pmf = q ** (k - 1) * (1 - q)
    pmf[-1] = q ** (cap - 1)  # everything longer is capped
    m = float(np.sum(k * pmf))
    return m, float(np.sqrt(np.sum((k - m) ** 2 * pmf)))


# --- determinism -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
def test_same_seed_same_arrays_other_seed_other_arrays(name):
    clean = two_arms(2400)
    a, b, c = (PROTOCOLS[name](clean, 120, seed) for seed in (7, 7, 8))
    for field in ("clean", "jittered", "raw", "interpolated", "missing"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.jittered, c.jittered, equal_nan=True)


def test_corrupt_accepts_a_seed_or_a_generator_alike():
    clean = two_arms(2400)
    corruption = Corruption(jitter_sigma=1.0, gap_mean=10, gap_max=30, placement="top")
    a = corrupt(clean, 120, corruption, 3)
    b = corrupt(clean, 120, corruption, np.random.default_rng(3))
    np.testing.assert_array_equal(a.raw, b.raw)
    np.testing.assert_array_equal(a.interpolated, b.interpolated)


# --- the gap rule ----------------------------------------------------------------------------


def test_gap_start_rate_is_the_chance_per_non_gap_frame():
    n = 200_000
    mask, starts, lengths = draw_gaps(n, Corruption(gap_mean=3.0, gap_max=10), 11)
    examined = n - (int(mask.sum()) - len(starts))  # frames not covered by an earlier gap
    rate = len(starts) / examined
    assert abs(rate - 0.10) < 4 * np.sqrt(0.1 * 0.9 / examined), rate
    assert np.all(np.diff(starts) >= lengths[:-1])  # no gap starts inside another


@pytest.mark.parametrize(("mean", "cap"), [(33.3, 100), (5.0, 8), (0.5, 3)])
def test_gap_lengths_are_capped_exponential_rounded_up(mean, cap):
    _, _, lengths = draw_gaps(300_000, Corruption(gap_mean=mean, gap_max=cap), 5)
    want_mean, want_std = expected_capped_length(mean, cap)
    assert lengths.min() >= 1 and lengths.max() <= cap
    assert abs(lengths.mean() - want_mean) < 4 * want_std / np.sqrt(len(lengths))
    assert np.any(lengths == cap) and np.any(lengths == 1)


def test_no_gaps_when_gap_max_is_zero_or_chance_is_zero():
    assert not draw_gaps(10_000, Corruption(gap_mean=10, gap_max=0), 1)[0].any()
    assert not draw_gaps(10_000, Corruption(gap_start_prob=0, gap_mean=10, gap_max=9), 1)[0].any()


def test_jitter_std_is_sigma_and_jitter_only_has_no_gaps():
    clean = two_arms(24_000)
    take = protocol_jitter(clean, 120, 2, sigma=1.3)
    noise = take.jittered - take.clean
    assert abs(noise.std() - 1.3) < 0.05 and abs(noise.mean()) < 0.05
    assert abs(np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]) < 0.05  # the arms are independent
    assert not take.missing.any()
    np.testing.assert_array_equal(take.raw, take.jittered)
    np.testing.assert_array_equal(take.interpolated, take.jittered)


# --- placement -------------------------------------------------------------------------------


@pytest.mark.parametrize(("placement", "offset"), [("top", PERIOD / 4), ("bottom", 3 * PERIOD / 4),
                                                   ("middle", 0.0)])
def test_placement_regions_sit_on_maxima_minima_or_mid_crossings(placement, offset):
    n = 20 * PERIOD
    allowed = placement_regions(sine(n), 120, placement)
    half = round(0.10 * PERIOD)
    step = PERIOD / 2 if placement == "middle" else PERIOD
    events = np.arange(offset, n, step)
    distance = np.min(np.abs(np.arange(n)[:, None] - events[None, :]), axis=1)
    assert np.all(distance[allowed] <= half + 2)  # smoothing/rounding may shift a frame or two
    interior = events[(events > 1) & (events < n - half - 2)].round().astype(int)
    assert allowed[interior].all()
    assert 0.15 < allowed.mean() < 0.25 if placement != "middle" else 0.35 < allowed.mean() < 0.5


@pytest.mark.parametrize("placement", ["top", "middle", "bottom"])
def test_gaps_start_only_inside_the_allowed_regions(placement):
    clean = two_arms(30 * PERIOD)
    # 30 fps in, one-frame gaps: every missing sample is a gap start
    corruption = Corruption(jitter_sigma=0.5, gap_mean=1, gap_max=1, placement=placement)
    take = corrupt(clean, 30, corruption, 4)
    for c in range(2):
        allowed = placement_regions(clean[:, c], 30, placement)
        assert take.missing[:, c].sum() > 50
        assert not np.any(take.missing[:, c] & ~allowed)
    top = placement_regions(clean[:, 0], 30, "top")
    assert np.all(clean[top, 0] > 20 + 15 * np.cos(2 * np.pi * 0.11))  # near the maxima


def test_a_curve_without_swing_lets_gaps_start_anywhere():
    flat = np.full(5000, 30.0) + 0.2 * np.sin(np.arange(5000) / 3)  # wobble, no swing
    assert swing_events(flat, 120) is None
    assert placement_regions(flat, 120, "top").all()
    mask, starts, _ = draw_gaps(5000, Corruption(gap_mean=2, gap_max=4), 0,
                                placement_regions(flat, 120, "bottom"))
    assert len(starts) > 300


# --- rates, interpolation --------------------------------------------------------------------


@pytest.mark.parametrize(("src_fps", "n"), [(120, 1201), (60, 601), (120, 1203), (30, 301)])
def test_any_source_rate_gives_30_fps_of_the_right_length(src_fps, n):
    clean = two_arms(n)
    for name, protocol in PROTOCOLS.items():
        take = protocol(clean, src_fps, 0)
        want = len(resampled_times(n, src_fps))
        assert take.fps == 30
        for field in ("clean", "jittered", "raw", "interpolated", "missing"):
            assert getattr(take, field).shape == (want, 2), (name, field)
        np.testing.assert_array_equal(take.clean, clean[:: src_fps // 30])


def test_raw_is_the_decimated_source_and_interpolation_happens_at_the_source_rate():
    clean = two_arms(4801)
    corruption = Corruption(jitter_sigma=0.8, gap_mean=20, gap_max=60, placement="middle")
    take = corrupt(clean, 120, corruption, 9)
    # replay corrupt()'s draws: jitter for both arms, then each arm's gaps
    gen = np.random.default_rng(9)
    jittered = clean + gen.normal(0.0, 0.8, clean.shape)
    gaps = np.column_stack([draw_gaps(len(clean), corruption, gen,
                                      placement_regions(clean[:, c], 120, "middle"))[0]
                            for c in range(2)])
    np.testing.assert_array_equal(take.missing, gaps[::4])
    np.testing.assert_array_equal(take.jittered, jittered[::4])
    source_interp = interpolate_gaps(np.where(gaps, np.nan, jittered))
    np.testing.assert_allclose(take.interpolated, source_interp[::4])
    assert take.missing.any()


def test_interpolated_equals_raw_where_present_and_is_linear_in_gaps():
    clean = two_arms(3000)
    take = protocol_paper_gaps(clean, 30, 1)  # 30 fps in: the gaps are the 30-fps gaps
    present = ~take.missing
    np.testing.assert_array_equal(take.interpolated[present], take.raw[present])
    assert np.isfinite(take.interpolated).all()
    frames = np.arange(len(clean))
    for c in range(2):
        for start, length in runs(take.missing[:, c]):
            a, b = start - 1, start + length
            if a < 0 or b >= len(clean):
                edge = take.raw[b, c] if a < 0 else take.raw[a, c]
                np.testing.assert_array_equal(take.interpolated[start:b, c], edge)  # held
                continue
            line = np.interp(frames[start:b], [a, b], take.raw[[a, b], c])
            np.testing.assert_allclose(take.interpolated[start:b, c], line)


def test_interpolate_gaps_holds_ends_and_leaves_an_empty_column_missing():
    x = np.array([[np.nan, np.nan], [1.0, np.nan], [np.nan, np.nan], [5.0, np.nan],
                  [np.nan, np.nan]])
    got = interpolate_gaps(x)
    np.testing.assert_array_equal(got[:, 0], [1.0, 1.0, 3.0, 5.0, 5.0])
    assert np.isnan(got[:, 1]).all()


# --- the augmentation grid -------------------------------------------------------------------


def test_the_18_augmentations_follow_the_documented_grid():
    augs = paper_augmentations(2.0)
    assert len(augs) == 18
    assert JITTER_MULTIPLIERS == (0.5, 0.8, 1.1, 1.4, 1.7, 2.0)
    assert GAP_MAXIMA == (0, 20, 40, 60, 80, 100)
    for k, placement in enumerate(("top", "middle", "bottom")):
        block = augs[6 * k : 6 * k + 6]
        assert {a.placement for a in block} == {placement}
        np.testing.assert_allclose([a.jitter_sigma for a in block], np.array(JITTER_MULTIPLIERS) * 2)
        assert [a.gap_max for a in block] == [GAP_MAXIMA[(i + 2 * k) % 6] for i in range(6)]
    assert len({(a.jitter_sigma, a.gap_max) for a in augs}) == 18
    for a in augs:
        assert a.gap_mean == pytest.approx(a.gap_max / 3) and a.gap_start_prob == 0.10
    assert min(a.jitter_sigma for a in augs) == 1.0 and max(a.jitter_sigma for a in augs) == 4.0


def test_augmentations_at_60_fps_keep_the_gaps_in_seconds():
    at120, at60 = paper_augmentations(1.0), paper_augmentations(1.0, src_fps=60)
    assert [a.gap_max for a in at60] == [a.gap_max // 2 for a in at120]
    assert at60[0].gap_start_prob == pytest.approx(1 - 0.9**2)


# --- the benchmark protocols -----------------------------------------------------------------


@pytest.mark.parametrize("src_fps", [120, 60])
def test_paper_gaps_protocol_misses_the_same_share_at_120_and_60_fps(src_fps):
    take = protocol_paper_gaps(two_arms(600 * src_fps), src_fps, 3)
    assert 0.74 < take.missing.mean() < 0.82  # ~0.78: 10% start chance, mean 33 of 120-fps frames
    assert np.isfinite(take.interpolated).all()
    np.testing.assert_array_equal(take.raw[~take.missing], take.jittered[~take.missing])


@pytest.mark.parametrize("src_fps", [120, 60])
def test_occlusion_is_one_stretch_of_half_to_1_2_seconds_on_one_arm(src_fps):
    lengths, arms = set(), set()
    for seed in range(40):
        take = protocol_occlusion(two_arms(10 * src_fps + 1), src_fps, seed)
        hit = [c for c in range(2) if take.missing[:, c].any()]
        assert len(hit) == 1
        (start, length), = runs(take.missing[:, hit[0]])
        assert 15 <= length <= 36 and start > 0 and start + length < len(take.raw)
        assert np.isfinite(take.interpolated).all()
        lengths.add(length)
        arms.add(hit[0])
    assert arms == {0, 1} and len(lengths) > 5


def test_arm_missing_hides_one_whole_arm_and_jitters_the_other():
    arms = set()
    for seed in range(10):
        take = protocol_arm_missing(two_arms(2401), 120, seed, sigma=1.0)
        gone = [c for c in range(2) if take.missing[:, c].all()]
        assert len(gone) == 1
        other = 1 - gone[0]
        assert not take.missing[:, other].any()
        assert np.isnan(take.interpolated[:, gone[0]]).all()
        assert 0.8 < np.std(take.raw[:, other] - take.clean[:, other]) < 1.2
        arms.add(gone[0])
    assert arms == {0, 1}


def test_default_sigma_is_the_measured_kinect_figure():
    assert 0.1 < DEFAULT_JITTER_SIGMA < 3.5  # the range the shared README measured
    take = protocol_jitter(two_arms(12_000), 120, 0)
    assert abs(np.std(take.jittered - take.clean) - DEFAULT_JITTER_SIGMA) < 0.05


# --- a real CMU walk -------------------------------------------------------------------------


def test_on_the_real_walk_07_01(cmu):
    from mocapfilter.skeleton.amc import read_amc
    from mocapfilter.skeleton.angles import elbows_from_amc
    from mocapfilter.skeleton.asf import read_asf
    from mocapfilter.skeleton.cmu import cmu_fps

    path = CMU / "07" / "07_01.amc"
    skeleton = read_asf(CMU / "07" / "07.asf")
    elbows = elbows_from_amc(read_amc(path, skeleton), skeleton)
    clean = np.column_stack([elbows["left"], elbows["right"]])
    fps = cmu_fps(path)
    assert fps == 120.0
    n30 = len(resampled_times(len(clean), fps))
    for c in range(2):  # tops of the real swing are high, bottoms low, middles between
        level = {p: clean[placement_regions(clean[:, c], fps, p), c].mean()
                 for p in ("top", "middle", "bottom")}
        assert level["top"] > level["middle"] + 5 > level["bottom"] + 10
    for i, corruption in enumerate(paper_augmentations(DEFAULT_JITTER_SIGMA)):
        take = corrupt(clean, fps, corruption, i)
        assert take.raw.shape == (n30, 2)
        np.testing.assert_array_equal(take.clean, clean[::4])
        assert np.isfinite(take.interpolated).all()
        assert take.missing.any() == (corruption.gap_max > 0)
    for name, protocol in PROTOCOLS.items():
        take = protocol(clean, fps, 0)
        assert take.raw.shape == (n30, 2), name


def _robust_std(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def test_student_t_jitter_has_the_robust_std_of_sigma_and_heavy_tails():
    from mocapfilter.models.corruption import jitter_noise

    gen = np.random.default_rng(0)
    noise = jitter_noise(200_000, 120.0, Corruption(jitter_sigma=2.0, tail_df=3.0), gen)
    assert abs(_robust_std(noise) - 2.0) < 0.03
    gauss = np.random.default_rng(1).normal(0, 2.0, 200_000)
    assert np.mean(np.abs(noise) > 8.0) > 10 * np.mean(np.abs(gauss) > 8.0)  # 4 robust std


def test_spikes_hit_their_share_of_frames_with_their_size():
    from mocapfilter.models.corruption import jitter_noise

    corruption = Corruption(jitter_sigma=0.5, spike_prob=0.02, spike_deg=30.0)
    noise = jitter_noise(100_000, 30.0, corruption, np.random.default_rng(2))
    big = np.abs(noise) > 10.0
    assert 0.018 < big.mean() < 0.022
    assert np.abs(noise[big]).min() > 13.0 and np.abs(noise[big]).max() < 32.5


def test_wobble_is_slow_and_has_its_rms_at_any_rate():
    from mocapfilter.models.corruption import jitter_noise

    for fps in (30.0, 120.0):
        rms = []
        for seed in range(40):
            w = jitter_noise(int(60 * fps), fps, Corruption(jitter_sigma=0.0, wobble_deg=2.0),
                             np.random.default_rng(seed))
            rms.append(np.sqrt(np.mean(w ** 2)))
            assert np.abs(np.diff(w)).max() < 2.0 * 2.0 * 2 * np.pi * 1.0 / fps * 1.3  # <= 1 Hz
        assert abs(np.mean(rms) - 2.0) < 0.2


def test_a_changing_level_changes_within_the_take_and_is_reproducible():
    from mocapfilter.models.corruption import jitter_noise

    corruption = Corruption(jitter_sigma=1.0, change_s=2.0, change_ratio=4.0)
    a = jitter_noise(30 * 60, 30.0, corruption, np.random.default_rng(3))
    b = jitter_noise(30 * 60, 30.0, corruption, np.random.default_rng(3))
    assert np.array_equal(a, b)
    levels = [_robust_std(a[s:s + 30]) for s in range(0, len(a), 30)]  # one per second
    assert max(levels) > 3 * min(levels)


def test_noise_kinds_are_validated():
    for bad in (dict(spike_prob=1.5), dict(tail_df=-1.0), dict(wobble_deg=-0.1), dict(change_ratio=0.5)):
        with pytest.raises(ValueError):
            Corruption(**bad)


def test_protocols_take_a_noise_recipe_and_keep_their_own_gaps():
    clean = two_arms(12_000)
    noise = Corruption(jitter_sigma=3.0, tail_df=4.0, spike_prob=0.01, gap_max=100, gap_mean=30)
    plain = protocol_jitter(clean, 120, 5, noise=noise)
    assert not plain.missing.any()  # the recipe's gap fields are not used
    assert abs(_robust_std((plain.raw - plain.clean)[:, 0]) - 3.0) < 0.25
    gaps = protocol_paper_gaps(clean, 120, 5, noise=noise)
    assert 0.6 < gaps.missing.mean() < 0.9
