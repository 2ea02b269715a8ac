"""The accuracy benchmark: leave-one-subject-out on the CMU data, every method on the same inputs.

For every subject, the three networks (the paper's, the live default model and the whole-take
offline model) are trained on the other subjects (cached in a work folder), the
classic baselines are tuned on the other subjects' corrupted takes (for every condition on its
own: each filter's parameters picked by a grid search on the training subjects' takes corrupted
that way), and all methods clean the held-out subject's takes, corrupted by each condition with
several seeds:

- the five protocols: 1. jitter only, 2. the paper's gaps + jitter, 3. one arm occluded for one
  0.5-1.2 s stretch + jitter, 4. one arm missing for the whole take + jitter (1-4 on walking
  takes), 5. the paper's gaps + jitter on non-walking motion (everyday actions, running,
  balancing); all with Gaussian jitter of DEFAULT_JITTER_SIGMA (0.59 deg);
- the noise grid on walking takes: Gaussian jitter of 0.5, 1, 2, 3 and 5 deg, heavy-tailed
  (Student-t) jitter with outlier spikes, and a jitter level that changes within the take, each
  without gaps and with the paper's gaps; and 3 deg on non-walking motion, both ways.

Scores are pooled over the takes of all folds per seed; the tables show the mean over seeds (and
the spread between seeds in the JSON).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from mocapfilter.models.corruption import PROTOCOLS, Corruption, CorruptTake
from mocapfilter.models.inference import CleaningModel, load_model
from mocapfilter.models.offline import load_offline
from mocapfilter.models.training import baselines, offline
from mocapfilter.models.training.data import Take, load_takes
from mocapfilter.models.training.kalman_fit import fit_q
from mocapfilter.models.training.metrics import score
from mocapfilter.models.training.package import save_model
from mocapfilter.models.training.progress import Progress
from mocapfilter.models.training.train import (
    TrainConfig,
    config_dict,
    kalman_on,
    train_default,
    train_paper,
)
from mocapfilter.models.training.trainrun import model_options


@dataclass(frozen=True)
class Condition:
    """One row of the benchmark: a protocol on some takes, with a jitter recipe."""

    label: str
    protocol: str  # a key of corruption.PROTOCOLS
    which: str  # "walking" or "other" takes
    noise: Corruption | None = None  # None: the protocol's Gaussian jitter of DEFAULT_JITTER_SIGMA
    grid: bool = False  # a cell of the jitter x gaps grid (the live model's goal: <= 0.9x there)


# Heavy tails as the PRECOG Kinect v1 strikes have them (../shared/README.md: robust SD ~2 deg,
# plain SD ~5 deg, 5-9 % of the frames beyond 4 robust SDs): Student-t with 3 degrees of freedom
# at a robust SD of 2 deg, plus 2 % outlier spikes of 15-30 deg.
HEAVY = Corruption(jitter_sigma=2.0, tail_df=3.0, spike_prob=0.02, spike_deg=30.0)
# A level that changes within the take: segments of 3 s on average at 1.5 deg x [1/4, 4].
CHANGING = Corruption(jitter_sigma=1.5, change_s=3.0, change_ratio=4.0)
GRID_NOISE = (*((f"{s:g} deg", Corruption(jitter_sigma=s)) for s in (0.5, 1.0, 2.0, 3.0, 5.0)),
              ("heavy tails + spikes", HEAVY), ("changing level", CHANGING))

PROTOCOL_ROWS = (
    Condition("1 jitter", "jitter", "walking"),
    Condition("2 paper gaps", "paper_gaps", "walking"),
    Condition("3 occlusion", "occlusion", "walking"),
    Condition("4 arm missing", "arm_missing", "walking"),
    Condition("5 non-walking", "paper_gaps", "other"),
)
GRID_ROWS = tuple(Condition(f"{name}{suffix}", protocol, "walking", noise, grid=True)
                  for name, noise in GRID_NOISE
                  for suffix, protocol in (("", "jitter"), (" + gaps", "paper_gaps")))
OTHER_ROWS = tuple(Condition(f"non-walking 3 deg{suffix}", protocol, "other",
                             Corruption(jitter_sigma=3.0))
                   for suffix, protocol in (("", "jitter"), (" + gaps", "paper_gaps")))
ROWS = PROTOCOL_ROWS + GRID_ROWS + OTHER_ROWS

# The classic filters: fixed settings (SG9 = linear fill + a 9-tap quadratic Savitzky-Golay, the
# usual first step; the others at their DEFAULT_PARAMS) and tuned per condition ("tuned").
FIXED = {"linear": ("linear", {}),
         "sg9": ("linear_savgol", {"window": 9, "order": 2}),
         "one_euro_fixed": ("one_euro", baselines.DEFAULT_PARAMS["one_euro"]),
         "kalman_fixed": ("kalman", baselines.DEFAULT_PARAMS["kalman"])}
TUNED = {"sg_tuned": "linear_savgol", "one_euro_tuned": "one_euro", "kalman_tuned": "kalman"}
BASELINE_METHODS = ("corrupt", *FIXED, *TUNED)
NET_METHODS = ("paper", "default", "offline")
METHODS = BASELINE_METHODS + NET_METHODS
TUNE_FRAMES = 6000  # source frames per training take used for tuning baselines (keeps it quick)
GRID_GOAL, ROW_GOAL = 0.9, 1.0  # the live model's RMSE over the best baseline's: grid cells, any row
# The offline model's RMSE over the live model's, by protocol (issue 11): jitter only, the paper's
# gaps (every "+ gaps" row and non-walking protocol 5 too), one arm occluded, one arm missing.
OFFLINE_GOALS = {"jitter": 1.0, "paper_gaps": 0.95, "occlusion": 0.8, "arm_missing": 0.8}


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


def benchmark_input(row: Condition, seed: int, take: Take) -> CorruptTake:
    """The corrupted take the benchmark scores every method on (the same for a row, seed and take
    in every run; rows that differ only in their noise share the random stream, so at the same
    seed plain Gaussian rows have the same gaps and the same jitter draws, scaled)."""
    rng = np.random.default_rng(_seed(row.protocol, seed, take.name))
    return PROTOCOLS[row.protocol](take.elbows, take.fps, rng, noise=row.noise)


def _selected(takes: list[Take], which: str) -> list[Take]:
    return [t for t in takes if t.walking == (which == "walking")]


def fold_models(train: list[Take], held: str, cfg: TrainConfig, work: Path, progress: bool,
                quick: bool = False, names: tuple[str, ...] = NET_METHODS) -> dict[str, CleaningModel]:
    """The networks ``names`` trained without subject ``held``, cached in ``work/fold-<held>``
    (each retrained only when its cached training.json has other settings or subjects)."""
    out = {}
    subjects = sorted({t.subject for t in train})
    for name, trainer, kind in (("paper", train_paper, "paper"), ("default", train_default, "masked")):
        if name not in names and not (name == "default" and "offline" in names):
            continue  # (the offline model averages in the fold's default model's estimates)
        folder = work / f"fold-{held}" / name
        record = folder / "training.json"
        wanted = config_dict(cfg)
        if record.is_file():
            saved = json.loads(record.read_text())
            if _knobs(saved.get("config"), name) == _knobs(wanted, name) and \
                    saved.get("subjects") == subjects:
                out[name] = _with_kalman(load_model(folder), name, train, cfg)
                continue
        trainable = [t for t in train if t.walking] if name == "paper" else train
        if not trainable:
            continue
        gap, noise, log = trainer(train, cfg, progress=progress)
        save_model(folder, name, kind, gap, noise, cfg.default_past if kind == "masked" else 0,
                   {"config": wanted, "held_out": held, "log": log,
                    "subjects": subjects}, **model_options(cfg, kind, log))
        out[name] = _with_kalman(load_model(folder), name, train, cfg)
    if "offline" in names:
        out["offline"] = fold_offline(train, held, cfg.seed, work, progress, quick, out.get("default"))
    return {name: model for name, model in out.items() if name in names}


def offline_config(seed: int, quick: bool) -> offline.OfflineConfig:
    """The shipped offline model's configuration (``mocapfilter train --model offline``), or the
    tiny one of ``--quick``."""
    return offline.OfflineConfig(seed=seed, **(offline.QUICK if quick else {}))


def fold_offline(train: list[Take], held: str, seed: int, work: Path, progress: bool,
                 quick: bool = False, live: CleaningModel | None = None) -> CleaningModel:
    """The whole-take offline model trained without subject ``held``, cached in
    ``work/fold-<held>/offline``: reused when its training.json has the configuration and the
    subjects that training would use (JSON compares tuples as lists), else trained (about 12 min
    per fold on one thread). Its seen samples average in ``live``'s Kalman estimates: the
    fold's default model, so nothing of the held-out subject leaks in (None: the smooth alone)."""
    folder = work / f"fold-{held}" / "offline"
    record = folder / "training.json"
    wanted = json.loads(json.dumps(offline.config_dict(offline_config(seed, quick))))
    subjects = sorted({t.subject for t in train})
    saved = json.loads(record.read_text()) if record.is_file() else {}
    if saved.get("config") != wanted or saved.get("subjects") != subjects:
        offline.train_and_save(train, folder, offline_config(seed, quick), progress=progress,
                               command=f"mocapfilter eval (subject {held} held out)")
    return load_offline(folder, live)  # type: ignore[return-value]  # .clean(raw) as CleaningModel


