"""Model cards: what a shipped model was trained on, how, with which seed, how well it does."""

from __future__ import annotations

import json
from pathlib import Path

from mocapfilter.models.training.package import sha256
from mocapfilter.models.windows import BRIDGE_BINS, BRIDGE_LEVELS

DESCRIPTIONS = {
    "paper": "The source paper's two networks (Lynch, 'Utilizing Neural Networks for the Correction "
             "of Motion Capture Data'): a gap network 18 -> 31 tanh -> 31 tanh -> 1 on linearly "
             "interpolated input (9 samples spaced 4 frames of the target elbow and 9 of the other), "
             "trained with Rprop for 250 epochs against jitter-only targets, then a noise network "
             "9 -> 10 tanh -> 1 on 9 adjacent gap outputs, trained with scaled conjugate gradient "
             "against clean targets. Trained on the left elbow of walking takes; the right elbow is "
             "cleaned with the inputs mirrored. Live, gaps are interpolated only where their end is "
             "within the 16-frame lookahead, otherwise the last value is held.",
    "default": "mocapfilter's default model. Gap stage: a dense window of both elbows (history and "
               "16 frames ahead) as the live stream allows it, plus the missing-sample mask, -> an "
               "MLP that predicts both elbows as a correction of the interpolated centre value "
               "(at most 2 deg where the centre sample was seen). Two classical estimates, fitted "
               "in closed form, take the network's place where they are known to do better: an arm "
               "seen at every tap of the window is a least-squares fixed-lag linear smoother of its "
               "own window (fitted on jitter-only draws of every take), and an arm with no sample "
               "in reach while the other is seen (out of view) is a ridge regression on the other "
               "arm's window (fitted on the walking takes); a missing centre sample whose gap ends "
               "within the window keeps its linear interpolation. Noise stage: 9 adjacent gap "
               "outputs of both elbows -> a small MLP correction. Last, a missing sample whose gap "
               "ends within the 20-frame latency is output on a cubic curve between the gap's ends "
               "whose end slopes are the motion's (read over 2 frames outside each end), damped "
               "toward the straight line by a factor per gap length fitted by least squares on the "
               "training corruptions, faded in over 6 frames from the output before it (ONNX "
               "metadata `mocapfilter.bridge`, `mocapfilter.bridge_curve`). "
               "Trained with Adam and a Huber loss on every "
               "motion in the training data (walking, running, balancing, everyday actions) under a "
               "mix of jitter, the paper's gaps, long one-arm occlusions and a whole arm missing, "
               "with left/right mirrored copies (the gap loss counts the rows the fitted estimates "
               "cover, which train nothing).",
}

# What each noise-adaptive option of the default recipe adds to its description (issue 11).
ADAPTIVE = {
    "default_despike": "Outlier spikes are rejected first: a sample farther than max(4 measured "
                       "levels, 8 deg) from the line through three of its four neighbours becomes "
                       "a missing sample (final 2 frames later, so the gap stage sees 14 frames of "
                       "the despiked stream ahead).",
    "default_jitter_input": "Each arm's jitter level, measured from the stream (a robust MAD of "
                            "third differences over the last 31, about one second, the same "
                            "value live and in batch), is an input of both networks.",
    "default_bank": "The fixed-lag smoother is a bank of {default_bank} smoothers fitted for "
                    "levels 0.25 x 2^k deg, blended by the arm's measured level.",
    "default_smoother_seen": "The smoother is the gap stage's base at every seen centre sample "
                             "(the network's bounded correction on top where the window has gaps).",
    "default_noise_gate": "The noise stage cleans only samples missing in the stream; a seen "
                          "sample is the gap stage's output.",
    "default_kalman": "In place of that, a seen sample is the estimate of a constant-velocity "
                      "Kalman filter with a "
                      "fixed-lag (18-frame) RTS smoother, each sample's measurement variance its "
                      "arm's measured level squared, its white-acceleration density q fitted on "
                      "the training takes' jitter draws ({kalman_q} deg^2/s^3); so is a "
                      "missing sample in a gap of at most 2 frames (mostly a despiked spike).",
    "default_noise_bank": "The noise stage's base is a bank of {default_noise_bank} linear filters "
                          "of the gap outputs blended by the level, its MLP a correction of it.",
    "default_bridge_levels": "The bridges' damping factors are fitted per gap length and jitter "
                             "level.",
    "default_noise_spread": "Training jitter: a spread, log-uniform 0.2-6 deg, with Student-t "
                            "tails, spikes, slow wobble and a level changing within the take.",
    "default_regression_narrow": "The out-of-view regression is fitted on the narrow jitter "
                                 "(0.3-1.2 deg) all the same: fitted on the spread, it was worse "
                                 "at every level.",
}


