"""Test helpers for the daemon: a configured daemon in a thread, and a plain SUB collector."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import zmq

from mocapfilter.daemon.config import defaults
from mocapfilter.daemon.protocol import decode
from mocapfilter.daemon.runner import source_factory
from mocapfilter.daemon.service import Daemon
from mocapfilter.models.inference import CleaningModel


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
