"""A dependency-free progress bar for long runs (training, evaluation), written to stderr."""

from __future__ import annotations

import sys
import time


class Progress:
    """``Progress(total, "training")``; call ``step(info)`` per unit of work, ``close()`` at the end."""

    def __init__(self, total: int, label: str, stream=sys.stderr, enabled: bool = True) -> None:
        self.total, self.label, self.stream, self.enabled = max(total, 1), label, stream, enabled
        self.done = 0
        self.start = time.monotonic()

    def step(self, info: str = "", amount: int = 1) -> None:
        self.done += amount
        if not self.enabled:
            return
        frac = min(self.done / self.total, 1.0)
        elapsed = time.monotonic() - self.start
        eta = elapsed / frac - elapsed if frac > 0 else 0.0
        bar = "#" * int(frac * 24)
        self.stream.write(f"\r{self.label:<14} [{bar:<24}] {self.done}/{self.total} "
                          f"{elapsed:5.0f}s eta {eta:4.0f}s {info[:40]:<40}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
