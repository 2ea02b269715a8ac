"""Recording a live colour + depth source to a session, frame by frame as it is processed.

:class:`SessionRecorder` is a :class:`~mocapfilter.replay.graph.GraphSource` tap: it sees each frame's colour,
depth and raw angles right after pose and lifting, and appends them to the session (one flushed chunk
per frame, so a kill loses at most the frame in flight). It opens the session at the first frame,
when the image size and the intrinsics are known.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from mocapfilter.replay.frames import RawFrame, SourceEvent
from mocapfilter.replay.session import JPEG_QUALITY, SessionInfo, SessionWriter


class SessionRecorder:
    """Write every frame a source delivers (with images) to ``path``; thread-safe ``close``.

    ``file``: the already open file to write (see :class:`SessionWriter`). A frame that cannot be
    written (a full disk) never reaches the source: the recorder stops, keeps the reason in
    :attr:`error` and the source goes on.
    """

    def __init__(self, path: str | Path, fps: float, source: str = "oak",
                 jpeg_quality: int = JPEG_QUALITY, file: BinaryIO | None = None) -> None:
        self.path, self.fps, self.source, self.jpeg_quality = Path(path), float(fps), source, jpeg_quality
        self.file = file
        self.writer: SessionWriter | None = None
        self.skipped = 0  # frames whose images could not be read (their angles are missing too)
        self.error: str | None = None  # why recording stopped by itself
        self._lock = threading.Lock()
        self._closed = False

    @property
    def frames(self) -> int:
        return self.writer.frames if self.writer is not None else 0

    def __call__(self, frame: RawFrame, rgb: np.ndarray | None, depth: np.ndarray | None,
                 graph: Any) -> None:
        with self._lock:
            if self._closed:
                return
            if rgb is None or depth is None:
                self.skipped += 1
                return
            try:
                if self.writer is None:
                    info = SessionInfo(width=rgb.shape[1], height=rgb.shape[0], fps=self.fps,
                                       depth_scale_m=graph.depth_scale_m,
                                       intrinsics=graph.intrinsics, source=self.source)
                    self.writer = SessionWriter(self.path, info, self.jpeg_quality, self.file)
                self.writer.write(frame.seq, frame.capture_time, rgb, depth, frame)
            except (OSError, ValueError) as exc:  # a full disk stops the recording, not the source
                self.error = f"{self.path}: {type(exc).__name__}: {exc}"
                self._close()

    def close(self) -> None:
        with self._lock:
            self._close()

    def _close(self) -> None:
        self._closed = True
        try:
            if self.writer is not None:
                self.writer.close()
            elif self.file is not None:
                self.file.close()
        except (OSError, ValueError) as exc:  # the summary could not be written either
            self.error = self.error or f"{self.path}: {type(exc).__name__}: {exc}"
        self.file = None


def record(source: Any, recorder: SessionRecorder, stop: threading.Event, seconds: float | None = None,
           report: Callable[[str], None] | None = None, report_every_s: float = 1.0) -> None:
    """Pull frames from ``source`` (whose tap is ``recorder``) until ``stop``, ``seconds`` or its
    end, reporting progress and source events as lines to ``report``."""
    start = last_report = time.monotonic()
    found = 0
    for item in source.frames(stop):
        now = time.monotonic()
        if isinstance(item, SourceEvent):
            if report is not None:
                report(f"{item.name}: {item.detail}")
        elif item.left_confidence > 0 or item.right_confidence > 0:
            found += 1
        if report is not None and now - last_report >= report_every_s:
            last_report = now
            report(f"{recorder.frames} frames, {recorder.frames / (now - start):.1f} fps, arms found in "
                   f"{found / max(recorder.frames, 1):.0%}")
        if seconds is not None and now - start >= seconds:
            stop.set()
