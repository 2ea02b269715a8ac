"""Network input windows, shared by training, batch cleaning and the streaming cleaner.

Time layout (30 fps frames). The gap stage's output for frame v may use input up to v + GAP_LOOKAHEAD;
the noise stage's output for frame u uses gap outputs u - 4 .. u + 4; so the cleaned value of frame u
is known when frame u + LATENCY arrives (16 + 4 = 20 frames, 0.67 s at 30 fps).

Outside the stream (before frame 0, after the last frame) every sample is missing. This one rule
makes batch cleaning and streaming give the same numbers on every frame, first and last included.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

GAP_LOOKAHEAD = 16  # frames of future the gap stage sees
NOISE_HALF = 4  # the noise stage sees 4 gap outputs each side
LATENCY = GAP_LOOKAHEAD + NOISE_HALF  # frames between a frame's arrival and its cleaned value
PAPER_STRIDE = 4  # the paper's gap network samples every 4th frame: t-16, t-12, ..., t+16
PAPER_TAPS = 9
NEUTRAL_ANGLE = 20.0  # deg: what an input with no valid sample at all reads as (relaxed arm)


def noise_windows(gap_out: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """``(n, k)`` gap-stage outputs -> ``(n, 2*NOISE_HALF+1, k)`` windows, edges held.

    The gap stage has an output for every frame of the stream, so beyond the stream's ends the
    nearest output is repeated (the streaming cleaner does the same when it flushes). ``dtype``:
    of the windows (batch cleaning's float32: the kernel's, read without a conversion).
    """
    g = np.asarray(gap_out, dtype=dtype)
    padded = np.concatenate([np.repeat(g[:1], NOISE_HALF, 0), g, np.repeat(g[-1:], NOISE_HALF, 0)])
    return np.moveaxis(sliding_window_view(padded, 2 * NOISE_HALF + 1, axis=0), -1, 1)


def noise_windows_at(gap_out: np.ndarray, rows: np.ndarray, dtype: type = np.float64
                     ) -> np.ndarray:
    """``noise_windows(gap_out, dtype)[rows]``, made for those rows only."""
    index = np.clip(np.asarray(rows)[:, None] + np.arange(-NOISE_HALF, NOISE_HALF + 1), 0,
                    len(gap_out) - 1)
    return np.asarray(gap_out, dtype=dtype)[index]


def prev_next_valid(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the last valid sample at or before i (-1: none) and the first at or after (len: none)."""
    n = len(valid)
    idx = np.arange(n)
    prev = np.maximum.accumulate(np.where(valid, idx, -1))
    nxt = np.minimum.accumulate(np.where(valid, idx, n)[::-1])[::-1]
    return prev, nxt


def bounded_interpolation_windows(raw: np.ndarray, offsets: np.ndarray,
                                  lookahead: int = GAP_LOOKAHEAD, rows: np.ndarray | None = None
                                  ) -> np.ndarray:
    """See :func:`_bounded`; the windows only."""
    return _bounded(raw, offsets, lookahead, rows)[0]


