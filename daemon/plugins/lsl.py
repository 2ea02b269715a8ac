"""``lsl``: the raw and cleaned elbows as a Lab Streaming Layer stream, for LabRecorder and XDF.

One sample per ``angles.clean`` frame, six float32 channels (see :data:`CHANNELS`): the cleaned
flexion of each elbow, what came in for that grid frame (NaN where it was missing), and 1.0 where the
cleaner filled a missing sample. Nominal rate 30 Hz, content type ``MoCap``, channel labels, types
and units in the stream's ``desc`` as XDF describes them, so a LabRecorder recording says what each
column is.

Time stamps are the frames' capture times on the LSL clock (``pylsl.local_clock``): the first frame
fixes the offset from the source's clock (its arrival at the daemon, ``publish_time - latency``,
moved from the wall clock to the LSL clock), after which every stamp is ``capture_time + offset``, so
the 30-fps spacing of the source is kept exactly and the cleaning latency does not shift the samples
against the other streams of a recording. A capture time that goes back (a restarted source) fixes
the offset afresh.

Options: ``stream`` (the stream's name, default ``mocapfilter``), ``source_id`` (default
``mocapfilter``: LabRecorder picks a restarted stream up again by it). Needs pylsl, which brings
liblsl: ``pip install 'mocapfilter[lsl]'``. liblsl's discovery reaches the local network as LSL
always does; its ``lsl_api.cfg`` (the ``LSLAPICFG`` variable names one) limits it.
"""

from __future__ import annotations

import math
import time
from importlib.metadata import version
from typing import Any

from mocapfilter.daemon.plugins.base import Plugin, PluginError
from mocapfilter.daemon.protocol import SIDES, TOPIC_CLEAN
from mocapfilter.skeleton.resample import PIPELINE_FPS

# (label, type, unit) per channel, in sample order.
CHANNELS = (
    ("left_elbow", "JointAngle", "degrees"),
    ("right_elbow", "JointAngle", "degrees"),
    ("left_elbow_raw", "JointAngle", "degrees"),
    ("right_elbow_raw", "JointAngle", "degrees"),
    ("left_elbow_filled", "Flag", "boolean"),
    ("right_elbow_filled", "Flag", "boolean"),
)
CONTENT_TYPE = "MoCap"
# liblsl drops what its sending threads have not sent yet when an outlet closes, and the stream's
# last 20 frames arrive in one burst at its end: give them this long to go out to the inlets.
CLOSE_LINGER_S = 1.0


def _deg(value: Any) -> float:
    return math.nan if value is None else float(value)


def sample(payload: dict[str, Any]) -> list[float]:
    """The six channel values of one ``angles.clean`` payload, in :data:`CHANNELS` order."""
    return ([_deg(payload[side]["angle"]) for side in SIDES]
            + [_deg(payload[side]["raw"]) for side in SIDES]
            + [float(bool(payload[side]["filled"])) for side in SIDES])


def lsl_offset(payload: dict[str, Any], wall_now: float, lsl_now: float) -> float:
    """LSL time minus capture time for this frame: its arrival at the daemon (wall clock,
    ``publish_time - latency``) moved to the LSL clock, less its capture time."""
    arrival_wall = float(payload["publish_time"]) - float(payload.get("latency") or 0.0)
    return lsl_now - (wall_now - arrival_wall) - float(payload["capture_time"])


class LslPlugin(Plugin):
    name = "lsl"

    def __init__(self, stream: str = "mocapfilter", source_id: str = "mocapfilter",
                 **options: Any) -> None:
        super().__init__(**options)
        try:
            import pylsl
        except ImportError:
            raise PluginError("the lsl plugin needs pylsl, which brings liblsl: "
                              "pip install 'mocapfilter[lsl]'") from None
        except RuntimeError as exc:  # pylsl is there but finds no liblsl for this platform
            raise PluginError(f"the lsl plugin cannot load liblsl: {exc}") from None
        if not stream:
            raise PluginError("option stream= must not be empty (LabRecorder lists streams by it)")
        self._clock = pylsl.local_clock
        info = pylsl.StreamInfo(stream, CONTENT_TYPE, len(CHANNELS), PIPELINE_FPS,
                                pylsl.cf_float32, source_id)
        desc = info.desc()
        desc.append_child_value("manufacturer", "mocapfilter")
        desc.append_child_value("version", version("mocapfilter"))
        desc.append_child_value("angle", "elbow flexion in degrees, 0 = straight arm")
        channels = desc.append_child("channels")
        for label, kind, unit in CHANNELS:
            channel = channels.append_child("channel")
            channel.append_child_value("label", label)
            channel.append_child_value("type", kind)
            channel.append_child_value("unit", unit)
        self.outlet = pylsl.StreamOutlet(info)
        self.pushed = 0
        self._offset: float | None = None
        self._last_capture = -math.inf

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic != TOPIC_CLEAN:
            return
        capture = float(payload["capture_time"])
        if self._offset is None or capture < self._last_capture:
            self._offset = lsl_offset(payload, time.time(), self._clock())
        self._last_capture = capture
        self.outlet.push_sample(sample(payload), capture + self._offset)
        self.pushed += 1

    def close(self) -> None:
        if self.outlet.have_consumers():
            time.sleep(CLOSE_LINGER_S)
        self.outlet = None  # pylsl closes the outlet when it is dropped; inlets see the stream end