def _with_kalman(model: CleaningModel, name: str, train: list[Take], cfg: TrainConfig
                 ) -> CleaningModel:
    """The default model with its Kalman smoother's q fitted on ``train`` (kalman_fit; cheap,
    and the networks do not depend on it, so a cached fold model trained before it existed
    stays valid: the value a fresh training writes into its metadata)."""
    if name != "default" or not kalman_on(cfg):
        return model
    return replace(model, kalman_q=fit_q(train, max_frames=cfg.max_frames_per_take)[0])


INFERENCE_ONLY = {"default_kalman"}  # options that change no network (see _with_kalman)


def _knobs(config: dict | None, name: str) -> dict | None:
    """The part of a training config that shapes model ``name``: a cached paper model stays valid
    when only the default model's settings change, and the other way round."""
    if config is None:
        return None
    other = "default_" if name == "paper" else "paper_"
    return {k: v for k, v in config.items() if not k.startswith(other) and k not in INFERENCE_ONLY}


def tuned_baselines(train: list[Take], row: Condition) -> dict[str, dict]:
    """Each tuned baseline's best parameters (a grid search, baselines.tune) on the training
    subjects' takes corrupted as ``row`` corrupts the held-out ones."""
    rng = np.random.default_rng(_seed("tune", row.protocol, row.which, row.label))
    data = []
    for take in _selected(train, row.which):
        c = PROTOCOLS[row.protocol](take.elbows[:TUNE_FRAMES], take.fps, rng, noise=row.noise)
        data.append((c.raw, c.clean))
    if not data:
        return {m: dict(baselines.DEFAULT_PARAMS[name]) for m, name in TUNED.items()}
    return {m: baselines.tune(name, data) for m, name in TUNED.items()}


