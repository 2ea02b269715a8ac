"""Benchmark: read every AMC trial of CMU subject 79 and extract both elbows; prints a table.

    .venv/bin/python bench/bench_io.py [--repeat 5] [--cmu ../shared/data/cmu]

Goal (foundation issue): at least 50,000 frames/s on the 2-core development machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from mocapfilter.skeleton.amc import read_amc  # noqa: E402
from mocapfilter.skeleton.angles import elbows_from_amc  # noqa: E402
from mocapfilter.skeleton.asf import read_asf  # noqa: E402


def run_once(files: list[Path], subject_asf: Path) -> tuple[int, float]:
    start = time.perf_counter()
    skeleton = read_asf(subject_asf)
    frames = 0
    for path in files:
        motion = read_amc(path, skeleton, fps=60.0)
        angles = elbows_from_amc(motion, skeleton)
        frames += len(angles["left"])
    return frames, time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cmu", type=Path, default=ROOT.parent / "shared" / "data" / "cmu")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    files = sorted((args.cmu / "79").glob("*.amc"))
    if not files:
        print(f"no AMC files under {args.cmu / '79'}", file=sys.stderr)
        return 1
    size = sum(p.stat().st_size for p in files) / 1e6
    runs = [run_once(files, args.cmu / "79" / "79.asf") for _ in range(args.repeat)]
    frames = runs[0][0]
    times = [t for _, t in runs]
    print(f"AMC read + both elbows, CMU subject 79: {len(files)} trials, {frames} frames, "
          f"{size:.1f} MB, {args.repeat} runs")
    print(f"| {'run':<8} | {'seconds':>8} | {'frames/s':>10} | {'MB/s':>6} |")
    print(f"|{'-' * 10}|{'-' * 10}|{'-' * 12}|{'-' * 8}|")
    for label, t in (("first", times[0]), ("median", statistics.median(times)),
                     ("best", min(times))):
        print(f"| {label:<8} | {t:8.3f} | {frames / t:10,.0f} | {size / t:6.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
