"""Screen the default model's seen-sample estimate on the benchmark's folds: its own gap-stage
output (the sixth round's default), the level-driven Kalman smoother at several q, and variants
the live path would pay more for; beside SG9 and the Kalman smoother tuned per condition.

    .venv/bin/python bench/kalman_screen.py --work .mocapfilter-eval/pinned [--q 3.2e4 5.6e4 1e5]
        [--rows "0.5 deg" "5 deg" ...] [--seed 0] [--variants late raw]

Needs the fold models and tuned baselines that ``mocapfilter eval --work DIR`` cached (every
fold's default trained without its subject). RMSE (deg) pooled over every fold's held-out takes
for one seed. Variants (each at every q): ``late``: each sample's variance from the level measured
16 frames after it (the live path would have to rerun its filter over the lag window every frame);
``raw``: the estimate also for samples the despiking removed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

import mocapfilter.models.inference as inference
from mocapfilter.models.inference import load_model
from mocapfilter.models.noise import level_after
from mocapfilter.models.training import baselines
from mocapfilter.models.training.data import load_takes
from mocapfilter.models.training.evaluate import ROWS, _selected, benchmark_input

ROWS_DEFAULT = ("1 jitter", "0.5 deg", "1 deg", "2 deg", "3 deg", "5 deg", "heavy tails + spikes",
                "changing level", "non-walking 3 deg", "2 paper gaps", "5 deg + gaps")


def variant_clean(model: inference.CleaningModel, raw: np.ndarray, late: bool, raw_seen: bool
                  ) -> np.ndarray:
    """``model.clean(raw)`` (one pass) with the variant's seen-sample estimate."""
    stream, level, after = model.prepared(raw)
    gap, unseen = model.gap_outputs(stream, level)
    cleaned = model.run_noise(inference.noise_windows(gap), level)
    variances = model.smoother_variances(after)
    if late:
        variances = np.square(np.maximum(level_after(after, 16), 0.1))
    estimate, _ = model.smoothed(stream, variances, 0, len(raw), None)
    seen = ~np.isnan(raw if raw_seen else stream)
    cleaned = np.where(seen, np.clip(estimate, *inference.FLEXION_RANGE), cleaned)
    out = model.bridged(stream, cleaned, level)
    out[unseen] = np.nan
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="../shared/data/cmu")
    parser.add_argument("--work", default=".mocapfilter-eval/pinned")
    parser.add_argument("--q", type=float, nargs="+", default=[3.2e4, 5.6e4, 1e5])
    parser.add_argument("--rows", nargs="+", default=list(ROWS_DEFAULT))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", nargs="*", default=[], choices=["late", "raw"])
    args = parser.parse_args()
    takes = load_takes(args.data)
    work = Path(args.work)
    names = None
    print("| condition | " + " | ".join(["sg9", "kalman_tuned", "gap output"]
                                          + [f"q {q:g}{' ' + v if v else ''}" for q in args.q
                                             for v in ["", *args.variants]]) + " |")
    for label in args.rows:
        row = next(r for r in ROWS if r.label == label)
        sq: dict[str, float] = {}
        count = 0
        for folder in sorted(work.glob("fold-*")):
            held = folder.name.split("-")[1]
            chosen = _selected([t for t in takes if t.subject == held], row.which)
            if not chosen:
                continue
            base = dataclasses.replace(load_model(folder / "default"), kalman_q=0.0)
            tuned = json.loads((folder / "tuned.json").read_text())
            params = next(v for k, v in tuned.items() if json.loads(k)[0] == label)
            for take in chosen:
                c = benchmark_input(row, args.seed, take)
                outs = {"sg9": baselines.savitzky_golay(c.raw, 30.0, window=9, order=2),
                        "kalman_tuned": baselines.kalman_fixed_lag(c.raw, 30.0,
                                                                   **params["kalman_tuned"]),
                        "gap output": base.clean(c.raw)}
                for q in args.q:
                    model = dataclasses.replace(base, kalman_q=q)
                    outs[f"q {q:g}"] = model.clean(c.raw)
                    for v in args.variants:
                        outs[f"q {q:g} {v}"] = variant_clean(model, c.raw, v == "late", True)
                for name, out in outs.items():
                    sq[name] = sq.get(name, 0.0) + float(np.nansum((out - c.clean) ** 2))
                count += c.clean.size
        names = names or list(sq)
        print(f"| {label} | " + " | ".join(f"{np.sqrt(sq[n] / count):.3f}" for n in names) + " |",
              flush=True)


if __name__ == "__main__":
    main()
