"""Paced replay of a recording: the daemon's source for recorded files and the bundled sample.

A recording is an angle-stream CSV, an AMC (+ASF) or BVH file (its elbow angles), a Kinect v2 CSV,
or a JSONL capture of the daemon's own ``angles.raw`` topic. Frames come at the recording's real
rate, or as fast as the pipeline takes them with ``fast``, then as :class:`FrameBlock`s
(:meth:`ReplaySource.blocks`). A file is parsed once, when the source opens (a capture, whose
rate is read from its first lines, as it is replayed).
"""

from __future__ import annotations

import contextlib
import itertools
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mocapfilter.replay.capture import read_capture
from mocapfilter.replay.frames import FrameBlock, RawFrame
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.resample import check_fps
from mocapfilter.skeleton.sources import native_stream

SAMPLE_SESSION = Path(__file__).resolve().parent / "data" / "sample_session.jsonl"
_RATE_PROBE = 64  # capture frames read to estimate a capture's frame rate
BLOCK_FRAMES = 4096  # frames per block of a fast replay, at most


def _is_capture(path: Path) -> bool:
    return path.suffix.lower() in (".jsonl", ".ndjson")


def _capture_fps(path: Path) -> float:
    """The rate of a capture from its first frames (a damaged line later is the replay's error)."""
    frames: list[RawFrame] = []
    with contextlib.suppress(MocapFormatError):  # replaying reports it, after the frames before it
        frames.extend(itertools.islice(read_capture(path), _RATE_PROBE))
    times = [f.capture_time for f in frames]
    seqs = [f.seq for f in frames]
    if len(times) < 2:
        return 30.0
    step = np.diff(times) / np.maximum(np.diff(seqs), 1)
    return check_fps(round(float(1.0 / np.median(step)), 3), path, None,
                     f"the capture times of its first {len(frames)} frames")


class ReplaySource:
    """Frames of one recording; ``frames(stop)`` paces them and ends at the recording's end."""

    def __init__(self, path: str | Path | None = None, fast: bool = False, loop: bool = False,
                 asf: str | Path | None = None, fps: float | None = None) -> None:
        self.path = Path(path) if path else SAMPLE_SESSION
        self.fast, self.loop, self.asf, self.fps_override = fast, loop, asf, fps
        if not self.path.is_file():
            raise FileNotFoundError(f"no recording {self.path}")
        self.name = f"replay:{self.path.name}"
        if fps is not None:
            check_fps(fps, self.path, None, "--fps (or [source].source_fps)")
        self._stream = None if _is_capture(self.path) else native_stream(self.path, asf=asf,
                                                                          fps=fps)
        self.source_fps = check_fps(_capture_fps(self.path) if self._stream is None
                                    else self._stream.fps, self.path, None, "its frame rate")

    def _once(self, size: int) -> Iterator[FrameBlock]:
        """One pass over the recording, as blocks of at most ``size`` frames."""
        if self._stream is None:
            chunk: list[RawFrame] = []
            try:
                for frame in read_capture(self.path):
                    chunk.append(frame)
                    if len(chunk) == size:
                        yield FrameBlock.of(chunk)
                        chunk = []
            except MocapFormatError:  # the frames before the bad line still go out
                if chunk:
                    yield FrameBlock.of(chunk)
                raise
            if chunk:
                yield FrameBlock.of(chunk)
            return
        s = self._stream
        ones = np.ones(len(s))
        conf_l = s.left_confidence if s.left_confidence is not None else ones
        conf_r = s.right_confidence if s.right_confidence is not None else ones
        seq = np.asarray(s.frame, dtype=np.int64)
        for i in range(0, len(s), size):
            cut = slice(i, i + size)
            yield FrameBlock(seq[cut], np.asarray(s.time[cut], dtype=np.float64),
                             np.asarray(s.left[cut], dtype=np.float64),
                             np.asarray(s.right[cut], dtype=np.float64),
                             np.asarray(conf_l[cut], dtype=np.float64),
                             np.asarray(conf_r[cut], dtype=np.float64))

    def blocks(self, stop: threading.Event | None = None, size: int = BLOCK_FRAMES
               ) -> Iterator[FrameBlock]:
        """The recording's frames as blocks (again and again with ``loop``), unpaced.

        Looped passes continue the sequence numbers and the clock, so the stream stays one take.
        """
        stop = stop or threading.Event()
        base: tuple[int, float] | None = None  # (seq, time) the current pass starts at
        while True:
            first: tuple[int, float] | None = None
            last: tuple[int, float] | None = None
            for block in self._once(size):
                if stop.is_set():
                    return
                if first is None:
                    first = (int(block.seq[0]), float(block.capture_time[0]))
                    base = base or first
                if base != first:
                    block = block.moved(first, base)
                last = (int(block.seq[-1]), float(block.capture_time[-1]))
                yield block
            if not self.loop or last is None:
                return
            base = (last[0] + 1, last[1] + 1.0 / self.source_fps)

    def frames(self, stop: threading.Event | None = None) -> Iterator[RawFrame]:
        """The recording's frames, one by one, at the recorded pace (or unpaced with ``fast``)."""
        stop = stop or threading.Event()
        start_wall: float | None = None
        origin = 0.0  # capture time of the very first frame
        for block in self.blocks(stop, size=1 if not self.fast else BLOCK_FRAMES):
            for frame in block.frames():
                if start_wall is None:
                    start_wall, origin = time.monotonic(), frame.capture_time
                if not self.fast:
                    delay = start_wall + (frame.capture_time - origin) - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        return
                elif stop.is_set():
                    return
                yield frame