def _bounded(raw: np.ndarray, offsets: np.ndarray, lookahead: int = GAP_LOOKAHEAD,
             rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` raw -> ``(len(rows), len(offsets))``: samples v + offsets around output frames v.

    What a live cleaner can know: for output frame v (computed when frame v + lookahead arrives) a
    missing sample is interpolated linearly between its valid neighbours when the next valid one is
    at or before v + lookahead; otherwise the last valid value is held (or the first later one, when
    there is none before). Only samples from v - reach(offsets) on count (see :func:`reach`), so a
    live cleaner needs a bounded history; with no valid sample in reach at all a sample reads
    NEUTRAL_ANGLE. Samples outside the stream are missing. ``rows`` (default: all frames) selects
    the output frames, so the streaming cleaner computes one row with this same code. Returns the
    windows and where they hold a known (valid, in-reach) sample.
    """
    if rows is not None:
        ext, valid, prev, nxt, pad, offsets, back = _extended(raw, offsets, lookahead)
        return _bounded_rows(ext, valid, prev, nxt, np.asarray(rows, dtype=np.int64) + pad,
                             offsets, lookahead, back, len(ext) - pad - 1)
    steady, valid, pad, fix = _steady(raw, offsets, lookahead)
    offsets = np.asarray(offsets, dtype=np.int64)
    span, step, start = int(offsets[-1] - offsets[0]) + 1, _step(offsets), pad + int(offsets[0])
    n = len(steady) - 2 * pad
    values = sliding_window_view(steady, span)[start:start + n, ::step].copy()
    values[fix[0], fix[1]] = fix[2]
    return values, sliding_window_view(valid, span)[start:start + n, ::step].copy()


def _step(offsets: np.ndarray) -> int:
    """The spacing of evenly spaced ``offsets`` (an error otherwise)."""
    step = int(offsets[1] - offsets[0]) if len(offsets) > 1 else 1
    if len(offsets) > 1 and not np.array_equal(np.diff(offsets), np.full(len(offsets) - 1, step)):
        raise ValueError("offsets must be evenly spaced")
    return step


def _extended(raw: np.ndarray, offsets: np.ndarray, lookahead: int) -> tuple:
    """The stream with ``pad`` missing samples before and after it (more than any window reaches),
    where it is valid, each sample's last and next valid sample, pad, the offsets (int64) and the
    reach."""
    x = np.asarray(raw, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.int64)
    _step(offsets)
    back = reach(offsets)
    pad = int(max(back, lookahead, np.abs(offsets).max())) + 1
    ext = np.concatenate([np.full(pad, np.nan), x, np.full(pad, np.nan)])
    valid = np.isfinite(ext)
    prev, nxt = prev_next_valid(valid)
    return ext, valid, prev, nxt, pad, offsets, back


def _steady(raw: np.ndarray, offsets: np.ndarray, lookahead: int
            ) -> tuple[np.ndarray, np.ndarray, int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """:func:`_bounded` of every frame as parts no window is made of yet: the extended stream
    (``pad`` samples each side) with every missing sample at its "steady" fill, where it is valid,
    ``pad``, and the window entries that differ from the steady fill (output frame, tap, value).

    Every sample of a window lies at or after v - back (back >= -offsets[0]), so a window holds
    its valid samples as they are; a missing one reads its gap's fill: the same for every window
    that sees the gap's ends as the stream has them (its steady fill, one per sample), except
    where its next valid sample lies beyond the window's lookahead or its last valid one before
    the window's reach. Those few entries (about one per gap sample) are the corrections."""
    ext, valid, prev, nxt, pad, offsets, back = _extended(raw, offsets, lookahead)
    step = _step(offsets)
    last = len(ext) - pad - 1
    miss = np.flatnonzero(~valid)
    p, q = prev[miss], nxt[miss]
    steady = ext.copy()
    steady[miss] = _fill(ext, valid, p, q, miss, p >= 0, q <= last)
    taps, o0 = len(offsets), int(offsets[0])
    # window taps k (offset o0 + k step) at which sample s's gap ends are not as in the steady
    # fill: k < k_a (its last valid sample out of reach), k >= k_b (its next one out of view)
    k_a = np.where(p >= 0, np.clip(-((o0 + back + p - miss) // step), 0, taps), 0)
    k_b = np.where(q <= last, np.clip((lookahead - (q - miss) - o0) // step + 1, 0, taps), taps)
    k_b = np.maximum(k_b, k_a)
    count_a, count_b = k_a, taps - k_b
    s = np.concatenate([np.repeat(miss, count_a), np.repeat(miss, count_b)])
    k = np.concatenate([_ranks(count_a), _ranks(count_b) + np.repeat(k_b, count_b)])
    v = s - (o0 + k * step)  # the output frames of those entries, in extended indices
    inside = (v >= pad) & (v <= last)
    v, s, k = v[inside], s[inside], k[inside]
    fixed = _missing_values(ext, valid, prev, nxt, v, s, lookahead, back, last)
    return steady, valid, pad, (v - pad, k, fixed)


class StreamWindows:
    """The windows of both arms of every frame of a stream ``(n, 2)`` (:func:`_bounded` at
    ``offsets``), made a block of output frames at a time: the same values as
    :func:`masked_windows` and :func:`paper_gap_inputs` (tested), from one interleaved
    ``(frames, 4)`` copy of the stream (both arms' steady fill, then 1.0 where missing) that the
    rows of a block are strided views of, plus the few corrected entries. Batch cleaning takes
    its blocks from one of these instead of computing every block's windows from scratch."""

    def __init__(self, raw: np.ndarray, offsets: np.ndarray, lookahead: int,
                 dtype: type = np.float64) -> None:
        x = np.asarray(raw, dtype=np.float64).reshape(len(raw), 2)
        offsets = np.asarray(offsets, dtype=np.int64)
        parts = [_steady(x[:, k], offsets, lookahead) for k in (0, 1)]
        pad = parts[0][2]
        self.stream = np.empty((len(x) + 2 * pad, 4), dtype=dtype)
        rows, taps, arms, values = [], [], [], []
        for k, (steady, valid, _, (v, tap, value)) in enumerate(parts):
            self.stream[:, k] = steady
            self.stream[:, 2 + k] = ~valid
            rows.append(v)
            taps.append(tap)
            arms.append(np.full(len(v), k))
            values.append(value)
        order = np.argsort(np.concatenate(rows), kind="stable")
        self.fix_rows = np.concatenate(rows)[order]
        self.fix_taps, self.fix_arms = np.concatenate(taps)[order], np.concatenate(arms)[order]
        self.fix_values = np.concatenate(values)[order]
        self.first, self.step, self.taps = pad + int(offsets[0]), _step(offsets), len(offsets)

    def _view(self, a: int, b: int) -> tuple[np.ndarray, slice]:
        """Output frames a..b-1: their windows as a strided view ``(b - a, taps, 4)`` of the
        stream (not a copy) and the range of their corrections."""
        frame, channel = self.stream.strides
        view = np.lib.stride_tricks.as_strided(self.stream[self.first + a:],
                                               (b - a, self.taps, 4),
                                               (frame, frame * self.step, channel), writeable=False)
        lo, hi = np.searchsorted(self.fix_rows, (a, b))
        return view, slice(int(lo), int(hi))

    def masked(self, a: int, b: int) -> np.ndarray:
        """:func:`masked_windows` of output frames a..b-1 ``(b - a, taps, 4)``."""
        view, fix = self._view(a, b)
        out = view.copy()
        out[self.fix_rows[fix] - a, self.fix_taps[fix], self.fix_arms[fix]] = self.fix_values[fix]
        return out

    def masked_rows(self, rows: np.ndarray) -> np.ndarray:
        """:func:`masked_windows` of the output frames ``rows`` (ascending) ``(len, taps, 4)``."""
        rows = np.asarray(rows, dtype=np.int64)
        if len(rows) == 0:
            return np.zeros((0, self.taps, 4), dtype=self.stream.dtype)
        view, fix = self._view(int(rows[0]), int(rows[-1]) + 1)
        out = view[rows - rows[0]]
        fix_rows = self.fix_rows[fix]
        at = np.searchsorted(rows, fix_rows)
        hit = rows[np.minimum(at, len(rows) - 1)] == fix_rows
        out[at[hit], self.fix_taps[fix][hit], self.fix_arms[fix][hit]] = self.fix_values[fix][hit]
        return out

    def paper(self, a: int, b: int) -> np.ndarray:
        """:func:`paper_gap_inputs` of output frames a..b-1 ``(2, b - a, 2 taps)``."""
        view, fix = self._view(a, b)
        taps = self.taps
        out = np.empty((2, b - a, 2 * taps), dtype=self.stream.dtype)
        for target in (0, 1):
            out[target, :, :taps] = view[:, :, target]
            out[target, :, taps:] = view[:, :, 1 - target]
        rows, tap, arm = self.fix_rows[fix] - a, self.fix_taps[fix], self.fix_arms[fix]
        out[0, rows, tap + taps * arm] = self.fix_values[fix]
        out[1, rows, tap + taps * (1 - arm)] = self.fix_values[fix]
        return out


def _ranks(counts: np.ndarray) -> np.ndarray:
    """0, 1, .. counts[i] - 1 for each i in turn (the index within each group of a np.repeat)."""
    total = int(counts.sum())
    return np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)


def _fill(ext: np.ndarray, valid: np.ndarray, p: np.ndarray, q: np.ndarray, s: np.ndarray,
          has_p: np.ndarray, has_q: np.ndarray) -> np.ndarray:
    """A missing sample s between valid samples p and q: interpolated where both ends count, else
    the one that does, else NEUTRAL_ANGLE."""
    safe = np.where(valid, ext, 0.0)
    xp, xq = safe[np.clip(p, 0, None)], safe[np.clip(q, None, len(ext) - 1)]
    both = (p >= 0) & (q < len(ext))
    w = np.where(both, (s - p) / np.where(both, np.maximum(q - p, 1), 1), 0.0)
    interp = xp + w * (xq - xp)
    return np.where(has_p & has_q, interp, np.where(has_p, xp, np.where(has_q, xq, NEUTRAL_ANGLE)))


def _missing_values(ext: np.ndarray, valid: np.ndarray, prev: np.ndarray, nxt: np.ndarray,
                    v: np.ndarray, s: np.ndarray, lookahead: int, back: int, last: int) -> np.ndarray:
    """What the windows of output frames ``v`` read at their missing samples ``s`` (extended
    indices, broadcast together): interpolated when the last valid sample is in reach (at or after
    v - back) and the next in view (at or before v + lookahead, within the stream), else the one of
    them there is, else NEUTRAL_ANGLE."""
    p, q = prev[s], nxt[s]
    return _fill(ext, valid, p, q, s, p >= v - back, q <= np.minimum(v + lookahead, last))


def _bounded_rows(ext: np.ndarray, valid: np.ndarray, prev: np.ndarray, nxt: np.ndarray,
                  v: np.ndarray, offsets: np.ndarray, lookahead: int, back: int, last: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_bounded` for a few output frames ``v`` (extended indices): the same rule, evaluated
    only at their samples."""
    s = v[:, None] + offsets
    out = _missing_values(ext, valid, prev, nxt, v[:, None], s, lookahead, back, last)
    known = valid[s] & (s >= (v - back)[:, None])
    return np.where(known, ext[s], out), known


HOLD_FRAMES = 32  # how far before its window a held value may come from (bounds live history)


def reach(offsets: np.ndarray) -> int:
    """Frames before an output frame that its window may depend on."""
    return int(max(0, -int(np.min(offsets)))) + HOLD_FRAMES


def bounded_row(col: list[float], v: int, offsets: tuple[int, ...],
                lookahead: int = GAP_LOOKAHEAD) -> tuple[list[float], list[float]]:
    """:func:`_bounded` for the one output frame ``v`` of a plain list ``col`` (the live path).

    The same rules and the same float operations in the same order as the numpy code (so the
    values are identical, bit for bit: ``tests/test_streaming.py``), in plain Python, because on one
    row of a short history every numpy call costs more than the arithmetic. ``col`` is the stream
    so far (its last item is the stream's last frame), NaN = missing; indices outside it are missing;
    ``offsets`` increase evenly. Returns the window's values and, per sample, 1.0 where it is
    missing (not a known sample).
    """
    n = len(col)
    first, last = v + offsets[0], v + offsets[-1]
    step = offsets[1] - offsets[0] if len(offsets) > 1 else 1
    if first >= 0 and last < n:
        values = col[first:last + 1:step]
    else:
        values = [col[s] if 0 <= s < n else math.nan for s in range(first, last + 1, step)]
    missing = [0.0 if x == x else 1.0 for x in values]
    if 1.0 not in missing:
        return values, missing
    lower = v - max(0, -offsets[0]) - HOLD_FRAMES  # v - reach(offsets): the oldest usable sample
    cutoff = min(v + lookahead, n - 1)  # the newest sample an interpolation may reach
    none = lower - 1
    p = none  # the last valid sample before the current one (none: none in reach)
    q = none  # the first valid sample after it (cutoff + 1: none); searched again once passed
    done = max(lower, 0) - 1  # every sample up to here has been looked at for p
    for i, m in enumerate(missing):
        if not m:
            continue
        s = first + i * step
        j = (s if s < n else n) - 1
        while j > done:  # each sample is looked at once for p, and once for q
            if col[j] == col[j]:
                p = j
                break
            j -= 1
        if s > done:
            done = s if s < n else n - 1
        if q <= s:
            q = s + 1 if s >= -1 else 0
            while q <= cutoff and col[q] != col[q]:
                q += 1
        if p > none:
            if q <= cutoff:
                xp = col[p]
                values[i] = xp + (s - p) / (q - p) * (col[q] - xp)
            else:
                values[i] = col[p]
        elif q <= cutoff:
            values[i] = col[q]
        else:
            values[i] = NEUTRAL_ANGLE
    return values, missing


class LiveWindow:
    """:func:`bounded_row` of both arms for consecutive output frames of a growing stream (the
    live path), as one ``(frames, 4)`` float32 block (values, then 1.0 where missing) that is
    kept up to date instead of recomputed: when frame v + lookahead arrives, the window of frame
    v differs from frame v - 1's only in the new sample, in the gap the new sample closes (its
    missing samples now interpolated) and in the gap whose last valid sample just fell out of
    reach (now read from its end). The same float operations as bounded_row, so the same values
    (``tests/test_windows.py``); any other call (the first, or after frames came in a block)
    starts again from bounded_row. The history must hold the frame before the reach."""

    _NONE = -(1 << 62)  # "no valid sample": before any frame

    def __init__(self, offsets: tuple[int, ...], lookahead: int, capacity: int = 1024) -> None:
        if offsets[-1] > lookahead:
            raise ValueError("a live window cannot reach past the newest frame")
        self.first, self.span = offsets[0], offsets[-1] - offsets[0] + 1
        self.dense = tuple(range(offsets[0], offsets[-1] + 1))
        self.back = max(0, -offsets[0]) + HOLD_FRAMES  # v - back: the oldest usable sample
        self.lookahead = lookahead
        self.buf = np.zeros((max(capacity, 4 * self.span), 4), dtype=np.float32)
        self.start = 0  # the frame of buf row 0
        self.v: int | None = None  # the output frame whose window the block holds
        self.last_valid = [self._NONE, self._NONE]  # per arm: the newest valid frame

    def rows(self, cols: tuple[list[float], list[float]], col_start: int, v: int) -> np.ndarray:
        """The ``(span, 4)`` window of output frame ``v`` (frames v + offsets[0] .. + offsets[-1],
        every frame) of the stream ``cols`` (both arms' history, item 0 is frame col_start, the
        last the newest frame)."""
        n = col_start + len(cols[0])
        if self.v == v - 1 and v + self.lookahead == n - 1 and (
                col_start == 0 or v - self.back - 1 >= col_start):
            self._advance(cols, col_start, v, n - 1)
        else:
            self._rebuild(cols, col_start, v, n)
        self.v = v
        a = v + self.first - self.start
        return self.buf[a:a + self.span]

    def unseen(self, v: int) -> bool:
        """No known sample of either arm in frame v's window and both read NEUTRAL_ANGLE."""
        a = v + self.first
        return (self.last_valid[0] < a and self.last_valid[1] < a
                and self.buf[v - self.start, 0] == NEUTRAL_ANGLE
                and self.buf[v - self.start, 1] == NEUTRAL_ANGLE)

    def _rebuild(self, cols: tuple[list[float], list[float]], col_start: int, v: int, n: int
                 ) -> None:
        self.start = v + self.first
        for k, col in enumerate(cols):
            values, missing = bounded_row(col, v - col_start, self.dense, self.lookahead)
            self.buf[:self.span, k] = values
            self.buf[:self.span, 2 + k] = missing
            j = min(len(col) - 1, v - col_start + self.lookahead)  # the window's newest frame
            while j >= 0 and col[j] != col[j]:
                j -= 1
            self.last_valid[k] = col_start + j if j >= 0 else self._NONE

    def _advance(self, cols: tuple[list[float], list[float]], col_start: int, v: int, t: int
                 ) -> None:
        """Frame t = v + lookahead arrived: the window of v from that of v - 1."""
        first = v + self.first  # the window's first frame
        if t - self.start >= len(self.buf):  # out of room: move the window to the front
            a = first - self.start
            self.buf[:t - first] = self.buf[a:a + t - first]
            self.start = first
        lower = v - self.back
        buf, start = self.buf, self.start
        for k, col in enumerate(cols):
            x = col[t - col_start]
            last = self.last_valid[k]
            if x == x:
                buf[t - start, k] = x
                buf[t - start, 2 + k] = 0.0
                if last < t - 1:  # it ends a gap: its samples in view are interpolated now
                    s0 = max(last + 1, first)
                    if last >= lower:
                        xp = col[last - col_start]
                        buf[s0 - start:t - start, k] = [xp + (s - last) / (t - last) * (x - xp)
                                                        for s in range(s0, t)]
                    else:
                        buf[s0 - start:t - start, k] = x
                self.last_valid[k] = t
            else:
                buf[t - start, k] = col[last - col_start] if last >= lower else NEUTRAL_ANGLE
                buf[t - start, 2 + k] = 1.0
            p = lower - 1  # a valid sample that just fell out of reach: its gap reads its end
            if p >= 0 and col[p - col_start] == col[p - col_start] \
                    and col[p + 1 - col_start] != col[p + 1 - col_start]:
                q = p + 1
                while q <= t and col[q - col_start] != col[q - col_start]:
                    q += 1
                s0 = max(p + 1, first)
                if s0 < q:
                    buf[s0 - start:q - start, k] = col[q - col_start] if q <= t else NEUTRAL_ANGLE


PAPER_OFFSETS = (np.arange(PAPER_TAPS) - PAPER_TAPS // 2) * PAPER_STRIDE  # -16, -12, ..., 16


def masked_offsets(past: int, future: int = GAP_LOOKAHEAD) -> np.ndarray:
    return np.arange(-past, future + 1)


def masked_windows(raw: np.ndarray, past: int, future: int = GAP_LOOKAHEAD,
                   rows: np.ndarray | None = None, dtype: type = np.float64) -> np.ndarray:
    """The default model's gap-stage input ``(len(rows), past + 1 + future, 4)`` for ``(n, 2)`` raw.

    Channels 0-1: both elbows, bounded-interpolated as above (dense, every frame from v - past to
    v + future); channels 2-3: 1.0 where that sample is missing. Frame v sits at index ``past``.
    ``dtype``: of the result (the kernel's float32 saves it a conversion).
    """
    offsets = masked_offsets(past, future)
    if rows is None:
        return StreamWindows(raw, offsets, future, dtype).masked(0, len(raw))
    x = np.asarray(raw, dtype=np.float64).reshape(len(raw), 2)
    out = np.empty((len(rows), len(offsets), 4), dtype=dtype)
    for k in range(2):
        values, known = _bounded(x[:, k], offsets, future, rows)
        out[:, :, k] = values
        out[:, :, 2 + k] = ~known  # 1.0 where the sample is missing (or outside the stream)
    return out


def paper_gap_inputs(raw: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """``(n, 2)`` raw -> ``(2, len(rows), 18)``: per target side, its 9 samples then the other's.

    Index 0 is the left elbow as target; index 1 is the right elbow with the inputs mirrored (the
    right elbow in the target slots, the left in the opposite slots), which is how one network
    trained on the left elbow cleans both.
    """
    if rows is None:
        return StreamWindows(raw, PAPER_OFFSETS, GAP_LOOKAHEAD).paper(0, len(raw))
    left = bounded_interpolation_windows(raw[:, 0], PAPER_OFFSETS, rows=rows)
    right = bounded_interpolation_windows(raw[:, 1], PAPER_OFFSETS, rows=rows)
    return np.stack([np.concatenate([left, right], 1), np.concatenate([right, left], 1)])


BRIDGE_FADE = 6  # frames over which a bridge fades in from the output before it (0.2 s)
BRIDGE_BACK = 48  # frames before a bridge's start its gap's last valid sample may lie
BRIDGE_SLOPE = 2  # frames beyond each end of a gap over which a curved bridge reads its end slopes
BRIDGE_BINS = (6, 15, 25)  # missing frames: upper edges of the gap-length bins of
# a curved bridge's damping factors (one more bin for longer gaps)
BRIDGE_HISTORY = BRIDGE_BACK + 1 + BRIDGE_SLOPE  # raw frames before an output frame a bridge reads


BRIDGE_LEVELS = (1.0, 2.5)  # deg: upper edges of the jitter-level bins a model may have its
# damping factors for (one more bin above): noisy end slopes call for less bend


def bridge_bin(missing_frames: np.ndarray | int) -> np.ndarray | int:
    """Index of the gap-length bin (BRIDGE_BINS) of a gap of ``missing_frames`` frames."""
    return np.searchsorted(BRIDGE_BINS, missing_frames, side="left")


def curve_index(missing_frames: np.ndarray, level: np.ndarray | None) -> np.ndarray:
    """Index of a damping factor: the gap-length bin, plus len(BRIDGE_BINS) + 1 times the
    jitter-level bin (BRIDGE_LEVELS) of ``level`` when the factors are per level too."""
    index = np.asarray(bridge_bin(missing_frames))
    if level is None:
        return index
    return index + (len(BRIDGE_BINS) + 1) * np.searchsorted(BRIDGE_LEVELS, level, side="right")


def curve_sizes() -> tuple[int, int]:
    """How many damping factors a curve has: per gap length, or per gap length and level."""
    per_gap = len(BRIDGE_BINS) + 1
    return per_gap, per_gap * (len(BRIDGE_LEVELS) + 1)


def _hermite(s: np.ndarray | float, dm0: np.ndarray | float, dm1: np.ndarray | float
             ) -> np.ndarray | float:
    """The cubic Hermite curve's offset from the chord at ``s`` in [0, 1], per unit gap length, for
    end slopes that exceed the chord's by ``dm0`` and ``dm1`` (one formula for both paths)."""
    return s * (1.0 - s) * (1.0 - s) * dm0 + s * s * (s - 1.0) * dm1


def _runs(valid: np.ndarray, lookahead: int) -> tuple[np.ndarray, ...]:
    """The bridged samples of one column: their indices u, the frame a before their run, the gap's
    last valid sample p (-1: none) and next valid sample q, and whether p is a usable start (there
    is one, at most BRIDGE_BACK frames before a)."""
    n = len(valid)
    idx = np.arange(n)
    prev, nxt = prev_next_valid(valid)
    run = ~valid & (nxt < n) & (nxt - idx <= lookahead)  # contiguous = the same gap
    starts = run & ~np.concatenate([[False], run[:-1]])
    a = np.maximum.accumulate(np.where(starts, idx, -1)) - 1  # just before the run
    run &= a >= 0
    a, p = a[run], prev[run]
    return idx[run], a, p, nxt[run], (p >= 0) & (a - p <= BRIDGE_BACK)


def _end_slopes(x: np.ndarray, valid: np.ndarray, u: np.ndarray, p: np.ndarray, q: np.ndarray,
                lookahead: int) -> tuple[np.ndarray, np.ndarray]:
    """The slopes (deg/frame, NaN: none) into a gap at p and out of it at q: from the valid sample
    farthest from the end within BRIDGE_SLOPE frames outside it, after q only one that output
    frame u can know (at most ``lookahead`` frames ahead)."""
    n = len(x)
    m0, m1 = np.full(len(u), np.nan), np.full(len(u), np.nan)
    horizon = np.minimum(u + lookahead, n - 1)
    for j in range(1, BRIDGE_SLOPE + 1):  # a farther sample overrides a nearer one
        t = p - j
        ok = (p >= 0) & (t >= 0) & valid[np.clip(t, 0, n - 1)]
        m0 = np.where(ok, (x[p] - x[np.clip(t, 0, n - 1)]) / j, m0)
        t = q + j
        ok = (t <= horizon) & valid[np.clip(t, 0, n - 1)]
        m1 = np.where(ok, (x[np.clip(t, 0, n - 1)] - x[q]) / j, m1)
    return m0, m1


def _slope_excess(x: np.ndarray, valid: np.ndarray, u: np.ndarray, p: np.ndarray, q: np.ndarray,
                  lookahead: int) -> tuple[np.ndarray, np.ndarray]:
    """How much the end slopes (:func:`_end_slopes`) exceed the chord's; 0 where there is none."""
    m0, m1 = _end_slopes(x, valid, u, p, q, lookahead)
    chord = (x[q] - x[p]) / (q - p)
    return np.where(np.isnan(m0), 0.0, m0 - chord), np.where(np.isnan(m1), 0.0, m1 - chord)


def bridge_curve_terms(raw: np.ndarray, lookahead: int = LATENCY, level: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For fitting a curved bridge's damping factors on one column ``raw`` ``(n,)``: the bridged
    samples (those whose gap's last valid sample is known), their straight line, the curve's
    offset from it at damping 1, and their factor's index (:func:`curve_index`, with the level
    ``(n,)`` of each frame when given); the bridge adds damping x offset."""
    x = np.asarray(raw, dtype=np.float64)
    valid = np.isfinite(x)
    u, a, p, q, has_p = _runs(valid, lookahead)
    u, a, p, q = u[has_p], a[has_p], p[has_p], q[has_p]
    xp, xq = x[p], x[q]
    s = (u - p) / (q - p)
    dm0, dm1 = _slope_excess(x, valid, u, p, q, lookahead)
    index = curve_index(q - p - 1, None if level is None else level[a + 1])
    return u, xp + s * (xq - xp), (q - p) * _hermite(s, dm0, dm1), index


def bridge_gaps(raw: np.ndarray, cleaned: np.ndarray, limits: tuple[float, float],
                lookahead: int = LATENCY, curve: tuple[float, ...] = (),
                level: np.ndarray | None = None) -> np.ndarray:
    """``cleaned`` ``(n, k)`` with every missing sample whose gap ends at most ``lookahead`` frames
    later (within the stream) drawn on the straight line between the gap's ends, clipped to
    ``limits``; with ``curve`` (a damping factor per gap-length bin, BRIDGE_BINS) on a cubic
    Hermite curve instead, whose end slopes are the measured ones damped toward the line's.

    With a latency of ``lookahead`` frames such a gap's end is known when the sample is output;
    measured on everyday motion (docs/model_experiments.md) the line fills it better than the
    networks, and the curve, which keeps the motion's speed into and out of the gap, better than
    the line. The slope out of the gap is read from what the output frame can know, so it may
    change while the gap's end is in view. Where a long gap's first part was the networks' guess,
    the bridge fades in over BRIDGE_FADE frames from the output just before the run of bridged
    samples, so the output does not jump; where the gap began more than BRIDGE_BACK frames before
    the run (or before the stream), a line starts at that output instead. A run at frame 0 has no
    output before it and is left as it is. With a damping factor per gap length and jitter level
    (:func:`curve_sizes`), a run takes the factor of the level ``(n, k)`` of its first sample.
    :class:`LiveBridge` gives the same values, one frame at a time.
    """
    x = np.asarray(raw, dtype=np.float64).reshape(len(cleaned), -1)
    out = np.array(cleaned, dtype=np.float64).reshape(len(cleaned), -1)
    damping = np.asarray(curve, dtype=np.float64)
    for k in range(x.shape[1]):
        valid = np.isfinite(x[:, k])
        u, a, p, q, has_p = _runs(valid, lookahead)
        anchor, xq = out[a, k], x[q, k]
        xp = x[np.where(has_p, p, q), k]
        line_u = xp + (u - p) / (q - p) * (xq - xp)
        line_a = xp + (a - p) / (q - p) * (xq - xp)
        if len(damping):
            w = np.flatnonzero(has_p)
            uw, pw, qw = u[w], p[w], q[w]
            dm0, dm1 = _slope_excess(x[:, k], valid, uw, pw, qw, lookahead)
            by_level = None if len(damping) == curve_sizes()[0] else level[a[w] + 1, k]
            scale = damping[curve_index(qw - pw - 1, by_level)] * (qw - pw)
            line_u[w] += scale * _hermite((uw - pw) / (qw - pw), dm0, dm1)
            line_a[w] += scale * _hermite((a[w] - pw) / (qw - pw), dm0, dm1)
        faded = line_u + (anchor - line_a) * np.maximum(0.0, 1.0 - (u - a) / BRIDGE_FADE)
        from_anchor = anchor + (u - a) / (q - a) * (xq - anchor)
        out[u, k] = np.clip(np.where(has_p, faded, from_anchor), *limits)
    return out.reshape(np.shape(cleaned))


class LiveBridge:
    """:func:`bridge_gaps` one output frame at a time (the streaming cleaner), with the same float
    operations, so the same values bit for bit. Per arm it keeps the current run's start: the
    frame before it, the output there, the gap's last valid sample and the slope into it."""

    def __init__(self, limits: tuple[float, float], lookahead: int = LATENCY,
                 curve: tuple[float, ...] = ()) -> None:
        self.lookahead, self.limits, self.curve = lookahead, limits, tuple(float(d) for d in curve)
        self.by_level = len(self.curve) > curve_sizes()[0]  # factors per jitter level too
        self.runs: list[tuple[int, float, int, float, float, int] | None] = [None, None]
        self.last = [math.nan, math.nan]  # the last output of each arm

    def apply(self, col: list[float], v: int, frame: int, value: float, arm: int,
              level: float = math.nan) -> float:
        """The output of ``frame`` for ``arm``, given its cleaned ``value`` (and the arm's jitter
        level at ``frame``, for factors per level); ``frame`` is at index ``v`` of the raw history
        ``col``, which holds the ``lookahead`` frames after it (or ends with the stream) and the
        BRIDGE_HISTORY before it (or starts with the stream)."""
        if col[v] == col[v]:  # seen: no run
            self.runs[arm] = None
            self.last[arm] = value
            return value
        q, last = v + 1, len(col) - 1
        last = v + self.lookahead if v + self.lookahead < last else last
        while q <= last and col[q] != col[q]:
            q += 1
        if q > last:
            self.runs[arm] = None
        else:
            run = self.runs[arm]
            if run is None:
                run = self.runs[arm] = self._start(col, v, frame, arm, level)
            a, anchor, p, xp, m0, offset = run
            if a >= 0:
                qf, xq = frame + q - v, col[q]
                if p >= 0:
                    su, sa = (frame - p) / (qf - p), (a - p) / (qf - p)
                    line_u = xp + su * (xq - xp)
                    line_a = xp + sa * (xq - xp)
                    if self.curve:  # the curve's offsets from the line at frame and at a
                        dm0, dm1 = self._excess(col, q, last, p, xp, m0, qf, xq)
                        scale = self.curve[offset + bisect.bisect_left(BRIDGE_BINS, qf - p - 1)] \
                            * (qf - p)
                        line_u += scale * _hermite(su, dm0, dm1)
                        line_a += scale * _hermite(sa, dm0, dm1)
                    fade = 1.0 - (frame - a) / BRIDGE_FADE
                    line = line_u + (anchor - line_a) * (fade if fade > 0.0 else 0.0)
                else:
                    line = anchor + (frame - a) / (qf - a) * (xq - anchor)
                lo, hi = self.limits
                value = lo if line < lo else hi if line > hi else line
        self.last[arm] = value
        return value

    @staticmethod
    def _excess(col: list[float], q: int, last: int, p: int, xp: float, m0: float, qf: int,
                xq: float) -> tuple[float, float]:
        """How much the gap's end slopes exceed its chord (0 where a slope is unknown): the slope
        in ``m0``, the slope out read up to index ``last`` of ``col``."""
        m1 = math.nan
        for j in range(BRIDGE_SLOPE, 0, -1):  # the farthest valid sample it can know
            if q + j <= last and col[q + j] == col[q + j]:
                m1 = (col[q + j] - xq) / j
                break
        chord = (xq - xp) / (qf - p)
        return (0.0 if m0 != m0 else m0 - chord), (0.0 if m1 != m1 else m1 - chord)

    def _start(self, col: list[float], v: int, frame: int, arm: int, level: float
               ) -> tuple[int, float, int, float, float, int]:
        """A new run at ``frame`` (index ``v`` of ``col``): the frame before it and the output
        there, the gap's last valid sample within BRIDGE_BACK (frame -1: none), the slope into
        the gap (NaN: none) and where the factors of its jitter level start in the curve."""
        offset = (len(BRIDGE_BINS) + 1) * bisect.bisect_right(BRIDGE_LEVELS, level) \
            if self.by_level else 0
        j = v - 1
        while j >= 0 and j >= v - 1 - BRIDGE_BACK and col[j] != col[j]:
            j -= 1
        if not (j >= 0 and j >= v - 1 - BRIDGE_BACK):
            return frame - 1, self.last[arm], -1, math.nan, math.nan, offset
        m0 = math.nan
        for i in range(BRIDGE_SLOPE, 0, -1):  # the farthest valid sample it may read
            if j - i >= 0 and col[j - i] == col[j - i]:
                m0 = (col[j] - col[j - i]) / i
                break
        return frame - 1, self.last[arm], frame - v + j, col[j], m0, offset

    def apply_block(self, col: list[float], v: int, frame: int, values: np.ndarray, arm: int,
                    levels: np.ndarray | None = None) -> None:
        """:meth:`apply` for ``len(values)`` consecutive frames from ``frame`` (at index ``v`` of
        ``col``), in place, with the arm's ``levels`` at those frames (for factors per level);
        only the missing samples go through Python (a seen one just ends the run and becomes the
        last output)."""
        m = len(values)
        if m == 0:
            return
        missing = np.isnan(np.asarray(col[v:v + m], dtype=np.float64))
        for r in np.flatnonzero(missing).tolist():
            if r > 0:
                if not missing[r - 1]:
                    self.runs[arm] = None
                self.last[arm] = float(values[r - 1])
            level = math.nan if levels is None else float(levels[r])
            values[r] = self.apply(col, v + r, frame + r, float(values[r]), arm, level)
        if not missing[-1]:
            self.runs[arm] = None
        self.last[arm] = float(values[-1])
