"""Benchmark: cleaning speed with onnxruntime, batch and streaming; prints a table.

    .venv/bin/python bench/bench_models.py [--frames 200000] [--stream-frames 3000] [--model M ...]

``--model`` takes shipped names or model folders (default: every shipped model), in that order, so
an old and a new model folder can be timed alternately in one run. Beside each model, in the same
run, a bare onnxruntime reference: the same two single-row session calls per frame on a fixed
input, without any of the cleaner's Python (windows, levels, despiking, bridges); the streaming
cost over it is the ratio that compares across machines and loads.

Goals (models issue): batch cleaning of both elbows >= 200,000 frames/s on the 2-core machine;
streaming cost per new frame (both networks, both elbows) median < 0.2 ms.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from mocapfilter.models.inference import available_models, load_model  # noqa: E402
from mocapfilter.models.streaming import StreamingCleaner  # noqa: E402


def take(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    raw = np.column_stack([30 + 20 * np.sin(2 * np.pi * t / 1.1), 35 - 20 * np.sin(2 * np.pi * t / 1.1)])
    raw += rng.normal(0, 1, raw.shape)
    raw[rng.uniform(size=raw.shape) < 0.2] = np.nan
    return raw


def batch_rate(model, raw: np.ndarray, repeat: int) -> float:
    model.clean(raw[:1000])  # warm up
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        model.clean(raw)
        times.append(time.perf_counter() - start)
    return len(raw) / min(times)


def stream_costs(model, raw: np.ndarray) -> np.ndarray:
    cleaner = StreamingCleaner(model)
    costs = []
    for left, right in raw:
        start = time.perf_counter()
        cleaner.push(left, right)
        costs.append(time.perf_counter() - start)
    return np.array(costs[100:]) * 1e3


def bare_costs(model, frames: int) -> np.ndarray:
    """Per frame: one single-row run of each stage on a fixed input (what onnxruntime alone
    costs the live path), in ms."""
    def feed(session) -> dict[str, np.ndarray]:  # one row ("batch" = 1) of every input
        return {i.name: np.full([d if isinstance(d, int) else 1 for d in i.shape], 20.0)
                for i in session.get_inputs()}

    gap_feed, noise_feed = feed(model.gap.live), feed(model.noise.live)
    if model.kind == "paper":  # both elbows in one call of two rows
        gap_feed = {k: np.repeat(v, 2, axis=0) for k, v in gap_feed.items()}
        noise_feed = {k: np.repeat(v, 2, axis=0) for k, v in noise_feed.items()}
    costs = []
    for _ in range(frames):
        start = time.perf_counter()
        model.gap.live.run(None, gap_feed)
        model.noise.live.run(None, noise_feed)
        costs.append(time.perf_counter() - start)
    return np.array(costs[100:]) * 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--stream-frames", type=int, default=3000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--model", nargs="+", help="shipped names or model folders")
    args = parser.parse_args()
    raw = take(args.frames)
    print(f"batch: {args.frames} frames x 2 elbows, best of {args.repeat}; "
          f"streaming: {args.stream_frames} frames pushed one at a time")
    width = max(8, *(len(str(m)) for m in args.model or []))
    print(f"| {'model':<{width}} | {'batch frames/s':>14} | {'stream median ms':>16} | "
          f"{'stream p99 ms':>13} | {'bare ort median ms':>18} | {'stream / bare':>13} |")
    print(f"|{'-' * (width + 2)}|{'-' * 16}|{'-' * 18}|{'-' * 15}|{'-' * 20}|{'-' * 15}|")
    for name in args.model or available_models():
        model = load_model(name)
        rate = batch_rate(model, raw, args.repeat)
        costs = stream_costs(model, take(args.stream_frames, 1))
        bare = statistics.median(bare_costs(model, args.stream_frames))
        print(f"| {name:<{width}} | {rate:14,.0f} | {statistics.median(costs):16.3f} | "
              f"{np.percentile(costs, 99):13.3f} | {bare:18.3f} | "
              f"{statistics.median(costs) / bare:13.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
