"""Paced replay of a recording: the daemon's source for recorded files and the bundled sample.

A recording is an angle-stream CSV, an AMC (+ASF) or BVH file (its elbow angles), a Kinect v2 CSV,
or a JSONL capture of the daemon's own ``angles.raw`` topic. Frames come at the recording's real
rate, or as fast as the pipeline takes them with ``fast``.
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
from mocapfilter.replay.frames import RawFrame, check_fps
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.sources import native_stream

SAMPLE_SESSION = Path(__file__).resolve().parent / "data" / "sample_session.jsonl"
_RATE_PROBE = 64  # capture frames read to estimate a capture's frame rate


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
        self.source_fps = check_fps(_capture_fps(self.path) if _is_capture(self.path)
                                    else native_stream(self.path, asf=asf, fps=fps).fps,
                                    self.path, None, "its frame rate")

    def _once(self) -> Iterator[RawFrame]:
        if _is_capture(self.path):
            yield from read_capture(self.path)
            return
        s = native_stream(self.path, asf=self.asf, fps=self.fps_override)
        conf_l = s.left_confidence if s.left_confidence is not None else np.ones(len(s))
        conf_r = s.right_confidence if s.right_confidence is not None else np.ones(len(s))
        for i in range(len(s)):
            yield RawFrame(int(s.frame[i]), float(s.time[i]), float(s.left[i]), float(s.right[i]),
                           float(conf_l[i]), float(conf_r[i]))

    def frames(self, stop: threading.Event | None = None) -> Iterator[RawFrame]:
        """The recording's frames (again and again with ``loop``), at the recorded pace.

        Looped passes continue the sequence numbers and the clock, so the stream stays one take.
        """
        stop = stop or threading.Event()
        start_wall: float | None = None
        base: tuple[int, float] | None = None  # (seq, time) the current pass starts at
        origin = 0.0  # capture time of the very first frame
        while True:
            first: tuple[int, float] | None = None
            last: RawFrame | None = None
            for frame in self._once():
                if stop.is_set():
                    return
                if first is None:
                    first = (frame.seq, frame.capture_time)
                    base = base or first
                frame = RawFrame(frame.seq - first[0] + base[0],
                                 frame.capture_time - first[1] + base[1], frame.left, frame.right,
                                 frame.left_confidence, frame.right_confidence)
                if start_wall is None:
                    start_wall, origin = time.monotonic(), frame.capture_time
                if not self.fast:
                    delay = start_wall + (frame.capture_time - origin) - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        return
                last = frame
                yield frame
            if not self.loop or last is None:
                return
            base = (last.seq + 1, last.capture_time + 1.0 / self.source_fps)