def _cached_tuning(train: list[Take], row: Condition, folder: Path) -> dict[str, dict]:
    """:func:`tuned_baselines`, cached in ``folder/tuned.json`` per row (with the grids it used,
    so new grids retune)."""
    path = folder / "tuned.json"
    cache = json.loads(path.read_text()) if path.is_file() else {}
    key = json.dumps([row.label, row.protocol, row.which, repr(row.noise), TUNE_FRAMES,
                      baselines.DEFAULT_GRIDS], sort_keys=True)
    if key not in cache:
        cache[key] = tuned_baselines(train, row)
        folder.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(cache, indent=1) + "\n")
    return cache[key]


def run_method(method: str, raw: np.ndarray, params: dict[str, dict],
               models: dict[str, CleaningModel]) -> np.ndarray | None:
    """One method's output on ``raw``: a network (None when the fold has no such model), a
    baseline at its fixed settings, or at the row's tuned ``params``."""
    if method in NET_METHODS:
        return models[method].clean(raw).astype(float) if method in models else None
    if method in TUNED:
        return baselines.BASELINES[TUNED[method]](raw, 30.0, **params[method])
    name, fixed = FIXED.get(method, (method, {}))
    return baselines.BASELINES[name](raw, 30.0, **fixed)


@dataclass
class Results:
    """What :func:`evaluate` measured: ``table[row label][method]`` and the tuned parameters
    ``params[row label][fold][method]``."""

    table: dict[str, dict[str, Cell]]
    params: dict[str, dict[str, dict[str, dict]]]


