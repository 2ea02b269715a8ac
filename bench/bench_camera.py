"""Benchmark: the camera path per stage, replaying the Bonn RGB-D excerpt as a session; prints a table.

    .venv/bin/python bench/bench_camera.py [--repeat 2] [--threads 2] [--setting tracking]

The excerpt is imported into a session (as `mocapfilter import-rgbd` does) and replayed through the
pieces the daemon uses, in order, each timed: decode (session read + image decode; a live camera
has no decode), sync (``dai.ImgFrame`` building and the host ``Sync`` pairing), pose (BlazePose
detector + landmark model), lift (depth sampling, bone checks, angles), clean (streaming cleaner,
both elbows), publish (encode and send both topics on a loopback PUB socket). ``total`` is the wall
time per frame of the whole path. Settings: ``tracking`` (the default: the detector runs only when
tracking is lost), ``detect-every-frame`` (the slower setting), ``no-mask`` (no segmentation mask
or heatmap refinement: faster, less robust depth sampling). Goal (camera issue): median total under
33 ms (30 fps) with tracking.
"""

from __future__ import annotations

import argparse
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
from mocapfilter.replay.graph import DEPTH, RGB, angles_from_pair  # noqa: E402
from mocapfilter.replay.rgbd_import import import_rgbd  # noqa: E402
from mocapfilter.replay.session import SessionReader  # noqa: E402
from mocapfilter.replay.session_source import img_frame  # noqa: E402
from mocapfilter.skeleton.lift import ArmLifter, Intrinsics  # noqa: E402
from mocapfilter.skeleton.pose import PoseTracker, find_model_dir  # noqa: E402

# isort: split
import depthai as dai  # noqa: E402

BONN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "rgbd" / "bonn_crowd"
BONN_K = Intrinsics(542.822841, 542.576870, 315.593520, 237.756098)
STAGES = ("decode", "sync", "pose", "lift", "clean", "publish", "total")
SETTINGS = ("tracking", "detect-every-frame", "no-mask")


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


def run(session: Path, setting: str, threads: int, repeat: int) -> dict[str, list[float]]:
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
    ms: dict[str, list[float]] = {k: [] for k in STAGES}
    info = SessionReader(session).info
    with dai.Pipeline(createImplicitDevice=False) as p:
        sync = p.create(dai.node.Sync)
        sync.setRunOnHost(True)
        q_rgb = sync.inputs[RGB].createInputQueue(blocking=True)
        q_depth = sync.inputs[DEPTH].createInputQueue(blocking=True)
        out = sync.out.createOutputQueue(maxSize=4, blocking=True)
        p.start()
        seq = 0
        for _ in range(repeat):
            frames = SessionReader(session).frames()
            tracker.reset()
            while True:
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
        p.stop()
    ctx.destroy(linger=0)
    ms["detector_runs"] = [float(tracker.detector_runs)]
    return ms


def end_to_end(session: Path, repeat: int) -> tuple[int, float, float]:
    """The real thing: ``mocapfilter replay SESSION --fast`` (daemon, session source with its
    decode-ahead thread) to a SUB socket; (clean frames received, seconds, fps) from the first raw
    message to the last cleaned one."""
    from mocapfilter.daemon.config import defaults
    from mocapfilter.daemon.service import Daemon
    from mocapfilter.replay.session_source import session_source

    config = defaults()
    config["network"].update(pub="tcp://127.0.0.1:*", control="tcp://127.0.0.1:*")
    config["source"].update(path=str(session), fast=True, loop=repeat > 1)
    config["daemon"]["paused"] = True
    daemon = Daemon(config, load_model("default"), lambda: session_source(session, fast=True,
                                                                          loop=repeat > 1))
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"angles.")
    sub.connect(daemon.pub_endpoint)
    thread = threading.Thread(target=daemon.run, daemon=True)
    thread.start()
    time.sleep(0.3)
    daemon.start()
    wanted, clean, first = 150 * repeat, 0, None
    while clean < wanted:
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="passes over the excerpt")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime threads for pose")
    parser.add_argument("--setting", choices=(*SETTINGS, "all"), default="all")
    args = parser.parse_args()
    if not (BONN / "associations.txt").exists():
        sys.exit(f"{BONN} is absent")
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "bonn.mcap"
        import_rgbd(BONN, session, BONN_K)
        settings = SETTINGS if args.setting == "all" else (args.setting,)
        print(f"Bonn excerpt, 640x480, {args.repeat} x 150 frames, pose threads {args.threads}")
        print(f"{'setting':<20}" + "".join(f"{s + ' med':>13}{'p99':>7}" for s in STAGES)
              + f"{'fps':>7}{'detector':>9}")
        for setting in settings:
            ms = run(session, setting, args.threads, args.repeat)
            cells = "".join(f"{np.median(ms[s]):13.2f}{np.percentile(ms[s], 99):7.1f}" for s in STAGES)
            fps = 1000 / float(np.median(ms["total"]))
            print(f"{setting:<20}{cells}{fps:7.1f}{int(ms['detector_runs'][0]):9d}")
        clean, seconds, fps = end_to_end(session, args.repeat)
        print(f"end to end (replay --fast through the daemon to a subscriber, tracking): {clean} cleaned "
              f"frames in {seconds:.2f} s = {fps:.1f} fps")


if __name__ == "__main__":
    main()
