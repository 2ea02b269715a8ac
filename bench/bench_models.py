"""Benchmark: cleaning speed and memory, live and batch, each beside a same-run onnxruntime reference.

    .venv/bin/python bench/bench_models.py [--frames 300000] [--stream-frames 3000] [--model M ...]
                                           [--memory 1000000 3000000]

``--model`` takes shipped names or model folders (default: every shipped model). Three tables:

- live: ``StreamingCleaner.push`` per frame (both elbows, both stages, bridges), each push followed
  by the bare references: one single-row onnxruntime call of each of two ONNX files on a fixed
  input (1 thread, as the cleaner ran them before models/kernel.py), the paper-size nets (issue
  14's reference) and the model's own, interleaved frame by frame so all see the same load. Goal
  (issue 14): push median <= 1.0x the paper-size reference. Two takes: the bench take (20 % of
  the samples missing at random) and one with an arm never seen, where every frame needs the
  networks (a fills-only model, whose networks run only near frames that need them, at its
  slowest).
- batch: ``CleaningModel.clean`` of the whole take, frames/s, best of ``--repeat``, alternated with
  bare onnxruntime references on inputs made beforehand: the paper-size networks (the shipped
  ``paper`` model's two ONNX files; both elbows: 2 rows per frame per net), issue 14's reference,
  and the model's own two networks (a same-size reference: for ``paper`` the same nets), each
  float64 as exported and as a float32 copy (when the ``onnx`` package is there). Goal: >= 1.5x
  the paper-size float64 reference.
- memory: peak RSS of a fresh process that makes a take of N frames and cleans it, against the
  same process making the take only; the growth per frame between two lengths says whether memory
  is flat in the take's length (goal: <= 64 bytes per frame, input and output included).

``--split`` prints only where the time goes instead (``--model``, default ``default``): a batch
``clean()`` of ``--frames`` by stage and a live push by part, each part's wall time from a
wrapper around it, beside the unwrapped call timed in the same run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mocapfilter.models.inference import _session, available_models, kept_heap, load_model
from mocapfilter.models.streaming import StreamingCleaner


def take(n: int, seed: int = 0, arm_missing: bool = False) -> np.ndarray:
    """A 1.1-s swing of both arms with 1 deg of jitter and 20 % of the samples missing (and
    with ``arm_missing`` the right arm never seen)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    raw = np.column_stack([30 + 20 * np.sin(2 * np.pi * t / 1.1), 35 - 20 * np.sin(2 * np.pi * t / 1.1)])
    raw += rng.normal(0, 1, raw.shape)
    raw[rng.uniform(size=raw.shape) < 0.2] = np.nan
    if arm_missing:
        raw[:, 1] = np.nan
    return raw


def one_row(s, rows: int) -> dict[str, np.ndarray]:
    """A fixed input of ``rows`` rows for every input of the session, in its own dtype."""
    dtype = np.float32 if "float)" in s.get_inputs()[0].type else np.float64
    return {i.name: np.full([rows, *i.shape[1:]], 20.0, dtype=dtype) for i in s.get_inputs()}


def _two_nets(model) -> tuple:
    """The bare one-row call of a model's two ONNX files: (gap session, feed, noise, feed)."""
    gap, noise = _session(model.folder / "gap.onnx", 1), _session(model.folder / "noise.onnx", 1)
    rows = 2 if model.kind == "paper" else 1  # the paper's nets clean one elbow per row
    return gap, one_row(gap, rows), noise, one_row(noise, rows)


