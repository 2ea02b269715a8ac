"""The one place where angle streams change frame rate (the networks run at 30 fps), and the bounds
every rate from a file or a flag must keep."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.errors import MocapFormatError

PIPELINE_FPS = 30.0  # the rate the cleaning networks are trained and run at
FPS_RANGE = (1.0, 1000.0)  # rates a file or flag may give; beyond them it is a broken header
MAX_GAP_S = 600.0  # s: a longer jump between two frames is a clock error, not dropped frames
_SNAP = 1e-9  # a target time this close (in source frames) to a source frame takes that frame


def check_fps(fps: float, path: str | Path | None, line: int | None, what: str) -> float:
    """``fps`` as a float if it is finite and within FPS_RANGE, else a MocapFormatError naming
    ``what`` (a header field, a flag) that gave it."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        value = math.nan
    if not FPS_RANGE[0] <= value <= FPS_RANGE[1]:  # NaN fails too
        lo, hi = FPS_RANGE
        raise MocapFormatError(path, line, f"{what} gives {value:g} frames per second: expected a "
                               f"finite rate within {lo:g}-{hi:g} fps")
    return value


def positions(n: int, src_fps: float, dst_fps: float = PIPELINE_FPS) -> np.ndarray:
    """Where the frames that :func:`resample` returns lie, in source frames (``(m,)``)."""
    if n == 0:
        return np.zeros(0)
    count = int(np.floor((n - 1) * dst_fps / src_fps + _SNAP)) + 1
    return np.arange(count) * (src_fps / dst_fps)


def at_positions(values: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """``values`` (``(n,)`` or ``(n, k)``, one row per frame) read at fractional frame positions.

    A position on a frame (within 1e-9) takes that frame exactly; between two frames it is the
    linear mix of both, NaN (missing) if either is: a gap is never bridged here. Positions beyond
    the ends take the end frame (callers use that only to hold a correction, never a value).
    """
    x = np.asarray(values, dtype=float)
    n = len(x)
    pos = np.clip(np.asarray(pos, dtype=float), 0.0, max(n - 1, 0))
    nearest = np.rint(pos)
    exact = np.abs(pos - nearest) < _SNAP
    pos = np.where(exact, nearest, pos)
    lo = np.clip(np.floor(pos).astype(np.int64), 0, max(n - 1, 0))
    hi = np.minimum(lo + 1, max(n - 1, 0))
    frac = pos - lo
    if x.ndim > 1:
        frac = frac.reshape((-1,) + (1,) * (x.ndim - 1))
        exact = exact.reshape(frac.shape)
    with np.errstate(invalid="ignore"):
        mixed = x[lo] * (1.0 - frac) + x[hi] * frac
    return np.where(exact, x[lo], mixed)


def resample(values: np.ndarray, src_fps: float, dst_fps: float = PIPELINE_FPS) -> np.ndarray:
    """Resample ``values`` (``(n,)`` or ``(n, k)``) from ``src_fps`` to ``dst_fps``.

    Output frame k is at time k / dst_fps, for every such time within the input. A target time that
    falls on a source frame takes it exactly (120 -> 30 fps is plain decimation, as in the paper);
    otherwise it interpolates linearly between the two neighbours, and is NaN (missing) if either
    neighbour is missing: a gap is never bridged here, that is the cleaner's job.
    """
    if not (src_fps > 0 and dst_fps > 0):
        raise ValueError(f"frame rates must be positive, got {src_fps} -> {dst_fps}")
    x = np.asarray(values, dtype=float)
    if len(x) == 0:
        return x.copy()
    return at_positions(x, positions(len(x), src_fps, dst_fps))


def resampled_times(n: int, src_fps: float, dst_fps: float = PIPELINE_FPS) -> np.ndarray:
    """Times (s) of the frames that :func:`resample` returns for an ``n``-frame input."""
    return np.arange(len(positions(n, src_fps, dst_fps))) / dst_fps
