"""The streaming cleaner: raw frames in, each frame's cleaned value LATENCY (20) frames later out.

When frame t arrives, the gap stage runs for frame t - 16 (its lookahead is now complete) and the
noise stage for frame t - 20 (its 4 gap outputs ahead are now known). A model that rejects spikes
first (``CleaningModel.despike``) sees each frame's despiked value 2 frames after it arrives, so
its gap stage looks 2 frames less ahead (:class:`~mocapfilter.models.noise.LiveNoise` does the
measuring and despiking one frame at a time). A model with a Kalman smoother for its seen samples
(``CleaningModel.kalman_q``) steps it with every despiked frame and outputs frame t - 20's
estimate from the 18 despiked frames after it (:class:`~mocapfilter.models.kalman.LiveKalman`).
At the end of the stream,
:meth:`StreamingCleaner.flush` computes the remaining frames as if missing samples followed. Every
stage uses the same rules as batch cleaning, on a bounded history, so the output equals
``CleaningModel.clean`` on the whole take (to float32 rounding), first and last frames included
(NaN where nothing can be estimated, as there). Frames may be pushed one at a time (live) or many
at once (fast replay): the result is the same, only cheaper per frame.

The history is kept in plain lists: one live frame updates its gap window in place
(:class:`~mocapfilter.models.windows.LiveWindow`) and runs each network's one-row function
(:meth:`CleaningModel.gap_row`, :meth:`CleaningModel.noise_row`, models/kernel.py), where numpy's
per-call overhead on arrays this small would cost more than the arithmetic; many frames at once go
through the vectorised batch window code. Both paths run the same float32 kernel, so they agree to
float32 rounding (KERNEL_TOLERANCE), not bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from mocapfilter.models import kalman
from mocapfilter.models.inference import (
    FLEXION_RANGE,
    CleaningModel,
    infinite_missing,
    near,
    network_frames,
    network_samples,
    noise_gated,
)
from mocapfilter.models.noise import LiveNoise
from mocapfilter.models.windows import BRIDGE_HISTORY, GAP_LOOKAHEAD, NOISE_HALF, LiveBridge

TRIM_EVERY = 64  # frames between two trims of the history
_FLAGS = 4 * NOISE_HALF  # frames of _estimated flags kept (a frame's are read 2 NOISE_HALF later)
_NOISE_OFFSETS = np.arange(-NOISE_HALF, NOISE_HALF + 1)
_NOISE_SPAN = 2 * NOISE_HALF + 1
_LOW, _HIGH = FLEXION_RANGE


class StreamingCleaner:
    """``push(left, right)`` per frame (NaN = missing) or ``push_many((k, 2))``; both return the
    ``(frame index, cleaned (2,))`` pairs that became final, in order."""

    def __init__(self, model: CleaningModel) -> None:
        self.model = model
        self.lookahead = model.lookahead  # frames of the stages' stream ahead of a gap row
        self.latency = self.lookahead + NOISE_HALF  # ... and of an output frame
        self.noise = LiveNoise() if model.measures else None
        # raw history kept before the newest gap-stage frame: its window's, and the bridges'
        # (and the frame before the window's reach: windows.LiveWindow)
        self._reach = max(model.reach + 1, NOISE_HALF + BRIDGE_HISTORY if model.bridge else 0)
        self._window = model.live_window()
        self.raw_left: list[float] = []  # recent frames the stages see (despiked, if the model
        self.raw_right: list[float] = []  # despikes); raw_left[0] is frame raw_start
        self.raw_start = 0
        self.gap_left: list[float] = []  # recent gap outputs; gap_left[0] is frame gap_start
        self.gap_right: list[float] = []
        self.gap_level: list[tuple[float, float] | None] = []  # ... their rows' levels
        self.gap_unseen: list[bool] = []  # ... and whether nothing was seen there
        self.gap_start = 0
        self.received = 0  # frames the stages have received so far
        self.gap_done = 0  # frames whose gap output exists
        self.emitted = 0  # frames whose cleaned value was returned
        self._bridge = LiveBridge(FLEXION_RANGE, model.bridge, model.curve) if model.bridge else None
        self._delay = model.delay
        self._gated_kalman = bool(model.noise_gate and model.kalman_q)  # a seen sample: Kalman's
        self._kalman = tuple(kalman.LiveKalman(model.kalman_q, kalman.STEP_S, model.smoother_lag)
                             for _ in range(2)) if model.kalman_q else ()
        # the networks only fill (CleaningModel.fills_only): a gap row runs its network only
        # within NOISE_HALF frames of a frame that needs the noise network, known by the time
        # the row is due (that frame's SHORT_GAP frames ahead are in)
        self._fills_only = model.fills_only and self.lookahead >= NOISE_HALF + kalman.SHORT_GAP
        self._trimmed = 0  # received when the history was last trimmed
        self._flags = [(-1, False, False)] * _FLAGS  # frame u % _FLAGS: (u, _estimated per arm)
        self._scanned = 0  # frames before this one were scanned for needing the networks ...
        self._last_need = -(1 << 62)  # ... and this is the newest of them that does
        self._made_up = (0, np.zeros((0, 2), dtype=bool))  # the last block's stage_missing

    @property
    def raw(self) -> np.ndarray:
        """The history the stages see ``(k, 2)``; row 0 is frame raw_start."""
        return np.array((self.raw_left, self.raw_right), dtype=np.float64).T.reshape(-1, 2)

    @property
    def gap(self) -> np.ndarray:
        """The gap outputs kept ``(k, 2)``; row 0 is frame gap_start."""
        return np.array((self.gap_left, self.gap_right), dtype=np.float64).T.reshape(-1, 2)

    def push(self, left: float, right: float) -> list[tuple[int, np.ndarray]]:
        """Add the next frame; returns the frames that became final (zero or one)."""
        try:
            left, right = float(left), float(right)
        except TypeError:  # e.g. None: whatever numpy makes of it, as push_many does
            return self.push_many(np.array([[left, right]], dtype=np.float64))
        if left - left != 0.0:  # NaN or +-inf: a missing sample, as in batch
            left = math.nan
        if right - right != 0.0:
            right = math.nan
        noise = self.noise
        if noise is not None:
            despiked = noise.push(left, right)
            if despiked is None:  # the first frames: not final yet
                return []
            left, right = despiked
        # (the attributes a push reads more than once, as locals: a push is microseconds)
        raw_left, raw_right, smoothers = self.raw_left, self.raw_right, self._kalman
        raw_left.append(left)
        raw_right.append(right)
        received = self.received
        if smoothers:  # the smoothers take this frame, with the measurement variances of its
            # level after raw frame k + delay (the newest one near the end), as
            # CleaningModel.smoother_variances; inline, as below: a push is microseconds of calls
            assert noise is not None  # a Kalman model despikes (checked when loaded)
            top = noise.received - 1
            k = received + self._delay
            a, b = noise.level[(k if k < top else top) - noise.level_start]
            a = kalman.MIN_LEVEL if a < kalman.MIN_LEVEL else a  # kalman.variance, inline
            b = kalman.MIN_LEVEL if b < kalman.MIN_LEVEL else b
            smoothers[0].step(left, a * a)
            smoothers[1].step(right, b * b)
        self.received = received = received + 1
        v = received - self.lookahead - 1  # the frame whose lookahead just became complete
        if v != self.gap_done:  # not the steady state (the first frames, or after push_many)
            self._gap_until(received - self.lookahead)
            out = self._noise_until(received - self.latency)
        else:
            if noise is None:  # row v's level: after raw frame v + GAP_LOOKAHEAD, or the newest
                level = None  # (CleaningModel.prepared)
            else:
                top, k = noise.received - 1, v + GAP_LOOKAHEAD
                level = noise.level[(k if k < top else top) - noise.level_start]
            start = self.raw_start
            if self._fills_only:
                flags = self._flags
                for u in range(self._scanned, v + NOISE_HALF + 1):  # the frames whose noise
                    # windows read row v (one, the last, but for the stream's first row); a
                    # seen sample is estimated (the common case, without the call)
                    x, y = raw_left[u - start], raw_right[u - start]
                    seen_l = x == x or self._estimated(raw_left, u)
                    seen_r = y == y or self._estimated(raw_right, u)
                    flags[u % _FLAGS] = (u, seen_l, seen_r)  # read 2 NOISE_HALF on
                    if not (seen_l and seen_r):
                        self._last_need = u
                self._scanned = v + NOISE_HALF + 1
                run = self._last_need >= v - NOISE_HALF
            else:
                run = True
            if run:
                gl, gr, unseen = self.model.gap_row(self._window, (raw_left, raw_right), start, v,
                                                    level)
            else:  # no noise window reads this row: neither its window nor its network
                gl, gr, unseen = math.nan, math.nan, False
            self.gap_left.append(gl)
            self.gap_right.append(gr)
            gap_level = self.gap_level
            gap_level.append(level)
            self.gap_unseen.append(unseen)
            self.gap_done = v + 1
            u = v - NOISE_HALF  # its noise window, gap outputs u - 4 .. u + 4, is now complete
            lo = u - NOISE_HALF - self.gap_start
            if u == self.emitted and lo >= 0:
                flags = self._flags[u % _FLAGS]
                if self._gated_kalman and flags[0] == u and flags[1] and flags[2]:
                    # both arms estimated: their Kalman estimates (_noise_row's first case)
                    cl, cr = smoothers[0].angle(u), smoothers[1].angle(u)
                    cl = _LOW if cl < _LOW else _HIGH if cl > _HIGH else cl
                    cr = _LOW if cr < _LOW else _HIGH if cr > _HIGH else cr
                else:
                    cl, cr = self._noise_row(u, lo)
                bridge = self._bridge
                if bridge is not None:  # a seen sample ends its arm's run (apply's first case)
                    i = u - start
                    level = gap_level[lo + NOISE_HALF] or (math.nan, math.nan)
                    x = raw_left[i]
                    if x == x:
                        bridge.runs[0] = None
                        bridge.last[0] = cl
                    else:
                        cl = bridge.apply(raw_left, i, u, cl, 0, level[0])
                    x = raw_right[i]
                    if x == x:
                        bridge.runs[1] = None
                        bridge.last[1] = cr
                    else:
                        cr = bridge.apply(raw_right, i, u, cr, 1, level[1])
                if self.gap_unseen[lo + NOISE_HALF]:
                    cl = cr = math.nan
                self.emitted = u + 1
                out = [(u, np.array((cl, cr)))]
            else:  # the first frames: their windows reach before frame 0
                out = self._noise_until(u + 1)
        if received - self._trimmed >= TRIM_EVERY:
            self._trim()
        return out

    def _noise_row(self, u: int, lo: int) -> tuple[float, float]:
        """The noise stage's output for frame ``u`` (its gap outputs from index ``lo``); with the
        model's noise gate, a seen sample keeps its gap output (clipped as run_noise clips)."""
        c = lo + NOISE_HALF
        if self.model.noise_gate:
            flags = self._flags[u % _FLAGS]
            if flags[0] == u:  # scanned when its gap row was due
                seen_l, seen_r = flags[1], flags[2]
            else:
                seen_l = self._estimated(self.raw_left, u)
                seen_r = self._estimated(self.raw_right, u)
            if seen_l and seen_r:  # no network call at all
                return self._seen(0, u, c), self._seen(1, u, c)
        cl, cr = self.model.noise_row(self.gap_left[lo:lo + _NOISE_SPAN],
                                      self.gap_right[lo:lo + _NOISE_SPAN], self.gap_level[c])
        if self.model.noise_gate:
            cl = self._seen(0, u, c) if seen_l else cl
            cr = self._seen(1, u, c) if seen_r else cr
        return cl, cr

    def _estimated(self, col: list[float], u: int) -> bool:
        """Whether frame ``u`` of a stage-stream arm is output without the noise network: seen,
        or (with the Kalman smoother) missing in a gap of at most kalman.SHORT_GAP frames after
        a seen sample (inference.kalman_gap; the frames around it are in ``col`` by now)."""
        i = u - self.raw_start
        if col[i] == col[i]:
            return True
        if not self._kalman:
            return False
        before = next((j for j in range(1, kalman.SHORT_GAP + 1)
                       if i - j >= 0 and col[i - j] == col[i - j]), None)
        if before is None:  # a longer gap (or none seen before it)
            return False
        end = len(col)
        after = next((j for j in range(1, kalman.SHORT_GAP + 1)
                      if i + j >= end or col[i + j] == col[i + j]), kalman.SHORT_GAP + 1)
        return before + after - 1 <= kalman.SHORT_GAP

    def _seen(self, arm: int, u: int, c: int) -> float:
        """The output of seen sample ``u`` under the noise gate: the Kalman smoother's estimate
        when the model has one, else its gap output ``c`` (clipped as run_noise clips)."""
        if self._kalman:
            return _clip(self._kalman[arm].angle(u))
        return _clip((self.gap_left, self.gap_right)[arm][c])

    def push_many(self, values: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """Add ``(k, 2)`` frames at once."""
        values = np.asarray(values, dtype=np.float64).reshape(-1, 2)
        if len(values) == 1:
            return self.push(float(values[0, 0]), float(values[0, 1]))
        first, cleaned = self.push_block(values)
        return list(zip(range(first, first + len(cleaned)), cleaned, strict=True))

    def push_block(self, values: np.ndarray) -> tuple[int, np.ndarray]:
        """:meth:`push_many` for many frames, its result as one array: ``(first, cleaned)``, the
        cleaned values ``(m, 2)`` of frames first .. first + m - 1 (m may be 0)."""
        values = infinite_missing(np.asarray(values, dtype=np.float64).reshape(-1, 2))
        if self.noise is not None:
            values = self.noise.push_block(values)
        return self._block(values, self.received + len(values) - self.latency)

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """End of stream: the cleaned values of every frame not yet returned, in order."""
        first, cleaned = self.flush_block()
        return list(zip(range(first, first + len(cleaned)), cleaned, strict=True))

    def flush_block(self) -> tuple[int, np.ndarray]:
        """:meth:`flush` as one array, like :meth:`push_block`."""
        rest = np.array(self.noise.flush() if self.noise is not None else [],
                        dtype=np.float64).reshape(-1, 2)
        return self._block(rest, self.received + len(rest), final=True)

    def _block(self, values: np.ndarray, end: int, final: bool = False) -> tuple[int, np.ndarray]:
        """Frames ``values`` (of the stages' stream) in; the cleaned frames up to ``end`` out."""
        self.raw_left.extend(values[:, 0].tolist())
        self.raw_right.extend(values[:, 1].tolist())
        if self._kalman and len(values):
            noise, delay = self.noise, self.model.delay
            assert noise is not None  # a Kalman model despikes (checked when loaded)
            first = self.received + delay
            levels = np.array(noise.levels_at(first, first + len(values))).reshape(-1, 2)
            variances = np.square(np.maximum(levels, kalman.MIN_LEVEL))  # kalman.variance
            for arm, f in enumerate(self._kalman):
                f.step_many(values[:, arm].tolist(), variances[:, arm].tolist())
        self.received += len(values)
        self._gap_until(self.received if final else self.received - self.lookahead)
        out = self._noise_block(end)
        self._trim()
        return out

    def _gap_until(self, end: int) -> None:
        """Gap outputs for frames gap_done .. end-1 (their raw windows are complete, or final)."""
        if end <= self.gap_done:
            return
        rows = np.arange(self.gap_done, end) - self.raw_start
        level = [None] * len(rows) if self.noise is None else \
            self.noise.levels_at(self.gap_done + GAP_LOOKAHEAD, end + GAP_LOOKAHEAD)
        run = self._needed(end) if self._fills_only else slice(None)
        inputs = self.model.gap_inputs(self.raw, rows[run])
        g = np.full((len(rows), 2), np.nan)
        g[run] = self.model.run_gap(inputs, None if self.noise is None else
                                    np.array(level)[run])
        unseen = np.zeros(len(rows), dtype=bool)
        unseen[run] = self.model.unseen(inputs)
        self.gap_left.extend(g[:, 0].tolist())
        self.gap_right.extend(g[:, 1].tolist())
        self.gap_level.extend(level)
        self.gap_unseen.extend(unseen.tolist())
        self.gap_done = end

    def _needed(self, end: int) -> np.ndarray:
        """Which of gap rows gap_done .. end-1 a frame that needs the noise network reads (one
        within NOISE_HALF: :func:`~mocapfilter.models.inference.near` of
        :func:`~mocapfilter.models.inference.network_frames`); those frames' SHORT_GAP frames
        ahead are in by now (or the stream ended). Where the history was trimmed a frame reads
        as needing them: more rows, never fewer."""
        lo = max(self.gap_done - NOISE_HALF, 0)
        hi = min(end + NOISE_HALF, self.received)
        need = network_frames(self.raw)[lo - self.raw_start:hi - self.raw_start]
        hit = np.flatnonzero(need)
        if len(hit):  # for the rows pushed one at a time after these
            self._last_need = max(self._last_need, lo + int(hit[-1]))
        self._scanned = max(self._scanned, hi)
        return near(need, NOISE_HALF)[self.gap_done - lo:end - lo]

    def _noise_until(self, end: int) -> list[tuple[int, np.ndarray]]:
        """Cleaned values for frames emitted .. end-1; gap outputs past the ends repeat the nearest."""
        first, cleaned = self._noise_block(end)
        return list(zip(range(first, first + len(cleaned)), cleaned, strict=True))

    def _noise_block(self, end: int) -> tuple[int, np.ndarray]:
        """:meth:`_noise_until` as ``(first frame, cleaned (m, 2))``."""
        first = self.emitted
        if end <= first:
            return first, np.zeros((0, 2))
        frames = np.arange(first, end)
        index = np.clip(frames[:, None] + _NOISE_OFFSETS, 0, self.gap_done - 1) - self.gap_start
        r0, r1 = first - self.gap_start, end - self.gap_start
        level = None if self.noise is None else \
            np.array(self.gap_level[r0:r1], dtype=np.float64).reshape(-1, 2)
        gap = self.gap
        a, b = first - self.raw_start, end - self.raw_start
        missing = np.isnan(self.raw)  # the stages' stream kept (for the gate and the marks)
        if self.model.noise_gate:  # the network only for rows with an arm not estimated
            networks = network_samples(missing, bool(self._kalman))[a:b]
            if self._kalman:
                estimate = np.column_stack([f.angles(first, end) for f in self._kalman])
            else:
                estimate = gap[r0:r1]
            cleaned = noise_gated(estimate, networks, lambda rows: self.model.run_noise(
                gap[index[rows]], None if level is None else level[rows]))
        else:
            cleaned = self.model.run_noise(gap[index], level)
        if self._bridge is not None:
            v = first - self.raw_start
            self._bridge.apply_block(self.raw_left, v, first, cleaned[:, 0], 0,
                                     None if level is None else level[:, 0])
            self._bridge.apply_block(self.raw_right, v, first, cleaned[:, 1], 1,
                                     None if level is None else level[:, 1])
        cleaned[np.array(self.gap_unseen[r0:r1], dtype=bool)] = np.nan
        self.emitted = end
        self._made_up = (first, missing[a:b])  # (kept: the history is trimmed after the call)
        return first, cleaned

    def stage_missing(self, first: int, count: int) -> np.ndarray:
        """``(count, 2)`` bool for frames first .. first + count - 1 that the last call returned:
        True where the stages' stream had no sample (missing in the input, or a seen sample the
        despiking rejected as a spike), so the cleaned value there is made up and a message or
        a file marks it filled."""
        start, saved = self._made_up
        if start <= first and first + count <= start + len(saved):
            return saved[first - start:first - start + count]
        i = first - self.raw_start
        if i < 0 or i + count > len(self.raw_left):
            raise ValueError(f"frames {first}..{first + count - 1} are not the last call's")
        return np.isnan(np.array((self.raw_left[i:i + count], self.raw_right[i:i + count]),
                                 dtype=np.float64).T.reshape(-1, 2))

    def stage_missing_one(self, u: int) -> tuple[bool, bool]:
        """:meth:`stage_missing` of the one frame ``u`` a live push returned, without arrays."""
        i = u - self.raw_start
        x, y = self.raw_left[i], self.raw_right[i]
        return x != x, y != y

    def _trim(self) -> None:
        """Keep only the history the next frames can touch (memory stays flat all day), every
        TRIM_EVERY frames: one frame's worth of list deletions each frame cost more."""
        if self.received - self._trimmed < TRIM_EVERY:
            return
        self._trimmed = self.received
        keep_raw = max(0, self.gap_done - self._reach) - self.raw_start
        if keep_raw > 0:
            del self.raw_left[:keep_raw]
            del self.raw_right[:keep_raw]
            self.raw_start += keep_raw
        keep_gap = max(0, self.emitted - NOISE_HALF) - self.gap_start
        if keep_gap > 0:
            del self.gap_left[:keep_gap]
            del self.gap_right[:keep_gap]
            del self.gap_level[:keep_gap]
            del self.gap_unseen[:keep_gap]
            self.gap_start += keep_gap
        if self.noise is not None:
            self.noise.trim(min(self.gap_done + GAP_LOOKAHEAD, self.noise.received - 1))
        for f in self._kalman:
            f.trim(self.emitted)


def _clip(value: float) -> float:
    """``value`` within FLEXION_RANGE, as ``np.clip`` gives it (NaN kept)."""
    lo, hi = FLEXION_RANGE
    return lo if value < lo else hi if value > hi else value
