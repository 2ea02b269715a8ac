"""Benchmark: file I/O and `mocapfilter clean` end to end, each beside a reference in the same run.

    .venv/bin/python bench/bench_io.py [--repeat 3] [--frames 300000] [--base /tmp/base]
                                       [--rss-frames 300000 1000000] [--cmu ../shared/data/cmu]
                                       [--tables 1 2 3 4]

Tables (ratio first; the machine is shared, so only same-run ratios mean anything):
1. `mocapfilter clean` of an angle-stream CSV of --frames frames (30 fps, 5 % of the left arm
   missing), this checkout vs the checkout at --base (a worktree of an older commit with its own
   venv, e.g. `git worktree add /tmp/base 55b7061`), run alternately, whole processes.
2. Peak RSS of `mocapfilter clean` for each of --rss-frames: this checkout's default (the
   offline model) beside `--model default` (the live model, the same-run reference) and the
   ratio; and --base if given. Per frame: the slope between the smallest and largest size.
3. The CSV reader and writer vs numpy references on the same data: np.fromstring of the same
   text (the numbers only, no checks) and a plain repr writer with byte-identical output.
4. AMC read + both elbows for every trial of CMU subject 79 (goal: >= 50,000 frames/s) vs
   np.fromstring of the same numbers alone.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from mocapfilter.skeleton.amc import read_amc  # noqa: E402
from mocapfilter.skeleton.angles import elbows_from_amc  # noqa: E402
from mocapfilter.skeleton.anglestream import (  # noqa: E402
    AngleStream,
    format_angle_csv,
    read_angle_csv,
    write_angle_csv,
)
from mocapfilter.skeleton.asf import read_asf  # noqa: E402


def take(n: int, seed: int = 0) -> AngleStream:
    """A synthetic 30-fps take: two elbows with jitter, 5 % of the left samples missing."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    left = 60 + 40 * np.sin(t * 2) + rng.normal(0, 2, n)
    right = 50 + 30 * np.cos(t * 1.7) + rng.normal(0, 2, n)
    left[rng.random(n) < 0.05] = np.nan
    return AngleStream.from_angles(left, right, 30.0)


