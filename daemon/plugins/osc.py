"""``osc``: the cleaned elbows as Open Sound Control messages over UDP, for DCC tools and engines.

Per ``angles.clean`` frame, with the default ``prefix=/mocap`` (all angles in degrees, 0 = straight):

=============================  =======  =====================================================
address                        type     value
=============================  =======  =====================================================
``/mocap/elbow/left``          float    cleaned left elbow flexion
``/mocap/elbow/right``         float    cleaned right elbow flexion
``/mocap/elbow/left/raw``      float    raw left angle; not sent when the raw sample is missing
``/mocap/elbow/right/raw``     float    raw right angle; idem
``/mocap/elbow/left/filled``   int      1 when the cleaner filled a missing sample, else 0
``/mocap/elbow/right/filled``  int      idem
``/mocap/seq``                 int      the frame's seq (contiguous; a jump = lost frames)
=============================  =======  =====================================================

Options: ``host`` (default 127.0.0.1), ``port`` (default 9000), ``prefix`` (default /mocap).
A receiver that is not listening yet loses messages silently (UDP), it never stops the listener.
"""

from __future__ import annotations

import logging
from typing import Any

from mocapfilter.daemon.plugins.base import Plugin, PluginError, int_option
from mocapfilter.daemon.protocol import SIDES, TOPIC_CLEAN

log = logging.getLogger(__name__)


class OscPlugin(Plugin):
    name = "osc"

    def __init__(self, host: str = "127.0.0.1", port: Any = 9000, prefix: str = "/mocap",
                 **options: Any) -> None:
        super().__init__(**options)
        try:
            from pythonosc.udp_client import SimpleUDPClient
        except ImportError:
            raise PluginError("the osc plugin needs python-osc (pip install python-osc)") from None
        port = int_option("port", port, minimum=1)
        if port > 65535:
            raise PluginError(f"option port={port} must be at most 65535")
        if not prefix.startswith("/"):
            raise PluginError(f"option prefix={prefix!r} must start with '/' (an OSC address)")
        self.host, self.port, self.prefix = host, port, prefix.rstrip("/")
        self.client = SimpleUDPClient(host, port)
        self.sent = 0
        self._warned = False

    def _send(self, address: str, value: float | int) -> None:
        try:
            self.client.send_message(f"{self.prefix}{address}", value)
            self.sent += 1
        except OSError as exc:  # e.g. no route to the host: keep streaming, say it once
            if not self._warned:
                log.warning("osc plugin: cannot send to %s:%d: %s", self.host, self.port, exc)
                self._warned = True

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic != TOPIC_CLEAN:
            return
        for side in SIDES:
            values = payload[side]
            if values["angle"] is not None:
                self._send(f"/elbow/{side}", float(values["angle"]))
            if values["raw"] is not None:
                self._send(f"/elbow/{side}/raw", float(values["raw"]))
            self._send(f"/elbow/{side}/filled", int(bool(values["filled"])))
        self._send("/seq", int(payload["seq"]))

    def close(self) -> None:
        close = getattr(self.client, "close", None)  # python-osc >= 1.9 has it
        if close is not None:
            close()
