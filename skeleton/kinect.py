"""Kinect v2 skeleton CSV reader (the labanotation recordings) and elbow angles with a confidence.

One line per frame: a timestamp in 100 ns ticks (about 330 000 between frames at 30 fps), then the
25 joints in Kinect v2 ``JointType`` order as ``x, y, z`` (metres, camera space) and a tracking
state (0 not tracked, 1 inferred, 2 tracked), then a trailing comma.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.angles import flexion_from_positions
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.numbers import NUMBER_RE, parse_float
from mocapfilter.skeleton.resample import MAX_GAP_S

JOINTS = (
    "SpineBase", "SpineMid", "Neck", "Head",
    "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
    "ShoulderRight", "ElbowRight", "WristRight", "HandRight",
    "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
    "HipRight", "KneeRight", "AnkleRight", "FootRight",
    "SpineShoulder", "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight",
)
NOT_TRACKED, INFERRED, TRACKED = 0, 1, 2
TICKS_PER_SECOND = 10_000_000
ARM_JOINTS = {"left": (4, 5, 6), "right": (8, 9, 10)}  # shoulder, elbow, wrist of that side
FIELDS = 1 + 4 * len(JOINTS)

# A whole well-formed line; a line that does not match is diagnosed field by field.
_TICKS = r"\d{1,18}"  # fits int64
_LINE = re.compile(rf"{_TICKS}(?:,{NUMBER_RE.pattern},{NUMBER_RE.pattern},{NUMBER_RE.pattern},[012])"
                   rf"{{{len(JOINTS)}}},?", re.ASCII)


@dataclass
class KinectRecording:
    """A Kinect skeleton recording; positions are kept as read, whatever their tracking state."""

    time: np.ndarray  # (n,) seconds since the first frame
    positions: np.ndarray  # (n, 25, 3) metres, camera space
    states: np.ndarray  # (n, 25) int8: NOT_TRACKED, INFERRED or TRACKED
    path: str | None = None

    def __len__(self) -> int:
        return len(self.time)

    @property
    def fps(self) -> float:
        """Frame rate from the median spacing, robust to the odd dropped frame; NaN below 2 frames."""
        if len(self.time) < 2:
            return float("nan")
        return float(1.0 / np.median(np.diff(self.time)))


def read_kinect_csv(path: str | Path) -> KinectRecording:
    """Read a Kinect skeleton CSV; bad input raises :class:`MocapFormatError` naming file and line.

    The error's ``partial`` is the recording up to the line before the bad one.
    """
    path = Path(path)
    # Undecodable bytes become U+FFFD, which no field accepts: the error then names the line.
    return parse_kinect_csv(path.read_bytes().decode("utf-8", errors="replace"), path)


def parse_kinect_csv(text: str, path: str | Path | None = None) -> KinectRecording:
    """Parse Kinect skeleton CSV text (see :func:`read_kinect_csv`)."""
    lines = [line.removesuffix("\r") for line in text.split("\n")]
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MocapFormatError(path, None, "no frames")
    bad = next((i for i, line in enumerate(lines) if not _LINE.fullmatch(line)), len(lines))
    good = [line.split(",", FIELDS)[:FIELDS] for line in lines[:bad]]
    ticks = np.array([int(f[0]) for f in good], dtype=np.int64)
    values = np.array([f[1:] for f in good], dtype=float).reshape(len(good), len(JOINTS), 4)
    # The line pattern cannot see overflow ('1e999'): the first such line is bad too.
    overflow = np.flatnonzero(~np.isfinite(values).all(axis=(1, 2)))
    if overflow.size:
        bad = int(overflow[0])
    step = np.diff(ticks[:bad])
    backwards = np.flatnonzero((step <= 0) | (step > MAX_GAP_S * TICKS_PER_SECOND))
    if backwards.size:
        bad = int(backwards[0]) + 1
    rec = _recording(ticks[:bad], values[:bad], path)
    if bad == len(lines):
        return rec
    try:
        _diagnose(lines[bad], bad + 1, path, int(ticks[bad - 1]) if bad else None)
    except MocapFormatError as err:
        err.partial = rec
        raise
    raise AssertionError(f"line {bad + 1} was refused but _diagnose found nothing wrong")


def _recording(ticks: np.ndarray, values: np.ndarray, path: str | Path | None) -> KinectRecording:
    time = (ticks - ticks[0]) / TICKS_PER_SECOND if len(ticks) else np.zeros(0)
    return KinectRecording(time, values[..., :3].copy(), values[..., 3].astype(np.int8),
                           str(path) if path is not None else None)


def _diagnose(line: str, number: int, path: str | Path | None, previous: int | None) -> None:
    """Raise the precise error for a line that the fast checks refused."""
    fields = line.split(",")
    if len(fields) == FIELDS + 1 and fields[-1] == "":
        fields.pop()  # the trailing comma
    if len(fields) != FIELDS:
        raise MocapFormatError(path, number, f"expected {FIELDS} comma-separated values (a timestamp "
                               f"and x, y, z, state for {len(JOINTS)} joints), got {len(fields)}")
    if not re.fullmatch(_TICKS, fields[0], re.ASCII):
        raise MocapFormatError(path, number, "expected a timestamp (an integer of 100 ns ticks, "
                               f"at most 18 digits), got {fields[0][:40]!r}")
    if previous is not None and int(fields[0]) <= previous:
        raise MocapFormatError(path, number, f"timestamp {fields[0]} is not after the previous "
                               f"frame's {previous}")
    if previous is not None and int(fields[0]) - previous > MAX_GAP_S * TICKS_PER_SECOND:
        raise MocapFormatError(path, number, f"timestamp {fields[0]} is more than {MAX_GAP_S:g} s "
                               f"after the previous frame's {previous} (a clock error, not dropped "
                               "frames)")
    for k, token in enumerate(fields[1:]):
        joint, column = JOINTS[k // 4], k % 4
        if column < 3:
            parse_float(token, path, number, f"{'xyz'[column]} of {joint} (field {k + 2})")
        elif token not in ("0", "1", "2"):
            raise MocapFormatError(path, number, f"tracking state of {joint} (field {k + 2}) must "
                                   f"be 0, 1 or 2, got {token[:40]!r}")


def kinect_elbows(rec: KinectRecording) -> dict[str, np.ndarray]:
    """Elbow flexion (deg, 0 = straight) per side, and a confidence from the tracking states.

    ``left``/``right`` are NaN where shoulder, elbow or wrist is not tracked: Kinect still writes a
    position there, but it is a guess. ``<side>_confidence`` is 1.0 when all three are tracked,
    0.5 when one is only inferred, 0.0 when one is not tracked.
    """
    out: dict[str, np.ndarray] = {}
    for side, joints in ARM_JOINTS.items():
        p = rec.positions[:, joints]
        states = rec.states[:, joints]
        missing = np.any(states == NOT_TRACKED, axis=1)
        angle = flexion_from_positions(p[:, 0], p[:, 1], p[:, 2])
        out[side] = np.where(missing, np.nan, angle)
        inferred = np.any(states == INFERRED, axis=1)
        out[f"{side}_confidence"] = np.where(missing, 0.0, np.where(inferred, 0.5, 1.0))
    return out
