"""A constant-velocity Kalman filter with a fixed-lag RTS smoother, whose measurement variance
may change every sample: the live model's estimate of every seen sample (issue 11).

Why: on the benchmark's jitter rows a network-plus-smoother-bank output lost 8-19 % to a Kalman
smoother tuned for each condition. The same smoother with the measurement variance set from each
arm's *measured* jitter level (models/noise.py) and one white-acceleration density ``q`` for every
level needs no tuning per condition and came within a few per cent of the tuned one
(docs/model_experiments.md, seventh round). A missing sample skips the update.

Live, one forward step is plain scalar arithmetic (for a 2-state filter several times faster than
numpy on 2x2 arrays) and one backward pass of at most ``lag`` steps gives each output. In batch
the forward pass runs in lanes that restart from the prior, all lanes at once
(:func:`forward_arrays`: within 1e-6 deg of one sequential pass), and the smoother is vectorised
over the block; live and batch agree to that rounding.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from mocapfilter.models.windows import NEUTRAL_ANGLE
from mocapfilter.skeleton.resample import PIPELINE_FPS

STEP_S = 1.0 / PIPELINE_FPS  # s between the samples of the networks' stream
PRIOR_VAR = 1e6  # prior variance of angle (deg^2) and velocity ((deg/s)^2)
MIN_LEVEL = 0.1  # deg: a measured level below this is taken as this (a frozen input reads 0)
LANE = 256  # samples each lane of the batch forward pass outputs (forward_arrays) ...
LANE_SEEN = 128  # ... after a warm-up from the prior over at least this many seen samples ...
LANE_REACH = 768  # ... found within this many samples before it (else no lane starts there)
MIN_LANES = 16  # fewer lanes than this in all: the plain loop (exact, and as fast)
LONG_LANE = 2 * LANE  # samples: a longer lane (warm-up included) runs the plain loop
SHORT_GAP = 2  # frames: a missing sample in a gap this short (after a seen one) is estimated too
_FEW = 16  # LiveKalman.angles of up to this many samples: one backward pass each

State = tuple[float, float, float, float, float]  # angle, velocity, P11, P12, P22
PRIOR: State = (NEUTRAL_ANGLE, 0.0, PRIOR_VAR, 0.0, PRIOR_VAR)


def variance(level: float) -> float:
    """Measurement variance (deg^2) for a measured jitter level (deg; as
    CleaningModel.smoother_variances computes it for a whole block)."""
    return max(level, MIN_LEVEL) ** 2


def forward(z: list[float], r: list[float], q: float, dt: float, last: State | None
            ) -> tuple[list[State], list[State]]:
    """Predicted and filtered states of the samples ``z`` (NaN = missing) with measurement
    variances ``r``, after the filtered state ``last`` of the sample before them (None: the
    first sample of a stream, which starts from the prior without a prediction step)."""
    q11, q12, q22 = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt  # white-acceleration noise
    a, v, p11, p12, p22 = last if last is not None else PRIOR
    pred: list[State] = []
    filt: list[State] = []
    first = last is None
    for zt, rt in zip(z, r, strict=True):
        if not first:
            a += dt * v
            p11 += dt * (2.0 * p12 + dt * p22) + q11
            p12 += dt * p22 + q12
            p22 += q22
        first = False
        pred.append((a, v, p11, p12, p22))
        if zt == zt:  # a missing sample skips the update
            s = p11 + rt
            k1, k2 = p11 / s, p12 / s
            innovation = zt - a
            a += k1 * innovation
            v += k2 * innovation
            p22 -= k2 * p12
            p12 -= k1 * p12
            p11 -= k1 * p11
        filt.append((a, v, p11, p12, p22))
    return pred, filt


def smoothed(pred: list[State] | np.ndarray, filt: list[State] | np.ndarray, lag: int, dt: float,
             count: int | None = None) -> np.ndarray:
    """The angle of each of the first ``count`` (default: all) states smoothed with the states up
    to ``min(t + lag, len - 1)``: a stream delayed by ``lag`` samples could output it.

    RTS: ``s_k = b_k + C_k s_{k+1}`` from ``s_T = f_T``, with the gain ``C_k = Pf_k F^T
    Pp_{k+1}^-1`` and ``b_k = f_k - C_k p_{k+1}`` (as :class:`LiveKalman` keeps them). The gains
    do not depend on T, so ``s_t = sum_{j<T-t} (C_t..C_{t+j-1}) b_{t+j} + (C_t..C_{T-1}) f_T``,
    accumulated for every t at once, one lag step per pass, keeping only the first row of the
    running product (only the angle is output); in components, as the arrays are long and 2x2.
    """
    n = len(filt)
    count = n if count is None else count
    if n == 0 or count == 0:
        return np.zeros(0)
    p = pred if isinstance(pred, np.ndarray) else _array(pred)
    f = filt if isinstance(filt, np.ndarray) else _array(filt)
    return _backward(_rts_steps(p, f, dt), f[:, 0], f[:, 1], lag, count)


def smoothed_filtered(filt: np.ndarray, q: float, lag: int, dt: float, count: int | None = None
                      ) -> np.ndarray:
    """:func:`smoothed` from the filtered states ``(n, 5)`` alone: a sample's predicted state is
    :func:`predicted` of the filtered state before it (the filter's own arithmetic, so the same
    values bit for bit; the batch pass keeps no predicted states)."""
    n = len(filt)
    count = n if count is None else count
    if n == 0 or count == 0:
        return np.zeros(0)
    steps = _rts(filt[:-1], predicted(filt[:-1], q, dt), dt)
    return _backward(steps, filt[:, 0], filt[:, 1], lag, count)


def predicted(f: np.ndarray, q: float, dt: float) -> np.ndarray:
    """``(m, 5)``: the predicted state of the sample after each filtered state of ``f`` ``(m, 5)``
    (:func:`forward`'s prediction step, the same operations in the same order: bit for bit)."""
    q11, q12, q22 = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    a, v, p11, p12, p22 = (f[:, i] for i in range(5))
    out = np.empty_like(f)
    out[:, 0] = a + dt * v
    out[:, 1] = v
    out[:, 2] = p11 + (dt * (2.0 * p12 + dt * p22) + q11)
    out[:, 3] = p12 + (dt * p22 + q12)
    out[:, 4] = p22 + q22
    return out


def _rts_steps(p: np.ndarray, f: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """The RTS steps ``(b0, b1, C11, C12, C21, C22)`` of samples 0 .. n-2, each ``(n - 1,)``
    (:meth:`LiveKalman.step`'s arithmetic, vectorised)."""
    return _rts(f[:-1], p[1:], dt)


def _rts(f: np.ndarray, p: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """The RTS steps of the samples whose filtered states are ``f`` ``(m, 5)``, ``p`` ``(m, 5)``
    the predicted states of the samples after them."""
    fa, fv, f11, f12, f22 = (f[:, i] for i in range(5))
    pa, pv, p11, p12, p22 = (p[:, i] for i in range(5))
    m11, m21 = f11 + dt * f12, f12 + dt * f22  # Pf F^T = [[m11, f12], [m21, f22]]
    det = p11 * p22 - p12 * p12
    c11, c12 = (m11 * p22 - f12 * p12) / det, (f12 * p11 - m11 * p12) / det
    c21, c22 = (m21 * p22 - f22 * p12) / det, (f22 * p11 - m21 * p12) / det
    return fa - c11 * pa - c12 * pv, fv - c21 * pa - c22 * pv, c11, c12, c21, c22


def _backward(steps: tuple[np.ndarray, ...], angle_f: np.ndarray, velocity_f: np.ndarray,
              lag: int, count: int) -> np.ndarray:
    """The smoothed angles of samples 0 .. count-1 from the RTS steps and the filtered angle and
    velocity of every sample (see :func:`smoothed`). A long stream: the samples with a full
    ``lag`` ahead by composing the steps in doublings (:func:`_lag_maps`, about half the
    arithmetic of one lag step per pass; equal to rounding), the last ``lag`` by the passes."""
    n = len(angle_f)
    m = min(n - lag, count)  # samples 0 .. m-1 have their horizon t + lag inside the stream
    if lag < 2 or m < _DOUBLING_MIN:
        return _backward_passes(steps, angle_f, velocity_f, lag, count)
    b0, r0, r1 = _lag_maps(steps, lag, m)
    angle = np.empty(count)
    angle[:m] = b0 + r0 * angle_f[lag:lag + m] + r1 * velocity_f[lag:lag + m]
    if count > m:  # the last lag samples: horizon n - 1
        angle[m:] = _backward_passes(tuple(x[m:] for x in steps), angle_f[m:], velocity_f[m:],
                                     lag, count - m)
    return angle


_DOUBLING_MIN = 4096  # samples: fewer, the plain passes (as fast)


def _lag_maps(steps: tuple[np.ndarray, ...], lag: int, m: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For t = 0 .. m-1, the first row ``(b0, r0, r1)`` of the composition of the RTS steps t ..
    t + lag - 1: ``s_t[0] = b0 + r0 s_{t+lag}[0] + r1 s_{t+lag}[1]``. The compositions of 1, 2,
    4, ... steps double each time; lag's binary digits pick which to chain."""
    power, span = steps, 1  # the compositions of ``span`` steps, for t = 0 .. len - 1
    parts = []  # (offset, compositions) chained in order: t's map is parts[0] at t, then ...
    offset, left = 0, lag
    while True:
        if left & span:
            parts.append((offset, power))
            offset += span
            left -= span
        if not left:
            break
        power, span = _compose_arrays(power, power, span), 2 * span
    first = parts[0][1]
    b0, r0, r1 = first[0][:m], first[2][:m], first[3][:m]
    for at, maps in parts[1:]:  # x -> first(maps(x)), first row only
        gb0, gb1, g11, g12, g21, g22 = (x[at:at + m] for x in maps)
        b0, r0, r1 = b0 + r0 * gb0 + r1 * gb1, r0 * g11 + r1 * g21, r0 * g12 + r1 * g22
    return b0, r0, r1


def _compose_arrays(f: tuple[np.ndarray, ...], g: tuple[np.ndarray, ...], shift: int
                    ) -> tuple[np.ndarray, ...]:
    """:func:`_compose` of the maps ``f[t]`` and ``g[t + shift]`` for every t they both have."""
    k = len(f[0]) - shift
    fb0, fb1, f11, f12, f21, f22 = (x[:k] for x in f)
    gb0, gb1, g11, g12, g21, g22 = (x[shift:shift + k] for x in g)
    return (fb0 + f11 * gb0 + f12 * gb1, fb1 + f21 * gb0 + f22 * gb1,
            f11 * g11 + f12 * g21, f11 * g12 + f12 * g22,
            f21 * g11 + f22 * g21, f21 * g12 + f22 * g22)


def _backward_passes(steps: tuple[np.ndarray, ...], angle_f: np.ndarray, velocity_f: np.ndarray,
                     lag: int, count: int) -> np.ndarray:
    """:func:`_backward` one lag step per pass over the stream."""
    b0, b1, c11, c12, c21, c22 = steps
    n = len(angle_f)
    r0, r1 = np.ones(n), np.zeros(n)  # the first row of C_t..C_{t+j-1}, per t
    angle = np.zeros(n)
    last_a, last_v = angle_f[n - 1], velocity_f[n - 1]
    for j in range(min(lag, n)):
        angle[n - 1 - j] += r0[n - 1 - j] * last_a + r1[n - 1 - j] * last_v
        m = n - 1 - j  # t with t + j < n - 1 go on
        if m > 0:
            angle[:m] += r0[:m] * b0[j:j + m] + r1[:m] * b1[j:j + m]
            r0[:m], r1[:m] = (r0[:m] * c11[j:j + m] + r1[:m] * c21[j:j + m],
                              r0[:m] * c12[j:j + m] + r1[:m] * c22[j:j + m])
    if lag < n:
        m = n - lag  # t with horizon t + lag
        angle[:m] += r0[:m] * angle_f[lag:] + r1[:m] * velocity_f[lag:]
    return angle[:count]


def _array(states: list[State]) -> np.ndarray:
    """``(n, 5)`` float64 from a list of states (fromiter: ~4x faster than np.asarray on it)."""
    return np.fromiter(itertools.chain.from_iterable(states), dtype=np.float64,
                       count=5 * len(states)).reshape(-1, 5)


def forward_arrays(columns: list[tuple[np.ndarray, np.ndarray, State | None]], q: float,
                   dt: float) -> list[np.ndarray]:
    """:func:`forward`'s filtered states of long columns ``(z, r, last)`` as ``(n, 5)`` arrays
    (the predicted ones are :func:`predicted` of them), all columns' lanes at once: each column
    is cut into lanes of about LANE samples; the first continues from ``last`` (the same
    arithmetic as :func:`forward`, so the same values), every other one
    starts from the prior early enough to pass LANE_SEEN seen samples before its own (within
    LANE_REACH; where there are not that many, no lane starts). The prior is forgotten by then:
    measured, the states agree with one sequential pass within 1e-13 deg at levels of 1-10 deg,
    3e-7 at 30 deg. With fewer than MIN_LANES lanes in all, the plain loop (exact)."""
    lanes = []  # per lane: column, warm-up start, output start, end
    for c, (z, _, _) in enumerate(columns):
        n = len(z)
        cum = np.concatenate([[0], np.cumsum(np.isfinite(z))])
        starts = np.arange(LANE, n, LANE)
        need = cum[starts] - LANE_SEEN
        warm = np.searchsorted(cum, need, side="right") - 1  # the latest w with enough seen after
        ok = (need >= 0) & (starts - warm <= LANE_REACH)
        s_ok, w_ok = starts[ok], warm[ok]
        lanes += [(c, 0, 0, int(s_ok[0]) if len(s_ok) else n)]
        lanes += [(c, int(w), int(a), int(b)) for w, a, b in
                  zip(w_ok, s_ok, [*s_ok[1:], n][:len(s_ok)], strict=True)]
    if len(lanes) < MIN_LANES:
        return [_array(forward(np.asarray(z, dtype=np.float64).tolist(),
                               np.asarray(r, dtype=np.float64).tolist(), q, dt, last)[1])
                for z, r, last in columns]
    sizes = [len(z) for z, _, _ in columns]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    z_all = np.concatenate([np.asarray(z, dtype=np.float64) for z, _, _ in columns])
    r_all = np.concatenate([np.asarray(r, dtype=np.float64) for _, r, _ in columns])
    filt = np.empty((len(z_all), 5))
    # a lane longer than LONG_LANE (few seen samples: no lane could start for a long way) runs
    # the plain loop: the lanes' loop takes as many steps as its longest lane
    long = [lane for lane in lanes if lane[3] - lane[1] > LONG_LANE]
    lanes = [lane for lane in lanes if lane[3] - lane[1] <= LONG_LANE]
    for c, w, a, b in long:
        o = int(offsets[c])
        last = columns[c][2] if a == 0 else None
        f = forward(z_all[o + w:o + b].tolist(), r_all[o + w:o + b].tolist(), q, dt, last)[1]
        filt[o + a:o + b] = _array(f[a - w:])
    if lanes:
        _lanes(lanes, columns, offsets, z_all, r_all, q, dt, filt)
    return [filt[offsets[c]:offsets[c + 1]] for c in range(len(columns))]


def _lanes(lanes: list[tuple[int, int, int, int]],
           columns: list[tuple[np.ndarray, np.ndarray, State | None]], offsets: np.ndarray,
           z_all: np.ndarray, r_all: np.ndarray, q: float, dt: float, filt: np.ndarray) -> None:
    """The lanes ``(column, warm-up start, output start, end)`` of :func:`forward_arrays`, all at
    once, into ``filt`` (rows of the concatenated columns)."""
    col = np.array([lane[0] for lane in lanes])
    w = offsets[col] + np.array([lane[1] for lane in lanes])
    s = offsets[col] + np.array([lane[2] for lane in lanes])
    e = offsets[col] + np.array([lane[3] for lane in lanes])
    state = np.array([columns[c][2] if a == 0 and columns[c][2] is not None else PRIOR
                      for c, _, a, _ in lanes], dtype=np.float64)
    fresh = np.array([a > 0 or columns[c][2] is None for c, _, a, _ in lanes])
    a, v, p11, p12, p22 = (state[:, i].copy() for i in range(5))
    q11, q12, q22 = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    steps = int((e - w).max())
    # every lane's samples, step by step (steps, lanes); past a lane's end it runs on, unused.
    # A missing sample reads z = 0 with r = inf: gains of exactly 0, the state unchanged, as
    # forward() skips the update (no masks in the loop)
    missing = z_all != z_all
    pad = np.zeros(steps)  # (beyond the end: read, never output)
    z = _lane_rows(np.concatenate([np.where(missing, 0.0, z_all), pad]), w, steps)
    r = _lane_rows(np.concatenate([np.where(missing, np.inf, r_all), pad + 1.0]), w, steps)
    out_f = np.empty((steps, len(lanes), 5))  # a step's states of every lane, row by row
    t1, t2 = np.empty(len(lanes)), np.empty(len(lanes))  # temporaries: no allocation per step
    k1, k2 = np.empty(len(lanes)), np.empty(len(lanes))
    mul, add, sub, div = np.multiply, np.add, np.subtract, np.divide
    for j in range(steps):
        if j == 0:  # a lane from the prior starts without a prediction step
            go = ~fresh
            a = np.where(go, a + dt * v, a)
            p11 = np.where(go, p11 + (dt * (2.0 * p12 + dt * p22) + q11), p11)
            p12 = np.where(go, p12 + (dt * p22 + q12), p12)
            p22 = np.where(go, p22 + q22, p22)
        else:  # as forward(): the same operations in the same order, in place
            add(a, mul(v, dt, out=t1), out=a)  # a + dt * v
            mul(p22, dt, out=t1)
            add(mul(p12, 2.0, out=t2), t1, out=t2)
            add(mul(t2, dt, out=t2), q11, out=t2)
            add(p11, t2, out=p11)  # p11 + (dt * (2 p12 + dt p22) + q11)
            add(p12, add(t1, q12, out=t1), out=p12)  # p12 + (dt p22 + q12)
            add(p22, q22, out=p22)
        add(p11, r[j], out=t1)  # the innovation variance
        div(p11, t1, out=k1)
        div(p12, t1, out=k2)
        sub(z[j], a, out=t1)  # the innovation
        add(a, mul(k1, t1, out=t2), out=a)
        add(v, mul(k2, t1, out=t2), out=v)
        sub(p22, mul(k2, p12, out=t2), out=p22)
        sub(p12, mul(k1, p12, out=t2), out=p12)
        sub(p11, mul(k1, p11, out=t2), out=p11)
        out = out_f[j].T
        out[0], out[1], out[2], out[3], out[4] = a, v, p11, p12, p22
    for i, (a, b, start) in enumerate(zip(s.tolist(), e.tolist(), w.tolist(), strict=True)):
        filt[a:b] = out_f[a - start:b - start, i]  # row r of lane i is its step r - w_i


def _lane_rows(x: np.ndarray, starts: np.ndarray, steps: int) -> np.ndarray:
    """``(steps, len(starts))``: column i is ``x[starts[i]:starts[i] + steps]`` (contiguous
    rows, one per step of the lanes' loop)."""
    return np.ascontiguousarray(sliding_window_view(x, steps)[starts].T)


def estimates(stream: np.ndarray, variances: np.ndarray, q: float, dt: float, lag: int,
              first: int = 0, count: int | None = None,
              carry: tuple[State, State] | None = None
              ) -> tuple[np.ndarray, tuple[State, State] | None]:
    """Both arms' smoothed angles ``(count, 2)`` of frames first .. first + count - 1 of
    ``stream`` ``(n, 2)`` (NaN = missing) with measurement ``variances`` ``(n, 2)``, from the
    filtered states ``carry`` of frame first - 1 (None: the stream's first frame), and the
    filtered states of their last frame, to continue the next block from. The frames up to
    ``lag`` after them must be in ``stream`` (or it ends there): a take cleaned a block at a time
    gets the values of one pass (to the lanes' rounding, :func:`forward_arrays`)."""
    count = len(stream) - first if count is None else count
    if count == 0:
        return np.zeros((0, 2)), carry
    end = min(first + count + lag, len(stream))
    columns = [(stream[first:end, k], variances[first:end, k], None if carry is None else carry[k])
               for k in range(2)]
    out = np.empty((count, 2))
    states = []
    for k, filt in enumerate(forward_arrays(columns, q, dt)):
        states.append(tuple(float(x) for x in filt[count - 1]))
        out[:, k] = smoothed_filtered(filt, q, lag, dt, count)
    return out, (states[0], states[1])


class LiveKalman:
    """One arm's filter and smoother, one sample at a time: ``step`` per sample, ``angle(t)``
    once samples up to ``t + lag`` (or the stream's end) are in, ``trim`` to keep memory flat.
    The same values as :func:`estimates` on the whole stream (to rounding).

    Each sample k keeps its RTS step as an affine map of the next one's smoothed state,
    ``s_k = b_k + C_k s_{k+1}`` (``b_k = f_k - C_k p_{k+1}``). Sample t's estimate is the
    composition of the steps t .. top - 1 applied to sample top's filtered state. As t and top
    move on one sample per output, the compositions come from two stacks (the sliding-window
    aggregation without inverses): the steps before a split point k as their compositions up
    to k, made at once every ``lag`` outputs, and those from k on as one composition extended
    by each new step; an output is one composition of the two. About 3 compositions per output
    instead of ``lag`` backward steps (equal to rounding, ~1e-13 deg)."""

    def __init__(self, q: float, dt: float, lag: int) -> None:
        self.q, self.dt, self.lag = q, dt, lag
        self._noise = (q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt)  # as forward makes them
        self.filt: list[State] = []  # filtered states of samples start .. received - 1
        self.steps: list[tuple[float, ...]] = []  # (b0, b1, C11, C12, C21, C22), start .. - 2
        self.start = 0  # the sample of filt[0]
        self.received = 0
        # angle()'s two stacks: front[i] = steps front_start + i .. split - 1 composed, and
        # back = steps split .. back_end - 1 composed (_IDENTITY when back_end == split)
        self.front: list[tuple[float, ...]] = []
        self.front_start = self.split = self.back_end = 0
        self.back = _IDENTITY

    def step(self, z: float, r: float) -> None:
        """Add the next sample (NaN = missing) with its measurement variance: the RTS step of the
        sample before it and the new filtered state, by :func:`forward`'s and :func:`_rts_steps`'
        arithmetic for one sample in the same order (the same values, tested), as plain floats
        (a live push makes two of these; lists and arrays would cost more than the arithmetic)."""
        if not self.filt:  # the stream's first sample starts from the prior
            self.filt.append(forward([z], [r], self.q, self.dt, None)[1][0])
            self.received += 1
            return
        dt = self.dt
        q11, q12, q22 = self._noise
        fa, fv, f11, f12, f22 = self.filt[-1]
        a, v = fa + dt * fv, fv
        p11 = f11 + (dt * (2.0 * f12 + dt * f22) + q11)
        p12 = f12 + (dt * f22 + q12)
        p22 = f22 + q22
        m11, m21 = f11 + dt * f12, f12 + dt * f22
        det = p11 * p22 - p12 * p12
        c11, c12 = (m11 * p22 - f12 * p12) / det, (f12 * p11 - m11 * p12) / det
        c21, c22 = (m21 * p22 - f22 * p12) / det, (f22 * p11 - m21 * p12) / det
        self.steps.append((fa - c11 * a - c12 * v, fv - c21 * a - c22 * v, c11, c12, c21, c22))
        if z == z:
            s = p11 + r
            k1, k2 = p11 / s, p12 / s
            innovation = z - a
            a += k1 * innovation
            v += k2 * innovation
            p22 -= k2 * p12
            p12 -= k1 * p12
            p11 -= k1 * p11
        self.filt.append((a, v, p11, p12, p22))
        self.received += 1

    def step_many(self, z: Sequence[float], r: Sequence[float]) -> None:
        """:meth:`step` for each of the samples ``z`` with their variances ``r``, the same values
        bit for bit (tested): the states from :func:`forward`'s loop, their RTS steps from
        :func:`_rts_steps` as arrays (a fast replay's blocks; :meth:`step` stays cheaper for one
        sample)."""
        if z and not self.filt:  # the stream's first sample starts from the prior
            self.filt.append(forward([z[0]], [r[0]], self.q, self.dt, None)[1][0])
            self.received += 1
            z, r = z[1:], r[1:]
        if not z:
            return
        last = self.filt[-1]
        pred, filt = forward(list(z), list(r), self.q, self.dt, last)
        steps = _rts_steps(_array([last, *pred]), _array([last, *filt]), self.dt)
        self.steps.extend(zip(*(c.tolist() for c in steps), strict=True))
        self.filt.extend(filt)
        self.received += len(z)

    def angle(self, t: int) -> float:
        """Sample t smoothed with the samples up to ``min(t + lag, received - 1)``."""
        top, last = t + self.lag, self.received - 1
        top = top if top < last else last
        if t < self.front_start or top < self.back_end or t < self.start:
            return self._angle_plain(t, top)  # not after the last call's window
        steps, start = self.steps, self.start
        if self.back_end < t:  # a jump (the first call, or samples skipped): both stacks anew
            self.front, self.front_start = [], t
            self.split = self.back_end = t
            self.back = _IDENTITY
        back = self.back
        if top == self.back_end + 1:  # the usual one step: _compose(back, step), inline
            fb0, fb1, f11, f12, f21, f22 = back
            gb0, gb1, g11, g12, g21, g22 = steps[top - 1 - start]
            back = (fb0 + f11 * gb0 + f12 * gb1, fb1 + f21 * gb0 + f22 * gb1,
                    f11 * g11 + f12 * g21, f11 * g12 + f12 * g22,
                    f21 * g11 + f22 * g21, f21 * g12 + f22 * g22)
        else:
            for k in range(self.back_end, top):  # the back stack grows to top
                back = _compose(back, steps[k - start])
        self.back, self.back_end = back, top
        if t >= self.split:  # the front stack is used up: it takes over the back's steps
            front = [_IDENTITY] * (top - t)
            g = _IDENTITY
            for k in range(top - 1, t - 1, -1):  # g = _compose(steps[k], g), inline
                fb0, fb1, f11, f12, f21, f22 = steps[k - start]
                gb0, gb1, g11, g12, g21, g22 = g
                g = (fb0 + f11 * gb0 + f12 * gb1, fb1 + f21 * gb0 + f22 * gb1,
                     f11 * g11 + f12 * g21, f11 * g12 + f12 * g22,
                     f21 * g11 + f22 * g21, f21 * g12 + f22 * g22)
                front[k - t] = g
            self.front, self.front_start, self.split = front, t, top
            self.back = back = _IDENTITY
        x0, x1 = self.filt[top - start][:2]
        b0, b1, c11, c12, c21, c22 = back
        y0, y1 = b0 + c11 * x0 + c12 * x1, b1 + c21 * x0 + c22 * x1
        if t == self.split:
            return y0
        f0, _, f11, f12, _, _ = self.front[t - self.front_start]
        return f0 + f11 * y0 + f12 * y1

    def _angle_plain(self, t: int, top: int) -> float:
        """:meth:`angle` by one backward pass from ``top``."""
        top -= self.start
        s0, s1 = self.filt[top][0], self.filt[top][1]
        for b0, b1, c11, c12, c21, c22 in reversed(self.steps[t - self.start:top]):
            s0, s1 = b0 + c11 * s0 + c12 * s1, b1 + c21 * s0 + c22 * s1
        return s0

    def angles(self, first: int, end: int) -> np.ndarray:
        """``angle(t)`` of samples first .. end-1 (many at once: vectorised, equal to rounding)."""
        if end - first <= _FEW:
            return np.array([self.angle(t) for t in range(first, end)])
        a = first - self.start
        f = _array(self.filt[a:])
        steps = tuple(np.array(c) for c in zip(*self.steps[a:], strict=True)) if len(f) > 1 \
            else (np.zeros(0),) * 6
        return _backward(steps, f[:, 0], f[:, 1], self.lag, end - first)

    def trim(self, first: int) -> None:
        """Forget the samples before ``first`` (no later ``angle`` call asks for them)."""
        drop = min(first - self.start, len(self.filt) - 1)
        if drop > 0:
            del self.filt[:drop]
            del self.steps[:drop]
            self.start += drop
            front_drop = min(self.start - self.front_start, len(self.front))
            if front_drop > 0:
                del self.front[:front_drop]
                self.front_start += front_drop


_IDENTITY = (0.0, 0.0, 1.0, 0.0, 0.0, 1.0)  # the affine map s -> s as (b0, b1, C11, C12, C21, C22)


def _compose(f: tuple[float, ...], g: tuple[float, ...]) -> tuple[float, ...]:
    """The affine map ``x -> f(g(x))`` of two maps ``s = b + C x``."""
    fb0, fb1, f11, f12, f21, f22 = f
    gb0, gb1, g11, g12, g21, g22 = g
    return (fb0 + f11 * gb0 + f12 * gb1, fb1 + f21 * gb0 + f22 * gb1,
            f11 * g11 + f12 * g21, f11 * g12 + f12 * g22,
            f21 * g11 + f22 * g21, f21 * g12 + f22 * g22)


def check_q(q: float) -> float:
    """``q`` as the white-acceleration density (deg^2/s^3) of a model's smoother."""
    if not (math.isfinite(q) and q > 0):
        raise ValueError(f"the Kalman smoother's q must be a positive number, got {q!r}")
    return q
