"""The queue from the source thread to the daemon's loop, bounded by the frames it holds.

A live source hands over one frame per item, a fast replay one block of many; either way at most
``[daemon].queue_frames`` frames wait between the two threads (a block larger than that still goes
in when no frames wait), so memory stays flat however long the take. Items that carry no frames
(the source connecting, its events and its end) never wait.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from typing import Any


class FrameQueue:
    """``put(item, frames)`` / ``get`` like :class:`queue.Queue`, its bound in frames."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._items: deque[tuple[Any, int]] = deque()
        self._frames = 0
        self._changed = threading.Condition()

    def put(self, item: Any, frames: int = 0, timeout: float | None = None) -> None:
        """Add ``item`` holding ``frames`` frames; raises :class:`queue.Full` after ``timeout``."""
        with self._changed:
            if not self._changed.wait_for(lambda: frames == 0 or self._frames == 0
                                          or self._frames + frames <= self.limit, timeout):
                raise queue.Full
            self._items.append((item, frames))
            self._frames += frames
            self._changed.notify_all()

    def get(self, timeout: float | None = None) -> Any:
        """The oldest item; raises :class:`queue.Empty` after ``timeout``."""
        with self._changed:
            if not self._changed.wait_for(lambda: bool(self._items), timeout):
                raise queue.Empty
            return self._take()

    def get_nowait(self) -> Any:
        with self._changed:
            if not self._items:
                raise queue.Empty
            return self._take()

    def _take(self) -> Any:
        item, frames = self._items.popleft()
        self._frames -= frames
        self._changed.notify_all()
        return item
