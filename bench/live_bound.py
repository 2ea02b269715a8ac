"""What a live cleaner can know, measured: RMSE per kind of sample for offline and live linear filling.

    .venv/bin/python bench/live_bound.py [--data ../shared/data/cmu] [--seeds 0 1 2] [--folds WORK]

The benchmark's linear interpolation (and linear + Savitzky-Golay) fill a gap from both of its ends,
however far ahead the end lies. A live cleaner with a 20-frame latency cannot: where a gap ends
more than 20 frames after a sample, it has to guess. This script splits the benchmark's samples
(the same takes, protocols and seeds as ``mocapfilter eval``) into seen samples, gap samples whose
gap ends within 20 frames, and gap samples beyond that, and scores on each: offline linear
interpolation, linear + Savitzky-Golay (default parameters), and live linear interpolation (the
same rule as the networks' windows: interpolate where the gap's end is in view, else hold).
It prints, for the rows with gaps, how good a live cleaner's filling of in-view gaps must be to
tie offline linear + Savitzky-Golay when it holds beyond the lookahead. ``--folds WORK`` (the
``--work`` folder of a finished ``mocapfilter eval``) scores its held-out default models too, each
on its own subject, with the gap kind split once more at the gap stage's 16 frames of lookahead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import baselines  # noqa: E402
from models.corruption import PROTOCOLS  # noqa: E402
from models.data import load_takes  # noqa: E402
from models.evaluate import ROWS, _seed, _selected  # noqa: E402
from models.windows import GAP_LOOKAHEAD, LATENCY, _bounded  # noqa: E402

KINDS = ("seen", "gap end in view", "gap end beyond")
FOLD_KINDS = ("seen", "gap end <= 16 ahead", "gap end 17-20 ahead", "gap end beyond 20")


def live_linear(raw: np.ndarray) -> np.ndarray:
    """Each sample as a live cleaner with LATENCY frames of lookahead fills it (windows._bounded)."""
    out = np.empty_like(raw)
    for k in range(raw.shape[1]):
        out[:, k] = _bounded(raw[:, k], np.array([0]), LATENCY)[0][:, 0]
    return out


def sample_kinds(missing: np.ndarray, lookahead: int = LATENCY) -> np.ndarray:
    """0 seen, 1 in a gap whose next valid sample is at most ``lookahead`` frames ahead, 2 beyond."""
    n = len(missing)
    kinds = np.zeros(missing.shape, dtype=int)
    idx = np.arange(n)
    for k in range(missing.shape[1]):
        nxt = np.minimum.accumulate(np.where(~missing[:, k], idx, 10 ** 9)[::-1])[::-1]
        kinds[:, k] = np.where(~missing[:, k], 0, np.where(nxt - idx <= lookahead, 1, 2))
    return kinds


def fold_table(takes: list, work: Path, seeds: list[int]) -> None:
    """Per kind of sample: the held-out default models of ``work`` against live linear filling."""
    from models.inference import load_model

    print("\n| row | method | " + " | ".join(f"{k} RMSE (share)" for k in FOLD_KINDS) + " |")
    print("|---|---|" + "---:|" * len(FOLD_KINDS))
    for label, protocol, which in ROWS[1:]:
        sse = {m: np.zeros(4) for m in ("default (held out)", "linear (live, 20 ahead)")}
        count = np.zeros(4)
        for held in sorted({t.subject for t in takes}):
            test = [t for t in _selected(takes, which) if t.subject == held]
            if not test:
                continue
            model = load_model(work / f"fold-{held}" / "default")
            for seed in seeds:
                for take in test:
                    c = PROTOCOLS[protocol](take.elbows, take.fps,
                                           np.random.default_rng(_seed(protocol, seed, take.name)))
                    kinds = sample_kinds(c.missing)
                    kinds = np.where(kinds == 2, 3, kinds)
                    kinds[(kinds == 1) & (sample_kinds(c.missing, GAP_LOOKAHEAD) == 2)] = 2
                    for j in range(4):
                        count[j] += np.sum(kinds == j)
                    for m, out in zip(sse, (model.clean(c.raw), live_linear(c.raw)), strict=True):
                        err = (out - c.clean) ** 2
                        for j in range(4):
                            sse[m][j] += err[kinds == j].sum()
        for m, total in sse.items():
            rmse = np.sqrt(total / np.maximum(count, 1))
            cells = [f"{rmse[j]:.2f} ({count[j] / count.sum():.2f})" if count[j] else "-"
                     for j in range(4)]
            print(f"| {label} | {m} | " + " | ".join(cells) + " |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared/data/cmu"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--folds", type=Path, help="an eval --work folder: score its default models")
    args = parser.parse_args()
    takes = load_takes(args.data)
    methods = {"linear (offline)": lambda r: baselines.BASELINES["linear"](r, 30.0),
               "linear + SG (offline)": lambda r: baselines.BASELINES["linear_savgol"](r, 30.0),
               "linear (live, 20 ahead)": live_linear}
    print("| row | method | " + " | ".join(f"{k} RMSE (share)" for k in KINDS) + " | all |")
    print("|---|---|" + "---:|" * (len(KINDS) + 1))
    for label, protocol, which in ROWS:
        sse = {m: np.zeros(4) for m in methods}
        count = np.zeros(4)
        for seed in args.seeds:
            for take in _selected(takes, which):
                c = PROTOCOLS[protocol](take.elbows, take.fps,
                                       np.random.default_rng(_seed(protocol, seed, take.name)))
                kinds = sample_kinds(c.missing)
                for j in range(3):
                    count[j] += np.sum(kinds == j)
                count[3] += kinds.size
                for m, fn in methods.items():
                    err = (fn(c.raw) - c.clean) ** 2
                    for j in range(3):
                        sse[m][j] += err[kinds == j].sum()
                    sse[m][3] += err.sum()
        for m in methods:
            rmse = np.sqrt(sse[m] / np.maximum(count, 1))
            cells = [f"{rmse[j]:.2f} ({count[j] / count[3]:.2f})" if count[j] else "-" for j in range(3)]
            print(f"| {label} | {m} | " + " | ".join(cells) + f" | {rmse[3]:.2f} |")
        if count[2] and count[1]:
            target = (sse["linear + SG (offline)"][3] - sse["linear (live, 20 ahead)"][2]
                      - sse["linear (live, 20 ahead)"][0]) / count[1]
            held = np.sqrt(sse["linear (live, 20 ahead)"][1] / count[1])
            need = f"{np.sqrt(target):.2f}" if target > 0 else "impossible (< 0)"
            print(f"| {label} | to tie linear + SG holding beyond the lookahead, in-view gaps need |"
                  f" {need} (live linear: {held:.2f}) | | | |")
    if args.folds:
        fold_table(takes, args.folds, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
