"""The streaming cleaner: raw frames in, each frame's cleaned value LATENCY (20) frames later out.

When frame t arrives, the gap stage runs for frame t - 16 (its lookahead is now complete) and the
noise stage for frame t - 20 (its 4 gap outputs ahead are now known). At the end of the stream,
:meth:`StreamingCleaner.flush` computes the remaining frames as if missing samples followed. Both
stages use the same window functions as batch cleaning, on a bounded history, so the output equals
``CleaningModel.clean`` on the whole take, first and last frames included. Frames may be pushed one
at a time (live) or many at once (fast replay): the result is the same, only cheaper per frame.
"""

from __future__ import annotations

import numpy as np

from models.inference import CleaningModel
from models.windows import GAP_LOOKAHEAD, LATENCY, NOISE_HALF

_NOISE_OFFSETS = np.arange(-NOISE_HALF, NOISE_HALF + 1)


class StreamingCleaner:
    """``push(left, right)`` per frame (NaN = missing) or ``push_many((k, 2))``; both return the
    ``(frame index, cleaned (2,))`` pairs that became final, in order."""

    def __init__(self, model: CleaningModel) -> None:
        self.model = model
        self.raw = np.zeros((0, 2))  # recent raw frames; raw[0] is frame raw_start
        self.raw_start = 0
        self.gap = np.zeros((0, 2))  # recent gap outputs; gap[0] is frame gap_start
        self.gap_start = 0
        self.received = 0  # frames pushed so far
        self.gap_done = 0  # frames whose gap output exists
        self.emitted = 0  # frames whose cleaned value was returned

    def push(self, left: float, right: float) -> list[tuple[int, np.ndarray]]:
        """Add the next frame; returns the frames that became final (zero or one)."""
        return self.push_many(np.array([[left, right]], dtype=np.float64))

    def push_many(self, values: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """Add ``(k, 2)`` frames at once."""
        values = np.asarray(values, dtype=np.float64).reshape(-1, 2)
        self.raw = np.concatenate([self.raw, values])
        self.received += len(values)
        self._gap_until(self.received - GAP_LOOKAHEAD)
        out = self._noise_until(self.received - LATENCY)
        self._trim()
        return out

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """End of stream: the cleaned values of every frame not yet returned, in order."""
        self._gap_until(self.received)
        out = self._noise_until(self.received)
        self._trim()
        return out

    def _gap_until(self, end: int) -> None:
        """Gap outputs for frames gap_done .. end-1 (their raw windows are complete, or final)."""
        if end <= self.gap_done:
            return
        rows = np.arange(self.gap_done, end) - self.raw_start
        g = self.model.run_gap(self.model.gap_inputs(self.raw, rows))
        self.gap = np.concatenate([self.gap, g])
        self.gap_done = end

    def _noise_until(self, end: int) -> list[tuple[int, np.ndarray]]:
        """Cleaned values for frames emitted .. end-1; gap outputs past the ends repeat the nearest."""
        if end <= self.emitted:
            return []
        frames = np.arange(self.emitted, end)
        index = np.clip(frames[:, None] + _NOISE_OFFSETS, 0, self.gap_done - 1) - self.gap_start
        cleaned = self.model.run_noise(self.gap[index])
        self.emitted = end
        return list(zip(frames.tolist(), cleaned, strict=True))

    def _trim(self) -> None:
        """Keep only the history the next frames can touch (memory stays flat all day)."""
        keep_raw = max(0, self.gap_done - self.model.reach) - self.raw_start
        if keep_raw > 0:
            self.raw = self.raw[keep_raw:]
            self.raw_start += keep_raw
        keep_gap = max(0, self.emitted - NOISE_HALF) - self.gap_start
        if keep_gap > 0:
            self.gap = self.gap[keep_gap:]
            self.gap_start += keep_gap
