"""The live service: a source thread feeds the pipeline; raw and cleaned angles go out on an
XPUB socket (daemon/outlet.py: lossless in replays, never blocked live), a heartbeat and events
too; a ROUTER socket answers control requests (REQ and DEALER clients), a few per turn of the
loop and never blocking on a client that does not read its replies.

Threads: the source runs in its own thread (it blocks on the camera or paces a replay) and hands
frames over a bounded queue; everything else (pipeline, sockets) runs in the caller's thread, so
ZeroMQ sockets are never shared between threads. The source starts when the start gate opens (at
once, when enough subscribers have connected, or at a ``start`` request). Stopping
(SIGINT/SIGTERM -> :meth:`request_stop`) cleans, publishes and flushes every frame already
received before the sockets close.
"""

from __future__ import annotations

import itertools
import logging
import queue
import secrets
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import zmq

from mocapfilter.daemon import protocol
from mocapfilter.daemon.config import ConfigError, is_loopback
from mocapfilter.daemon.control import MAX_REQUEST_BYTES, RequestError, handle, split_request
from mocapfilter.daemon.handover import FrameQueue
from mocapfilter.daemon.outlet import Outlet, StartGate
from mocapfilter.daemon.pipeline import Pipeline, screen, screen_block
from mocapfilter.daemon.protocol import FrameBlock, RawFrame, SourceEvent
from mocapfilter.daemon.recordings import RecordingsFolder
from mocapfilter.daemon.security import make_server, start_authenticator
from mocapfilter.models.inference import CleaningModel
from mocapfilter.models.windows import GAP_LOOKAHEAD, LATENCY, PAPER_STRIDE
from mocapfilter.replay.capture import CaptureWriter
from mocapfilter.replay.source import BLOCK_FRAMES

if TYPE_CHECKING:  # imported when a session is recorded (mcap, protobuf)
    from mocapfilter.replay.recorder import SessionRecorder

log = logging.getLogger(__name__)
VERSION = "0.1.0"
LINGER_MS = 2000  # how long closing sockets may take to get queued messages out
_BATCH = 64  # queue items taken per turn of the loop
FAST_BLOCK = 2048  # frames per block of a fast replay, at least (see Daemon._read_blocks)
_CONTROL_BUDGET = 8  # control requests served per turn of the loop: frames keep flowing
_CONTROL_RCVHWM = 64  # requests queued from all clients (the rest wait in their TCP buffers)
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
    """What the daemon reads: a name, a frame rate, and frames until the source ends.

    A source may say ``live = True`` (the camera): the daemon then never waits for a slow
    subscriber; a replay (the default) is delivered losslessly to subscribers that keep up.
    """

    name: str
    source_fps: float

    def frames(self, stop: threading.Event) -> Iterator[RawFrame | SourceEvent]: ...


@dataclass
class Stats:
    """What the heartbeat reports."""

    frames_in: int = 0
    frames_out: int = 0
    dropped_before: int = 0  # dropped source frames of pipelines already finished
    implausible: int = 0  # raw angles outside the plausible range, made missing samples
    arrivals: deque = field(default_factory=lambda: deque(maxlen=256))
    departures: deque = field(default_factory=lambda: deque(maxlen=256))
    latencies: deque = field(default_factory=lambda: deque(maxlen=256))

    @staticmethod
    def rate(times: deque, now: float, window: float = 1.0) -> float:
        recent = [t for t in times if now - t <= window]
        return len(recent) / window


class BindError(OSError):
    """An endpoint the daemon cannot bind (a port in use); the message names the config key."""


