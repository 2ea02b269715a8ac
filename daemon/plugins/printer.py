"""``print``: a live table of the cleaned stream in the terminal.

Columns: seq, capture time (s), cleaned left/right (deg), raw left/right (``-`` = missing), which
sides the cleaner filled (``L``, ``R``, ``LR``), and the daemon's latency (ms, frame arrival to
publish). On a terminal the row redraws in place (a wall of lines at 30 fps is unreadable); piped
to a file it prints plain lines. Events (source lost, recording started, ...) get a line each.
Option ``every=N``: show one frame in N.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from mocapfilter.daemon.plugins.base import Plugin, int_option
from mocapfilter.daemon.protocol import TOPIC_CLEAN, TOPIC_EVENT

HEADER = f"{'seq':>8} {'time s':>9} {'left':>7} {'right':>7} {'raw L':>7} {'raw R':>7} {'fill':>4} " \
         f"{'lat ms':>7}"
_CLEAR = "\r\x1b[K"  # carriage return + erase to end of line


def _deg(x: Any) -> str:
    return f"{'-':>7}" if x is None else f"{x:7.1f}"


def format_row(payload: dict[str, Any]) -> str:
    """One table row for an ``angles.clean`` payload."""
    left, right = payload["left"], payload["right"]
    fill = ("L" if left["filled"] else "") + ("R" if right["filled"] else "")
    latency = payload.get("latency")
    lat = f"{'-':>7}" if latency is None else f"{latency * 1000:7.1f}"
    return (f"{payload['seq']:>8} {payload['capture_time']:9.3f} {_deg(left['angle'])} "
            f"{_deg(right['angle'])} {_deg(left['raw'])} {_deg(right['raw'])} {fill or '-':>4} {lat}")


class PrintPlugin(Plugin):
    name = "print"
    topics = (TOPIC_CLEAN, TOPIC_EVENT)

    def __init__(self, every: Any = 1, **options: Any) -> None:
        super().__init__(**options)
        self.every = int_option("every", every, minimum=1)
        self._count = 0
        self._header_done = False
        self._row_open = False  # a TTY row is on screen without its newline

    def _write(self, text: str) -> None:
        out = sys.stdout  # looked up per call, so redirection (and pytest's capture) is honoured
        tty = out.isatty()
        if not self._header_done:
            out.write(HEADER + "\n")
            self._header_done = True
        if tty:
            out.write(_CLEAR + text)
            self._row_open = True
        else:
            out.write(text + "\n")
        out.flush()

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic == TOPIC_CLEAN:
            self._count += 1
            if (self._count - 1) % self.every == 0:
                self._write(format_row(payload))
        elif topic.startswith(TOPIC_EVENT):
            line = f"# {topic} " + json.dumps({k: v for k, v in payload.items() if k != "schema"})
            if sys.stdout.isatty():
                self._write(line + "\n")  # the event stays; the next row goes below it
                self._row_open = False
            else:
                self._write(line)

    def close(self) -> None:
        if self._row_open:
            sys.stdout.write("\n")
            sys.stdout.flush()
            self._row_open = False
