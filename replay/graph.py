"""A depthai graph of colour + depth as a source: host-side pairing, pose, lifting, angles.

A :class:`Graph` hands out synced ``MessageGroup``s (colour under :data:`RGB`, depth under
:data:`DEPTH`): the live OAK (``mocapfilter.daemon.camera``) or a recorded session played through a
host ``Sync`` node (``mocapfilter.replay.session_source``). :class:`PairConsumer` turns each group into a
:class:`~mocapfilter.replay.frames.RawFrame` in two stages, pose (:meth:`PairConsumer.prepare`) and
lift + angles (:meth:`PairConsumer.finish`); together they are the pure per-frame step
:func:`angles_from_pair`. A bad frame becomes a missing sample (NaN, confidence 0); nothing is ever
raised into depthai, whose host threads abort the process on an exception. :class:`GraphSource` is
the daemon's ``Source`` for any :class:`Graph`.

depthai's telemetry is off unless the user turned it on (``DEPTHAI_TELEMETRY``).
"""

from __future__ import annotations

import os

os.environ.setdefault("DEPTHAI_TELEMETRY", "0")

import logging  # noqa: E402
import math  # noqa: E402
import queue  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from datetime import timedelta  # noqa: E402
from typing import Any, NamedTuple, Protocol  # noqa: E402

import numpy as np  # noqa: E402

from mocapfilter.replay.frames import RawFrame, SourceEvent  # noqa: E402
from mocapfilter.skeleton.lift import ArmLifter, Intrinsics, arm_angles  # noqa: E402

log = logging.getLogger(__name__)

RGB = "rgb"  # Sync input / MessageGroup names
DEPTH = "depth"
OAK_DEPTH_SCALE_M = 0.001  # StereoDepth's depth output is uint16 millimetres
QUEUE_POLL = timedelta(milliseconds=200)  # how often the frame loop looks at the stop event
RECONNECT_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)  # waits between reopen attempts; the last repeats
BEHIND_REPORT_S = 1.0  # while frames are being skipped, one source.behind event per this many seconds
END = object()  # Graph.next_group: the recording is over (a device never ends by itself)
NAN = float("nan")


class CameraError(RuntimeError):
    """The camera cannot be used (none connected, or it went away)."""


class CameraLost(CameraError):
    """The device went away mid-session (unplugged, USB reset): the source reopens it."""


class FrameAngles(NamedTuple):
    """One frame's elbow angles (deg, NaN = missing) and confidences in [0, 1]."""

    left: float
    right: float
    left_confidence: float
    right_confidence: float


MISSING = FrameAngles(NAN, NAN, 0.0, 0.0)


def _check_pair(rgb_bgr: np.ndarray, depth_u16: np.ndarray) -> None:
    if rgb_bgr.ndim != 3 or rgb_bgr.shape[2] != 3:
        raise ValueError(f"colour image must be HxWx3 BGR, got shape {rgb_bgr.shape}")
    if depth_u16.shape != rgb_bgr.shape[:2]:
        raise ValueError(f"depth {depth_u16.shape} is not registered to colour {rgb_bgr.shape[:2]}")


def angles_from_pose(pose: Any, depth_u16: np.ndarray, depth_scale_m: float, intrinsics: Intrinsics,
                     lifter: ArmLifter | None, threshold: float) -> FrameAngles:
    """The second half of the per-frame step: lift a pose (or None) with the registered depth
    (only the pixels the lift samples are converted to metres; 0 = no measurement)."""
    out = arm_angles(pose, depth_u16, intrinsics, threshold, lifter, depth_scale_m)
    (left, lconf), (right, rconf) = out["left"], out["right"]

    def clean(angle: float, conf: float) -> tuple[float, float]:
        conf = float(conf) if math.isfinite(conf) else 0.0
        return (float(angle), conf) if math.isfinite(angle) else (NAN, 0.0)

    (left, lconf), (right, rconf) = clean(left, lconf), clean(right, rconf)
    return FrameAngles(left, right, lconf, rconf)


def angles_from_pair(rgb_bgr: np.ndarray, depth_u16: np.ndarray, depth_scale_m: float,
                     intrinsics: Intrinsics, tracker: Any, lifter: ArmLifter | None,
                     threshold: float) -> FrameAngles:
    """The pure per-frame step: pose on the colour image, lift with the registered depth, angles.

    ``depth_u16`` is registered to ``rgb_bgr`` (same size), raw units times ``depth_scale_m`` are
    metres and 0 means no measurement. Missing arms are NaN with confidence 0.
    """
    rgb_bgr, depth_u16 = np.asarray(rgb_bgr), np.asarray(depth_u16)
    _check_pair(rgb_bgr, depth_u16)
    return angles_from_pose(tracker.track(rgb_bgr), depth_u16, depth_scale_m, intrinsics, lifter,
                            threshold)


