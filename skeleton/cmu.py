"""Frame rates of CMU trials: AMC files carry none, the database index (index.csv) does."""

from __future__ import annotations

import csv
import re
from pathlib import Path

_TRIAL = re.compile(r"(\d+)_(\d+)\.amc$", re.IGNORECASE)


def find_index(amc_path: str | Path) -> Path | None:
    """The CMU ``index.csv`` in the AMC's folder or one of its parents, if there is one."""
    for folder in Path(amc_path).resolve().parents:
        candidate = folder / "index.csv"
        if candidate.is_file():
            return candidate
    return None


def cmu_fps(amc_path: str | Path, index: str | Path | None = None) -> float | None:
    """Frame rate of a CMU trial named like ``79_01.amc`` from the index, or None if unknown."""
    match = _TRIAL.search(Path(amc_path).name)
    index = Path(index) if index else find_index(amc_path)
    if match is None or index is None:
        return None
    subject, trial = int(match.group(1)), int(match.group(2))
    with open(index, newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            try:
                if int(row["Subject"]) == subject and int(row["Trial #"]) == trial:
                    return float(row["framerate"])
            except (KeyError, ValueError):
                continue
    return None
