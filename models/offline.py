"""The whole-take offline cleaner for recorded files: classical whole-take estimates and one ONNX
network that sees the take in both directions.

A recorded take has its whole future, so every gap is filled from both of its ends, with seconds
of context, the same phase of the neighbouring cycles of a periodic motion (walking) and the other
arm. :func:`features` computes, in numpy, the base curve of each arm: outliers dropped, the seen
samples smoothed by a noise-adaptive bank of fitted linear smoothers (the robust local noise level
picks the filter), the gaps bridged by the live cleaner's curved bridges with the whole take as
lookahead, and in the long gaps of a periodic motion the average of that and template fills (the
best-matching stretch of the same arm one cycle away, of the other arm at any lag, the other arm
half a cycle away); then a non-causal dilated convolutional network (``offline.onnx``) corrects
the base where a sample is missing and no template exists. What the whole take decides (the
outliers, the noise levels' blocks, each arm's cycle, the bridges' damping) is measured once
(:func:`survey`); then the features and the network run on chunks of CHUNK frames, each from the
frames it depends on (:meth:`TakeSurvey.span`), so memory stays flat in the take's length and the
output is the whole take's, bit for bit, for any chunk size (tested). The fitted parts travel in
the ONNX file's metadata (:class:`Fitted`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnxruntime as ort
from numpy.lib.stride_tricks import sliding_window_view

from mocapfilter.models.inference import (
    DEFAULT_MODEL,
    FLEXION_RANGE,
    CleaningModel,
    ModelError,
    _session,
    infinite_missing,
    load_model,
    one_blas_thread,
)
from mocapfilter.models.windows import BRIDGE_BINS, bridge_gaps

OFFLINE_MODEL = "offline"
ONNX_FILE = "offline.onnx"
LEVEL_CENTER = 40.0  # deg: an elbow value enters as (x - LEVEL_CENTER) / LEVEL_SCALE
LEVEL_SCALE = 40.0
DIFF_SCALE = 20.0  # deg: a candidate enters as its difference from the interpolation / DIFF_SCALE
DIST_CAP = 60  # frames: the distance to the nearest seen sample enters as min(d, cap) / cap
NOISE_BLOCK = 32  # frames: the noise level is a median per block of this many frames ...
NOISE_SPAN = 3  # ... over this many blocks around it (about 3 s at 30 fps)
NOISE_FLOOR = 0.05  # deg: the smallest noise level (enters as log)
NOISE_DEFAULT = 1.0  # deg: the level of an arm with too few seen samples to measure one
MIN_RESIDUALS = 8  # second differences a block needs for its own noise level
TEMPLATE_MIN_GAP = 6  # frames: gaps at least this long get template fills
TEMPLATE_CONTEXT = 12  # frames each side of a gap that a template is matched on
TEMPLATE_MAX_LAG = 60  # frames (2 s at 30 fps): the farthest a template may come from
TEMPLATE_MIN_SOURCE = 0.5  # share of a template's stretch that must be seen samples
TEMPLATE_SOFTNESS = 0.5  # deg: lags whose fit is within about this of the best one share the fill
PERIOD_RANGE = (20, 60)  # frames: the cycle lengths looked for (0.67-2 s at 30 fps)
SPIKE_HALF = 3  # samples each side of the running median a spike is measured against
SPIKE_LEVELS = 6.0  # a seen sample this many noise levels off that median is an outlier ...
SPIKE_MIN_DEG = 5.0  # ... and at least this far off
EDGE_REACH = 30  # frames (1 s): the farthest beyond an arm's first or last seen sample that the
# held value is an estimate; farther it was worse than the arm's mean over the take on the CMU
# takes (46.0 against 43.3 deg RMSE at 31-60 frames, 24.5 against 28.7 at 16-30), so with no
# template there the output stays missing
PERIODIC_MIN = 0.4  # how periodic (cycle_length) an arm must be for its templates to be offered
PERIODIC_SEEN = 0.5  # ... and the share of its samples that must be seen: measured on the paper's
# sparse gaps (78 % missing), the periodicity is noise and its templates are worse than the bridge
ROW_BLOCK = 65536  # rows of a sliding-window view materialised at once (bounded memory)
RESIDUAL_CAP = 20.0  # noise levels: a raw sample's residual from the base enters clipped to this
SMOOTHER_HALF = 16  # taps each side of a smoother of the bank
SMOOTHER_SIGMAS = tuple(round(0.25 * 2 ** (k / 2), 3) for k in range(11))  # deg, 0.25-8: the jitter
# levels the bank of smoothers is fitted for
BRIDGE_NOISE_BINS = (0.5, 1.0, 2.0, 4.0)  # deg: upper edges of the noise-level bins of the
# bridges' damping (one more bin above): noisier end slopes deserve less trust
# The input rows of one arm (the right arm's follow the left's; a row of ones comes last):
ROW_BASE, ROW_MISSING, ROW_DISTANCE, ROW_LEVEL, ROW_RESIDUAL = 0, 1, 2, 3, 4
ROW_SAME, ROW_SAME_FIT, ROW_OTHER, ROW_OTHER_FIT, ROW_HALF, ROW_PERIODIC = 5, 6, 7, 8, 9, 10
CANDIDATES = ((ROW_SAME, ROW_SAME_FIT), (ROW_OTHER, ROW_OTHER_FIT), (ROW_HALF, ROW_PERIODIC))
# ... the candidate fills of a missing sample: (its difference from the base, > 0 where it exists)
ROW_OPEN = 11  # 1 where the network's correction applies: a missing sample with no candidate
CHANNELS_PER_ARM = 12
CHANNELS = 2 * CHANNELS_PER_ARM + 1
CHUNK = 8192  # frames per chunk of features and network call (plus margins): onnxruntime
# kept 12 MB for one of 8,192 (+ margins), 20 MB for one of 16,384, as fast (measured)
HALF_CYCLE_MAX = PERIOD_RANGE[1] // 2  # frames: the farthest half_cycle_copy() reads
SEEN_BLEND = 0.5  # a seen sample's output: up to this share of the live model's despiked Kalman
# estimate, the rest the bank's smooth (measured on the CMU walks, shipped models: 0.951-0.994x
# the live model's RMSE on every jitter-only condition, against 0.93-1.13x with the smooth alone
# and 0.99-1.01x with the Kalman estimate alone; 0.35 and 0.65 did worse on one side or the other)
BLEND_LEVELS = (0.5, 1.0)  # deg: the share rises from 0 at the first jitter level to SEEN_BLEND at
# the second: a clean take (its own motion reads 0.06-0.26 deg) mostly keeps the smooth: clean
# 120-fps takes change by 0.099 deg RMS (the smooth alone 0.095, the full share everywhere 0.105;
# goal < 0.1)
CYCLE_WEIGHT = 0.8  # a missing sample of a periodic arm: this share from its own cleaned seen
# samples CYCLE_REACH cycles either way, the rest the fill (picked on the other walking subject's
# takes under each fold's model, 0.6-0.9 with CYCLE_NEAR 4-10: docs/offline_model.md, "Whole
# cycles away")
CYCLE_SPREAD = 3.0  # frames: the seen samples within this distance of a point whole (fractional)
# cycles away count, weighing less farther off (a triangle): 0.982-0.989x the RMSE of the one
# sample a whole number of frames away on the gap rows (1, 1.5, 2, 4 and 6 frames measured)
CYCLE_NEAR = 8  # frames: nearer a seen sample the share falls (to an eighth next to one),
# where the fill between its neighbours knows better (a Kinect v2 take's lone dropouts)
CYCLE_REACH = 2  # cycles each way (3 and 4 gave the same on the CMU walks: a take has few more)
GAP_CONTEXT = TEMPLATE_CONTEXT + TEMPLATE_MAX_LAG + 1  # frames around a gap its fills read (the
# bridge's end slopes and the smoothers' taps there reach less: BRIDGE_SLOPE + SMOOTHER_HALF + 1)


# ---------------------------------------------------------------- classical parts (pure numpy)

def interpolate(col: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Straight lines across gaps, the nearest seen value held at the ends; NaN if none is seen."""
    return interpolate_span(col, seen, 0, len(col))


