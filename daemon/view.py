"""``mocapfilter view SESSION.mcap``: an RGB-D session in Foxglove, live: the colour image with the
arms' keypoints drawn on it, beside the raw and cleaned elbow angles.

Why a command of its own and not a daemon topic: the daemon publishes angles only, and the pose
that gave them lives inside its source; here one process reads the session, runs the same per-frame
step as the daemon's replay of it (BlazePose on the colour image, lifting with the registered
depth: :func:`~mocapfilter.replay.graph.angles_from_pose`), screens and cleans the angles with the
daemon's own :class:`~mocapfilter.daemon.pipeline.Pipeline` and model, and serves it all through the
``foxglove`` plugin's WebSocket server, so the angle topics are the plugin's (docs/plugins.md).
Per session frame it adds:

- ``/camera/color``, ``foxglove.CompressedImage``: the frame's colour image, JPEG (re-encoded at
  the sessions' q95: the session reader hands out decoded frames, and encoding one costs 1.1 ms
  against 24 ms for its pose);
- ``/camera/keypoints``, ``foxglove.ImageAnnotations``: per arm the shoulder, elbow and wrist in
  image pixels as points joined by a line (left arm orange, right arm blue); none when the pose
  model found nobody.

Both are stamped with the frame's capture time on the wall clock, on the plugin's clock, so image,
keypoints, raw and cleaned angles share one time axis; the cleaned angles come the cleaner's
latency later. The replay starts when a client subscribes to ``/camera/color`` (an Image panel),
paced at the recorded rate (``fast``: as fast as pose runs).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mocapfilter.daemon.pipeline import Pipeline, screen
from mocapfilter.daemon.plugins.clock import CaptureClock
from mocapfilter.daemon.plugins.foxglove import FoxglovePlugin
from mocapfilter.daemon.protocol import TOPIC_CLEAN, CleanFrame, RawFrame, clean_payload
from mocapfilter.models.inference import CleaningModel
from mocapfilter.replay.graph import angles_from_pose
from mocapfilter.replay.session import FRAME_ID, JPEG_QUALITY, SessionReader
from mocapfilter.skeleton.lift import ARM_LANDMARKS, ArmLifter
from mocapfilter.skeleton.pose import PoseTracker

log = logging.getLogger(__name__)

TOPIC_IMAGE = "/camera/color"
TOPIC_KEYPOINTS = "/camera/keypoints"
ARM_COLOURS = {"left": (1.0, 0.55, 0.0, 1.0), "right": (0.1, 0.6, 1.0, 1.0)}  # RGBA
LINE_PX = 3.0
POLL_S = 0.1  # how often the wait for a client looks at the stop event


def arm_keypoints(landmarks: np.ndarray) -> dict[str, list[tuple[float, float]]]:
    """Side -> [shoulder, elbow, wrist] in image pixels, from a pose's (39, 2) landmarks."""
    return {side: [(float(landmarks[i][0]), float(landmarks[i][1])) for i in idx]
            for side, idx in ARM_LANDMARKS.items()}


@dataclass
class ViewReport:
    frames: int = 0  # session frames shown (image + keypoints + raw angles)
    cleaned: int = 0  # cleaned frames published
    posed: int = 0  # frames where the pose model found a person


