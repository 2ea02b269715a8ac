"""AMC (Acclaim Motion Capture) reader and writer.

Reading is vectorised for the common case (every frame lists the same bones in the same order, as
the CMU files do): one pass of numpy over the bytes checks the structure and parses every number. Any
file that the fast path does not prove well-formed goes through the line-by-line parser, which accepts
frames with any subset of bones and raises :class:`MocapFormatError` with the exact line on bad input.
Both paths give identical results (a test checks it on every CMU trial and on mutated files).
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.asf import AsfSkeleton
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.numbers import parse_floats

_INT_LINE = re.compile(r"\s*\d+\s*", re.ASCII)
_FRAME_LINES = re.compile(r"[0-9 \t\r]*")  # frame lines, joined: digits and blanks only
_MAX_FRAME = 2**53  # frame numbers the fast path reads exactly as floats
_KEYWORDS = {":FULLY-SPECIFIED", ":DEGREES", ":RADIANS"}


@dataclass
class AmcMotion:
    """AMC motion: per-channel value arrays; a NaN row means that bone is absent from that frame."""

    frames: np.ndarray  # (n,) int frame numbers as written in the file
    channels: dict[str, np.ndarray]  # bone name ("root" included) -> (n, dof) float, file units
    angle_unit: str = "deg"  # "deg" (:DEGREES) or "rad" (:RADIANS)
    fully_specified: bool = True
    comments: list[str] = field(default_factory=list)  # '#' lines of the header, kept on write
    fps: float | None = None  # AMC stores no rate: the caller sets it
    path: str | None = None

    def __len__(self) -> int:
        return len(self.frames)

    def degrees(self, bone: str) -> np.ndarray:
        """A bone's values in degrees, whatever the file's unit."""
        values = self.channels[bone]
        return np.degrees(values) if self.angle_unit == "rad" else values


def read_amc(path: str | Path, skeleton: AsfSkeleton | None = None,
             fps: float | None = None) -> AmcMotion:
    """Read an AMC file. With ``skeleton``, bone names and value counts are checked against it.

    On bad input the :class:`MocapFormatError` has ``partial``: the frames read before the bad line.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MocapFormatError(path, None, f"not UTF-8 text ({exc.reason})") from None
    motion = parse_amc(text, skeleton, path)
    motion.fps = fps
    return motion


def parse_amc(text: str, skeleton: AsfSkeleton | None = None,
              path: str | Path | None = None) -> AmcMotion:
    """Parse AMC text (see :func:`read_amc`)."""
    lines = text.split("\n")
    comments: list[str] = []
    keywords: set[str] = set()
    body_start = len(lines)
    for index, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            comments.append(line)
        elif line.startswith(":"):
            keyword = line.split()[0].upper()
            if keyword not in _KEYWORDS:
                raise MocapFormatError(path, index + 1, f"unknown keyword {keyword!r}; expected one "
                                       "of :FULLY-SPECIFIED, :DEGREES, :RADIANS")
            keywords.add(keyword)
        else:
            body_start = index
            break
    if ":DEGREES" in keywords and ":RADIANS" in keywords:
        raise MocapFormatError(path, None, "both :DEGREES and :RADIANS given")
    unit = "rad" if ":RADIANS" in keywords else "deg"
    expected = skeleton.dof_count() if skeleton is not None else None
    body = lines[body_start:]
    while body and not body[-1].strip():
        body.pop()
    parsed = _parse_body_fast(body, expected)
    if parsed is None:
        parsed = _parse_body_slow(body, body_start, expected, path, unit, comments, keywords)
    frames, channels = parsed
    return AmcMotion(frames, channels, unit, ":FULLY-SPECIFIED" in keywords, comments,
                     None, str(path) if path else None)


