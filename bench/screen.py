"""Screen a default-model variant on part of the benchmark: ``mocapfilter eval``'s folds and rows.

    .venv/bin/python bench/screen.py NAME [key=value ...] [--subjects 07 35 79] [--seeds 0]
                                     [--work .mocapfilter-eval] [--base base] [--reuse]
                                     [--out docs [--kinect ../shared/data/kinect]]

Trains the default model with the TrainConfig overrides ``key=value`` (Python literals) on all
subjects but each of ``--subjects`` in turn (cached in WORK/NAME; the paper and offline models
and the tuned baselines are copied from WORK/BASE when there), runs every benchmark row on the
held-out subject and prints the RMSE table and the default model's ratios to the best baseline, as
``mocapfilter eval`` does. With all five subjects and seeds 0 1 2 it is the full benchmark.
``--out DIR`` writes the whole page as ``mocapfilter eval --out`` does (accuracy.md, the JSON,
the figures; ``--kinect``: the real recordings, cleaned by the shipped models), for the folds
given only: for when the folds that ``mocapfilter eval`` would still train do not fit.
"""

from __future__ import annotations

import argparse
import ast
import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

from mocapfilter.daemon.cli import pin_training

pin_training()  # the kernels and thread count of mocapfilter train/eval, before torch loads

from mocapfilter.models.training.evalrun import run_eval  # noqa: E402
from mocapfilter.models.training.evaluate import METHODS, evaluate, format_table  # noqa: E402
from mocapfilter.models.training.train import config_dict  # noqa: E402
from mocapfilter.models.training.trainrun import train_config  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("name")
    parser.add_argument("overrides", nargs="*", help="TrainConfig key=value")
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared/data/cmu"))
    parser.add_argument("--subjects", nargs="+", default=["07", "79"], help="the folds")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--work", type=Path, default=Path(".mocapfilter-eval"))
    parser.add_argument("--base", default="base")
    parser.add_argument("--reuse", action="store_true",
                        help="score the cached default models of WORK/NAME whatever their config")
    parser.add_argument("--out", type=Path, help="write accuracy.md, its JSON and figures here")
    parser.add_argument("--kinect", help="with --out: real recordings (mocapfilter eval --kinect)")
    args = parser.parse_args()
    cfg = train_config(0)
    for item in args.overrides:
        key, value = item.split("=", 1)
        cfg = replace(cfg, **{key: ast.literal_eval(value)})
    work = args.work / args.name
    for subject in args.subjects:
        base = args.work / args.base / f"fold-{subject}"
        target = work / f"fold-{subject}"
        target.mkdir(parents=True, exist_ok=True)
        for model in ("paper", "offline"):  # neither depends on the default model's settings
            if (base / model).is_dir() and not (target / model).exists():
                shutil.copytree(base / model, target / model)
        if (base / "tuned.json").is_file() and not (target / "tuned.json").exists():
            shutil.copy(base / "tuned.json", target / "tuned.json")
    if args.reuse:  # as if each cached model had been trained with this config
        for record in work.glob("fold-*/default/training.json"):
            saved = json.loads(record.read_text())
            saved["config"] = config_dict(cfg)
            record.write_text(json.dumps(saved, indent=1) + "\n")
    title = (f"{args.name}: {' '.join(args.overrides)} (subjects {' '.join(args.subjects)}, "
             f"seeds {' '.join(map(str, args.seeds))})")
    if args.out:  # the page, for the default recipe as it stands (overrides are not pages)
        if args.overrides:
            parser.error("--out writes the page of the default recipe: no key=value overrides")
        command = " ".join(["bench/screen.py", args.name, "--subjects", *args.subjects,
                            "--seeds", *map(str, args.seeds), "--out", str(args.out)]
                           + (["--kinect", args.kinect] if args.kinect else []))
        print(title)
        print(run_eval(args.data, work, args.out, tuple(args.seeds), None, args.kinect,
                       folds=args.subjects, command=command))
        return 0
    results = evaluate(args.data, work, tuple(args.seeds), cfg, folds=args.subjects,
                       methods=tuple(m for m in METHODS if m != "offline"))  # live variants
    print(title)
    print(format_table(results.table).split("\n\nThe five protocols")[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
