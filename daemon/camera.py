"""Live source: elbow angles from a Luxonis OAK depth camera (depthai v3).

The device graph (:func:`build_camera_pipeline`) produces colour frames and stereo depth aligned to
the colour camera (CAM_A), paired by a ``Sync`` node; on the host, :class:`PairConsumer` turns each
synced ``MessageGroup`` into a :class:`~daemon.protocol.RawFrame` with the pure per-frame step
:func:`angles_from_pair` (pose -> lift -> angles). A bad frame becomes a missing sample (NaN,
confidence 0); nothing is ever raised into depthai, whose host threads abort the process on an
exception. :class:`CameraSource` is the daemon's ``Source``.

depthai's telemetry is off unless the user turned it on (``DEPTHAI_TELEMETRY``), and the device
search is short (``DEPTHAI_SEARCH_TIMEOUT``, default :data:`DEVICE_TIMEOUT_MS`), so a missing camera
is reported in about a second rather than eleven.
"""

from __future__ import annotations

import os

os.environ.setdefault("DEPTHAI_TELEMETRY", "0")

import logging  # noqa: E402
import math  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from datetime import timedelta  # noqa: E402
from typing import Any, NamedTuple  # noqa: E402

import depthai as dai  # noqa: E402
import numpy as np  # noqa: E402

from daemon.protocol import RawFrame  # noqa: E402
from skeleton.lift import ArmLifter, Intrinsics, arm_angles  # noqa: E402

log = logging.getLogger(__name__)

RGB = "rgb"  # Sync input / MessageGroup names
DEPTH = "depth"
OAK_DEPTH_SCALE_M = 0.001  # StereoDepth's depth output is uint16 millimetres
DEVICE_TIMEOUT_MS = 1000
QUEUE_POLL = timedelta(milliseconds=200)  # how often the frame loop looks at the stop event
NAN = float("nan")


class CameraError(RuntimeError):
    """The camera cannot be used (none connected, or it went away)."""


class FrameAngles(NamedTuple):
    """One frame's elbow angles (deg, NaN = missing) and confidences in [0, 1]."""

    left: float
    right: float
    left_confidence: float
    right_confidence: float


MISSING = FrameAngles(NAN, NAN, 0.0, 0.0)


def angles_from_pair(rgb_bgr: np.ndarray, depth_u16: np.ndarray, depth_scale_m: float,
                     intrinsics: Intrinsics, tracker: Any, lifter: ArmLifter | None,
                     threshold: float) -> FrameAngles:
    """The pure per-frame step: pose on the colour image, lift with the registered depth, angles.

    ``depth_u16`` is registered to ``rgb_bgr`` (same size), raw units times ``depth_scale_m`` are
    metres and 0 means no measurement. Missing arms are NaN with confidence 0.
    """
    rgb_bgr = np.asarray(rgb_bgr)
    depth_u16 = np.asarray(depth_u16)
    if rgb_bgr.ndim != 3 or rgb_bgr.shape[2] != 3:
        raise ValueError(f"colour image must be HxWx3 BGR, got shape {rgb_bgr.shape}")
    if depth_u16.shape != rgb_bgr.shape[:2]:
        raise ValueError(f"depth {depth_u16.shape} is not registered to colour {rgb_bgr.shape[:2]}")
    depth_m = depth_u16.astype(np.float32) * np.float32(depth_scale_m)
    depth_m[depth_u16 == 0] = np.nan
    pose = tracker.track(rgb_bgr)
    out = arm_angles(pose, depth_m, intrinsics, threshold, lifter)
    (left, lconf), (right, rconf) = out["left"], out["right"]

    def clean(angle: float, conf: float) -> tuple[float, float]:
        conf = float(conf) if math.isfinite(conf) else 0.0
        return (float(angle), conf) if math.isfinite(angle) else (NAN, 0.0)

    (left, lconf), (right, rconf) = clean(left, lconf), clean(right, rconf)
    return FrameAngles(left, right, lconf, rconf)


