"""Test helpers for the daemon: a configured daemon in a thread, and a plain SUB collector."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import zmq

from mocapfilter.daemon.client import Subscriber
from mocapfilter.daemon.config import defaults
from mocapfilter.daemon.listener import listen, topics_of
from mocapfilter.daemon.plugins import Plugin
from mocapfilter.daemon.protocol import TOPIC_CLEAN, TOPIC_STATUS, decode
from mocapfilter.daemon.runner import source_factory
from mocapfilter.daemon.service import Daemon
from mocapfilter.models.inference import CleaningModel, load_model
from mocapfilter.replay.source import SAMPLE_SESSION


def free_port() -> int:
    """A loopback TCP port nothing listens on now (for a daemon run as its own process)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def config_for(recording: Path | None = None, fast: bool = True, **sections) -> dict:
    """Defaults with loopback ports chosen by the OS and a replay of ``recording``."""
    config = defaults()
    config["network"].update(pub="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*",
                             heartbeat_s=0.1)
    config["source"].update(path=str(recording or ""), fast=fast)
    for section, values in sections.items():
        config[section].update(values)
    return config


class Running:
    """A Daemon serving in a background thread (``with Running(...) as d:``)."""

    def __init__(self, config: dict, model: CleaningModel, source=None) -> None:
        self.daemon = Daemon(config, model, source or source_factory(config))
        self.thread = threading.Thread(target=self.daemon.run, daemon=True)

    def __enter__(self) -> Daemon:
        self.thread.start()
        self.daemon.ready.wait(5)
        return self.daemon

    def __exit__(self, *exc) -> None:
        self.daemon.request_stop()
        self.thread.join(20)


class Collector:
    """A SUB socket on ``endpoint`` collecting every (topic, payload), in a thread."""

    def __init__(self, context: zmq.Context, endpoint: str, topics=("",), hwm: int = 100_000,
                 socket_setup=None) -> None:
        self.sock = context.socket(zmq.SUB)
        self.sock.setsockopt(zmq.RCVHWM, hwm)
        if socket_setup is not None:
            socket_setup(self.sock)
        for topic in topics:
            self.sock.setsockopt_string(zmq.SUBSCRIBE, topic)
        self.sock.connect(endpoint)
        self.messages: list[tuple[str, dict]] = []
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        while not self.done.is_set():
            if poller.poll(50):
                self.messages.append(decode(self.sock.recv_multipart()))
        self.sock.close(0)

    def of(self, topic: str) -> list[dict]:
        return [p for t, p in list(self.messages) if t == topic]

    def wait_for(self, predicate, timeout: float = 20.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate(self):
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self.done.set()
        self.thread.join(5)


def request(context: zmq.Context, endpoint: str, payload, timeout_ms: int = 3000) -> dict:
    """One REQ/REP exchange with the control socket (raw bytes allowed for malformed tests)."""
    sock = context.socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, timeout_ms)
    sock.connect(endpoint)
    try:
        sock.send(payload if isinstance(payload, bytes) else json.dumps(payload).encode())
        return json.loads(sock.recv())
    finally:
        sock.close()


class Keep(Plugin):
    """A plugin that keeps every cleaned payload it is handed (what the other plugins were given)."""

    name = "keep"

    def __init__(self) -> None:
        super().__init__()
        self.frames: list[dict] = []

    def handle(self, topic: str, payload: dict) -> None:
        if topic == TOPIC_CLEAN:
            self.frames.append(payload)


def short_session(folder: Path, frames: int = 120) -> Path:
    """The first ``frames`` of the bundled sample session (4 s by default; gaps from frame 16 on)
    as a raw capture in ``folder``: a take short enough to replay at its real rate in a test."""
    path = folder / "short_session.jsonl"
    lines = SAMPLE_SESSION.read_text(encoding="utf-8").splitlines(keepends=True)
    path.write_text("".join(lines[:frames]), encoding="utf-8")
    return path


def replay_to_plugins(plugins: list[Plugin], recording: Path, fast: bool = False) -> list[dict]:
    """Replay ``recording`` through a real daemon with the shipped default model, paced at its real
    rate as a live source is (``fast``: as fast as it goes), into ``plugins`` by the listener as
    ``mocapfilter listen --until-end`` runs them; returns the cleaned payloads they were handed,
    every frame the daemon published (asserted)."""
    keep = Keep()
    # paused: the replay starts at the start request, once the subscription has reached the daemon
    with Running(config_for(recording, fast=fast, daemon={"paused": True}),
                 load_model("default")) as daemon:
        with Subscriber(daemon.pub_endpoint, {TOPIC_STATUS} | topics_of([*plugins, keep], True)
                        ) as subscriber:
            deadline = time.monotonic() + 10
            while (got := subscriber.recv(0.1)) is None or got[0] != TOPIC_STATUS:
                assert time.monotonic() < deadline, "no heartbeat from the daemon"
            daemon.start()
            listen(subscriber, [*plugins, keep], daemon.info(), until_end=True)
            assert subscriber.lost == 0
        assert len(keep.frames) == daemon.stats.frames_out > 0
    assert [p["seq"] for p in keep.frames] == list(range(len(keep.frames)))
    return keep.frames
