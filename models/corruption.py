"""Synthetic corruption of clean elbow curves: the training data and benchmark inputs of the cleaners.

Follows Lynch, "Utilizing Neural Networks for the Correction of Motion Capture Data": clean CMU
curves get Gaussian jitter per frame and gaps (each non-gap frame starts one with a fixed chance, the
length an exponential draw with a cap), gaps are linearly interpolated, all at the source rate, and
everything is then decimated to the pipeline's 30 fps (targets too). Pure numpy; every random draw
comes from the ``np.random.Generator`` (or seed) the caller passes, so a seed reproduces a take.

Real sensors are not one Gaussian, so the jitter may also have heavy tails (Student-t), outlier
spikes, a slow wobble, and a level that changes within the take (:class:`Corruption`'s noise
fields); every one of them is defined per frame or in seconds, so it means the same at any source
rate once decimated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from mocapfilter.skeleton.resample import PIPELINE_FPS, resample, resampled_times

# Per-frame jitter (deg) of real Kinect v2 elbow angles at ~30 fps, measured by
# bench/measure_kinect_jitter.py: robust std (1.4826 x MAD) of the residual around a 9-frame
# quadratic Savitzky-Golay smooth, corrected by 1/sqrt(1 - 59/231), median over the 14 file-arm
# curves of ../shared/data/kinect/labanotation (range 0.12-1.03; plain std instead: median 1.75,
# heavy tails). Applied per source frame: decimation keeps white noise's per-frame std.
DEFAULT_JITTER_SIGMA = 0.59

PAPER_FPS = 120.0  # the rate the paper's frame counts (gap lengths, start chance) refer to
Placement = Literal["top", "middle", "bottom"] | None
PLACEMENTS: tuple[Placement, ...] = ("top", "middle", "bottom")
RngLike = np.random.Generator | int | None

MIN_SWING_DEG = 3.0  # a curve whose turning points are less prominent than this has no swing
PROMINENCE_OF_RANGE = 0.25  # turning points must stand out by this share of the 5-95% range
SMOOTH_SECONDS = 0.1  # boxcar used before finding turning points, so mocap wobble is not a swing


@dataclass(frozen=True)
class Corruption:
    """One corruption recipe. Frame counts are source frames (the rate the clean curve comes at)."""

    jitter_sigma: float = DEFAULT_JITTER_SIGMA  # deg, per source frame
    gap_start_prob: float = 0.10  # chance that a non-gap (allowed) frame starts a gap
    gap_mean: float = 0.0  # mean of the exponential length draw (source frames)
    gap_max: int = 0  # cap on a gap's length (source frames); 0 = no gaps
    placement: Placement = None  # where gaps may start: None = anywhere
    region_fraction: float = 0.10  # half-width of a placement region, as a share of the swing period
    # The jitter's shape beyond one Gaussian (all off by default):
    tail_df: float = 0.0  # > 0: Student-t jitter with this many degrees of freedom (heavy tails),
    # scaled so its robust std (1.4826 x MAD) is jitter_sigma, as a Gaussian's is
    spike_prob: float = 0.0  # chance per frame of an outlier spike
    spike_deg: float = 20.0  # a spike's size: uniform in [spike_deg / 2, spike_deg], either sign
    wobble_deg: float = 0.0  # RMS (deg) of a slow wobble: three sinusoids in WOBBLE_HZ
    change_s: float = 0.0  # > 0: the jitter level changes, in segments of mean length change_s (s)
    change_ratio: float = 4.0  # a segment's level: jitter_sigma x a log-uniform factor in [1/r, r]

    def __post_init__(self) -> None:
        if self.jitter_sigma < 0 or self.gap_mean < 0 or self.gap_max < 0:
            raise ValueError(f"negative jitter or gap size in {self}")
        if not 0.0 <= self.gap_start_prob <= 1.0:
            raise ValueError(f"gap_start_prob must be in [0, 1], got {self.gap_start_prob}")
        if self.placement not in (None, *PLACEMENTS):
            raise ValueError(f"placement must be None or one of {PLACEMENTS}, got {self.placement!r}")
        if self.region_fraction <= 0:
            raise ValueError(f"region_fraction must be positive, got {self.region_fraction}")
        if not 0.0 <= self.spike_prob <= 1.0:
            raise ValueError(f"spike_prob must be in [0, 1], got {self.spike_prob}")
        if min(self.tail_df, self.spike_deg, self.wobble_deg, self.change_s) < 0 or self.change_ratio < 1:
            raise ValueError(f"negative noise size, or change_ratio below 1, in {self}")


@dataclass
class CorruptTake:
    """A corrupted take at 30 fps; every array is ``(n, 2)`` for (left, right)."""

    clean: np.ndarray  # the target of the jitter network
    jittered: np.ndarray  # clean + jitter, no gaps: the target of the gap network
    raw: np.ndarray  # jittered with NaN in gaps: what the live daemon sees
    interpolated: np.ndarray  # raw with gaps linearly interpolated (at the source rate)
    missing: np.ndarray  # bool, True where raw is NaN
    fps: float = PIPELINE_FPS


def _rng(rng: RngLike) -> np.random.Generator:
    return np.random.default_rng(rng)  # a Generator passes through unchanged


def source_start_prob(prob_at_120: float, src_fps: float) -> float:
    """The per-frame start chance at ``src_fps`` that gives the same chance per second as at 120."""
    if src_fps == PAPER_FPS:
        return float(prob_at_120)
    return float(1.0 - (1.0 - prob_at_120) ** (PAPER_FPS / src_fps))


def interpolate_gaps(values: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaN, per column; ends held at the nearest valid value.

    A column with no valid sample stays all NaN: there is nothing honest to fill it with.
    """
    x = np.array(values, dtype=float)
    cols = x.reshape(len(x), -1)
    frames = np.arange(len(x))
    for c in range(cols.shape[1]):
        valid = np.isfinite(cols[:, c])
        if valid.any() and not valid.all():
            cols[:, c] = np.interp(frames, frames[valid], cols[valid, c])
    return cols.reshape(x.shape)


