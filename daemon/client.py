"""Subscribe to the daemon's angle stream: the few lines a plugin author or a third-party tool needs.

::

    from mocapfilter.daemon.client import Subscriber

    with Subscriber("tcp://127.0.0.1:5560", topics=("angles.clean",)) as sub:
        for topic, msg in sub:
            print(msg["seq"], msg["left"]["angle"], msg["right"]["angle"])

Messages are multipart ``[topic, JSON]`` (see :mod:`mocapfilter.daemon.protocol` and docs/protocol.md);
``topics`` are prefixes, as with any ZeroMQ SUB socket (``""`` is everything). ZeroMQ drops messages
for a subscriber that falls behind by more than its high-water mark (its own ``rcvhwm`` here, the
daemon's ``sndhwm`` live), so :attr:`Subscriber.lost` counts the sequence numbers missing on
``angles.clean``, whose ``seq`` is contiguous, and :attr:`Subscriber.lost_messages` the messages
missing per topic (gaps in ``topic_seq``); a new ``session`` is a restarted daemon
(:attr:`Subscriber.restarts`), not loss. Beyond loopback the daemon can require CurveZMQ: pass
``curve=load_curve_keys("server.key", "me.key_secret")``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq
import zmq.auth

from mocapfilter.daemon.protocol import TOPIC_CLEAN, decode

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5560"
DEFAULT_RCVHWM = 1000  # about 30 s of both angle topics: a slow plugin loses frames, not memory

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CurveKeys:
    """CurveZMQ keys of a client (z85 bytes): the daemon's public key and our own key pair."""

    server_public: bytes
    client_public: bytes
    client_secret: bytes

    def apply(self, socket: zmq.Socket) -> None:
        """Make ``socket`` a CurveZMQ client of the daemon with these keys."""
        socket.curve_serverkey = self.server_public
        socket.curve_publickey = self.client_public
        socket.curve_secretkey = self.client_secret


def load_curve_keys(server_public_file: str | Path, client_secret_file: str | Path) -> CurveKeys:
    """Keys from the files ``zmq.auth.create_certificates`` writes (``NAME.key`` / ``.key_secret``).

    The server file may be either of the daemon's files (only its public key is read); the client
    file must be the ``.key_secret`` one, and the daemon must list our ``.key`` in its
    authorized_keys folder.
    """
    server_public, _ = zmq.auth.load_certificate(str(server_public_file))
    client_public, client_secret = zmq.auth.load_certificate(str(client_secret_file))
    if client_secret is None:
        raise ValueError(f"{client_secret_file} holds no secret key (use the .key_secret file)")
    return CurveKeys(server_public, client_public, client_secret)


class Subscriber:
    """A SUB socket connected to the daemon, decoding messages and counting lost frames.

    Connecting never fails even when the daemon is not running: ZeroMQ reconnects in the background
    and messages start to arrive when it is up. Messages published before the subscription reached
    the daemon are not seen (the usual PUB/SUB "slow joiner"), which does not count as loss.
    """

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, topics: Iterable[str] = (TOPIC_CLEAN,),
                 curve: CurveKeys | None = None, rcvhwm: int = DEFAULT_RCVHWM,
                 context: zmq.Context | None = None) -> None:
        self.endpoint = endpoint
        self.curve = curve is not None
        self.topics = tuple(topics)
        self.lost = 0  # seq numbers missing on angles.clean since we joined
        self.lost_messages: dict[str, int] = {}  # topic -> topic_seq numbers missing on it
        self.received = 0  # messages returned by recv
        self.invalid = 0  # messages skipped because they were not protocol messages
        self.session: str | None = None  # the daemon's session id, once a message said it
        self.restarts = 0  # times the session id changed (the daemon restarted)
        self.last_seq: dict[str, int] = {}  # topic -> last seq seen on it
        self.last_topic_seq: dict[str, int] = {}  # topic -> last topic_seq seen on it
        self._socket = (context or zmq.Context.instance()).socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.RCVHWM, rcvhwm)
        if curve is not None:
            curve.apply(self._socket)
        for topic in self.topics:
            self._socket.setsockopt(zmq.SUBSCRIBE, topic.encode("ascii"))
        self._socket.connect(endpoint)

    def recv(self, timeout_s: float | None = None) -> tuple[str, dict[str, Any]] | None:
        """The next ``(topic, payload)``, or None after ``timeout_s`` seconds (None: wait forever).

        A message that does not decode is logged, counted in :attr:`invalid` and skipped, so one bad
        publisher cannot stop a plugin.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self._socket.poll(None if wait is None else int(wait * 1000)):
                return None
            frames = self._socket.recv_multipart()
            try:
                topic, payload = decode(frames)
            except (ValueError, UnicodeDecodeError) as exc:
                self.invalid += 1
                log.warning("skipped a message that is not a mocapfilter message: %s", exc)
                continue
            self._track(topic, payload)
            self.received += 1
            return topic, payload

    def _track(self, topic: str, payload: dict[str, Any]) -> None:
        session = payload.get("session")
        if isinstance(session, str) and session != self.session:
            if self.session is not None:  # a restarted daemon: counting starts afresh
                self.restarts += 1
                log.warning("the daemon restarted (session %s -> %s)", self.session, session)
                self.last_seq.clear()
                self.last_topic_seq.clear()
            self.session = session
        k = payload.get("topic_seq")
        if isinstance(k, int):
            last = self.last_topic_seq.get(topic)
            if last is not None and k > last + 1:
                self.lost_messages[topic] = self.lost_messages.get(topic, 0) + k - last - 1
            self.last_topic_seq[topic] = k
        seq = payload.get("seq")
        if not isinstance(seq, int):
            return
        last = self.last_seq.get(topic)
        # A seq that goes back is a restarted daemon: start counting afresh, it is not loss.
        if topic == TOPIC_CLEAN and last is not None and seq > last + 1:
            self.lost += seq - last - 1
        self.last_seq[topic] = seq

    def __iter__(self) -> Iterator[tuple[str, dict[str, Any]]]:
        """Messages until :meth:`close` (or Ctrl-C); polls in short steps so Ctrl-C is prompt."""
        while not self._socket.closed:
            message = self.recv(0.5)
            if message is not None:
                yield message

    def close(self) -> None:
        self._socket.close(linger=0)

    def __enter__(self) -> Subscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
