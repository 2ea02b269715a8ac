"""Where the offline model's network helps: its correction everywhere, only in arms where one
of the two arms moves periodically (what `OfflineModel.clean_marked` does since 2026-12-18), and
nowhere, on eval's held-out folds (docs/offline_model.md, "The network only where the motion
repeats").

    .venv/bin/python bench/offline_gate.py [--data ../shared/data/cmu] [--work .mocapfilter-eval/pinned]
        [--seed 0] [--rows "5 non-walking" ...]

Needs the fold offline models that ``mocapfilter eval --work DIR`` cached. RMSE (deg) over the
samples each output gave a value, pooled over every fold's held-out takes, one seed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mocapfilter.models import offline as off
from mocapfilter.models.inference import FLEXION_RANGE, load_model
from mocapfilter.models.training.data import load_takes
from mocapfilter.models.training.evaluate import ROWS, _selected, benchmark_input

ROWS_DEFAULT = ("1 jitter", "2 paper gaps", "3 occlusion", "4 arm missing", "3 deg + gaps",
                "5 non-walking", "non-walking 3 deg", "non-walking 3 deg + gaps")
MODES = ("everywhere", "periodic arm", "nowhere")


def output(model: off.OfflineModel, raw: np.ndarray, mode: str) -> np.ndarray:
    """The whole take at once, with the network's correction where ``mode`` says."""
    raw = np.where(np.isfinite(raw), raw, np.nan)
    f = off.features(raw, model.fitted)
    if not f.usable:
        return np.full(raw.shape, np.nan)
    model.chunk = len(raw)
    correction = model.corrections(f.x)
    periodic = off.survey(raw, model.fitted).periodic
    if mode == "periodic arm":
        correction *= np.array([periodic[k] or periodic[1 - k] for k in (0, 1)])
    elif mode == "nowhere":
        correction[:] = 0.0
    return np.where(f.known, np.clip(f.base + correction, *FLEXION_RANGE), np.nan)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="../shared/data/cmu")
    parser.add_argument("--work", default=".mocapfilter-eval/pinned")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rows", nargs="+", default=list(ROWS_DEFAULT))
    args = parser.parse_args()
    takes = load_takes(args.data)
    print("| condition | " + " | ".join(MODES) + " |")
    print("|---|" + "---:|" * len(MODES))
    for label in args.rows:
        row = next(r for r in ROWS if r.label == label)
        sq, count = dict.fromkeys(MODES, 0.0), dict.fromkeys(MODES, 0)
        for folder in sorted(Path(args.work).glob("fold-*")):
            chosen = _selected([t for t in takes if t.subject == folder.name[5:]], row.which)
            if not chosen:
                continue
            model = load_model(folder / "offline")
            for take in chosen:
                c = benchmark_input(row, args.seed, take)
                for mode in MODES:
                    out = output(model, c.raw, mode)
                    ok = np.isfinite(out)
                    sq[mode] += float(np.sum((out[ok] - c.clean[ok]) ** 2))
                    count[mode] += int(ok.sum())
        print(f"| {label} | " + " | ".join(f"{np.sqrt(sq[m] / max(count[m], 1)):.3f}"
                                           for m in MODES) + " |", flush=True)


if __name__ == "__main__":
    main()
