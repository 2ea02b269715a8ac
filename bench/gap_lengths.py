"""Where the live model's gap error comes from, by the length of the gap: the live default fold
models against the linear fill the baselines start from, on `mocapfilter eval`'s held-out takes
(issue 11, docs/model_experiments.md, "Gap lengths"):

    .venv/bin/python bench/gap_lengths.py [--rows "5 non-walking" "2 paper gaps"]
        [--data ../shared/data/cmu] [--work .mocapfilter-eval/pinned] [--seeds 0 1 2]

The live model has 20 frames of latency: a gap longer than its lookahead is filled before its end
is in view, where linear interpolation (and SG9, which smooths it) reads the end however far
ahead. Each row: a range of gap lengths (missing frames in a run), the share of all gap samples
it holds, the RMSE over those samples of the live fold model and of linear interpolation, and
their ratio, pooled over folds, takes and seeds (the same inputs as the eval's). Needs the fold
models that ``mocapfilter eval --work DIR`` cached (it trains what is missing).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mocapfilter.models.training.data import load_takes
from mocapfilter.models.training.evaluate import ROWS, _selected, benchmark_input, fold_models
from mocapfilter.models.training.train import TrainConfig

BINS = ((1, 2), (3, 4), (5, 8), (9, 16), (17, 24), (25, 40), (41, None))  # missing frames


def linear_fill(raw: np.ndarray) -> np.ndarray:
    """Each arm's missing samples on the line between its neighbours (held at the ends)."""
    out = raw.copy()
    idx = np.arange(len(raw))
    for k in range(raw.shape[1]):
        ok = np.isfinite(raw[:, k])
        if ok.any():
            out[:, k] = np.interp(idx, idx[ok], raw[ok, k])
    return out


def gap_runs(missing: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` of each run of True in ``missing`` (end exclusive)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], missing.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", nargs="+", default=["5 non-walking", "2 paper gaps"])
    parser.add_argument("--data", default="../shared/data/cmu")
    parser.add_argument("--work", default=".mocapfilter-eval/pinned")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    takes = load_takes(args.data)
    subjects = sorted({t.subject for t in takes})
    for label in args.rows:
        row = next(r for r in ROWS if r.label == label)
        sums: dict[tuple, list[float]] = {b: [0, 0.0, 0.0] for b in BINS}  # samples, sq errors
        for held in subjects:
            test = _selected([t for t in takes if t.subject == held], row.which)
            if not test:
                continue
            train = [t for t in takes if t.subject != held]
            model = fold_models(train, held, TrainConfig(), Path(args.work), progress=False,
                                names=("default",))["default"]
            for seed in args.seeds:
                for take in test:
                    c = benchmark_input(row, seed, take)
                    live, line = model.clean(c.raw), linear_fill(c.raw)
                    for k in range(2):
                        for a, b in gap_runs(~np.isfinite(c.raw[:, k])):
                            ok = np.isfinite(live[a:b, k])  # (nothing to estimate: left out)
                            truth = c.clean[a:b, k][ok]
                            s = next(s for s in BINS if s[0] <= b - a and (s[1] is None or b - a <= s[1]))
                            sums[s][0] += int(ok.sum())
                            sums[s][1] += float(np.sum((live[a:b, k][ok] - truth) ** 2))
                            sums[s][2] += float(np.sum((line[a:b, k][ok] - truth) ** 2))
        total = sum(v[0] for v in sums.values())
        print(f"\n{label}: RMSE in the gaps by gap length (deg), live default fold models and "
              "linear interpolation, held out")
        print("| missing frames | share of gap samples | live | linear | live / linear |")
        print("|---|---:|---:|---:|---:|")
        for (lo, hi), (n, live_sq, line_sq) in sums.items():
            if n:
                name = f"{lo}-{hi}" if hi is not None else f"{lo}+"
                print(f"| {name} | {n / total:.3f} | {np.sqrt(live_sq / n):.2f} | "
                      f"{np.sqrt(line_sq / n):.2f} | {np.sqrt(live_sq / line_sq):.2f} |")
        n, live_sq, line_sq = (sum(v[i] for v in sums.values()) for i in range(3))
        print(f"| all | 1.000 | {np.sqrt(live_sq / n):.2f} | {np.sqrt(line_sq / n):.2f} | "
              f"{np.sqrt(live_sq / line_sq):.2f} |")


if __name__ == "__main__":
    main()