@dataclass
class Posed:
    """A synced pair after pose, before lifting (what the pose stage hands the lift stage)."""

    seq: int
    capture_time: float
    rgb: np.ndarray | None = None  # None: the pair could not be read
    depth: np.ndarray | None = None
    pose: Any = None
    error: str = ""  # why the frame is unusable (it becomes a missing sample)


class PairConsumer:
    """Synced ``MessageGroup`` (colour under ``"rgb"``, depth under ``"depth"``) -> :class:`RawFrame`.

    Sequence number and capture time come from the colour frame (the depth frame's when the colour one
    is unreadable). Never raises: any failure is logged and gives a missing sample with confidence 0.
    """

    def __init__(self, intrinsics: Intrinsics, tracker: Any, lifter: ArmLifter | None = None,
                 threshold: float = 0.5, depth_scale_m: float = OAK_DEPTH_SCALE_M) -> None:
        self.intrinsics, self.tracker, self.threshold = intrinsics, tracker, threshold
        self.lifter = lifter if lifter is not None else ArmLifter(intrinsics)
        self.depth_scale_m = depth_scale_m
        self.failures = 0
        self._last_seq = -1
        self._last_time = NAN

    def _stamp(self, group: Any) -> tuple[int, float]:
        for name in (RGB, DEPTH):
            try:
                msg = group[name]
                return int(msg.getSequenceNum()), msg.getTimestamp().total_seconds()
            except Exception:  # noqa: BLE001 - try the other message, then fall back
                continue
        fallback = self._last_time + 1e-6 if math.isfinite(self._last_time) else time.monotonic()
        return self._last_seq + 1, fallback

    def prepare(self, group: Any) -> Posed:
        """Stamp, images and pose of one group (the pose stage). Never raises."""
        try:
            seq, stamp = self._stamp(group)
        except Exception:  # noqa: BLE001 - must not raise into depthai
            seq, stamp = self._last_seq + 1, time.monotonic()
        self._last_seq, self._last_time = seq, stamp
        posed = Posed(seq, stamp)
        try:
            rgb, depth = np.asarray(group[RGB].getCvFrame()), np.asarray(group[DEPTH].getFrame())
            posed.rgb, posed.depth = rgb, depth
            _check_pair(rgb, depth)
            posed.pose = self.tracker.track(rgb)
        except Exception as exc:  # noqa: BLE001 - a bad frame is a missing sample, never a crash
            posed.error = f"{type(exc).__name__}: {exc}"
        return posed

    def finish(self, posed: Posed) -> RawFrame:
        """Lift and angles of a prepared frame (the lift stage). Never raises."""
        angles = MISSING
        if not posed.error and posed.depth is not None:
            try:
                angles = angles_from_pose(posed.pose, posed.depth, self.depth_scale_m, self.intrinsics,
                                          self.lifter, self.threshold)
            except Exception as exc:  # noqa: BLE001 - as above
                posed.error = f"{type(exc).__name__}: {exc}"
        if posed.error:
            self.failures += 1
            log.warning("camera frame %d unusable, recorded as missing: %s", posed.seq, posed.error)
        return RawFrame(posed.seq, posed.capture_time, *angles)

    def __call__(self, group: Any) -> RawFrame:
        return self.finish(self.prepare(group))


class RunAhead:
    """Run an iterator in its own thread, a few items ahead of the consumer.

    For work that releases the GIL (image decoding, onnxruntime): it overlaps with what the consumer
    does with the previous item. The iterator's exception, if any, is raised to the consumer after
    the items before it; :meth:`close` stops the thread (within one item).
    """

    def __init__(self, items: Iterator[Any], depth: int = 2, name: str = "run-ahead") -> None:
        self._items = items
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        end: Any = _DONE
        try:
            for item in self._items:
                if not self._put(item):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, raised there
            end = exc
        self._put(end)

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> RunAhead:
        return self

    def __next__(self) -> Any:
        item = self._queue.get()
        if item is _DONE:
            self._queue.put(item)  # stay at the end
            raise StopIteration
        if isinstance(item, BaseException):
            self._queue.put(item)
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        close = getattr(self._items, "close", None)
        if close is not None and not self._thread.is_alive():
            close()


