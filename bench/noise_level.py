"""How well the cleaner measures the jitter level and rejects spikes (models/noise.py), on CMU takes.

    .venv/bin/python bench/noise_level.py [--data ../shared/data/cmu]

Level: every CMU take (every fourth non-walking one) at 30 fps under Gaussian jitter of 0, 0.3,
1 and 3 deg; per frame the estimate over the true level (at 0 deg: the estimate itself, what a
clean motion reads as), its 10th, 50th and 90th percentile, for the high-pass residuals of the
second, third and fourth difference and windows of the last 15, 31 and 61 residuals (the shipped
estimator: third difference, 31). Spikes: the share of samples within 10 deg of the clean curve
that are rejected (false positives) and of those beyond it that are (hits), for spike floors and
thresholds around the shipped ones (SPIKE_FLOOR, SPIKE_K), under 0.3 deg jitter, 3 deg jitter and
the benchmark's heavy-tailed recipe.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from mocapfilter.models import noise  # noqa: E402
from mocapfilter.models.corruption import Corruption, protocol_jitter  # noqa: E402
from mocapfilter.models.training.data import load_takes  # noqa: E402
from mocapfilter.models.training.evaluate import HEAVY  # noqa: E402

STENCILS = {"d2": (1.0, -2.0, 1.0), "d3": (-1.0, 3.0, -3.0, 1.0), "d4": (1.0, -4.0, 6.0, -4.0, 1.0)}


def estimate(x: np.ndarray, stencil: tuple[float, ...], count: int) -> np.ndarray:
    """1.4826 x the median |residual| of the last ``count`` residuals (no reach limit)."""
    st = np.array(stencil)
    r = np.full(len(x), np.nan)
    k = len(st)
    if len(x) >= k:
        r[k - 1:] = np.lib.stride_tricks.sliding_window_view(x, k) @ st[::-1] / np.sqrt(st @ st)
    pos = np.flatnonzero(np.isfinite(r))
    hi = np.searchsorted(pos, np.arange(len(x)), side="right")
    out = np.full(len(x), np.nan)
    for h in np.flatnonzero(hi >= 5):
        out[h] = noise.MAD_TO_SD * np.median(np.abs(r[pos[max(0, hi[h] - count):hi[h]]]))
    return out


def level_table(takes: list) -> None:
    rng = np.random.default_rng(0)
    print("| takes | jitter (deg) | residual | window | p10 | median | p90 |\n"
          "|---|---:|---|---:|---:|---:|---:|")
    chosen = {"walking": [t for t in takes if t.walking],
              "non-walking": [t for t in takes if not t.walking][::4]}
    for which, group in chosen.items():
        for sigma in (0.0, 0.3, 1.0, 3.0):
            corrupted = [protocol_jitter(t.elbows, t.fps, rng, noise=Corruption(jitter_sigma=sigma))
                         for t in group]
            for name, stencil in STENCILS.items():
                for count in (15, 31, 61):
                    e = np.concatenate([estimate(c.raw[:, k], stencil, count)
                                        for c in corrupted for k in (0, 1)])
                    e = e[np.isfinite(e)] / (sigma or 1.0)
                    q = np.percentile(e, [10, 50, 90])
                    print(f"| {which} | {sigma:g} | {name} | {count} | {q[0]:.2f} | {q[1]:.2f} | "
                          f"{q[2]:.2f} |")


def spike_table(takes: list) -> None:
    recipes = {"0.3 deg": Corruption(jitter_sigma=0.3), "3 deg": Corruption(jitter_sigma=3.0),
               "heavy tails + spikes": HEAVY}
    print("\n| floor (deg) | k | jitter | takes | false positives | hits |\n|---:|---:|---|---|---:|---:|")
    shipped = noise.SPIKE_FLOOR, noise.SPIKE_K
    for floor in (4.0, 6.0, 8.0):
        for k in (3.0, 4.0, 5.0):
            noise.SPIKE_FLOOR, noise.SPIKE_K = floor, k
            rng = np.random.default_rng(0)
            for label, recipe in recipes.items():
                for which in ("walking", "non-walking"):
                    counts = np.zeros(4)
                    for t in (t for t in takes if t.walking == (which == "walking")):
                        c = protocol_jitter(t.elbows, t.fps, rng, noise=recipe)
                        rejected = np.isnan(noise.despike(c.raw, noise.levels(c.raw)))
                        big = np.abs(c.raw - c.clean) > 10.0
                        counts += [np.sum(rejected & ~big), np.sum(~big), np.sum(rejected & big),
                                   np.sum(big)]
                    hits = f"{counts[2] / counts[3]:.2f}" if counts[3] else "-"
                    print(f"| {floor:g} | {k:g} | {label} | {which} | {counts[0] / counts[1]:.4f} | "
                          f"{hits} |")
    noise.SPIKE_FLOOR, noise.SPIKE_K = shipped


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared/data/cmu"))
    args = parser.parse_args()
    takes = load_takes(args.data)
    level_table(takes)
    spike_table(takes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
