"""Benchmark: the skeleton stage per frame on the Bonn RGB-D excerpt (640x480); prints a table.

    .venv/bin/python bench/bench_pose.py [--frames 150] [--threads 2] [--repeat 1] [--accuracy]

Stages: PNG decode (colour + 16-bit depth), detector, landmark model (crop, inference, heatmap refine,
mask warp), lift (depth sampling, bone checks, angles). The live pipeline runs the detector only when
tracking is lost, so it is timed twice: per call inside the pipeline, and on every frame on its own
(its true cost when tracking fails). The reference, run before every frame: one bare onnxruntime
call of the plain landmark model (``pose_landmark_full.onnx``, same threads); ratios are its median
over a stage's. Goal: the whole stage keeps up with 30 fps on the 2-core machine. The models come
from models/pose/. ``--accuracy``: the shipped landmark model (half-resolution segmentation)
against the plain one on every frame: landmark differences, mask IoU in the image, elbow angles.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from mocapfilter.skeleton.lift import ArmLifter, Intrinsics  # noqa: E402
from mocapfilter.skeleton.pose import (  # noqa: E402
    FULL_LANDMARK_FILE,
    LMK_SIZE,
    PoseTracker,
    find_model_dir,
    onnx_session,
)

BONN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rgbd" / "bonn_crowd"
BONN_K = Intrinsics(542.822841, 542.576870, 315.593520, 237.756098)


def frames(limit: int) -> list[tuple[Path, Path]]:
    """(rgb, depth) paths from associations.txt, in time order."""
    lines = (BONN / "associations.txt").read_text().splitlines()
    pairs = [line.split() for line in lines if line and not line.startswith("#")]
    return [(BONN / p[1], BONN / p[3]) for p in pairs[:limit]]


def row(name: str, ms: list[float]) -> str:
    """Median, p99 and the rate that median allows; n says how many samples back it."""
    if not ms:
        return f"{name:<28} {'-':>8} {'-':>8} {'-':>8} {0:>6}"
    med, p99 = float(np.median(ms)), float(np.percentile(ms, 99))
    fps = 1000 / med if med > 0 else float("inf")
    return f"{name:<28} {med:8.2f} {p99:8.2f} {fps:8.1f} {len(ms):>6}"


def accuracy(pairs: list[tuple[Path, Path]], model_dir: Path, threads: int) -> None:
    """The shipped landmark model against the plain full one, frame by frame, each tracking."""
    trackers = [PoseTracker(model_dir=model_dir, threads=threads),
                PoseTracker(model_dir=model_dir, threads=threads, landmark_file=FULL_LANDMARK_FILE)]
    lifters = [ArmLifter(BONN_K), ArmLifter(BONN_K)]
    px, ious, angles = 0.0, [], {"left": [], "right": []}
    for rgb_path, depth_path in pairs:
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        poses = [t.track(bgr) for t in trackers]
        if poses[0] is None or poses[1] is None:
            continue
        px = max(px, float(np.abs(poses[0].landmarks - poses[1].landmarks).max()))
        masks = [p.mask >= 0.5 for p in poses]
        ious.append((masks[0] & masks[1]).sum() / max(1, (masks[0] | masks[1]).sum()))
        arms = [lf.lift(p.landmarks, p.visibility, p.mask, depth, 1 / 5000)
                for lf, p in zip(lifters, poses, strict=True)]
        for side in angles:
            angles[side].append((arms[0][side].angle, arms[1][side].angle))
    print(f"shipped vs full landmark model, {len(ious)} frames with a person: landmarks max diff "
          f"{px:.3g} px; mask IoU median {np.median(ious):.3f}, min {min(ious):.3f}")
    for side, pairs_ in angles.items():
        a = np.array(pairs_)
        both = np.isfinite(a).all(axis=1)
        d = np.abs(a[both, 0] - a[both, 1])
        print(f"{side} elbow: {both.sum()} angles in both, |diff| median {np.median(d):.3f} max "
              f"{d.max():.3f} deg; only shipped {int((np.isfinite(a[:, 0]) & ~np.isfinite(a[:, 1])).sum())}, "
              f"only full {int((~np.isfinite(a[:, 0]) & np.isfinite(a[:, 1])).sum())}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=1, help="passes over the excerpt")
    parser.add_argument("--accuracy", action="store_true", help="shipped vs plain landmark model")
    args = parser.parse_args()
    if not (BONN / "associations.txt").exists():
        sys.exit(f"{BONN} is absent")
    model_dir = find_model_dir(allow_shared=True)
    if args.accuracy:
        accuracy(frames(args.frames), model_dir, args.threads)
        return
    bare = onnx_session(model_dir / FULL_LANDMARK_FILE, args.threads)
    feed = {"input_1": np.random.default_rng(0).random((1, LMK_SIZE, LMK_SIZE, 3), np.float32)}
    tracker = PoseTracker(model_dir=model_dir, threads=args.threads)
    lifter = ArmLifter(BONN_K)
    pairs = frames(args.frames)
    stages: dict[str, list[float]] = {k: [] for k in ("model", "decode", "detector", "landmark", "lift",
                                                      "total")}
    det_every: list[float] = []
    found = 0
    valid = {"left": [], "right": []}
    tracker.track(cv2.imread(str(pairs[0][0])))  # warm-up: first runs allocate
    tracker.reset()
    tracker.detector_runs = 0
    for _ in range(args.repeat):
        tracker.reset()
        for rgb_path, depth_path in pairs:
            t = time.perf_counter()
            bare.run(None, feed)
            stages["model"].append((time.perf_counter() - t) * 1000)
            t0 = time.perf_counter()
            bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
            depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000.0
            t1 = time.perf_counter()
            pose = tracker.track(bgr)
            t2 = time.perf_counter()
            if pose is not None:
                found += 1
                for side, arm in lifter.lift(pose.landmarks, pose.visibility, pose.mask, depth).items():
                    if np.isfinite(arm.angle):
                        valid[side].append(arm.angle)
            t3 = time.perf_counter()
            stages["decode"].append((t1 - t0) * 1000)
            if tracker.timings["detector"] > 0:
                stages["detector"].append(tracker.timings["detector"])
            stages["landmark"].append(tracker.timings["landmark"])
            stages["lift"].append((t3 - t2) * 1000)
            stages["total"].append((t3 - t0) * 1000)
    for bgr in [cv2.imread(str(p)) for p, _ in pairs]:
        t0 = time.perf_counter()
        tracker.detect(bgr)
        det_every.append((time.perf_counter() - t0) * 1000)

    n = len(pairs) * args.repeat
    print(f"models: {model_dir}   frames: {n} at 640x480   threads: {args.threads}")
    print(f"{'stage':<28} {'med ms':>8} {'p99 ms':>8} {'fps':>8} {'n':>6}")
    print(row("decode (rgb + depth PNG)", stages["decode"]))
    print(row("detector (when it ran)", stages["detector"]))
    print(row("detector (every frame)", det_every))
    print(row("landmark (crop+model+mask)", stages["landmark"]))
    print(row("lift (both arms)", stages["lift"]))
    print(row("total per frame", stages["total"]))
    print(row("bare full landmark model", stages["model"]))
    model = float(np.median(stages["model"]))
    print(f"ratios (bare model median / stage median): landmark {model / np.median(stages['landmark']):.2f}, "
          f"total {model / np.median(stages['total']):.2f} (PNG decode included)")
    mean_total = float(np.mean(stages["total"]))
    print(f"throughput (mean total): {1000 / mean_total:.1f} fps; people found in {found}/{n} frames; "
          f"detector ran {tracker.detector_runs} times")
    for side, angles in valid.items():
        if angles:
            print(f"{side} elbow: {len(angles)} valid, {min(angles):.1f}-{max(angles):.1f} deg "
                  f"(median {np.median(angles):.1f})")


if __name__ == "__main__":
    main()
