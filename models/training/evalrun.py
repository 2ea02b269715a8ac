"""``mocapfilter eval``: run the benchmark, write docs/accuracy.md, the JSON and the figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mocapfilter.models.inference import MODELS_DIR, available_models, load_model
from mocapfilter.models.plot import Curve, plot_panels
from mocapfilter.models.training.card import write_card
from mocapfilter.models.training.data import Take
from mocapfilter.models.training.evaluate import METHODS, evaluate, format_table, kinect_report, to_json
from mocapfilter.models.training.trainrun import train_config

FIGURE_TAKES = {"07_01", "35_01", "79_01", "49_18", "09_06"}  # one figure per protocol for these


def _figure_hook(out: Path):
    def hook(row: str, fold: str, take: Take, c, outputs: dict) -> None:
        if take.name not in FIGURE_TAKES:
            return
        time = np.arange(len(c.clean)) / 30.0
        panels = []
        for k, side in enumerate(("left", "right")):
            curves = [Curve("corrupt", c.raw[:, k], dotted=True)]
            curves += [Curve(m, outputs[m][:, k]) for m in ("default", "paper", "linear_savgol")
                       if outputs.get(m) is not None]
            curves.append(Curve("ideal", c.clean[:, k]))
            panels.append((f"{take.name} {side} elbow, protocol {row} (subject {fold} held out)",
                           curves))
        slug = row.split()[0]
        plot_panels(out / "figures" / f"protocol{slug}_{take.name}.png", time, panels)
    return hook


def run_eval(data: str, work: Path, out: Path, seeds: tuple[int, ...], subjects: list[str] | None,
             kinect: str | None = None, update_cards: bool = False, quick: bool = False) -> str:
    cfg = train_config(0, quick)
    table = evaluate(data, work, seeds, cfg, subjects, on_take=_figure_hook(out))
    text = format_table(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "accuracy.json").write_text(json.dumps(to_json(table), indent=1) + "\n")
    command = (f"mocapfilter eval --data {data} --seeds {' '.join(map(str, seeds))}"
               + (f" --kinect {kinect}" if kinect else ""))
    sections = [f"Measured with `{command}`; methods: {', '.join(METHODS)}.", "", text]
    if kinect:
        shipped = {name: load_model(name) for name in available_models()}
        sections += ["", "Real Kinect v2 elbows (no ground truth): smoothness = mean |third "
                     "difference| of the output over that of the linearly filled raw input; range "
                     "of motion kept = 5-95 % span of the output over that of the input.", "",
                     kinect_report(kinect, shipped, out / "figures")]
    (out / "accuracy.md").write_text("\n".join(sections) + "\n")
    if update_cards:
        for name in available_models():
            first_table = text.split("\n\n")[0].splitlines()
            rows = first_table[:2] + [line for line in first_table[2:] if f"| {name} |" in line]
            write_card(MODELS_DIR / name, f"Leave-one-subject-out on CMU (`{command}`; the full "
                       "comparison with the classic filters is in docs/accuracy.md):\n\n"
                       + "\n".join(rows))
    return "\n".join(sections)
