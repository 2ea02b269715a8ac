"""Classic cleaners that the neural networks must beat in the benchmark.

Every cleaner has the signature ``clean(raw, fps=30.0, **params) -> np.ndarray``: ``raw`` is an
``(n,)`` or ``(n, k)`` stream of elbow angles in degrees (one column per elbow), with NaN (or any
non-finite value) for a missing sample; the result has the same shape and is finite everywhere,
except for ``corrupt``, which is the raw input itself (the "do nothing" row of the benchmark).
Columns are cleaned independently. A column with no valid sample at all becomes
:data:`NEUTRAL_POSE_DEG`: there is nothing to estimate it from, and a plausible relaxed arm is a
smaller error than 0 (straight) or a mean of nothing.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from mocapfilter.models import kalman
from mocapfilter.models.training.metrics import abs_errors
from mocapfilter.models.windows import NEUTRAL_ANGLE

NEUTRAL_POSE_DEG = NEUTRAL_ANGLE  # elbow flexion of a relaxed, hanging arm: when nothing is known
PIPELINE_FPS = 30.0

Cleaner = Callable[..., np.ndarray]


def _columns(raw: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
    """``raw`` as a float ``(n, k)`` copy with non-finite values set to NaN, and its shape."""
    x = np.array(raw, dtype=float)
    if x.ndim not in (1, 2):
        raise ValueError(f"expected an (n,) or (n, k) stream, got shape {x.shape}")
    cols = x if x.ndim == 2 else x[:, None]
    cols[~np.isfinite(cols)] = np.nan
    return cols, x.shape


def _per_column(raw: np.ndarray, fn: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Apply ``fn`` to each column that has a valid sample; all-missing columns get the neutral pose."""
    cols, shape = _columns(raw)
    out = np.full(cols.shape, NEUTRAL_POSE_DEG)
    for j in range(cols.shape[1]):
        if np.isfinite(cols[:, j]).any():
            out[:, j] = fn(cols[:, j])
    return out.reshape(shape)


def _check_fps(fps: float) -> None:
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")


def corrupt(raw: np.ndarray, fps: float = PIPELINE_FPS) -> np.ndarray:
    """The raw input, NaN left in: the benchmark's floor, scored on its finite samples."""
    return np.array(raw, dtype=float)


def _interp_column(x: np.ndarray) -> np.ndarray:
    valid = np.flatnonzero(np.isfinite(x))
    return np.interp(np.arange(len(x)), valid, x[valid])  # np.interp holds the end values


def linear_interpolation(raw: np.ndarray, fps: float = PIPELINE_FPS) -> np.ndarray:
    """Straight lines across gaps, the nearest valid value held before the first/after the last.

    What a mocap artist does by hand first; exact for any motion that is linear across the gap.
    """
    _check_fps(fps)
    return _per_column(raw, _interp_column)


def _savgol_hat(window: int, order: int) -> np.ndarray:
    """``(window, window)`` least-squares projection onto polynomials of ``order``.

    Row i gives the weights that evaluate, at position i, the polynomial fitted to the window; the
    middle row is the classic Savitzky-Golay convolution kernel.
    """
    half = window // 2
    pos = np.arange(-half, half + 1) / max(half, 1)  # scaled to [-1, 1] for conditioning
    vander = np.vander(pos, order + 1, increasing=True)
    return vander @ np.linalg.pinv(vander)


def _savgol_column(x: np.ndarray, window: int, order: int) -> np.ndarray:
    n = len(x)
    w = min(window, n if n % 2 else n - 1)  # the longest odd window that fits a short take
    k = min(order, w - 1)
    half = w // 2
    hat = _savgol_hat(w, k)
    out = np.empty(n)
    out[half : n - half] = sliding_window_view(x, w) @ hat[half]
    out[:half] = hat[:half] @ x[:w]  # edges: evaluate the fit to the first/last window
    out[n - half :] = hat[w - half :] @ x[n - w :]
    return out


