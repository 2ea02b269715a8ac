"""The ZeroMQ wire protocol: topics, message schema, and the records they carry.

Every message on the data socket is multipart ``[topic, payload]``: ``topic`` is ASCII (subscribe
by prefix, as with Pupil Capture's network API), ``payload`` is UTF-8 JSON with ``"schema"`` set
to :data:`SCHEMA_VERSION`. Every message the daemon sends carries its ``session`` (an id drawn
when the daemon starts: a new one means a restart) and ``topic_seq`` (its number among its
topic's messages in that session, from 0, contiguous: a gap is loss on that topic). Every angle
message carries the frame's sequence number ``seq`` (contiguous on ``angles.clean``), its capture
timestamp ``capture_time`` (source clock, seconds) and ``publish_time`` (the daemon's wall clock,
seconds since the epoch, when it was built), so a subscriber can detect loss and measure latency.
See docs/protocol.md.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from mocapfilter.replay.frames import (  # noqa: F401 (re-exported: part of the protocol)
    SCHEMA_VERSION,
    TOPIC_RAW,
    FrameBlock,
    RawFrame,
    SourceEvent,
    json_number,
    raw_payload,
)

TOPIC_CLEAN = "angles.clean"  # one per frame, in order, contiguous seq, LATENCY frames later
TOPIC_STATUS = "status"  # heartbeat, about 1 Hz
TOPIC_EVENT = "event"  # source connected / lost / ended, recording started / stopped
TOPICS = (TOPIC_RAW, TOPIC_CLEAN, TOPIC_STATUS, TOPIC_EVENT)
SIDES = ("left", "right")


@dataclass(frozen=True)
class CleanFrame:
    """The cleaned output for one frame on the daemon's uniform 30-fps grid."""

    seq: int  # contiguous output sequence number
    capture_time: float
    left: float
    right: float
    raw_left: float  # NaN = missing
    raw_right: float
    filled_left: bool  # True where the cleaner made the value up: the raw sample was missing,
    # or it was seen and the despiking rejected it as a spike (raw_left says what came in)
    filled_right: bool
    received_time: float  # daemon wall clock when the frame arrived (for the latency figure)


def encode(topic: str, payload: dict[str, Any], session: str | None = None,
           topic_seq: int = 0) -> list[bytes]:
    """``[topic, json]`` frames for a multipart send; adds the schema version (and, from the
    daemon, its ``session`` and the message's ``topic_seq``).

    orjson: shortest round-trip floats like ``repr``, ~15x faster than the json module, which
    matters at 20,000 frames/s of replay (it writes non-finite floats as null, as the schema says).
    """
    head: dict[str, Any] = {"schema": SCHEMA_VERSION}
    if session is not None:
        head.update(session=session, topic_seq=topic_seq)
    return [topic.encode("ascii"), orjson.dumps(head | payload)]


def decode(frames: list[bytes]) -> tuple[str, dict[str, Any]]:
    """Inverse of :func:`encode`; raises ValueError on anything that is not a valid message."""
    if len(frames) != 2:
        raise ValueError(f"expected a 2-part message [topic, json], got {len(frames)} parts")
    topic = frames[0].decode("ascii")
    try:
        payload = orjson.loads(frames[1])
    except orjson.JSONDecodeError as exc:
        raise ValueError(f"message on {topic!r} is not JSON: {exc}") from None
    if not isinstance(payload, dict) or payload.get("schema") != SCHEMA_VERSION:
        raise ValueError(f"message on {topic!r} has no schema {SCHEMA_VERSION} JSON object")
    return topic, payload


def clean_payload(frame: CleanFrame, publish_time: float | None = None) -> dict[str, Any]:
    now = publish_time if publish_time is not None else time.time()
    return {
        "seq": frame.seq,
        "capture_time": frame.capture_time,
        "publish_time": now,
        "latency": now - frame.received_time,
        "left": {"angle": json_number(frame.left), "raw": json_number(frame.raw_left),
                 "filled": frame.filled_left},
        "right": {"angle": json_number(frame.right), "raw": json_number(frame.raw_right),
                  "filled": frame.filled_right},
    }


# The daemon's hot path: the same bytes as ``encode(topic, raw_payload(...), session,
# topic_seq)[1]`` (and ``clean_payload``), written from a template instead of a dict per message
# (2.3x faster a message here). orjson writes a float as repr does unless repr has an exponent
# (1e-05 against 1e-5), so those few go through orjson; a non-finite float is null, as
# json_number makes it. The session id is hex: it needs no JSON escaping.
_dumps = orjson.dumps
_INF = math.inf
_RAW = ('{"schema":%d,"session":"%s","topic_seq":%d,"seq":%d,"capture_time":%s,'
        '"publish_time":%s,"left":{"angle":%s,"confidence":%s},'
        '"right":{"angle":%s,"confidence":%s}}')
