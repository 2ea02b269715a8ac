"""Benchmark: the camera path beside the bare landmark model, on the Bonn RGB-D excerpt; prints tables.

    .venv/bin/python bench/bench_camera.py [--repeat 2] [--threads 2] [--setting tracking] [--rounds 3]

The reference, measured in the same run: one bare onnxruntime call of the plain BlazePose landmark
model (``pose_landmark_full.onnx``, same threads and session options as the product) on a 256x256
input: "the model's own rate", what the path would reach if everything else were free. Ratios =
path rate / model rate (1.0: the path is as fast as the bare model).

1. Per stage, one frame at a time: the excerpt is imported into a session (as `mocapfilter
   import-rgbd` does) and replayed through the pieces the daemon uses, in order, each timed: decode
   (session read + image decode; a live camera has no decode), sync (``dai.ImgFrame`` building and
   the host ``Sync`` pairing), pose (BlazePose detector + landmark model), lift (depth sampling,
   bone checks, angles), clean (streaming cleaner, both elbows), publish (both topics on a loopback
   PUB socket); ``total`` is the wall time per frame of the whole path. The bare model call runs
   before every frame (``model`` column). Settings: ``tracking`` (the default: the detector runs
   only when tracking is lost), ``detect-every-frame`` (the slower setting), ``no-mask`` (no
   segmentation mask or heatmap refinement).
2. End to end, alternated with the bare model (model, path, model, ... ``--rounds`` times): the
   daemon (pose in its own thread) to a subscriber, fed (a) camera-like: frames decoded beforehand
   played through a host ``Sync`` as the OAK's queue delivers them, (b) ``replay --fast`` (the
   session decoded in a thread beside pose); cleaned frames per second against the calls per
   second around it of both the plain full model and the shipped one.
3. When it cannot keep up: the excerpt replayed at its recorded ~30 fps as the camera delivers
   frames (``SessionGraph(drop_late=True)``: the newest frame is taken), through the source loop;
   frames delivered and skipped, ``source.behind`` events.
Goal (issue 14): path >= 0.95x the landmark model's own rate, and 30 fps on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from datetime import timedelta
from pathlib import Path

import numpy as np
import zmq  # noqa: E402

from mocapfilter.daemon import protocol  # noqa: E402
from mocapfilter.daemon.protocol import CleanFrame, RawFrame  # noqa: E402
from mocapfilter.models.inference import load_model  # noqa: E402
from mocapfilter.models.streaming import StreamingCleaner  # noqa: E402
from mocapfilter.replay.frames import SourceEvent  # noqa: E402
from mocapfilter.replay.graph import DEPTH, END, RGB, GraphSource, angles_from_pair  # noqa: E402
from mocapfilter.replay.rgbd_import import import_rgbd  # noqa: E402
from mocapfilter.replay.session import SessionReader  # noqa: E402
from mocapfilter.replay.session_source import (  # noqa: E402
    SessionGraph,
    host_sync,
    img_frame,
    session_source,
)
from mocapfilter.skeleton.lift import ArmLifter, Intrinsics  # noqa: E402
from mocapfilter.skeleton.pose import (  # noqa: E402
    FULL_LANDMARK_FILE,
    LANDMARK_FILE,
    LMK_SIZE,
    THREADS,
    PoseTracker,
    find_model_dir,
    onnx_session,
)

# isort: split
import depthai as dai  # noqa: E402

BONN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rgbd" / "bonn_crowd"
BONN_K = Intrinsics(542.822841, 542.576870, 315.593520, 237.756098)
STAGES = ("decode", "sync", "pose", "lift", "clean", "publish", "total")
SETTINGS = ("tracking", "detect-every-frame", "no-mask")
MODEL_CALLS = 20  # bare model calls per reference block of the end-to-end rounds


class BareModel:
    """The reference: a landmark model alone, as the product's tracker opens it (the plain full
    model: what the issue measures against; the shipped one: what is left beside the model)."""

    def __init__(self, threads: int, landmark_file: str = FULL_LANDMARK_FILE) -> None:
        self.session = onnx_session(find_model_dir(allow_shared=True) / landmark_file, threads)
        self.feed = {"input_1": np.random.default_rng(0).random((1, LMK_SIZE, LMK_SIZE, 3), np.float32)}
        self.call()

    def call(self) -> float:
        """One call; its milliseconds."""
        t = time.perf_counter()
        self.session.run(None, self.feed)
        return (time.perf_counter() - t) * 1000

    def rate(self, calls: int = MODEL_CALLS) -> float:
        """Calls per second over ``calls`` calls."""
        return 1000 * calls / sum(self.call() for _ in range(calls))


class TimedTracker:
    """The pose tracker, timed on its own inside ``angles_from_pair`` (which also lifts)."""

    def __init__(self, tracker: PoseTracker, every_frame: bool) -> None:
        self.tracker, self.every_frame, self.ms = tracker, every_frame, 0.0

    def track(self, bgr: np.ndarray):
        if self.every_frame:
            self.tracker.reset()
        t = time.perf_counter()
        pose = self.tracker.track(bgr)
        self.ms = (time.perf_counter() - t) * 1000
        return pose


def run(session: Path, setting: str, threads: int, repeat: int, bare: BareModel) -> dict[str, list[float]]:
    tracker = PoseTracker(model_dir=find_model_dir(allow_shared=True), threads=threads,
                          with_mask=setting != "no-mask", refine=setting != "no-mask")
    timed = TimedTracker(tracker, every_frame=setting == "detect-every-frame")
    lifter = ArmLifter(BONN_K)
    cleaner = StreamingCleaner(load_model("default"))
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind("tcp://127.0.0.1:*")
    sub = ctx.socket(zmq.SUB)
    sub.connect(pub.getsockopt_string(zmq.LAST_ENDPOINT))
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    ms: dict[str, list[float]] = {k: [] for k in (*STAGES, "model")}
    info = SessionReader(session).info
    p, q_rgb, q_depth, out = host_sync()
    try:
        seq = 0
        for _ in range(repeat):
            frames = SessionReader(session).frames()
            tracker.reset()
            while True:
                ms["model"].append(bare.call())
                t0 = time.perf_counter()
                frame = next(frames, None)
                if frame is None:
                    break
                t1 = time.perf_counter()
                q_rgb.send(img_frame(frame.rgb, dai.ImgFrame.Type.BGR888i, seq, 1 + seq / 30))
                q_depth.send(img_frame(frame.depth, dai.ImgFrame.Type.RAW16, seq, 1 + seq / 30))
                group = out.get(timedelta(seconds=5))
                rgb, depth = group[RGB].getCvFrame(), group[DEPTH].getFrame()
                t2 = time.perf_counter()
                angles = angles_from_pair(rgb, depth, info.depth_scale_m, BONN_K, timed, lifter, 0.5)
                t3 = time.perf_counter()
                raw = RawFrame(seq, 1 + seq / 30, *angles)
                cleaned = cleaner.push(raw.left, raw.right)
                t4 = time.perf_counter()
                pub.send_multipart(protocol.encode(protocol.TOPIC_RAW, protocol.raw_payload(raw)))
                for i, values in cleaned:
                    done = CleanFrame(i, 1 + i / 30, float(values[0]), float(values[1]), np.nan, np.nan,
                                      False, False, time.time())
                    pub.send_multipart(protocol.encode(protocol.TOPIC_CLEAN, protocol.clean_payload(done)))
                t5 = time.perf_counter()
                for name, a, b in (("decode", t0, t1), ("sync", t1, t2), ("clean", t3, t4),
                                   ("publish", t4, t5), ("total", t0, t5)):
                    ms[name].append((b - a) * 1000)
                ms["pose"].append(timed.ms)
                ms["lift"].append((t3 - t2) * 1000 - timed.ms)
                seq += 1
    finally:
        p.stop()
    ctx.destroy(linger=0)
    ms["detector_runs"] = [float(tracker.detector_runs)]
    return ms


class DecodedGraph:
    """A camera stand-in: frames decoded beforehand and played as fast as they are taken through a
    host ``Sync``, so the graph hands out ``MessageGroup``s as the OAK's queue does, without the
    session decoding a live camera does not have."""

    name = "decoded"
    intrinsics, depth_scale_m, skipped = BONN_K, 1 / 5000, 0

    def __init__(self, frames: list) -> None:
        self._frames = iter(frames)
        self.pipeline, self._rgb, self._depth, self._out = host_sync()

    def next_group(self, timeout: timedelta):
        frame = next(self._frames, None)
        if frame is None:
            return END
        self._rgb.send(img_frame(frame.rgb, dai.ImgFrame.Type.BGR888i, frame.seq, frame.capture_time))
        self._depth.send(img_frame(frame.depth, dai.ImgFrame.Type.RAW16, frame.seq, frame.capture_time))
        return self._out.get(timedelta(seconds=5))

    def close(self) -> None:
        self.pipeline.stop()
        self.pipeline.wait()


def end_to_end(source_factory) -> tuple[int, float, float]:
    """The daemon (pose in its own thread) on one pass of a source, to a SUB socket: (clean frames
    received, seconds, fps) from the first raw message to the last cleaned one."""
    from mocapfilter.daemon.config import defaults
    from mocapfilter.daemon.service import Daemon

    config = defaults()
    config["network"].update(pub="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*")
    config["daemon"]["paused"] = True
    daemon = Daemon(config, load_model("default"), source_factory)
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"angles.")
    sub.connect(daemon.pub_endpoint)
    thread = threading.Thread(target=daemon.run, daemon=True)
    thread.start()
    time.sleep(0.3)
    daemon.start()
    clean, first = 0, None
    while clean < 150:
        if not sub.poll(30_000):
            break
        topic, _ = sub.recv_multipart()
        if first is None:
            first = time.perf_counter()
        clean += topic == b"angles.clean"
    seconds = time.perf_counter() - (first or time.perf_counter())
    daemon.request_stop()
    thread.join(10)
    ctx.destroy(linger=0)
    return clean, seconds, clean / seconds if seconds else 0.0


def behind(session: Path) -> tuple[int, int, list[SourceEvent], float]:
    """The excerpt at its recorded rate, delivered as the camera delivers (newest frame first):
    (frames delivered, frames skipped, source.behind events, seconds)."""
    source = GraphSource(lambda: SessionGraph(session, drop_late=True), "bonn", 30.0,
                         model_dir=str(find_model_dir(allow_shared=True)))
    frames, events = [], []
    t = time.perf_counter()
    for item in source.frames(threading.Event()):
        (events if isinstance(item, SourceEvent) else frames).append(item)
    seconds = time.perf_counter() - t
    seqs = [f.seq for f in frames]
    return len(frames), seqs[-1] - seqs[0] + 1 - len(frames), events, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="passes over the excerpt")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime threads for pose")
    parser.add_argument("--setting", choices=(*SETTINGS, "all"), default="all")
    parser.add_argument("--rounds", type=int, default=3, help="end-to-end runs of each path")
    args = parser.parse_args()
    if not (BONN / "associations.txt").exists():
        sys.exit(f"{BONN} is absent")
    bare = BareModel(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "bonn.mcap"
        import_rgbd(BONN, session, BONN_K)
        settings = SETTINGS if args.setting == "all" else (args.setting,)
        print(f"Bonn excerpt, 640x480, {args.repeat} x 150 frames, pose threads {args.threads}, "
              f"load {os.getloadavg()[0]:.1f}")
        print("1. per stage, one frame at a time (ms; ratio = model median / total median)")
        print(f"{'setting':<20}" + "".join(f"{s + ' med':>13}{'p99':>7}" for s in STAGES)
              + f"{'model med':>10}{'ratio':>7}{'fps':>7}{'detector':>9}")
        for setting in settings:
            ms = run(session, setting, args.threads, args.repeat, bare)
            cells = "".join(f"{np.median(ms[s]):13.2f}{np.percentile(ms[s], 99):7.1f}" for s in STAGES)
            total, model = float(np.median(ms["total"])), float(np.median(ms["model"]))
            print(f"{setting:<20}{cells}{model:10.2f}{model / total:7.2f}{1000 / total:7.1f}"
                  f"{int(ms['detector_runs'][0]):9d}")
        print(f"2. end to end through the daemon to a subscriber (tracking, pose threads {THREADS}), each "
              f"run between two blocks of {MODEL_CALLS} bare model calls (ratio = fps / their mean calls/s)")
        decoded = list(SessionReader(session).frames())
        paths = {
            "camera-like (frames decoded beforehand, host Sync)":
                lambda: GraphSource(lambda: DecodedGraph(decoded), "decoded", 30.0,
                                    model_dir=str(find_model_dir(allow_shared=True))),
            "replay --fast (session decoded in its thread)":
                lambda: session_source(session, fast=True),
        }
        models = {"full": BareModel(THREADS), "shipped": BareModel(THREADS, LANDMARK_FILE)}
        for label, factory in paths.items():
            ratios: dict[str, list[float]] = {k: [] for k in models}
            for i in range(args.rounds):
                before = {k: m.rate() for k, m in models.items()}
                clean, seconds, fps = end_to_end(factory)
                after = {k: m.rate() for k, m in models.items()}
                cells = []
                for k in models:
                    mean = (before[k] + after[k]) / 2
                    ratios[k].append(fps / mean)
                    cells.append(f"{k} model {before[k]:.1f} / {after[k]:.1f} calls/s, "
                                 f"ratio {fps / mean:.2f}")
                print(f"  {label}, round {i + 1}: {clean} cleaned frames in {seconds:.2f} s = {fps:.1f} fps; "
                      + "; ".join(cells) + f" (load {os.getloadavg()[0]:.1f})")
            print(f"  {label}: ratio median " + ", ".join(
                f"{k} model {np.median(r):.2f} ({min(r):.2f}-{max(r):.2f})" for k, r in ratios.items()))
        delivered, skipped, events, seconds = behind(session)
        print(f"3. at the recorded ~30 fps, newest frame first: {delivered} frames delivered, {skipped} "
              f"skipped, {len(events)} source.behind events, {seconds:.1f} s "
              f"(load {os.getloadavg()[0]:.1f})")
        if events:
            print(f"  last: {events[-1].detail}")


if __name__ == "__main__":
    main()
