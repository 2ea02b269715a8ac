"""Recorded RGB-D sessions: one MCAP file per take, in Foxglove's standard message schemas.

Why MCAP and these schemas (docs/sessions.md has the longer answer): MCAP is an open, indexed,
self-describing log container with a Python reader and writer; a session opens as it is in Foxglove
(colour, depth and calibration display without a converter); it is written one chunk per frame and
flushed, so a kill or a crash loses at most the frame being written, and a truncated file still
streams up to the damage. depthai's own ``RecordMessage`` also writes MCAP, but with raw,
uncompressed frames (about 1.5 MB per colour + depth pair), one file per stream, and the stream
stopped before its queue drained loses the last frames; the colour MP4 of ``RecordVideo`` is
unreadable after a kill (its index is written at the end).

Layout of a session (all times are the source's capture clock, nanoseconds):

- metadata ``mocapfilter.session``: format version, fps, depth scale, size, source, written first;
- ``/camera/calibration``: ``foxglove.CameraCalibration`` (intrinsics of the colour camera), once;
- per frame, all with the frame's sequence number as the MCAP ``sequence``:
  ``/angles/raw`` (JSON, the daemon's raw angles, optional: an imported session has none),
  ``/camera/color`` (``foxglove.CompressedImage``: JPEG from the live camera, the original PNG
  bytes on import), ``/camera/depth`` (``foxglove.RawImage``, ``16UC1``, registered to the colour
  image, lossless; raw units times the depth scale are metres, 0 = no measurement).
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np
import orjson
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf import descriptor_pb2
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from mocapfilter.replay.frames import RawFrame
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.lift import Intrinsics
from mocapfilter.skeleton.resample import MAX_GAP_S, check_fps

FORMAT_VERSION = "1"
METADATA = "mocapfilter.session"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_COLOR = "/camera/color"
TOPIC_DEPTH = "/camera/depth"
TOPIC_ANGLES = "/angles/raw"
FRAME_ID = "color"  # the depth image is registered to the colour camera: one optical frame
DEPTH_ENCODING = "16UC1"
JPEG_QUALITY = 95
ANGLES_SCHEMA = {
    "type": "object", "title": "mocapfilter.RawAngles",
    "properties": {k: {"type": ["number", "null"]} for k in
                   ("capture_time", "left", "right", "left_confidence", "right_confidence")}
    | {"seq": {"type": "integer"}},
}
NAN = float("nan")
MAX_SIDE = 8192  # pixels: a larger image in the metadata is damage, not a camera
MAX_RECORD_BYTES = 256 << 20  # one MCAP record (a frame's chunk) at most: beyond is damage
META_CRC = "crc32"  # metadata key: CRC-32 of the other keys (MCAP checks chunks, not metadata)


def _meta_crc(meta: dict[str, str]) -> str:
    """The CRC-32 of a session's metadata (its other keys, sorted, as ``key=value`` lines)."""
    text = "\n".join(f"{k}={v}" for k, v in sorted(meta.items()) if k != META_CRC)
    return f"{zlib.crc32(text.encode()):08x}"


@dataclass(frozen=True)
class SessionInfo:
    """What a session says about itself: the camera's image size, rate, depth units, intrinsics."""

    width: int
    height: int
    fps: float
    depth_scale_m: float  # metres per raw depth unit (OAK: 0.001, TUM/Bonn: 1/5000)
    intrinsics: Intrinsics
    source: str = ""


@dataclass(frozen=True)
class SessionFrame:
    """One recorded frame: colour (BGR uint8), registered depth (uint16), the live raw angles if any."""

    seq: int
    capture_time: float
    rgb: np.ndarray
    depth: np.ndarray
    angles: RawFrame | None = None


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))


def _descriptor_set(message_class: Any) -> bytes:
    """The protobuf schema MCAP stores for a message type: its file and every file it imports."""
    files = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        files.file.append(proto)

    add(message_class.DESCRIPTOR.file)
    return files.SerializeToString()


