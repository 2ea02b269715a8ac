"""``lsl``: the raw and cleaned elbows as a Lab Streaming Layer stream, for LabRecorder and XDF.

One sample per ``angles.clean`` frame, six float32 channels (see :data:`CHANNELS`): the cleaned
flexion of each elbow, what came in for that grid frame (NaN where it was missing), and 1.0 where the
cleaner made the value up (a missing sample, or a seen one rejected as a spike). Nominal rate 30 Hz,
content type ``MoCap``, channel labels, types and units in the stream's ``desc`` as XDF describes
them, so a LabRecorder recording says what each column is.

Time stamps are the frames' capture times on the LSL clock (``pylsl.local_clock``), as
:class:`~mocapfilter.daemon.plugins.clock.CaptureClock` maps them: the source's exact 30-fps
spacing, not shifted against the other streams of a recording by the cleaning latency.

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
from mocapfilter.daemon.plugins.clock import CaptureClock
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
        self.clock = CaptureClock(pylsl.local_clock)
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

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic == TOPIC_CLEAN:
            self.outlet.push_sample(sample(payload), self.clock.stamp(payload))
            self.pushed += 1

    def close(self) -> None:
        if self.outlet.have_consumers():
            time.sleep(CLOSE_LINGER_S)
        self.outlet = None  # pylsl closes the outlet when it is dropped; inlets see the stream end
