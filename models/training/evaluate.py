"""The accuracy benchmark: leave-one-subject-out on the CMU data, every method on the same inputs.

For every subject, both networks are trained on the other subjects (cached in a work folder), the
classic baselines are tuned on the other subjects' corrupted takes, and all methods clean the held-out
subject's takes, corrupted by each protocol with several seeds:

1. jitter only, 2. the paper's gaps + jitter, 3. one arm occluded for one 0.5-1.2 s stretch + jitter,
4. one arm missing for the whole take + jitter (protocols 1-4 on walking takes), 5. the paper's gaps
+ jitter on non-walking motion (everyday actions, running, balancing).

Scores are pooled over the takes of all folds per seed; the table shows the mean over seeds (and the
spread between seeds in the JSON).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mocapfilter.models.corruption import PROTOCOLS, CorruptTake
from mocapfilter.models.inference import CleaningModel, load_model
from mocapfilter.models.training import baselines
from mocapfilter.models.training.data import Take, load_takes
from mocapfilter.models.training.metrics import range_of_motion, score, smoothness_ratio
from mocapfilter.models.training.package import save_model
from mocapfilter.models.training.progress import Progress
from mocapfilter.models.training.train import TrainConfig, config_dict, train_default, train_paper
from mocapfilter.models.training.trainrun import bridge_of

ROWS = (  # (label, protocol, which takes)
    ("1 jitter", "jitter", "walking"),
    ("2 paper gaps", "paper_gaps", "walking"),
    ("3 occlusion", "occlusion", "walking"),
    ("4 arm missing", "arm_missing", "walking"),
    ("5 non-walking", "paper_gaps", "other"),
)
BASELINE_METHODS = ("corrupt", "linear", "linear_savgol", "one_euro", "kalman")
NET_METHODS = ("paper", "default")
METHODS = BASELINE_METHODS + NET_METHODS
TUNE_FRAMES = 6000  # source frames per training take used for tuning baselines (keeps it quick)


@dataclass
class Cell:
    """One method on one row: per-seed scores."""

    rmse: list[float] = field(default_factory=list)
    rmse_gaps: list[float] = field(default_factory=list)
    p95: list[float] = field(default_factory=list)
    smoothness: list[float] = field(default_factory=list)
    coverage: list[float] = field(default_factory=list)

    def mean(self, name: str) -> float:
        values = [v for v in getattr(self, name) if np.isfinite(v)]
        return float(np.mean(values)) if values else float("nan")


def _seed(*parts: object) -> int:
    return zlib.crc32("/".join(map(str, parts)).encode())


def benchmark_input(protocol: str, seed: int, take: Take) -> CorruptTake:
    """The corrupted take the benchmark scores every method on (the same for a protocol, seed
    and take in every run)."""
    return PROTOCOLS[protocol](take.elbows, take.fps, np.random.default_rng(_seed(protocol, seed,
                                                                                  take.name)))


def _selected(takes: list[Take], which: str) -> list[Take]:
    return [t for t in takes if t.walking == (which == "walking")]


def fold_models(train: list[Take], held: str, cfg: TrainConfig, work: Path,
                progress: bool) -> dict[str, CleaningModel]:
    """The two networks trained without subject ``held``, cached in ``work/fold-<held>``."""
    out = {}
    for name, trainer, kind in (("paper", train_paper, "paper"), ("default", train_default, "masked")):
        folder = work / f"fold-{held}" / name
        record = folder / "training.json"
        wanted = config_dict(cfg)
        if record.is_file() and _knobs(json.loads(record.read_text()).get("config"), name) == \
                _knobs(wanted, name):
            out[name] = load_model(folder)
            continue
        trainable = [t for t in train if t.walking] if name == "paper" else train
        if not trainable:
            continue
        gap, noise, log = trainer(train, cfg, progress=progress)
        save_model(folder, name, kind, gap, noise, cfg.default_past if kind == "masked" else 0,
                   {"config": wanted, "held_out": held, "log": log,
                    "subjects": sorted({t.subject for t in train})}, *bridge_of(cfg, kind, log))
        out[name] = load_model(folder)
    return out


def _knobs(config: dict | None, name: str) -> dict | None:
    """The part of a training config that shapes model ``name``: a cached paper model stays valid
    when only the default model's settings change, and the other way round."""
    if config is None:
        return None
    other = "default_" if name == "paper" else "paper_"
    return {k: v for k, v in config.items() if not k.startswith(other)}


def tuned_baselines(train: list[Take], protocol: str, which: str) -> dict[str, dict]:
    """Each baseline's best parameters on the training subjects' takes under ``protocol``."""
    rng = np.random.default_rng(_seed("tune", protocol, which))
    data = []
    for take in _selected(train, which):
        c = PROTOCOLS[protocol](take.elbows[:TUNE_FRAMES], take.fps, rng)
        data.append((c.raw, c.clean))
    if not data:
        return {m: dict(baselines.DEFAULT_PARAMS.get(m, {})) for m in BASELINE_METHODS}
    return {m: baselines.tune(m, data) for m in BASELINE_METHODS}


def run_method(method: str, raw: np.ndarray, params: dict[str, dict],
               models: dict[str, CleaningModel]) -> np.ndarray | None:
    if method in NET_METHODS:
        return models[method].clean(raw).astype(float) if method in models else None
    return baselines.BASELINES[method](raw, 30.0, **params[method])


