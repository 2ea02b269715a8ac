"""JSONL captures of the daemon's ``angles.raw`` topic: one message per line, flushed per line.

A capture is what the ``jsonl`` plugin or the control socket's ``record_start`` writes, and what
``mocapfilter replay capture.jsonl`` plays back. Each line is the JSON payload of one message (the
daemon's schema, see docs/protocol.md); lines of other topics, if present, carry ``"topic"`` and
are skipped on replay.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from mocapfilter.replay.frames import SCHEMA_VERSION, TOPIC_RAW, RawFrame, raw_payload
from mocapfilter.skeleton.anglestream import MAX_FRAME as MAX_SEQ
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.resample import FPS_RANGE, MAX_GAP_S


class CaptureWriter:
    """Append raw frames to a JSONL file, flushed per frame (a kill loses nothing written).

    ``file``: an already open binary file to write to instead (the daemon creates recordings
    itself, see daemon/recordings.py); ``path`` then only names it.
    """

    def __init__(self, path: str | Path, file: BinaryIO | None = None) -> None:
        self.path = Path(path)
        if file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            file = open(self.path, "ab")  # noqa: SIM115 - closed in close()
        self._file: BinaryIO | None = file
        self.frames = 0

    def write(self, frame: RawFrame, publish_time: float | None = None) -> None:
        self.write_payload({"topic": TOPIC_RAW, "schema": SCHEMA_VERSION,
                            **raw_payload(frame, publish_time)})

    def write_payload(self, payload: dict[str, Any]) -> None:
        if self._file is None:
            raise ValueError(f"capture {self.path} is closed")
        self._file.write(json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
                         + b"\n")
        self._file.flush()
        self.frames += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _angle(side: Any, path: Path, line: int, name: str) -> tuple[float, float]:
    if not isinstance(side, dict):
        raise MocapFormatError(path, line, f"expected an object for {name!r}")
    angle, conf = side.get("angle"), side.get("confidence", 1.0)
    for what, value in (("angle", angle), ("confidence", conf)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise MocapFormatError(path, line, f"{name}.{what} must be a number or null")
    return (math.nan if angle is None else float(angle), 0.0 if conf is None else float(conf))


def parse_capture_line(text: str, path: Path, line: int) -> RawFrame | None:
    """One line -> a RawFrame, or None for a line of another topic; bad lines raise."""
    try:
        payload = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MocapFormatError(path, line, f"not JSON: {exc.msg}") from None
    if not isinstance(payload, dict):
        raise MocapFormatError(path, line, "expected a JSON object per line")
    if payload.get("topic", TOPIC_RAW) != TOPIC_RAW:
        return None
    if payload.get("schema") != SCHEMA_VERSION:
        raise MocapFormatError(path, line, f"expected schema {SCHEMA_VERSION}, got "
                               f"{payload.get('schema')!r}")
    try:
        seq, t = payload["seq"], payload["capture_time"]
    except KeyError as exc:
        raise MocapFormatError(path, line, f"missing field {exc.args[0]!r}") from None
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < MAX_SEQ:
        raise MocapFormatError(path, line, f"seq must be an integer in 0..{MAX_SEQ - 1}")
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise MocapFormatError(path, line, "capture_time must be a finite number")
    left, lc = _angle(payload.get("left"), path, line, "left")
    right, rc = _angle(payload.get("right"), path, line, "right")
    return RawFrame(seq, float(t), left, right, lc, rc)


def read_capture(path: str | Path) -> Iterator[RawFrame]:
    """Frames of a capture, lazily; a bad line raises MocapFormatError after the good ones.

    Frame numbers and capture times must increase from frame to frame, by at most
    :data:`MAX_GAP_S` of time (a longer jump, or one back, is a broken clock: replaying it would
    hang or invent hours of missing frames)."""
    path = Path(path)
    last: tuple[int, RawFrame] | None = None  # (line, frame) of the frame before
    with open(path, "rb") as handle:
        for number, raw in enumerate(handle, start=1):
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise MocapFormatError(path, number, f"not UTF-8 text: {exc.reason}") from None
            if not text.strip():
                continue
            frame = parse_capture_line(text, path, number)
            if frame is None:
                continue
            if last is not None:
                _check_step(path, number, last, frame)
            last = (number, frame)
            yield frame


def _check_step(path: Path, line: int, last: tuple[int, RawFrame], frame: RawFrame) -> None:
    before_line, before = last
    if frame.seq <= before.seq:
        raise MocapFormatError(path, line, f"seq {frame.seq} does not increase (line {before_line}: "
                                           f"seq {before.seq})")
    step = frame.capture_time - before.capture_time
    if not step > 0:
        raise MocapFormatError(path, line, f"capture_time {frame.capture_time!r} does not increase "
                                           f"(line {before_line}: {before.capture_time!r})")
    if step > MAX_GAP_S:
        raise MocapFormatError(path, line, f"capture_time jumps by {step:g} s from line "
                                           f"{before_line}: more than {MAX_GAP_S:g} s is a clock "
                                           "error, not dropped frames")
    if frame.seq - before.seq > step * FPS_RANGE[1] + 1:
        raise MocapFormatError(path, line, f"seq jumps by {frame.seq - before.seq} in {step:g} s "
                                           f"from line {before_line}: more frames than "
                                           f"{FPS_RANGE[1]:g} fps allow")
