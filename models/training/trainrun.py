"""``mocapfilter train``: train one model on a CMU folder and save it with its model card."""

from __future__ import annotations

import platform
import time
from pathlib import Path

import torch

from mocapfilter.models.training.card import write_card
from mocapfilter.models.training.data import load_takes
from mocapfilter.models.training.package import save_model
from mocapfilter.models.training.train import (
    TrainConfig,
    config_dict,
    delay,
    train_default,
    train_paper,
)

QUICK = dict(paper_gap_epochs=20, paper_noise_iterations=20, default_epochs=2, default_draws=1,
             default_noise_epochs=1, max_frames_per_take=400)


def train_config(seed: int = 0, quick: bool = False) -> TrainConfig:
    """The shipped configuration, or a tiny one for smoke tests."""
    return TrainConfig(seed=seed, **(QUICK if quick else {}))


def model_options(cfg: TrainConfig, kind: str, log: dict) -> dict:
    """What a model of ``kind`` ships with beside its networks (``save_model``'s options): the
    default model's bridges (frames of the despiked stream, the curve fitted in its training,
    ``log``), despiking, noise-stage gate and the Kalman smoother's q (fitted, ``log``); the
    paper's none."""
    if kind != "masked":
        return {}
    return {"bridge": cfg.default_bridge - delay(cfg) if cfg.default_bridge else 0,
            "curve": tuple(log.get("bridge_curve", ())), "despike": cfg.default_despike,
            "noise_gate": cfg.default_noise_gate, "kalman_q": float(log.get("kalman_q", 0.0))}


def train_and_save(name: str, data: str | Path, folder: str | Path, seed: int = 0,
                   quick: bool = False, command: str = "", progress: bool = True) -> Path:
    """Train model ``name`` ("paper", "default" or "offline") on every take under ``data``; write
    ``folder``."""
    cfg = train_config(seed, quick)
    takes = load_takes(data)
    if not takes:
        raise FileNotFoundError(f"no CMU takes (NN/NN.asf + NN/NN_*.amc) under {data}")
    if name == "offline":  # the whole-take model: its own recipe (models/training/offline.py)
        from mocapfilter.models.training import offline
        done = offline.train_and_save(takes, folder, offline.OfflineConfig(
            seed=seed, **(offline.QUICK if quick else {})),
            command or f"mocapfilter train --data {data} --model offline -o OUT", progress)
        offline.write_card(done)
        return done
    used = [t for t in takes if t.walking] if name == "paper" else takes
    start = time.monotonic()
    if name == "paper":
        gap, noise, log = train_paper(takes, cfg, progress=progress)
        kind, past = "paper", 0
    elif name == "default":
        gap, noise, log = train_default(takes, cfg, progress=progress)
        kind, past = "masked", cfg.default_past
    else:
        raise ValueError(f"unknown model {name!r}: expected paper or default")
    record = {
        "name": name,
        "config": config_dict(cfg),
        "subjects": sorted({t.subject for t in used}),
        "takes": len(used),
        "frames_30fps": int(sum(len(t.elbows) * 30 / t.fps for t in used)),
        "log": log,
        "command": command or f"mocapfilter train --data {data} --model {name} -o OUT",
        "seconds": time.monotonic() - start,
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
    }
    folder = save_model(folder, name, kind, gap, noise, past, record,
                        **model_options(cfg, kind, log))
    write_card(folder)
    return folder