def evaluate(data_dir: str | Path, work: str | Path, seeds: tuple[int, ...] = (0, 1, 2),
             cfg: TrainConfig | None = None, subjects: list[str] | None = None,
             progress: bool = True, on_take: Callable[[str, str, Take, CorruptTake, dict], None]
             | None = None) -> dict[str, dict[str, Cell]]:
    """Run the benchmark; returns ``{row label: {method: Cell}}``.

    ``on_take(row, fold, take, corrupted, outputs)`` sees every cleaned take (used for the plots).
    """
    cfg = cfg or TrainConfig()
    work = Path(work)
    takes = load_takes(data_dir, subjects)
    folds = sorted({t.subject for t in takes})
    pooled: dict[tuple[str, str, int], list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    bar = Progress(len(folds), "evaluating", enabled=progress)
    for held in folds:
        test = [t for t in takes if t.subject == held]
        train = [t for t in takes if t.subject != held]
        models = fold_models(train, held, cfg, work, progress=False)
        for label, protocol, which in ROWS:
            chosen = _selected(test, which)
            if not chosen:
                continue
            params = tuned_baselines(train, protocol, which)
            for seed in seeds:
                for take in chosen:
                    c = benchmark_input(protocol, seed, take)
                    outputs = {m: run_method(m, c.raw, params, models) for m in METHODS}
                    for m, out in outputs.items():
                        if out is not None:
                            pooled.setdefault((label, m, seed), []).append((out, c.clean, c.missing))
                    if on_take is not None and seed == seeds[0]:
                        on_take(label, held, take, c, outputs)
        bar.step(f"subject {held}")
    bar.close()
    table: dict[str, dict[str, Cell]] = {}
    for (label, method, _), parts in sorted(pooled.items()):
        pred = np.concatenate([p for p, _, _ in parts])
        clean = np.concatenate([c for _, c, _ in parts])
        gaps = np.concatenate([g for _, _, g in parts])
        s = score(pred, clean, gaps)
        cell = table.setdefault(label, {}).setdefault(method, Cell())
        for name, value in asdict(s).items():
            getattr(cell, name).append(value)
    return table


def format_table(table: dict[str, dict[str, Cell]]) -> str:
    """Markdown: one block per protocol, a row per method, the default's ratio to the best other."""
    lines = ["| protocol | method | RMSE | RMSE in gaps | p95 | smoothness | coverage |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for label, _, _ in ROWS:
        cells = table.get(label, {})
        for method in METHODS:
            if method not in cells:
                continue
            c = cells[method]
            lines.append(f"| {label} | {method} | {c.mean('rmse'):.2f} | {_fmt(c.mean('rmse_gaps'))} | "
                         f"{c.mean('p95'):.2f} | {c.mean('smoothness'):.2f} | {c.mean('coverage'):.2f} |")
    lines.append("")
    lines.append("| protocol | default RMSE | best other | its RMSE | ratio (goal <= 0.75) |")
    lines.append("|---|---:|---|---:|---:|")
    for label, _, _ in ROWS:
        cells = table.get(label, {})
        if "default" not in cells:
            continue
        others = {m: c.mean("rmse") for m, c in cells.items()
                  if m not in ("default", "corrupt") and np.isfinite(c.mean("rmse"))}
        best = min(others, key=others.get)
        d = cells["default"].mean("rmse")
        lines.append(f"| {label} | {d:.2f} | {best} | {others[best]:.2f} | {d / others[best]:.2f} |")
    return "\n".join(lines)


def _fmt(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.2f}"


def to_json(table: dict[str, dict[str, Cell]]) -> dict:
    return {label: {m: asdict(c) for m, c in cells.items()} for label, cells in table.items()}


def kinect_report(kinect_dir: str | Path, models: dict[str, CleaningModel],
                  plot_dir: Path | None = None) -> str:
    """Clean the real Kinect elbow curves: smoothness (vs the raw input) and range of motion kept."""
    from mocapfilter.models.plot import Curve, plot_panels
    from mocapfilter.skeleton.sources import native_stream, to_rate

    lines = ["| file | method | smoothness vs raw | range of motion kept (L / R) |", "|---|---|---:|---:|"]
    for path in sorted(Path(kinect_dir).glob("*.csv")):
        stream = to_rate(native_stream(path, kind="kinect"), 30.0)
        raw = np.stack([stream.left, stream.right], 1)
        filled = baselines.linear_interpolation(raw)
        rom_raw = range_of_motion(filled)
        outputs = {name: m.clean(raw).astype(float) for name, m in models.items()}
        for name, out in outputs.items():
            rom = range_of_motion(out) / rom_raw
            lines.append(f"| {path.stem} | {name} | {smoothness_ratio(out, filled):.2f} | "
                         f"{rom[0]:.2f} / {rom[1]:.2f} |")
        if plot_dir is not None:
            panels = [(f"{path.stem}: {side} elbow (real Kinect v2, no ground truth)",
                       [Curve("raw", raw[:, k], dotted=True)]
                       + [Curve(name, out[:, k]) for name, out in outputs.items()])
                      for k, side in enumerate(("left", "right"))]
            plot_panels(plot_dir / f"kinect_{path.stem}.png", stream.time - stream.time[0], panels)
    return "\n".join(lines)
