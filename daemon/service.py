"""The live service: a source thread feeds the pipeline; raw and cleaned angles go out on a PUB
socket, a heartbeat and events too; a REP socket answers control requests.

Threads: the source runs in its own thread (it blocks on the camera or paces a replay) and hands
frames over a bounded queue; everything else (pipeline, sockets) runs in the caller's thread, so
ZeroMQ sockets are never shared between threads. Stopping (SIGINT/SIGTERM -> :meth:`request_stop`)
cleans, publishes and flushes every frame already received before the sockets close.
"""

from __future__ import annotations

import itertools
import logging
import queue
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import zmq

from mocapfilter.daemon import protocol
from mocapfilter.daemon.control import RequestError, handle
from mocapfilter.daemon.pipeline import Pipeline
from mocapfilter.daemon.protocol import RawFrame, SourceEvent
from mocapfilter.daemon.security import make_server, start_authenticator
from mocapfilter.models.inference import CleaningModel
from mocapfilter.models.windows import GAP_LOOKAHEAD, LATENCY, PAPER_STRIDE
from mocapfilter.replay.capture import CaptureWriter

if TYPE_CHECKING:  # imported when a session is recorded (mcap, protobuf)
    from mocapfilter.replay.recorder import SessionRecorder

log = logging.getLogger(__name__)
VERSION = "0.1.0"
LINGER_MS = 2000  # how long closing sockets may take to get queued messages out
_BATCH = 64  # queue items taken per turn of the loop
_CHUNK = 256  # frames per queue item from a fast replay
_NOBLOCK = int(zmq.NOBLOCK)
_MORE_NOBLOCK = int(zmq.SNDMORE | zmq.NOBLOCK)
_RAW_HEAD = protocol.TOPIC_RAW.encode("ascii")
_CLEAN_HEAD = protocol.TOPIC_CLEAN.encode("ascii")
DRAIN_S = 5.0  # at shutdown, how long to wait for a source thread that does not stop
# How long the loop waits for frames before it looks at the control socket. Frames wake it at
# once; at 30 fps one comes every 33 ms, so a live stream never waits this out (idle CPU 0.28 %
# of a core instead of 0.73 % at 0.02 s). Sleeping in one zmq poll on the control socket and a
# wake-up socket written by the source thread was tried: idle 0.21 %, but the source thread then
# runs while the loop publishes, and the publish -> receive p99 was no better (median of 9 runs
# 1.5 ms against 0.9 ms here, on a shared machine), so the simple wait stays.
IDLE_WAIT_S = 0.05


class Source(Protocol):
    """What the daemon reads: a name, a frame rate, and frames until the source ends."""

    name: str
    source_fps: float

    def frames(self, stop: threading.Event) -> Iterator[RawFrame | SourceEvent]: ...


@dataclass
class Stats:
    """What the heartbeat reports."""

    frames_in: int = 0
    frames_out: int = 0
    send_dropped: int = 0  # messages ZeroMQ would not take (never blocks the pipeline)
    arrivals: deque = field(default_factory=lambda: deque(maxlen=256))
    departures: deque = field(default_factory=lambda: deque(maxlen=256))
    latencies: deque = field(default_factory=lambda: deque(maxlen=256))

    @staticmethod
    def rate(times: deque, now: float, window: float = 1.0) -> float:
        recent = [t for t in times if now - t <= window]
        return len(recent) / window


_END = object()
SOURCE_STATES = {"source.lost": "lost", "source.reconnected": "running"}  # event -> heartbeat state


