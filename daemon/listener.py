"""``mocapfilter listen`` and ``mocapfilter demo``: run plugins on the daemon's stream."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq

from mocapfilter.daemon.client import CurveKeys, Subscriber
from mocapfilter.daemon.config import defaults
from mocapfilter.daemon.plugins import Plugin, load_plugin, parse_options
from mocapfilter.daemon.protocol import TOPIC_EVENT, TOPIC_STATUS
from mocapfilter.daemon.service import Daemon
from mocapfilter.models.inference import load_model
from mocapfilter.replay.source import ReplaySource

log = logging.getLogger(__name__)
END_EVENTS = ("source.ended", "source.failed", "source.stopped")
SILENCE_WARN_S = 3.0  # nothing received for this long: say what is likely wrong
QUIET_MIN_S, QUIET_HEARTBEATS = 3.0, 5  # --until-end: the daemon is gone after this silence


def build_plugins(specs: list[list[str]]) -> list[Plugin]:
    """``[["csv", "path=out.csv"], ["print"]]`` -> started-to-be plugin instances."""
    return [load_plugin(spec[0], **parse_options(spec[1:])) for spec in specs]


def daemon_info(control: str, timeout_ms: int = 1000, context: zmq.Context | None = None,
                curve: CurveKeys | None = None) -> dict[str, Any]:
    """The daemon's ``info`` reply, or {} when it does not answer in time."""
    sock = (context or zmq.Context.instance()).socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    if curve is not None:
        curve.apply(sock)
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


@dataclass
class Listened:
    """How a listen ended: ``reason`` is ``source.ended``, ``source.failed`` (``detail``: why),
    ``source.stopped`` (the daemon was stopped first), ``silent`` (the heartbeat stopped),
    ``time`` (``seconds`` passed), ``stopped`` or ``interrupted``; ``handled`` messages went to
    the plugins."""

    handled: int = 0
    reason: str = "stopped"
    detail: str = ""


def quiet_limit(info: dict[str, Any]) -> float:
    """Seconds without any message after which ``--until-end`` takes the daemon for gone."""
    return max(QUIET_MIN_S, QUIET_HEARTBEATS * float(info.get("heartbeat_s") or 1.0))


def listen(subscriber: Subscriber, plugins: list[Plugin], info: dict[str, Any],
           until_end: bool = False, seconds: float | None = None,
           stop: threading.Event | None = None,
           say: Callable[[str], None] = log.warning) -> Listened:
    """Feed every message to the plugins that take its topic until the stream ends, time is up,
    the daemon falls silent (``until_end``), or ``stop`` is set. ``say`` gets a line when nothing
    has come for :data:`SILENCE_WARN_S`, naming the likely causes.

    Plugins are always closed (their files written).
    """
    for plugin in plugins:
        plugin.start(info)
    result = Listened()
    start = time.monotonic()
    deadline = None if seconds is None else start + seconds
    quiet = quiet_limit(info)
    last: float | None = None  # when the last message came
    warned = False
    try:
        while stop is None or not stop.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                result.reason = "time"
                break
            if until_end and last is not None and now - last >= quiet:
                result.reason = "silent"
                result.detail = f"nothing for {quiet:g} s"
                break
            if last is None and not warned and now - start >= SILENCE_WARN_S:
                warned = True
                say(silence_hint(subscriber, now - start))
            message = subscriber.recv(0.2)
            if message is None:
                continue
            last = time.monotonic()
            topic, payload = message
            if topic == TOPIC_STATUS:  # the heartbeat says how often it comes
                quiet = quiet_limit(payload)
            for plugin in plugins:
                if topic.startswith(plugin.topics):
                    plugin.handle(topic, payload)
            result.handled += 1
            if until_end and topic == TOPIC_EVENT and payload.get("event") in END_EVENTS:
                result.reason, result.detail = payload["event"], str(payload.get("detail", ""))
                break
    except KeyboardInterrupt:
        result.reason = "interrupted"
    finally:
        for plugin in plugins:
            plugin.close()
    return result


def silence_hint(subscriber: Subscriber, waited: float) -> str:
    curve = (" With CurveZMQ: --server-key must be the daemon's public key file, and the public "
             "half of --client-key must be in the daemon's [network].authorized_keys folder."
             if subscriber.curve else
             " If the daemon runs with [network].curve = true, pass --server-key and --client-key.")
    return (f"nothing received from {subscriber.endpoint} for {waited:.0f} s: is a daemon "
            f"running there (mocapfilter replay / run, [network].pub or --pub)? A replay that "
            f"has ended publishes nothing.{curve}")


def topics_of(plugins: list[Plugin], until_end: bool) -> set[str]:
    """What to subscribe to: the plugins' topics, and with ``until_end`` the events (the end)
    and the heartbeat (a daemon that went away)."""
    wanted = {t for p in plugins for t in p.topics}
    return wanted | {TOPIC_EVENT, TOPIC_STATUS} if until_end else wanted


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