def live(model, paper, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame (us): a push, then the bare two-net onnxruntime calls of the paper-size nets
    and of the model's own, right after it (in turns, first one, then the other)."""
    refs = [_two_nets(paper), _two_nets(model)]
    cleaner = StreamingCleaner(model)
    times: list[list[float]] = [[], [], []]
    clock = time.perf_counter
    for i, (left, right) in enumerate(raw.tolist()):
        start = clock()
        cleaner.push(left, right)
        times[0].append(clock() - start)
        order = (1, 2) if i % 2 else (2, 1)  # the first call after a push finds a colder cache
        for k in order:
            gap, gap_feed, noise, noise_feed = refs[k - 1]
            start = clock()
            gap.run(None, gap_feed)
            noise.run(None, noise_feed)
            times[k].append(clock() - start)
    push, paper_ref, own = (np.array(t[100:]) * 1e6 for t in times)
    return push, paper_ref, own


def float32_copy(path: Path, folder: Path) -> Path | None:
    """A float32 copy of an ONNX file (needs the onnx package, the train extra; else None)."""
    try:
        import onnx
        from onnx import TensorProto, numpy_helper
    except ImportError:
        return None
    model = onnx.load(path)
    for init in model.graph.initializer:
        if init.data_type == TensorProto.DOUBLE:
            init.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(init).astype(np.float32),
                                                  init.name))
    for value in [*model.graph.input, *model.graph.output]:
        value.type.tensor_type.elem_type = TensorProto.FLOAT
    out = folder / f"{path.stem}32.onnx"
    onnx.save(model, out)
    return out


class NetsReference:
    """Two ONNX networks (a gap and a noise stage) through bare onnxruntime on inputs made
    beforehand, one _BATCH-row block of each fed again and again: what the networks alone cost
    batch cleaning of a take of ``frames`` frames (one row per frame, two for paper-layout nets,
    which clean one elbow per row), 1 thread, as the cleaner ran them before models/kernel.py."""

    BATCH = 16384

    def __init__(self, model, raw: np.ndarray, gap: Path, noise: Path) -> None:
        self.gap, self.noise = _session(gap, 1), _session(noise, 1)
        dtype = np.float32 if "float)" in self.gap.get_inputs()[0].type else np.float64
        stream, level, _ = model.prepared(raw[:self.BATCH])
        rows = np.asarray(model.gap_inputs(stream), dtype=dtype)
        self.rows_per_frame = 2 if model.kind == "paper" else 1
        self.frames = len(raw)
        self.feeds = []
        for session, x in ((self.gap, rows), (self.noise, np.random.default_rng(0).uniform(
                0, 100, (len(rows), *self.noise.get_inputs()[0].shape[1:])).astype(dtype))):
            feed = {"x": x[:self.BATCH]}
            if any(i.name == "level" for i in session.get_inputs()):
                feed["level"] = np.asarray(level, dtype=dtype)[:self.BATCH]
            self.feeds.append((session, feed))

    def run(self) -> None:
        total = self.rows_per_frame * self.frames
        for session, feed in self.feeds:
            for s in range(0, total, self.BATCH):
                m = min(self.BATCH, total - s)
                session.run(None, {k: v[:m] for k, v in feed.items()})


