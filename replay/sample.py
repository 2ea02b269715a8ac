"""The bundled sample session: the project's own walk, corrupted like a cheap depth camera would.

Generated (deterministically, from a seed) by the corruption simulator from the parametric gait
model fitted to the CMU walks (skeleton.gait): no recorded data ships. ``python -m replay.sample``
rewrites ``replay/data/sample_session.jsonl``; a test checks the shipped file is what this gives.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mocapfilter.models.corruption import Corruption, corrupt
from mocapfilter.replay.capture import CaptureWriter
from mocapfilter.replay.frames import RawFrame
from mocapfilter.replay.source import SAMPLE_SESSION
from mocapfilter.skeleton.bvh import elbows_from_bvh
from mocapfilter.skeleton.gait import walk_bvh

SECONDS, SOURCE_FPS, SEED = 20.0, 120.0, 7
OCCLUSION = (6.0, 7.0)  # s: the right arm goes behind the body for one second


def sample_frames() -> list[RawFrame]:
    """20 s of walking at 30 fps: jitter, short dropouts, one 1-s occlusion of the right arm."""
    walk = walk_bvh(seconds=SECONDS, fps=SOURCE_FPS, seed=SEED)
    elbows = elbows_from_bvh(walk)
    clean = np.column_stack([elbows["left"], elbows["right"]])
    recipe = Corruption(jitter_sigma=1.0, gap_start_prob=0.01, gap_mean=12.0, gap_max=40)
    take = corrupt(clean, SOURCE_FPS, recipe, np.random.default_rng(SEED))
    raw = take.raw.copy()
    t = np.arange(len(raw)) / take.fps
    raw[(t >= OCCLUSION[0]) & (t < OCCLUSION[1]), 1] = np.nan
    frames = []
    for k, (left, right) in enumerate(raw):
        conf = (0.0 if np.isnan(left) else 0.9, 0.0 if np.isnan(right) else 0.9)
        frames.append(RawFrame(k, round(k / take.fps, 6), round(float(left), 4),
                               round(float(right), 4), *conf))
    return frames


def write_sample(path: Path = SAMPLE_SESSION) -> Path:
    path.unlink(missing_ok=True)
    writer = CaptureWriter(path)
    for frame in sample_frames():
        writer.write(frame, publish_time=frame.capture_time)
    writer.close()
    return path


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, default=SAMPLE_SESSION)
    print(write_sample(parser.parse_args().write))