def _stamp(message: Any, ns: int) -> None:
    message.timestamp.seconds, message.timestamp.nanos = divmod(ns, 1_000_000_000)


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class SessionWriter:
    """Write a session frame by frame; each frame is one flushed chunk (a kill loses at most it).

    ``file``: an already open binary file to write to instead (the daemon creates recordings
    itself, see daemon/recordings.py); ``path`` then only names it.
    """

    def __init__(self, path: str | Path, info: SessionInfo, jpeg_quality: int = JPEG_QUALITY,
                 file: BinaryIO | None = None) -> None:
        self.path, self.info, self.jpeg_quality = Path(path), info, int(jpeg_quality)
        if file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self.frames = 0
        self._file: BinaryIO | None = file
        self._mcap = Writer(self._file, chunk_size=1 << 30, compression=CompressionType.LZ4)
        self._mcap.start(profile="", library="mocapfilter")
        meta = {"format": FORMAT_VERSION, "fps": repr(float(info.fps)),
                "depth_scale_m": repr(float(info.depth_scale_m)), "width": str(info.width),
                "height": str(info.height), "source": info.source}
        self._mcap.add_metadata(METADATA, meta | {META_CRC: _meta_crc(meta)})
        ids = {name: self._mcap.register_schema(cls.DESCRIPTOR.full_name, "protobuf",
                                                _descriptor_set(cls))
               for name, cls in (("calib", CameraCalibration), ("color", CompressedImage),
                                 ("depth", RawImage))}
        angles_schema = self._mcap.register_schema("mocapfilter.RawAngles", "jsonschema",
                                                   orjson.dumps(ANGLES_SCHEMA))
        self._calib = self._mcap.register_channel(TOPIC_CALIBRATION, "protobuf", ids["calib"])
        self._color = self._mcap.register_channel(TOPIC_COLOR, "protobuf", ids["color"])
        self._depth = self._mcap.register_channel(TOPIC_DEPTH, "protobuf", ids["depth"])
        self._angles = self._mcap.register_channel(TOPIC_ANGLES, "json", angles_schema)
        self._mcap.flush()

    def _calibration(self, ns: int) -> None:
        k = self.info.intrinsics
        calib = CameraCalibration(frame_id=FRAME_ID, width=self.info.width, height=self.info.height,
                                  distortion_model="", K=[k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1],
                                  R=[1, 0, 0, 0, 1, 0, 0, 0, 1],
                                  P=[k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0])
        _stamp(calib, ns)
        self._mcap.add_message(self._calib, ns, calib.SerializeToString(), ns)

    def write(self, seq: int, capture_time: float, rgb: np.ndarray | None, depth: np.ndarray,
              angles: RawFrame | None = None, encoded_rgb: tuple[str, bytes] | None = None) -> None:
        """Append one frame: ``rgb`` BGR uint8 (JPEG-encoded here) or ``encoded_rgb`` = (format,
        bytes) kept as they are; ``depth`` uint16 registered to the colour image."""
        if self._file is None:
            raise ValueError(f"session {self.path} is closed")
        depth = np.asarray(depth)
        size = (self.info.height, self.info.width)
        if depth.dtype != np.uint16 or depth.shape != size:
            raise ValueError(f"frame {seq}: depth must be uint16 {size}, got {depth.dtype} {depth.shape}")
        if encoded_rgb is None:
            if rgb is None or rgb.shape != (*size, 3):
                raise ValueError(f"frame {seq}: colour must be BGR {size}, got "
                                 f"{None if rgb is None else rgb.shape}")
            ok, buf = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:
                raise ValueError(f"frame {seq}: colour image could not be JPEG-encoded")
            encoded_rgb = ("jpeg", buf.tobytes())
        ns = _ns(capture_time)
        if self.frames == 0:
            self._calibration(ns)
        if angles is not None:
            record = {"seq": seq, "capture_time": capture_time, "left": _num(angles.left),
                      "right": _num(angles.right), "left_confidence": _num(angles.left_confidence),
                      "right_confidence": _num(angles.right_confidence)}
            self._mcap.add_message(self._angles, ns, orjson.dumps(record), ns, seq)
        color = CompressedImage(frame_id=FRAME_ID, format=encoded_rgb[0], data=encoded_rgb[1])
        _stamp(color, ns)
        self._mcap.add_message(self._color, ns, color.SerializeToString(), ns, seq)
        raw = RawImage(frame_id=FRAME_ID, width=self.info.width, height=self.info.height,
                       encoding=DEPTH_ENCODING, step=2 * self.info.width,
                       data=depth.astype("<u2", copy=False).tobytes())
        _stamp(raw, ns)
        self._mcap.add_message(self._depth, ns, raw.SerializeToString(), ns, seq)
        self._mcap.flush()  # this frame's chunk is on disk before the next one starts
        self.frames += 1

    def close(self) -> None:
        """Write MCAP's summary and index (a session without them still replays)."""
        if self._file is None:
            return
        try:
            self._mcap.finish()
        finally:
            self._file.close()
            self._file = None

    def __enter__(self) -> SessionWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _decode_color(path: Path, seq: int, data: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise MocapFormatError(path, None, f"frame {seq}: the colour image cannot be decoded")
    return image


def _decode_depth(path: Path, seq: int, raw: RawImage) -> np.ndarray:
    if raw.encoding != DEPTH_ENCODING or len(raw.data) != 2 * raw.width * raw.height:
        raise MocapFormatError(path, None, f"frame {seq}: depth is not {DEPTH_ENCODING} "
                                           f"{raw.width}x{raw.height} ({len(raw.data)} bytes)")
    return np.frombuffer(raw.data, "<u2").reshape(raw.height, raw.width).astype(np.uint16)


def _angles(record: dict) -> RawFrame:
    def f(key: str) -> float:
        v = record.get(key)
        return NAN if v is None else float(v)

    return RawFrame(int(record["seq"]), float(record["capture_time"]), f("left"), f("right"),
                    f("left_confidence") if record.get("left") is not None else 0.0,
                    f("right_confidence") if record.get("right") is not None else 0.0)


class _Remaining:
    """A file whose ``read(n)`` never asks for more than the file still holds: a damaged length
    field (2**63 bytes) must not become an allocation of that size."""

    def __init__(self, file: BinaryIO) -> None:
        self._file = file
        self._left = file.seek(0, 2) - file.seek(0)

    def read(self, n: int = -1) -> bytes:
        data = self._file.read(self._left if n < 0 or n > self._left else n)
        self._left -= len(data)
        return data


class SessionReader:
    """Read a session: :attr:`info` at open, then :meth:`frames` streams the frames in order.

    Streaming, not the index: a session cut off by a kill has no index, and replays up to its last
    whole frame. Then, and for any damage, :meth:`frames` raises :class:`MocapFormatError` naming the
    file and the last good frame (``partial`` = the number of frames read). Damage is found, not
    replayed: every chunk's CRC (each frame is one) and the data section's are checked, and so are
    the metadata's own CRC, its values, and the frames' order and clock.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"no session {self.path}")
        self._file: BinaryIO | None = None
        self._topics: dict[int, str] = {}
        self.info = self._read_info()

    def _records(self) -> Iterator[Any]:
        """The file's records from the start, channels noted in ``_topics``; damage (truncation, bad
        CRC, garbage) as a MocapFormatError. Closes the file when done or closed."""
        self.close()
        self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        self._topics = {}
        try:
            reader = StreamReader(_Remaining(self._file), skip_magic=False, validate_crcs=True,
                                  record_size_limit=MAX_RECORD_BYTES)
            for rec in reader.records:
                if isinstance(rec, Channel):
                    self._topics[rec.id] = rec.topic
                yield rec  # a consumer's exceptions do not come back in here
        except InvalidMagic:
            raise MocapFormatError(self.path, None, "not an MCAP session (no MCAP magic at the "
                                                    "start)") from None
        except EndOfFile:
            raise MocapFormatError(self.path, None, "cut off mid-frame (the recording was killed "
                                                    "or crashed?)") from None
        except (McapError, ValueError, EOFError, struct.error, RuntimeError) as exc:
            # struct: a record cut short; RuntimeError: LZ4 on a damaged chunk
            raise MocapFormatError(self.path, None, f"damaged ({type(exc).__name__}: {exc})") from None
        finally:
            self.close()

    def _read_info(self) -> SessionInfo:
        records = self._records()
        meta: dict[str, str] | None = None
        try:
            for rec in records:
                if isinstance(rec, Metadata) and rec.name == METADATA:
                    meta = dict(rec.metadata)
                elif isinstance(rec, Message):
                    if meta is not None and self._topics.get(rec.channel_id) == TOPIC_CALIBRATION:
                        return self._info(meta, CameraCalibration.FromString(rec.data))
                    break
        finally:
            records.close()
        what = "no calibration message" if meta is not None else f"no {METADATA} metadata"
        raise MocapFormatError(self.path, None, f"not a mocapfilter session ({what} before the first "
                                                "frame)")

    def _info(self, meta: dict[str, str], calib: CameraCalibration) -> SessionInfo:
        try:
            if meta.get("format") != FORMAT_VERSION:
                raise ValueError(f"format {meta.get('format')!r}, this version reads {FORMAT_VERSION}")
            if META_CRC in meta and meta[META_CRC] != _meta_crc(meta):  # older sessions have none
                raise ValueError("its CRC does not match (damaged)")
            k = list(calib.K)
            info = SessionInfo(width=int(meta["width"]), height=int(meta["height"]),
                               fps=float(meta["fps"]), depth_scale_m=float(meta["depth_scale_m"]),
                               intrinsics=Intrinsics(k[0], k[4], k[2], k[5]),
                               source=meta.get("source", ""))
            check_fps(info.fps, self.path, None, "its metadata's fps")
            if not (0 < info.width <= MAX_SIDE and 0 < info.height <= MAX_SIDE):
                raise ValueError(f"image size {info.width}x{info.height} (1-{MAX_SIDE} pixels)")
            if not 0 < info.depth_scale_m < math.inf:
                raise ValueError(f"depth_scale_m {info.depth_scale_m!r} must be positive")
            if not all(math.isfinite(v) for v in k) or len(k) != 9:
                raise ValueError("the calibration's K is not 9 finite numbers")
            return info
        except MocapFormatError as exc:
            raise MocapFormatError(self.path, None, f"session metadata unusable: {exc.reason}"
                                   ) from None
        except (KeyError, ValueError, IndexError) as exc:
            raise MocapFormatError(self.path, None, f"session metadata unusable: {exc}") from None

    def frames(self) -> Iterator[SessionFrame]:
        """Every whole frame, in order; raises MocapFormatError after the last good one if damaged."""
        records = self._records()
        count, last_seq = 0, None
        last: tuple[int, float] | None = None  # (seq, capture time) of the frame before
        angles: dict[int, RawFrame] = {}
        color: tuple[int, bytes] | None = None
        try:
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    return
                except MocapFormatError as exc:
                    after = f"after frame {last_seq}" if last_seq is not None else "before any frame"
                    err = MocapFormatError(self.path, None, f"{exc.reason} {after}; the {count} "
                                                            "frames before it are intact")
                    err.partial = count
                    raise err from None
                if not isinstance(rec, Message):
                    continue
                topic = self._topics.get(rec.channel_id)
                if topic == TOPIC_ANGLES:
                    angles[rec.sequence] = _angles(orjson.loads(rec.data))
                elif topic == TOPIC_COLOR:
                    color = (rec.sequence, CompressedImage.FromString(rec.data).data)
                elif topic == TOPIC_DEPTH:
                    seq, time = rec.sequence, rec.log_time / 1e9
                    if color is None or color[0] != seq:
                        raise MocapFormatError(self.path, None, f"frame {seq}: depth without its colour")
                    if last is not None:
                        self._check_step(last, seq, time)
                    yield SessionFrame(seq, time, _decode_color(self.path, seq, color[1]),
                                       self._depth(seq, RawImage.FromString(rec.data)),
                                       angles.pop(seq, None))
                    color, last_seq, last, count = None, seq, (seq, time), count + 1
        finally:
            records.close()

    def _check_step(self, last: tuple[int, float], seq: int, time: float) -> None:
        """Frames come in order, on a clock that moves forward by at most MAX_GAP_S."""
        if seq <= last[0] or not 0 < time - last[1] <= MAX_GAP_S:
            raise MocapFormatError(self.path, None, f"frame {seq} at {time:.6f} s does not follow "
                                   f"frame {last[0]} at {last[1]:.6f} s (frames and their clock "
                                   f"must increase, by at most {MAX_GAP_S:g} s)")

    def _depth(self, seq: int, raw: RawImage) -> np.ndarray:
        if (raw.width, raw.height) != (self.info.width, self.info.height):
            raise MocapFormatError(self.path, None, f"frame {seq}: depth is {raw.width}x"
                                   f"{raw.height}, the session's images {self.info.width}x"
                                   f"{self.info.height}")
        return _decode_depth(self.path, seq, raw)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
