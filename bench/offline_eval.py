"""The whole-take offline model measured: held-out accuracy against the live model and the classic
filters, and its speed beside a bare onnxruntime run; prints markdown tables.

    .venv/bin/python bench/offline_eval.py accuracy --data ../shared/data/cmu [--seeds 0 1 2]
        [--work .mocapfilter-eval/offline] [--folds 07 35 ...] [--fold-live] [--json FILE]
    .venv/bin/python bench/offline_eval.py speed [--frames 300000] [--repeat 3]

accuracy: leave-one-subject-out on the CMU subjects, the same folds as ``mocapfilter eval``: for
every held-out subject the offline model is trained on the other four (``mocapfilter eval``'s fold
models: cached in ``--work`` as eval caches them, keyed by configuration and subjects; eval's own
work folder shares them), the classic baselines are tuned per condition on the other subjects' takes
under that condition (Savitzky-Golay window and order, One Euro's cutoff and beta, Kalman's noise
ratio; ``baselines.tune``), and every method cleans the held-out takes, corrupted by each condition
with every seed. ``offline_classical`` is the offline model's classical estimate without its
network. ``live`` is the shipped default model (``load_model("default")``), trained on all
five subjects, the held-out one included, so the comparison favours it; ``--fold-live`` adds
``live_fold``, the default model's recipe trained without the held-out subject, as the benchmark does.
RMSE (deg) pooled over the takes of all folds per seed, mean over seeds. ``mocapfilter eval``
scores the same fold models on its whole benchmark (docs/accuracy.md); this adds the classical
estimate alone, the shipped live model, the gaps' RMSE and the share of gap samples left missing.

speed: one 300,000-frame take (CMU walks and everyday actions end to end, jitter, the paper's
gaps, occlusions), cleaned by the shipped offline model; beside it, in the same run, onnxruntime
alone on the same input channels in one call (no chunking, no features), and the live model.

Issue 11's targets for the offline model: RMSE <= 0.8x the live model's on the occlusion and
arm-missing conditions, <= 0.95x on the paper's gaps, <= 1.0x on jitter only.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocapfilter.models.corruption import PROTOCOLS, CorruptTake
from mocapfilter.models.inference import FLEXION_RANGE, load_model
from mocapfilter.models.offline import features, load_offline

CONDITIONS = (  # (label, protocol, jitter sigma (deg), which takes)
    ("jitter 0.5", "jitter", 0.5, "walking"),
    ("jitter 1", "jitter", 1.0, "walking"),
    ("jitter 3", "jitter", 3.0, "walking"),
    ("jitter 5", "jitter", 5.0, "walking"),
    ("paper gaps", "paper_gaps", 0.59, "walking"),
    ("occlusion 0.5-1.2 s", "occlusion", 0.59, "walking"),
    ("arm missing", "arm_missing", 0.59, "walking"),
    ("non-walking, paper gaps", "paper_gaps", 0.59, "other"),
)
TUNED = ("linear_savgol", "one_euro", "kalman")
TUNE_FRAMES = 6000  # source frames per training take used for tuning (as mocapfilter eval)
TARGETS = {"jitter": 1.0, "paper_gaps": 0.95, "occlusion": 0.8, "arm_missing": 0.8}


def corrupted(protocol: str, sigma: float, seed: int, take) -> CorruptTake:
    """The input every method gets for a condition, seed and take (the same in every run)."""
    key = zlib.crc32(f"offline-eval/{protocol}/{sigma}/{seed}/{take.name}".encode())
    return PROTOCOLS[protocol](take.elbows, take.fps, np.random.default_rng(key), sigma=sigma)


def _selected(takes: list, which: str) -> list:
    return [t for t in takes if t.walking == (which == "walking")]


def tuned_params(train: list, protocol: str, sigma: float, which: str) -> dict[str, dict]:
    """Each tuned baseline's best parameters on the training subjects' takes under the condition."""
    from mocapfilter.models.training import baselines

    rng = np.random.default_rng(zlib.crc32(f"offline-eval/tune/{protocol}/{sigma}/{which}".encode()))
    data = []
    for take in _selected(train, which):
        c = PROTOCOLS[protocol](take.elbows[:TUNE_FRAMES], take.fps, rng, sigma=sigma)
        data.append((c.raw, c.clean))
    if not data:
        return {m: dict(baselines.DEFAULT_PARAMS[m]) for m in TUNED}
    return {m: baselines.tune(m, data) for m in TUNED}


@dataclass
class Scores:
    """Squared errors of one method in one condition, per seed: all samples and gap samples."""

    sse: dict[int, float] = field(default_factory=dict)
    count: dict[int, int] = field(default_factory=dict)
    gap_sse: dict[int, float] = field(default_factory=dict)
    gap_count: dict[int, int] = field(default_factory=dict)
    unfilled: int = 0  # samples missing in the input that the method left without a value ...
    missing: int = 0  # ... of all samples missing in the input (every seed)

    def add(self, seed: int, out: np.ndarray, c: CorruptTake) -> None:
        err = out - c.clean
        ok = np.isfinite(err)
        gaps = ok & c.missing
        for target, counts, mask in ((self.sse, self.count, ok), (self.gap_sse, self.gap_count, gaps)):
            target[seed] = target.get(seed, 0.0) + float(np.sum(err[mask] ** 2))
            counts[seed] = counts.get(seed, 0) + int(mask.sum())
        self.unfilled += int((c.missing & ~np.isfinite(out)).sum())
        self.missing += int(c.missing.sum())

    def rmse(self, gaps: bool = False) -> float:
        sse, count = (self.gap_sse, self.gap_count) if gaps else (self.sse, self.count)
        values = [np.sqrt(sse[s] / count[s]) for s in sse if count[s]]
        return float(np.mean(values)) if values else float("nan")


def classical(model, raw: np.ndarray) -> np.ndarray:
    """The offline model's classical estimate alone (its base curve, no network): what the
    network adds is the difference."""
    f = features(np.where(np.isfinite(raw), raw, np.nan), model.fitted)
    return np.where(f.known, np.clip(f.base, *FLEXION_RANGE), np.nan)


def fold_networks(train: list, held: str, work: Path, seed: int, live: bool) -> dict:
    """The offline model (and, with ``live``, the default model's recipe) trained without
    subject ``held``: ``mocapfilter eval``'s fold models, cached in ``work`` as eval caches them
    (point ``--work`` at eval's work folder to share them)."""
    from mocapfilter.models.training.evaluate import fold_models
    from mocapfilter.models.training.trainrun import train_config

    names = ("offline", "default") if live else ("offline",)
    return fold_models(train, held, train_config(seed), work, progress=True, names=names)


def accuracy(args: argparse.Namespace) -> dict[str, dict[str, Scores]]:
    from mocapfilter.models.training import baselines
    from mocapfilter.models.training.data import load_takes

    takes = load_takes(args.data)
    folds = args.folds or sorted({t.subject for t in takes})
    live = load_model("default")
    table: dict[str, dict[str, Scores]] = {}
    for held in folds:
        test = [t for t in takes if t.subject == held]
        train = [t for t in takes if t.subject != held]
        nets = fold_networks(train, held, Path(args.work), args.train_seed, args.fold_live)
        offline = nets["offline"]
        models = {"offline": offline.clean, "offline_classical": functools.partial(classical, offline),
                  "live": live.clean}
        if args.fold_live:
            models["live_fold"] = nets["default"].clean
        for label, protocol, sigma, which in CONDITIONS:
            chosen = _selected(test, which)
            if not chosen:
                continue
            params = tuned_params(train, protocol, sigma, which)
            methods = {"linear": baselines.linear_interpolation}
            methods |= {m: functools.partial(baselines.BASELINES[m], fps=30.0, **params[m])
                        for m in TUNED}
            methods |= models
            for seed in args.seeds:
                for take in chosen:
                    c = corrupted(protocol, sigma, seed, take)
                    for name, clean in methods.items():
                        table.setdefault(label, {}).setdefault(name, Scores()).add(seed, clean(c.raw), c)
        print(f"subject {held} done", file=sys.stderr)
    return table


def format_accuracy(table: dict[str, dict[str, Scores]]) -> str:
    """The RMSE table (offline / live: against ``live_fold`` where it was trained, as the issue's
    targets compare), the gaps' RMSE, and the share of gap samples a method left without a value
    (a method's RMSE is over the samples it gave a value)."""
    methods = list(next(iter(table.values())))
    live = "live_fold" if "live_fold" in methods else "live"
    lines = ["| condition | " + " | ".join(methods) + f" | offline / {live} | target |",
             "|---|" + "---:|" * (len(methods) + 2)]
    for label, protocol, _, _ in CONDITIONS:
        if label not in table:
            continue
        row = table[label]
        ratio = row["offline"].rmse() / row[live].rmse()
        target = TARGETS.get(protocol) if "non-walking" not in label else None
        lines.append(f"| {label} | " + " | ".join(f"{row[m].rmse():.2f}" for m in methods)
                     + f" | {ratio:.2f} | {'<= ' + format(target, '.2f') if target else '-'} |")
    lines += ["", "RMSE in the gaps only (samples missing in the input):", "",
              "| condition | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    for label, _, _, _ in CONDITIONS:
        if label in table and np.isfinite(table[label]["offline"].rmse(gaps=True)):
            lines.append(f"| {label} | " + " | ".join(f"{table[label][m].rmse(gaps=True):.2f}"
                                                      for m in methods) + " |")
    left = [(label, row) for label, row in table.items()
            if any(s.unfilled for s in row.values())]
    if left:
        lines += ["", "Share of the gap samples left without a value (not in the RMSE above):", "",
                  "| condition | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
        lines += [f"| {label} | " + " | ".join(f"{row[m].unfilled / max(row[m].missing, 1):.1%}"
                                               for m in methods) + " |" for label, row in left]
    return "\n".join(lines)


def speed_take(frames: int) -> np.ndarray:
    """A long take of real motion: CMU takes end to end at 30 fps, corrupted (jitter, the paper's
    gaps, a one-arm occlusion per take); a synthetic swing when ../shared is absent."""
    from mocapfilter.models.training.data import load_takes

    data = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cmu"
    parts, total, seed = [], 0, 0
    takes = load_takes(data) if data.is_dir() else []
    while takes and total < frames:
        for take in takes:
            rng = np.random.default_rng(seed)
            seed += 1
            c = PROTOCOLS["paper_gaps" if seed % 2 else "occlusion"](take.elbows, take.fps, rng, sigma=1.0)
            parts.append(c.raw)
            total += len(c.raw)
    if not parts:
        t = np.arange(frames) / 30.0
        raw = np.column_stack([30 + 20 * np.sin(2 * np.pi * t / 1.1), 35 - 20 * np.sin(2 * np.pi * t / 1.1)])
        raw[np.random.default_rng(0).uniform(size=raw.shape) < 0.3] = np.nan
        return raw
    return np.concatenate(parts)[:frames]


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def speed(args: argparse.Namespace) -> str:
    raw = speed_take(args.frames)
    offline, live = load_offline(Path(args.model)), load_model("default")
    f = features(raw, offline.fitted)
    x = np.ascontiguousarray(f.x[None])
    offline.clean(raw[:2000])
    rows = [
        ("offline clean (features + network, chunked)", _best(lambda: offline.clean(raw), args.repeat)),
        ("  of which features (numpy)", _best(lambda: features(raw, offline.fitted), args.repeat)),
        ("  of which network, chunked", _best(lambda: offline.corrections(f.x), args.repeat)),
        ("reference: onnxruntime alone, one call", _best(lambda: offline.session.run(None, {"x": x}),
                                                         args.repeat)),
        ("reference: live default clean", _best(lambda: live.clean(raw), args.repeat)),
    ]
    never = raw.copy()
    never[:, 1] = np.nan  # the right arm never seen: the offline model runs the live one too
    rows += [("offline clean, the right arm never seen", _best(lambda: offline.clean(never),
                                                               args.repeat)),
             ("reference: live default clean of it", _best(lambda: live.clean(never), args.repeat))]
    ref = rows[3][1]
    lines = [f"{len(raw)} frames x 2 elbows ({len(raw) / 30 / 60:.0f} minutes at 30 fps), "
             f"{np.isnan(raw).mean():.0%} missing; best of {args.repeat}",
             "", "| what | seconds | frames/s | time / onnxruntime alone |", "|---|---:|---:|---:|"]
    lines += [f"| {name} | {t:.3f} | {len(raw) / t:,.0f} | {t / ref:.2f} |" for name, t in rows]
    lines.append(f"\nA 10-minute take (18,000 frames) at this rate: {18000 / len(raw) * rows[0][1]:.3f} s.")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    acc = sub.add_parser("accuracy")
    acc.add_argument("--data", required=True)
    acc.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    acc.add_argument("--work", default=".mocapfilter-eval/offline")
    acc.add_argument("--folds", nargs="+")
    acc.add_argument("--train-seed", type=int, default=0)
    acc.add_argument("--fold-live", action="store_true")
    acc.add_argument("--json")
    spd = sub.add_parser("speed")
    spd.add_argument("--frames", type=int, default=300_000)
    spd.add_argument("--repeat", type=int, default=3)
    spd.add_argument("--model", default=str(Path(__file__).resolve().parents[1] / "models" / "trained"
                                            / "offline"))
    args = parser.parse_args()
    if args.what == "speed":
        print(speed(args))
        return 0
    import torch

    torch.set_num_threads(1)  # the machine is shared; training runs on one thread
    table = accuracy(args)
    print(format_accuracy(table))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {label: {m: {"rmse": s.rmse(), "rmse_gaps": s.rmse(gaps=True),
                         "unfilled": s.unfilled, "missing": s.missing} for m, s in row.items()}
             for label, row in table.items()}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
