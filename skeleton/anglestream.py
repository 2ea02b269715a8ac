"""The angle-stream CSV: the project's interchange format for elbow-angle streams.

::

    frame,time,left,right[,left_confidence,right_confidence]
    0,0.0,12.5,30.25,1.0,0.9
    1,0.033333333,,31.0,0.0,0.9

``frame`` is an integer frame number (increasing; a jump means frames were dropped), ``time`` the
capture time in seconds (increasing), ``left``/``right`` the elbow flexion in degrees (0 = straight
arm); an empty field is a missing sample. The two confidence columns are optional, in [0, 1].
Angles are written with ``repr``, so a write -> read round trip is lossless; times to 1 ns.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.numbers import parse_float, parse_int

COLUMNS = ("frame", "time", "left", "right")
CONFIDENCE_COLUMNS = ("left_confidence", "right_confidence")


@dataclass
class AngleStream:
    """Elbow angles over time; NaN = missing. Confidences are None when the source has none."""

    frame: np.ndarray  # (n,) int
    time: np.ndarray  # (n,) seconds
    left: np.ndarray  # (n,) degrees
    right: np.ndarray  # (n,) degrees
    fps: float
    left_confidence: np.ndarray | None = None
    right_confidence: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.frame)

    @classmethod
    def from_angles(cls, left: np.ndarray, right: np.ndarray, fps: float,
                    left_confidence: np.ndarray | None = None,
                    right_confidence: np.ndarray | None = None) -> AngleStream:
        """A stream on a uniform grid: frame k at time k / fps."""
        n = len(left)
        return cls(np.arange(n), np.arange(n) / fps, np.asarray(left, float),
                   np.asarray(right, float), fps, left_confidence, right_confidence)

    def head(self, n: int) -> AngleStream:
        """The first ``n`` frames (what was read before an error, for instance)."""
        def cut(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[:n]

        return AngleStream(self.frame[:n], self.time[:n], self.left[:n], self.right[:n], self.fps,
                           cut(self.left_confidence), cut(self.right_confidence))


def _fmt(x: float) -> str:
    return "" if np.isnan(x) else repr(float(x))


def format_angle_csv(stream: AngleStream) -> str:
    """CSV text of ``stream`` (see the module docstring)."""
    has_conf = stream.left_confidence is not None and stream.right_confidence is not None
    header = COLUMNS + (CONFIDENCE_COLUMNS if has_conf else ())
    out = io.StringIO()
    out.write(",".join(header) + "\n")
    cols = [stream.frame.tolist(), [round(t, 9) for t in stream.time.tolist()],
            stream.left.tolist(), stream.right.tolist()]
    if has_conf:
        cols += [stream.left_confidence.tolist(), stream.right_confidence.tolist()]
    for row in zip(*cols, strict=True):
        out.write(",".join([str(row[0]), *(_fmt(v) for v in row[1:])]) + "\n")
    return out.getvalue()


def write_angle_csv(stream: AngleStream, path: str | Path) -> None:
    """Write ``stream`` as an angle-stream CSV."""
    Path(path).write_text(format_angle_csv(stream), encoding="utf-8")


def read_angle_csv(path: str | Path) -> AngleStream:
    """Read an angle-stream CSV; bad input raises :class:`MocapFormatError` (with ``partial``)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise MocapFormatError(path, None, f"not UTF-8 text ({exc.reason})") from None
    return parse_angle_csv(text, path)


def parse_angle_csv(text: str, path: str | Path | None = None) -> AngleStream:
    """Parse angle-stream CSV text (see :func:`read_angle_csv`)."""
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise MocapFormatError(path, 1, f"expected the header {','.join(COLUMNS)}")
    header = tuple(h.strip() for h in lines[0].lstrip("\ufeff").split(","))
    if header not in (COLUMNS, COLUMNS + CONFIDENCE_COLUMNS):
        raise MocapFormatError(path, 1, f"expected the header {','.join(COLUMNS)} (optionally "
                               f"followed by {','.join(CONFIDENCE_COLUMNS)}), got {lines[0][:80]!r}")
    width = len(header)
    rows: list[list[float]] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            rows.append(_parse_row(line, width, number, path, rows[-1] if rows else None))
        except MocapFormatError as err:
            err.partial = _assemble(rows, width)
            raise
    return _assemble(rows, width)


def _parse_row(line: str, width: int, number: int, path, previous: list[float] | None
               ) -> list[float]:
    fields = [f.strip() for f in line.split(",")]
    if len(fields) != width:
        raise MocapFormatError(path, number, f"expected {width} fields, got {len(fields)}")
    if not fields[0] or not fields[1]:
        raise MocapFormatError(path, number, "frame and time must not be empty")
    frame = parse_int(fields[0], path, number, "frame")
    time = parse_float(fields[1], path, number, "time")
    if previous is not None and (frame <= previous[0] or time <= previous[1]):
        raise MocapFormatError(path, number, "frame and time must increase from row to row")
    values = [np.nan if not f else parse_float(f, path, number, COLUMNS[2 + k] if k < 2 else
                                               CONFIDENCE_COLUMNS[k - 2])
              for k, f in enumerate(fields[2:])]
    for k, v in enumerate(values[2:]):
        if not np.isnan(v) and not 0.0 <= v <= 1.0:
            raise MocapFormatError(path, number, f"{CONFIDENCE_COLUMNS[k]} must be in [0, 1]")
    return [float(frame), time, *values]


def _assemble(rows: list[list[float]], width: int) -> AngleStream:
    data = np.asarray(rows, dtype=float).reshape(-1, width)
    frame, time = data[:, 0].astype(np.int64), data[:, 1]
    fps = _estimate_fps(frame, time)
    conf = (data[:, 4], data[:, 5]) if width == 6 else (None, None)
    return AngleStream(frame, time, data[:, 2], data[:, 3], fps, *conf)


def _estimate_fps(frame: np.ndarray, time: np.ndarray) -> float:
    """Frames per second from the median time per frame step (robust to dropped frames)."""
    if len(frame) < 2:
        return 30.0
    step = np.diff(time) / np.diff(frame)
    return round(float(1.0 / np.median(step)), 3)  # times are written to 1 ns
