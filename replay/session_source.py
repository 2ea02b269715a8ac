"""Replaying a recorded RGB-D session through the live camera's own path.

:class:`SessionGraph` plays a session's frames as real ``dai.ImgFrame``s (BGR888i colour, RAW16
depth) into a host-side depthai ``Sync`` node, exactly the pairing node of the device graph, and
hands out its ``MessageGroup``s; :func:`session_source` puts it under the same
:class:`~daemon.camera.GraphSource` loop (pose, lifting, angles) as the OAK camera. A damaged
session replays up to the damage, then its :class:`~skeleton.errors.MocapFormatError` ends the source
(the daemon publishes it as ``source.failed``, naming the file and the last good frame).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

from daemon.camera import DEPTH, END, RGB, GraphSource  # first: it turns depthai telemetry off
from replay.session import SessionFrame, SessionReader

# isort: split
import depthai as dai

SYNC_WAIT = timedelta(seconds=5)  # a host Sync answers in microseconds; this only bounds a bug
PREFETCH = 4  # frames decoded ahead


def img_frame(image: Any, kind: Any, seq: int, capture_time: float) -> dai.ImgFrame:
    """A depthai frame as the device would send it: image, sequence number and timestamp."""
    frame = dai.ImgFrame()
    frame.setCvFrame(image, kind)
    frame.setSequenceNum(seq)
    frame.setTimestamp(timedelta(seconds=capture_time))
    return frame


class Prefetch:
    """Read and decode the next frames in a thread while pose runs on the current one.

    Image decoding (PNG colour of an imported session: ~18 ms) releases the GIL, so it overlaps
    with the pose models. The reader's error, if any, comes out after the frames before it.
    """

    def __init__(self, frames: Iterator[SessionFrame], depth: int = PREFETCH) -> None:
        self._frames = frames
        self._queue: queue.Queue[SessionFrame | BaseException | None] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="session-prefetch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        item: SessionFrame | BaseException | None = None
        try:
            for frame in self._frames:
                if not self._put(frame):
                    return
        except Exception as exc:  # noqa: BLE001 - handed to the consumer, raised there
            item = exc
        self._put(item)

    def _put(self, item: SessionFrame | BaseException | None) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> Prefetch:
        return self

    def __next__(self) -> SessionFrame:
        item = self._queue.get()
        if item is None:
            self._queue.put(None)  # stay at the end
            raise StopIteration
        if isinstance(item, BaseException):
            self._queue.put(item)
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        close = getattr(self._frames, "close", None)
        if close is not None and not self._thread.is_alive():
            close()


class SessionGraph:
    """A session played into a host ``Sync``: the :class:`~daemon.camera.Graph` of a recording.

    Paced at the recorded timestamps, or as fast as the consumer takes the groups with ``fast``.
    """

    def __init__(self, path: str | Path, fast: bool = False) -> None:
        self.reader = SessionReader(path)
        info = self.reader.info
        self.name = f"session:{self.reader.path.name}"
        self.intrinsics, self.depth_scale_m, self.fast = info.intrinsics, info.depth_scale_m, fast
        self._frames = Prefetch(self.reader.frames())
        self._pending: SessionFrame | None = None
        self._clock: tuple[float, float] | None = None  # (wall, capture time) of the first frame
        self.pipeline = dai.Pipeline(createImplicitDevice=False)
        sync = self.pipeline.create(dai.node.Sync)
        sync.setRunOnHost(True)
        self._rgb = sync.inputs[RGB].createInputQueue(blocking=True)
        self._depth = sync.inputs[DEPTH].createInputQueue(blocking=True)
        self._out = sync.out.createOutputQueue(maxSize=4, blocking=True)
        self.pipeline.start()

    def _due_in(self, frame: SessionFrame) -> float:
        if self.fast:
            return 0.0
        now = time.monotonic()
        if self._clock is None:
            self._clock = (now, frame.capture_time)
        return self._clock[0] + (frame.capture_time - self._clock[1]) - now

    def next_group(self, timeout: timedelta) -> Any:
        """The next frame's MessageGroup once it is due; None while waiting; END after the last."""
        if self._pending is None:
            self._pending = next(self._frames, None)
            if self._pending is None:
                return END
        wait = self._due_in(self._pending)
        if wait > timeout.total_seconds():
            time.sleep(timeout.total_seconds())
            return None
        if wait > 0:
            time.sleep(wait)
        frame, self._pending = self._pending, None
        self._rgb.send(img_frame(frame.rgb, dai.ImgFrame.Type.BGR888i, frame.seq, frame.capture_time))
        self._depth.send(img_frame(frame.depth, dai.ImgFrame.Type.RAW16, frame.seq, frame.capture_time))
        group = self._out.get(SYNC_WAIT)
        if group is None:
            raise RuntimeError(f"{self.name}: the host Sync paired nothing for frame {frame.seq}")
        return group

    def close(self) -> None:
        self._frames.close()
        if self.pipeline.isRunning():
            self.pipeline.stop()
        self.pipeline.wait()


def session_source(path: str | Path, fast: bool = False, loop: bool = False, threshold: float = 0.5,
                   model_dir: str | None = None, gate: threading.Event | None = None) -> GraphSource:
    """The daemon's source for a recorded session (opens it now, so a bad file fails at once)."""
    fps = SessionReader(path).info.fps
    return GraphSource(lambda: SessionGraph(path, fast), f"session:{Path(path).name}", fps,
                       threshold=threshold, model_dir=model_dir, loop=loop, reconnect=False, gate=gate)
