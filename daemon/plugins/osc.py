"""``osc``: the cleaned elbows as Open Sound Control messages over UDP, for DCC tools and engines.

Per ``angles.clean`` frame, with the default ``prefix=/mocap`` (all angles in degrees, 0 = straight):

=============================  =======  =====================================================
address                        type     value
=============================  =======  =====================================================
``/mocap/elbow/left``          float    cleaned left elbow flexion
``/mocap/elbow/right``         float    cleaned right elbow flexion
``/mocap/elbow/left/raw``      float    raw left angle; not sent when the raw sample is missing
``/mocap/elbow/right/raw``     float    raw right angle; idem
``/mocap/elbow/left/filled``   int      1 when the cleaner made the value up (a missing sample,
                                        or a seen one rejected as a spike), else 0
``/mocap/elbow/right/filled``  int      idem
``/mocap/seq``                 int      the frame's seq (contiguous; a jump = lost frames)
=============================  =======  =====================================================

Options: ``host`` (default 127.0.0.1), ``port`` (default 9000), ``prefix`` (default /mocap),
``bundle`` (default 0). With ``bundle=1`` a frame's messages travel as one OSC bundle (one UDP
packet instead of up to seven, so a receiver never sees half a frame) whose time tag is the frame's
arrival at the daemon on the daemon's wall clock (``publish_time - latency``): the same instant for
every address of the frame, comparable across frames and with other streams on an NTP-synced clock.
It lies in the past by the cleaning latency, so receivers dispatch the bundle at once.
A receiver that is not listening yet loses messages silently (UDP), it never stops the listener.
"""

from __future__ import annotations

import logging
from typing import Any

from pythonosc.osc_bundle_builder import OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import SimpleUDPClient

from mocapfilter.daemon.plugins.base import Plugin, PluginError, int_option
from mocapfilter.daemon.plugins.clock import arrival_time
from mocapfilter.daemon.protocol import SIDES, TOPIC_CLEAN

log = logging.getLogger(__name__)


def frame_messages(payload: dict[str, Any]) -> list[tuple[str, float | int]]:
    """The documented (address without prefix, value) pairs of one ``angles.clean`` payload."""
    out: list[tuple[str, float | int]] = []
    for side in SIDES:
        values = payload[side]
        if values["angle"] is not None:
            out.append((f"/elbow/{side}", float(values["angle"])))
        if values["raw"] is not None:
            out.append((f"/elbow/{side}/raw", float(values["raw"])))
        out.append((f"/elbow/{side}/filled", int(bool(values["filled"]))))
    out.append(("/seq", int(payload["seq"])))
    return out


class OscPlugin(Plugin):
    name = "osc"

    def __init__(self, host: str = "127.0.0.1", port: Any = 9000, prefix: str = "/mocap",
                 bundle: Any = "0", **options: Any) -> None:
        super().__init__(**options)
        port = int_option("port", port, minimum=1)
        if port > 65535:
            raise PluginError(f"option port={port} must be at most 65535")
        if not prefix.startswith("/"):
            raise PluginError(f"option prefix={prefix!r} must start with '/' (an OSC address)")
        if str(bundle) not in ("0", "1"):
            raise PluginError(f"option bundle={bundle!r} must be 0 or 1")
        self.host, self.port, self.prefix = host, port, prefix.rstrip("/")
        self.bundle = str(bundle) == "1"
        self.client = SimpleUDPClient(host, port)
        self.sent = 0  # OSC messages sent (inside bundles or not)
        self._warned = False

    def _send(self, frame: list[tuple[str, float | int]], timetag: float) -> None:
        try:
            if self.bundle:
                builder = OscBundleBuilder(timetag)
                for address, value in frame:
                    message = OscMessageBuilder(f"{self.prefix}{address}")
                    message.add_arg(value)
                    builder.add_content(message.build())
                self.client.send(builder.build())
                self.sent += len(frame)
            else:
                for address, value in frame:
                    self.client.send_message(f"{self.prefix}{address}", value)
                    self.sent += 1
        except OSError as exc:  # e.g. no route to the host: keep streaming, say it once
            if not self._warned:
                log.warning("osc plugin: cannot send to %s:%d: %s", self.host, self.port, exc)
                self._warned = True

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic == TOPIC_CLEAN:
            self._send(frame_messages(payload), arrival_time(payload))

    def close(self) -> None:
        close = getattr(self.client, "close", None)  # python-osc >= 1.9 has it
        if close is not None:
            close()