_CLEAN = ('{"schema":%d,"session":"%s","topic_seq":%d,"seq":%d,"capture_time":%s,'
          '"publish_time":%s,"latency":%s,"left":{"angle":%s,"raw":%s,"filled":%s},'
          '"right":{"angle":%s,"raw":%s,"filled":%s}}')


def _value(x: Any) -> str:
    """orjson's text for what json_number makes of ``x`` (an angle or a confidence)."""
    if type(x) is not float:
        x = json_number(x)
        if x is None:
            return "null"
    if x != x or x == _INF or x == -_INF:
        return "null"
    text = repr(x)
    return text if "e" not in text else _dumps(x).decode()


def _number(x: Any) -> str:
    """orjson's text for ``x`` as it is (a time)."""
    if type(x) is float and x - x == 0.0:  # finite
        text = repr(x)
        if "e" not in text:
            return text
    return _dumps(x).decode()


def raw_message(frame: RawFrame, publish_time: float, session: str, topic_seq: int) -> bytes:
    """The ``angles.raw`` payload bytes of ``frame``, sent at ``publish_time``."""
    return (_RAW % (SCHEMA_VERSION, session, topic_seq, frame.seq, _number(frame.capture_time),
                    _number(publish_time), _value(frame.left), _value(frame.left_confidence),
                    _value(frame.right), _value(frame.right_confidence))).encode()


def _row_tokens(columns: list[np.ndarray]) -> Iterator[tuple[bytes, ...]]:
    """Per row, orjson's text of each column's value (null where not finite): one orjson call
    and one split for a whole block, the same text as orjson gives each float alone."""
    flat = np.column_stack(columns).ravel() if len(columns[0]) else np.zeros(0)
    tokens = orjson.dumps(flat, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
    return zip(*[iter(tokens)] * len(columns), strict=True)


def _block_template(template: str, session: str, publish_time: float) -> bytes:
    """``template`` with the fields common to a block's messages (schema, session, publish time)
    filled in and the rest left as ``%d``/``%s`` (a session id is hex: nothing to escape)."""
    return (template.replace("%d", str(SCHEMA_VERSION), 1)
            .replace('"session":"%s"', f'"session":"{session}"', 1)
            .replace('"publish_time":%s', '"publish_time":' + _number(publish_time), 1)).encode()


def raw_messages(block: FrameBlock, publish_time: float, session: str, first: int) -> list[bytes]:
    """The ``angles.raw`` payloads of a block's frames, the first with ``topic_seq`` ``first``:
    each the bytes :func:`raw_message` gives its frame."""
    template = _block_template(_RAW, session, publish_time)
    rows = _row_tokens([block.capture_time, block.left, block.left_confidence, block.right,
                        block.right_confidence])
    return [template % (k, seq, *row)
            for k, seq, row in zip(itertools.count(first), block.seq.tolist(), rows)]


def clean_messages(first: int, cleaned: list[list[float]], grid: list[tuple[float, ...]],
                   publish_time: float, session: str, first_topic_seq: int) -> list[bytes]:
    """The ``angles.clean`` payloads of cleaned frames ``first``, ``first + 1``, ... (``grid``:
    each one's capture time, raw left, raw right, received time and filled flags), the first with
    ``topic_seq`` ``first_topic_seq``: each the bytes ``encode(TOPIC_CLEAN, clean_payload(frame,
    publish_time), session, k)[1]`` gives, built for the whole block at once."""
    if not cleaned:
        return []
    template = _block_template(_CLEAN, session, publish_time)
    angles = np.asarray(cleaned, dtype=np.float64).reshape(-1, 2)
    capture, raw_left, raw_right, received, filled_left, filled_right = \
        np.asarray(grid, dtype=np.float64).reshape(-1, 6).T
    rows = _row_tokens([capture, publish_time - received, angles[:, 0], raw_left, angles[:, 1],
                        raw_right])
    flag = (b"false", b"true")
    return [template % (k, seq, t, latency, left, raw_l, flag[fill_l], right, raw_r, flag[fill_r])
            for k, seq, (t, latency, left, raw_l, right, raw_r), fill_l, fill_r
            in zip(itertools.count(first_topic_seq), range(first, first + len(cleaned)), rows,
                   (filled_left > 0).tolist(), (filled_right > 0).tolist(), strict=False)]


def clean_from_payload(payload: dict[str, Any]) -> CleanFrame:
    """A subscriber's view of an ``angles.clean`` message as a :class:`CleanFrame`."""

    def val(x: Any) -> float:
        return math.nan if x is None else float(x)

    return CleanFrame(int(payload["seq"]), float(payload["capture_time"]),
                      val(payload["left"]["angle"]), val(payload["right"]["angle"]),
                      val(payload["left"]["raw"]), val(payload["right"]["raw"]),
                      bool(payload["left"]["filled"]), bool(payload["right"]["filled"]),
                      float(payload["publish_time"]) - float(payload.get("latency", 0.0)))