def _parse_body_fast(body: list[str], expected: dict[str, int] | None
                     ) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    """Parse a body whose frames all list the same bones in the same order, or return None."""
    if not body or not _INT_LINE.fullmatch(body[0]):
        return None
    block = 1
    while block < len(body) and not _INT_LINE.fullmatch(body[block]):
        block += 1
    names = [line.split(None, 1)[0] if line.strip() else "" for line in body[1:block]]
    if (len(body) % block or len(set(names)) != len(names) or "" in names
            or any(nm.startswith("#") for nm in names)):  # the slow path skips '#' lines
        return None
    if expected is not None and any(n not in expected for n in names):
        return None
    try:
        raw = "\n".join(body).encode("ascii")
    except UnicodeEncodeError:
        return None
    buf = np.frombuffer(raw, dtype=np.uint8)
    n = len(body) // block
    line_starts = np.empty(len(body), dtype=np.int64)
    line_starts[0] = 0
    line_starts[1:] = np.flatnonzero(buf == 10) + 1
    # Token count of every line must repeat the first frame's pattern exactly.
    white = buf <= 32
    if np.any(white & (buf != 32) & (buf != 9) & (buf != 13) & (buf != 10)):
        return None
    starts = ~white
    starts[1:] &= white[:-1]
    tokens = np.add.reduceat(starts, line_starts, dtype=np.int32)
    first = tokens[:block]
    counts = [int(c) - 1 for c in first[1:]]
    if first[0] != 1 or not np.array_equal(tokens.reshape(n, block), np.broadcast_to(first, (n, block))):
        return None
    # One token per frame line is not enough: to the slow path '1e1', '-3' or '2.0' are bone lines.
    if not _FRAME_LINES.fullmatch(" ".join(body[::block])):
        return None
    if expected is not None and any(expected[nm] != c for nm, c in zip(names, counts, strict=True)):
        return None
    # Every line at block position j must start with exactly that bone's name followed by a blank:
    # compare the bytes, then drop the names (and repeated blanks) so one numeric parse reads it all.
    keep = np.ones(len(buf), dtype=bool)
    keep[1:] &= ~(white[1:] & white[:-1])
    for j, name in enumerate(names, start=1):
        code = np.frombuffer(name.encode("ascii") + b" ", dtype=np.uint8)
        index = line_starts[j::block, None] + np.arange(len(code))
        if index[-1, -1] >= len(buf):
            return None
        window = buf[index]
        if not (np.all(window[:, :-1] == code[:-1]) and np.all(white[index[:, -1]])):
            return None
        keep[index[:, :-1]] = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            values = np.fromstring(buf[keep].tobytes(), dtype=float, sep=" ")
        except (ValueError, DeprecationWarning):
            return None
    width = 1 + sum(counts)
    if values.size != n * width or not np.all(np.isfinite(values)):
        return None
    values = values.reshape(n, width)
    frames = values[:, 0]
    if np.any(frames >= _MAX_FRAME):
        return None
    channels: dict[str, np.ndarray] = {}
    offset = 1
    for name, count in zip(names, counts, strict=True):
        channels[name] = values[:, offset:offset + count].copy()
        offset += count
    return frames.astype(np.int64), channels


def _parse_body_slow(body: list[str], body_start: int, expected: dict[str, int] | None,
                     path, unit: str, comments: list[str], keywords: set[str]
                     ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Line-by-line parser: any subset of bones per frame, exact error lines."""
    frames: list[int] = []
    rows: list[dict[str, list[float]]] = []
    dof: dict[str, int] = dict(expected) if expected is not None else {}
    order: list[str] = []

    def fail(number: int, message: str) -> MocapFormatError:
        err = MocapFormatError(path, number, message)
        err.partial = AmcMotion(*_assemble(frames, rows, order, dof), unit,
                                ":FULLY-SPECIFIED" in keywords, comments, None,
                                str(path) if path else None)
        return err

    for index, raw in enumerate(body):
        number = body_start + index + 1
        parts = raw.split()
        if not parts:
            continue
        if parts[0].startswith("#"):
            continue
        if _INT_LINE.fullmatch(raw):
            if len(parts[0].lstrip("0")) > 18:  # int64, and int() refuses > 4300 digits
                raise fail(number, f"frame number {parts[0][:40]!r} is too large")
            frames.append(int(parts[0]))
            rows.append({})
            continue
        if not frames:
            raise fail(number, f"expected a frame number, got {raw.strip()[:40]!r}")
        name = parts[0]
        if expected is not None and name not in expected:
            raise fail(number, f"unknown bone {name!r} (not in the skeleton)")
        if name in rows[-1]:
            raise fail(number, f"bone {name!r} appears twice in frame {frames[-1]}")
        count = dof.get(name, len(parts) - 1)
        try:
            values = parse_floats(parts[1:], path, number, f"bone {name!r}", count)
        except MocapFormatError as exc:
            raise fail(number, exc.reason) from None
        if name not in dof:
            dof[name] = count
        if name not in order:
            order.append(name)
        rows[-1][name] = values
    return _assemble(frames, rows, order, dof)


def _assemble(frames: list[int], rows: list[dict[str, list[float]]], order: list[str],
              dof: dict[str, int]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    channels: dict[str, np.ndarray] = {}
    for name in order:
        arr = np.full((len(frames), dof[name]), np.nan)
        for i, row in enumerate(rows):
            if name in row:
                arr[i] = row[name]
        channels[name] = arr
    return np.asarray(frames, dtype=np.int64), channels


def format_amc(motion: AmcMotion) -> str:
    """AMC text for ``motion``; floats are written with ``repr`` so that reading back is lossless."""
    out = list(motion.comments)
    if motion.fully_specified:
        out.append(":FULLY-SPECIFIED")
    out.append(":RADIANS" if motion.angle_unit == "rad" else ":DEGREES")
    cols = [(name, values.tolist(), np.isnan(values).any(axis=1).tolist())
            for name, values in motion.channels.items()]
    for i, frame in enumerate(motion.frames.tolist()):
        out.append(str(frame))
        for name, values, absent in cols:
            if not absent[i]:
                out.append(" ".join([name, *map(repr, values[i])]))
    return "\n".join(out) + "\n"


def write_amc(motion: AmcMotion, path: str | Path) -> None:
    """Write ``motion`` as an AMC file."""
    Path(path).write_text(format_amc(motion), encoding="utf-8")
