"""Kinect v1 skeleton CSV reader (the PRECOG strike recordings) and their elbow angles.

Line 1 names the 20 joints of the Kinect SDK 1.x ``JointType`` order, separated by ``; ``. Every
later line is one frame: 20 fields ``x y z`` (metres, skeleton space) separated by ``;``, then the
action label tagged by hand (an integer). The files carry no timestamps and no tracking states:
the rate is the sensor's nominal 30 fps, and a joint at exactly (0, 0, 0) (a frame the tracker
lost; a whole file of them exists) is a missing sample, never a position.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.angles import flexion_from_positions
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.numbers import parse_float, parse_int

JOINTS = (
    "HipCenter", "Spine", "ShoulderCenter", "Head",
    "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
    "ShoulderRight", "ElbowRight", "WristRight", "HandRight",
    "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
    "HipRight", "KneeRight", "AnkleRight", "FootRight",
)
ARM_JOINTS = {"left": (4, 5, 6), "right": (8, 9, 10)}  # shoulder, elbow, wrist of that side
NOMINAL_FPS = 30.0  # Kinect v1 skeleton rate; the files have no timestamps


@dataclass
class PrecogRecording:
    """One PRECOG take: ``positions`` ``(n, 20, 3)`` metres, ``labels`` ``(n,)`` action ids."""

    positions: np.ndarray
    labels: np.ndarray
    path: str | None = None

    def __len__(self) -> int:
        return len(self.labels)


def read_precog_csv(path: str | Path) -> PrecogRecording:
    """Read a PRECOG CSV; bad input raises :class:`MocapFormatError` naming file and line, with
    the frames before the bad line as its ``partial``."""
    path = Path(path)
    return parse_precog_csv(path.read_bytes().decode("utf-8", errors="replace"), path)


def parse_precog_csv(text: str, path: str | Path | None = None) -> PrecogRecording:
    """Parse PRECOG CSV text (see :func:`read_precog_csv`)."""
    lines = [line.removesuffix("\r") for line in text.split("\n")]
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MocapFormatError(path, None, "no header line")
    header = [name.strip() for name in lines[0].split(";")]
    if header != list(JOINTS):
        raise MocapFormatError(path, 1, f"expected the header of the {len(JOINTS)} Kinect v1 "
                               f"joints ({'; '.join(JOINTS[:3])}; ...), got {lines[0][:60]!r}")
    positions, labels = [], []
    for number, line in enumerate(lines[1:], start=2):
        try:
            frame, label = _frame(line, path, number)
        except MocapFormatError as err:
            err.partial = _recording(positions, labels, path)
            raise
        positions.append(frame)
        labels.append(label)
    return _recording(positions, labels, path)


def _frame(line: str, path: str | Path | None, number: int) -> tuple[list[list[float]], int]:
    fields = line.split(";")
    if len(fields) != len(JOINTS) + 1:
        raise MocapFormatError(path, number, f"expected {len(JOINTS)} joints 'x y z' and an action "
                               f"label separated by ';', got {len(fields)} fields")
    frame = []
    for joint, field in zip(JOINTS, fields[:-1], strict=True):
        tokens = field.split()
        if len(tokens) != 3:
            raise MocapFormatError(path, number, f"expected 'x y z' for {joint}, got {field[:40]!r}")
        frame.append([parse_float(t, path, number, f"{axis} of {joint}")
                      for t, axis in zip(tokens, "xyz", strict=True)])
    return frame, parse_int(fields[-1].strip(), path, number, "the action label")


def _recording(positions: list, labels: list, path: str | Path | None) -> PrecogRecording:
    return PrecogRecording(np.array(positions, dtype=np.float64).reshape(-1, len(JOINTS), 3),
                           np.array(labels, dtype=np.int64), str(path) if path is not None else None)


def precog_elbows(rec: PrecogRecording) -> dict[str, np.ndarray]:
    """Elbow flexion (deg, 0 = straight) per side; NaN where shoulder, elbow or wrist is at
    (0, 0, 0) (the tracker lost it)."""
    out = {}
    for side, joints in ARM_JOINTS.items():
        p = rec.positions[:, joints]
        lost = np.any(np.all(p == 0.0, axis=-1), axis=1)
        out[side] = np.where(lost, np.nan, flexion_from_positions(p[:, 0], p[:, 1], p[:, 2]))
    return out
