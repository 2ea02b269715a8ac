"""Batch cleaning of recorded files: angle-stream CSV, AMC (+ASF) and BVH, written back in kind.

The networks run at 30 fps: a file at another rate is resampled to 30 fps (skeleton.resample, the one
place rates change), cleaned, and the cleaned curve is resampled back to the file's rate. AMC and BVH
keep every channel except the elbows exactly; only the elbow flexion changes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocapfilter.models.inference import CleaningModel
from mocapfilter.skeleton.anglestream import AngleStream, write_angle_csv
from mocapfilter.skeleton.resample import PIPELINE_FPS, resample
from mocapfilter.skeleton.sources import detect_kind, find_asf, native_stream, to_rate


def clean_stream(model: CleaningModel, stream: AngleStream) -> AngleStream:
    """The cleaned stream on the 30-fps grid."""
    grid = to_rate(stream, PIPELINE_FPS)
    raw = np.stack([grid.left, grid.right], axis=1)
    cleaned = model.clean(raw).astype(float) if len(raw) else np.zeros((0, 2))
    out = AngleStream(grid.frame, grid.time, cleaned[:, 0], cleaned[:, 1], PIPELINE_FPS)
    return out


def back_to_rate(cleaned30: np.ndarray, fps: float, n: int) -> np.ndarray:
    """A cleaned 30-fps ``(m, 2)`` curve at ``fps`` for ``n`` source frames (the tail held)."""
    if n == 0:
        return np.zeros((0, 2))
    out = resample(cleaned30, PIPELINE_FPS, fps)[:n]
    if len(out) < n:
        out = np.concatenate([out, np.repeat(out[-1:], n - len(out), axis=0)])
    return out


def clean_file(model: CleaningModel, source: str | Path, output: str | Path,
               asf: str | Path | None = None, fps: float | None = None,
               kind: str | None = None) -> AngleStream:
    """Clean ``source`` into ``output`` (same format); returns the cleaned 30-fps stream."""
    source = Path(source)
    kind = kind or detect_kind(source)
    stream = native_stream(source, asf=asf, fps=fps, kind=kind)
    cleaned = clean_stream(model, stream)
    if kind in ("angles", "kinect"):
        write_angle_csv(cleaned, output)
    elif kind == "amc":
        _write_amc(source, Path(output), asf, stream, cleaned)
    elif kind == "bvh":
        _write_bvh(source, Path(output), stream, cleaned)
    return cleaned


def _curve(stream: AngleStream, cleaned: AngleStream) -> np.ndarray:
    return back_to_rate(np.stack([cleaned.left, cleaned.right], 1), stream.fps, len(stream))


def set_amc_elbows(motion, skeleton, curve: np.ndarray) -> None:
    """Write a flexion curve ``(n, 2)`` (deg) into the ``rx`` of lradius/rradius, in place.

    NaN entries keep the file's values; a frame where the bone was absent gets it back (at rest but
    for the elbow). Shared by ``mocapfilter clean`` and the ``amc`` plugin.
    """
    from mocapfilter.skeleton.angles import ELBOW_BONE

    for k, side in enumerate(("left", "right")):
        bone = ELBOW_BONE[side]
        if bone not in motion.channels:
            continue
        values = motion.channels[bone]
        known = np.isfinite(curve[:, k])
        values[known & np.isnan(values).all(axis=1)] = 0.0
        dof = skeleton.bones[bone].dof
        index = dof.index("rx") if "rx" in dof else 0
        flexion = curve[known, k]
        values[known, index] = np.radians(flexion) if motion.angle_unit == "rad" else flexion


def set_bvh_elbows(bvh, curve: np.ndarray) -> None:
    """Write a flexion curve ``(n, 2)`` (deg) into a BVH's elbow joints, in place.

    NaN entries keep the file's values. Shared by ``mocapfilter clean`` and the ``bvh`` plugin.
    """
    from mocapfilter.skeleton.bvh import find_arm
    from mocapfilter.skeleton.elbow_edit import set_elbow

    for k, side in enumerate(("left", "right")):
        arm = find_arm(bvh, side)
        if arm is None:
            continue
        cols = bvh.channel_index(arm[1])
        unknown = ~np.isfinite(curve[:, k])
        before = bvh.motion[unknown, cols].copy()
        set_elbow(bvh, side, np.where(unknown, 0.0, curve[:, k]))
        bvh.motion[unknown, cols] = before


def _write_amc(source: Path, output: Path, asf: str | Path | None, stream: AngleStream,
               cleaned: AngleStream) -> None:
    from mocapfilter.skeleton.amc import read_amc, write_amc
    from mocapfilter.skeleton.asf import read_asf

    skeleton = read_asf(asf or find_asf(source))
    motion = read_amc(source, skeleton)
    set_amc_elbows(motion, skeleton, _curve(stream, cleaned))
    write_amc(motion, output)


def _write_bvh(source: Path, output: Path, stream: AngleStream, cleaned: AngleStream) -> None:
    from mocapfilter.skeleton.bvh import read_bvh, write_bvh

    bvh = read_bvh(source)
    set_bvh_elbows(bvh, _curve(stream, cleaned))
    write_bvh(bvh, output)