class Daemon:
    """One daemon instance: call :meth:`run` (blocks) and :meth:`request_stop` from anywhere."""

    def __init__(self, config: dict, model: CleaningModel, source_factory: Callable[[], Source],
                 context: zmq.Context | None = None) -> None:
        self.config, self.model, self.source_factory = config, model, source_factory
        self.net = config["network"]
        self.context = context or zmq.Context()
        self._own_context = context is None
        self.stop_event = threading.Event()
        self.source_stop = threading.Event()
        self.frames: queue.Queue = queue.Queue(maxsize=config["daemon"]["queue_frames"])
        self.stats = Stats()
        self.state = "starting"
        self.source_name = ""
        self.recorder: CaptureWriter | None = None  # raw angles (JSONL), written in this thread
        self.session_recorder: SessionRecorder | None = None  # colour + depth: the source's tap
        self.source: Source | None = None
        self.pipeline: Pipeline | None = None
        self.last: tuple[int, float] = (-1, 0.0)  # (seq, capture_time) of the newest frame
        self.heartbeats = 0
        self.auth = None
        self.pub = self.context.socket(zmq.PUB)
        self.control = self.context.socket(zmq.REP)
        self._configure_sockets()
        self.ready = threading.Event()

    # ------------------------------------------------------------------ sockets

    def _configure_sockets(self) -> None:
        for sock in (self.pub, self.control):
            sock.setsockopt(zmq.LINGER, LINGER_MS)
        self.pub.setsockopt(zmq.SNDHWM, self.net["sndhwm"])
        self.control.setsockopt(zmq.SNDTIMEO, 1000)  # a vanished REQ peer never hangs the loop
        if self.net["curve"]:
            self.auth = start_authenticator(self.context, self.net["authorized_keys"])
            for sock in (self.pub, self.control):
                make_server(sock, self.net["server_secret_key"])
        self.pub.bind(self.net["pub"])
        self.control.bind(self.net["control"])
        self.pub_endpoint = self.pub.getsockopt_string(zmq.LAST_ENDPOINT)
        self.control_endpoint = self.control.getsockopt_string(zmq.LAST_ENDPOINT)

    def _send(self, topic: str, payload: dict[str, Any]) -> None:
        head, body = protocol.encode(topic, payload)
        try:  # two plain sends with int flags: send_multipart's enum arithmetic costs ~20 % here
            self._pub_send(head, _MORE_NOBLOCK)
            self._pub_send(body, _NOBLOCK)
        except zmq.Again:
            self.stats.send_dropped += 1

    @property
    def _pub_send(self) -> Callable[[bytes, int], Any]:
        """The PUB socket's send without pyzmq's Python wrapper (which only adds the DRAFT
        routing_id/group arguments, then calls this): 1.1 instead of 2.2-3.4 us a message part."""
        return super(zmq.Socket, self.pub).send

    def event(self, name: str, detail: str = "") -> None:
        log.info("event %s %s", name, detail)
        seq, t = self.last
        self._send(protocol.TOPIC_EVENT, {"event": name, "detail": detail, "seq": seq,
                                          "capture_time": t, "publish_time": time.time()})

    # ------------------------------------------------------------------ source thread

    def _read_source(self) -> None:
        try:
            source = self.source_factory()
            self.source_name = source.name
            self.frames.put(("connected", source))
            # A fast replay hands frames over in chunks (one queue operation per chunk); a paced
            # or live source hands each frame over at once, so nothing waits for company.
            chunk = _CHUNK if getattr(source, "fast", False) else 1
            pending: list[tuple[RawFrame, float]] = []
            try:
                for frame in source.frames(self.source_stop):
                    if isinstance(frame, SourceEvent):  # in line with the frames around it
                        self._hand_over(pending)
                        pending = []
                        self.frames.put(("event", frame))
                        continue
                    pending.append((frame, time.time()))
                    if len(pending) >= chunk:
                        self._hand_over(pending)
                        pending = []
                    if self.source_stop.is_set():
                        break
            finally:  # frames read before a failure are still cleaned and published
                self._hand_over(pending)
            self.frames.put(("ended", None))
        except Exception as exc:  # a failing source is an event, not a traceback
            log.debug("source failed", exc_info=True)
            self.frames.put(("failed", f"{type(exc).__name__}: {exc}"))
        finally:
            self.frames.put((_END, None))

    def _hand_over(self, frames: list[tuple[RawFrame, float]]) -> None:
        while frames and not self.source_stop.is_set():
            try:
                self.frames.put(("frames", frames), timeout=0.1)
                return
            except queue.Full:
                continue

    # ------------------------------------------------------------------ main loop

    def run(self) -> None:
        """Serve until :meth:`request_stop` (or the source's end, with exit_on_source_end)."""
        reader = threading.Thread(target=self._read_source, name="mocapfilter-source", daemon=True)
        reader.start()
        poller = zmq.Poller()
        poller.register(self.control, zmq.POLLIN)
        next_beat = time.monotonic()
        source_open = True
        self.ready.set()
        try:
            while not self.stop_event.is_set():
                source_open = self._take_frames(timeout=IDLE_WAIT_S) and source_open
                if not source_open and self.config["daemon"]["exit_on_source_end"]:
                    break
                while dict(poller.poll(0)).get(self.control):
                    self._serve_control()
                if time.monotonic() >= next_beat:
                    self._heartbeat()
                    next_beat = time.monotonic() + self.net["heartbeat_s"]
            self.source_stop.set()
            deadline = time.monotonic() + DRAIN_S
            while self._take_frames(timeout=0.05) and time.monotonic() < deadline:
                pass  # everything already received is cleaned and published
            self._finish_pipeline()
            self._heartbeat()
        finally:
            reader.join(timeout=2.0)
            self.close()

    def _take_frames(self, timeout: float) -> bool:
        """Process what the source thread queued; False once the source has ended."""
        try:
            items = [self.frames.get(timeout=timeout)]
        except queue.Empty:
            return self.state not in ("ended", "failed", "stopped")
        while len(items) < _BATCH:
            try:
                items.append(self.frames.get_nowait())
            except queue.Empty:
                break
        batch: list[tuple[RawFrame, float]] = []
        for item, extra in items:
            if item == "frames":
                batch.extend(extra)
                continue
            self._on_frames(batch)
            batch = []
            if item == "connected":  # the source object exists; it counts as connected at its
                self.state = "opening"  # first frame (a camera may still fail to open)
                self.source = extra
                self.pipeline = Pipeline(self.model, self.config["stream"]["fps"], extra.source_fps)
            elif item == "event":
                self.state = SOURCE_STATES.get(extra.name, self.state)
                self.event(extra.name, extra.detail or self.source_name)
            elif item in ("ended", "failed"):
                self._finish_pipeline()
                self.state = item
                self.event(f"source.{item}", extra or self.source_name)
            elif item is _END:
                return False
        self._on_frames(batch)
        return True

    def _on_frames(self, batch: list[tuple[RawFrame, float]]) -> None:
        """Publish each frame raw as it is, then clean them all in one pass."""
        if not batch:
            return
        if self.state == "opening":
            self.state = "running"
            self.event("source.connected", self.source_name)
        send, message, wall, recorder = self._pub_send, protocol.raw_message, time.time, self.recorder
        dropped = 0
        for frame, _ in batch:  # the loop of _send, inlined: this runs for every frame
            body = message(frame, wall())
            try:
                send(_RAW_HEAD, _MORE_NOBLOCK)
                send(body, _NOBLOCK)
            except zmq.Again:
                dropped += 1
            if recorder is not None:
                recorder.write(frame)
        stats = self.stats
        stats.send_dropped += dropped
        stats.arrivals.extend(itertools.repeat(time.monotonic(), len(batch)))
        stats.frames_in += len(batch)
        self.last = (batch[-1][0].seq, batch[-1][0].capture_time)
        if self.pipeline is not None:
            self._publish(*self.pipeline.feed_block(batch))

    def _publish(self, first: int, cleaned: list[list[float]], grid: list[tuple]) -> None:
        """Publish cleaned frames first, first + 1, ... (see :meth:`Pipeline.feed_block`)."""
        if not cleaned:
            return
        send, message, wall, clock = self._pub_send, protocol.clean_message, time.time, \
            time.monotonic
        departures, latencies = self.stats.departures, self.stats.latencies
        dropped = 0
        for seq, (left, right), (capture_time, raw_left, raw_right, received) in zip(
                range(first, first + len(cleaned)), cleaned, grid, strict=True):
            now = wall()
            body = message(seq, capture_time, left, right, raw_left, raw_right, received, now)
            try:
                send(_CLEAN_HEAD, _MORE_NOBLOCK)
                send(body, _NOBLOCK)
            except zmq.Again:
                dropped += 1
            departures.append(clock())
            latencies.append(now - received)
        self.stats.send_dropped += dropped
        self.stats.frames_out += len(cleaned)

    def _finish_pipeline(self) -> None:
        if self.pipeline is not None:
            self._publish(*self.pipeline.flush_block())
            self.pipeline = None

    # ------------------------------------------------------------------ status and control

    def status(self) -> dict[str, Any]:
        now = time.monotonic()
        lat = list(self.stats.latencies)
        seq, t = self.last
        return {
            "seq": seq, "capture_time": t, "publish_time": time.time(),
            "source": {"name": self.source_name, "state": self.state},
            "input_fps": Stats.rate(self.stats.arrivals, now),
            "output_fps": Stats.rate(self.stats.departures, now),
            "latency": {"last": lat[-1] if lat else None,
                        "median": statistics.median(lat) if lat else None},
            "frames_in": self.stats.frames_in, "frames_out": self.stats.frames_out,
            "dropped_frames": self.pipeline.dropped if self.pipeline else 0,
            "send_dropped": self.stats.send_dropped,
            "recording": self._recording(),
        }

    def info(self) -> dict[str, Any]:
        return {
            "schema": protocol.SCHEMA_VERSION, "version": VERSION,
            "endpoints": {"pub": self.pub_endpoint, "control": self.control_endpoint},
            "topics": list(protocol.TOPICS), "fps": self.config["stream"]["fps"],
            "lookahead": GAP_LOOKAHEAD, "stride": PAPER_STRIDE, "latency_frames": LATENCY,
            "model": {"name": self.model.name, "kind": self.model.kind},
            "source": self.source_name, "curve": self.net["curve"],
        }

    def _heartbeat(self) -> None:
        self.heartbeats += 1
        self._send(protocol.TOPIC_STATUS, self.status())

    def _recording(self) -> str | None:
        active = self.recorder or self.session_recorder
        return str(active.path) if active is not None else None

    def _record_start(self, request: dict[str, Any]) -> dict[str, Any]:
        path = request.get("path")
        if not isinstance(path, str) or not path:
            raise RequestError('record_start needs "path": a JSONL capture of the raw angles '
                               '(.jsonl) or, from a camera or session source, an RGB-D session (.mcap)')
        if self._recording() is not None:
            raise RequestError(f"already recording to {self._recording()}")
        if path.lower().endswith(".mcap"):
            source = self.source
            if source is None or not hasattr(source, "tap"):
                raise RequestError(f"{self.source_name or 'the source'} delivers no images to record "
                                   "as a session: record a .jsonl capture of the raw angles instead")
            from mocapfilter.replay.recorder import SessionRecorder

            self.session_recorder = SessionRecorder(path, source.source_fps, source=source.name)
            source.tap = self.session_recorder  # the source thread writes each frame it delivers
        else:
            self.recorder = CaptureWriter(path)
        self.event("recording.started", path)
        return {"path": path}

    def _record_stop(self, request: dict[str, Any]) -> dict[str, Any]:
        active: CaptureWriter | SessionRecorder | None = self.recorder or self.session_recorder
        if active is None:
            raise RequestError("not recording")
        session = self.session_recorder  # one recording at a time: this is it, if not None
        if session is not None and getattr(self.source, "tap", None) is session:
            self.source.tap = None  # type: ignore[union-attr]  # the source thread stops writing
        path, frames = str(active.path), active.frames
        active.close()
        self.recorder = self.session_recorder = None
        self.event("recording.stopped", path)
        return {"path": path, "frames": frames}

    def _serve_control(self) -> None:
        try:
            request = self.control.recv(zmq.NOBLOCK)
        except zmq.Again:
            return
        handlers = {"status": lambda r: self.status(), "info": lambda r: self.info(),
                    "record_start": self._record_start, "record_stop": self._record_stop}
        try:
            self.control.send(handle(request, handlers))
        except zmq.ZMQError as exc:  # the requester went away: drop the reply, keep serving
            log.warning("control reply not sent: %s", exc)

    def request_stop(self) -> None:
        """Ask :meth:`run` to finish (safe from a signal handler or another thread)."""
        self.stop_event.set()

    def close(self) -> None:
        for active in (self.recorder, self.session_recorder):
            if active is not None:
                active.close()
        self.recorder = self.session_recorder = None
        self.pub.close()
        self.control.close()
        if self.auth is not None:
            self.auth.stop()
        if self._own_context:
            self.context.term()
