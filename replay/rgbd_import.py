"""Import a folder of colour + 16-bit depth PNGs (the TUM RGB-D / Bonn layout) as a session.

The folder holds ``rgb/*.png``, ``depth/*.png`` (uint16, registered to colour) and an
``associations.txt`` whose lines are ``rgb_time rgb_file depth_time depth_file`` (``#`` comments);
without it, ``rgb.txt`` and ``depth.txt`` (``time file`` per line) are paired by nearest timestamp,
as TUM's ``associate.py`` does. Colour is stored as JPEG q95 like a live recording (a 640x480
colour PNG takes ~15 ms to decode, a quarter of the frame budget of a replay at 30 fps), or with
``lossless_colour`` as the original PNG/JPEG bytes; depth is checked and stored raw (lossless). The
capture time of a frame is its colour timestamp.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mocapfilter.replay.session import SessionInfo, SessionWriter
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.lift import Intrinsics
from mocapfilter.skeleton.resample import MAX_GAP_S, check_fps

TUM_DEPTH_UNITS_PER_M = 5000.0  # TUM RGB-D and Bonn: depth PNG value / 5000 = metres
MAX_PAIR_GAP_S = 0.02  # nearest depth further than this from a colour frame: no pair


@dataclass(frozen=True)
class Pair:
    """One associated colour/depth pair; ``line`` is where it was listed (for error messages)."""

    time: float
    rgb: Path
    depth: Path
    source: Path
    line: int


def _rows(path: Path, fields: int) -> Iterator[tuple[int, list[str]]]:
    for number, text in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        text = text.strip()
        if not text or text.startswith("#"):
            continue
        parts = text.split()
        if len(parts) < fields:
            raise MocapFormatError(path, number, f"expected {fields} fields, got {len(parts)}: {text!r}")
        yield number, parts


def _time(path: Path, line: int, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise MocapFormatError(path, line, f"timestamp {text!r} is not a number") from None
    if not math.isfinite(value):
        raise MocapFormatError(path, line, f"timestamp {text!r} is not a finite number")
    return value


def _in_order(pairs: list[Pair]) -> list[Pair]:
    """``pairs`` if their times increase, by at most MAX_GAP_S; else an error naming the line."""
    for before, pair in zip(pairs, pairs[1:], strict=False):
        if not 0 < pair.time - before.time <= MAX_GAP_S:
            raise MocapFormatError(pair.source, pair.line, f"timestamp {pair.time!r} does not "
                                   f"follow {before.time!r} (line {before.line}): times must "
                                   f"increase, by at most {MAX_GAP_S:g} s")
    return pairs


def associations(folder: str | Path) -> list[Pair]:
    """The colour/depth pairs of a TUM/Bonn folder, in time order."""
    folder = Path(folder)
    assoc = folder / "associations.txt"
    if assoc.is_file():
        return _in_order([Pair(_time(assoc, n, p[0]), folder / p[1], folder / p[3], assoc, n)
                          for n, p in _rows(assoc, 4)])
    rgb_list, depth_list = folder / "rgb.txt", folder / "depth.txt"
    if not (rgb_list.is_file() and depth_list.is_file()):
        raise FileNotFoundError(f"{folder}: no associations.txt, and no rgb.txt + depth.txt to pair")
    depth_rows = [(_time(depth_list, n, p[0]), p[1]) for n, p in _rows(depth_list, 2)]
    if not depth_rows:
        raise MocapFormatError(depth_list, None, "lists no depth frames")
    depth_times = np.array([t for t, _ in depth_rows])
    pairs = []
    for n, p in _rows(rgb_list, 2):
        t = _time(rgb_list, n, p[0])
        i = int(np.argmin(np.abs(depth_times - t)))
        if abs(depth_times[i] - t) <= MAX_PAIR_GAP_S:
            pairs.append(Pair(t, folder / p[1], folder / depth_rows[i][1], rgb_list, n))
    return _in_order(pairs)


def _fps(pairs: list[Pair]) -> float:
    if len(pairs) < 2:
        return 30.0
    return check_fps(round(float(1.0 / np.median(np.diff([p.time for p in pairs]))), 3),
                     pairs[0].source, None, "the median step of its timestamps")


def _as_stored(data: bytes, rgb: np.ndarray) -> tuple[str, bytes]:
    """PNG and JPEG files are kept byte for byte; any other format is stored as a lossless PNG."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png", data
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg", data
    return "png", cv2.imencode(".png", rgb)[1].tobytes()


def import_rgbd(folder: str | Path, output: str | Path, intrinsics: Intrinsics,
                depth_units_per_m: float = TUM_DEPTH_UNITS_PER_M, fps: float | None = None,
                lossless_colour: bool = False, progress=None) -> int:
    """Write the folder's pairs to the session ``output``; returns the number of frames.

    A bad pair (missing or unreadable file, wrong type or size) raises MocapFormatError naming the
    list file and line; the frames before it are already in the session, which stays readable.
    """
    if not 0 < depth_units_per_m < math.inf:
        raise ValueError(f"--depth-units-per-m {depth_units_per_m!r}: expected a positive number "
                         "(TUM and Bonn: 5000)")
    if fps is not None:
        check_fps(fps, folder, None, "--fps")
    pairs = associations(folder)
    if not pairs:
        raise MocapFormatError(folder, None, "no colour/depth pairs to import")
    first = cv2.imread(str(pairs[0].rgb), cv2.IMREAD_COLOR)
    if first is None:
        raise MocapFormatError(pairs[0].source, pairs[0].line, f"cannot read colour {pairs[0].rgb}")
    height, width = first.shape[:2]
    info = SessionInfo(width=width, height=height, fps=fps or _fps(pairs),
                       depth_scale_m=1.0 / depth_units_per_m, intrinsics=intrinsics,
                       source=f"import:{Path(folder).name}")
    with SessionWriter(output, info) as writer:
        for seq, pair in enumerate(pairs):
            def bad(what: str, pair: Pair = pair) -> MocapFormatError:
                return MocapFormatError(pair.source, pair.line, what)

            try:
                data = pair.rgb.read_bytes()
                depth = cv2.imread(str(pair.depth), cv2.IMREAD_UNCHANGED)
            except OSError as exc:
                raise bad(f"cannot read {exc.filename}: {exc.strerror}") from None
            rgb = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if rgb is None or rgb.shape != (height, width, 3):
                raise bad(f"colour {pair.rgb} is not a {width}x{height} colour image")
            if depth is None or depth.dtype != np.uint16 or depth.shape != (height, width):
                what = "unreadable" if depth is None else f"{depth.dtype} {depth.shape}"
                raise bad(f"depth {pair.depth} must be uint16 {width}x{height}, registered to "
                          f"colour (got {what})")
            if lossless_colour:
                writer.write(seq, pair.time, None, depth, encoded_rgb=_as_stored(data, rgb))
            else:
                writer.write(seq, pair.time, rgb, depth)
            if progress is not None:
                progress(seq + 1, len(pairs))
        return writer.frames
