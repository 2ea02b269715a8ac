"""``foxglove``: a live view of the stream in Foxglove, through the Foxglove SDK's WebSocket server.

Open Foxglove, "Open connection", ``ws://HOST:PORT`` (default ``ws://127.0.0.1:8765``). Per
``angles.clean`` frame it publishes:

- ``/elbows/clean``, schema ``foxglove.JointStates``: joints ``left_elbow`` and ``right_elbow``,
  the cleaned flexion in radians (the schema's unit);
- ``/elbows/raw``, ``foxglove.JointStates``: the raw angles of the frame; a missing one is left out;
- ``/angles/clean``, JSON with the JSON schema ``mocapfilter.CleanAngles``: the ``angles.clean``
  payload as the daemon sends it (degrees, ``raw`` null where missing, ``filled``, ``seq``,
  ``latency``): plot ``/angles/clean.left.raw`` against ``/angles/clean.left.angle``.

Every message is stamped (its ``timestamp`` and its log time) with the frame's capture time on the
wall clock (:class:`~mocapfilter.daemon.plugins.clock.CaptureClock`), so raw and cleaned plot on
one time axis at the source's own spacing. The daemon publishes angles only, so there is no camera
image here: ``mocapfilter view SESSION.mcap`` (daemon/view.py) serves an RGB-D session's colour
images with the arms' keypoints drawn, beside these same angle topics.

Options: ``host`` (default 127.0.0.1), ``port`` (default 8765; 0 = any free port, logged). Needs
``pip install 'mocapfilter[foxglove]'`` (foxglove-sdk).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

from mocapfilter.daemon.plugins.base import Plugin, PluginError, int_option
from mocapfilter.daemon.plugins.clock import CaptureClock
from mocapfilter.daemon.protocol import SIDES, TOPIC_CLEAN

log = logging.getLogger(__name__)

TOPIC_JOINTS_CLEAN = "/elbows/clean"
TOPIC_JOINTS_RAW = "/elbows/raw"
TOPIC_ANGLES_CLEAN = "/angles/clean"
_SIDE = {"type": "object", "properties": {"angle": {"type": ["number", "null"]},
                                          "raw": {"type": ["number", "null"]},
                                          "filled": {"type": "boolean"}}}
ANGLES_SCHEMA = {
    "type": "object", "title": "mocapfilter.CleanAngles",
    "properties": {"seq": {"type": "integer"}, "capture_time": {"type": "number"},
                   "publish_time": {"type": "number"}, "latency": {"type": "number"},
                   "left": _SIDE, "right": _SIDE},
}
# The server keeps what a client has not taken yet; at the end the last 20 frames come in one
# burst, and stopping the server drops what is still queued: give it this long first.
CLOSE_LINGER_S = 1.0


def joint_positions(payload: dict[str, Any], key: str) -> list[tuple[str, float]]:
    """``[("left_elbow", radians), ...]`` of the payload's ``angle`` or ``raw`` values; a missing
    value is left out."""
    return [(f"{side}_elbow", math.radians(float(payload[side][key]))) for side in SIDES
            if payload[side][key] is not None]


class FoxglovePlugin(Plugin):
    name = "foxglove"

    def __init__(self, host: str = "127.0.0.1", port: Any = 8765, **options: Any) -> None:
        super().__init__(**options)
        try:
            import foxglove
            from foxglove.channels import JointStatesChannel
            from foxglove.messages import JointState, JointStates, Timestamp
        except ImportError:
            raise PluginError("the foxglove plugin needs the Foxglove SDK: "
                              "pip install 'mocapfilter[foxglove]'") from None
        port = int_option("port", port, minimum=0)
        if port > 65535:
            raise PluginError(f"option port={port} must be at most 65535")
        self._messages = (JointState, JointStates, Timestamp)
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="mocapfilter", host=host, port=port,
                                                context=self.context)
        except RuntimeError as exc:  # e.g. the port is taken
            raise PluginError(f"foxglove plugin: cannot serve on {host}:{port}: {exc}") from None
        self.port = self.server.port
        log.info("foxglove plugin: open ws://%s:%d in Foxglove", host, self.port)
        self.clean = JointStatesChannel(TOPIC_JOINTS_CLEAN, context=self.context)
        self.raw = JointStatesChannel(TOPIC_JOINTS_RAW, context=self.context)
        self.angles = foxglove.Channel(TOPIC_ANGLES_CLEAN, schema=ANGLES_SCHEMA,
                                       message_encoding="json", context=self.context)
        self.clock = CaptureClock()
        self.sent = 0  # frames published

    def _joints(self, payload: dict[str, Any], key: str, stamp: Any) -> Any:
        joint, joints, _ = self._messages
        return joints(timestamp=stamp, joints=[joint(name=name, position=position)
                                               for name, position in joint_positions(payload, key)])

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic != TOPIC_CLEAN:
            return
        ns = self.clock.stamp_ns(payload)
        stamp = self._messages[2](sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
        self.clean.log(self._joints(payload, "angle", stamp), log_time=ns)
        self.raw.log(self._joints(payload, "raw", stamp), log_time=ns)
        self.angles.log({k: v for k, v in payload.items() if k != "schema"}, log_time=ns)
        self.sent += 1

    def close(self) -> None:
        if self.clean.has_sinks():
            time.sleep(CLOSE_LINGER_S)
        self.server.stop()
