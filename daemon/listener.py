"""``mocapfilter listen`` and ``mocapfilter demo``: run plugins on the daemon's stream."""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path
from typing import Any

import zmq

from mocapfilter.daemon.client import Subscriber
from mocapfilter.daemon.config import defaults
from mocapfilter.daemon.plugins import Plugin, load_plugin, parse_options
from mocapfilter.daemon.protocol import TOPIC_EVENT
from mocapfilter.daemon.service import Daemon
from mocapfilter.models.inference import load_model
from mocapfilter.replay.source import ReplaySource

log = logging.getLogger(__name__)
END_EVENTS = ("source.ended", "source.failed")


def build_plugins(specs: list[list[str]]) -> list[Plugin]:
    """``[["csv", "path=out.csv"], ["print"]]`` -> started-to-be plugin instances."""
    return [load_plugin(spec[0], **parse_options(spec[1:])) for spec in specs]


def daemon_info(control: str, timeout_ms: int = 1000, context: zmq.Context | None = None
                ) -> dict[str, Any]:
    """The daemon's ``info`` reply, or {} when it does not answer in time."""
    sock = (context or zmq.Context.instance()).socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RCVTIMEO, timeout_ms)
    sock.setsockopt(zmq.SNDTIMEO, timeout_ms)
    try:
        sock.connect(control)
        sock.send(b'{"cmd": "info"}')
        reply = json.loads(sock.recv())
        return reply if reply.get("ok") else {}
    except (zmq.ZMQError, ValueError):
        return {}
    finally:
        sock.close()


def listen(subscriber: Subscriber, plugins: list[Plugin], info: dict[str, Any],
           until_end: bool = False, seconds: float | None = None,
           stop: threading.Event | None = None) -> int:
    """Feed every message to every plugin until the stream ends, time is up or ``stop`` is set.

    Returns the number of messages handled. Plugins are always closed (their files written).
    """
    for plugin in plugins:
        plugin.start(info)
    handled = 0
    deadline = None if seconds is None else time.monotonic() + seconds
    try:
        while stop is None or not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            message = subscriber.recv(0.2)
            if message is None:
                continue
            topic, payload = message
            for plugin in plugins:
                plugin.handle(topic, payload)
            handled += 1
            if until_end and topic == TOPIC_EVENT and payload.get("event") in END_EVENTS:
                break
    except KeyboardInterrupt:
        pass
    finally:
        for plugin in plugins:
            plugin.close()
    return handled


def topics_of(plugins: list[Plugin], until_end: bool) -> set[str]:
    wanted = {t for p in plugins for t in p.topics}
    return wanted | {TOPIC_EVENT} if until_end else wanted


def demo(plot: Path, fast: bool = False, model: str = "default") -> int:
    """The embedded default: replay the bundled sample session through a real daemon on loopback
    and show the cleaned stream to a subscriber (a live table, and a plot at the end)."""
    config = defaults()
    config["network"].update(pub="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*")
    config["daemon"]["wait_for_subscribers"] = 1  # the replay starts when our subscriber is in
    daemon = Daemon(config, load_model(model), lambda: ReplaySource(fast=fast))
    thread = threading.Thread(target=daemon.run, name="mocapfilter-daemon", daemon=True)
    thread.start()
    daemon.ready.wait(10)
    plugins = build_plugins([["print"], ["plot", f"path={plot}"]])
    subscriber = Subscriber(daemon.pub_endpoint, topics_of(plugins, until_end=True))
    try:
        listen(subscriber, plugins, daemon.info(), until_end=True)
    finally:
        subscriber.close()
        daemon.request_stop()
        thread.join(10)
    print(f"\nreplayed the bundled sample session ({daemon.stats.frames_in} frames) through the "
          f"daemon on {daemon.pub_endpoint}; {subscriber.lost} frames lost; plot: {plot}")
    return 0