def run_clean(root: Path, src: Path, dst: Path, model: str | None = None) -> tuple[float, float]:
    """Seconds and peak RSS (MB) of one `mocapfilter clean` process of checkout ``root`` (with
    ``--model model`` if given)."""
    start = time.perf_counter()
    command = [str(root / ".venv" / "bin" / "mocapfilter"), "clean", str(src), "-o", str(dst)]
    proc = subprocess.Popen(command + (["--model", model] if model else []),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - start
    err = proc.stderr.read().decode() if proc.stderr else ""
    if status != 0:
        raise RuntimeError(f"{root}: clean failed: {err.strip()[-300:]}")
    return seconds, usage.ru_maxrss / 1024


def plain_writer(stream: AngleStream) -> str:
    """The reference writer: repr per value, one join per row (the format's definition)."""
    def fmt(x: float) -> str:
        return "" if x != x else repr(x)

    rows = ["frame,time,left,right"]
    for f, t, a, b in zip(stream.frame.tolist(), stream.time.tolist(), stream.left.tolist(),
                          stream.right.tolist(), strict=True):
        rows.append(f"{f},{fmt(round(t, 9))},{fmt(a)},{fmt(b)}")
    return "\n".join(rows) + "\n"


def timed(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def clean_table(args, folder: Path) -> None:
    src = folder / f"take{args.frames}.csv"
    write_angle_csv(take(args.frames), src)
    size = src.stat().st_size / 1e6
    print(f"1. mocapfilter clean of a {args.frames:,}-frame CSV ({size:.1f} MB), whole process, "
          f"{args.repeat} alternate runs each")
    if args.base is None:
        seconds = [run_clean(ROOT, src, folder / "out.csv")[0] for _ in range(args.repeat)]
        print(f"   this checkout: median {statistics.median(seconds):.2f} s (no --base: no ratio)")
        return
    new, old = [], []
    for _ in range(args.repeat):
        new.append(run_clean(ROOT, src, folder / "new.csv")[0])
        old.append(run_clean(args.base, src, folder / "old.csv")[0])
    ratios = [o / n for o, n in zip(old, new, strict=True)]
    print("| speed-up (base / this, per pair) | this checkout s | base s |")
    print("|---:|---:|---:|")
    print(f"| {statistics.median(ratios):.2f}x (pairs: {', '.join(f'{r:.2f}' for r in ratios)}) | "
          f"{statistics.median(new):.2f} | {statistics.median(old):.2f} |")


def rss_table(args, folder: Path) -> None:
    print(f"\n2. peak RSS of mocapfilter clean (MB; per frame: the slope between the sizes), "
          f"load average {os.getloadavg()[0]:.1f}")
    print("| checkout, model | " + " | ".join(f"{n:,} frames" for n in args.rss_frames)
          + " | bytes/frame |")
    print("|---|" + "---:|" * (len(args.rss_frames) + 1))
    paths = []
    for n in args.rss_frames:
        path = folder / f"rss{n}.csv"
        write_angle_csv(take(n, seed=1), path)
        paths.append(path)
    rows = [("this, default (offline)", ROOT, None), ("this, --model default (live)", ROOT, "default")]
    if args.base is not None:
        rows.append(("base, default", args.base, None))
    peaks = {label: [] for label, _, _ in rows}
    for p in paths:  # the models alternate at each size: the same minutes' load
        for label, root, model in rows:
            peaks[label].append(run_clean(root, p, folder / "rss_out.csv", model)[1])
    for label, _, _ in rows:
        mb = peaks[label]
        slope = ((mb[-1] - mb[0]) * 1024 * 1024 / (args.rss_frames[-1] - args.rss_frames[0])
                 if len(mb) > 1 else float("nan"))
        print(f"| {label} | " + " | ".join(f"{v:.0f}" for v in mb) + f" | {slope:.0f} |")
    ratios = [o / v for o, v in zip(peaks[rows[0][0]], peaks[rows[1][0]], strict=True)]
    print("| ratio offline / live | " + " | ".join(f"{r:.2f}x" for r in ratios) + " | |")


def csv_table(args, folder: Path) -> None:
    stream = take(args.frames, seed=2)
    path = folder / "io.csv"
    write_angle_csv(stream, path)
    text = path.read_text()
    assert format_angle_csv(stream) == plain_writer(stream), "the writer's bytes changed"
    body = text.split("\n", 1)[1]

    def numpy_parse() -> np.ndarray:
        return np.fromstring(body.replace(",", " ").replace("\n", " "), sep=" ")

    read = timed(lambda: read_angle_csv(path), args.repeat)
    ref_read = timed(numpy_parse, args.repeat)
    write = timed(lambda: write_angle_csv(stream, folder / "w.csv"), args.repeat)
    ref_write = timed(lambda: (folder / "p.csv").write_text(plain_writer(stream)), args.repeat)
    print(f"\n3. angle-stream CSV, {args.frames:,} frames, median of {args.repeat}")
    print("| what | ratio (reference / this) | this s | reference | reference s |")
    print("|---|---:|---:|---|---:|")
    print(f"| read | {ref_read / read:.2f}x | {read:.3f} | np.fromstring of the numbers | "
          f"{ref_read:.3f} |")
    print(f"| write | {ref_write / write:.2f}x | {write:.3f} | plain repr writer, same bytes | "
          f"{ref_write:.3f} |")


def amc_table(args) -> None:
    files = sorted((args.cmu / "79").glob("*.amc"))
    if not files:
        print(f"\n4. no AMC files under {args.cmu / '79'}: skipped")
        return
    size = sum(p.stat().st_size for p in files) / 1e6
    # the reference: np.fromstring of the same numbers, names and keywords taken out beforehand
    numbers = [re.sub(rb"[A-Za-z_:#][^\s]*", b" ", p.read_bytes()).decode() for p in files]

    def once() -> int:
        skeleton = read_asf(args.cmu / "79" / "79.asf")
        return sum(len(elbows_from_amc(read_amc(p, skeleton, fps=60.0), skeleton)["left"])
                   for p in files)

    def reference() -> int:
        return sum(np.fromstring(text, sep=" ").size for text in numbers)

    frames = once()
    seconds = timed(once, args.repeat)
    ref = timed(reference, args.repeat)
    print(f"\n4. AMC read + both elbows, CMU subject 79: {len(files)} trials, {frames} frames, "
          f"{size:.1f} MB, median of {args.repeat} (goal 50,000 frames/s)")
    print("| ratio (reference / this) | this s | frames/s | reference: np.fromstring of the "
          "numbers alone, s |")
    print("|---:|---:|---:|---:|")
    print(f"| {ref / seconds:.2f}x | {seconds:.3f} | {frames / seconds:,.0f} | {ref:.3f} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cmu", type=Path, default=ROOT.parent / "shared" / "data" / "cmu")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--frames", type=int, default=300_000)
    parser.add_argument("--rss-frames", type=int, nargs="+", default=[300_000, 1_000_000])
    parser.add_argument("--base", type=Path, help="an older checkout with its own .venv")
    parser.add_argument("--tables", type=int, nargs="+", default=[1, 2, 3, 4],
                        help="which of the tables to run")
    args = parser.parse_args()
    if args.base is not None and not (args.base / ".venv" / "bin" / "mocapfilter").is_file():
        print(f"{args.base}: no .venv/bin/mocapfilter there", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for number, table in ((1, clean_table), (2, rss_table), (3, csv_table)):
            if number in args.tables:
                table(args, folder)
    if 4 in args.tables:
        amc_table(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