_END = object()
SOURCE_STATES = {"source.lost": "lost", "source.reconnected": "running"}  # event -> heartbeat state
TOPIC_SEQ_START = dict.fromkeys(protocol.TOPICS, 0)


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
        self.frames = FrameQueue(config["daemon"]["queue_frames"])
        self.stats = Stats()
        self.state = "starting"
        self.failure: str | None = None  # why the source failed, if it did
        self.source_name = ""
        self.recorder: CaptureWriter | None = None  # raw angles (JSONL), written in this thread
        self.session_recorder: SessionRecorder | None = None  # colour + depth: the source's tap
        self.source: Source | None = None
        self.pipeline: Pipeline | None = None
        self.last: tuple[int, float] = (-1, 0.0)  # (seq, capture_time) of the newest frame
        self.heartbeats = 0
        self.session = secrets.token_hex(6)  # in every message: a new one means a restart
        self.topic_seq = dict(TOPIC_SEQ_START)  # next topic_seq per topic
        self.auth = None
        self.pub = self.context.socket(zmq.XPUB)
        self.control = self.context.socket(zmq.ROUTER)
        self.recordings = RecordingsFolder(config["daemon"]["recordings_dir"])
        self.outlet = Outlet(self.pub, self.net["stall_s"])
        # the gate's monitor before the bind: a subscriber may connect the moment it is bound
        daemon_cfg = config["daemon"]
        self.gate = StartGate(self.pub, daemon_cfg["wait_for_subscribers"], daemon_cfg["paused"])
        try:
            self._configure_sockets()
        except BaseException:
            self.gate.close()
            self._close_sockets()
            raise
        self.ready = threading.Event()

    # ------------------------------------------------------------------ sockets

    def _configure_sockets(self) -> None:
        for sock in (self.pub, self.control):
            sock.setsockopt(zmq.LINGER, LINGER_MS)
        self.pub.setsockopt(zmq.SNDHWM, self.net["sndhwm"])
        # Larger requests than MAX_REQUEST_BYTES get an error reply; ZeroMQ cuts off a client
        # that sends a frame beyond twice that before it is in memory.
        self.control.setsockopt(zmq.MAXMSGSIZE, 2 * MAX_REQUEST_BYTES)
        self.control.setsockopt(zmq.RCVHWM, _CONTROL_RCVHWM)
        if self.net["curve"]:
            try:
                self.auth = start_authenticator(self.context, self.net["authorized_keys"])
                for sock in (self.pub, self.control):
                    make_server(sock, self.net["server_secret_key"])
            except (OSError, ValueError) as exc:  # a missing file, a public key for the secret
                raise ConfigError(str(exc)) from None
        for sock, key in ((self.pub, "pub"), (self.control, "control")):
            try:
                sock.bind(self.net[key])
            except zmq.ZMQError as exc:
                raise BindError(f"cannot bind [network].{key} {self.net[key]!r}: {exc.strerror}"
                                + (" (another daemon running? choose another port with "
                                   f"[network].{key} or --{key})" if exc.errno == zmq.EADDRINUSE
                                   else "")) from None
            if not self.net["curve"] and not is_loopback(self.net[key]):
                log.warning("[network].%s %s is reachable beyond this machine without CurveZMQ: "
                            "anyone who can reach it can %s; set [network].curve = true", key,
                            self.net[key], "read the stream" if key == "pub" else
                            "control the daemon and record")
        self.pub_endpoint = self.pub.getsockopt_string(zmq.LAST_ENDPOINT)
        self.control_endpoint = self.control.getsockopt_string(zmq.LAST_ENDPOINT)

    def _close_sockets(self) -> None:
        self.pub.close(linger=0)
        self.control.close(linger=0)
        if self.auth is not None:
            self.auth.stop()
        if self._own_context:
            self.context.term()

    def _send(self, topic: str, payload: dict[str, Any]) -> None:
        k = self.topic_seq[topic]
        self.topic_seq[topic] = k + 1
        self.outlet.post(*protocol.encode(topic, payload, self.session, k))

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
            while not self.gate.opened.wait(0.05):  # subscribers connect first
                if self.source_stop.is_set():
                    return
            if getattr(source, "fast", False) and hasattr(source, "blocks"):
                self._read_blocks(source)
            else:
                self._read_frames(source)
            # stopped: the daemon was asked to stop before the source came to its end
            self.frames.put(("stopped" if self.source_stop.is_set() else "ended", None))
        except Exception as exc:  # a failing source is an event, not a traceback
            log.debug("source failed", exc_info=True)
            self.frames.put(("failed", f"{type(exc).__name__}: {exc}"))
        finally:
            self.frames.put((_END, None))

    def _read_frames(self, source: Source) -> None:
        """A paced or live source: each frame handed over at once, events in line with them."""
        for frame in source.frames(self.source_stop):
            if isinstance(frame, SourceEvent):
                self.frames.put(("event", frame))
            elif not self._hand_over(("frames", [(frame, time.time())]), 1):
                return
            if self.source_stop.is_set():
                return

    def _read_blocks(self, source: Source) -> None:
        """A fast replay: blocks of frames as arrays, of FAST_BLOCK frames or as many as the
        queue takes (one larger than its bound goes in when no frames wait). Measured to a
        subscriber process (bench/bench_daemon.py, alternately): blocks of 1,200 or 2,048
        frames 1.05-1.08x the rate of 600-frame ones (the cleaner's work per block), 300 0.8x,
        4,096 0.9x (the subscriber idles while a long block is cleaned, then gets a burst)."""
        size = min(max(self.frames.limit, FAST_BLOCK), BLOCK_FRAMES)
        for block in source.blocks(self.source_stop, size):  # type: ignore[attr-defined]
            if not self._hand_over(("block", (block, time.time())), len(block)):
                return

    def _hand_over(self, item: tuple[str, Any], frames: int) -> bool:
        """Queue ``item`` (waiting while the loop is behind); False once the daemon stops."""
        while not self.source_stop.is_set():
            try:
                self.frames.put(item, frames, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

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
                if self._deliver():
                    source_open = self._take_frames(timeout=IDLE_WAIT_S) and source_open
                    if not source_open and self.config["daemon"]["exit_on_source_end"]:
                        break
                else:  # a subscriber is at its high-water mark: let it catch up
                    poller.poll(1)
                self._serve_control(poller)
                if time.monotonic() >= next_beat:
                    self._heartbeat()
                    next_beat = time.monotonic() + self.net["heartbeat_s"]
            self.source_stop.set()
            deadline = time.monotonic() + DRAIN_S
            while time.monotonic() < deadline:  # everything already received is published
                if not self._deliver():
                    time.sleep(0.001)
                elif not self._take_frames(timeout=0.05):
                    break
            self._finish_pipeline()
            self._heartbeat()
            while not self._deliver():
                time.sleep(0.001)
        finally:
            reader.join(timeout=2.0)
            self.close()

    def _deliver(self) -> bool:
        """Subscriptions, the start gate and the backlog; True when nothing waits to be sent."""
        self.outlet.drain_subscriptions()
        self.gate.poll()
        if self.state == "waiting" and self.gate.opened.is_set():
            self.state = "opening"
        stalls = self.outlet.stalls
        done = self.outlet.flush()
        if self.outlet.stalls > stalls:
            log.warning("a subscriber took nothing for %.1f s: it loses messages until it reads "
                        "again; the replay goes on for the others", self.net["stall_s"])
            self.event("subscriber.stalled", f"a subscriber took nothing for "
                       f"{self.net['stall_s']:g} s: it loses messages until it reads again")
        return done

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
            if item == "block":
                self._on_block(*extra)
            elif item == "connected":  # the source object exists; it counts as connected at its
                # first frame (a camera may still fail to open)
                self.state = "opening" if self.gate.opened.is_set() else "waiting"
                self.source = extra
                self.outlet.wait = not getattr(extra, "live", False)
                self.pipeline = Pipeline(self.model, self.config["stream"]["fps"], extra.source_fps)
            elif item == "event":
                self.state = SOURCE_STATES.get(extra.name, self.state)
                self.event(extra.name, extra.detail or self.source_name)
            elif item in ("ended", "failed", "stopped"):
                self._finish_pipeline()
                self.state = item
                if item == "failed":
                    self.failure = extra
                self.event(f"source.{item}", extra or self.source_name)
            elif item is _END:
                return False
        self._on_frames(batch)
        return True

    def _on_frames(self, batch: list[tuple[RawFrame, float]]) -> None:
        """Publish each frame raw (implausible angles made missing), then clean them in blocks."""
        if not batch:
            return
        batch, implausible = screen(batch)
        self.stats.implausible += implausible
        if self.state in ("opening", "waiting"):
            self.state = "running"
            self.event("source.connected", self.source_name)
        message, now, session = protocol.raw_message, time.time(), self.session
        k = self.topic_seq[protocol.TOPIC_RAW]
        if self.outlet.wanted(_RAW_HEAD):  # built only while a subscriber takes them
            self.outlet.post_all(_RAW_HEAD, [message(frame, now, session, topic_seq) for
                                             topic_seq, (frame, _) in enumerate(batch, start=k)])
        self.topic_seq[protocol.TOPIC_RAW] = k + len(batch)
        if self.recorder is not None:
            self._record([frame for frame, _ in batch])
        stats = self.stats
        stats.arrivals.extend(itertools.repeat(time.monotonic(), len(batch)))
        stats.frames_in += len(batch)
        self.last = (batch[-1][0].seq, batch[-1][0].capture_time)
        while self.pipeline is not None and batch:
            first, cleaned, grid, taken = self.pipeline.feed_block(batch)
            self._publish(first, cleaned, grid)
            batch = batch[taken:]

    def _on_block(self, block: FrameBlock, received: float) -> None:
        """:meth:`_on_frames` for a fast replay's block: the same messages, array by array."""
        block, implausible = screen_block(block)
        self.stats.implausible += implausible
        if self.state in ("opening", "waiting"):
            self.state = "running"
            self.event("source.connected", self.source_name)
        k = self.topic_seq[protocol.TOPIC_RAW]
        if self.outlet.wanted(_RAW_HEAD):  # built only while a subscriber takes them
            self.outlet.post_all(_RAW_HEAD, protocol.raw_messages(block, time.time(),
                                                                  self.session, k))
        self.topic_seq[protocol.TOPIC_RAW] = k + len(block)
        if self.recorder is not None:
            self._record(block.frames())
        stats = self.stats
        stats.arrivals.extend(itertools.repeat(time.monotonic(), len(block)))
        stats.frames_in += len(block)
        self.last = (int(block.seq[-1]), float(block.capture_time[-1]))
        while self.pipeline is not None and len(block):
            first, cleaned, grid, taken = self.pipeline.feed_arrays(block, received)
            self._publish(first, cleaned, grid)
            block = block[taken:]

    def _publish(self, first: int, cleaned: list[list[float]], grid: list[tuple]) -> None:
        """Publish cleaned frames first, first + 1, ... (see :meth:`Pipeline.feed_block`), all
        built at one ``publish_time``."""
        if not cleaned:
            return
        now, k = time.time(), self.topic_seq[protocol.TOPIC_CLEAN]
        if self.outlet.wanted(_CLEAN_HEAD):  # built only while a subscriber takes them
            self.outlet.post_all(_CLEAN_HEAD, protocol.clean_messages(first, cleaned, grid, now,
                                                                      self.session, k))
        self.topic_seq[protocol.TOPIC_CLEAN] = k + len(cleaned)
        stats = self.stats
        stats.departures.extend(itertools.repeat(time.monotonic(), len(cleaned)))
        stats.latencies.extend(now - g[3] for g in grid[-stats.latencies.maxlen:])
        stats.frames_out += len(cleaned)

    def _finish_pipeline(self) -> None:
        if self.pipeline is not None:
            self._publish(*self.pipeline.flush_block())
            self.stats.dropped_before += self.pipeline.dropped
            self.pipeline = None

    # ------------------------------------------------------------------ status and control

    def status(self) -> dict[str, Any]:
        now = time.monotonic()
        lat = list(self.stats.latencies)
        seq, t = self.last
        return {
            "seq": seq, "capture_time": t, "publish_time": time.time(), "session": self.session,
            "heartbeat_s": self.net["heartbeat_s"],
            "source": {"name": self.source_name, "state": self.state},
            "input_fps": Stats.rate(self.stats.arrivals, now),
            "output_fps": Stats.rate(self.stats.departures, now),
            "latency": {"last": lat[-1] if lat else None,
                        "median": statistics.median(lat) if lat else None},
            "frames_in": self.stats.frames_in, "frames_out": self.stats.frames_out,
            "dropped_frames": self.stats.dropped_before + (self.pipeline.dropped
                                                           if self.pipeline else 0),
            "send_dropped": self.outlet.dropped,
            "implausible_samples": self.stats.implausible,
            "published": dict(self.topic_seq),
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
            "heartbeat_s": self.net["heartbeat_s"], "session": self.session,
        }

    def _heartbeat(self) -> None:
        self.heartbeats += 1
        self._send(protocol.TOPIC_STATUS, self.status())

    def _recording(self) -> str | None:
        active = self.recorder or self.session_recorder
        return str(active.path) if active is not None else None

    def _record_start(self, request: dict[str, Any]) -> dict[str, Any]:
        name = request.get("path")
        if not isinstance(name, str) or not name:
            raise RequestError('record_start needs "path": a file name in [daemon].recordings_dir, '
                               'a JSONL capture of the raw angles (take.jsonl) or, from a camera or '
                               'session source, an RGB-D session (take.mcap)')
        if self._recording() is not None:
            raise RequestError(f"already recording to {self._recording()}")
        session = self.recordings.check_name(name).lower().endswith(".mcap")
        source = self.source
        if session and (source is None or not hasattr(source, "tap")):
            raise RequestError(f"{self.source_name or 'the source'} delivers no images to record "
                               "as a session: record a .jsonl capture of the raw angles instead")
        path, file = self.recordings.create(name)
        if session:
            from mocapfilter.replay.recorder import SessionRecorder

            self.session_recorder = SessionRecorder(path, source.source_fps, source=source.name,
                                                    file=file)
            source.tap = self.session_recorder  # the source thread writes each frame it delivers
        else:
            self.recorder = CaptureWriter(path, file)
        self.event("recording.started", str(path))
        return {"path": str(path)}

    def _record_stop(self, request: dict[str, Any]) -> dict[str, Any]:
        active: CaptureWriter | SessionRecorder | None = self.recorder or self.session_recorder
        if active is None:
            raise RequestError("not recording")
        path, frames = str(active.path), active.frames
        self._end_recording()
        self.event("recording.stopped", path)
        return {"path": path, "frames": frames}

    def _record(self, frames: list[RawFrame]) -> None:
        """Write frames to the JSONL recording; a full disk ends it, the stream goes on."""
        recorder = self.recorder
        try:
            for frame in frames:
                recorder.write(frame)  # type: ignore[union-attr]
        except (OSError, ValueError) as exc:
            self._recording_failed(f"{recorder.path}: {type(exc).__name__}: {exc}")  # type: ignore[union-attr]

    def _end_recording(self) -> None:
        """Close the recording (one at a time); a close that fails is the recording's failure."""
        session = self.session_recorder
        if session is not None and getattr(self.source, "tap", None) is session:
            self.source.tap = None  # type: ignore[union-attr]  # the source thread stops writing
        active = self.recorder or session
        self.recorder = self.session_recorder = None
        try:
            if active is not None:
                active.close()
        except (OSError, ValueError) as exc:
            log.warning("recording %s did not close: %s", active.path, exc)

    def _recording_failed(self, reason: str) -> None:
        """A recording that cannot go on (a full disk) ends with an event; the stream goes on."""
        log.warning("recording failed: %s", reason)
        self._end_recording()
        self.event("recording.failed", reason)

    def _check_recording(self) -> None:
        """A session recording stops itself in the source thread when it fails: say so here."""
        session = self.session_recorder
        if session is not None and session.error is not None:
            self._recording_failed(session.error)

    def _start(self, request: dict[str, Any]) -> dict[str, Any]:
        if self.gate.opened.is_set():
            raise RequestError("already started")
        self.gate.open()
        return {"started": True}

    def _serve_control(self, poller: zmq.Poller) -> None:
        """Answer the requests waiting, at most :data:`_CONTROL_BUDGET` of them. Replies never
        block: a client that does not read them loses them (ROUTER drops, the loop goes on)."""
        self._check_recording()
        handlers = {"status": lambda r: self.status(), "info": lambda r: self.info(),
                    "start": self._start, "record_start": self._record_start,
                    "record_stop": self._record_stop}
        for _ in range(_CONTROL_BUDGET):
            if not dict(poller.poll(0)).get(self.control):
                return
            frames = self._recv_request()
            if frames is None:
                return
            envelope, body = split_request(frames)
            reply = handle(body, handlers)
            try:
                self.control.send_multipart([*envelope, reply], zmq.NOBLOCK)
            except zmq.ZMQError as exc:  # the requester went away: drop the reply, keep serving
                log.warning("control reply not sent: %s", exc)

    def _recv_request(self) -> list[bytes] | None:
        """One request's frames (the first few: a request has 3), or None when none waits."""
        frames: list[bytes] = []
        while True:
            try:
                frame = self.control.recv(zmq.NOBLOCK)
            except zmq.Again:
                return frames or None
            if len(frames) < 4:
                frames.append(frame)
            if not self.control.getsockopt(zmq.RCVMORE):
                return frames

    def start(self) -> None:
        """Open the start gate now (safe from another thread): the source starts."""
        self.gate.opened.set()

    def request_stop(self) -> None:
        """Ask :meth:`run` to finish (safe from a signal handler or another thread)."""
        self.stop_event.set()

    def close(self) -> None:
        self._end_recording()
        self.gate.close()
        self.pub.close()
        self.control.close()
        if self.auth is not None:
            self.auth.stop()
        if self._own_context:
            self.context.term()