def savitzky_golay(
    raw: np.ndarray, fps: float = PIPELINE_FPS, window: int = 9, order: int = 2
) -> np.ndarray:
    """Linear interpolation, then a Savitzky-Golay filter (``window`` frames, odd; ``order``).

    Local least-squares polynomials keep peaks better than a moving average of the same width.
    The first and last ``window // 2`` frames take the polynomial fitted to the first/last window
    (as scipy's ``mode='interp'``), so a polynomial of degree <= ``order`` is reproduced exactly
    everywhere. A take shorter than ``window`` uses the longest odd window that fits (and an order
    below it). Non-causal: it looks ``window // 2`` frames ahead.
    """
    _check_fps(fps)
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd number of frames, got {window}")
    if not 0 <= order < window:
        raise ValueError(f"order must be in [0, window), got {order} for window {window}")
    return _per_column(raw, lambda x: _savgol_column(_interp_column(x), int(window), int(order)))


def _smoothing(cutoff: float, dt: float) -> float:
    """Exponential-smoothing factor of a first-order low-pass at ``cutoff`` Hz, step ``dt`` s."""
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff * dt))


def _one_euro_column(
    x: np.ndarray, fps: float, min_cutoff: float, beta: float, d_cutoff: float
) -> np.ndarray:
    out: list[float] = []
    frame_dt = 1.0 / fps
    x_hat, dx_hat, started, since = NEUTRAL_POSE_DEG, 0.0, False, 1
    for value in x.tolist():
        if value != value:  # missing: hold the last output, let the elapsed time grow
            out.append(x_hat)
            since += 1
            continue
        if not started:
            x_hat, started = value, True
        else:
            dt = since * frame_dt
            dx_hat += _smoothing(d_cutoff, dt) * ((value - x_hat) / dt - dx_hat)
            x_hat += _smoothing(min_cutoff + beta * abs(dx_hat), dt) * (value - x_hat)
        since = 1
        out.append(x_hat)
    return np.asarray(out)


def one_euro(
    raw: np.ndarray,
    fps: float = PIPELINE_FPS,
    min_cutoff: float = 1.0,
    beta: float = 0.0,
    d_cutoff: float = 1.0,
) -> np.ndarray:
    """The One Euro filter (Casiez, Roussel & Vogel, CHI 2012): causal, adaptive low-pass.

    The cutoff (Hz) rises with the filtered speed, ``min_cutoff + beta * |dx|`` (deg/s), so it
    smooths jitter when the arm is still and lags little when it moves. Causal, so a missing
    sample holds the last output (filling it by interpolation would need the future); the next
    valid sample is filtered with the real elapsed time, as the original does with timestamps.
    Frames before the first valid sample have no past at all: :data:`NEUTRAL_POSE_DEG`.
    """
    _check_fps(fps)
    if min_cutoff <= 0 or d_cutoff <= 0 or beta < 0:
        raise ValueError("one_euro needs min_cutoff > 0, d_cutoff > 0 and beta >= 0")
    return _per_column(raw, lambda x: _one_euro_column(x, fps, min_cutoff, beta, d_cutoff))


def kalman_fixed_lag(
    raw: np.ndarray,
    fps: float = PIPELINE_FPS,
    lag: int = 20,
    q: float = 1e4,
    r: float = 4.0,
) -> np.ndarray:
    """Constant-velocity Kalman filter with a fixed-lag RTS smoother.

    State: angle (deg) and angular velocity (deg/s); ``q`` is the white-acceleration noise density
    (deg^2/s^3), ``r`` the measurement noise variance (deg^2). Missing samples skip the update, so
    a gap is bridged by the velocity and the smoother bends it towards the samples after it. The
    output at frame t uses measurements up to t + ``lag`` only: a live stream delayed by ``lag``
    frames could produce it. ``lag`` is a latency budget, not a tuning knob (more is never worse).
    Only the ratio q/r shapes the output; the prior is uninformative (centred on the neutral pose).
    """
    _check_fps(fps)
    if lag < 0 or int(lag) != lag:
        raise ValueError(f"lag must be a whole number of frames >= 0, got {lag}")
    if q <= 0 or r <= 0:
        raise ValueError(f"kalman_fixed_lag needs q > 0 and r > 0, got q={q}, r={r}")
    dt = 1.0 / fps
    return _per_column(raw, lambda z: kalman.smoothed(
        *kalman.forward(z.tolist(), [float(r)] * len(z), q, dt, None), int(lag), dt))


