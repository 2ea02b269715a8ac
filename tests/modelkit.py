"""Test helpers: real ONNX model folders with random weights (mechanics, not accuracy).

Making them needs the train extra (torch, onnx): it is imported where a model is made, so a test
module can import these helpers where torch is missing and mark its model tests ``train``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from mocapfilter.models.inference import MODELS_DIR, CleaningModel, available_models, load_model


def random_models(folder: Path, seed: int = 0) -> dict[str, CleaningModel]:
    """Both model kinds exported to ONNX with seeded random weights, loaded with onnxruntime."""
    import torch

    from mocapfilter.models.training.nets import MaskedGapNet, PaperGapNet, PaperNoiseNet, ResidualNoiseNet
    from mocapfilter.models.training.package import save_model

    torch.manual_seed(seed)
    save_model(folder / "paper", "paper", "paper", PaperGapNet(), PaperNoiseNet(), 0, {})
    save_model(folder / "default", "default", "masked", MaskedGapNet(49, 32), ResidualNoiseNet(),
               32, {})
    return {name: load_model(folder / name) for name in ("paper", "default")}


def bridged_model(folder: Path, seed: int = 0) -> CleaningModel:
    """A default-layout model with every option on (seen bound, fitted smoother and regression with
    random weights, linear bridges in the gap stage and curved bridges after the noise stage)."""
    import torch

    from mocapfilter.models.training.nets import MaskedGapNet, ResidualNoiseNet
    from mocapfilter.models.training.package import save_model

    torch.manual_seed(seed)
    gap = MaskedGapNet(49, 32, seen_bound=2.0, smoother=True, regression=True, linear_bridges=True)
    with torch.no_grad():
        gap.smoother_w.uniform_(0.0, 2.0 / 49)  # (1, 49): one smoother
        gap.regression_w.normal_(0.0, 0.02)
        gap.regression_b.fill_(25.0)
    save_model(folder / "bridged", "bridged", "masked", gap, ResidualNoiseNet(), 32, {}, bridge=20,
               curve=(0.9, 0.7, 0.5, 0.2))
    return load_model(folder / "bridged")


def adaptive_model(folder: Path, seed: int = 0) -> CleaningModel:
    """A default-layout model that measures the jitter levels and rejects spikes: level inputs to
    both networks, a bank of four smoothers as the gap stage's base at every seen centre, the
    regression, a noise stage on a bank of three filters for missing samples only (the gate),
    seen samples from the Kalman smoother, the bridges with damping factors per gap length and
    jitter level (random weights)."""
    import torch

    from mocapfilter.models.training.nets import MaskedGapNet, ResidualNoiseNet
    from mocapfilter.models.training.package import save_model

    torch.manual_seed(seed)
    gap = MaskedGapNet(47, 32, seen_bound=2.0, smoother=True, regression=True, linear_bridges=True,
                       jitter_input=True, bank=4, smoother_seen=True, bound_level=1.5)
    noise = ResidualNoiseNet(jitter_input=True, bank=3)
    with torch.no_grad():
        gap.smoother_w.uniform_(0.0, 2.0 / 47)
        gap.regression_w.normal_(0.0, 0.02)
        gap.regression_b.fill_(25.0)
        noise.filter_w.uniform_(0.0, 2.0 / 9)
        noise.body[-1].weight.normal_(0.0, 0.05)
    curve = (0.9, 0.7, 0.5, 0.2, 0.6, 0.5, 0.3, 0.1, 0.3, 0.2, 0.1, 0.0)
    save_model(folder / "adaptive", "adaptive", "masked", gap, noise, 32, {}, bridge=18,
               curve=curve, despike=True, noise_gate=True, kalman_q=5e4)
    return load_model(folder / "adaptive")


def shipped_copies(folder: Path) -> dict[str, CleaningModel]:
    """The shipped ``paper`` and ``default`` folders copied into ``folder`` and loaded from there.

    For the daemon's mechanics tests, which need real model files but no torch: they run in the
    README's first test step, which installs none."""
    for name in ("paper", "default"):
        shutil.copytree(MODELS_DIR / name, folder / name)
    return {name: load_model(folder / name) for name in ("paper", "default")}


def shipped_models() -> dict[str, CleaningModel]:
    return {name: load_model(name) for name in available_models()}
