"""Elbow-angle streams from any supported file: AMC (+ASF), BVH, Kinect v2 CSV, angle-stream CSV.

The one entry point the command line and the daemon use to turn a motion file into an
:class:`AngleStream` at the pipeline rate, so every consumer resamples the same way.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.anglestream import AngleStream, read_angle_csv
from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.resample import check_fps, resample

log = logging.getLogger(__name__)

KINDS = ("amc", "bvh", "kinect", "angles")


def detect_kind(path: str | Path) -> str:
    """``amc``, ``bvh``, or for ``.csv`` files ``angles`` (header row) or ``kinect`` (numeric rows)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".amc", ".bvh"):
        return suffix[1:]
    if suffix in (".csv", ".txt"):
        with open(path, encoding="utf-8", errors="replace") as handle:
            first = handle.readline().lstrip("\ufeff").strip()
        return "angles" if first.startswith("frame") else "kinect"
    raise MocapFormatError(path, None, f"unknown file type {suffix!r}: expected .amc, .bvh or .csv")


def find_asf(amc_path: str | Path) -> Path | None:
    """The single ASF beside an AMC (the CMU layout), if exactly one exists."""
    found = sorted(Path(amc_path).parent.glob("*.asf"))
    return found[0] if len(found) == 1 else None


Arms = dict[str, "tuple[str, str, str] | None"]  # side -> a BVH's (shoulder, elbow, wrist) joints


def native_stream(path: str | Path, asf: str | Path | None = None, fps: float | None = None,
                  kind: str | None = None, arms: Arms | None = None) -> AngleStream:
    """The elbow angles of ``path`` at the file's own rate.

    ``fps`` is needed for AMC (the format has no rate) unless the CMU ``index.csv`` is found beside
    the data; for other formats it overrides the file's rate. Every rate, given or read, must be
    within resample.FPS_RANGE. ``arms`` names a BVH's arm joints (default: found by name; a BVH
    with no arm found is an error that lists its joints).
    """
    kind = kind or detect_kind(path)
    if fps is not None:
        fps = check_fps(fps, path, None, "--fps")
    if kind == "amc":
        return _amc_stream(Path(path), asf, fps)
    if kind == "bvh":
        from mocapfilter.skeleton.bvh import elbows_from_bvh, read_bvh, resolve_arms

        bvh = read_bvh(path)
        angles = elbows_from_bvh(bvh, resolve_arms(bvh, arms, path))
        return AngleStream.from_angles(angles["left"], angles["right"], fps or bvh.fps)
    if kind == "kinect":
        from mocapfilter.skeleton.kinect import kinect_elbows, read_kinect_csv

        rec = read_kinect_csv(path)
        angles = kinect_elbows(rec)
        rate = fps or check_fps(rec.fps if len(rec) > 1 else 30.0, path, None, "the timestamps")
        frame = np.rint(rec.time * rate).astype(np.int64)
        return AngleStream(frame, rec.time, angles["left"], angles["right"], rate,
                           angles["left_confidence"], angles["right_confidence"])
    if kind == "angles":
        stream = read_angle_csv(path)
        if fps:
            stream.fps = fps
        return stream
    raise ValueError(f"unknown kind {kind!r}; expected one of {KINDS}")


def _amc_stream(path: Path, asf: str | Path | None, fps: float | None) -> AngleStream:
    from mocapfilter.skeleton.amc import read_amc
    from mocapfilter.skeleton.angles import ELBOW_BONE, elbows_from_amc
    from mocapfilter.skeleton.asf import read_asf
    from mocapfilter.skeleton.cmu import cmu_fps

    asf = asf or find_asf(path)
    if asf is None:
        raise MocapFormatError(path, None, "an AMC file needs its skeleton: pass --asf FILE.asf")
    if fps is None:
        fps = cmu_fps(path)
        if fps is None:
            raise MocapFormatError(path, None, "AMC files store no frame rate and this trial is "
                                   "not in a CMU index.csv: pass --fps")
        fps = check_fps(fps, path, None, "the CMU index.csv")
        log.info("%s: %g fps from the CMU index", path.name, fps)
    skeleton = read_asf(asf)
    motion = read_amc(path, skeleton, fps)
    if not any(bone in motion.channels for bone in ELBOW_BONE.values()):
        raise MocapFormatError(path, None, f"no elbow bone ({', '.join(ELBOW_BONE.values())}) in "
                               f"the motion; its bones are: {', '.join(motion.channels)}")
    angles = elbows_from_amc(motion, skeleton)
    return AngleStream.from_angles(angles["left"], angles["right"], fps)


def to_rate(stream: AngleStream, fps: float) -> AngleStream:
    """``stream`` on a uniform grid at ``fps``; dropped frames (frame-number jumps) become missing.

    This is the only place a stream changes rate; it uses :func:`mocapfilter.skeleton.resample.resample`.
    """
    frame = stream.frame - stream.frame[0] if len(stream) else stream.frame
    n = int(frame[-1]) + 1 if len(stream) else 0
    grid = np.full((n, 4), np.nan)
    values = [stream.left, stream.right,
              stream.left_confidence if stream.left_confidence is not None else np.ones(len(stream)),
              stream.right_confidence if stream.right_confidence is not None else np.ones(len(stream))]
    grid[frame] = np.stack(values, axis=-1)
    if stream.fps != fps:
        grid = resample(grid, stream.fps, fps)
    start = float(stream.time[0]) if len(stream) else 0.0
    has_conf = stream.left_confidence is not None
    conf = (np.nan_to_num(grid[:, 2]), np.nan_to_num(grid[:, 3])) if has_conf else (None, None)
    out = AngleStream.from_angles(grid[:, 0], grid[:, 1], fps, *conf)
    out.time = out.time + start
    return out
