"""``csv``: the cleaned stream as an angle-stream CSV (``frame,time,left,right``), flushed per frame.

The file is exactly the project's format (``frame`` = seq, ``time`` = capture time), so it reads back
with :func:`mocapfilter.skeleton.anglestream.read_angle_csv` and feeds every other command. Options: ``path``
(default ``angles_clean.csv``), ``raw`` (a second angle-stream CSV of the raw values on the same
grid; empty = missing). A file is created at the first cleaned frame (a listener that receives
nothing leaves an existing file alone). A restarted daemon (a new ``session`` id) continues in a
new file, ``PATH-2.csv``, ``PATH-3.csv``, ...: two sessions are never spliced into one. Within a
session a frame whose seq or time does not increase is skipped and counted in ``skipped``: the
format needs both to increase.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import IO, Any

import numpy as np

from mocapfilter.daemon.plugins.base import Plugin, numbered
from mocapfilter.daemon.protocol import TOPIC_CLEAN
from mocapfilter.skeleton.anglestream import COLUMNS, AngleStream, format_angle_csv

log = logging.getLogger(__name__)


def _row(frame: int, time: float, left: Any, right: Any) -> str:
    """One data line, formatted by the module that reads it back (repr floats, times to 1 ns)."""
    one = AngleStream(np.array([frame]), np.array([time]),
                      np.array([math.nan if left is None else left], dtype=float),
                      np.array([math.nan if right is None else right], dtype=float), 30.0)
    return format_angle_csv(one).splitlines()[1] + "\n"


class _AngleCsv:
    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] = open(self.path, "w", encoding="utf-8")  # noqa: SIM115
        self._file.write(",".join(COLUMNS) + "\n")
        self._file.flush()

    def write(self, row: str) -> None:
        self._file.write(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class CsvPlugin(Plugin):
    name = "csv"

    def __init__(self, path: str = "angles_clean.csv", raw: str | None = None,
                 **options: Any) -> None:
        super().__init__(**options)
        self.path, self.raw_path = Path(path), Path(raw) if raw else None
        for target in (self.path, self.raw_path):
            if target is not None:
                target.parent.mkdir(parents=True, exist_ok=True)
        self._clean: _AngleCsv | None = None
        self._raw: _AngleCsv | None = None
        self._last: tuple[int, float] | None = None
        self._session: str | None = None
        self.files = 0  # clean files started (one per session)
        self.rows = 0
        self.skipped = 0

    def handle(self, topic: str, payload: dict[str, Any]) -> None:
        if topic != TOPIC_CLEAN:
            return
        session = payload.get("session")
        if self._clean is not None and session is not None and session != self._session:
            log.warning("csv plugin: the daemon restarted (session %s): continuing in %s",
                        session, numbered(self.path, self.files + 1))
            self._close_files()
        if self._clean is None:
            self._open()
        self._session = session if session is not None else self._session
        seq, time = int(payload["seq"]), round(float(payload["capture_time"]), 9)
        if self._last is not None and (seq <= self._last[0] or time <= self._last[1]):
            self.skipped += 1
            return
        self._last = (seq, time)
        left, right = payload["left"], payload["right"]
        self._clean.write(_row(seq, time, left["angle"], right["angle"]))
        if self._raw is not None:
            self._raw.write(_row(seq, time, left["raw"], right["raw"]))
        self.rows += 1

    def _open(self) -> None:
        self.files += 1
        self._clean = _AngleCsv(numbered(self.path, self.files))
        if self.raw_path is not None:
            self._raw = _AngleCsv(numbered(self.raw_path, self.files))
        self._last = None

    def _close_files(self) -> None:
        for out in (self._clean, self._raw):
            if out is not None:
                out.close()
        self._clean = self._raw = None

    def close(self) -> None:
        self._close_files()