def _smooth(curve: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return curve
    padded = np.pad(curve, width // 2, mode="edge")
    return np.convolve(padded, np.ones(width) / width, mode="valid")[: len(curve)]


def _turning_points(y: np.ndarray, delta: float) -> list[int]:
    """Alternating maxima/minima, each confirmed once the curve moves ``delta`` away from it.

    Hysteresis rather than plain local extrema: small wobbles never count, and maxima and minima
    always alternate. Points at the very first or last sample are record edges, not turns: dropped.
    """
    points: list[int] = []
    hi_i = lo_i = 0
    looking: int = 0  # +1: next is a maximum, -1: a minimum, 0: not known yet
    for i, v in enumerate(y):
        if v > y[hi_i]:
            hi_i = i
        if v < y[lo_i]:
            lo_i = i
        if looking >= 0 and v < y[hi_i] - delta:
            points.append(hi_i)
            lo_i, looking = i, -1
        elif looking <= 0 and v > y[lo_i] + delta:
            points.append(lo_i)
            hi_i, looking = i, 1
    return [p for p in points if 0 < p < len(y) - 1]


def swing_events(curve: np.ndarray, fps: float) -> dict[str, np.ndarray] | None:
    """Frames of the swing's maxima ("top"), minima ("bottom"), mid-crossings ("middle").

    Found on a boxcar-smoothed copy with a minimum prominence, so jitter-free but wobbly mocap does
    not invent swings. Also ``"period"`` (a 1-element array, frames: twice the median spacing of
    turning points). None when the curve has fewer than two turning points: it does not swing.
    """
    x = interpolate_gaps(np.asarray(curve, dtype=float))
    if len(x) < 3 or not np.isfinite(x).all():
        return None
    width = max(1, int(round(SMOOTH_SECONDS * fps)))
    y = _smooth(x, width | 1)
    p5, p95 = np.percentile(y, [5, 95])
    delta = max(MIN_SWING_DEG, PROMINENCE_OF_RANGE * (p95 - p5))
    points = _turning_points(y, delta)
    if len(points) < 2:
        return None
    points_arr = np.array(points)
    is_max = np.array([y[p] > y[q] for p, q in zip(points, [*points[1:], points[-2]], strict=True)])
    middle = []
    for a, b in zip(points[:-1], points[1:], strict=True):
        level = 0.5 * (y[a] + y[b])
        seg = y[a : b + 1] - level
        middle.append(a + int(np.argmax(seg * np.sign(seg[0] or 1.0) <= 0)))
    period = 2.0 * float(np.median(np.diff(points_arr)))
    return {"top": points_arr[is_max], "bottom": points_arr[~is_max],
            "middle": np.array(middle, dtype=int), "period": np.array([period])}


def placement_regions(curve: np.ndarray, fps: float, placement: Placement,
                      region_fraction: float = 0.10) -> np.ndarray:
    """Bool mask of the frames where a gap may start for ``placement``.

    Each event (a maximum, minimum or mid-crossing of this curve) opens a window of +-
    ``region_fraction`` x the swing period. All True for None, or when the curve has no swing
    (a held arm has no top or bottom: gaps then go anywhere rather than nowhere).
    """
    n = len(curve)
    events = swing_events(curve, fps) if placement is not None else None
    if events is None:
        return np.ones(n, dtype=bool)
    half = max(1, int(round(region_fraction * events["period"][0])))
    allowed = np.zeros(n, dtype=bool)
    for e in events[placement]:
        allowed[max(0, e - half) : e + half + 1] = True
    return allowed


def draw_gaps(n: int, corruption: Corruption, rng: RngLike,
              allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gap mask ``(n,)`` plus the start frames and lengths of the gaps drawn.

    The paper's rule: each frame not inside a gap (and allowed) starts a gap with probability
    ``gap_start_prob``; the length is ceil(Exponential(gap_mean)), at least 1, at most ``gap_max``;
    the frame right after a gap may start the next. Drawn as geometric waits over the allowed
    frames, which is the same Bernoulli process without a Python loop over every frame.
    """
    gen = _rng(rng)
    mask = np.zeros(n, dtype=bool)
    starts: list[int] = []
    lengths: list[int] = []
    p, cap = corruption.gap_start_prob, int(corruption.gap_max)
    if n == 0 or p <= 0 or cap <= 0:
        return mask, np.array(starts, dtype=int), np.array(lengths, dtype=int)
    candidates = np.flatnonzero(allowed) if allowed is not None else np.arange(n)
    pos = 0
    while True:
        j = int(np.searchsorted(candidates, pos)) + int(gen.geometric(p)) - 1
        if j >= len(candidates):
            break
        start = int(candidates[j])
        length = int(np.clip(np.ceil(gen.exponential(corruption.gap_mean)), 1, cap))
        mask[start : start + length] = True
        starts.append(start)
        lengths.append(length)
        pos = start + length
    return mask, np.array(starts, dtype=int), np.array(lengths, dtype=int)


def _check_clean(clean: np.ndarray) -> np.ndarray:
    x = np.asarray(clean, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"clean must be (n, 2) degrees for (left, right), got shape {x.shape}")
    return x


def _assemble(clean: np.ndarray, jittered: np.ndarray, gaps: np.ndarray,
              src_fps: float) -> CorruptTake:
    """Source-rate clean, jittered and gap mask -> the 30-fps take (interpolation before decimation)."""
    raw = np.where(gaps, np.nan, jittered)
    interpolated = interpolate_gaps(raw)
    raw30 = resample(raw, src_fps)
    return CorruptTake(clean=resample(clean, src_fps), jittered=resample(jittered, src_fps),
                       raw=raw30, interpolated=resample(interpolated, src_fps),
                       missing=np.isnan(raw30))


def _jitter(clean: np.ndarray, sigma: float, gen: np.random.Generator) -> np.ndarray:
    return clean + gen.normal(0.0, sigma, clean.shape) if sigma > 0 else clean.copy()


WOBBLE_HZ = (0.2, 1.0)  # a wobble's frequencies: slower than jitter, as fast as slow arm motion


def student_t_mad(df: float) -> float:
    """The median of |T| for Student's t with ``df`` degrees of freedom (its 75 % quantile).

    Found by bisection on the CDF, the density integrated on a fine grid (numpy only, no scipy;
    deterministic), so Student-t jitter can be scaled to the same robust std as a Gaussian's.
    """
    if df <= 0:
        raise ValueError(f"degrees of freedom must be positive, got {df}")
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)

    def cdf_above_half(t: float) -> float:  # P(0 < T < t)
        grid = np.linspace(0.0, t, 4001)
        pdf = np.exp(log_c - (df + 1) / 2 * np.log1p(grid * grid / df))
        return float(np.sum((pdf[1:] + pdf[:-1]) * np.diff(grid)) / 2)

    lo, hi = 0.0, 10.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf_above_half(mid) < 0.25 else (lo, mid)
    return 0.5 * (lo + hi)


def _levels(n: int, fps: float, corruption: Corruption, gen: np.random.Generator) -> np.ndarray:
    """Per-frame jitter level ``(n,)``: jitter_sigma, or piecewise constant when it changes."""
    sigma = corruption.jitter_sigma
    if corruption.change_s <= 0 or n == 0:
        return np.full(n, sigma)
    out = np.empty(n)
    start, span = 0, math.log(corruption.change_ratio)
    while start < n:
        length = max(1, int(round(gen.exponential(corruption.change_s) * fps)))
        out[start:start + length] = sigma * math.exp(gen.uniform(-span, span))
        start += length
    return out


def jitter_noise(n: int, fps: float, corruption: Corruption, gen: np.random.Generator) -> np.ndarray:
    """The additive noise ``(n,)`` of one elbow at ``fps``: Gaussian or Student-t jitter at its
    (possibly changing) level, plus spikes and a slow wobble, as ``corruption`` asks."""
    levels = _levels(n, fps, corruption, gen)
    if corruption.tail_df > 0:
        base = gen.standard_t(corruption.tail_df, n) / (student_t_mad(corruption.tail_df) * 1.4826)
    else:
        base = gen.standard_normal(n)
    noise = levels * base
    if corruption.spike_prob > 0:
        hit = gen.random(n) < corruption.spike_prob
        size = gen.uniform(corruption.spike_deg / 2, corruption.spike_deg, n)
        noise += np.where(hit, size * gen.choice((-1.0, 1.0), n), 0.0)
    if corruption.wobble_deg > 0:
        t = np.arange(n) / fps
        freq = gen.uniform(*WOBBLE_HZ, 3)
        phase = gen.uniform(0.0, 2 * math.pi, 3)
        wave = np.sin(2 * math.pi * freq[:, None] * t + phase[:, None]).sum(0)
        noise += corruption.wobble_deg * wave / math.sqrt(1.5)  # three unit sines: RMS sqrt(3/2)
    return noise


def _plain_gaussian(corruption: Corruption) -> bool:
    return not (corruption.tail_df or corruption.spike_prob or corruption.wobble_deg
                or corruption.change_s)


def noisy(clean: np.ndarray, src_fps: float, corruption: Corruption,
          gen: np.random.Generator) -> np.ndarray:
    """``clean`` ``(n, 2)`` plus each elbow's own jitter (the draws of plain Gaussian jitter are
    the same as before the other noise kinds existed, so old seeds give old takes)."""
    if _plain_gaussian(corruption):
        return _jitter(clean, corruption.jitter_sigma, gen)
    return clean + np.stack([jitter_noise(len(clean), src_fps, corruption, gen)
                             for _ in range(clean.shape[1])], axis=1)


def corrupt(clean: np.ndarray, src_fps: float, corruption: Corruption,
            rng: RngLike = None) -> CorruptTake:
    """Corrupt a clean ``(n, 2)`` curve at ``src_fps``: jitter, gaps, interpolation, then 30 fps.

    Each elbow gets its own jitter and its own gaps (placed on its own swing).
    """
    x = _check_clean(clean)
    gen = _rng(rng)
    jittered = noisy(x, src_fps, corruption, gen)
    gaps = np.zeros(x.shape, dtype=bool)
    for c in range(2):
        allowed = None
        if corruption.placement is not None and corruption.gap_max > 0:
            allowed = placement_regions(x[:, c], src_fps, corruption.placement,
                                        corruption.region_fraction)
        gaps[:, c] = draw_gaps(len(x), corruption, gen, allowed)[0]
    return _assemble(x, jittered, gaps, src_fps)


# The augmentation grid (documented, tested): 6 jitter multipliers x 3 placements; within placement
# k the i-th multiplier gets gap maximum GAP_MAXIMA[(i + 2k) % 6], so each multiplier meets three
# different maxima and each maximum three multipliers (18 distinct pairs, jitter and gap size not
# tied together). gap_mean = gap_max / 3, so the cap trims only the exponential's last ~5%.
JITTER_MULTIPLIERS = (0.5, 0.8, 1.1, 1.4, 1.7, 2.0)
GAP_MAXIMA = (0, 20, 40, 60, 80, 100)  # frames at 120 fps
GAP_MEAN_OF_MAX = 1.0 / 3.0


def paper_augmentations(base_sigma: float = DEFAULT_JITTER_SIGMA,
                        src_fps: float = PAPER_FPS) -> list[Corruption]:
    """The 18 corruptions per clean cycle (see the grid above).

    Gap sizes and the start chance are the paper's, given at 120 fps; for another ``src_fps`` they
    are rescaled so gaps last, and start, the same in seconds.
    """
    scale = src_fps / PAPER_FPS
    prob = source_start_prob(0.10, src_fps)
    out = []
    for k, placement in enumerate(PLACEMENTS):
        for i, mult in enumerate(JITTER_MULTIPLIERS):
            gap_max = int(round(GAP_MAXIMA[(i + 2 * k) % len(GAP_MAXIMA)] * scale))
            out.append(Corruption(jitter_sigma=base_sigma * mult, gap_start_prob=prob,
                                  gap_mean=gap_max * GAP_MEAN_OF_MAX, gap_max=gap_max,
                                  placement=placement))
    return out


# Benchmark protocols: (clean (n, 2), src_fps, rng, sigma, noise) -> CorruptTake. ``noise``, when
# given, is the jitter recipe (its noise fields and jitter_sigma; its gap fields are ignored) in
# place of plain Gaussian jitter of ``sigma``.
Protocol = Callable[..., CorruptTake]


def _noise(sigma: float, noise: Corruption | None) -> Corruption:
    """The jitter recipe of a protocol, without gaps."""
    if noise is None:
        return Corruption(jitter_sigma=sigma)
    return replace(noise, gap_start_prob=0.10, gap_mean=0.0, gap_max=0, placement=None)


def protocol_jitter(clean: np.ndarray, src_fps: float, rng: RngLike = None,
                    sigma: float = DEFAULT_JITTER_SIGMA, noise: Corruption | None = None
                    ) -> CorruptTake:
    """Protocol 1: jitter only, no gaps (what the jitter network alone must clean)."""
    return corrupt(clean, src_fps, _noise(sigma, noise), rng)


def protocol_paper_gaps(clean: np.ndarray, src_fps: float, rng: RngLike = None,
                        sigma: float = DEFAULT_JITTER_SIGMA, noise: Corruption | None = None
                        ) -> CorruptTake:
    """Protocol 2: the paper's gaps anywhere (max 100, mean 100/3 frames at 120 fps) plus jitter.

    Lengths and the start chance are rescaled to ``src_fps`` so that, in seconds, a 60-fps take is
    corrupted like a 120-fps one. At 120 fps about 78% of frames end up missing: that is the rule.
    """
    scale = src_fps / PAPER_FPS
    gap_max = int(round(100 * scale))
    corruption = replace(_noise(sigma, noise), gap_start_prob=source_start_prob(0.10, src_fps),
                         gap_mean=100.0 / 3.0 * scale, gap_max=gap_max)
    return corrupt(clean, src_fps, corruption, rng)


OCCLUSION_FRAMES_30 = (15, 36)  # 0.5-1.2 s at 30 fps, inclusive


def protocol_occlusion(clean: np.ndarray, src_fps: float, rng: RngLike = None,
                       sigma: float = DEFAULT_JITTER_SIGMA, noise: Corruption | None = None
                       ) -> CorruptTake:
    """Protocol 3: one random arm hidden for one 0.5-1.2 s stretch (as behind the body); jitter on both.

    The stretch is drawn in 30-fps frames and mapped to source frames, so at integer rate ratios the
    30-fps take has exactly that many missing samples; it sits inside the take (valid frames on both
    sides) whenever the take is long enough.
    """
    x = _check_clean(clean)
    gen = _rng(rng)
    jittered = noisy(x, src_fps, _noise(sigma, noise), gen)
    n30 = len(resampled_times(len(x), src_fps))
    arm = int(gen.integers(2))
    k = int(gen.integers(OCCLUSION_FRAMES_30[0], OCCLUSION_FRAMES_30[1] + 1))
    if n30 >= k + 2:
        s30 = int(gen.integers(1, n30 - k))  # 1 .. n30-k-1: a valid sample on both sides
    else:
        k, s30 = min(k, n30), 0
    ratio = src_fps / PIPELINE_FPS
    start, end = (int(np.ceil(f * ratio - 1e-9)) for f in (s30, s30 + k))
    gaps = np.zeros(x.shape, dtype=bool)
    gaps[start:end, arm] = True
    return _assemble(x, jittered, gaps, src_fps)


def protocol_arm_missing(clean: np.ndarray, src_fps: float, rng: RngLike = None,
                         sigma: float = DEFAULT_JITTER_SIGMA, noise: Corruption | None = None
                         ) -> CorruptTake:
    """Protocol 4: one random arm never seen (out of frame for the whole take); jitter on the other."""
    x = _check_clean(clean)
    gen = _rng(rng)
    jittered = noisy(x, src_fps, _noise(sigma, noise), gen)
    gaps = np.zeros(x.shape, dtype=bool)
    gaps[:, int(gen.integers(2))] = True
    return _assemble(x, jittered, gaps, src_fps)


PROTOCOLS: dict[str, Protocol] = {
    "jitter": protocol_jitter,
    "paper_gaps": protocol_paper_gaps,
    "occlusion": protocol_occlusion,
    "arm_missing": protocol_arm_missing,
}