_DONE = object()


class Graph(Protocol):
    """An open producer of synced colour + depth ``MessageGroup``s: the OAK device, or a recorded
    session played through a host-side ``Sync`` (replay/session_source.py).

    When the consumer is slower than the frames come, a graph hands out the newest frame and
    passes over the older ones; ``skipped`` counts those (they become missing samples)."""

    name: str
    intrinsics: Intrinsics
    depth_scale_m: float

    @property
    def skipped(self) -> int:
        """Frames passed over so far (the newest frame taken instead)."""
        ...

    def next_group(self, timeout: timedelta) -> Any:
        """A MessageGroup, None when nothing came within ``timeout``, or :data:`END`.

        Raises :class:`CameraLost` when the device went away."""
        ...

    def close(self) -> None: ...


@dataclass
class ContinuousClock:
    """One unbroken (seq, time) line across reopenings of a device whose counters restart.

    After a reconnection the first frame is placed as many frame periods after the last one as the
    wall clock says the device was away, so the gap reaches the cleaner as missing samples.
    """

    fps: float
    _offset: tuple[int, float] = (0, 0.0)
    _last: tuple[int, float, float] | None = None  # (seq, time, wall) of the last frame out
    _reopened: bool = False

    def reopened(self) -> None:
        self._reopened = True

    def place(self, seq: int, capture_time: float, wall: float) -> tuple[int, float]:
        if self._reopened and self._last is not None:
            last_seq, last_time, last_wall = self._last
            periods = max(1, round((wall - last_wall) * self.fps))
            self._offset = (last_seq + periods - seq, last_time + periods / self.fps - capture_time)
        self._reopened = False
        out = (seq + self._offset[0], capture_time + self._offset[1])
        self._last = (*out, wall)
        return out


def _group_seq(group: Any) -> int | None:
    try:
        return int(group[RGB].getSequenceNum())
    except Exception:  # noqa: BLE001 - an unreadable group counts nothing; PairConsumer reports it
        return None


class NewestFrames:
    """A device's output queue read newest first: each read takes the newest synced group there and
    passes over the older ones, so a host slower than the camera works on fresh frames at a steady
    latency instead of an ever older backlog. ``skipped`` counts every colour sequence number that
    never came out (passed over here, or dropped by the device's non-blocking queue)."""

    def __init__(self, queue: Any) -> None:
        self.queue, self.skipped = queue, 0
        self._last: int | None = None

    def get(self, timeout: timedelta) -> Any:
        """The newest group, or None when nothing came within ``timeout``."""
        group = self.queue.get(timeout)
        if group is None:
            return None
        if self._last is None:
            first = _group_seq(group)
            self._last = None if first is None else first - 1
        newer = self.queue.tryGetAll()
        if newer:
            group = newer[-1]
        seq = _group_seq(group)
        if seq is not None:
            if self._last is not None:
                self.skipped += max(0, seq - self._last - 1)
            self._last = seq
        return group


@dataclass
class BehindReport:
    """Turns a graph's ``skipped`` count into ``source.behind`` events: the first skip at once, then
    at most one per :data:`BEHIND_REPORT_S` while skipping goes on, each with its count."""

    name: str
    total: int = 0
    _seen: int = 0  # the graph's count at the last look
    _unreported: int = 0
    _reported_at: float = -math.inf

    def watch(self, graph: Graph) -> None:
        """A newly opened graph (its count starts again)."""
        self._seen = graph.skipped

    def update(self, graph: Graph, now: float, last: bool = False) -> SourceEvent | None:
        """The event due after a frame (``last``: after the graph's last one, whatever is unsaid)."""
        new = graph.skipped - self._seen
        self._seen = graph.skipped
        self.total += new
        self._unreported += new
        if not self._unreported or (now - self._reported_at < BEHIND_REPORT_S and not last):
            return None
        detail = (f"{self.name}: {self._unreported} frame(s) skipped ({self.total} in all): pose and "
                  "lifting are slower than the frames come; the newest frame is taken, the skipped "
                  "ones are missing samples")
        self._unreported, self._reported_at = 0, now
        return SourceEvent("source.behind", detail)


FrameTap = Callable[[RawFrame, "np.ndarray | None", "np.ndarray | None", Graph], None]
"""Called with each frame, its colour and depth images (None when unreadable) and the open graph."""