def evaluate(data_dir: str | Path, work: str | Path, seeds: tuple[int, ...] = (0, 1, 2),
             cfg: TrainConfig | None = None, subjects: list[str] | None = None,
             progress: bool = True, on_take: Callable[[str, str, Take, CorruptTake, dict], None]
             | None = None, rows: tuple[Condition, ...] = ROWS,
             methods: tuple[str, ...] = METHODS, folds: list[str] | None = None,
             quick: bool = False) -> Results:
    """Run the benchmark on ``rows`` with ``methods``, on the takes of ``subjects`` (default:
    all), holding out each of ``folds`` in turn (default: every subject; a few for screening,
    still trained on all the others). ``quick``: the offline model's tiny configuration (as
    ``cfg`` is the live models' tiny one in a quick run).

    ``on_take(row, fold, take, corrupted, outputs)`` sees every cleaned take (used for the plots).
    """
    cfg = cfg or TrainConfig()
    work = Path(work)
    takes = load_takes(data_dir, subjects)
    folds = sorted({t.subject for t in takes} & set(folds or {t.subject for t in takes}))
    pooled: dict[tuple[str, str, int], list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
    params: dict[str, dict[str, dict[str, dict]]] = {}
    bar = Progress(len(folds), "evaluating", enabled=progress)
    for held in folds:
        test = [t for t in takes if t.subject == held]
        train = [t for t in takes if t.subject != held]
        models = fold_models(train, held, cfg, work, progress=False, quick=quick, names=methods)
        for row in rows:
            chosen = _selected(test, row.which)
            if not chosen:
                continue
            tuned = _cached_tuning(train, row, work / f"fold-{held}")
            params.setdefault(row.label, {})[held] = tuned
            for seed in seeds:
                for take in chosen:
                    c = benchmark_input(row, seed, take)
                    outputs = {m: run_method(m, c.raw, tuned, models) for m in methods}
                    for m, out in outputs.items():
                        if out is not None:
                            pooled.setdefault((row.label, m, seed), []).append(
                                (out, c.clean, c.missing))
                    if on_take is not None and seed == seeds[0]:
                        on_take(row.label, held, take, c, outputs)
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
    return Results(table, params)


def best_baseline(cells: dict[str, Cell]) -> tuple[str, float]:
    """The baseline (fixed or tuned, not the raw input) with the lowest RMSE on a row."""
    scores = {m: cells[m].mean("rmse") for m in BASELINE_METHODS
              if m in cells and m != "corrupt" and np.isfinite(cells[m].mean("rmse"))}
    best = min(scores, key=scores.get)
    return best, scores[best]


def format_table(table: dict[str, dict[str, Cell]], rows: tuple[Condition, ...] = ROWS,
                 model: str = "default") -> str:
    """Markdown: RMSE of every method on every row; then ``model`` against the best baseline and
    SG9 with the goal of the row; then the detail (gaps, p95, smoothness) of the five protocols."""
    present = [r for r in rows if r.label in table]
    methods = [m for m in METHODS if m != "corrupt" and any(m in table[r.label] for r in present)]
    lines = ["| condition | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    for r in present:
        cells = table[r.label]
        lines.append(f"| {r.label} | " + " | ".join(_fmt(cells[m].mean("rmse")) if m in cells else "-"
                                                 for m in methods) + " |")
    lines += ["", f"The live `{model}` model against the best baseline of each row (its goal):", "",
              f"| condition | {model} | best baseline | its RMSE | {model} / best | "
              f"{model} / SG9 | goal | met |", "|---|---:|---|---:|---:|---:|---:|---|"]
    for r in present:
        cells = table[r.label]
        if model not in cells:
            continue
        best, value = best_baseline(cells)
        d = cells[model].mean("rmse")
        lines.append(f"| {r.label} | {d:.2f} | {best} | {value:.2f} | {d / value:.2f} | "
                     f"{d / cells['sg9'].mean('rmse'):.2f} | <= {live_goal(r):g} | "
                     f"{'yes' if d / value <= live_goal(r) else 'no'} |")
    versus = format_offline(table, rows)
    if versus.count("\n") > 1:  # a row with both models
        lines += ["", "The whole-take `offline` model against the live `default` model (issue 11's "
                  "goal for the row's protocol) and against the best baseline:", "", versus]
    lines += ["", "The five protocols in detail (RMSE in the gaps: over the samples missing in the "
              "input; smoothness: jerk over the truth's; coverage: the share of samples with a value):",
              "", "| protocol | method | RMSE | RMSE in gaps | p95 | smoothness | coverage |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for r in present:
        if r not in PROTOCOL_ROWS:
            continue
        for method in METHODS:
            if method in table[r.label]:
                c = table[r.label][method]
                lines.append(f"| {r.label} | {method} | {c.mean('rmse'):.2f} | "
                             f"{_fmt(c.mean('rmse_gaps'))} | {c.mean('p95'):.2f} | "
                             f"{c.mean('smoothness'):.2f} | {c.mean('coverage'):.2f} |")
    return "\n".join(lines)


def live_goal(row: Condition) -> float:
    """Issue 11's bound on the live model's RMSE over the best baseline's for ``row``."""
    return GRID_GOAL if row.grid else ROW_GOAL


def offline_goal(row: Condition) -> float:
    """Issue 11's bound on the offline model's RMSE over the live model's for ``row``."""
    return OFFLINE_GOALS[row.protocol]


def goal_ratios(table: dict[str, dict[str, Cell]], rows: tuple[Condition, ...] = ROWS
                ) -> dict[str, dict[str, tuple[float, float]]]:
    """Per model ("default" against the best baseline, "offline" against "default"), per row:
    (its RMSE ratio, the goal)."""
    out: dict[str, dict[str, tuple[float, float]]] = {"default": {}, "offline": {}}
    for r in rows:
        cells = table.get(r.label, {})
        if "default" not in cells:
            continue
        d = cells["default"].mean("rmse")
        out["default"][r.label] = (d / best_baseline(cells)[1], live_goal(r))
        if "offline" in cells:
            out["offline"][r.label] = (cells["offline"].mean("rmse") / d, offline_goal(r))
    return out


def format_offline(table: dict[str, dict[str, Cell]], rows: tuple[Condition, ...] = ROWS) -> str:
    """Markdown: the offline model against the live default model (with the goal of the row's
    protocol) and against the best baseline, and the share of samples it gave a value (its RMSE
    is over those)."""
    lines = ["| condition | offline | default | offline / default | goal | met | best baseline "
             "| offline / best | offline coverage |", "|---|---:|---:|---:|---:|---|---|---:|---:|"]
    for r in rows:
        cells = table.get(r.label, {})
        if "offline" not in cells or "default" not in cells:
            continue
        o, d = cells["offline"].mean("rmse"), cells["default"].mean("rmse")
        best, value = best_baseline(cells)
        goal = offline_goal(r)
        lines.append(f"| {r.label} | {o:.2f} | {d:.2f} | {o / d:.2f} | <= {goal:g} | "
                     f"{'yes' if o / d <= goal else 'no'} | {best} ({value:.2f}) | {o / value:.2f} | "
                     f"{cells['offline'].mean('coverage'):.3f} |")
    return "\n".join(lines)


def format_params(params: dict[str, dict[str, dict[str, dict]]]) -> str:
    """Markdown: the tuned parameters of every row, fold by fold."""
    lines = ["| condition | fold | SG window / order | One Euro min cutoff (Hz) / beta | "
             "Kalman q (r = 4) |", "|---|---|---|---|---|"]
    for label, folds in params.items():
        for held, p in sorted(folds.items()):
            sg, oe, k = p["sg_tuned"], p["one_euro_tuned"], p["kalman_tuned"]
            lines.append(f"| {label} | {held} | {sg['window']} / {sg['order']} | "
                         f"{oe['min_cutoff']:g} / {oe['beta']:g} | {k['q']:g} |")
    return "\n".join(lines)


def _fmt(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.2f}"


def to_json(results: Results) -> dict:
    return {"rows": {label: {m: asdict(c) for m, c in cells.items()}
                     for label, cells in results.table.items()},
            "tuned": results.params}
