"""The angle path of the daemon, without I/O: source frames in, cleaned frames out.

It keeps the 30-fps time grid uniform: a dropped frame (a sequence-number or timestamp jump) is
inserted as a missing sample, never closed up, and a source at another rate is resampled to the
grid as frames arrive. Then the streaming cleaner runs; every grid frame comes out exactly once, in
order, LATENCY frames after it went in (and all of them at :meth:`Pipeline.flush`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from daemon.protocol import CleanFrame, RawFrame
from models.inference import CleaningModel
from models.streaming import StreamingCleaner

MAX_INSERTED_FRAMES = 30 * 600  # a jump longer than 10 minutes is a clock error, not a gap


@dataclass
class _GridFrame:
    capture_time: float
    left: float
    right: float
    received_time: float


class GridResampler:
    """Incoming frames at ``source_fps`` -> frames on the ``fps`` grid that starts at the first frame.

    At 30 fps in, 30 fps out, a grid frame is a source frame (frame numbers from seq and time); at
    other rates a grid time between two consecutive source frames is linearly interpolated, and is
    missing if either of them is (the rule of skeleton.resample.resample, applied as frames come).
    """

    def __init__(self, fps: float = 30.0, source_fps: float = 30.0) -> None:
        self.fps, self.source_fps = fps, source_fps
        self.first_seq: int | None = None
        self.first_time = 0.0
        self.last: RawFrame | None = None
        self.last_index = -1  # source frame index of self.last (after gap insertion)
        self.next_grid = 0  # next grid frame to emit
        self.dropped = 0  # source frames found missing (seq or time jumps)

    def _source_index(self, frame: RawFrame) -> int:
        """The frame's position on the source grid: the largest of what seq and time say."""
        if self.last is None:
            return 0
        by_seq = frame.seq - self.last.seq
        by_time = round((frame.capture_time - self.last.capture_time) * self.source_fps)
        step = min(max(1, by_seq, by_time), MAX_INSERTED_FRAMES)
        return self.last_index + step

    def push(self, frame: RawFrame, received_time: float) -> list[_GridFrame]:
        if self.first_seq is None:
            self.first_seq, self.first_time = frame.seq, frame.capture_time
        index = self._source_index(frame)
        out: list[_GridFrame] = []
        if self.last is not None:
            self.dropped += index - self.last_index - 1
        prev, prev_index = self.last, self.last_index
        self.last, self.last_index = frame, index
        ratio = self.source_fps / self.fps  # source frames per grid frame
        while True:
            pos = self.next_grid * ratio  # grid frame position in source frames
            if pos > index + 1e-9:
                break
            if abs(pos - round(pos)) < 1e-9:
                k = round(pos)
                left, right = (frame.left, frame.right) if k == index else (math.nan, math.nan)
            elif prev is not None and math.floor(pos) == prev_index and index == prev_index + 1:
                w = pos - prev_index
                left = prev.left * (1 - w) + frame.left * w
                right = prev.right * (1 - w) + frame.right * w
            else:
                left = right = math.nan  # between a dropped frame and its neighbours
            out.append(_GridFrame(self.first_time + self.next_grid / self.fps, left, right,
                                  received_time))
            self.next_grid += 1
        return out


class Pipeline:
    """Grid -> streaming cleaner -> :class:`CleanFrame` records with raw values and filled flags."""

    def __init__(self, model: CleaningModel, fps: float = 30.0, source_fps: float = 30.0) -> None:
        self.grid = GridResampler(fps, source_fps)
        self.cleaner = StreamingCleaner(model)
        self.pending: deque[_GridFrame] = deque()  # grid frames waiting for their cleaned value
        self.emitted = 0

    @property
    def dropped(self) -> int:
        return self.grid.dropped

    def feed(self, frame: RawFrame, received_time: float) -> list[CleanFrame]:
        """Add one source frame; returns the frames that became final."""
        return self.feed_many([(frame, received_time)])

    def feed_many(self, frames: list[tuple[RawFrame, float]]) -> list[CleanFrame]:
        """Add several source frames at once (fast replay): one network call for all of them."""
        grid = [g for frame, received in frames for g in self.grid.push(frame, received)]
        if not grid:
            return []
        self.pending.extend(grid)
        values = np.array([(g.left, g.right) for g in grid], dtype=np.float64)
        return self._finish(self.cleaner.push_many(values))

    def flush(self) -> list[CleanFrame]:
        """End of stream: every frame still inside the cleaner's lookahead."""
        return self._finish(self.cleaner.flush())

    def _finish(self, results: list) -> list[CleanFrame]:
        out = []
        for index, value in results:
            g = self.pending.popleft()
            assert index == self.emitted, "the cleaner returns frames in order"
            out.append(CleanFrame(index, g.capture_time, float(value[0]), float(value[1]),
                                  g.left, g.right, math.isnan(g.left), math.isnan(g.right),
                                  g.received_time))
            self.emitted += 1
        return out
