"""The angle-stream CSV: the project's interchange format for elbow-angle streams.

::

    frame,time,left,right[,left_confidence,right_confidence][,left_filled,right_filled]
    0,0.0,12.5,30.25,1.0,0.9
    1,0.033333333,,31.0,0.0,0.9

``frame`` is an integer frame number (increasing; a jump means frames were dropped), ``time`` the
capture time in seconds (increasing), ``left``/``right`` the elbow flexion in degrees (0 = straight
arm); an empty field is a missing sample. The two confidence columns are optional, in [0, 1]; the
two filled columns are optional, 0 or 1: 1 = this value was not measured but filled in by the
cleaner. Angles are written with ``repr``, so a write -> read round trip is lossless; times to 1 ns.

Reading and writing go a block of rows at a time through numpy and orjson (a well-formed block is
parsed in one vectorised pass); a block the fast path cannot prove well-formed is read line by
line, which names the exact bad line. Both give the same values.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
import orjson

from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.numbers import parse_float, parse_int
from mocapfilter.skeleton.resample import MAX_GAP_S, PIPELINE_FPS, check_fps

COLUMNS = ("frame", "time", "left", "right")
CONFIDENCE_COLUMNS = ("left_confidence", "right_confidence")
FILLED_COLUMNS = ("left_filled", "right_filled")
HEADERS = (COLUMNS, COLUMNS + CONFIDENCE_COLUMNS, COLUMNS + FILLED_COLUMNS,
           COLUMNS + CONFIDENCE_COLUMNS + FILLED_COLUMNS)
MAX_FRAME = 2**53  # |frame| below this: exact as a float64 and as an int64
_BLOCK_ROWS = 65536  # rows per vectorised block (reading and writing): memory stays flat
_BLOCK_BYTES = 1 << 20
_NUMBER_BYTES = np.zeros(256, dtype=bool)  # bytes a well-formed data line may hold
_NUMBER_BYTES[list(b"0123456789+-.eE,\r\n")] = True


@dataclass
class AngleStream:
    """Elbow angles over time; NaN = missing. Confidences and filled flags are None when the
    source has none."""

    frame: np.ndarray  # (n,) int
    time: np.ndarray  # (n,) seconds
    left: np.ndarray  # (n,) degrees
    right: np.ndarray  # (n,) degrees
    fps: float
    left_confidence: np.ndarray | None = None
    right_confidence: np.ndarray | None = None
    left_filled: np.ndarray | None = None  # (n,) bool: the cleaner filled this value in
    right_filled: np.ndarray | None = None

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
                           cut(self.left_confidence), cut(self.right_confidence),
                           cut(self.left_filled), cut(self.right_filled))

    @property
    def has_confidence(self) -> bool:
        return self.left_confidence is not None and self.right_confidence is not None

    @property
    def has_filled(self) -> bool:
        return self.left_filled is not None and self.right_filled is not None


# --------------------------------------------------------------------------------------- writing


def _header(stream: AngleStream) -> tuple[str, ...]:
    return (COLUMNS + (CONFIDENCE_COLUMNS if stream.has_confidence else ())
            + (FILLED_COLUMNS if stream.has_filled else ()))


def _tokens(values: np.ndarray) -> list[bytes]:
    """The text of every value as ``repr`` writes it, b'' for NaN (a missing sample).

    orjson writes the same shortest round-trip digits as ``repr`` 30x faster; only its form for
    0 < |x| < 1e-4 differs (``0.00001`` for ``1e-05``), and for |x| >= 1e16 in older orjson
    releases (``1e16`` for ``1e+16``, 3.9), and those few go through ``repr``."""
    values = np.ascontiguousarray(values)
    text = orjson.dumps(values, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1]
    tokens = text.replace(b"null", b"").split(b",") if len(values) else []
    if values.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            tiny = np.flatnonzero(((np.abs(values) < 1e-4) & (values != 0)) | (np.abs(values) >= 1e16))
        for i in tiny.tolist():
            tokens[i] = repr(float(values[i])).encode()
    return tokens


def round_ns(time: np.ndarray) -> np.ndarray:
    """``round(t, 9)`` of every time, as Python rounds (the decimal nearest to t's exact value).

    k / 1e9 with k = rint(t * 1e9) is that value whenever t * 1e9 is not within a few ulps of a
    half (the product and the division are each correctly rounded); the rest go through round."""
    t = np.asarray(time, dtype=np.float64)
    y = t * 1e9
    with np.errstate(invalid="ignore"):
        safe = (np.abs(y) < 2.0**52) & (np.abs(y - np.floor(y) - 0.5) > 4 * np.abs(np.spacing(y)))
    out = np.rint(y) / 1e9
    for i in np.flatnonzero(~safe).tolist():
        out[i] = round(float(t[i]), 9)
    return out


def _rows(stream: AngleStream, a: int, b: int) -> bytes:
    """CSV text of rows a .. b-1 (each line ends in a newline)."""
    if b <= a:
        return b""
    cols = [_tokens(np.asarray(stream.frame[a:b], dtype=np.int64)),
            _tokens(round_ns(stream.time[a:b])),
            _tokens(np.asarray(stream.left[a:b], dtype=np.float64)),
            _tokens(np.asarray(stream.right[a:b], dtype=np.float64))]
    if stream.has_confidence:
        cols += [_tokens(np.asarray(c[a:b], dtype=np.float64))
                 for c in (stream.left_confidence, stream.right_confidence)]
    if stream.has_filled:
        cols += [_tokens(np.asarray(f[a:b], dtype=np.int8))
                 for f in (stream.left_filled, stream.right_filled)]
    return b"\n".join(map(b",".join, zip(*cols, strict=True))) + b"\n"


def write_angle_stream(stream: AngleStream, handle: BinaryIO) -> None:
    """Write ``stream`` as angle-stream CSV bytes to ``handle``, a block of rows at a time."""
    handle.write((",".join(_header(stream)) + "\n").encode())
    for a in range(0, len(stream), _BLOCK_ROWS):
        handle.write(_rows(stream, a, min(a + _BLOCK_ROWS, len(stream))))


def format_angle_csv(stream: AngleStream) -> str:
    """CSV text of ``stream`` (see the module docstring)."""
    out = io.BytesIO()
    write_angle_stream(stream, out)
    return out.getvalue().decode()


def write_angle_csv(stream: AngleStream, path: str | Path) -> None:
    """Write ``stream`` as an angle-stream CSV."""
    with open(path, "wb") as handle:
        write_angle_stream(stream, handle)


# --------------------------------------------------------------------------------------- reading


def read_angle_csv(path: str | Path) -> AngleStream:
    """Read an angle-stream CSV; bad input raises :class:`MocapFormatError` (with ``partial``).

    The file is read a block at a time: memory holds the values, not the text."""
    path = Path(path)
    with open(path, "rb") as handle:
        return _parse(handle, path)


def parse_angle_csv(text: str, path: str | Path | None = None) -> AngleStream:
    """Parse angle-stream CSV text (see :func:`read_angle_csv`)."""
    return parse_angle_bytes(text.encode("utf-8", errors="surrogatepass"), path)


def parse_angle_bytes(data: bytes, path: str | Path | None = None) -> AngleStream:
    """Parse the bytes of an angle-stream CSV (see :func:`read_angle_csv`)."""
    return _parse(io.BytesIO(data), path)


def _parse(handle: BinaryIO, path: str | Path | None) -> AngleStream:
    first = handle.readline().removeprefix(b"\xef\xbb\xbf").rstrip(b"\n")
    try:
        header_text = first.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MocapFormatError(path, 1, f"not UTF-8 text ({exc.reason})") from None
    header = tuple(h.strip() for h in header_text.split(","))
    if not header_text.strip():
        raise MocapFormatError(path, 1, f"expected the header {','.join(COLUMNS)}")
    if header not in HEADERS:
        raise MocapFormatError(path, 1, f"expected the header {','.join(COLUMNS)} (optionally "
                               f"followed by {','.join(CONFIDENCE_COLUMNS)} and/or "
                               f"{','.join(FILLED_COLUMNS)}), got {header_text[:80]!r}")
    table = _Table(header)
    line = 2
    for block in _blocks(handle):
        values = _fast_block(block, header)
        if values is None:
            values, lines = _slow_block(block, line, header, path, table)
        else:
            lines = np.arange(line, line + len(values))
        table.add(values, lines)
        line += block.count(b"\n")
    return table.stream(path)


def _blocks(handle: BinaryIO):
    """The rest of ``handle`` in pieces of about _BLOCK_BYTES that end at a line end; blank
    lines and blanks at the very end are dropped."""
    ready: bytes | None = None
    rest = b""
    for chunk in iter(lambda: handle.read(_BLOCK_BYTES), b""):
        rest += chunk
        cut = rest.rfind(b"\n") + 1
        if cut:
            if ready is not None:
                yield ready
            ready, rest = rest[:cut], rest[cut:]
    tail = ((ready or b"") + rest).rstrip(b" \t\r\n")
    if tail:
        yield tail


def _fast_block(block: bytes, header: tuple[str, ...]) -> np.ndarray | None:
    """``(rows, width)`` values of a block of data lines (NaN: empty field), or None unless it is
    proven well-formed: number bytes only, exactly width - 1 commas on every line, no blank line,
    frame and time present, one number per non-empty field, all finite, frame numbers integers
    below MAX_FRAME, confidences in [0, 1], filled flags 0 or 1."""
    width = len(header)
    buf = np.frombuffer(block, dtype=np.uint8)
    if not buf.size or not np.all(_NUMBER_BYTES[buf]):
        return None
    newline = buf == 10
    ends = np.flatnonzero(newline)
    if buf[-1] != 10:
        ends = np.append(ends, buf.size)
    cr = buf == 13
    at = np.flatnonzero(cr)
    if at.size and (at[-1] + 1 >= buf.size or not np.all(buf[at + 1] == 10)):
        return None  # a carriage return only as part of a CRLF line end
    content_end = ends - cr[np.maximum(ends - 1, 0)]
    starts = np.concatenate([[0], ends[:-1] + 1])
    rows = len(starts)
    if np.any(content_end <= starts):  # a blank line: the slow path skips it
        return None
    commas = np.flatnonzero(buf == 44)
    if commas.size != rows * (width - 1):
        return None
    commas = commas.reshape(rows, width - 1)
    if np.any(commas[:, 0] <= starts) or np.any(commas[:, -1] >= content_end):
        return None  # a line with too few commas and one with too many
    field_start = np.concatenate([starts[:, None], commas + 1], axis=1)
    field_end = np.concatenate([commas, content_end[:, None]], axis=1)
    empty = field_end == field_start
    if empty[:, :2].any():
        return None
    # frame numbers: digits (and a sign) only, so '1e2' or '3.0' go to the slow path's error
    edges = np.zeros(buf.size + 1, dtype=np.int8)
    edges[starts] = 1
    edges[commas[:, 0]] = -1
    in_frame = np.cumsum(edges[:-1], dtype=np.int8).astype(bool)
    if np.any(in_frame & ((buf == 46) | (buf == 101) | (buf == 69))):
        return None
    # One JSON array of every field (a 0 put in each empty one): orjson parses numbers exactly as
    # float() does, 2x faster than np.fromstring, and refuses what JSON does not allow (then the
    # line parser, which takes '+1', '.5', '007', names the line of anything wrong).
    flat = np.insert(np.where(newline, np.uint8(44), np.where(cr, np.uint8(32), buf)),
                     field_start[empty], np.uint8(48))
    try:
        numbers = np.array(orjson.loads(b"[" + flat.tobytes().rstrip(b", ") + b"]"), dtype=float)
    except (orjson.JSONDecodeError, TypeError, ValueError, OverflowError):
        return None
    if numbers.shape != (rows * width,) or not np.all(np.isfinite(numbers)):
        return None
    numbers = numbers.reshape(rows, width)
    values = np.where(empty, np.nan, numbers)
    if np.any(np.abs(values[:, 0]) >= MAX_FRAME):
        return None
    if CONFIDENCE_COLUMNS[0] in header:
        conf = values[:, 4:6]
        with np.errstate(invalid="ignore"):
            if np.any((conf < 0) | (conf > 1)):
                return None
    if FILLED_COLUMNS[0] in header:
        k = header.index(FILLED_COLUMNS[0])
        flags = values[:, k:k + 2]
        if np.any(field_end[:, k:k + 2] - field_start[:, k:k + 2] != 1) or not np.all(
                (flags == 0) | (flags == 1)):
            return None
    return values


class _Table:
    """Rows gathered block by block, column by column, with the file line of each row (for the
    checks that span rows); assembled one column at a time, so the peak is the values once."""

    def __init__(self, header: tuple[str, ...]) -> None:
        self.header = header
        self.columns: list[list[np.ndarray]] = [[] for _ in header]
        self.lines: list[np.ndarray] = []

    def add(self, values: np.ndarray, lines: np.ndarray) -> None:
        for k, column in enumerate(self.columns):
            column.append(values[:, k].copy())
        self.lines.append(np.asarray(lines, dtype=np.int64))

    def arrays(self) -> tuple[list[np.ndarray], np.ndarray]:
        """Each column as one array (the blocks are let go as they are joined), and the lines."""
        out = []
        for column in self.columns:
            out.append(np.concatenate(column) if column else np.zeros(0))
            column.clear()
        self.columns = [[c] for c in out]
        lines = np.concatenate(self.lines) if self.lines else np.zeros(0, dtype=np.int64)
        return out, lines

    def stream(self, path) -> AngleStream:
        """The stream of every row so far, after the checks that span rows (order, jumps, rate)."""
        columns, lines = self.arrays()
        stream = _assemble(columns, self.header)
        _check_order(stream, lines, path)
        return stream


def _assemble(columns: list[np.ndarray], header: tuple[str, ...]) -> AngleStream:
    column = dict(zip(header, columns, strict=True))
    frame, time = column["frame"].astype(np.int64), column["time"]
    conf = ((column["left_confidence"], column["right_confidence"]) if "left_confidence" in column
            else (None, None))
    filled = ((column["left_filled"] == 1, column["right_filled"] == 1)
              if "left_filled" in column else (None, None))
    return AngleStream(frame, time, column["left"], column["right"], _estimate_fps(frame, time),
                       *conf, *filled)


def _check_order(stream: AngleStream, lines: np.ndarray, path) -> None:
    """Frames and times increase row to row, no jump is longer than MAX_GAP_S and the rate is
    within bounds; else the error names the first bad row's line and keeps the rows before it."""
    if len(stream) < 2:
        return
    dframe, dtime = np.diff(stream.frame), np.diff(stream.time)
    checks = [(~((dframe > 0) & (dtime > 0)), "frame and time must increase from row to row"),
              (dtime > MAX_GAP_S, f"the time jumps by more than {MAX_GAP_S:g} s from the row "
               "before (a clock error, not dropped frames)")]
    fps = stream.fps
    if np.isfinite(fps) and fps > 0:
        checks.append((dframe / fps > MAX_GAP_S, f"the frame number jumps by more than "
                       f"{MAX_GAP_S:g} s of frames at {fps:g} fps from the row before"))
    bad = [int(np.argmax(mask)) for mask, _ in checks if mask.any()]
    if bad:
        first = min(bad)
        message = next(m for mask, m in checks if mask.any() and int(np.argmax(mask)) == first)
        err = MocapFormatError(path, int(lines[first + 1]), message)
        err.partial = stream.head(first + 1)
        raise err
    check_fps(fps, path, None, "the time column")


def _slow_block(block: bytes, line: int, header: tuple[str, ...], path, table: _Table
                ) -> tuple[np.ndarray, np.ndarray]:
    """Line-by-line parse of one block: exact error lines, ``partial`` = every row before."""
    width = len(header)
    rows: list[list[float]] = []
    lines: list[int] = []
    for number, raw in enumerate(block.split(b"\n"), start=line):
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _with_partial(MocapFormatError(path, number, f"not UTF-8 text ({exc.reason})"),
                                table, rows, path) from None
        if not text.strip():
            continue
        try:
            rows.append(_parse_row(text, header, number, path))
        except MocapFormatError as err:
            raise _with_partial(err, table, rows, path) from None
        lines.append(number)
    return np.asarray(rows, dtype=float).reshape(-1, width), np.asarray(lines, dtype=np.int64)


def _with_partial(err: MocapFormatError, table: _Table, rows: list[list[float]], path
                  ) -> MocapFormatError:
    """``err`` with the rows before it as ``partial``; an earlier bad row (order, jumps) wins."""
    width = len(table.header)
    before = np.asarray(rows, dtype=float).reshape(-1, width)
    columns, lines = table.arrays()
    table_lines = np.concatenate([lines, np.full(len(before), err.line or 0)])
    try:
        stream = _assemble([np.concatenate([c, before[:, k]]) for k, c in enumerate(columns)],
                           table.header)
        _check_order(stream, table_lines, path)
    except MocapFormatError as earlier:
        if earlier.line is not None and err.line is not None and earlier.line < err.line:
            return earlier
    err.partial = stream
    return err


def _parse_row(line: str, header: tuple[str, ...], number: int, path) -> list[float]:
    fields = [f.strip() for f in line.split(",")]
    if len(fields) != len(header):
        raise MocapFormatError(path, number, f"expected {len(header)} fields, got {len(fields)}")
    if not fields[0] or not fields[1]:
        raise MocapFormatError(path, number, "frame and time must not be empty")
    frame = parse_int(fields[0], path, number, "frame")
    if abs(frame) >= MAX_FRAME:
        raise MocapFormatError(path, number, f"frame number {fields[0][:40]} is too large (at most "
                               f"{MAX_FRAME - 1})")
    values = [float(frame), parse_float(fields[1], path, number, "time")]
    for name, field in zip(header[2:], fields[2:], strict=True):
        if name in FILLED_COLUMNS:
            if field not in ("0", "1"):
                raise MocapFormatError(path, number, f"{name} must be 0 or 1, got {field[:40]!r}")
            values.append(float(field))
            continue
        value = np.nan if not field else parse_float(field, path, number, name)
        if name in CONFIDENCE_COLUMNS and not np.isnan(value) and not 0.0 <= value <= 1.0:
            raise MocapFormatError(path, number, f"{name} must be in [0, 1]")
        values.append(value)
    return values


def _estimate_fps(frame: np.ndarray, time: np.ndarray) -> float:
    """Frames per second from the median time per frame step (robust to dropped frames)."""
    if len(frame) < 2:
        return PIPELINE_FPS
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.diff(time) / np.diff(frame)
        return round(float(1.0 / np.median(step)), 3)  # times are written to 1 ns