class PairConsumer:
    """Synced ``MessageGroup`` (colour under ``"rgb"``, depth under ``"depth"``) -> :class:`RawFrame`.

    Sequence number and capture time come from the colour frame (the depth frame's when the colour one
    is unreadable). Never raises: any failure is logged and gives a missing sample with confidence 0.
    """

    def __init__(self, intrinsics: Intrinsics, tracker: Any, lifter: ArmLifter | None = None,
                 threshold: float = 0.5, depth_scale_m: float = OAK_DEPTH_SCALE_M) -> None:
        self.intrinsics, self.tracker, self.threshold = intrinsics, tracker, threshold
        self.lifter = lifter if lifter is not None else ArmLifter(intrinsics)
        self.depth_scale_m = depth_scale_m
        self.failures = 0
        self._last_seq = -1
        self._last_time = NAN

    def _stamp(self, group: Any) -> tuple[int, float]:
        for name in (RGB, DEPTH):
            try:
                msg = group[name]
                return int(msg.getSequenceNum()), msg.getTimestamp().total_seconds()
            except Exception:  # noqa: BLE001 - try the other message, then fall back
                continue
        fallback = self._last_time + 1e-6 if math.isfinite(self._last_time) else time.monotonic()
        return self._last_seq + 1, fallback

    def __call__(self, group: Any) -> RawFrame:
        try:
            seq, stamp = self._stamp(group)
        except Exception:  # noqa: BLE001 - must not raise into depthai
            seq, stamp = self._last_seq + 1, time.monotonic()
        self._last_seq, self._last_time = seq, stamp
        try:
            rgb = group[RGB].getCvFrame()
            depth = group[DEPTH].getFrame()
            angles = angles_from_pair(rgb, depth, self.depth_scale_m, self.intrinsics, self.tracker,
                                      self.lifter, self.threshold)
        except Exception as exc:  # noqa: BLE001 - a bad frame is a missing sample, never a crash
            self.failures += 1
            log.warning("camera frame %d unusable, recorded as missing: %s: %s", seq,
                        type(exc).__name__, exc)
            angles = MISSING
        return RawFrame(seq, stamp, *angles)


def build_camera_pipeline(pipeline: dai.Pipeline, fps: float, width: int, height: int
                          ) -> dai.MessageQueue:
    """The device graph: colour CAM_A, mono CAM_B/CAM_C -> StereoDepth aligned to CAM_A, both into a
    Sync node; returns the host queue of synced ``MessageGroup``s ("rgb", "depth").

    Needs a real device (untested without one).
    """
    colour = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
    left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
    right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
    rgb_out = colour.requestOutput((width, height), dai.ImgFrame.Type.BGR888i, fps=fps)
    stereo = pipeline.create(dai.node.StereoDepth)
    stereo.setDefaultProfilePreset(dai.node.StereoDepth.PresetMode.DEFAULT)
    stereo.setDepthAlign(dai.CameraBoardSocket.CAM_A)
    stereo.setOutputSize(width, height)
    left.requestOutput((640, 400), fps=fps).link(stereo.left)
    right.requestOutput((640, 400), fps=fps).link(stereo.right)
    sync = pipeline.create(dai.node.Sync)
    sync.setSyncThreshold(timedelta(seconds=0.5 / fps))
    rgb_out.link(sync.inputs[RGB])
    stereo.depth.link(sync.inputs[DEPTH])
    return sync.out.createOutputQueue(maxSize=4, blocking=False)


def _open_pipeline() -> dai.Pipeline:
    try:
        return dai.Pipeline()
    except RuntimeError as exc:
        raise CameraError(f"no OAK camera found (depthai: {exc}): connect one, or replay a recording"
                          ) from None


class CameraSource:
    """The daemon's ``Source`` for a live OAK camera (colour + stereo depth aligned to colour)."""

    name = "oak"

    def __init__(self, fps: float = 30.0, width: int = 640, height: int = 480, threshold: float = 0.5,
                 device_timeout_ms: int = DEVICE_TIMEOUT_MS, model_dir: str | None = None) -> None:
        self.source_fps = float(fps)
        self.width, self.height, self.threshold = int(width), int(height), float(threshold)
        self.device_timeout_ms = int(device_timeout_ms)
        self.model_dir = model_dir

    def frames(self, stop: threading.Event) -> Iterator[RawFrame]:
        """Open the device, yield one RawFrame per synced pair until ``stop`` is set.

        Raises :class:`CameraError` when no camera is found or the pipeline stops on its own.
        """
        from skeleton.pose import PoseTracker  # onnxruntime is only loaded when a camera is used

        os.environ.setdefault("DEPTHAI_SEARCH_TIMEOUT", str(self.device_timeout_ms))
        with _open_pipeline() as pipeline:
            out = build_camera_pipeline(pipeline, self.source_fps, self.width, self.height)
            calib = pipeline.getDefaultDevice().readCalibration()
            k = calib.getCameraIntrinsics(dai.CameraBoardSocket.CAM_A, self.width, self.height)
            intrinsics = Intrinsics.from_matrix(np.asarray(k))
            consumer = PairConsumer(intrinsics, PoseTracker(model_dir=self.model_dir),
                                    threshold=self.threshold)
            pipeline.start()
            while not stop.is_set():
                if not pipeline.isRunning():
                    raise CameraError("the OAK camera pipeline stopped (device disconnected?)")
                group = out.get(QUEUE_POLL)
                if group is None:
                    continue
                yield consumer(group)
            pipeline.stop()
            pipeline.wait()
