"""Each arm's jitter level, measured from the stream itself, and outlier spikes rejected.

Real sensors differ in how much they jitter (a Kinect v2 arm ~0.6 deg, a Kinect v1 strike ~2 deg
with heavy tails, an arm in front of the body more than one beside it), so the cleaner measures
the level as it goes instead of assuming one:

- the residual of a sample t is the third difference of x[t-3..t] over sqrt(20) (white noise of
  SD s gives residuals of SD s; a smooth motion's third difference is tiny at 30 fps);
- the level after frame h, ``levels[h]``, is 1.4826 x the median absolute residual (the lower
  median; the residual's centre is 0) of the last LEVEL_COUNT residuals at or before h within
  LEVEL_REACH frames: a robust SD, which heavy tails and spikes barely move, over about one
  second of a seen arm, so a change is followed within about a second. An arm with fewer than
  LEVEL_MIN residuals in reach takes the other arm's level (the same sensor), and LEVEL_PRIOR
  when neither has one;
- a sample s is a spike, and becomes a missing sample, when it lies more than SPIKE_K levels
  (levels[s + SPIKE_DELAY], at least SPIKE_FLOOR deg) from a straight line through its valid
  neighbours s-2, s-1, s+1, s+2 (at least two; of four, the three that fit one best), which
  follows a fast ramp and ignores one spiked neighbour; so its decision is final SPIKE_DELAY
  frames after it.

Measured on CMU takes (``bench/noise_level.py``, docs/model_experiments.md): from 1 to 3 deg the
estimate's 10-90 % range is 0.63-1.49x the true level, its median 0.95-1.06x; the clean curves
themselves read as 0.06 deg (everyday motion) and 0.26 deg (the walks, which carry some
high-frequency motion of their own); with the floor and threshold here, 0-0.08 % of the samples of
a clean take under 0.3 deg of jitter are rejected as spikes, and 81-83 % of the samples more than
10 deg off under the benchmark's heavy tails + spikes.

:func:`levels` and :func:`despike` are the batch functions; :class:`LiveNoise` gives the same
values one frame at a time (the streaming cleaner), with the same float operations, bit for bit.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

LEVEL_COUNT = 31  # residuals in a level estimate (about one second of a seen arm at 30 fps)
LEVEL_REACH = 300  # frames back a residual may lie (10 s: under the paper's gaps few survive)
LEVEL_MIN = 8  # fewer residuals than this: the other arm's level, or LEVEL_PRIOR
LEVEL_PRIOR = 1.0  # deg: the level when neither arm has been seen enough to measure one
MAD_TO_SD = 1.4826  # robust SD of a Gaussian from its MAD
RESIDUAL_NORM = math.sqrt(20.0)  # the third difference's gain on white noise
SPIKE_K = 4.0  # a sample this many levels from its neighbours' median is a spike ...
SPIKE_FLOOR = 8.0  # deg: ... and at least this far (a fast real motion bends up to this much)
SPIKE_DELAY = 2  # frames after a sample its spike decision needs
HISTORY = LEVEL_REACH + 3 + SPIKE_DELAY  # raw frames a block's levels and decisions read back


def residuals(x: np.ndarray) -> np.ndarray:
    """``(n,)`` -> the residual of every sample t (NaN where x[t-3..t] is not all valid)."""
    x = np.asarray(x, dtype=np.float64)
    r = np.full(len(x), np.nan)
    if len(x) > 3:
        r[3:] = (((x[3:] - 3.0 * x[2:-1]) + 3.0 * x[1:-2]) - x[:-3]) / RESIDUAL_NORM
    return r


def _arm_levels(x: np.ndarray, first: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """One arm: the level after every frame from ``first`` on and how many residuals it rests
    on (``(n - first,)`` each; the frames before ``first`` only as history)."""
    n = len(x)
    r = np.abs(residuals(x))
    finite = np.isfinite(r)
    pos = np.flatnonzero(finite)
    hi = np.cumsum(finite)  # residuals at or before each frame
    reached = np.zeros(n, dtype=hi.dtype)  # ... and before the frame LEVEL_REACH earlier
    reached[LEVEL_REACH + 1:] = hi[:max(0, n - LEVEL_REACH - 1)]
    lo = np.maximum(hi - LEVEL_COUNT, reached)
    count = hi - lo
    out = np.full(n, np.nan)
    values = r[pos]
    # a frame with a full count reads the LEVEL_COUNT residuals ending at its newest one: one
    # median per valid residual (frames after a missing one repeat their window), not per frame
    full = first + np.flatnonzero(count[first:] == LEVEL_COUNT)
    if len(full):
        starts = lo[full]  # nondecreasing
        new = np.flatnonzero(np.diff(starts, prepend=-1))
        win = sliding_window_view(values, LEVEL_COUNT)[starts[new]].copy()
        win.sort(axis=1)
        medians = MAD_TO_SD * win[:, (LEVEL_COUNT - 1) // 2]
        out[full] = np.repeat(medians, np.diff(np.append(new, len(starts))))
    rows = first + np.flatnonzero((count[first:] >= 1) & (count[first:] < LEVEL_COUNT))
    if len(rows):
        padded = np.concatenate([values, np.full(LEVEL_COUNT, np.inf)])
        win = sliding_window_view(padded, LEVEL_COUNT)[lo[rows]].copy()  # (rows, LEVEL_COUNT)
        m = count[rows]
        win[np.arange(LEVEL_COUNT)[None, :] >= m[:, None]] = np.inf  # beyond the row's count
        win.sort(axis=1)
        out[rows] = MAD_TO_SD * np.take_along_axis(win, ((m - 1) // 2)[:, None], axis=1)[:, 0]
    return out[first:], count[first:]


def levels(raw: np.ndarray, first: int = 0) -> np.ndarray:
    """``(n, 2)`` raw (NaN = missing) -> ``(n - first, 2)``: each arm's level (deg) after every
    frame from ``first`` on (the frames before it only as history: the same values as the
    whole take's where they hold the LEVEL_REACH + 3 frames before it)."""
    x = np.asarray(raw, dtype=np.float64).reshape(-1, 2)
    own = [_arm_levels(x[:, k], first) for k in (0, 1)]
    out = np.empty((len(x) - first, 2))
    for k in (0, 1):
        (mine, count), (theirs, other) = own[k], own[1 - k]
        out[:, k] = np.where(count >= LEVEL_MIN, mine,
                             np.where(other >= LEVEL_MIN, theirs, LEVEL_PRIOR))
    return out


# A spike's reference is a straight line through its neighbours at offsets -2, -1, 1, 2 (index
# 0-3 below), evaluated at the sample: with all four valid, the least-squares line through the
# three of them that fit one best (so one spiked neighbour is left out); with three, their
# line; with two, the line through them. A line follows a fast ramp, which a median would not.
OFFSETS = (-2.0, -1.0, 1.0, 2.0)
TRIPLES = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))  # the four leaving one neighbour out
PAIRS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


