"""Clean training and evaluation takes: both elbow curves of every CMU trial, at the source rate."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.amc import read_amc
from mocapfilter.skeleton.angles import elbows_from_amc
from mocapfilter.skeleton.asf import read_asf
from mocapfilter.skeleton.cmu import cmu_fps

WALK_WORDS = ("walk",)  # CMU index descriptions that count as walking (the paper's training motion)


@dataclass(frozen=True)
class Take:
    """One clean take: ``elbows`` is ``(n, 2)`` degrees (left, right) at ``fps``."""

    name: str  # e.g. "07_01"
    subject: str  # e.g. "07"
    fps: float
    elbows: np.ndarray
    description: str = ""

    @property
    def walking(self) -> bool:
        return any(w in self.description.lower() for w in WALK_WORDS)


def _descriptions(index: Path) -> dict[tuple[int, int], str]:
    if not index.is_file():
        return {}
    with open(index, newline="", encoding="utf-8") as handle:
        out = {}
        for row in csv.DictReader(handle):
            try:
                out[int(row["Subject"]), int(row["Trial #"])] = row["Motion Description"]
            except (KeyError, ValueError):
                continue
        return out


def load_takes(data_dir: str | Path, subjects: list[str] | None = None) -> list[Take]:
    """Every trial of every subject folder (``07/07.asf`` + ``07/07_*.amc``) under ``data_dir``."""
    data_dir = Path(data_dir)
    descriptions = _descriptions(data_dir / "index.csv")
    takes = []
    folders = sorted(p for p in data_dir.iterdir() if p.is_dir())
    for folder in folders:
        if subjects is not None and folder.name not in subjects:
            continue
        asf = folder / f"{folder.name}.asf"
        if not asf.is_file():
            continue
        skeleton = read_asf(asf)
        for amc in sorted(folder.glob("*.amc")):
            fps = cmu_fps(amc, data_dir / "index.csv") or 120.0
            angles = elbows_from_amc(read_amc(amc, skeleton, fps), skeleton)
            subject, trial = amc.stem.split("_")[:2]
            takes.append(Take(amc.stem, folder.name, fps,
                              np.stack([angles["left"], angles["right"]], axis=1),
                              descriptions.get((int(subject), int(trial)), "")))
    return takes
