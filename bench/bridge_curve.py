"""The curved bridges, measured: fitted factors on small training sets, and on an eval's folds.

    .venv/bin/python bench/bridge_curve.py [--data ../shared/data/cmu] [--folds WORK]
                                           [--fade N] [--slope N]

Small sets: the bridge factors fitted (``train.fit_bridge_curve``) plainly (``default_bridge_prior``
0) and shrunk by gap count (the shipped 50) on a few training sets, each scored on held-out walks
under the paper's gaps (four seeds) as the squared error in the bridged gaps relative to the
straight bridge's; both bridges start from the clean output before the gap, so only their shape
differs. ``--folds WORK`` (the ``--work`` folder of a finished ``mocapfilter eval``): the held-out
default models with straight and with their own curved bridges, RMSE over all samples of rows 2, 3
and 5 (three evaluation seeds) and the smoothness ratio as ``mocapfilter eval`` computes it;
``--fade`` and ``--slope`` set BRIDGE_FADE and BRIDGE_SLOPE for that table (what-ifs: with
``--slope`` the factors are refitted per fold).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from mocapfilter.models import windows  # noqa: E402
from mocapfilter.models.corruption import protocol_paper_gaps  # noqa: E402
from mocapfilter.models.inference import FLEXION_RANGE, load_model  # noqa: E402
from mocapfilter.models.training.data import Take, load_takes  # noqa: E402
from mocapfilter.models.training.evaluate import PROTOCOL_ROWS, _selected, benchmark_input  # noqa: E402
from mocapfilter.models.training.metrics import smoothness_ratio  # noqa: E402
from mocapfilter.models.training.train import TrainConfig, fit_bridge_curve  # noqa: E402


def shape_ratio(curve: tuple[float, ...], test: list[Take], seeds: int = 4) -> float:
    """Squared error of the curved bridge over the straight one's, in the bridged gaps of ``test``."""
    sse = np.zeros(2)
    for seed in range(seeds):
        for take in test:
            c = protocol_paper_gaps(take.elbows, take.fps, np.random.default_rng(seed))
            line = windows.bridge_gaps(c.raw, c.clean, FLEXION_RANGE)
            bridged = line != c.clean
            curved = windows.bridge_gaps(c.raw, c.clean, FLEXION_RANGE, curve=curve)
            sse += [np.sum((line - c.clean)[bridged] ** 2), np.sum((curved - c.clean)[bridged] ** 2)]
    return float(sse[1] / sse[0])


def small_sets(takes: list[Take]) -> None:
    walks = {s: [t for t in takes if t.subject == s and t.walking] for s in ("07", "35")}
    four = [t for t in takes if t.subject in ("07", "09", "35", "49")]
    cases = [(f"07, 09, 49 -> 35's walks, {d} draws", [t for t in four if t.subject != "35"],
              walks["35"], d) for d in (2, 4)]
    cases += [(f"35, 09, 49 -> 07's walks, {d} draws", [t for t in four if t.subject != "07"],
               walks["07"], d) for d in (2, 4)]
    cases += [("07's walks -> 35's walks, 4 draws", walks["07"], walks["35"], 4),
              ("35's walks -> 07's walks, 4 draws", walks["35"], walks["07"], 4),
              ("07_01-03 -> 07_04, 4 draws", walks["07"][:3], walks["07"][3:4], 4)]
    print("| training set -> scored on | plain factors | error / line's | shrunk factors | "
          "error / line's |\n|---|---|---:|---|---:|")
    for label, train, test, draws in cases:
        cells = []
        for prior in (0, TrainConfig().default_bridge_prior):
            curve = fit_bridge_curve(train, TrainConfig(default_bridge_prior=prior), draws)
            cells += [", ".join(f"{d:g}" for d in curve), f"{shape_ratio(curve, test):.3f}"]
        print(f"| {label} | " + " | ".join(cells) + " |")


def fold_table(takes: list[Take], work: Path, refit: bool) -> None:
    print("\n| row | straight bridges | curved bridges | smoothness, straight | smoothness, curved |"
          "\n|---|---:|---:|---:|---:|")
    models = {s: load_model(work / f"fold-{s}" / "default") for s in sorted({t.subject for t in takes})}
    if refit:  # the factors as each fold's training would fit them with this slope
        models = {s: replace(m, curve=fit_bridge_curve([t for t in takes if t.subject != s],
                                                       TrainConfig()))
                  for s, m in models.items()}
    for row in (PROTOCOL_ROWS[1], PROTOCOL_ROWS[2], PROTOCOL_ROWS[4]):
        pooled: dict[tuple[int, int], list[tuple[np.ndarray, np.ndarray]]] = {}  # (bridge, seed)
        for held, model in models.items():
            for take in (t for t in _selected(takes, row.which) if t.subject == held):
                for seed in (0, 1, 2):
                    c = benchmark_input(row, seed, take)
                    stream, level, _ = model.prepared(c.raw)
                    gap = model.gap_outputs(stream, level)[0]
                    base = model.run_noise(windows.noise_windows(gap), level)
                    for j, curve in enumerate(((), model.curve)):
                        out = windows.bridge_gaps(stream, base, FLEXION_RANGE, model.bridge, curve,
                                                  level)
                        pooled.setdefault((j, seed), []).append((out, c.clean))
        cells = []
        for j in (0, 1):  # pooled over the takes per seed, as mocapfilter eval does
            runs = [(np.concatenate([o for o, _ in parts]), np.concatenate([c for _, c in parts]))
                    for (k, _), parts in pooled.items() if k == j]
            cells.append((np.sqrt(np.mean(np.concatenate([(o - c).ravel() ** 2 for o, c in runs]))),
                          np.mean([smoothness_ratio(o, c) for o, c in runs])))
        print(f"| {row.label} | {cells[0][0]:.3f} | {cells[1][0]:.3f} | {cells[0][1]:.2f} | "
              f"{cells[1][1]:.2f} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared/data/cmu"))
    parser.add_argument("--folds", type=Path, help="an eval --work folder: score its default models")
    parser.add_argument("--fade", type=int, help="BRIDGE_FADE for the fold table")
    parser.add_argument("--slope", type=int, help="BRIDGE_SLOPE for the fold table (factors refitted)")
    args = parser.parse_args()
    takes = load_takes(args.data)
    if not args.folds:
        small_sets(takes)
        return 0
    if args.fade is not None:
        windows.BRIDGE_FADE = args.fade
    if args.slope is not None:
        windows.BRIDGE_SLOPE = args.slope
    fold_table(takes, args.folds, refit=args.slope is not None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
