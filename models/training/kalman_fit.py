"""Fitting the default model's Kalman smoother: the one white-acceleration density ``q`` that
serves every jitter level, picked on the training takes (never on a benchmark's held-out ones).

Each training take gets a few jitter-only draws from the training spread (``random_noise``: a
level log-uniform in 0.2-6 deg, heavy tails, spikes, wobble, changing levels); the take is
despiked and its levels measured as the cleaner does, and every ``q`` of the grid smooths it.
The score of a ``q`` is the mean over draws of log RMSE on the seen samples, so a 0.3-deg draw
counts as much as a 5-deg one.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mocapfilter.models import kalman
from mocapfilter.models.corruption import corrupt
from mocapfilter.models.noise import SPIKE_DELAY, level_after, measured_levels
from mocapfilter.models.training.data import Take
from mocapfilter.models.training.train import random_noise
from mocapfilter.models.windows import LATENCY

Q_GRID = (1e4, 1.8e4, 3.2e4, 5.6e4, 1e5, 1.8e5, 3.2e5)  # deg^2/s^3, log-spaced
DRAWS = 3  # jitter draws per training take
FIT_SEED = 7919  # the fit's own random stream (not the networks')


def fit_q(takes: list[Take], grid: tuple[float, ...] = Q_GRID, draws: int = DRAWS,
          max_frames: int = 0) -> tuple[float, dict[str, float]]:
    """The ``q`` of ``grid`` with the lowest mean log RMSE on the takes' jitter draws, and every
    ``q``'s score (for the training log). ``max_frames`` > 0 caps each take (tests)."""
    rng = np.random.default_rng(FIT_SEED)
    lag = LATENCY - SPIKE_DELAY
    logs = {q: [] for q in grid}
    for take in takes:
        clean = take.elbows[:max_frames] if max_frames else take.elbows
        for _ in range(draws):
            noise = replace(random_noise(rng), gap_max=0)
            c = corrupt(clean, take.fps, noise, rng)
            stream, level = measured_levels(c.raw, True)
            variances = np.square(np.maximum(level_after(level, SPIKE_DELAY), kalman.MIN_LEVEL))
            seen = ~np.isnan(c.raw)
            if seen.sum() < 2:
                continue
            for q in grid:
                est, _ = kalman.estimates(stream, variances, q, kalman.STEP_S, lag)
                logs[q].append(math.log(float(np.sqrt(np.mean((est[seen] - c.clean[seen]) ** 2)))))
    scores = {f"{q:g}": float(np.mean(v)) for q, v in logs.items() if v}
    if not scores:
        raise ValueError("no training take to fit the Kalman smoother's q on")
    best = min(grid, key=lambda q: scores.get(f"{q:g}", math.inf))
    return best, scores
