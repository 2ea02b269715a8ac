"""Scores for cleaned elbow-angle streams, shared by the benchmark and the training code.

All functions take ``(n,)`` or ``(n, k)`` arrays (frames along axis 0, one column per elbow) and
pool every column into one number, so the left and right elbow weigh the same per sample.

Non-finite predictions: every cleaner is meant to output finite values everywhere, but some (the
``corrupt`` pass-through) do not. Rather than make one NaN turn a whole score into NaN, the error
scores are computed on the finite samples only and :func:`coverage` reports, separately, the
fraction of samples that were finite; read the two together. A sample whose *reference* is
non-finite is also left out (there is nothing to compare it with). A score with no sample left to
compute it on is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROM_PERCENTILES = (5.0, 95.0)  # range of motion ignores the 5% extremes at each end (outliers)


def _pair(pred: np.ndarray, clean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both arrays as float, with the same shape (a mismatch is a bug in the caller)."""
    p = np.asarray(pred, dtype=float)
    c = np.asarray(clean, dtype=float)
    if p.shape != c.shape:
        raise ValueError(f"pred and clean differ in shape: {p.shape} vs {c.shape}")
    if p.ndim not in (1, 2):
        raise ValueError(f"expected (n,) or (n, k) arrays, got shape {p.shape}")
    return p, c


def _selection(shape: tuple[int, ...], mask: np.ndarray | None) -> np.ndarray:
    """``mask`` as a boolean array of ``shape``; a per-frame ``(n,)`` mask selects whole rows."""
    if mask is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape == shape:
        return m
    if len(shape) == 2 and m.shape == shape[:1]:
        return np.broadcast_to(m[:, None], shape)
    raise ValueError(f"mask of shape {m.shape} does not fit data of shape {shape}")


def abs_errors(pred: np.ndarray, clean: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Flat ``|pred - clean|`` over the selected samples where both are finite."""
    p, c = _pair(pred, clean)
    keep = _selection(p.shape, mask) & np.isfinite(p) & np.isfinite(c)
    return np.abs(p[keep] - c[keep])


def rmse(pred: np.ndarray, clean: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Root-mean-square error (deg) over the samples ``mask`` selects (e.g. the gap frames)."""
    err = abs_errors(pred, clean, mask)
    return float(np.sqrt(np.mean(err**2))) if err.size else float("nan")


def p95_error(pred: np.ndarray, clean: np.ndarray, mask: np.ndarray | None = None) -> float:
    """95th percentile of ``|pred - clean|`` (deg): the bad frames an animator would fix by hand."""
    err = abs_errors(pred, clean, mask)
    return float(np.percentile(err, 95.0)) if err.size else float("nan")


def _third_difference(x: np.ndarray) -> np.ndarray:
    """Third difference along time, ``(n-3, k)``: jitter shows up here long before in the RMSE."""
    x2 = x.reshape(len(x), -1)
    return np.diff(x2, n=3, axis=0)


def smoothness_ratio(pred: np.ndarray, clean: np.ndarray) -> float:
    """Mean |third difference| of ``pred`` over that of ``clean``: 1 = as smooth as the truth.

    Above 1 the output is jerkier than the reference (residual jitter), below 1 it is
    over-smoothed. The means are pooled over all columns (not a per-column average, which a
    near-static elbow with a tiny denominator would dominate) and taken only where both third
    differences are finite. NaN with fewer than 4 frames or a reference with no jerk at all.
    """
    p, c = _pair(pred, clean)
    dp, dc = _third_difference(p), _third_difference(c)
    keep = np.isfinite(dp) & np.isfinite(dc)
    if not keep.any():
        return float("nan")
    den = float(np.mean(np.abs(dc[keep])))
    if den == 0.0:
        return float("nan")
    return float(np.mean(np.abs(dp[keep]))) / den


def range_of_motion(x: np.ndarray) -> float | np.ndarray:
    """Span (deg) between the 5th and 95th percentile of the finite samples, per column.

    A float for ``(n,)``, a ``(k,)`` array for ``(n, k)``; NaN for a column with no finite sample.
    Percentiles rather than min/max, so that one spike does not make a still arm look mobile.
    """
    a = np.asarray(x, dtype=float)
    cols = a.reshape(len(a), -1)
    spans = np.full(cols.shape[1], np.nan)
    for j in range(cols.shape[1]):
        finite = cols[np.isfinite(cols[:, j]), j]
        if finite.size:
            lo, hi = np.percentile(finite, ROM_PERCENTILES)
            spans[j] = hi - lo
    return float(spans[0]) if a.ndim == 1 else spans


def coverage(pred: np.ndarray) -> float:
    """Fraction of samples (frames x columns) that are finite; 1.0 for a cleaner that fills all.

    An empty array has nothing missing: 1.0.
    """
    p = np.asarray(pred, dtype=float)
    return float(np.mean(np.isfinite(p))) if p.size else 1.0


@dataclass(frozen=True)
class Scores:
    """One method on one take (or pooled takes); errors in degrees, on finite samples only."""

    rmse: float  # over all frames
    rmse_gaps: float  # over the frames that were missing in the raw input (gap filling)
    p95: float  # 95th percentile of the absolute error, all frames
    smoothness: float  # smoothness_ratio(pred, clean)
    coverage: float  # fraction of finite output samples


def score(pred: np.ndarray, clean: np.ndarray, gap_mask: np.ndarray | None) -> Scores:
    """All the scores of ``pred`` against ``clean``; ``gap_mask`` is True where raw was missing.

    ``gap_mask`` may be per frame ``(n,)`` or per sample (the shape of ``pred``); with no gaps
    (or ``None``) ``rmse_gaps`` is NaN.
    """
    p, c = _pair(pred, clean)
    gaps = np.zeros(p.shape, dtype=bool) if gap_mask is None else _selection(p.shape, gap_mask)
    return Scores(
        rmse=rmse(p, c),
        rmse_gaps=rmse(p, c, gaps),
        p95=p95_error(p, c),
        smoothness=smoothness_ratio(p, c),
        coverage=coverage(p),
    )
