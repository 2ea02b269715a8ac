"""How `mocapfilter clean` brings a file at another rate than 30 fps through the 30-fps networks:
the ways measured on real CMU takes at their own rate (120 and 60 fps), clean and with jitter added.

    .venv/bin/python bench/native_rates.py [--cmu ../shared/data/cmu] [--models offline default]

For each way and input it prints the RMS difference from the take as recorded (clean input: how
much cleaning changed it; noisy input: the error left), the largest, the error on each take's last
frame, and the roughness (second-difference RMS at the source rate) relative to the recorded take's
(mean and largest over every take's arms).
The models: ``offline`` (what `clean` runs) and the live ``default`` (``clean --model default``).
The last rows, an identity model (one that changes nothing), show what a way adds by itself.
Then a 15-fps angle-stream CSV (a CMU take decimated) through `clean`: its rows and times.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from mocapfilter.models.cleanfile import (  # noqa: E402
    clean30,
    clean_file,
    clean_native,
    clean_phases,
    phases,
    roughness,
)
from mocapfilter.models.inference import load_model  # noqa: E402
from mocapfilter.skeleton.anglestream import AngleStream, read_angle_csv, write_angle_csv  # noqa: E402
from mocapfilter.skeleton.resample import resample  # noqa: E402
from mocapfilter.skeleton.sources import native_stream  # noqa: E402


class Identity:
    """A model that changes nothing (the `.clean(raw30)` interface): what a way adds itself."""

    name = "identity"

    def clean(self, raw: np.ndarray) -> np.ndarray:
        return np.asarray(raw, dtype=float)


def round_trip(model, src: np.ndarray, fps: float) -> np.ndarray:
    """The way before: clean on the 30-fps grid, that curve resampled back, the tail held."""
    out = resample(clean30(model, resample(src, fps))[0], 30.0, fps)[:len(src)]
    return np.concatenate([out, np.repeat(out[-1:], len(src) - len(out), axis=0)])


WAYS = {
    "not cleaned (the input itself)": lambda m, s, f: s,
    "30-fps curve back, tail held (before)": round_trip,
    "30-fps correction added to the source": lambda m, s, f: clean_phases(m, s, f, 1)[0],
    "k phases of ~30 fps, each cleaned": lambda m, s, f: clean_phases(m, s, f, phases(f))[0],
    "phases, the correction alone where smoother (chosen)": lambda m, s, f: clean_native(m, s, f)[0],
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cmu", type=Path, default=ROOT.parent / "shared" / "data" / "cmu")
    parser.add_argument("--models", nargs="+", default=["offline", "default"])
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.5, 2.0])
    args = parser.parse_args()
    files = sorted(args.cmu.glob("*/*.amc"))
    if not files:
        print(f"no AMC files under {args.cmu}", file=sys.stderr)
        return 1
    takes = [native_stream(p) for p in files]
    by_rate: dict[float, list] = {}
    for take in takes:
        by_rate.setdefault(take.fps, []).append(np.column_stack([take.left, take.right]))
    models = [load_model(m) for m in args.models] + [Identity()]
    print("| source rate | takes | model | input jitter (deg) | way | RMS vs recorded | max | "
          "last frame RMS | roughness / recorded, mean | max (a take's arm) |")
    print("|---:|---:|---|---:|---|---:|---:|---:|---:|---:|")
    rng = np.random.default_rng(0)
    for fps, truths in sorted(by_rate.items(), reverse=True):
        for model in models:
            for sigma in args.sigmas if model.name != "identity" else [0.0]:
                inputs = [t + rng.normal(0.0, sigma, t.shape) if sigma else t for t in truths]
                for way, run in WAYS.items():
                    sq = n = 0.0
                    worst, last, rough = 0.0, [], []
                    for truth, src in zip(truths, inputs, strict=True):
                        d = run(model, src, fps) - truth
                        sq, n = sq + float(np.sum(d ** 2)), n + d.size
                        worst = max(worst, float(np.abs(d).max()))
                        last.append(d[-1])
                        rough += [roughness(truth[:, k] + d[:, k]) / roughness(truth[:, k])
                                  for k in range(2)]
                    print(f"| {fps:g} | {len(truths)} | {model.name} | {sigma:g} | {way} | "
                          f"{np.sqrt(sq / n):.3f} | {worst:.2f} | "
                          f"{np.sqrt(np.mean(np.square(last))):.3f} | {np.mean(rough):.3f} | "
                          f"{np.max(rough):.3f} |")
    print()
    longest = max(zip(takes, files, strict=True), key=lambda tf: len(tf[0]))[1]
    print(fifteen_fps(longest, load_model(args.models[0])))
    return 0


def fifteen_fps(path: Path, model) -> str:
    """A 15-fps angle-stream CSV (the take at ``path`` decimated, irregular times) through
    `clean`: whether the rows, frame numbers and times come back as they went in."""
    take = native_stream(path)
    step = max(1, round(take.fps / 15.0))
    left, right = take.left[::step], take.right[::step]
    frame = np.arange(len(left))
    time = frame / 15.0 + np.random.default_rng(0).uniform(-0.2, 0.2, len(frame)) / 15.0
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.csv", Path(tmp) / "out.csv"
        write_angle_csv(AngleStream(frame, time, left, right, 15.0), src)
        clean_file(model, src, dst)
        a, b = read_angle_csv(src), read_angle_csv(dst)
    same = len(a) == len(b) and np.array_equal(a.frame, b.frame) and np.array_equal(a.time, b.time)
    return (f"15-fps CSV ({path.stem} every {step}th frame, irregular times) through clean "
            f"(model {model.name}): {len(a)} rows in, {len(b)} out, frame numbers and times "
            f"{'identical' if same else 'DIFFERENT'}, read as {a.fps:.3f} fps in and {b.fps:.3f} out")


if __name__ == "__main__":
    sys.exit(main())
