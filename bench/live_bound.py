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

from mocapfilter.models.training import baselines  # noqa: E402
from mocapfilter.models.training.data import load_takes  # noqa: E402
from mocapfilter.models.training.evaluate import PROTOCOL_ROWS, _selected, benchmark_input  # noqa: E402
from mocapfilter.models.windows import GAP_LOOKAHEAD, LATENCY, _bounded, prev_next_valid  # noqa: E402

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
    idx = np.arange(len(missing))
    kinds = np.zeros(missing.shape, dtype=int)
    for k in range(missing.shape[1]):
        nxt = prev_next_valid(~missing[:, k])[1]  # len(missing): no valid sample after
        in_view = (nxt < len(missing)) & (nxt - idx <= lookahead)
        kinds[:, k] = np.where(~missing[:, k], 0, np.where(in_view, 1, 2))
    return kinds


class KindScores:
    """Squared errors and sample counts per method and kind of sample (the last kind: all)."""

    def __init__(self, methods: list[str], kinds: int) -> None:
        self.kinds = kinds
        self.sse = {m: np.zeros(kinds + 1) for m in methods}
        self.count = np.zeros(kinds + 1)

    def add(self, kinds: np.ndarray, outputs: dict[str, np.ndarray], clean: np.ndarray) -> None:
        for j in range(self.kinds):
            self.count[j] += np.sum(kinds == j)
        self.count[-1] += kinds.size
        for m, out in outputs.items():
            err = (out - clean) ** 2
            for j in range(self.kinds):
                self.sse[m][j] += err[kinds == j].sum()
            self.sse[m][-1] += err.sum()

    def rmse(self, method: str, kind: int) -> float:
        return float(np.sqrt(self.sse[method][kind] / max(self.count[kind], 1)))

    def rows(self, label: str, total: bool) -> list[str]:
        """Markdown rows: RMSE (share of the samples) per kind, and over all when ``total``."""
        lines = []
        for m in self.sse:
            cells = [f"{self.rmse(m, j):.2f} ({self.count[j] / self.count[-1]:.2f})"
                     if self.count[j] else "-" for j in range(self.kinds)]
            end = f" | {self.rmse(m, self.kinds):.2f} |" if total else " |"
            lines.append(f"| {label} | {m} | " + " | ".join(cells) + end)
        return lines


def header(kinds: tuple[str, ...], total: bool) -> str:
    names = [f"{k} RMSE (share)" for k in kinds] + (["all"] if total else [])
    return "| row | method | " + " | ".join(names) + " |\n|---|---|" + "---:|" * len(names)


def fold_table(takes: list, work: Path, seeds: list[int]) -> None:
    """Per kind of sample: the held-out default models of ``work`` against live linear filling."""
    from mocapfilter.models.inference import load_model

    print("\n" + header(FOLD_KINDS, total=False))
    for row in PROTOCOL_ROWS[1:]:
        scores = KindScores(["default (held out)", "linear (live, 20 ahead)"], len(FOLD_KINDS))
        for held in sorted({t.subject for t in takes}):
            test = [t for t in _selected(takes, row.which) if t.subject == held]
            if not test:
                continue
            model = load_model(work / f"fold-{held}" / "default")
            for seed in seeds:
                for take in test:
                    c = benchmark_input(row, seed, take)
                    kinds = sample_kinds(c.missing)
                    kinds = np.where(kinds == 2, 3, kinds)
                    kinds[(kinds == 1) & (sample_kinds(c.missing, GAP_LOOKAHEAD) == 2)] = 2
                    scores.add(kinds, {"default (held out)": model.clean(c.raw),
                                       "linear (live, 20 ahead)": live_linear(c.raw)}, c.clean)
        print("\n".join(scores.rows(row.label, total=False)))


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
    print(header(KINDS, total=True))
    for row in PROTOCOL_ROWS:
        label = row.label
        scores = KindScores(list(methods), len(KINDS))
        for seed in args.seeds:
            for take in _selected(takes, row.which):
                c = benchmark_input(row, seed, take)
                scores.add(sample_kinds(c.missing), {m: fn(c.raw) for m, fn in methods.items()},
                           c.clean)
        print("\n".join(scores.rows(label, total=True)))
        count, live = scores.count, scores.sse["linear (live, 20 ahead)"]
        if count[2] and count[1]:
            target = (scores.sse["linear + SG (offline)"][3] - live[2] - live[0]) / count[1]
            need = f"{np.sqrt(target):.2f}" if target > 0 else "impossible (< 0)"
            print(f"| {label} | to tie linear + SG holding beyond the lookahead, in-view gaps need |"
                  f" {need} (live linear: {scores.rmse('linear (live, 20 ahead)', 1):.2f}) | | | |")
    if args.folds:
        fold_table(takes, args.folds, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