def references(model, raw: np.ndarray, paper, tmp: Path) -> dict[str, NetsReference]:
    """The same-run references of one model's batch figure: the paper-size networks (issue 14's
    reference) and the model's own networks, float64 as exported and a float32 copy of each (when
    the onnx package is there)."""
    refs = {}
    for key, source in (("paper", paper), ("own", model)):
        gap, noise = source.folder / "gap.onnx", source.folder / "noise.onnx"
        refs[f"{key} f64"] = NetsReference(source, raw, gap, noise)
        out = tmp / f"{key}-{source.name}"
        out.mkdir(exist_ok=True)
        gap32, noise32 = float32_copy(gap, out), float32_copy(noise, out)
        if gap32 is not None and noise32 is not None:
            refs[f"{key} f32"] = NetsReference(source, raw, gap32, noise32)
    return refs


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def peak_rss(path: Path, model: str, clean: bool) -> int:
    """Peak RSS (bytes) of a fresh process that loads the model and the take saved at ``path``
    (and cleans it)."""
    # VmHWM, not getrusage's ru_maxrss: Linux carries that over exec from the forked parent
    code = ("import numpy as np; from mocapfilter.models.inference import load_model; "
            f"m = load_model({model!r}); raw = np.load({str(path)!r}); "
            + ("out = m.clean(raw); " if clean else "")
            + "print(next(l for l in open('/proc/self/status') if l.startswith('VmHWM')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[1]) * 1024  # "VmHWM:  123 kB"


def _timing(obj, name: str, spent: dict[str, float], key: str) -> None:
    """Wrap ``obj.name`` (an instance's method) to add its wall time to ``spent[key]``."""
    fn, clock = getattr(obj, name), time.perf_counter

    def wrapped(*a, **k):
        start = clock()
        try:
            return fn(*a, **k)
        finally:
            spent[key] = spent.get(key, 0.0) + clock() - start

    setattr(obj, name, wrapped)


def split(name: str, frames: int, repeat: int) -> None:
    """Where the time of a batch ``clean()`` (a take of ``frames``) and of a live push goes: each
    stage's wall time, beside the unwrapped call timed in the same run (wrappers cost a little,
    so the wrapped total is printed too)."""
    raw = take(frames)
    model = load_model(name)
    model.clean(raw[:1000])
    plain = min(timed(lambda: model.clean(raw)) for _ in range(repeat))
    spent: dict[str, float] = {}
    for stage in ("prepared", "gap_outputs", "smoothed", "run_noise", "bridged"):
        _timing(model, stage, spent, stage)
    wrapped = min(timed(lambda: model.clean(raw)) for _ in range(repeat))
    spent = {k: v / repeat for k, v in spent.items()}
    print(f"\nsplit of batch clean() ({name}, {frames} frames; ms): unwrapped {plain * 1e3:.1f}, "
          f"wrapped {wrapped * 1e3:.1f}")
    print("| stage | ms | share of the wrapped total |\n|---|---:|---:|")
    for stage, t in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(f"| {stage} | {t * 1e3:.1f} | {t / wrapped:.2f} |")
    print(f"| the rest | {(wrapped - sum(spent.values())) * 1e3:.1f} | "
          f"{1 - sum(spent.values()) / wrapped:.2f} |")

    rows = take(20_000, 1).tolist()
    cleaner = StreamingCleaner(model)
    for left, right in rows[:2000]:
        cleaner.push(left, right)
    clock = time.perf_counter
    start = clock()
    for left, right in rows[2000:11000]:
        cleaner.push(left, right)
    plain = (clock() - start) / 9000
    parts: dict[str, float] = {}
    _timing(cleaner.noise, "push", parts, "levels and despiking")
    for smoother in cleaner._kalman:
        _timing(smoother, "step", parts, "Kalman steps")
        _timing(smoother, "angle", parts, "Kalman estimates")
    _timing(cleaner.model, "noise_row", parts, "noise network rows (an arm not estimated)")
    _timing(cleaner.model, "gap_row", parts, "gap rows (those that run)")
    if cleaner._bridge is not None:
        _timing(cleaner._bridge, "apply", parts, "bridges (missing samples)")
    start = clock()
    for left, right in rows[11000:20000]:
        cleaner.push(left, right)
    wrapped = (clock() - start) / 9000
    print(f"\nsplit of a live push ({name}, 9,000 pushes of the bench take; us per push): "
          f"unwrapped {plain * 1e6:.1f}, wrapped {wrapped * 1e6:.1f}")
    print("| part | us per push | share of the wrapped total |\n|---|---:|---:|")
    for part, t in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"| {part} | {t / 9000 * 1e6:.2f} | {t / 9000 / wrapped:.2f} |")
    rest = wrapped - sum(parts.values()) / 9000
    print(f"| the rest of push | {rest * 1e6:.2f} | {rest / wrapped:.2f} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300_000)
    parser.add_argument("--stream-frames", type=int, default=3000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--model", nargs="+", help="shipped names or model folders")
    parser.add_argument("--memory", type=int, nargs="*", default=[1_000_000, 3_000_000],
                        help="take lengths for the memory table (none: skip it)")
    parser.add_argument("--split", action="store_true",
                        help="only where the time goes: batch stages and live push parts")
    args = parser.parse_args()
    names = args.model or available_models()
    if args.split:
        for name in args.model or ["default"]:
            split(name, args.frames, args.repeat)
        return 0
    width = max(8, *(len(str(m)) for m in names))
    kept_heap()  # as `mocapfilter clean` does (glibc's heap kept for numpy's temporaries)

    paper = load_model("paper")
    print(f"\nlive: {args.stream_frames} frames pushed one at a time, each push followed by the "
          "bare two-net onnxruntime one-row calls of the paper-size nets (issue 14's reference) "
          "and of the model's own. Goal: push median <= 1.0x the paper-size reference")
    print(f"| {'model':<{width}} | take | push / paper | push / own | push median us "
          "| push p99 us | paper median us | paper p99 us | own median us |")
    print(f"|{'-' * (width + 2)}|---|---:|---:|---:|---:|---:|---:|---:|")
    for name in names:
        model = load_model(name)
        for label, arm_missing in (("20 % missing", False), ("an arm never seen", True)):
            push, ref, own = live(model, paper, take(args.stream_frames, 1, arm_missing))
            print(f"| {name:<{width}} | {label} | {np.median(push) / np.median(ref):.2f} | "
                  f"{np.median(push) / np.median(own):.2f} | {np.median(push):.1f} | "
                  f"{np.percentile(push, 99):.1f} | {np.median(ref):.1f} | "
                  f"{np.percentile(ref, 99):.1f} | {np.median(own):.1f} |")

    raw = take(args.frames)
    print(f"\nbatch: clean() of {args.frames} frames x 2 elbows (20 % missing), best of "
          f"{args.repeat}, alternated with bare onnxruntime (1 thread) on inputs made beforehand: "
          "the paper-size nets (issue 14's reference) and the model's own two nets, float64 as "
          "exported and float32. Goal: clean >= 1.5x the paper-size float64 reference")
    print(f"| {'model':<{width}} | / paper f64 | / paper f32 | / own f64 | / own f32 | "
          "clean frames/s | paper f64 | paper f32 | own f64 | own f32 | goal |")
    print(f"|{'-' * (width + 2)}|" + "---:|" * 10 + ":---|")
    keys = ("paper f64", "paper f32", "own f64", "own f32")
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            model = load_model(name)
            refs = references(model, raw, paper, Path(tmp))
            model.clean(raw[:1000])  # warm up
            best = {"clean": np.inf} | {k: np.inf for k in refs}
            for _ in range(args.repeat):
                best["clean"] = min(best["clean"], timed(lambda m=model: m.clean(raw)))
                for key, ref in refs.items():
                    best[key] = min(best[key], timed(ref.run))
            rate = {k: len(raw) / t for k, t in best.items()}
            ratios = [f"{rate['clean'] / rate[k]:.2f}" if k in rate else "n/a" for k in keys]
            rates = [f"{rate[k]:,.0f}" if k in rate else "n/a" for k in keys]
            met = "met" if rate["clean"] >= 1.5 * rate["paper f64"] else "not met"
            print(f"| {name:<{width}} | " + " | ".join(ratios) + f" | {rate['clean']:,.0f} | "
                  + " | ".join(rates) + f" | {met} |")

    if args.memory:
        print("\nmemory: peak RSS of a fresh process that loads a take of N frames (16 bytes per "
              "frame) and cleans it, and of one that only loads it")
        print(f"| {'model':<{width}} | frames | clean MB | load only MB | clean - load, bytes/frame |")
        print(f"|{'-' * (width + 2)}|-------:|---------:|-------------:|--------------------------:|")
        with tempfile.TemporaryDirectory() as tmp:
            for name in names:
                peaks = []
                for n in args.memory:
                    path = Path(tmp) / f"take{n}.npy"
                    if not path.exists():
                        np.save(path, take(n))
                    full, data = peak_rss(path, name, True), peak_rss(path, name, False)
                    peaks.append((n, full))
                    print(f"| {name:<{width}} | {n:,} | {full / 1e6:8.0f} | {data / 1e6:12.0f} | "
                          f"{(full - data) / n:25.1f} |")
                if len(peaks) > 1:
                    (n0, r0), (n1, r1) = peaks[0], peaks[-1]
                    print(f"| {name:<{width}} | growth | {(r1 - r0) / (n1 - n0):.1f} bytes per "
                          f"frame from {n0:,} to {n1:,} frames (input and output included) | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
