"""mocapfilter_peak: print each elbow's new peak flexion (an example mocapfilter plugin)."""

from __future__ import annotations

from typing import Any

from mocapfilter.daemon.plugins import Plugin


class PeakPlugin(Plugin):
    """A line whenever an elbow bends further than before in this session, a summary at the end."""

    name = "peak"
    topics = ("angles.clean",)  # what the listener subscribes to for us (this is the default)

    def __init__(self, step: str = "1", **options: Any) -> None:
        super().__init__(**options)  # rejects options we do not take, so a typo is an error
        self.step = float(step)  # command-line options arrive as strings
        self.peaks = {"left": 0.0, "right": 0.0}

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        for side, peak in self.peaks.items():
            angle = payload[side]["angle"]  # cleaned flexion in degrees (None: unknown)
            if angle is not None and angle >= peak + self.step:
                self.peaks[side] = angle
                print(f"seq {payload['seq']}: {side} elbow peak {angle:.1f} deg", flush=True)

    def close(self) -> None:
        print(f"peak flexion: left {self.peaks['left']:.1f} deg, right {self.peaks['right']:.1f} deg")
