"""The data socket's delivery rules: lossless to subscribers that keep up in a replay, never
blocked by a slow one live, and every message some subscriber did not get counted.

The socket is an XPUB with ``XPUB_NODROP``: where a subscriber's queue is at its high-water mark
ZeroMQ refuses the message (``EAGAIN``) instead of silently dropping it for that subscriber.
What the daemon does then depends on the source:

- a replay waits: the message and every later one go to a backlog that the daemon's loop sends as
  the subscriber catches up, and the loop takes no new frames meanwhile (the source thread then
  waits on its full queue), so a fast replay goes as fast as its slowest subscriber reads. When
  nothing has gone out for ``stall_s``, a subscriber is stuck: that message goes out lossy (as
  below), which drops it for the stuck subscriber, and ZeroMQ then skips that subscriber until it
  reads again, so the replay goes on, lossless for the others (:attr:`Outlet.stalls` counts it).
- live (the camera): the message goes out at once with ``NODROP`` switched off for that one send,
  so every subscriber with room gets it and the full ones lose it; :attr:`Outlet.dropped` counts
  it.

The outlet also keeps the topic prefixes subscribed to (an XPUB passes each prefix's first
subscription and its last cancel), so the daemon builds a topic's messages only while some
subscriber takes them (:meth:`Outlet.wanted`): ZeroMQ would drop the others at this socket anyway.
Their ``topic_seq`` numbers still count (a subscriber that joins sees contiguous numbers from its
first message).

``dropped`` never resets, and it is a lower bound: once ZeroMQ has dropped a message for a full
subscriber it skips that subscriber, without telling anyone, until the subscriber has read half
its queue. libzmq exposes no per-subscriber count; each subscriber sees its own loss exactly, as
gaps in ``topic_seq`` (docs/protocol.md).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zmq

_NOBLOCK = int(zmq.NOBLOCK)
_MORE_NOBLOCK = int(zmq.SNDMORE | zmq.NOBLOCK)
# ZMQ_MAXMSGSIZE of the data socket: what a subscriber may send it. A subscription is a message
# (1 + the topic prefix), and so are CurveZMQ's handshake commands (INITIATE: ~300 bytes;
# 256 here broke Curve). libzmq walks a subscription recursively: 10 MB ones crash it.
MAX_SUBSCRIPTION_BYTES = 512
SUBSCRIBE_SETTLE_S = 0.1  # after a subscriber's handshake, time for its subscriptions to arrive
MAX_PREFIXES = 256  # distinct subscribed prefixes the outlet keeps; beyond (a hostile client),
# every topic counts as wanted, so a flood of subscriptions cannot slow each message's check


class Outlet:
    """Sends ``[topic, payload]`` messages on an XPUB socket under the rules above."""

    def __init__(self, sock: zmq.Socket, stall_s: float) -> None:
        self.sock = sock
        sock.setsockopt(zmq.XPUB_NODROP, 1)
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_SUBSCRIPTION_BYTES)
        # The socket's send without pyzmq's Python wrapper (which only adds the DRAFT
        # routing_id/group arguments, then calls this): 1.1 instead of 2.2-3.4 us a message part.
        self._send: Callable[[bytes, int], Any] = super(zmq.Socket, sock).send
        self.stall_s = stall_s
        self.wait = True  # a replay: wait for a subscriber at its high-water mark
        self.stalls = 0  # times a stuck subscriber held the replay up for stall_s
        self.dropped = 0  # messages ZeroMQ refused for a full subscriber (a lower bound of loss)
        self.backlog: deque[tuple[bytes, bytes]] = deque()
        self._progress = 0.0  # monotonic time of the backlog's last progress
        self.subscribed: dict[bytes, int] = {}  # topic prefix -> subscriptions less cancels

    def wanted(self, head: bytes) -> bool:
        """Whether some subscriber takes messages of the topic ``head`` (True, to be safe, while
        more than MAX_PREFIXES prefixes are subscribed)."""
        if len(self.subscribed) > MAX_PREFIXES:
            return True
        return any(head.startswith(prefix) for prefix in self.subscribed)

    def post(self, head: bytes, body: bytes) -> None:
        """Send one message now, or queue it behind the backlog (see the module's rules)."""
        if self.backlog:
            self.backlog.append((head, body))
            return
        try:
            self._send(head, _MORE_NOBLOCK)
        except zmq.Again:
            if self.wait:
                self.backlog.append((head, body))
                self._progress = time.monotonic()
            else:
                self._lossy(head, body)
            return
        self._second(body)

    def post_all(self, head: bytes, bodies: list[bytes]) -> None:
        """:meth:`post` for many messages of one topic (a fast replay's block): the same sends,
        the common case in one loop."""
        send = self._send
        for i, body in enumerate(bodies):
            if self.backlog:
                self.backlog.extend((head, b) for b in bodies[i:])
                return
            try:
                send(head, _MORE_NOBLOCK)
            except zmq.Again:
                self.post(head, body)  # the rules for a refused message
                continue
            try:  # _second, inlined
                send(body, _NOBLOCK)
            except zmq.Again:
                self._lossy(None, body)

    def flush(self) -> bool:
        """Send what the backlog holds, as far as the subscribers take it; True when it is empty."""
        backlog = self.backlog
        while backlog:
            head, body = backlog[0]
            try:
                self._send(head, _MORE_NOBLOCK)
            except zmq.Again:
                if time.monotonic() - self._progress < self.stall_s:
                    return False
                self.stalls += 1  # stuck: cut it out (see the module's rules)
                self._lossy(head, body)
                self._progress = time.monotonic()
            else:
                self._second(body)
                self._progress = time.monotonic()
            backlog.popleft()
        return True

    def _second(self, body: bytes) -> None:
        """The payload after its topic went: ZeroMQ checks the high-water mark per whole message,
        so this is not refused; if it ever were, it goes lossy rather than split the message."""
        try:
            self._send(body, _NOBLOCK)
        except zmq.Again:
            self._lossy(None, body)

    def _lossy(self, head: bytes | None, body: bytes) -> None:
        """Send with NODROP off: subscribers with room get it, full ones lose it (counted)."""
        self.sock.setsockopt(zmq.XPUB_NODROP, 0)
        try:
            if head is not None:
                self._send(head, _MORE_NOBLOCK)
            self._send(body, _NOBLOCK)
        finally:
            self.sock.setsockopt(zmq.XPUB_NODROP, 1)
        self.dropped += 1

    def drain_subscriptions(self) -> None:
        """Read the subscription messages ZeroMQ queues for an XPUB (it has applied them
        already), so that they do not pile up, and keep the prefixes subscribed to."""
        recv, subscribed = self.sock.recv, self.subscribed
        while True:
            try:
                message = recv(_NOBLOCK)
            except zmq.Again:
                return
            kind, prefix = message[:1], message[1:]
            if kind == b"\x01":  # a subscription
                subscribed[prefix] = subscribed.get(prefix, 0) + 1
            elif kind == b"\x00" and prefix in subscribed:  # a cancel
                subscribed[prefix] -= 1
                if subscribed[prefix] <= 0:
                    del subscribed[prefix]


class StartGate:
    """When the source may start: at once; once ``subscribers`` subscribers have connected (their
    ZeroMQ handshake done, then :data:`SUBSCRIBE_SETTLE_S` for their subscriptions to arrive; one
    that leaves again still counts); or, ``paused``, at a ``start`` request (:meth:`open`)."""

    def __init__(self, sock: zmq.Socket, subscribers: int = 0, paused: bool = False) -> None:
        self.opened = threading.Event()  # the source thread waits on it
        self.wanted, self.paused = subscribers, paused
        self.connected = 0
        self._since: float | None = None  # when the wanted number had connected
        self._sock = sock
        self._monitor: zmq.Socket | None = None
        if paused:
            return
        if subscribers <= 0:
            self.opened.set()
            return
        self._monitor = sock.get_monitor_socket(zmq.EVENT_HANDSHAKE_SUCCEEDED)

    def poll(self) -> None:
        """Count the handshakes that happened since the last call; open when it is time."""
        if self._monitor is None:
            return
        if self.opened.is_set():  # opened from elsewhere (Daemon.start)
            self.close()
            return
        while True:
            try:
                self._monitor.recv_multipart(_NOBLOCK)  # one event per handshake
            except zmq.Again:
                break
            self.connected += 1
        if self.connected >= self.wanted and self._since is None:
            self._since = time.monotonic()
        if self._since is not None and time.monotonic() - self._since >= SUBSCRIBE_SETTLE_S:
            self.open()

    def open(self) -> None:
        self.opened.set()
        self.close()

    def close(self) -> None:
        if self._monitor is not None:
            self._sock.disable_monitor()
            self._monitor.close(linger=0)
            self._monitor = None