def _fit_weights(index: tuple[int, ...]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Weights of the least-squares line's value at 0 and slope, on the neighbours ``index``."""
    o = np.array([OFFSETS[i] for i in index])
    design = np.stack([np.ones(len(o)), o], axis=1)
    value, slope = np.linalg.pinv(design)
    return tuple(float(w) for w in value), tuple(float(w) for w in slope)


_TRIPLE_FITS = tuple(_fit_weights(t) for t in TRIPLES)
_PAIR_FITS = tuple(_fit_weights(p)[0] for p in PAIRS)
# the pair of the two valid neighbours, by which of the four are missing (the live path's lookup)
_PAIR_OF_GONE = {tuple(i not in pair for i in range(4)): k for k, pair in enumerate(PAIRS)}


def _triple(near, k: int):
    """The line of triple ``k`` at 0 and its sum of squared residuals (floats or arrays alike)."""
    (wa, wb, wc), (va, vb, vc) = _TRIPLE_FITS[k]
    i, j, m = TRIPLES[k]
    a, b, c = near[i], near[j], near[m]
    value = wa * a + wb * b + wc * c
    slope = va * a + vb * b + vc * c
    ra = a - (value + slope * OFFSETS[i])
    rb = b - (value + slope * OFFSETS[j])
    rc = c - (value + slope * OFFSETS[m])
    return value, ra * ra + rb * rb + rc * rc


def _pair(near, k: int):
    (wa, wb), (i, j) = _PAIR_FITS[k], PAIRS[k]
    return wa * near[i] + wb * near[j]


def despike(raw: np.ndarray, level: np.ndarray) -> np.ndarray:
    """``(n, 2)`` raw with its spikes made missing (see the module), given ``levels(raw)``."""
    x = np.asarray(raw, dtype=np.float64).reshape(-1, 2)
    n = len(x)
    out = x.copy()
    if n == 0:
        return out
    padded = np.concatenate([np.full((2, 2), np.nan), x, np.full((2, 2), np.nan)])
    near = [padded[0:n], padded[1:n + 1], padded[3:n + 3], padded[4:n + 4]]
    limit = np.maximum(SPIKE_K * level[np.minimum(np.arange(n) + SPIKE_DELAY, n - 1)],
                       SPIKE_FLOOR)
    # only the samples that _decide's bound cannot clear are fitted (the same decisions)
    slope = (near[2] - near[1]) * 0.5
    bound = np.maximum(np.maximum(np.abs(near[0] - x + 2.0 * slope), np.abs(near[1] - x + slope)),
                       np.maximum(np.abs(near[2] - x - slope), np.abs(near[3] - x - 2.0 * slope)))
    with np.errstate(invalid="ignore"):
        cleared = _TRIPLE_GAIN * bound * (1.0 + 1e-9) + 1e-9 < limit  # False where NaN
    todo = np.flatnonzero(~cleared & np.isfinite(x))  # flat indices into (n, 2)
    near = [e.reshape(-1)[todo] for e in near]
    fits = [_triple(near, k) for k in range(len(TRIPLES))]
    ssr = np.stack([np.where(np.isnan(e), np.inf, e) for _, e in fits])  # (4, todo)
    best = np.argmin(ssr, axis=0)  # the first of equal fits, as the live path picks
    ref = np.choose(best, [v for v, _ in fits])
    ref = np.where(np.isinf(np.min(ssr, axis=0)), np.nan, ref)
    for k in range(len(PAIRS)):  # two valid neighbours: exactly one pair line is finite
        line = _pair(near, k)
        ref = np.where(np.isnan(ref) & np.isfinite(line), line, ref)
    with np.errstate(invalid="ignore"):
        spike = np.abs(x.reshape(-1)[todo] - ref) > limit.reshape(-1)[todo]  # False where NaN
    out.reshape(-1)[todo[spike]] = np.nan
    return out


class _ArmLevel:
    """One arm's residuals in reach, as :func:`_arm_levels` selects them: in arrival order (to
    drop the oldest) and sorted (for the median)."""

    def __init__(self) -> None:
        self.recent: deque[tuple[int, float]] = deque()
        self.ordered: list[float] = []

    def push(self, h: int, last4: list[float]) -> tuple[float, int]:
        """Frame ``h`` arrived (``last4`` = x[h-3..h], NaN = missing): the level and count."""
        a, b, c, d = last4
        r = abs((((d - 3.0 * c) + 3.0 * b) - a) / RESIDUAL_NORM)
        recent, ordered = self.recent, self.ordered
        if r == r:
            recent.append((h, r))
            bisect.insort(ordered, r)
            if len(recent) > LEVEL_COUNT:  # (one over at most: the oldest goes)
                del ordered[bisect.bisect_left(ordered, recent.popleft()[1])]
        oldest = h - LEVEL_REACH
        while recent and recent[0][0] < oldest:  # out of reach (a prefix: arrival order)
            del ordered[bisect.bisect_left(ordered, recent.popleft()[1])]
        m = len(ordered)
        return (MAD_TO_SD * ordered[(m - 1) // 2] if m else math.nan), m


class LiveNoise:
    """:func:`levels` and :func:`despike` one frame at a time: ``push(left, right)`` returns the
    despiked frame SPIKE_DELAY frames back once it is final (None before), ``flush()`` the last
    ones; ``level`` holds the levels after every frame pushed from ``level_start`` on (the
    caller trims it)."""

    def __init__(self) -> None:
        self.arms = (_ArmLevel(), _ArmLevel())
        # the last HISTORY to 2 HISTORY frames of each arm, padded with missing samples before
        # frame 0: what the next decision and the next residual read (the last 5 and 4), and
        # what a block's levels need (push_block)
        self.raw: tuple[list[float], list[float]] = ([math.nan] * 5, [math.nan] * 5)
        self.level: list[tuple[float, float]] = []
        self.level_start = 0
        self.received = 0
        self.decided = 0
        self._stale = False  # the arms' residuals are behind (after push_block)

    def push(self, left: float, right: float) -> tuple[float, float] | None:
        if self._stale:
            self._rebuild()
        h = self.received
        cl, cr = self.raw
        cl.append(left)
        cr.append(right)
        if len(cl) > 2 * HISTORY:
            del cl[:-HISTORY], cr[:-HISTORY]
        ml, nl = self.arms[0].push(h, cl[-4:])
        mr, nr = self.arms[1].push(h, cr[-4:])
        lv = (ml if nl >= LEVEL_MIN else mr if nr >= LEVEL_MIN else LEVEL_PRIOR,
              mr if nr >= LEVEL_MIN else ml if nl >= LEVEL_MIN else LEVEL_PRIOR)
        self.level.append(lv)
        self.received += 1
        if h < SPIKE_DELAY:
            return None
        self.decided += 1
        return _decide(cl[-5:], lv[0]), _decide(cr[-5:], lv[1])

    def push_block(self, values: np.ndarray) -> np.ndarray:
        """:meth:`push` of many frames ``(k, 2)`` at once: the despiked frames that became final
        ``(m, 2)``, from the batch functions on the block and the HISTORY frames before it (the
        values of push, bit for bit: a level reads at most LEVEL_REACH frames back)."""
        values = np.asarray(values, dtype=np.float64).reshape(-1, 2)
        k = len(values)
        if k == 0:
            return np.zeros((0, 2))
        start = self.received
        cl, cr = self.raw
        back = min(start, HISTORY)  # frames before the block (never the padding)
        x = np.empty((back + k, 2))
        if back:
            x[:back, 0], x[:back, 1] = cl[-back:], cr[-back:]
        x[back:] = values
        level = levels(x, back)  # the block's frames'
        self.level.extend(map(tuple, level.tolist()))
        cl.extend(values[:, 0].tolist())
        cr.extend(values[:, 1].tolist())
        if len(cl) > 2 * HISTORY:
            del cl[:-HISTORY], cr[:-HISTORY]
        self.received += k
        self._stale = True
        # the frames decided now, first .. last - 1, rows a .. b - 1 of x: despiked with their
        # SPIKE_DELAY neighbours each side and the levels SPIKE_DELAY after them (the block's)
        first, last = max(start - SPIKE_DELAY, 0), self.received - SPIKE_DELAY
        if last <= first:
            return np.zeros((0, 2))
        self.decided += last - first
        a, b = first - start + back, last - start + back
        lo = max(a - SPIKE_DELAY, 0)
        near = np.full((b + SPIKE_DELAY - lo, 2), np.nan)  # levels of rows lo .. (from back)
        near[back - lo:] = level[:b + SPIKE_DELAY - back]
        return despike(x[lo:b + SPIKE_DELAY], near)[a - lo:b - lo]

    def _rebuild(self) -> None:
        """The arms' residuals in reach after the last frame, as push would have kept them."""
        end = self.received
        for arm, col in zip(self.arms, self.raw, strict=True):
            first = end - len(col)  # the frame of col[0] (negative: the padding)
            recent: deque[tuple[int, float]] = deque(maxlen=LEVEL_COUNT)
            for h in range(max(end - 1 - LEVEL_REACH, 0), end):
                a, b, c, d = col[h - 3 - first:h + 1 - first]
                r = abs((((d - 3.0 * c) + 3.0 * b) - a) / RESIDUAL_NORM)
                if r == r:
                    recent.append((h, r))
            arm.recent = deque(recent)
            arm.ordered = sorted(r for _, r in recent)
        self._stale = False

    def flush(self) -> list[tuple[float, float]]:
        """The despiked frames not yet returned (samples beyond the stream are missing)."""
        out = []
        lv = self.level[-1] if self.level else (LEVEL_PRIOR, LEVEL_PRIOR)
        cl, cr = self.raw[0][-5:], self.raw[1][-5:]
        first = self.received - len(cl)  # the frame of cl[0]
        for s in range(self.decided, self.received):
            while first < s - SPIKE_DELAY:
                cl.append(math.nan)
                cr.append(math.nan)
                del cl[0], cr[0]
                first += 1
            out.append((_decide(cl, lv[0]), _decide(cr, lv[1])))
        self.decided = self.received
        return out

    def level_at(self, h: int) -> tuple[float, float]:
        return self.level[h - self.level_start]

    def levels_at(self, a: int, b: int) -> list[tuple[float, float]]:
        """``[level_at(min(h, received - 1)) for h in range(a, b)]``, as slices."""
        top = self.received - 1
        out = self.level[a - self.level_start:min(b, top + 1) - self.level_start]
        if b > top + 1:
            out += [self.level[top - self.level_start]] * (b - max(a, top + 1))
        return out

    def trim(self, keep_from: int) -> None:
        """Forget the levels of frames before ``keep_from``."""
        drop = keep_from - self.level_start
        if drop > 0:
            del self.level[:drop]
            self.level_start = keep_from


# Every fit reproduces a straight line exactly and its weights sum to 1, so for any line L,
# ref - L(0) = sum of w_i (x_i - L(o_i)); hence |ref - x| <= _TRIPLE_GAIN x max |x_i - L(o_i)|
# for the line L through x with the slope of the nearest neighbours: when that bound is within
# the limit the sample cannot be a spike, and the live path need not fit (the same decision).
_TRIPLE_GAIN = max(sum(abs(w) for w in fit[0]) for fit in _TRIPLE_FITS)


def _decide(col: list[float], level: float) -> float:
    """The final value of the middle sample of the five ``col`` (the rule of :func:`despike`)."""
    a, b, value, c, d = col
    if value != value:
        return value
    limit = SPIKE_K * level
    limit = limit if limit > SPIKE_FLOOR else SPIKE_FLOOR
    slope = (c - b) * 0.5
    bound = max(abs(a - value + 2.0 * slope), abs(b - value + slope), abs(c - value - slope),
                abs(d - value - 2.0 * slope))
    if bound == bound and _TRIPLE_GAIN * bound * (1.0 + 1e-9) + 1e-9 < limit:
        return value  # all four neighbours valid (else bound is NaN) and no fit can be that far
    near = (a, b, c, d)
    gone = (a != a, b != b, c != c, d != d)
    missing = gone.count(True)  # (not a sum: numpy's bools, from numpy floats, add as "or")
    if not missing:  # the best of the four triples
        ref, best = math.nan, math.inf
        for k in range(len(TRIPLES)):
            line, ssr = _triple(near, k)
            if ssr < best:  # NaN never is
                ref, best = line, ssr
    elif missing == 1:  # the one triple without it (TRIPLES[k] leaves neighbour k out): its
        k = gone.index(True)  # line's value, as _triple makes it
        (wa, wb, wc), _ = _TRIPLE_FITS[k]
        i, j, m = TRIPLES[k]
        ref = wa * near[i] + wb * near[j] + wc * near[m]
    elif missing == 2:  # two valid neighbours: the line through them (the pair's only finite one)
        ref = _pair(near, _PAIR_OF_GONE[gone])
    else:  # fewer: no reference
        return value
    return math.nan if abs(value - ref) > limit else value


def measured(raw: np.ndarray, despiking: bool, lookahead: int) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 2)`` raw -> the stream a cleaner's stages see (despiked when ``despiking``) and the
    level each row v gets: the one after raw frame v + ``lookahead`` (the newest it can know),
    or after the last frame near the end."""
    stream, level = measured_levels(raw, despiking)
    return stream, level_after(level, lookahead)


def measured_levels(raw: np.ndarray, despiking: bool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`measured` with the level after every raw frame (unshifted)."""
    x = np.asarray(raw, dtype=np.float64).reshape(-1, 2)
    level = levels(x)
    return (despike(x, level) if despiking else x), level


def level_after(level: np.ndarray, lookahead: int) -> np.ndarray:
    """Row v's level: the one after frame v + ``lookahead``, or after the last frame."""
    n = len(level)
    return level[np.minimum(np.arange(n) + lookahead, n - 1)]
