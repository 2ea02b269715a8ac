"""Test helpers: real ONNX model folders with random weights (mechanics, not accuracy)."""

from __future__ import annotations

from pathlib import Path

import torch

from models.inference import CleaningModel, available_models, load_model
from models.nets import MaskedGapNet, PaperGapNet, PaperNoiseNet, ResidualNoiseNet
from models.package import save_model


def random_models(folder: Path, seed: int = 0) -> dict[str, CleaningModel]:
    """Both model kinds exported to ONNX with seeded random weights, loaded with onnxruntime."""
    torch.manual_seed(seed)
    save_model(folder / "paper", "paper", "paper", PaperGapNet(), PaperNoiseNet(), 0, {})
    save_model(folder / "default", "default", "masked", MaskedGapNet(49, 32), ResidualNoiseNet(),
               32, {})
    return {name: load_model(folder / name) for name in ("paper", "default")}


def shipped_models() -> dict[str, CleaningModel]:
    return {name: load_model(name) for name in available_models()}
