"""The one place where angle streams change frame rate (the networks run at 30 fps)."""

from __future__ import annotations

import numpy as np

PIPELINE_FPS = 30.0  # the rate the cleaning networks are trained and run at
_SNAP = 1e-9  # a target time this close (in source frames) to a source frame takes that frame


def resample(values: np.ndarray, src_fps: float, dst_fps: float = PIPELINE_FPS) -> np.ndarray:
    """Resample ``values`` (``(n,)`` or ``(n, k)``) from ``src_fps`` to ``dst_fps``.

    Output frame k is at time k / dst_fps, for every such time within the input. A target time that
    falls on a source frame takes it exactly (120 -> 30 fps is plain decimation, as in the paper);
    otherwise it interpolates linearly between the two neighbours, and is NaN (missing) if either
    neighbour is missing: a gap is never bridged here, that is the cleaner's job.
    """
    if src_fps <= 0 or dst_fps <= 0:
        raise ValueError(f"frame rates must be positive, got {src_fps} -> {dst_fps}")
    x = np.asarray(values, dtype=float)
    n = len(x)
    if n == 0:
        return x.copy()
    count = int(np.floor((n - 1) * dst_fps / src_fps + _SNAP)) + 1
    pos = np.arange(count) * (src_fps / dst_fps)
    nearest = np.rint(pos)
    exact = np.abs(pos - nearest) < _SNAP
    pos = np.where(exact, nearest, pos)
    lo = np.clip(np.floor(pos).astype(np.int64), 0, n - 1)
    hi = np.clip(lo + 1, 0, n - 1)
    frac = pos - lo
    if x.ndim > 1:
        frac = frac.reshape((-1,) + (1,) * (x.ndim - 1))
        exact_b = exact.reshape(frac.shape)
    else:
        exact_b = exact
    with np.errstate(invalid="ignore"):
        mixed = x[lo] * (1.0 - frac) + x[hi] * frac
    return np.where(exact_b, x[lo], mixed)


def resampled_times(n: int, src_fps: float, dst_fps: float = PIPELINE_FPS) -> np.ndarray:
    """Times (s) of the frames that :func:`resample` returns for an ``n``-frame input."""
    if n == 0:
        return np.zeros(0)
    count = int(np.floor((n - 1) * dst_fps / src_fps + _SNAP)) + 1
    return np.arange(count) / dst_fps
