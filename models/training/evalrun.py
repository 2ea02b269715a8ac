"""``mocapfilter eval``: run the benchmark, write docs/accuracy.md, the JSON and the figures."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from mocapfilter.models.inference import MODELS_DIR, available_models, load_model
from mocapfilter.models.plot import Curve, plot_panels
from mocapfilter.models.training import offline
from mocapfilter.models.training.card import write_card
from mocapfilter.models.training.data import Take, load_takes
from mocapfilter.models.training.evaluate import (
    METHODS,
    PROTOCOL_ROWS,
    ROWS,
    best_baseline,
    evaluate,
    format_params,
    format_table,
    goal_ratios,
    to_json,
)
from mocapfilter.models.training.realdata import real_report
from mocapfilter.models.training.trainrun import train_config

FIGURE_TAKES = {"07_01", "35_01", "79_01", "49_18", "09_06"}  # one figure per protocol for these
FIGURE_ROWS = {"3 deg": "3deg", "3 deg + gaps": "3deg_gaps", "heavy tails + spikes": "heavy",
               "changing level": "changing"} | {r.label: r.label.split()[0] for r in PROTOCOL_ROWS}


CONDITIONS = (
    "Conditions: the five protocols (Gaussian jitter of 0.59 deg: 1 jitter only, 2 the paper's "
    "gaps, 3 one arm occluded 0.5-1.2 s, 4 one arm missing all take, all on walking; 5 the paper's "
    "gaps on non-walking motion); the grid on walking, each without and with the paper's gaps: "
    "Gaussian jitter of 0.5, 1, 2, 3 and 5 deg, heavy tails + spikes (Student-t, 3 degrees of "
    "freedom, robust SD 2 deg, plus 2 % spikes of 15-30 deg), a changing level (1.5 deg x 1/4-4, "
    "segments of 3 s on average); and 3 deg on non-walking motion. Methods: linear fill; SG9 = "
    "linear fill + a 9-tap quadratic Savitzky-Golay; One Euro and the fixed-lag (20 frames) "
    "Kalman smoother at fixed settings (`_fixed`); the same three tuned for every condition on "
    "its own (`_tuned`: the window and order, the min cutoff and beta, the noise ratio picked by "
    "a grid search on the training subjects' takes under that condition, then scored on the "
    "held-out subject); the paper's networks, the live default model and the whole-take "
    "offline model (`mocapfilter clean`'s, docs/offline_model.md), each trained without the "
    "held-out subject. The goal of the live model: RMSE at most 0.9x the best baseline (fixed or "
    "tuned) in every cell of the grid, at most 1.0x elsewhere. The goal of the offline model "
    "(the table after the live model's): RMSE at most 0.8x the live model's with one arm "
    "occluded or missing, 0.95x with the paper's gaps (every row with gaps), 1.0x with jitter "
    "only. The offline model leaves "
    "a sample missing where nothing can be estimated (more than 1 s beyond an arm's first or last "
    "seen sample with no template there, an arm never seen beside one that does not repeat); its "
    "RMSE is over the samples it gave a value, and its coverage says how many that is.")
REAL = (
    "Real recordings (no ground truth), cleaned by the shipped models (the live `default`, the "
    "whole-take `offline`, the paper's): jerk = mean |third difference| of the output, pooled "
    "over the curves; range of motion = 5-95 % span of the output, per curve, over SG9's. The "
    "tuned baselines are tuned on CMU takes under the heavy-tailed recipe at the set's measured "
    "jitter level. The RGB-D excerpt's elbows come from the product's own pose + depth path "
    "(BlazePose on the colour image, lifted with the registered depth, the person the tracker "
    "follows, per-arm confidence 0.5 as the daemon's default; one sample per colour/depth pair). "
    "Goal: jerk at least 1.5x lower than SG9's (jerk / SG9 <= 0.67), range of motion within 3 % "
    "of SG9's (the median over the curves).")


def _figure_hook(out: Path):
    def hook(row: str, fold: str, take: Take, c, outputs: dict) -> None:
        slug = FIGURE_ROWS.get(row)
        if take.name not in FIGURE_TAKES or slug is None:
            return
        time = np.arange(len(c.clean)) / 30.0
        panels = []
        for k, side in enumerate(("left", "right")):
            curves = [Curve("corrupt", c.raw[:, k], dotted=True)]
            curves += [Curve(m, outputs[m][:, k]) for m in ("default", "offline", "paper", "sg_tuned",
                                                           "sg9")
                       if outputs.get(m) is not None]
            curves.append(Curve("ideal", c.clean[:, k]))
            panels.append((f"{take.name} {side} elbow, {row} (subject {fold} held out)", curves))
        plot_panels(out / "figures" / f"protocol{slug}_{take.name}.png", time, panels)
    return hook


def run_eval(data: str, work: Path, out: Path, seeds: tuple[int, ...], subjects: list[str] | None,
             kinect: str | None = None, update_cards: bool = False, quick: bool = False,
             folds: list[str] | None = None, command: str = "", rgbd: str | None = None,
             intrinsics: tuple[float, float, float, float] | None = None) -> str:
    """The benchmark (and, with ``kinect``, the real recordings under that folder: Kinect v2
    labanotation and Kinect v1 PRECOG CSVs, found in it or its subfolders; with ``rgbd``, the
    elbows of that RGB-D folder through the pose + depth path, colour camera ``intrinsics``).
    ``folds``: hold out only these subjects (each still trained on all the others;
    bench/screen.py), ``command``: how it was run, for the page (default: the ``mocapfilter
    eval`` command line)."""
    cfg = train_config(0, quick)
    start, started = time.monotonic(), time.time()
    results = evaluate(data, work, seeds, cfg, subjects, on_take=_figure_hook(out), folds=folds,
                       quick=quick)
    text = format_table(results.table)
    record = to_json(results)
    out.mkdir(parents=True, exist_ok=True)
    command = command or (f"mocapfilter eval --data {data} --seeds {' '.join(map(str, seeds))}"
                          + (f" --subjects {' '.join(subjects)}" if subjects else "")
                          + (f" --kinect {kinect}" if kinect else "")
                          + (f" --rgbd {rgbd} --intrinsics {' '.join(map(str, intrinsics))}"
                             if rgbd and intrinsics else "")
                          + (" --quick" if quick else ""))
    sections = [f"Measured with `{command}`; methods: {', '.join(m for m in METHODS if m != 'corrupt')}"
                " (RMSE in degrees, held-out subjects, mean over the seeds).", "", CONDITIONS, "",
                text, "", "Tuned parameters, per condition and fold (grid search on the training "
                "subjects):", "", format_params(results.params)]
    if kinect or rgbd:
        shipped = {name: load_model(name) for name in (*available_models(), "offline")}
        summary, record["real"] = real_report(kinect, shipped, load_takes(data, subjects),
                                              out / "figures", rgbd, intrinsics)
        sections += ["", REAL, "", summary]
    sections[1:1] = ["", goals_summary(goal_ratios(results.table), record.get("real", {}))]
    sections += ["", plot_links(out / "figures", started)]
    record["seconds"] = time.monotonic() - start
    (out / "accuracy.json").write_text(json.dumps(record, indent=1) + "\n")
    (out / "accuracy.md").write_text("\n".join(sections) + "\n")
    if update_cards:
        for name in (*available_models(), "offline"):
            writer = offline.write_card if name == "offline" else write_card
            writer(MODELS_DIR / name, f"Leave-one-subject-out on CMU (`{command}`; the full "
                   "comparison with the classic filters and the other models is in "
                   "docs/accuracy.md):\n\n" + card_rows(results.table, name))
    return "\n".join(sections)


def goals_summary(ratios: dict[str, dict[str, tuple[float, float]]], real: dict) -> str:
    """Markdown: issue 11's goals and how far each model is from them, from the tables below."""
    protocol_labels = {r.label for r in PROTOCOL_ROWS}

    def rows(model: str, against: str) -> str:
        cells = ratios[model]
        met = [label for label, (ratio, goal) in cells.items() if ratio <= goal]
        protocols = "; ".join(f"{label} {ratio:.2f}x (<= {goal:g}: {'met' if ratio <= goal else 'not met'})"
                              for label, (ratio, goal) in cells.items() if label in protocol_labels)
        return (f"RMSE over {against}'s met in {len(met)} of {len(cells)} rows; the five "
                f"protocols: {protocols}")

    lines = ["Issue 11's goals, as measured below:", ""]
    if ratios["default"]:
        lines.append(f"- Live `default`: {rows('default', 'the best baseline')}.")
    if ratios["offline"]:
        lines.append(f"- Whole-take `offline`: {rows('offline', 'the live default model')}.")
    for sensor, scores in real.items():
        models = [m for m in ("default", "offline") if m in scores["goal_met"]]
        lines.append(f"- Real data, {sensor} (jerk <= 1/1.5 of SG9's, range of motion within 3 %): "
                     + "; ".join(f"`{m}` {'met' if scores['goal_met'][m] else 'not met'} (jerk "
                                 f"{scores['jerk_over_sg9'][m]:.2f}x SG9's, range of motion "
                                 f"{scores['rom_over_sg9'][m]:.3f}x)" for m in models) + ".")
    return "\n".join(lines)