class GraphSource:
    """The daemon's ``Source`` for colour + depth: pose, lift and angles on every synced pair.

    The same loop serves the live OAK camera and recorded sessions. A device that goes away is a
    ``source.lost`` event, reopened with backoff (:data:`RECONNECT_BACKOFF_S`) until it is back
    (``source.reconnected``); the frames it missed become missing samples. ``tap`` sees every frame
    with its images (the recorder); ``loop`` replays a recording again and again as one take. Frames
    the graph skipped because this loop was slower than the camera are reported as ``source.behind``
    (:class:`BehindReport`).
    """

    fast = False  # hand each frame to the daemon as it comes (pose sets the pace, not chunking)
    live = False  # a recording: the daemon waits for subscribers (the camera says True)

    def __init__(self, open_graph: Callable[[], Graph], name: str, fps: float, threshold: float = 0.5,
                 model_dir: str | None = None, tap: FrameTap | None = None, loop: bool = False,
                 reconnect: bool = True, backoff_s: tuple[float, ...] = RECONNECT_BACKOFF_S,
                 pipelined: bool = True) -> None:
        self.open_graph, self.name, self.source_fps = open_graph, name, float(fps)
        self.pipelined = pipelined  # pose in its own thread, overlapping the lift of the last frame
        self.threshold, self.model_dir, self.tap, self.loop = float(threshold), model_dir, tap, loop
        self.reconnect, self.backoff_s = reconnect, backoff_s

    def _reopen(self, stop: threading.Event) -> Graph | None:
        """Try again and again (waiting per ``backoff_s``) until the graph opens or ``stop``."""
        attempt = 0
        while not stop.wait(self.backoff_s[min(attempt, len(self.backoff_s) - 1)]):
            try:
                return self.open_graph()
            except CameraError as exc:
                attempt += 1
                log.info("%s: reopen attempt %d failed: %s", self.name, attempt, exc)
        return None

    def frames(self, stop: threading.Event) -> Iterator[RawFrame | SourceEvent]:
        """Open the graph (a failure to open raises), then frames until ``stop`` or the end."""
        from mocapfilter.skeleton.pose import PoseTracker  # onnxruntime is only loaded when a camera is used

        graph: Graph | None = self.open_graph()
        tracker = PoseTracker(model_dir=self.model_dir)
        clock = ContinuousClock(self.source_fps)
        behind = BehindReport(self.name)
        posed: Iterator[Posed] | None = None
        try:
            while graph is not None and not stop.is_set():
                behind.watch(graph)
                consumer = PairConsumer(graph.intrinsics, tracker, threshold=self.threshold,
                                        depth_scale_m=graph.depth_scale_m)
                posed = _posed(graph, consumer, stop)
                if self.pipelined:  # pose of the next pair runs while this one is lifted
                    posed = RunAhead(posed, name="mocapfilter-pose")
                try:
                    for item in posed:
                        frame = consumer.finish(item)
                        seq, stamp = clock.place(frame.seq, frame.capture_time, time.monotonic())
                        frame = replace(frame, seq=seq, capture_time=stamp)
                        if self.tap is not None:
                            self.tap(frame, item.rgb, item.depth, graph)
                        yield frame
                        event = behind.update(graph, time.monotonic())
                        if event is not None:
                            yield event
                    event = behind.update(graph, time.monotonic(), last=True)
                    if event is not None:
                        yield event
                    if stop.is_set():
                        return
                except CameraLost as exc:
                    _close(posed)
                    graph.close()
                    graph = None
                    if not self.reconnect:
                        raise
                    yield SourceEvent("source.lost", f"{self.name}: {exc}")
                    graph = self._reopen(stop)
                    if graph is not None:
                        tracker.reset()
                        clock.reopened()
                        yield SourceEvent("source.reconnected", self.name)
                    continue
                _close(posed)
                graph.close()  # the recording ended
                graph = None
                if self.loop:
                    graph = self.open_graph()
                    clock.reopened()
                    tracker.reset()
        finally:
            if posed is not None:
                _close(posed)
            if graph is not None:
                graph.close()


def _posed(graph: Graph, consumer: PairConsumer, stop: threading.Event) -> Iterator[Posed]:
    """The pose stage: each synced pair of ``graph``, posed, until its end or ``stop``."""
    while not stop.is_set():
        group = graph.next_group(QUEUE_POLL)
        if group is None:
            continue
        if group is END:
            return
        yield consumer.prepare(group)


def _close(items: Iterator[Any]) -> None:
    close = getattr(items, "close", None)
    if close is not None:
        close()