class SessionView:
    """The session's frames, posed, lifted and cleaned, served to Foxglove (see the module)."""

    def __init__(self, path: str | Path, model: CleaningModel, host: str = "127.0.0.1",
                 port: int = 8765, fps: float = 30.0, threshold: float = 0.5,
                 model_dir: str | None = None) -> None:
        self.reader = SessionReader(path)  # a missing or unreadable session fails here, first
        self.pipeline = Pipeline(model, fps, self.reader.info.fps)
        self.tracker = PoseTracker(model_dir=model_dir)
        self.lifter = ArmLifter(self.reader.info.intrinsics)
        self.threshold = threshold
        self.report = ViewReport()
        self.plugin = FoxglovePlugin(host=host, port=port)  # last: nothing after it can fail
        from foxglove import messages
        from foxglove.channels import CompressedImageChannel, ImageAnnotationsChannel

        self.messages, self.host, self.port = messages, host, self.plugin.port
        self.clock = CaptureClock()  # the images'; the angles get its offset (one time axis)
        self.image = CompressedImageChannel(TOPIC_IMAGE, context=self.plugin.context)
        self.keypoints = ImageAnnotationsChannel(TOPIC_KEYPOINTS, context=self.plugin.context)

    def wait_for_client(self, stop: threading.Event) -> bool:
        """Until a client subscribes to the image (True) or ``stop`` (False)."""
        while not self.image.has_sinks():
            if stop.wait(POLL_S):
                return False
        return True

    def run(self, stop: threading.Event, fast: bool = False) -> ViewReport:
        """Show every frame (paced unless ``fast``) until the end or ``stop``; a damaged session
        raises its MocapFormatError after the frames before the damage were shown and cleaned."""
        start: tuple[float, float] | None = None  # (wall, capture time) of the first frame
        try:
            for frame in self.reader.frames():
                if stop.is_set():
                    break
                if start is None:
                    start = (time.time(), frame.capture_time)
                elif not fast:
                    stop.wait(max(0.0, start[0] + frame.capture_time - start[1] - time.time()))
                self._show(frame.seq, frame.capture_time, frame.rgb, frame.depth)
        finally:
            self._publish(self.pipeline.flush())
        return self.report

    def _show(self, seq: int, capture_time: float, rgb: np.ndarray, depth: np.ndarray) -> None:
        pose = self.tracker.track(rgb)
        info = self.reader.info
        angles = angles_from_pose(pose, depth, info.depth_scale_m, info.intrinsics, self.lifter,
                                  self.threshold)
        received = time.time()
        ns = self.clock.stamp_ns({"capture_time": capture_time, "publish_time": received})
        self.plugin.clock.offset = self.clock.offset  # stamps to the nanosecond as the images'
        self._image(rgb, ns)
        self._keypoints(None if pose is None else pose.landmarks, ns)
        self.report.frames += 1
        self.report.posed += pose is not None
        screened, _ = screen([(RawFrame(seq, capture_time, *angles), received)])
        self._publish(self.pipeline.feed(*screened[0]))

    def _image(self, rgb: np.ndarray, ns: int) -> None:
        ok, jpeg = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise ValueError("a colour image could not be JPEG-encoded")
        m = self.messages
        self.image.log(m.CompressedImage(timestamp=self._stamp(ns), frame_id=FRAME_ID, format="jpeg",
                                       data=jpeg.tobytes()), log_time=ns)

    def _keypoints(self, landmarks: np.ndarray | None, ns: int) -> None:
        m, stamp = self.messages, self._stamp(ns)
        shapes = []
        for side, points in ({} if landmarks is None else arm_keypoints(landmarks)).items():
            r, g, b, a = ARM_COLOURS[side]
            pts = [m.Point2(x=x, y=y) for x, y in points]
            for kind in (m.PointsAnnotationType.LineStrip, m.PointsAnnotationType.Points):
                shapes.append(m.PointsAnnotation(timestamp=stamp, type=kind, points=pts,
                                                 outline_color=m.Color(r=r, g=g, b=b, a=a),
                                                 thickness=LINE_PX))
        self.keypoints.log(m.ImageAnnotations(timestamp=stamp, points=shapes), log_time=ns)

    def _publish(self, cleaned: list[CleanFrame]) -> None:
        for frame in cleaned:
            self.plugin.handle(TOPIC_CLEAN, clean_payload(frame))
        self.report.cleaned += len(cleaned)

    def _stamp(self, ns: int) -> Any:
        return self.messages.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def close(self) -> None:
        self.reader.close()
        self.plugin.close()


def serve_view(view: SessionView, stop: threading.Event, fast: bool,
               say: Callable[[str], None]) -> ViewReport:
    """Wait for a client, show the session, close; what was shown."""
    say(f"open ws://{view.host}:{view.port} in Foxglove (Open connection); the session "
        f"starts when an Image panel subscribes to {TOPIC_IMAGE}")
    try:
        if view.wait_for_client(stop):
            view.run(stop, fast)
    finally:
        view.close()
    return view.report