BASELINES: dict[str, Cleaner] = {
    "corrupt": corrupt,
    "linear": linear_interpolation,
    "linear_savgol": savitzky_golay,
    "one_euro": one_euro,
    "kalman": kalman_fixed_lag,
}

# tune() over DEFAULT_GRIDS on synthetic takes (sums of slow sines around 70 deg, noise sd 2 deg,
# 2-20 frame gaps); the function defaults stay the textbook starting points. The benchmark re-tunes
# on its training split with tune(name, takes). One Euro ends up barely smoothing: its RMSE is
# dominated by the held gaps, which a lower cutoff only delays further.
DEFAULT_PARAMS: dict[str, dict[str, Any]] = {
    "corrupt": {},
    "linear": {},
    "linear_savgol": {"window": 31, "order": 4},
    "one_euro": {"min_cutoff": 10.0, "beta": 0.1, "d_cutoff": 1.0},
    "kalman": {"lag": 20, "q": 1e4, "r": 4.0},
}

# Grids wide enough for every jitter level of the benchmark (0.5-5 deg, heavy tails: at 5 deg the
# best SG window is ~40 frames, the best One Euro cutoff ~0.5 Hz), small enough that tune() takes
# seconds on a training split (no benchmark row picks an edge); lag stays fixed (latency budget).
DEFAULT_GRIDS: dict[str, dict[str, Sequence[Any]]] = {
    "corrupt": {},
    "linear": {},
    "linear_savgol": {"window": [5, 7, 9, 11, 13, 17, 21, 25, 31, 41, 51, 61], "order": [0, 2, 3, 4]},
    "one_euro": {"min_cutoff": [0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0],
                 "beta": [0.0, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0]},
    "kalman": {"q": [3.0, 1e1, 3e1, 1e2, 3e2, 1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6, 3e6]},  # q / r
}


def _resolve(method: str | Cleaner) -> tuple[Cleaner, str | None]:
    if callable(method):
        name = next((k for k, v in BASELINES.items() if v is method), None)
        return method, name
    if method not in BASELINES:
        raise KeyError(f"unknown baseline {method!r}; known: {', '.join(BASELINES)}")
    return BASELINES[method], method


def tune(
    method: str | Cleaner,
    takes: Iterable[tuple[np.ndarray, np.ndarray]],
    grid: Mapping[str, Sequence[Any]] | None = None,
    fps: float = PIPELINE_FPS,
) -> dict[str, Any]:
    """Best parameters of ``method`` by RMSE over the ``(raw, clean)`` training ``takes``.

    Plain grid search over the Cartesian product of ``grid`` (default: :data:`DEFAULT_GRIDS`), the
    RMSE pooled over all finite output samples of all takes; ties go to the first grid point.
    For a named baseline the result is its :data:`DEFAULT_PARAMS` with the best point applied,
    so it can be passed straight back as ``**params``.
    """
    fn, name = _resolve(method)
    data = list(takes)
    if not data:
        raise ValueError("tune needs at least one (raw, clean) take")
    if grid is None:
        if name is None:
            raise ValueError("a method that is not a named baseline needs an explicit grid")
        grid = DEFAULT_GRIDS[name]
    keys = list(grid)
    best, best_rmse = None, math.inf
    for values in itertools.product(*(grid[k] for k in keys)):
        params = dict(zip(keys, values, strict=True))
        sse, count = 0.0, 0
        for raw, clean in data:
            err = abs_errors(fn(raw, fps, **params), clean)
            sse, count = sse + float(np.sum(err**2)), count + err.size
        value = math.sqrt(sse / count) if count else math.inf
        if best is None or value < best_rmse:
            best, best_rmse = params, value
    base = dict(DEFAULT_PARAMS.get(name, {})) if name else {}
    base.update(best or {})
    return base