def interpolate_span(col: np.ndarray, seen: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """``interpolate(col, seen)[lo:hi]`` from the seen samples in ``lo:hi`` and the nearest one
    on each side of it (the ends of a gap the span cuts): the same values, bit for bit (np.interp
    is pointwise), without the whole take's curve."""
    inside = lo + np.flatnonzero(seen[lo:hi])
    before, after = _last_seen(seen, lo), _next_seen(seen, hi)
    points = np.concatenate([[before] if before >= 0 else [], inside,
                             [after] if after < len(seen) else []]).astype(np.int64)
    if not len(points):
        return np.full(hi - lo, np.nan)
    return np.interp(np.arange(lo, hi), points, col[points])


def _last_seen(seen: np.ndarray, t: int) -> int:
    """The last seen frame before ``t`` (-1: none), looked for in growing windows."""
    width = 1024
    while True:
        a = max(0, t - width)
        hit = np.flatnonzero(seen[a:t])
        if len(hit):
            return a + int(hit[-1])
        if a == 0:
            return -1
        width *= 4


def _next_seen(seen: np.ndarray, t: int) -> int:
    """The first seen frame at or after ``t`` (len(seen): none), looked for in growing windows."""
    n, width = len(seen), 1024
    while True:
        b = min(n, t + width)
        hit = np.flatnonzero(seen[t:b])
        if len(hit):
            return t + int(hit[0])
        if b == n:
            return n
        width *= 4


def outliers(col: np.ndarray, seen: np.ndarray, level: np.ndarray) -> np.ndarray:
    """The seen samples that lie more than max(SPIKE_LEVELS x the noise level, SPIKE_MIN_DEG) off
    the median of the seen samples within SPIKE_HALF frames (itself included), and off each seen
    neighbour by more than half that, on the same side of both: spikes, and the far tail of
    heavy-tailed jitter. A smoother would spread them over its window; treated as missing they
    are filled from their neighbours instead.

    The neighbour test keeps fast real motion. Off the median alone, clean everyday takes (CMU
    79) lost samples of fast motion (2.6 % of those of the five most changed takes), their peaks
    cut by up to 25 deg: the clean non-walking takes changed by 0.416 deg RMS, 0.123 with the
    test, 0.090 with no outlier step. Spikes and t3 tails went as before (07's walks, jitter 1
    deg with 2 % spikes of 20 deg: 0.714 -> 0.711 deg RMSE; t3: 0.835 -> 0.831). A spike two
    samples wide is kept (smoothed)."""
    n, h = len(col), SPIKE_HALF
    padded = np.concatenate([np.full(h, np.nan), np.where(seen, col, np.nan), np.full(h, np.nan)])
    windows = sliding_window_view(padded, 2 * h + 1)
    median = np.full(n, np.nan)
    ok = seen & (np.isfinite(windows).sum(axis=1) >= 5)
    if ok.any():
        median[ok] = _nanmedian_rows(windows, ok)
    limit = np.maximum(SPIKE_LEVELS * level, SPIKE_MIN_DEG)
    values = np.where(seen, col, np.nan)
    before = np.concatenate([[np.nan], col[1:] - values[:-1]])  # NaN: no seen neighbour
    after = np.concatenate([col[:-1] - values[1:], [np.nan]])
    with np.errstate(invalid="ignore"):
        apart = ((np.isnan(before) | (np.abs(before) > limit / 2))
                 & (np.isnan(after) | (np.abs(after) > limit / 2))
                 & (np.isnan(before) | np.isnan(after) | (np.sign(before) == np.sign(after))))
    return ok & (np.abs(col - median) > limit) & apart


def _nanmedian_rows(windows: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``np.nanmedian(windows[rows], axis=1)`` a block of rows at a time: the fancy index copies
    the rows of a sliding-window view and nanmedian copies them again (a 1M-frame take: 270 MB
    at once for the outlier medians), the same values in bounded memory."""
    picked = np.flatnonzero(rows)
    out = np.empty(len(picked))
    step = max(1, ROW_BLOCK * 8 // windows.shape[1])  # about 4 MB of window rows at a time
    for a in range(0, len(picked), step):
        out[a:a + step] = np.nanmedian(windows[picked[a:a + step]], axis=1)
    return out


def seen_distance(seen: np.ndarray) -> np.ndarray:
    """Frames from each frame to the nearest seen sample (0 where seen; len + 1 if none)."""
    n = len(seen)
    idx = np.arange(n)
    prev = np.maximum.accumulate(np.where(seen, idx, -n - 1))
    nxt = np.minimum.accumulate(np.where(seen, idx, 2 * n + 1)[::-1])[::-1]
    return np.minimum(idx - prev, nxt - idx)


def noise_level(col: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """A robust local jitter level (deg) per frame: 1.4826 x the median of the seen samples'
    residuals from their neighbours over NOISE_SPAN blocks of NOISE_BLOCK frames, between block
    centres linearly interpolated (:func:`noise_blocks`, :func:`level_at`)."""
    return level_at(noise_blocks(col, seen), np.arange(len(col)))


def noise_blocks(col: np.ndarray, seen: np.ndarray, chunk: int = CHUNK
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """The centres (frames) and levels (deg) of the blocks with enough residuals
    (:func:`residuals`) for a level of their own, None if no block has (the level is
    NOISE_DEFAULT). Blocks sit at absolute frame numbers, so the level is a function of the take
    alone; they are few (one per NOISE_BLOCK frames), so a chunk reads its frames' levels from
    the whole take's blocks. Made about ``chunk`` frames at a time (the same values)."""
    n = len(col)
    total = -(-n // NOISE_BLOCK)
    half, step = NOISE_SPAN // 2, max(1, chunk // NOISE_BLOCK)
    centres, levels = [], []
    for j0 in range(0, total, step):
        j1 = min(total, j0 + step)
        fa, fb = (j0 - half) * NOISE_BLOCK, (j1 + half) * NOISE_BLOCK  # the residuals they read
        lo, hi = max(0, fa - 2), min(n, fb + 2)  # ... and the samples those read
        padded = np.full(fb - fa, np.nan)
        padded[max(fa, 0) - fa:min(fb, n) - fa] = residuals(col[lo:hi], seen[lo:hi])[
            max(fa, 0) - lo:min(fb, n) - lo]
        windows = sliding_window_view(padded, NOISE_SPAN * NOISE_BLOCK)[::NOISE_BLOCK][:j1 - j0]
        enough = np.isfinite(windows).sum(axis=1) >= MIN_RESIDUALS
        centres.append((j0 + np.flatnonzero(enough)) * NOISE_BLOCK + (NOISE_BLOCK - 1) / 2)
        levels.append(_nanmedian_rows(windows, enough) * 1.4826)
    if not sum(len(c) for c in centres):
        return None
    return np.concatenate(centres), np.concatenate(levels)


def residuals(col: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Each seen sample minus the cubic through its two neighbours each side (/ sqrt(70/36), its
    std for white noise of std 1), where those are seen, else minus the mean of its two
    neighbours (/ sqrt(1.5)); NaN where those are not seen. The cubic lets less of the motion
    through (measured on the CMU walks: 0.19 deg on a clean take against 0.37)."""
    n = len(col)
    d2 = np.full(n, np.nan)
    if n >= 3:
        ok = seen[:-2] & seen[1:-1] & seen[2:]
        d2[1:-1] = np.where(ok, np.abs(col[1:-1] - 0.5 * (col[:-2] + col[2:])) / np.sqrt(1.5), np.nan)
    if n >= 5:
        ok = seen[:-4] & seen[1:-3] & seen[2:-2] & seen[3:-1] & seen[4:]
        cubic = (4.0 * (col[1:-3] + col[3:-1]) - col[:-4] - col[4:]) / 6.0
        d4 = np.abs(col[2:-2] - cubic) / np.sqrt(70.0 / 36.0)
        d2[2:-2] = np.where(ok, d4, d2[2:-2])
    return d2


def level_at(blocks: tuple[np.ndarray, np.ndarray] | None, frames: np.ndarray) -> np.ndarray:
    """The noise level (deg) at ``frames`` from :func:`noise_blocks`' blocks, pointwise."""
    if blocks is None:
        return np.full(len(frames), NOISE_DEFAULT)
    return np.maximum(np.interp(frames, *blocks), NOISE_FLOOR)


def gap_length(seen: np.ndarray) -> np.ndarray:
    """The length of the run of missing samples each frame is in (0 where seen)."""
    n = len(seen)
    idx = np.arange(n)
    prev = np.maximum.accumulate(np.where(seen, idx, -1))
    nxt = np.minimum.accumulate(np.where(seen, idx, n)[::-1])[::-1]
    return np.where(seen, 0, nxt - prev - 1)


def _runs(missing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) of every run of missing samples."""
    edges = np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def template_fill(target: np.ndarray, seen: np.ndarray, source: np.ndarray, source_seen: np.ndarray,
                  lags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill every gap of ``target`` at least TEMPLATE_MIN_GAP long from a lagged copy of ``source``.

    For each lag L, ``source(t - L)`` plus an offset and a slope is fitted by least squares to the
    seen samples of ``target`` within TEMPLATE_CONTEXT frames of the gap (offset only when they lie
    on one side); a lag counts when at least TEMPLATE_MIN_SOURCE of the source stretch (gap and
    context) is seen. The fill is the average of the fitted copies weighted by
    exp(-(r / (r_best + TEMPLATE_SOFTNESS))^2) for fit residual r (RMS, deg). Returns the fill (NaN
    outside filled gaps) and the best residual there (NaN elsewhere). ``target`` and ``source`` are
    interpolated curves (finite everywhere).
    """
    n = len(target)
    fill, resid = np.full(n, np.nan), np.full(n, np.nan)
    starts, ends = _runs(~seen)
    long = (ends - starts) >= TEMPLATE_MIN_GAP
    starts, ends = starts[long], ends[long]
    if not len(starts) or not len(lags):
        return fill, resid
    k = TEMPLATE_CONTEXT
    side = np.concatenate([np.arange(-k, 0), np.arange(k)])  # before s, then from e on
    lags = np.asarray(lags)
    for a in range(0, len(starts), 256):  # gaps in batches: bounded memory
        s, e = starts[a:a + 256, None], ends[a:a + 256, None]
        ctx = np.where(side < 0, s + side, e + side)  # (G, 2k)
        inside = (ctx >= 0) & (ctx < n)
        ctx_c = np.clip(ctx, 0, n - 1)
        w_ctx = inside & seen[ctx_c]
        half = 0.5 * (e - s + k)
        tau = (ctx - 0.5 * (s + e - 1)) / half  # positions scaled to about [-1, 1]
        src = ctx_c[:, None, :] - lags[None, :, None]  # (G, L, 2k)
        src_in = (src >= 0) & (src < n)
        src_c = np.clip(src, 0, n - 1)
        w = w_ctx[:, None, :] & src_in & source_seen[src_c]
        d = target[ctx_c][:, None, :] - source[src_c]
        wf = w.astype(np.float64)
        s0, s1, s2 = wf.sum(-1), (wf * tau[:, None]).sum(-1), (wf * tau[:, None] ** 2).sum(-1)
        t0, t1 = (wf * d).sum(-1), (wf * d * tau[:, None]).sum(-1)
        before = (w & (side < 0)).sum(-1)  # (G, L): fitted samples before the gap, after it
        after = (w & (side >= 0)).sum(-1)
        sloped = (before >= 2) & (after >= 2)  # a slope only where the fit spans the gap
        det = np.where(sloped, s0 * s2 - s1 * s1, 1.0)
        safe0 = np.maximum(s0, 1e-12)
        alpha = np.where(sloped, (s2 * t0 - s1 * t1) / det, t0 / safe0)
        beta = np.where(sloped, (s0 * t1 - s1 * t0) / det, 0.0)
        r = np.sqrt(np.maximum((wf * (d - alpha[..., None] - beta[..., None] * tau[:, None]) ** 2)
                               .sum(-1) / safe0, 0.0))
        # the source stretch over the gap must lie inside the take and be mostly seen, and the
        # fit must use both sides of the gap wherever the gap has seen samples on both sides
        length = int((e - s).max())
        g_pos = s + np.arange(length)[None, :]  # (G, lmax)
        in_gap = g_pos < e
        g_src = g_pos[:, None, :] - lags[None, :, None]
        g_in = (g_src >= 0) & (g_src < n)
        g_c = np.clip(g_src, 0, n - 1)
        covered = (g_in & source_seen[g_c] & in_gap[:, None, :]).sum(-1)
        two_sided = (w_ctx & (side < 0)).any(-1) & (w_ctx & (side >= 0)).any(-1)
        usable = (s0 >= 3) & (covered >= TEMPLATE_MIN_SOURCE * (e - s)) \
            & (g_in | ~in_gap[:, None, :]).all(-1) & (sloped | ~two_sided[:, None])
        r = np.where(usable, r, np.inf)
        best = r.min(axis=1)  # (G,)
        ok = np.isfinite(best)
        spread = np.where(ok, best, 0.0)[:, None] + TEMPLATE_SOFTNESS
        weight = np.where(usable, np.exp(-(np.where(usable, r, 0.0) / spread) ** 2), 0.0)
        weight /= np.maximum(weight.sum(axis=1, keepdims=True), 1e-300)
        g_tau = (g_pos - 0.5 * (s + e - 1)) / half
        copies = source[g_c] + alpha[..., None] + beta[..., None] * g_tau[:, None, :]
        value = (weight[..., None] * copies).sum(axis=1)  # (G, lmax)
        for j in np.flatnonzero(ok):
            lo, hi = int(s[j, 0]), int(e[j, 0])
            fill[lo:hi] = value[j, :hi - lo]
            resid[lo:hi] = best[j]
    return fill, resid


def cycle_length(col: np.ndarray, seen: np.ndarray) -> tuple[int, float]:
    """The cycle length (frames, within PERIOD_RANGE) of a periodic curve and how periodic it is,
    0..1, from the seen samples; (0, 0.0) when it is not periodic at all.

    From the normalised autocorrelation r: the lag L that maximises (r(L) - min r(1..L)) / 2, the
    rise back after a dip. A sine scores 1; a slow drift, whose autocorrelation only falls,
    scores 0 however high r stays (r alone called most everyday motion periodic: measured)."""
    return _cycle(col, seen)[:2]


def _cycle(col: np.ndarray, seen: np.ndarray) -> tuple[int, float, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cycle_length`, and what it read: the centred series and the sums of products and
    the pair counts at lags 0 .. PERIOD_RANGE[1] (:func:`_lag_sums`; empty when it stopped
    early), which :func:`cycle_period` refines the lag from."""
    lo, hi = PERIOD_RANGE
    none = np.zeros(0)
    if seen.sum() < 2 * lo:
        return 0, 0.0, none, none, none
    x = col - col[seen].mean()
    x[~seen] = 0.0
    # The sums over lags 0..hi directly: an FFT of the whole take held ~100 bytes per frame at
    # once (1M frames: 100 MB); hi + 1 products need nothing beyond x (8 bytes per frame) and
    # the mask, whose products are counts (exact in float64 in any order). einsum, not a BLAS
    # dot: OpenBLAS's threads made those 30x slower on a busy machine (0.24 s against 0.008 s
    # for 60 lags of 300k frames; einsum 0.017 s).
    xx, mm = (np.array(v, dtype=np.float64) for v in zip(*(_lag_sums(x, seen, lag)
                                                            for lag in range(hi + 1)), strict=True))
    energy = xx[0] / max(mm[0], 1.0)
    if energy <= 1e-9:
        return 0, 0.0, x, xx, mm
    pairs = mm[1:]
    corr = np.where(pairs >= lo, xx[1:] / np.maximum(pairs, 1.0) / energy, np.nan)  # lags 1..hi
    if not np.isfinite(corr[lo - 1:]).any():
        return 0, 0.0, x, xx, mm
    dip = np.fmin.accumulate(np.where(np.isfinite(corr), corr, np.inf))
    score = np.where(np.isfinite(corr), (corr - dip) / 2, -1.0)[lo - 1:]
    best = int(np.argmax(score))
    strength = float(np.clip(score[best], 0.0, 1.0))
    return ((lo + best, strength) if strength > 0 else (0, 0.0)) + (x, xx, mm)


def _lag_sums(x: np.ndarray, seen: np.ndarray, lag: int) -> tuple[float, int]:
    """The sum of products of the centred series ``x`` with itself ``lag`` frames on, and the
    number of seen pairs in it (lags beyond the take sum nothing)."""
    n = len(x)
    return (float(np.einsum("i,i->", x[:max(n - lag, 0)], x[lag:])),
            int(np.count_nonzero(seen[:max(n - lag, 0)] & seen[lag:])))


def half_cycle_copy(col: np.ndarray, period: int) -> np.ndarray:
    """``col`` half a cycle earlier and later, averaged (one side at the take's ends): in walking
    the other arm swings in antiphase, so this is the shape an unseen arm most likely had."""
    n = len(col)
    h = max(1, period // 2)
    idx = np.arange(n)
    before, after = idx - h, idx + h
    has_b, has_a = before >= 0, after < n
    vb, va = col[np.clip(before, 0, n - 1)], col[np.clip(after, 0, n - 1)]
    both = 0.5 * (vb + va)
    return np.where(has_b & has_a, both, np.where(has_b, vb, np.where(has_a, va, col)))


SAME_LAGS = np.array([lag for lag in range(-TEMPLATE_MAX_LAG, TEMPLATE_MAX_LAG + 1)
                      if abs(lag) >= TEMPLATE_MIN_GAP])
OTHER_LAGS = np.arange(-TEMPLATE_MAX_LAG, TEMPLATE_MAX_LAG + 1)


@dataclass(frozen=True)
class Fitted:
    """The classical parts fitted in closed form at training time and stored with the network.

    ``filters[k]`` (2 SMOOTHER_HALF + 1 taps, summing to 1) is the least-squares symmetric linear
    smoother for Gaussian jitter of ``sigmas[k]`` deg; ``bridge`` the damping of a curved bridge
    across a gap per gap-length bin (windows.BRIDGE_BINS): how far the curve follows the motion's
    end slopes instead of the straight line."""

    sigmas: tuple[float, ...]
    filters: np.ndarray  # (K, 2 SMOOTHER_HALF + 1)
    bridge: np.ndarray  # (len(BRIDGE_NOISE_BINS) + 1, len(BRIDGE_BINS) + 1): per noise level

    def damping(self, level: float) -> tuple[float, ...]:
        """The bridges' damping per gap length for an arm of median noise ``level`` (deg)."""
        return tuple(float(d) for d in self.bridge[np.searchsorted(BRIDGE_NOISE_BINS, level)])

    def to_json(self) -> str:
        return json.dumps({"sigmas": list(self.sigmas), "filters": self.filters.tolist(),
                           "bridge": self.bridge.tolist()})

    @classmethod
    def from_json(cls, text: str) -> Fitted:
        data = json.loads(text)
        filters = np.asarray(data["filters"], dtype=np.float64)
        sigmas = tuple(float(s) for s in data["sigmas"])
        bridge = np.asarray(data["bridge"], dtype=np.float64)
        if filters.shape != (len(sigmas), 2 * SMOOTHER_HALF + 1) or len(sigmas) < 2 \
                or sorted(sigmas) != list(sigmas):
            raise ValueError(f"smoothers: at least 2 increasing levels with "
                             f"{2 * SMOOTHER_HALF + 1} taps each expected, got {filters.shape}")
        shape = (len(BRIDGE_NOISE_BINS) + 1, len(BRIDGE_BINS) + 1)
        if bridge.shape != shape or not ((bridge >= 0) & (bridge <= 1)).all():
            raise ValueError(f"bridge: {shape[0]} x {shape[1]} damping factors in 0..1 expected, "
                             f"got {bridge.tolist()}")
        return cls(sigmas, filters, bridge)


def adaptive_smooth(v: np.ndarray, seen: np.ndarray, level: np.ndarray, fitted: Fitted) -> np.ndarray:
    """The seen samples of ``v`` smoothed by the bank's filter for each frame's noise ``level``
    (between two levels of the bank, the two smooths blended by log level); NaN where not seen.
    ``v`` is interpolated across gaps; the windows read the end values beyond the take. Rows go
    through the products ROW_BLOCK at a time (bounded memory), from the first frame on."""
    n, h = len(v), SMOOTHER_HALF
    padded = np.concatenate([np.full(h, v[0]), v, np.full(h, v[-1])])
    out = np.concatenate([smooth_rows(padded[a:min(n, a + ROW_BLOCK) + 2 * h], level[a:a + ROW_BLOCK],
                                      fitted) for a in range(0, n, ROW_BLOCK)])
    return np.where(seen, out, np.nan)


def smooth_rows(padded: np.ndarray, level: np.ndarray, fitted: Fitted) -> np.ndarray:
    """The bank's blended smooth of the ``len(level)`` frames whose windows are ``padded``
    (SMOOTHER_HALF more values each side). The BLAS's product gives a row other last bits in
    another place of its block (measured: 1 ulp), so a chunk of a take calls this on the same
    blocks as the whole take (:meth:`TakeSurvey.smooth`)."""
    windows = sliding_window_view(padded, 2 * SMOOTHER_HALF + 1)
    pos = np.interp(np.log(level), np.log(fitted.sigmas), np.arange(len(fitted.sigmas)))
    lo = np.minimum(pos.astype(np.int64), len(fitted.sigmas) - 2)
    frac = pos - lo
    with one_blas_thread(len(level)):  # as the live kernel's blocks (busy cores)
        smooths = windows @ fitted.filters.T  # (m, K)
    rows = np.arange(len(level))
    return smooths[rows, lo] * (1.0 - frac) + smooths[rows, lo + 1] * frac


def bridged(values: np.ndarray, damping: tuple[float, ...]) -> np.ndarray:
    """``values`` (NaN = missing) with every gap between two seen samples filled by the curved
    bridge of the live cleaner (:func:`mocapfilter.models.windows.bridge_gaps`: a cubic through
    the gap's ends whose end slopes are the motion's, damped by ``damping`` per gap length), here
    with the whole take as lookahead; before the first and after the last seen sample the
    nearest is held."""
    seen = np.isfinite(values)
    line = interpolate(values, seen)
    return bridge_gaps(values[:, None], line[:, None], FLEXION_RANGE, len(values) + 1, damping)[:, 0]


def blended(out: np.ndarray, estimate: np.ndarray, seen: np.ndarray, level: np.ndarray,
            levels: tuple[float, float] = BLEND_LEVELS) -> np.ndarray:
    """``out`` ``(n, 2)`` (NaN where nothing can be estimated) moved toward ``estimate`` at the
    ``seen`` samples, by a share that rises with the sample's jitter ``level`` (deg) from 0 to
    SEEN_BLEND over BLEND_LEVELS, and by the shift of the seen samples either side,
    interpolated linearly, in between (held beyond the first and last): two estimators of a
    seen sample whose errors are partly independent average to a smaller error, and a fill stays
    joined to the seen samples it starts and ends at (no step at a gap's ends). In place: ``out``
    is the result (a long take's arrays are not copied)."""
    frames = np.arange(len(out), dtype=np.float64)
    lo, hi = levels
    for k in range(out.shape[1]):
        at = np.flatnonzero(seen[:, k] & np.isfinite(out[:, k]))
        if len(at):
            share = SEEN_BLEND * np.clip((level[at, k] - lo) / (hi - lo), 0.0, 1.0)
            shift = share * (estimate[at, k] - out[at, k])
            out[:, k] += np.interp(frames, at, shift)
    return np.clip(out, *FLEXION_RANGE, out=out)


def cycle_filled(out: np.ndarray, seen: np.ndarray, weight: float = CYCLE_WEIGHT,
                 near: int = CYCLE_NEAR, spread: float = CYCLE_SPREAD) -> np.ndarray:
    """``out`` ``(n, 2)`` (NaN where nothing is estimated) with each missing sample of an arm
    whose cleaned curve repeats (:func:`cycle_length` of ``out`` at least PERIODIC_MIN) moved
    ``weight`` of the way to the weighted mean of its cleaned ``seen`` samples near the points
    1 .. CYCLE_REACH cycles (:func:`cycle_period`, fractional) before and after (within
    ``spread`` frames, a triangle; the nearer cycle weighing more), where there is one, less
    within ``near`` frames of a seen sample. The templates need half of a stretch one cycle away
    seen; this reads single samples, so it also serves a walk with most samples missing (the
    paper's gaps: 77 % missing), where the periodicity is measured on the cleaned curve. In
    place."""
    n = len(out)
    reach = int(np.ceil(spread))
    for k in range(out.shape[1]):
        known = np.isfinite(out[:, k])
        col = np.where(known, out[:, k], 0.0)
        period, strength = cycle_period(col, known)
        if not period or strength < PERIODIC_MIN:
            continue
        missing = np.flatnonzero(known & ~seen[:, k])
        source_ok = seen[:, k] & known
        total, count = np.zeros(len(missing)), np.zeros(len(missing))
        for j in range(1, CYCLE_REACH + 1):
            for point in (missing - j * period, missing + j * period):
                first = np.floor(point).astype(np.int64)
                for d in range(-reach, reach + 2):
                    source = first + d
                    w = np.maximum(0.0, 1.0 - np.abs(source - point) / spread) / j
                    inside = (source >= 0) & (source < n)
                    at = np.where(inside, source, 0)
                    w = np.where(inside & source_ok[at], w, 0.0)
                    total += w * col[at]
                    count += w
        has = count > 0
        rows = missing[has]
        share = weight * np.minimum(seen_distance(seen[:, k])[rows] / near, 1.0)
        out[rows, k] += share * (total[has] / count[has] - out[rows, k])
    return out


def cycle_period(col: np.ndarray, seen: np.ndarray) -> tuple[float, float]:
    """:func:`cycle_length`, its whole-frame lag refined to a fraction of a frame by the parabola
    through the autocorrelation at the lags either side (two cycles of a rounded lag are up to a
    frame out of phase; a walk's elbow moves several degrees in a frame)."""
    period, strength, x, xx, mm = _cycle(col, seen)
    if not period:
        return 0.0, 0.0
    if period + 1 >= len(x):
        return float(period), strength

    def corr(lag: int) -> float:
        product, pairs = (xx[lag], mm[lag]) if lag < len(xx) else _lag_sums(x, seen, lag)
        return product / max(pairs, 1)

    a, b, c = corr(period - 1), corr(period), corr(period + 1)
    bend = a - 2.0 * b + c
    if not bend < 0.0:  # no peak there (flat, or a dip): the whole lag
        return float(period), strength
    return period + float(np.clip(0.5 * (a - c) / bend, -0.5, 0.5)), strength


def never_seen_mean(out: np.ndarray, live: np.ndarray) -> np.ndarray:
    """An arm never seen: the mean of this model's estimate ``out`` and the live model's
    ``live`` (its gap network reading the other arm), where both have one (NaN stays NaN: what
    this model cannot estimate is not made up). Two estimates of a curve nobody saw, with
    partly independent errors (measured held out: docs/offline_model.md, "Seen samples")."""
    return np.where(np.isfinite(live), 0.5 * (out + live), out)


@dataclass
class Features:
    """The network's input ``(CHANNELS, n)`` float32 and the curve it corrects."""

    x: np.ndarray
    base: np.ndarray  # (n, 2) float64: the adaptive smooth (an unseen arm: from the other arm)
    usable: bool  # False when neither arm has a seen sample: nothing can be estimated
    known: np.ndarray  # (n, 2) bool: where the output is an estimate (see :func:`estimable`)


def estimable(seen: np.ndarray, templated: np.ndarray) -> np.ndarray:
    """Where one arm (``seen``: its samples kept, ``templated``: a candidate fill exists) can be
    estimated: from its first to its last seen sample (bridged from both ends), within EDGE_REACH
    frames beyond them, and wherever a template of a periodic motion exists. Elsewhere (an arm
    never seen beside an arm that does not repeat, or long before its first observation) the
    held value or the other arm's mean would be a constant that looks like data."""
    if not seen.any():
        return templated.copy()
    known = templated | (seen_distance(seen) <= EDGE_REACH)
    first, last = np.flatnonzero(seen)[[0, -1]]
    known[first:last + 1] = True
    return known


@dataclass
class TakeSurvey:
    """What every chunk of one take shares, measured once on the whole take (:func:`survey`):
    the seen samples with the outliers dropped, and per arm the noise-level blocks, the bridges'
    damping, the cycle and whether it counts as periodic; a handful of numbers per arm beside
    the take and its (n, 2) mask. The adaptive smooths of the last two ROW_BLOCKs each arm was
    read in are kept (:meth:`smooth`)."""

    raw: np.ndarray  # (n, 2) deg, NaN = missing
    fitted: Fitted
    seen: np.ndarray  # (n, 2) bool: seen and not an outlier
    blocks: tuple  # per arm: noise_blocks() (an arm never seen: the other arm's)
    damping: tuple  # per arm: the bridges' damping per gap length (None: the arm is never seen)
    cycles: tuple  # per arm: cycle_length()
    periodic: tuple  # per arm: its templates are offered (PERIODIC_MIN, PERIODIC_SEEN)
    observed: np.ndarray  # (2,) bool: the arm has a seen sample
    fallback: tuple = (None, None)  # per arm: the base of an arm never seen beside one that
    # does not repeat (the other arm's mean)
    _smooths: dict = field(default_factory=dict)

    def smooth(self, k: int, lo: int, hi: int) -> np.ndarray:
        """``adaptive_smooth`` of arm ``k`` of the whole take on frames ``lo:hi``, bit for bit:
        made a ROW_BLOCK of frames at a time, on the whole take's blocks (:func:`smooth_rows`)."""
        n, h = len(self.seen), SMOOTHER_HALF
        parts = []
        for j in range(lo // ROW_BLOCK, (hi - 1) // ROW_BLOCK + 1):
            a, b = j * ROW_BLOCK, min(n, (j + 1) * ROW_BLOCK)
            if (k, j) not in self._smooths:
                pa, pb = max(0, a - h), min(n, b + h)
                v = interpolate_span(self.raw[:, k], self.seen[:, k], pa, pb)
                padded = np.concatenate([np.full(pa - (a - h), v[0]), v, np.full(b + h - pb, v[-1])])
                level = level_at(self.blocks[k], np.arange(a, b))
                for old in [key for key in self._smooths if key[0] == k and key[1] < j - 1]:
                    del self._smooths[old]
                self._smooths[k, j] = np.where(self.seen[a:b, k],
                                               smooth_rows(padded, level, self.fitted), np.nan)
            parts.append(self._smooths[k, j][max(lo, a) - a:min(hi, b) - a])
        return np.concatenate(parts)

    def span(self, a: int, b: int, reach: int) -> tuple[int, int]:
        """The frames ``lo:hi`` whose features give the network's output on ``a:b`` exactly as
        the whole take's: the network's ``reach`` and the half cycle (the other arm's base half a
        cycle away) around it, widened to hold every gap that this cuts, whole (a gap's bridge,
        template fills and length need both of its ends), and GAP_CONTEXT frames beyond (the
        templates' context and lags, the smoothers' taps at the gap's ends). A long gap makes
        its chunk that much longer; the take's length does not."""
        n = len(self.seen)
        lo, hi = max(0, a - reach - HALF_CYCLE_MAX), min(n, b + reach + HALF_CYCLE_MAX)
        start, end = lo, hi
        for k in np.flatnonzero(self.observed):
            col = self.seen[:, k]
            if not col[lo]:
                start = min(start, _last_seen(col, lo) + 1)
            if not col[hi - 1]:
                end = max(end, _next_seen(col, hi))
        return max(0, start - GAP_CONTEXT), min(n, end + GAP_CONTEXT)


def survey(raw: np.ndarray, fitted: Fitted, chunk: int = CHUNK) -> TakeSurvey:
    """The whole-take parts of :func:`features` for ``raw`` ``(n, 2)`` (NaN = missing) that a
    chunk cannot see by itself, in memory of a few bytes per frame: the noise-level blocks, the
    outliers (``chunk`` frames at a time: they are local), the cycle of each arm, the median noise
    level (the bridges' damping) and the other arm's mean for an arm never seen beside one that
    does not repeat."""
    n = len(raw)
    seen0 = np.isfinite(raw)
    observed0 = np.array([seen0[:, k].any() for k in (0, 1)])
    blocks = [noise_blocks(raw[:, k], seen0[:, k], chunk) if observed0[k] else None for k in (0, 1)]
    blocks = [blocks[k] if observed0[k] else blocks[1 - k] for k in (0, 1)]
    seen = seen0.copy()
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        lo, hi = max(0, a - SPIKE_HALF - 1), min(n, b + SPIKE_HALF + 1)
        for k in np.flatnonzero(observed0):
            level = level_at(blocks[k], np.arange(lo, hi))
            seen[a:b, k] &= ~outliers(raw[lo:hi, k], seen0[lo:hi, k], level)[a - lo:b - lo]
    del seen0
    observed = np.array([seen[:, k].any() for k in (0, 1)])
    # the interpolated curve at the seen samples is the raw one, so the cycle needs no curve
    cycles = tuple(cycle_length(raw[:, k], seen[:, k]) for k in (0, 1))
    periodic = tuple(bool(strength >= PERIODIC_MIN and seen[:, k].mean() >= PERIODIC_SEEN)
                     for k, (_, strength) in enumerate(cycles))
    damping = tuple(fitted.damping(_median_level(blocks[k], n, chunk)) if observed[k] else None
                    for k in (0, 1))
    take = TakeSurvey(raw, fitted, seen, tuple(blocks), damping, cycles, periodic, observed)
    take.fallback = tuple(_seen_mean(take, 1 - k, chunk)
                          if not observed[k] and observed[1 - k] and not periodic[1 - k] else None
                          for k in (0, 1))
    return take


def _median_level(blocks: tuple[np.ndarray, np.ndarray] | None, n: int, chunk: int) -> float:
    """The median over the take's ``n`` frames of their noise level, in one array of them."""
    levels = np.empty(n)
    for a in range(0, n, chunk):
        levels[a:a + chunk] = level_at(blocks, np.arange(a, min(n, a + chunk)))
    return float(np.median(levels, overwrite_input=True))


def _seen_mean(take: TakeSurvey, k: int, chunk: int) -> float:
    """The mean of arm ``k``'s adaptive smooth over its seen samples (its base there), the smooth
    read ``chunk`` frames at a time."""
    n = len(take.seen)
    parts = [take.smooth(k, a, min(n, a + chunk))[take.seen[a:a + chunk, k]]
             for a in range(0, n, chunk)]
    return float(np.concatenate(parts).mean())


def features(raw: np.ndarray, fitted: Fitted) -> Features:
    """The input channels of a whole take ``raw`` ``(n, 2)`` at 30 fps (NaN = missing):
    :func:`span_features` of all of it."""
    raw = np.asarray(raw, dtype=np.float64)
    n = len(raw)
    take = survey(raw, fitted)
    if not take.observed.any():
        x = np.zeros((CHANNELS, n), dtype=np.float32)
        x[-1] = 1.0
        return Features(x, np.zeros((n, 2)), False, np.zeros((n, 2), dtype=bool))
    return span_features(take, 0, n)


def span_features(take: TakeSurvey, lo: int, hi: int) -> Features:
    """The input channels of frames ``lo:hi`` of ``take`` (:func:`survey` of a take at 30
    fps): the whole take's inside :meth:`TakeSurvey.span`'s margins, bit for bit (tested).

    The base curve of each arm, the classical whole-take estimate the network corrects: its
    noise-adaptive smooth (:func:`adaptive_smooth`) at the seen samples, a curved bridge
    (:func:`bridged`) across the gaps, and in the long gaps of a periodic motion the average of
    that and the candidate fills that exist there (:func:`_candidates`); an arm never seen starts
    from the other arm half a cycle away (or its mean when the other arm is not periodic: an
    input only, the output stays missing there; ``known``).
    Per arm (left, then right), CHANNELS_PER_ARM rows: the base (normalised), the missing mask,
    the distance to the nearest seen sample, the log noise level, the raw sample's residual from
    the base in noise levels, each candidate's difference from the base and its quality, and
    where the network's correction applies (a missing sample without candidates); then a row of
    ones (zero beyond the take, where the convolutions pad)."""
    m, raw = hi - lo, take.raw
    seen = take.seen[lo:hi]
    x = np.zeros((CHANNELS, m), dtype=np.float32)
    x[-1] = 1.0
    frames = np.arange(lo, hi)
    levels = [level_at(take.blocks[k], frames) for k in (0, 1)]
    interp = np.stack([interpolate_span(raw[:, k], take.seen[:, k], lo, hi) for k in (0, 1)], axis=1)
    base = interp.copy()
    observed, cycles, periodic = take.observed, list(take.cycles), list(take.periodic)
    for k in np.flatnonzero(observed):
        base[:, k] = bridged(take.smooth(k, lo, hi), take.damping[k])
    for k in np.flatnonzero(~observed):
        o = 1 - k
        base[:, k] = half_cycle_copy(base[:, o], cycles[o][0]) if periodic[o] else take.fallback[k]
    candidates = [_candidates(k, interp, seen, base, cycles, periodic) for k in (0, 1)]
    known = np.zeros((m, 2), dtype=bool)
    for k in (0, 1):
        s, fills = seen[:, k], candidates[k]
        exists = np.stack([e > 0 for _, e in fills])
        total = base[:, k] + sum(np.where(ok, f, 0.0) for (f, _), ok in zip(fills, exists, strict=True))
        b = total / (1.0 + exists.sum(axis=0))  # the candidates and the bridge, averaged
        base[:, k] = b
        rows = x[k * CHANNELS_PER_ARM:(k + 1) * CHANNELS_PER_ARM]
        rows[ROW_BASE] = (b - LEVEL_CENTER) / LEVEL_SCALE
        rows[ROW_MISSING] = ~s
        rows[ROW_DISTANCE] = np.minimum(seen_distance(s), DIST_CAP) / DIST_CAP
        rows[ROW_LEVEL] = np.log(levels[k])
        if s.any():
            residual = np.clip((interp[:, k] - b) / levels[k], -RESIDUAL_CAP, RESIDUAL_CAP)
            rows[ROW_RESIDUAL] = np.where(s, residual, 0.0)
        for (fill, quality), ok, (at, fit) in zip(fills, exists, CANDIDATES, strict=True):
            rows[at] = np.where(ok, (fill - b) / DIFF_SCALE, 0.0)
            rows[fit] = quality
        rows[ROW_OPEN] = ~s & ~exists.any(axis=0)
        known[:, k] = estimable(s, exists.any(axis=0))
    return Features(x, base, True, known)


def _candidates(k: int, interp: np.ndarray, seen: np.ndarray, base: np.ndarray,
                cycles: list[tuple[int, float]], periodic: list[bool]
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Arm ``k``'s candidate fills in CANDIDATES' order: (the fill, its quality > 0 where it
    exists): the same-arm and other-arm templates (quality 1 / (1 + fit residual)) and the other
    arm half a cycle away in long gaps (quality: how periodic the other arm is); a template only
    of a periodic arm (one of a motion that does not repeat misleads: measured)."""
    n, o, s = len(interp), 1 - k, seen[:, k]
    none = (np.zeros(n), np.zeros(n))
    fills = []
    for lags, arm in ((SAME_LAGS, k), (OTHER_LAGS, o)):
        if not (s.any() and periodic[arm]):
            fills.append(none)
            continue
        fill, resid = template_fill(interp[:, k], s, interp[:, arm], seen[:, arm], lags)
        got = np.isfinite(fill)
        fills.append((np.where(got, fill, 0.0), np.where(got, 1.0 / (1.0 + resid), 0.0)))
    if periodic[o]:
        long_gap = ~s & (gap_length(s) >= TEMPLATE_MIN_GAP)
        fills.append((np.where(long_gap, half_cycle_copy(base[:, o], cycles[o][0]), 0.0),
                      np.where(long_gap, cycles[o][1], 0.0)))
    else:
        fills.append(none)
    return fills


# ---------------------------------------------------------------- the network (onnxruntime)

@dataclass
class OfflineModel:
    """The offline network and what its ONNX metadata says about it."""

    session: ort.InferenceSession
    folder: Path
    reach: int  # frames each way one output frame depends on (the receptive field)
    fitted: Fitted
    name: str = OFFLINE_MODEL
    chunk: int = CHUNK
    live: CleaningModel | None = None  # whose despiked Kalman estimate of the seen samples is
    # averaged in (:func:`blended`); None: the smooth alone
    # the steps after the network, at their module constants (bench/offline_steps.py screens
    # other values): blended's levels, never_seen_mean on or off, cycle_filled's weight, near
    # and spread
    blend_levels: tuple[float, float] = BLEND_LEVELS
    mean_unseen: bool = True
    cycle_weight: float = CYCLE_WEIGHT
    cycle_near: int = CYCLE_NEAR
    cycle_spread: float = CYCLE_SPREAD

    def corrections(self, x: np.ndarray) -> np.ndarray:
        """The network's output ``(n, 2)`` (deg) for input channels ``(CHANNELS, n)``, computed
        ``chunk`` frames at a time from slices with ``reach`` frames of margin each side."""
        n = x.shape[1]
        out = np.empty((n, 2))
        for a in range(0, n, self.chunk):
            b = min(n, a + self.chunk)
            lo, hi = max(0, a - self.reach), min(n, b + self.reach)
            out[a:b] = self._network(x[:, lo:hi])[a - lo:b - lo]
        return out

    def _network(self, x: np.ndarray) -> np.ndarray:
        """One network call: ``(m, 2)`` float32 for ``(CHANNELS, m)``, the slice's ends padded as
        the take's (exact ``reach`` frames inside them)."""
        return self.session.run(None, {"x": np.ascontiguousarray(x[None])})[0][0].T

    def clean(self, raw: np.ndarray) -> np.ndarray:
        """Cleaned ``(n, 2)`` elbows (deg) for a whole take ``(n, 2)`` at 30 fps, NaN = missing
        (:meth:`clean_marked` without its marks)."""
        return self.clean_marked(raw)[0]

    def clean_marked(self, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cleaned ``(n, 2)`` elbows (deg) for a whole take ``(n, 2)`` at 30 fps, NaN = missing;
        and ``(n, 2)`` bool, the seen samples replaced as outliers (:func:`outliers`): their
        output is made up from their neighbours, as for a missing sample, so a file marks them
        filled.

        NaN where nothing can be estimated (:func:`estimable`): both arms unseen all take, an
        arm never seen beside one whose motion does not repeat, more than EDGE_REACH frames
        before an arm's first (after its last) seen sample with no template there. An arm never
        seen beside a periodic one is the other arm half a cycle away. The network corrects
        an arm only when one of the arms moves periodically (:attr:`TakeSurvey.periodic`): held
        out, its correction changed walking takes by under 0.001 deg RMS and made the fill of
        everyday motion worse (paper's gaps at 3 deg: 10.89 against 8.23 deg without it;
        docs/offline_model.md, "The network only where the motion repeats").

        After one pass over the whole take for what it shares (:func:`survey`), the features
        and the network run ``chunk`` frames at a time, each from the frames
        :meth:`TakeSurvey.span` says it depends on: memory stays flat in the take's length, and the
        output is the whole take's, bit for bit, for any chunk size (tested)."""
        raw = np.asarray(raw, dtype=np.float64)
        if raw.ndim != 2 or raw.shape[1] != 2:
            raise ValueError(f"raw must be (n, 2) degrees for (left, right), got shape {raw.shape}")
        raw = infinite_missing(raw)
        take = survey(raw, self.fitted, self.chunk)
        if not take.observed.any():
            return np.full(raw.shape, np.nan), np.zeros(raw.shape, dtype=bool)
        out = self.corrected_base(raw, take)
        if self.live is not None:
            never = ~take.observed & take.observed[::-1]  # an arm never seen beside a seen one
            if self.mean_unseen and never.any():  # the live model's fill too: one pass for both
                live, estimates = self.live.clean_and_estimates(raw)
                out = blended(out, *estimates, self.blend_levels)
                out[:, never] = never_seen_mean(out[:, never], live[:, never])
            else:
                out = blended(out, *self.live.seen_estimates(raw), self.blend_levels)
        out = cycle_filled(out, take.seen, self.cycle_weight, self.cycle_near, self.cycle_spread)
        return out, np.isfinite(raw) & ~take.seen

    def corrected_base(self, raw: np.ndarray, take: TakeSurvey) -> np.ndarray:
        """The base curve plus the network's correction ``(n, 2)`` of ``raw`` (NaN-missing, no
        infinities; ``take`` its :func:`survey`), NaN where nothing can be estimated: what
        :meth:`clean_marked` gives before the live model's estimate and the whole cycles
        (bench/offline_steps.py screens those steps on it)."""
        n = len(raw)
        out = np.empty((n, 2))
        corrected = np.array([take.periodic[k] or take.periodic[1 - k] for k in (0, 1)])
        for a in range(0, n, self.chunk):
            b = min(n, a + self.chunk)
            lo, hi = take.span(a, b, self.reach)
            f = span_features(take, lo, hi)
            correction = np.zeros((b - a, 2))
            if corrected.any():
                xa, xb = max(0, a - self.reach), min(n, b + self.reach)
                correction = self._network(f.x[:, xa - lo:xb - lo])[a - xa:b - xa] * corrected
            core = slice(a - lo, b - lo)
            out[a:b] = np.where(f.known[core], np.clip(f.base[core] + correction, *FLEXION_RANGE),
                                np.nan)
        return out


def load_offline(folder: str | Path, live: CleaningModel | str | None = DEFAULT_MODEL
                 ) -> OfflineModel:
    """The offline model in ``folder`` (``offline.onnx``), its seen samples averaged with the
    Kalman estimate of the live model ``live``: a model, or a shipped model's name (the
    default: the shipped default; `mocapfilter eval` gives a model trained without the same
    subject), or None (the smooth alone)."""
    path = Path(folder) / ONNX_FILE
    if not path.is_file():
        raise ModelError(f"no offline model: {path} does not exist")
    session = _session(path, threads=2)
    meta = session.get_modelmeta().custom_metadata_map
    try:
        reach = int(meta["mocapfilter.reach"])
        channels = int(meta["mocapfilter.channels"])
        fitted = Fitted.from_json(meta["mocapfilter.fitted"])
    except (KeyError, ValueError, TypeError) as exc:
        raise ModelError(f"{path}: missing or bad mocapfilter metadata ({exc})") from None
    if channels != CHANNELS:
        raise ModelError(f"{path}: takes {channels} input channels, this runtime makes {CHANNELS}")
    return OfflineModel(session, Path(folder), reach, fitted, meta.get("mocapfilter.name", OFFLINE_MODEL),
                        live=load_model(live) if isinstance(live, str) else live)
