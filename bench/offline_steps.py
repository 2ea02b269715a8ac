"""The offline model's steps after its network, screened on `mocapfilter eval`'s fold models
(docs/offline_model.md, "Seen samples" and "Whole cycles away"):

    .venv/bin/python bench/offline_steps.py blend    # the seen samples' share of the live estimate
    .venv/bin/python bench/offline_steps.py unseen   # an arm never seen: the offline copy or the mean
    .venv/bin/python bench/offline_steps.py cycles   # the whole cycles' weight, on inner data
    .venv/bin/python bench/offline_steps.py clean120 # the change of the clean 120-fps CMU takes

    [--data ../shared/data/cmu] [--work .mocapfilter-eval/pinned] [--seeds 0 1 2]

Needs the fold models that ``mocapfilter eval --work DIR`` cached (it trains what is missing).
Each table gives RMSE ratios measured in the same run: against the live fold model (``blend``,
``unseen``: held-out subjects, pooled over folds and takes, mean over seeds), against the shipped
setting (``cycles``: each walking fold's model on the *other* walking subject's takes, which
that model was trained on, so the choice does not look at a held-out subject), or against the
take as recorded (``clean120``: the shipped models, every 120-fps take through ``clean``).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from mocapfilter.models import offline
from mocapfilter.models.cleanfile import clean_native
from mocapfilter.models.inference import load_model
from mocapfilter.models.training.data import load_takes
from mocapfilter.models.training.evaluate import ROWS, _selected, benchmark_input, fold_models
from mocapfilter.models.training.metrics import rmse
from mocapfilter.models.training.train import TrainConfig
from mocapfilter.skeleton.sources import native_stream

JITTER_ROWS = ("1 jitter", "0.5 deg", "1 deg", "2 deg", "3 deg", "5 deg", "heavy tails + spikes",
               "changing level", "non-walking 3 deg")
CYCLE_ROWS = ("2 paper gaps", "2 deg + gaps", "5 deg + gaps", "heavy tails + spikes + gaps",
              "3 occlusion")
LEVELS = {"smooth alone": None, "full share everywhere": (0.0, 1e-9), "0.3-0.6 deg": (0.3, 0.6),
          "0.5-0.8 deg": (0.5, 0.8), "0.5-1.0 deg (shipped)": offline.BLEND_LEVELS}


def with_levels(model: offline.OfflineModel, levels: tuple[float, float] | None
                ) -> offline.OfflineModel:
    """``model`` with the seen samples' share over ``levels`` (None: no live estimate at all)."""
    return replace(model, live=None) if levels is None else replace(model, blend_levels=levels)
W, NEAR, SPREAD = offline.CYCLE_WEIGHT, offline.CYCLE_NEAR, offline.CYCLE_SPREAD
WEIGHTS = {"none": (0.0, NEAR, SPREAD), "0.8, near 8 (shipped)": (W, NEAR, SPREAD),
           "0.6, near 4 (first)": (0.6, 4, SPREAD), "0.6, near 8": (0.6, 8, SPREAD),
           "0.7, near 8": (0.7, 8, SPREAD), "0.9, near 8": (0.9, 8, SPREAD),
           "0.8, near 4": (0.8, 4, SPREAD), "0.8, near 6": (0.8, 6, SPREAD),
           "0.8, near 10": (0.8, 10, SPREAD),
           # spread: the triangle's half width (frames) around a point whole cycles away
           "spread 1": (W, NEAR, 1.0), "spread 2": (W, NEAR, 2.0), "spread 4": (W, NEAR, 4.0),
           "spread 6": (W, NEAR, 6.0)}


