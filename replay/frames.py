"""What a source produces: one :class:`RawFrame` per captured frame and :class:`SourceEvent`s between
them (or, from a fast replay, a :class:`FrameBlock` of many frames as arrays), and the JSON form of
a raw frame (the ``angles.raw`` payload, which is also a line of a JSONL capture). They sit below
the daemon and the replay sources so both depend on them, not on each other.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

SCHEMA_VERSION = 1  # the payload schema of every message and capture line
TOPIC_RAW = "angles.raw"  # one per frame as soon as it arrives (NaN -> null)
@dataclass(frozen=True)
class RawFrame:
    """One frame from a source: both raw elbow angles (NaN = missing) and their confidences."""

    seq: int  # source sequence number (a jump means frames were dropped)
    capture_time: float  # seconds, source clock
    left: float
    right: float
    left_confidence: float = 1.0
    right_confidence: float = 1.0

    def __init__(self, seq: int, capture_time: float, left: float, right: float,
                 left_confidence: float = 1.0, right_confidence: float = 1.0) -> None:
        # What the generated frozen __init__ does, without its object.__setattr__ call per field:
        # a source makes one or two of these per frame (1.2 us instead of 3.1 us each here), in a
        # thread that shares the GIL with the daemon's loop. Still frozen, compared and hashed
        # by its fields.
        d = self.__dict__
        d["seq"] = seq
        d["capture_time"] = capture_time
        d["left"] = left
        d["right"] = right
        d["left_confidence"] = left_confidence
        d["right_confidence"] = right_confidence


@dataclass(frozen=True)
class FrameBlock:
    """Consecutive frames as arrays (``seq`` int64, the rest float64, NaN = missing): what a fast
    replay hands the daemon, one object per block instead of a :class:`RawFrame` per frame."""

    seq: np.ndarray
    capture_time: np.ndarray
    left: np.ndarray
    right: np.ndarray
    left_confidence: np.ndarray
    right_confidence: np.ndarray

    def __len__(self) -> int:
        return len(self.seq)

    def __getitem__(self, cut: slice) -> FrameBlock:
        return FrameBlock(self.seq[cut], self.capture_time[cut], self.left[cut], self.right[cut],
                          self.left_confidence[cut], self.right_confidence[cut])

    def frames(self) -> list[RawFrame]:
        """The block as :class:`RawFrame` records (plain Python numbers)."""
        return [RawFrame(*row) for row in zip(self.seq.tolist(), self.capture_time.tolist(),
                                              self.left.tolist(), self.right.tolist(),
                                              self.left_confidence.tolist(),
                                              self.right_confidence.tolist(), strict=True)]

    def moved(self, start: tuple[int, float], to: tuple[int, float]) -> FrameBlock:
        """The block with (seq, time) ``start`` moved to ``to`` (a looped replay's next pass)."""
        return FrameBlock(self.seq - start[0] + to[0], self.capture_time - start[1] + to[1],
                          self.left, self.right, self.left_confidence, self.right_confidence)

    @staticmethod
    def of(frames: list[RawFrame]) -> FrameBlock:
        columns = np.array([(f.capture_time, f.left, f.right, f.left_confidence,
                             f.right_confidence) for f in frames], dtype=np.float64).reshape(-1, 5)
        return FrameBlock(np.array([f.seq for f in frames], dtype=np.int64), *columns.T)


@dataclass(frozen=True)
class SourceEvent:
    """Something a source tells the daemon between frames (``source.lost``, ``source.reconnected``).

    A source yields it from ``frames()`` in line with its frames; the daemon publishes it on the
    event topic and keeps the source's state for the heartbeat.
    """

    name: str
    detail: str = ""


def json_number(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)



def raw_payload(frame: RawFrame, publish_time: float | None = None) -> dict[str, Any]:
    return {
        "seq": frame.seq,
        "capture_time": frame.capture_time,
        "publish_time": publish_time if publish_time is not None else time.time(),
        "left": {"angle": json_number(frame.left), "confidence": json_number(frame.left_confidence)},
        "right": {"angle": json_number(frame.right), "confidence": json_number(frame.right_confidence)},
    }
