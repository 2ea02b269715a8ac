"""Capture times on another clock, for plugins whose receivers stamp samples (LSL, Foxglove).

A frame's ``capture_time`` is on the source's clock (a camera's, a recording's). The first frame
fixes the offset to the target clock from its arrival at the daemon (``publish_time - latency``, on
the daemon's wall clock, moved to the target clock by how far the two differ now); every frame is
then stamped ``capture_time + offset``, so the source's spacing is kept exactly and the cleaning
latency (the frame is published 0.67 s after it arrived) does not shift it. A capture time that goes
back (a restarted source) fixes the offset afresh. The daemon and the plugin must share the wall
clock (the same machine, or NTP).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any


def arrival_time(payload: dict[str, Any]) -> float:
    """When the frame arrived at the daemon, on its wall clock (Unix seconds)."""
    return float(payload["publish_time"]) - float(payload.get("latency") or 0.0)


def clock_offset(payload: dict[str, Any], wall_now: float, clock_now: float) -> float:
    """Target clock minus capture time for this frame: its :func:`arrival_time` moved to the target
    clock, less its capture time."""
    return clock_now - (wall_now - arrival_time(payload)) - float(payload["capture_time"])


class CaptureClock:
    """Stamps frames with their capture time on ``clock`` (e.g. ``pylsl.local_clock``)."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self.offset: float | None = None
        self._last_capture = -math.inf

    def _offset(self, payload: dict[str, Any]) -> float:
        capture = float(payload["capture_time"])
        if self.offset is None or capture < self._last_capture:
            self.offset = clock_offset(payload, time.time(), self._clock())
        self._last_capture = capture
        return self.offset

    def stamp(self, payload: dict[str, Any]) -> float:
        """The frame's capture time on the target clock, in seconds."""
        return float(payload["capture_time"]) + self._offset(payload)

    def stamp_ns(self, payload: dict[str, Any]) -> int:
        """The same in integer nanoseconds, for a clock such as the wall clock whose seconds are too
        large for a float to keep the spacing to the nanosecond (2e-7 s steps at 1.8e9 s)."""
        offset = self._offset(payload)
        return round(offset * 1e9) + round(float(payload["capture_time"]) * 1e9)