def pooled(parts: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """RMSE over the samples an output gave a value."""
    pred = np.concatenate([p for p, _ in parts])
    truth = np.concatenate([t for _, t in parts])
    ok = np.isfinite(pred)
    return rmse(pred[ok], truth[ok])


def screen(args, labels: tuple[str, ...], variants, inner: bool = False, by_fold: bool = False
           ) -> None:
    """``variants(offline, live) -> {name: model}``; prints each one's RMSE over the reference's:
    the live fold model's, or (``inner``) the first variant's; ``by_fold``: a row per fold too."""
    rows = [r for r in ROWS if r.label in labels]
    takes = load_takes(args.data)
    subjects = sorted({t.subject for t in takes})
    walkers = sorted({t.subject for t in takes if t.walking})
    folds = walkers if inner else subjects
    scores: dict[tuple[str, str, int], list] = {}
    names: list[str] = []
    for held in folds:
        other = [s for s in walkers if s != held]
        test = [t for t in takes if t.subject in (other if inner else [held])]
        train = [t for t in takes if t.subject != held]
        models = fold_models(train, held, TrainConfig(), Path(args.work), progress=False,
                             names=("default", "offline"))
        chosen = variants(models["offline"], models["default"])
        names = list(chosen)
        for row in rows:
            for seed in args.seeds:
                for take in _selected(test, row.which):
                    c = benchmark_input(row, seed, take)
                    outs = {n: m.clean(c.raw) for n, m in chosen.items()}
                    if not inner:
                        outs["live"] = models["default"].clean(c.raw)
                    for name, out in outs.items():
                        for key in (row.label, f"{row.label}, fold {held}"):
                            scores.setdefault((key, name, seed), []).append((out, c.clean))
    ref = names[0] if inner else "live"
    print(f"| condition | {' | '.join(names)} |")
    print("|---|" + "---:|" * len(names))
    keys = [k for r in rows for k in [r.label] + ([f"{r.label}, fold {h}" for h in folds] if by_fold else [])]
    for key in keys:
        if (key, ref, args.seeds[0]) not in scores:
            continue  # a fold without takes of the row's kind
        mean = {n: np.mean([pooled(scores[(key, n, s)]) for s in args.seeds
                            if (key, n, s) in scores]) for n in [*names, ref]}
        print(f"| {key} | " + " | ".join(f"{mean[n] / mean[ref]:.3f}" for n in names) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("what", choices=("blend", "unseen", "cycles", "clean120"))
    parser.add_argument("--data", default="../shared/data/cmu")
    parser.add_argument("--work", default=".mocapfilter-eval/pinned")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    if args.what == "blend":
        print("offline RMSE over the live fold model's, held out, by the share's jitter levels")
        screen(args, JITTER_ROWS, lambda off, live: {
            name: with_levels(off, lv) for name, lv in LEVELS.items()})
    elif args.what == "unseen":
        print("offline RMSE over the live fold model's, held out, one arm missing all take")
        screen(args, ("4 arm missing",), lambda off, live: {
            "the copy": replace(off, mean_unseen=False), "the mean (shipped)": off}, by_fold=True)
    elif args.what == "cycles":
        print("offline RMSE over the output without the cycle fill (weight 0), inner data")
        screen(args, CYCLE_ROWS, lambda off, live: {
            name: replace(off, cycle_weight=w, cycle_near=near, cycle_spread=spread)
            for name, (w, near, spread) in WEIGHTS.items()},
            inner=True)
    else:
        model = load_model("offline")
        print("| share's jitter levels | RMS change of the clean 120-fps CMU takes (deg) |")
        print("|---|---:|")
        paths = [p for p in sorted(Path(args.data).glob("*/*.amc")) if native_stream(p).fps == 120.0]
        for name, lv in LEVELS.items():
            variant, sq, n = with_levels(model, lv), 0.0, 0
            for path in paths:
                take = native_stream(path)
                raw = np.column_stack([take.left, take.right])
                out = clean_native(variant, raw, take.fps)[0]
                sq, n = sq + float(np.sum((out - raw) ** 2)), n + raw.size
            print(f"| {name} | {np.sqrt(sq / n):.4f} |")


if __name__ == "__main__":
    main()
