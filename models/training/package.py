"""Saving a trained model: the two ONNX stages, the training log, and a model card with checksums."""

from __future__ import annotations

import hashlib
import json
import platform
from pathlib import Path

from torch import nn

from mocapfilter.models.training.export import save_onnx


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_model(folder: str | Path, name: str, kind: str, gap: nn.Module, noise: nn.Module,
               past: int, training: dict, bridge: int = 0, curve: tuple[float, ...] = (),
               despike: bool = False, noise_gate: bool = False, kalman_q: float = 0.0) -> Path:
    """Write ``gap.onnx``, ``noise.onnx`` and ``training.json`` into ``folder``; returns it.

    ``training`` holds the config, the data (subjects, takes, frames) and the loss history; it is
    what the model card is written from (:func:`write_card`). ``bridge``, ``curve``, ``despike``,
    ``noise_gate`` and ``kalman_q``: see :class:`mocapfilter.models.inference.CleaningModel`
    (stored as ONNX metadata; 0, () and False = none).
    """
    folder = Path(folder)
    meta = {"mocapfilter.name": name, "mocapfilter.kind": kind, "mocapfilter.past": str(past)}
    if bridge:
        meta["mocapfilter.bridge"] = str(bridge)
    if curve:
        meta["mocapfilter.bridge_curve"] = ",".join(f"{d:g}" for d in curve)
    if despike:
        meta["mocapfilter.despike"] = "1"
    if noise_gate:
        meta["mocapfilter.noise_gate"] = "1"
    if kalman_q:
        meta["mocapfilter.kalman_q"] = repr(float(kalman_q))
    save_onnx(gap, folder / "gap.onnx", meta | {"mocapfilter.stage": "gap"})
    save_onnx(noise, folder / "noise.onnx", meta | {"mocapfilter.stage": "noise"})
    record = dict(training)
    record["sha256"] = {f: sha256(folder / f) for f in ("gap.onnx", "noise.onnx")}
    record["environment"] = {"python": platform.python_version(),
                             "torch": __import__("torch").__version__}
    (folder / "training.json").write_text(json.dumps(record, indent=1) + "\n")
    return folder
