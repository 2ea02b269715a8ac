"""The angle path of the daemon, without I/O: source frames in, cleaned frames out.

A raw angle outside the plausible range (``skeleton.angles.PLAUSIBLE_RANGE``, infinities
included) is a missing sample from the moment it arrives (:func:`screen`), counted, so one broken
sample is a gap like any other and never drags the cleaner. The pipeline keeps the 30-fps time
grid uniform: a dropped frame (a sequence-number or timestamp jump) is inserted as a missing
sample, never closed up, and a source at another rate is resampled to the grid as frames arrive.
Then the streaming cleaner runs; every grid frame comes out exactly once, in order, LATENCY frames
after it went in (and all of them at :meth:`Pipeline.flush`), in blocks of at most
:data:`MAX_BLOCK` grid frames however long the gaps, so memory stays flat.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from typing import NamedTuple

import numpy as np

from mocapfilter.daemon.protocol import CleanFrame, FrameBlock, RawFrame
from mocapfilter.models.inference import CleaningModel
from mocapfilter.models.streaming import StreamingCleaner
from mocapfilter.skeleton.angles import PLAUSIBLE_RANGE, drop_implausible
from mocapfilter.skeleton.resample import MAX_GAP_S

# Source frames inserted for one jump at most: a longer one is a clock error, not a gap.
MAX_INSERTED_FRAMES = int(30 * MAX_GAP_S)
MAX_BLOCK = 1 << 16  # grid frames made from one block of source frames, about (a gap ends it)
_LOW, _HIGH = PLAUSIBLE_RANGE


def screen(frames: list[tuple[RawFrame, float]]) -> tuple[list[tuple[RawFrame, float]], int]:
    """``frames`` with every raw angle outside PLAUSIBLE_RANGE made missing (NaN, confidence 0),
    and how many were; the rule of ``skeleton.angles.drop_implausible``, per frame (NaN stays
    NaN, uncounted). The list is returned as it is when nothing was out of range."""
    bad = 0
    out = frames
    for i, (frame, received) in enumerate(frames):
        left, right = frame.left, frame.right
        left_bad = left == left and not _LOW <= left <= _HIGH  # left == left: not NaN
        right_bad = right == right and not _LOW <= right <= _HIGH
        if left_bad or right_bad:
            if out is frames:
                out = list(frames)
            bad += left_bad + right_bad
            out[i] = (RawFrame(frame.seq, frame.capture_time, _NAN if left_bad else left,
                               _NAN if right_bad else right,
                               0.0 if left_bad else frame.left_confidence,
                               0.0 if right_bad else frame.right_confidence), received)
    return out, bad


_NAN = math.nan


class _GridFrame(NamedTuple):  # a tuple: one is made per frame, at up to 20,000 frames/s
    capture_time: float
    left: float
    right: float
    received_time: float


def screen_block(block: FrameBlock) -> tuple[FrameBlock, int]:
    """:func:`screen` for a block of frames: ``drop_implausible`` on each arm, the confidence of
    a sample it dropped set to 0."""
    left, bad_left = drop_implausible(block.left)
    right, bad_right = drop_implausible(block.right)
    if not bad_left + bad_right:
        return block, 0
    lc = np.where(np.isnan(left) & ~np.isnan(block.left), 0.0, block.left_confidence)
    rc = np.where(np.isnan(right) & ~np.isnan(block.right), 0.0, block.right_confidence)
    return FrameBlock(block.seq, block.capture_time, left, right, lc, rc), bad_left + bad_right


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
        if self.last is not None:
            self.dropped += index - self.last_index - 1
        prev, prev_index = self.last, self.last_index
        self.last, self.last_index = frame, index
        if self.source_fps == self.fps:  # the grid is the source's: no interpolation
            return self._push_same_rate(frame, index, received_time)
        out: list[_GridFrame] = []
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

    def push_many(self, frames: list[tuple[RawFrame, float]], limit: int | None = None
                  ) -> tuple[list[tuple], int]:
        """:meth:`push` for each ``(frame, received_time)``, the grid frames of all of them in one
        list, as plain tuples in :class:`_GridFrame`'s layout (a fast replay hands over thousands),
        and how many of ``frames`` were taken: all, or, once gaps have made ``limit`` grid frames,
        those up to there (push the rest next)."""
        limit = MAX_INSERTED_FRAMES * len(frames) + 1 if limit is None else limit
        if self.source_fps != self.fps or not frames:
            out: list[tuple] = []
            for taken, (frame, received) in enumerate(frames, start=1):
                out += self.push(frame, received)
                if len(out) >= limit:
                    return out, taken
            return out, len(frames)
        out = []
        start = 0
        if self.last is None:
            out += self.push(*frames[0])
            start = 1
        # The same-rate loop of push/_source_index/_push_same_rate, with its state in locals.
        append, nan, most = out.append, _NAN, MAX_INSERTED_FRAMES
        first, fps, source_fps = self.first_time, self.fps, self.source_fps
        last, last_index, g, dropped = self.last, self.last_index, self.next_grid, 0
        taken = len(frames)
        for i in range(start, len(frames)):
            frame, received = frames[i]
            by_seq = frame.seq - last.seq
            by_time = round((frame.capture_time - last.capture_time) * source_fps)
            step = by_seq if by_seq > by_time else by_time
            step = 1 if step < 1 else most if step > most else step
            index = last_index + step
            dropped += step - 1
            last, last_index = frame, index
            if g == index:
                append((first + g / fps, frame.left, frame.right, received))
                g += 1
            elif g < index:
                for k in range(g, index):
                    append((first + k / fps, nan, nan, received))
                append((first + index / fps, frame.left, frame.right, received))
                g = index + 1
                if len(out) >= limit:
                    taken = i + 1
                    break
        self.last, self.last_index, self.next_grid = last, last_index, g
        self.dropped += dropped
        return out, taken

    def push_arrays(self, seq: np.ndarray, capture_time: np.ndarray, left: np.ndarray,
                    right: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """:meth:`push_many` at the same rate for frames given as arrays, computed on the arrays:
        the grid frames' capture times, raw left and right, and how many frames went in (all, or
        those up to where the grid reached ``limit`` frames)."""
        assert self.source_fps == self.fps, "push_arrays is the same-rate grid"
        times, lefts, rights, taken = [], [], [], 0
        if self.last is None:  # the first frame starts the grid
            first = self.push(RawFrame(int(seq[0]), float(capture_time[0]), float(left[0]),
                                       float(right[0])), 0.0)
            times, lefts, rights = [g.capture_time for g in first], [first[0].left], [first[0].right]
            seq, capture_time, left, right = seq[1:], capture_time[1:], left[1:], right[1:]
            taken = 1
        if len(seq) == 0:
            return np.array(times), np.array(lefts), np.array(rights), taken
        last = self.last
        by_seq = np.diff(seq, prepend=last.seq)
        by_time = (capture_time - np.concatenate(([last.capture_time], capture_time[:-1]))) \
            * self.source_fps
        by_time = np.rint(np.clip(np.nan_to_num(by_time), 0, MAX_INSERTED_FRAMES)).astype(np.int64)
        step = np.clip(np.maximum(by_seq, by_time), 1, MAX_INSERTED_FRAMES)
        index = self.last_index + np.cumsum(step)
        g = self.next_grid  # == last_index + 1 at the same rate
        count = max(1, int(np.searchsorted(index, g + limit)))
        index = index[:count]
        grid_left = np.full(int(index[-1]) - g + 1, np.nan)
        grid_right = grid_left.copy()
        grid_left[index - g], grid_right[index - g] = left[:count], right[:count]
        grid_times = self.first_time + np.arange(g, int(index[-1]) + 1) / self.fps
        self.dropped += int(step[:count].sum()) - count
        self.last = RawFrame(int(seq[count - 1]), float(capture_time[count - 1]),
                             float(left[count - 1]), float(right[count - 1]))
        self.last_index, self.next_grid = int(index[-1]), int(index[-1]) + 1
        if taken:
            grid_times = np.concatenate((times, grid_times))
            grid_left = np.concatenate((lefts, grid_left))
            grid_right = np.concatenate((rights, grid_right))
        return grid_times, grid_left, grid_right, taken + count

    def _push_same_rate(self, frame: RawFrame, index: int, received_time: float
                        ) -> list[_GridFrame]:
        """What the loop above gives when grid and source rates are equal (grid frame g is source
        frame g), without its per-frame float arithmetic: frames skipped since the last are missing."""
        first, fps, g = self.first_time, self.fps, self.next_grid
        if g > index:
            return []
        self.next_grid = index + 1
        if g == index:
            return [_GridFrame(first + g / fps, frame.left, frame.right, received_time)]
        out = [_GridFrame(first + k / fps, _NAN, _NAN, received_time) for k in range(g, index)]
        out.append(_GridFrame(first + index / fps, frame.left, frame.right, received_time))
        return out


class Pipeline:
    """Grid -> streaming cleaner -> :class:`CleanFrame` records with raw values and filled flags."""

    def __init__(self, model: CleaningModel, fps: float = 30.0, source_fps: float = 30.0) -> None:
        self.grid = GridResampler(fps, source_fps)
        self.cleaner = StreamingCleaner(model)
        self.pending: deque[tuple] = deque()  # grid frames (_GridFrame layout) awaiting cleaning
        self.emitted = 0

    @property
    def dropped(self) -> int:
        return self.grid.dropped

    def feed(self, frame: RawFrame, received_time: float) -> list[CleanFrame]:
        """Add one source frame; returns the frames that became final."""
        return self.feed_many([(frame, received_time)])

    def feed_many(self, frames: list[tuple[RawFrame, float]]) -> list[CleanFrame]:
        """Add several source frames at once (fast replay): one network call per block."""
        out: list[CleanFrame] = []
        while frames:
            first, cleaned, grid, taken = self.feed_block(frames)
            out += self._records(first, cleaned, grid)
            frames = frames[taken:]
        return out

    def flush(self) -> list[CleanFrame]:
        """End of stream: every frame still inside the cleaner's lookahead."""
        return self._records(*self.flush_block())

    def feed_block(self, frames: list[tuple[RawFrame, float]]
                   ) -> tuple[int, list[list[float]], list[tuple], int]:
        """What the daemon publishes from, without an object per frame: ``(first, cleaned,
        grid, taken)``, the frames first, first + 1, ... that became final, their cleaned
        ``[left, right]``, their grid frames ``(capture_time, raw left, raw right,
        received_time)``, and how many of ``frames`` went in (all but after gaps that made
        :data:`MAX_BLOCK` grid frames: feed the rest next)."""
        if len(frames) == 1:
            grid, taken = self.grid.push(*frames[0]), 1
        else:
            grid, taken = self.grid.push_many(frames, MAX_BLOCK)
        if not grid:
            return self.emitted, [], [], taken
        self.pending.extend(grid)
        if len(grid) == 1:  # live: one frame, no arrays
            done = self.cleaner.push(grid[0][1], grid[0][2])
            if not done:
                return self.emitted, [], [], taken
            first, cleaned = done[0][0], [value.tolist() for _, value in done]
            filled = [self.cleaner.stage_missing_one(first)] if len(done) == 1 else \
                self.cleaner.stage_missing(first, len(done)).tolist()
        else:
            values = np.array([(g[1], g[2]) for g in grid], dtype=np.float64)
            first, block = self.cleaner.push_block(values)
            cleaned = block.tolist()
            filled = self.cleaner.stage_missing(first, len(cleaned)).tolist()
        return first, cleaned, self._take_pending(first, filled), taken

    def feed_arrays(self, block: FrameBlock, received_time: float
                    ) -> tuple[int, list[list[float]], list[tuple], int]:
        """:meth:`feed_block` for a fast replay's block, the grid computed on its arrays (at
        another rate than the grid's, frame by frame as :meth:`feed_block` does)."""
        if self.grid.source_fps != self.grid.fps:
            return self.feed_block([(frame, received_time) for frame in block.frames()])
        times, left, right, taken = self.grid.push_arrays(block.seq, block.capture_time,
                                                          block.left, block.right, MAX_BLOCK)
        self.pending.extend(zip(times.tolist(), left.tolist(), right.tolist(),
                                itertools.repeat(received_time)))
        first, cleaned = self.cleaner.push_block(np.column_stack((left, right)))
        filled = self.cleaner.stage_missing(first, len(cleaned)).tolist()
        return first, cleaned.tolist(), self._take_pending(first, filled), taken

    def flush_block(self) -> tuple[int, list[list[float]], list[tuple]]:
        """End of stream, as :meth:`feed_block`: every frame still inside the lookahead."""
        first, block = self.cleaner.flush_block()
        cleaned = block.tolist()
        filled = self.cleaner.stage_missing(first, len(cleaned)).tolist()
        return first, cleaned, self._take_pending(first, filled)

    def _take_pending(self, first: int, filled: list[list[bool]] | list[tuple[bool, bool]]
                      ) -> list[tuple]:
        """The grid frames of the cleaned frames first, first + 1, ..., each with its filled
        flags appended: ``(capture_time, raw left, raw right, received_time, filled left,
        filled right)``; filled where the cleaner made the value up (StreamingCleaner.stage_missing:
        a missing sample, or a seen one its despiking rejected)."""
        assert first == self.emitted, "the cleaner returns frames in order"
        pop = self.pending.popleft
        self.emitted += len(filled)
        return [(*pop(), fl, fr) for fl, fr in filled]

    @staticmethod
    def _records(first: int, cleaned: list[list[float]], grid: list[tuple]) -> list[CleanFrame]:
        return [CleanFrame(index, g[0], c[0], c[1], g[1], g[2], bool(g[4]), bool(g[5]), g[3])
                for index, c, g in zip(range(first, first + len(cleaned)), cleaned, grid,
                                       strict=True)]