def description(name: str, cfg: dict, log: dict | None = None) -> str:
    """The model's description, with a sentence for every noise-adaptive option ``cfg`` has on
    (and the values its training fitted, ``log``)."""
    values = cfg | {"kalman_q": f"{(log or {}).get('kalman_q', 0.0):g}"}
    extra = [text.format(**values) for key, text in ADAPTIVE.items()
             if name == "default" and _on(key, cfg.get(key))
             and (key != "default_regression_narrow" or cfg.get("default_noise_spread"))
             and (key != "default_kalman" or "kalman_q" in (log or {}))]
    return " ".join([DESCRIPTIONS.get(name, ""), *extra])


def _on(key: str, value: object) -> bool:
    """Whether an option is on: True, or a bank of more than one member (noise bank: any)."""
    if isinstance(value, bool) or value is None:
        return bool(value)
    return float(value) > (1 if key == "default_bank" else 0)


def write_card(folder: str | Path, metrics_md: str | None = None) -> Path:
    """Write ``MODEL_CARD.md`` from ``training.json`` (and held-out metrics, when given)."""
    folder = Path(folder)
    record = json.loads((folder / "training.json").read_text())
    name = record.get("name", folder.name)
    cfg = record.get("config", {})
    log = record.get("log", {})
    lines = [
        f"# Model card: `{name}`",
        "",
        description(name, cfg, log),
        "",
        "## Files",
        "",
        "| file | sha256 |",
        "|---|---|",
        *[f"| `{f}` | `{sha256(folder / f)}` |" for f in ("gap.onnx", "noise.onnx")],
        "",
        "Inputs and outputs are degrees (0 = straight arm) at 30 fps; the ONNX metadata "
        "(`mocapfilter.kind`, `mocapfilter.past`) says which window layout the gap stage takes. "
        f"Latency: {cfg.get('latency_frames', 20)} frames ("
        + ("2 for despiking, 14 lookahead" if cfg.get("default_despike") else "16 lookahead")
        + " + 4 for the noise stage).",
        "",
        "## Training",
        "",
        f"- Data: CMU Graphics Lab Motion Capture Database, subjects {', '.join(record.get('subjects', []))} "
        f"({record.get('takes', '?')} takes, {record.get('frames_30fps', '?')} frames at 30 fps); "
        + ("walking takes only." if name == "paper" else "every take."),
        f"- Seed: {cfg.get('seed')}; configuration: `{json.dumps(cfg, sort_keys=True)}`",
        f"- Training windows: {log.get('windows', '?')}; final training loss: gap "
        f"{_last(log.get('gap_loss'))}, noise {_last(log.get('noise_loss'))}",
        *(_curve_lines(log["bridge_curve"]) if log.get("bridge_curve") else []),
        f"- Reproduce: `{record.get('command', 'mocapfilter train')}` "
        f"({record.get('seconds', 0):.0f} s on {record.get('machine', 'the development machine')}).",
        f"- Environment: {json.dumps(record.get('environment', {}))}",
        "",
        "## Held-out accuracy",
        "",
        metrics_md or "Run `mocapfilter eval` (see docs/accuracy.md): the benchmark trains this model "
                      "without each subject in turn and scores it on that subject.",
        "",
        "The data used to train this model was obtained from mocap.cs.cmu.edu. The database was "
        "created with funding from NSF EIA-0196217.",
        "",
    ]
    path = folder / "MODEL_CARD.md"
    path.write_text("\n".join(lines))
    return path


def _curve_lines(curve: list[float]) -> list[str]:
    """The bridges' damping factors, per gap length (and per jitter level when there are more)."""
    per_gap = len(BRIDGE_BINS) + 1
    if len(curve) == per_gap:
        return [f"- Bridge curve damping per gap length ({_bins()} missing frames): "
                f"{', '.join(f'{d:g}' for d in curve)}"]
    edges = (0.0, *BRIDGE_LEVELS)
    names = [f"{a:g}-{b:g} deg" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    names.append(f"over {BRIDGE_LEVELS[-1]:g} deg")
    return [f"- Bridge curve damping per gap length ({_bins()} missing frames), per measured "
            "jitter level: " + "; ".join(
                f"{name}: {', '.join(f'{d:g}' for d in curve[k * per_gap:(k + 1) * per_gap])}"
                for k, name in enumerate(names))]


def _bins() -> str:
    """The gap-length bins of the bridge curve, in words (1-6, 7-15, ..., over 25)."""
    edges = (0, *BRIDGE_BINS)
    spans = [f"{a + 1}-{b}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return ", ".join(spans) + f", over {BRIDGE_BINS[-1]}"


def _last(values: list[float] | None) -> str:
    return f"{values[-1]:.4f}" if values else "?"
