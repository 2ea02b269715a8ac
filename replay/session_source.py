"""Replaying a recorded RGB-D session through the live camera's own path.

:class:`SessionGraph` plays a session's frames as real ``dai.ImgFrame``s (BGR888i colour, RAW16
depth) into a host-side depthai ``Sync`` node, exactly the pairing node of the device graph, and
hands out its ``MessageGroup``s; :func:`session_source` puts it under the same
:class:`~mocapfilter.replay.graph.GraphSource` loop (pose, lifting, angles) as the OAK camera. A
damaged session replays up to the damage, then its
:class:`~mocapfilter.skeleton.errors.MocapFormatError` ends the source (the daemon publishes it as
``source.failed``, naming the file and the last good frame).
"""

from __future__ import annotations

import time
from datetime import timedelta
from pathlib import Path
from typing import Any

from mocapfilter.replay.graph import (  # first: it turns depthai telemetry off
    DEPTH,
    END,
    RGB,
    GraphSource,
    RunAhead,
)
from mocapfilter.replay.session import SessionFrame, SessionReader

# isort: split
import depthai as dai

SYNC_WAIT = timedelta(seconds=5)  # a host Sync answers in microseconds; this only bounds a bug
PREFETCH = 4  # frames decoded ahead


def session_name(path: str | Path) -> str:
    """How a session source names itself in events and logs."""
    return f"session:{Path(path).name}"


def img_frame(image: Any, kind: Any, seq: int, capture_time: float) -> dai.ImgFrame:
    """A depthai frame as the device would send it: image, sequence number and timestamp."""
    frame = dai.ImgFrame()
    frame.setCvFrame(image, kind)
    frame.setSequenceNum(seq)
    frame.setTimestamp(timedelta(seconds=capture_time))
    return frame


def host_sync(max_size: int = 4) -> tuple[dai.Pipeline, Any, Any, Any]:
    """A started host-side depthai ``Sync`` and its queues (colour in, depth in, paired groups
    out, holding up to ``max_size``): frames sent in come out as the ``MessageGroup``s an OAK's
    synced queue hands out. The caller stops the pipeline."""
    pipeline = dai.Pipeline(createImplicitDevice=False)
    sync = pipeline.create(dai.node.Sync)
    sync.setRunOnHost(True)
    rgb = sync.inputs[RGB].createInputQueue(blocking=True)
    depth = sync.inputs[DEPTH].createInputQueue(blocking=True)
    out = sync.out.createOutputQueue(maxSize=max_size, blocking=True)
    pipeline.start()
    return pipeline, rgb, depth, out


class SessionGraph:
    """A session played into a host ``Sync``: the :class:`~mocapfilter.replay.graph.Graph` of a recording.

    Paced at the recorded timestamps, or as fast as the consumer takes the groups with ``fast``.
    A paced replay hands out every frame, late when the consumer is slower than the recording;
    with ``drop_late`` it behaves as the live camera does instead (``NewestFrames``): a frame whose
    successor is already due is passed over (counted in ``skipped``), so the replay keeps the
    recording's clock. That is how the camera path's behaviour when it cannot keep up is measured
    and tested without a camera.
    """

    def __init__(self, path: str | Path, fast: bool = False, drop_late: bool = False) -> None:
        self.reader = SessionReader(path)
        info = self.reader.info
        self.name = session_name(path)
        self.intrinsics, self.depth_scale_m, self.fast = info.intrinsics, info.depth_scale_m, fast
        self.skipped, self.drop_late = 0, drop_late and not fast
        self._period = 1.0 / info.fps
        # decoding (3 ms for JPEG colour, ~15 ms for the PNG of a lossless import) overlaps with pose
        self._frames = RunAhead(self.reader.frames(), depth=PREFETCH, name="session-decode")
        self._pending: SessionFrame | None = None
        self._clock: tuple[float, float] | None = None  # (wall, capture time) of the first frame
        self.pipeline, self._rgb, self._depth, self._out = host_sync()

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
        while self.drop_late and wait < -self._period:  # behind: the next frame is due already
            newer = next(self._frames, None)
            if newer is None:
                break
            self._pending, wait = newer, self._due_in(newer)
            self.skipped += 1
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
                   model_dir: str | None = None) -> GraphSource:
    """The daemon's source for a recorded session (opens it now, so a bad file fails at once)."""
    fps = SessionReader(path).info.fps
    return GraphSource(lambda: SessionGraph(path, fast), session_name(path), fps,
                       threshold=threshold, model_dir=model_dir, loop=loop, reconnect=False)