def plot_links(folder: Path, since: float) -> str:
    """Markdown: links to the figures this run wrote into ``folder`` (modified since ``since``),
    by kind."""
    kinds = {"protocol": "Benchmark takes (first seed; the input, the networks, SG9 and tuned SG, "
             "the truth)", "kinect": "Kinect v2", "precog": "Kinect v1 (PRECOG)",
             "rgbd": "RGB-D through the pose + depth path"}
    written = sorted(p.name for p in folder.glob("*.png") if p.stat().st_mtime >= since)
    lines = ["Plots:", ""]
    for prefix, title in kinds.items():
        names = [n for n in written if n.startswith(prefix)]
        if names:
            lines.append(f"- {title}: " + ", ".join(f"[{n.removesuffix('.png')}](figures/{n})"
                                                    for n in names))
    return "\n".join(lines)


def card_rows(table: dict, name: str) -> str:
    """Markdown: model ``name``'s RMSE on every row beside the best baseline's (and, for the
    offline model, the live default model's)."""
    live = name == "offline"
    lines = ["| condition | RMSE | best baseline (RMSE) |" + (" live default (RMSE) |" if live else ""),
             "|---|---:|---|" + ("---:|" if live else "")]
    for row in ROWS:
        cells = table.get(row.label, {})
        if name in cells:
            best, value = best_baseline(cells)
            extra = f" {cells['default'].mean('rmse'):.2f} |" if live and "default" in cells else ""
            lines.append(f"| {row.label} | {cells[name].mean('rmse'):.2f} | {best} ({value:.2f}) |"
                         + extra)
    return "\n".join(lines)
